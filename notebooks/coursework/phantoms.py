"""Teaching helpers for notebook 2, *Phantom recipes and the planner*.

What notebook ``02_phantom_recipes.ipynb`` shows, explores in widgets or
checks in its exercises lives here, so that the tests can run it without a
kernel. The data and the physics are in :mod:`phantomkit.tables`,
:mod:`phantomkit.ethanol`, :mod:`phantomkit.recipes` and
:mod:`phantomkit.planner`.

Contents
--------
Tables (sortable :class:`pandas.DataFrame`)
    :func:`tissue_table` (thesis Table 1), :func:`materials_table`
    (sections 3.2-3.10), :func:`agar_gelatin_table` (thesis Table 2),
    :func:`recipe_table` (the 13 recipes), :func:`scaled_recipe`,
    :func:`plan_table`.
Plots and widget callbacks
    :func:`plot_speed_attenuation`, :func:`plot_table2`,
    :func:`render_ethanol` (eq. 7), :func:`render_plan` (a text
    :class:`Report`).
Explorers (ipywidgets)
    :func:`make_ethanol_explorer`, :func:`make_planner_explorer`.
Helpers
    :func:`mould_volume_l`.
Exercise checkers
    :func:`check_02_1` (ethanol for a target speed), :func:`check_02_2`
    (agar for a mould), :func:`check_02_3` (best mouldable recipe for breast).
"""

from __future__ import annotations

import html
import math
import warnings

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from phantomkit import ethanol, recipes, tables
from phantomkit._validate import ValidityWarning
from phantomkit import planner as _planner
from phantomkit.planner import plan
from coursework import Check, Explorer, as_number, check_number, first_mistake, near, not_answered

__all__ = [
    "Report", "tissue_table", "materials_table", "agar_gelatin_table", "recipe_table", "scaled_recipe",
    "mould_volume_l", "plot_speed_attenuation", "plot_table2", "ethanol_curves", "render_ethanol",
    "make_ethanol_explorer", "plan_table", "render_plan", "make_planner_explorer",
    "EX1", "EX2", "EX3", "check_02_1", "check_02_2", "check_02_3",
]


class Report:
    """Plain text that shows as itself (monospaced) in a notebook.

    Returned by :func:`render_plan`; ``str(report)`` and ``repr(report)`` are
    the text, so a test can search it.
    """

    def __init__(self, text: str):
        self.text = str(text)

    def __str__(self) -> str:
        return self.text

    def __repr__(self) -> str:
        return self.text

    def __contains__(self, item) -> bool:
        return item in self.text

    def _repr_html_(self) -> str:
        return f"<pre style='font-size:85%'>{html.escape(self.text)}</pre>"


def _figure(width: float = 9.0, height: float = 4.0) -> Figure:
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _sorted(df: pd.DataFrame, sort_by, ascending: bool) -> pd.DataFrame:
    if sort_by is None:
        return df.reset_index(drop=True)
    cols = [sort_by] if isinstance(sort_by, str) else list(sort_by)
    bad = [c for c in cols if c not in df.columns]
    if bad:
        raise ValueError(f"cannot sort by {bad}: columns are {list(df.columns)}")
    return df.sort_values(cols, ascending=ascending, na_position="last").reset_index(drop=True)


# ---------------------------------------------------------------- tables

def tissue_table(sort_by=None, ascending: bool = True) -> pd.DataFrame:
    """Thesis Table 1 (acoustic properties of 13 tissues), optionally sorted.

    Parameters
    ----------
    sort_by : str or list of str, optional
        Column(s) to sort by, e.g. ``"speed_m_per_s"``; default: the printed order.
    ascending : bool, optional

    Returns
    -------
    pandas.DataFrame
        ``tissue``, ``speed_m_per_s``, ``density_kg_per_m3``,
        ``attenuation_db_per_cm_mhz``, ``impedance_mrayl`` (as printed; NaN
        where the thesis prints "-").
    """
    df = tables.tissues()[["tissue", "speed_m_per_s", "density_kg_per_m3", "attenuation_db_per_cm_mhz",
                           "impedance_mrayl"]]
    return _sorted(df, sort_by, ascending)


def materials_table(sort_by=None, ascending: bool = True) -> pd.DataFrame:
    """The tissue-mimicking materials of sections 3.2-3.10, optionally sorted.

    Returns
    -------
    pandas.DataFrame
        ``material``, speed and attenuation ranges (min = max for one value),
        ``melting_point_c``, ``recommended``, ``stability`` (from
        :func:`phantomkit.tables.materials`).
    """
    cols = ["material", "speed_min_m_per_s", "speed_max_m_per_s", "attenuation_min_db_per_cm_mhz",
            "attenuation_max_db_per_cm_mhz", "melting_point_c", "recommended", "stability"]
    return _sorted(tables.materials()[cols], sort_by, ascending)


def agar_gelatin_table() -> pd.DataFrame:
    """Thesis Table 2 (agar-gelatin phantoms, Dang et al. 2009) as printed.

    Percentages are per beaker, % w/w, gelatin first (errata E10; see
    :func:`phantomkit.tables.agar_gelatin`).
    """
    return tables.agar_gelatin().drop(columns=["source"])


def recipe_table() -> pd.DataFrame:
    """One row per recipe of :func:`phantomkit.recipes.all_recipes`, at the source's volume.

    Returns
    -------
    pandas.DataFrame
        ``recipe``, ``title``, ``volume_l`` (the source's batch), ``speed``
        and ``attenuation`` (expected, as text), ``recommended``, ``source``.
    """
    rows = []
    for r in recipes.all_recipes():
        e = r.expected
        rows.append({"recipe": r.name, "title": r.title, "volume_l": float(r.volume_l),
                     "speed": _fmt_range(getattr(e, "speed_m_per_s", None), "m/s"),
                     "attenuation": _fmt_range(getattr(e, "attenuation_db_per_cm_mhz", None), "dB/(cm MHz)"),
                     "recommended": r.recommended, "source": r.source})
    return pd.DataFrame(rows)


def _fmt_range(v, unit: str) -> str:
    if v is None:
        return "not given"
    if isinstance(v, tuple):
        return f"{float(v[0]):g}-{float(v[1]):g} {unit}"
    return f"{float(v):g} {unit}"


def scaled_recipe(name: str = "agar-gelatin", volume_l: float = 1.0) -> pd.DataFrame:
    """Ingredients of a recipe scaled exactly to ``volume_l`` litres.

    Parameters
    ----------
    name : str, optional
        Recipe name or alias (:func:`phantomkit.recipes.get`).
    volume_l : float, optional
        Batch volume in litres (> 0).

    Returns
    -------
    pandas.DataFrame
        ``group``, ``ingredient``, ``amount``, ``unit``, ``basis`` of
        :meth:`phantomkit.recipes.Recipe.to_frame`.
    """
    r = recipes.get(name).scale(volume_l)
    return r.to_frame()[["group", "ingredient", "amount", "unit", "basis"]]


def mould_volume_l(shape: str = "box", **dims_cm) -> float:
    """Volume of a mould in litres, from its inner dimensions in cm.

    Parameters
    ----------
    shape : {"box", "cylinder", "sphere"}
        ``box`` needs ``length``, ``width``, ``height``; ``cylinder`` needs
        ``diameter`` and ``height``; ``sphere`` needs ``diameter``.
    **dims_cm : float
        The dimensions in cm (> 0).

    Returns
    -------
    float
        Volume in litres (1 l = 1000 cm^3).

    Examples
    --------
    >>> round(mould_volume_l("cylinder", diameter=10, height=15), 4)
    1.1781
    """
    need = {"box": ("length", "width", "height"), "cylinder": ("diameter", "height"), "sphere": ("diameter",)}
    if shape not in need:
        raise ValueError(f"shape must be one of {sorted(need)}, got {shape!r}")
    if set(dims_cm) != set(need[shape]):
        raise ValueError(f"a {shape} needs the dimensions {need[shape]} (cm), got {sorted(dims_cm)}")
    d = {}
    for k, v in dims_cm.items():
        v = float(v)
        if not math.isfinite(v) or v <= 0:
            raise ValueError(f"{k} must be positive and finite (cm), got {dims_cm[k]!r}")
        d[k] = v
    if shape == "box":
        cm3 = d["length"] * d["width"] * d["height"]
    elif shape == "cylinder":
        cm3 = math.pi * (d["diameter"] / 2) ** 2 * d["height"]
    else:
        cm3 = math.pi / 6 * d["diameter"] ** 3
    return cm3 / 1000.0


# ---------------------------------------------------------------- plots

OFF_AXIS = ("Bone, Cortical", "Bone, Trabecular", "Tendon", "Air")


def plot_speed_attenuation(highlight: str | None = None) -> Figure:
    """Speed of sound against attenuation: the materials against the tissues of Table 1.

    Materials with a range (agar, PVA, paraffin, silicone) are boxes, single
    values are squares; the water-ethanol mixture (no attenuation given) is a
    vertical tick at the bottom; agar-gelatin (no acoustic values given) is
    left out. Tissues of Table 1 are dots; bone, tendon and air lie outside
    the axes (listed in the title).

    Parameters
    ----------
    highlight : str, optional
        A tissue name to mark in red.

    Returns
    -------
    Figure
    """
    fig = _figure(10, 5.2)
    ax = fig.subplots()
    mats = tables.materials()
    offsets = {"magnesium silicate": (-20, 6), "gelatin": (6, -4),
               "evaporated milk": (6, -4)}
    for i, m in mats.iterrows():
        s0, s1 = m["speed_min_m_per_s"], m["speed_max_m_per_s"]
        a0, a1 = m["attenuation_min_db_per_cm_mhz"], m["attenuation_max_db_per_cm_mhz"]
        color = f"C{i % 10}"
        ls = "-" if m["recommended"] else "--"
        if np.isnan(s0):
            continue
        if np.isnan(a0):
            ax.plot([s0, s0], [0, 0.08], color=color, lw=3)
            ax.annotate(m["material"], (s0, 0.08), fontsize=8, color=color, xytext=(3, 2),
                        textcoords="offset points")
            continue
        if s0 == s1 and a0 == a1:
            ax.plot([s0], [a0], "s", color=color, ms=7)
            if m["material"] != "water":          # same point as Table 1's Water, labelled below
                ax.annotate(m["material"], (s0, a0), fontsize=8, color=color,
                            xytext=offsets.get(m["material"], (5, 4)), textcoords="offset points")
        else:
            w, h = max(s1 - s0, 2), max(a1 - a0, 0.02)
            ax.add_patch(Rectangle((s0, a0), w, h, facecolor=color, alpha=0.15, edgecolor="none"))
            ax.add_patch(Rectangle((s0, a0), w, h, fill=False, edgecolor=color, ls=ls, lw=1.5))
            ax.annotate(m["material"] + ("" if m["recommended"] else " (not recommended)"), (s0, a1),
                        fontsize=8, color=color, xytext=(2, 3), textcoords="offset points")
    # paraffin: the recipe (and the planner) use the corrected attenuation of its reference [48]
    par = recipes.get("paraffin").expected
    (ps0, ps1), (pa0, pa1) = par.speed_m_per_s, par.attenuation_db_per_cm_mhz
    ax.add_patch(Rectangle((float(ps0), float(pa0)), float(ps1 - ps0), float(pa1 - pa0), fill=False,
                           hatch="///", edgecolor="0.4", lw=0.8))
    ax.annotate("paraffin, corrected\n(recipe errata)", (float(ps0), float(pa1)), fontsize=7, color="0.3",
                xytext=(-70, 2), textcoords="offset points")
    tis = tables.tissues()
    shown = tis[~tis["tissue"].isin(OFF_AXIS)]
    ax.plot(shown["speed_m_per_s"], shown["attenuation_db_per_cm_mhz"], "o", color="k", ms=5, label="tissues (Table 1)")
    for _, t in shown.iterrows():
        ax.annotate(t["tissue"], (t["speed_m_per_s"], t["attenuation_db_per_cm_mhz"]), fontsize=8,
                    xytext=(4, 3), textcoords="offset points")
    if highlight is not None:
        h = tables.tissue(highlight)
        if h.name in OFF_AXIS:
            ax.text(0.01, 0.98, f"{h.name}: {h['speed_m_per_s']:g} m/s, "
                                f"{h['attenuation_db_per_cm_mhz']:g} dB/(cm MHz) (off the axes)",
                    transform=ax.transAxes, va="top", color="C3")
        else:
            ax.plot([h["speed_m_per_s"]], [h["attenuation_db_per_cm_mhz"]], "o", ms=12, mfc="none",
                    mec="C3", mew=2, label=f"target: {h.name}")
    ax.set(xlim=(1040, 1700), ylim=(0, 2.2), xlabel="speed of sound (m/s)",
           ylabel="attenuation (dB/(cm MHz))",
           title="Materials of sections 3.2-3.10 against the tissues of Table 1")
    ax.text(0.99, 0.98, "off the axes: bone (cortical, trabecular), tendon, air", transform=ax.transAxes,
            ha="right", va="top", fontsize=8, color="0.4")
    ax.legend(fontsize=8, loc="upper left")
    return fig


def plot_table2() -> Figure:
    """Thesis Table 2 as a plot: Young's modulus of the five agar-gelatin gels (with +-).

    The human-tissue moduli the table compares with are shown where given,
    and each row is labelled with its mechanical tissue type.
    """
    t = tables.agar_gelatin()
    x = np.arange(len(t))
    fig = _figure(9, 3.8)
    ax = fig.subplots()
    ax.errorbar(x - 0.06, t["modulus_kpa"], yerr=t["modulus_sd_kpa"], fmt="o-", capsize=4,
                label="agar-gelatin phantom")
    ok = t["human_tissue_kpa"].notna()
    ax.errorbar(x[ok] + 0.06, t.loc[ok, "human_tissue_kpa"], yerr=t.loc[ok, "human_tissue_sd_kpa"], fmt="s",
                capsize=4, color="C3", label="human tissue")
    for xi, (_, r) in zip(x, t.iterrows()):
        ax.annotate(r["mechanical_tissue_type"], (xi, r["modulus_kpa"] + r["modulus_sd_kpa"]), fontsize=8,
                    ha="center", xytext=(0, 6), textcoords="offset points")
    ax.set_xticks(x, [f"{g:g} % / {a:g} %" for g, a in zip(t["gelatin_pct"], t["agar_pct"])])
    ax.set(xlabel="gelatin / agar (per beaker, % w/w)", ylabel="Young's modulus (kPa)", ylim=(0, 160),
           title="Reproduces Table 2 of the source: agar-gelatin phantoms (Dang et al. 2009)")
    ax.legend(fontsize=8, loc="upper left")
    return fig


def ethanol_curves(temp_c: float = 25.0, fractions=np.linspace(0, 0.25, 126)) -> pd.DataFrame:
    """Speed of water-ethanol mixtures vs ethanol fraction, both eq. (7) models.

    Returns
    -------
    pandas.DataFrame
        ``ethanol_fraction``, ``corrected_m_per_s`` (the default model: pure
        water + the regression's excess) and ``thesis_eq7_m_per_s`` (eq. 7 as
        printed), at ``temp_c``.
    """
    e = np.asarray(fractions, dtype=float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        c = ethanol.sound_speed(e, temp_c)
        t = ethanol.sound_speed(e, temp_c, model="thesis-eq7")
    return pd.DataFrame({"ethanol_fraction": e, "corrected_m_per_s": c, "thesis_eq7_m_per_s": t})


def render_ethanol(ethanol_pct: float = 7.2, temp_c: float = 25.0, volume_l: float = 1.0) -> Figure:
    """Eq. (7): mixture speed vs ethanol, the chosen mixture and what to measure out.

    Parameters
    ----------
    ethanol_pct : float, optional
        Ethanol, % v/v of the unmixed liquids (0-100; the curves show 0-25 %).
    temp_c : float, optional
        Mixture temperature in C.
    volume_l : float, optional
        Batch volume in litres, for the amounts in the title.

    Returns
    -------
    Figure
        Both models against the fraction, the validity range (0-15 %, 15-35 C)
        unshaded, tissue speeds of Table 1 as lines; the title gives the speed
        and the ml of ethanol and water.
    """
    e = float(ethanol_pct) / 100
    if not 0 <= e <= 1:
        raise ValueError(f"ethanol_pct must be in [0, 100], got {ethanol_pct!r}")
    cur = ethanol_curves(temp_c)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        c = ethanol.sound_speed(e, temp_c)
        c7 = ethanol.sound_speed(e, temp_c, model="thesis-eq7")
        m = ethanol.mix(volume_l, e, temp_c=temp_c)
    fig = _figure(9.5, 4.2)
    ax = fig.subplots()
    pct = cur["ethanol_fraction"] * 100
    ax.plot(pct, cur["corrected_m_per_s"], "C0", label="corrected (default): water + eq. (7) excess")
    ax.plot(pct, cur["thesis_eq7_m_per_s"], "C1--", label="eq. (7) as printed ('thesis-eq7')")
    ax.axvspan(15, 25, color="0.92", label="outside the validity range")
    for name, ls in (("Soft Tissue", ":"), ("Liver", "-."), ("Breast", (0, (1, 3)))):
        v = float(tables.tissue(name)["speed_m_per_s"])
        ax.axhline(v, color="0.4", ls=ls, lw=0.9)
        ax.text(0.2, v + 1, f"{name} {v:g} m/s", fontsize=7, color="0.3")
    ax.plot([e * 100], [c], "o", color="C3", ms=8)
    ax.plot([e * 100], [c7], "o", color="C1", ms=6)
    ax.set(xlim=(0, 25), xlabel="ethanol (% v/v of the unmixed liquids)", ylabel="speed of sound (m/s)",
           title=f"Eq. (7) at {temp_c:g} °C: {ethanol_pct:g} % → {c:.1f} m/s (as printed: {c7:.1f}); "
                 f"{volume_l:g} l = {m.ethanol_ml:.1f} ml ethanol + {m.water_ml:.1f} ml water")
    ax.legend(fontsize=8, loc="lower right")
    return fig


def make_ethanol_explorer(ethanol_pct: float = 7.2, temp_c: float = 25.0, volume_l: float = 1.0) -> Explorer:
    """Ethanol-fraction, temperature and volume controls bound to :func:`render_ethanol`."""
    import ipywidgets as w

    return Explorer(render=render_ethanol, controls={
        "ethanol_pct": w.FloatSlider(value=ethanol_pct, min=0, max=25, step=0.1, description="ethanol %",
                                     continuous_update=False),
        "temp_c": w.FloatSlider(value=temp_c, min=15, max=35, step=0.5, description="T (°C)",
                                continuous_update=False),
        "volume_l": w.BoundedFloatText(value=volume_l, min=0.05, max=50, step=0.05, description="volume (l)")})


# ---------------------------------------------------------------- planner

PLAN_COLUMNS = ["rank", "recipe", "settings", "speed_min_m_per_s", "speed_max_m_per_s", "speed_unc_m_per_s",
                "attenuation_min_db_per_cm_mhz", "attenuation_max_db_per_cm_mhz", "attenuation_unc_db_per_cm_mhz",
                "distance", "tier", "fits", "flags", "recommended"]
USES = ("needle", "liquid-bath", "any")


def plan_table(tissue: str = "Soft Tissue", volume_l: float = 1.0, temp_c: float = 25.0,
               top: int | None = 8, use: str = "needle") -> pd.DataFrame:
    """The planner's ranking for a tissue of Table 1 as a DataFrame (best first).

    Parameters
    ----------
    tissue : str, optional
        Target tissue (:func:`phantomkit.tables.tissue_names`).
    volume_l : float, optional
        Volume to make, litres.
    temp_c : float, optional
        Phantom temperature (water and water-ethanol; the sheet's use steps), C.
    top : int or None, optional
        Number of rows (None: all).
    use : {"needle", "liquid-bath", "any"}, optional
        What the phantom is for (:func:`phantomkit.plan`).

    Returns
    -------
    pandas.DataFrame
        The columns of :data:`PLAN_COLUMNS` from :meth:`phantomkit.planner.Plan.to_frame`.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        df = plan(tissue, temp_c=temp_c, volume_l=volume_l, use=use).to_frame()[PLAN_COLUMNS]
    return df if top is None else df.head(int(top))


def render_plan(tissue: str = "Soft Tissue", volume_l: float = 1.0, temp_c: float = 25.0,
                top: int = 6, use: str = "needle") -> Report:
    """Widget callback: the plan's verdict, its top candidates and the best one's fabrication sheet.

    Shows the same information as the command line (``phantomkit plan TISSUE --use USE --sheet text``):
    whether anything fits (FEASIBLE / NOT FEASIBLE and why), the recipes not
    suitable for the use, the temperature note, a ranking table with
    uncertainties and flags (UNKNOWN, EXTRAPOLATED, no amounts, NOT
    RECOMMENDED), what is still off, the best candidate's warnings, caveats
    (e.g. that an amount is a straight-line guess) and safety notes (e.g.
    that n-propanol is flammable), and its fabrication sheet at
    ``volume_l`` litres (shopping list, steps with their safety notes, use
    and storage).

    Returns
    -------
    Report
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        p = plan(tissue, temp_c=temp_c, volume_l=volume_l, use=use)
    cands = p.candidates[:int(top)]

    def cell(c, q):
        pr = c.prediction(q)
        if pr is None:
            return ""
        return _planner._fmt_with_unc(pr)

    show = pd.DataFrame({
        "#": [c.rank for c in cands], "recipe": [c.name for c in cands],
        "settings": [(s if len(s) <= 40 else s[:39] + "…") for s in ("; ".join(c.settings) or "as in the source"
                                                                    for c in cands)],
        "speed m/s": [cell(c, "speed_m_per_s") for c in cands],
        "att. dB/(cm MHz)": [cell(c, "attenuation_db_per_cm_mhz") for c in cands],
        "distance": [round(c.distance, 2) for c in cands],
        "flags": [", ".join(c.flags) for c in cands]})
    head = p.to_text(top=0).splitlines()[:3]
    lines = head[:1] + head[1:3] + [""]
    if p.excluded:
        lines += [f"Not suitable for {p.use}: " + "; ".join(f"{n} ({w})" for n, w in p.excluded), ""]
    lines += [f"Note: {n}" for n in p.notes] + ([""] if p.notes else [])
    lines += [show.to_string(index=False) if cands else "(no candidate)", ""]
    if not cands:
        return Report("\n".join(lines))
    best = p.best
    lines += [f"Best: {best.recipe.title}  [{best.status}]",
              "Still off: " + ("; ".join(best.off) if best.off else "nothing (on target)"), ""]
    if best.warnings:
        lines += ["WARNINGS:"] + [f"  ! {x}" for x in best.warnings] + [""]
    if best.caveats:
        lines += ["Caveats:"] + [f"  - {x}" for x in best.caveats] + [""]
    lines.append(str(p.sheet()))
    return Report("\n".join(lines))


def make_planner_explorer(tissue: str = "Soft Tissue", volume_l: float = 1.0, temp_c: float = 25.0,
                          use: str = "needle") -> Explorer:
    """Target-tissue and use dropdowns, volume and temperature bound to :func:`render_plan`."""
    import ipywidgets as w

    return Explorer(render=render_plan, controls={
        "tissue": w.Dropdown(options=tables.tissue_names(), value=tables.tissue(tissue).name,
                             description="tissue"),
        "use": w.Dropdown(options=list(USES), value=use, description="use"),
        "volume_l": w.BoundedFloatText(value=volume_l, min=0.05, max=50, step=0.05, description="volume (l)"),
        "temp_c": w.FloatSlider(value=temp_c, min=15, max=35, step=0.5, description="T (°C)",
                                continuous_update=False)})


# ---------------------------------------------------------------- exercises

EX1 = {"speed_m_per_s": 1550.0, "temp_c": 22.0, "volume_l": 0.75}
EX2 = {"diameter_cm": 10.0, "height_cm": 15.0, "recipe": "agar-gelatin", "agar_g": 20.0, "gelatin_g": 110.0,
       "base_volume_l": 2.0}
EX3 = {"tissue": "Breast", "use": "needle"}




def check_02_1(answer) -> Check:
    """Exercise 1: ml of ethanol for 0.75 l of a 1550 m/s mixture at 22 C.

    The reference is the package's answer (this exercise is "use
    :func:`phantomkit.ethanol.fraction_for_speed`"): the corrected model's
    fraction times 750 ml, about 82.6 ml.
    """
    e = EX1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        frac = float(ethanol.fraction_for_speed(e["speed_m_per_s"], e["temp_c"]))
        frac7 = float(ethanol.fraction_for_speed(e["speed_m_per_s"], e["temp_c"], model="thesis-eq7"))
        frac25 = float(ethanol.fraction_for_speed(e["speed_m_per_s"], 25.0))
    ml = frac * e["volume_l"] * 1000
    if not_answered(answer):
        return Check(False, "no answer yet: set answer_1 to the ethanol volume in ml.")
    a = as_number(answer)
    if a is None:
        return check_number(answer, ml, what="the ethanol volume", unit="ml")
    if near(a, ml):
        return Check(True, f"E = {frac:.4f} (v/v) at {e['temp_c']:g} °C, so {a:.1f} ml ethanol + "
                           f"{e['volume_l'] * 1000 - ml:.0f} ml water for {e['volume_l']:g} l.")
    wrong = [
        (frac, "that is the fraction E; multiply by the volume (750 ml) to get millilitres."),
        (100 * frac, "that is E in percent; the question asks for millilitres of ethanol in 0.75 l."),
        (frac * 1000, "that is for 1 l; the batch is 0.75 l."),
        (frac7 * e["volume_l"] * 1000, "you used eq. (7) as printed (model='thesis-eq7'), which puts pure "
                                       "water 28 m/s too fast at 25 °C (errata E5); use the default "
                                       "corrected model."),
        (frac25 * e["volume_l"] * 1000, "that is the answer at 25 °C; the mixture is at 22 °C (the speed "
                                        "depends on temperature)."),
        (ml / 10, "a factor 10 low: the thesis's '7.2 ml for 7.2 %' slip (errata E5); E x 750 ml."),
        (e["volume_l"] * 1000 - ml, "that is the water; the question asks for the ethanol."),
    ]
    why = first_mistake(a, wrong)
    if why:
        return Check(False, f"{a:.4g}: " + why)
    return check_number(a, ml, what="the ethanol volume", unit="ml",
                        hint="E = ethanol.fraction_for_speed(1550, 22); ethanol = E x 750 ml.")


def check_02_2(answer) -> Check:
    """Exercise 2: grams of agar for a cylindrical mould (10 cm diameter, 15 cm high).

    ``V = pi (5 cm)^2 15 cm = 1.1781 l``; the agar-gelatin recipe uses 20 g agar
    for 2 l, so ``20 g x 1.1781 / 2 = 11.78 g``.
    """
    e = EX2
    v = math.pi * (e["diameter_cm"] / 2) ** 2 * e["height_cm"] / 1000
    expected = e["agar_g"] * v / e["base_volume_l"]
    if not_answered(answer):
        return Check(False, "no answer yet: set answer_2 to the grams of agar.")
    a = as_number(answer)
    if a is None:
        return check_number(answer, expected, what="the agar", unit="g")
    if near(a, expected):
        return Check(True, f"V = π (5 cm)² × 15 cm = {v:.4f} l; 20 g per 2 l → {a:.2f} g agar "
                           f"(recipes.get('agar-gelatin').scale({v:.4f})).")
    v_r = math.pi * e["diameter_cm"] ** 2 * e["height_cm"] / 1000
    wrong = [
        (expected * 2, "a factor 2 high: the source's 20 g agar are for a 2 l batch, not 1 l (or you read "
                       "'2 % agar' as 2 % of the final gel: it is 2 % w/w of beaker B only, errata E10)."),
        (e["gelatin_g"] * v / e["base_volume_l"], "that is the gelatin; the text names the two in swapped "
                                                  "order ('agar and gelatin 11 % and 2 %'), errata E10."),
        (e["agar_g"] * v_r / e["base_volume_l"], "you used the diameter as the radius: r = 5 cm."),
        (e["agar_g"], "that is the source's amount for 2 l, not scaled to the mould."),
        (e["agar_g"] * v * 1000 / e["base_volume_l"], "you scaled by cm³ as if they were litres: "
                                                      "1178 cm³ = 1.178 l."),
    ]
    why = first_mistake(a, wrong)
    if why:
        return Check(False, f"{a:.4g} g: " + why)
    return check_number(a, expected, what="the agar", unit="g",
                        hint="Mould volume V = π r² h in litres; agar = 20 g × V / 2 l.")


def _canonical(name: str) -> str | None:
    try:
        return recipes.get(name).name
    except (ValueError, TypeError):
        return None


def check_02_3(answer) -> Check:
    """Exercise 3: the recipe to make for a breast *needle* phantom.

    The reference comes from the package (the exercise is "use the planner
    and read its answer"): the first candidate of ``plan("breast")``, whose
    default use is a needle phantom (a mouldable gel or solid that holds a
    needle track). That is agar with n-propanol 4.7 % v/v, 1510 m/s, but
    0.21 dB/(cm MHz) short of breast's attenuation: the plan is not
    feasible, and says so. Wrong answers are explained: magnesium silicate
    (thixotropic, not mouldable, section 3.10) and the liquids are not
    suitable; agar-gelatin's speed and attenuation are not known;
    paraffin and silicone have no amounts in the source (and silicone is
    not recommended); the others rank lower.
    """
    if not_answered(answer):
        return Check(False, "no answer yet: set answer_3 to a recipe name, e.g. 'gelatin'.")
    if not isinstance(answer, str):
        return Check(False, f"give the recipe's name as a string (e.g. 'gelatin'), got {type(answer).__name__}.")
    name = _canonical(answer)
    if name is None:
        return Check(False, f"{answer!r} is not a recipe name; names: {', '.join(recipes.names())}.")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        p = plan(EX3["tissue"], use=EX3["use"])
    best = p.best
    if name == best.name:
        return Check(True, f"{name}: rank 1 ({'; '.join(best.settings) or 'as in the source'}), distance "
                           f"{best.distance:.2f}: " + ("; ".join(best.off) or "on target") + ". Note that the plan "
                           f"is {'feasible' if p.feasible else 'NOT feasible'}: {p.verdict}")
    why_excluded = dict(p.excluded)
    if name in why_excluded:
        extra = (" Section 3.10: magnesium silicate is thixotropic (it flows when agitated) and 'not suitable for "
                 "mold applications'." if name == "magnesium-silicate" else "")
        return Check(False, f"{name} is not suitable for a needle phantom: {why_excluded[name]}.{extra}")
    mine = [c for c in p.candidates if c.name == name]
    if not mine:
        return Check(False, f"{name} is not among the planner's candidates for breast (the planner does not rank "
                            "the evaporated-milk base or the cancerous inclusion).")
    c = mine[0]
    why = "; ".join(c.off) if c.off else "on target"
    extra = ""
    if c.unknown:
        extra += f" The source gives no {' or '.join(c.unknown)} for it: it ranks after every recipe with data."
    if not c.recipe.fabrication_ready:
        extra += " The source gives no amounts for it: it cannot be made from the source."
    if not c.recommended:
        extra += " It is also NOT RECOMMENDED by the source."
    return Check(False, f"{name} ranks {c.rank} (distance {c.distance:.2f}; the first candidate, {best.name}, has "
                        f"{best.distance:.2f}): {why}.{extra}")
