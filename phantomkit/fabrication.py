"""A printable fabrication sheet for a phantom recipe or a plan's candidate.

:func:`fabrication_sheet` turns a :class:`phantomkit.recipes.Recipe`
(scaled to the mould volume, e.g. ``plan(...).best.recipe``) into what a lab
needs on the bench:

- the **shopping list**: every ingredient once, with the mass (g) of every
  solid and the volume (ml) of every liquid -- and the mass of the liquids
  whose density is known, for weighing -- what to buy where the grade or
  concentration matters (gelatin Bloom, preservative concentrations, which
  the source does not state), and the ingredients the source gives no
  amount for;
- the **equipment**;
- the **ordered steps** with temperatures and times: mould preparation, the
  source's steps (each with its safety notes), degassing before pouring
  (under vacuum where no alcohol would boil off, otherwise resting), setting
  and cooling, then bringing the phantom to its use temperature and
  checking its speed (and attenuation) in the water tank, the method of
  notebook 01 (thesis eqs. 1 and 2);
- **when it can be used** (the timed steps added up) and **how long it
  keeps**, and how to store it;
- the **safety notes** of its chemicals (flammable n-propanol and ethanol,
  formalin, thimerosal, the preservatives, graphite dust, hot wax) and the
  general ones, flagged as this toolkit's advice (the source gives none);
- for a plan's candidate: the target, the verdict of the plan and the
  predictions with their uncertainties, warnings and caveats.

:class:`FabricationSheet` prints as text (``str``), Markdown
(:meth:`FabricationSheet.to_markdown`), HTML (:meth:`FabricationSheet.to_html`,
a self-contained printable page) and a JSON-ready dict
(:meth:`FabricationSheet.to_dict`). The steps and amounts not from the
source are marked "[not in the source]".
"""

from __future__ import annotations

import html as _html
from dataclasses import asdict, dataclass
from fractions import Fraction

from phantomkit import recipes as _recipes
from phantomkit._validate import as_array, normalize_key
from phantomkit.recipes import Recipe, Step

__all__ = ["SheetItem", "SheetStep", "FabricationSheet", "fabrication_sheet"]

_ALCOHOLS = ("n propanol", "ethanol")  # normalised names (normalize_key)


@dataclass(frozen=True)
class SheetItem:
    """One line of the shopping list.

    Attributes
    ----------
    name : str
        What to buy or measure.
    amount : float or None
        Total amount in ``unit`` (None: the source gives none).
    unit : str
        ``"g"``, ``"ml"``, or a unit that says what it is per.
    display : str
        Rounded amount with unit (``"220 g"``).
    mass_g : float or None
        Mass to weigh, g: the amount of a solid; for a liquid of known
        density, its volume times that density (20 °C).
    volume_ml : float or None
        Volume to measure, ml (liquids).
    buy : str
        What to buy where it matters (grade, concentration).
    note : str
        Remarks (basis, not stated in the source, per beaker ...).
    from_source : bool
        False for amounts this toolkit supplies.
    """

    name: str
    amount: float | None
    unit: str
    display: str
    mass_g: float | None
    volume_ml: float | None
    buy: str = ""
    note: str = ""
    from_source: bool = True


@dataclass(frozen=True)
class SheetStep:
    """One step of the sheet.

    Attributes
    ----------
    number : int
        1, 2, ...
    text : str
        The instruction.
    temp_c : float or None
        Temperature of the step, °C.
    duration_min : float, (float, float) or None
        Time in minutes (a minimum, or a range).
    stage : str
        ``"mould"``, ``"make"``, ``"degas"``, ``"set"``, ``"use"`` or ``"check"``.
    from_source : bool
        False for steps this toolkit adds.
    safety : tuple of str
        Safety notes for the step.
    """

    number: int
    text: str
    temp_c: float | None
    duration_min: float | tuple | None
    stage: str
    from_source: bool
    safety: tuple[str, ...] = ()


@dataclass(frozen=True)
class FabricationSheet:
    """Everything needed to make one phantom (see the module notes).

    Attributes
    ----------
    title, recipe : str
        The recipe's title and name.
    volume_l : float
        Batch volume, litres (the mould volume).
    use_temp_c : float
        Temperature the phantom is used (and checked) at, °C.
    form : str
        Physical form and use, in words.
    target : str or None
        The plan's target, where the sheet comes from a plan.
    verdict : str or None
        The plan's verdict (feasible or what is missed).
    predictions : tuple of str
        Predicted properties with uncertainty and basis.
    items : tuple of SheetItem
        The shopping list.
    missing : tuple of str
        Ingredients the source gives no amount for.
    fabrication_ready : bool
        False when ``missing`` is not empty.
    equipment : tuple of str
    steps : tuple of SheetStep
    ready_after_h : float
        Hours until the phantom can be used: the timed steps added up
        (minimum times), before warming it to ``use_temp_c``.
    keeps : str
        How long it keeps (the source's words), and ``keeps_days`` where the
        source gives a duration.
    keeps_days : float or None
    storage : str
        How to store it between uses.
    safety : tuple of str
        Safety notes of the chemicals, then the general ones.
    warnings, caveats : tuple of str
        From the plan (additive limits; assumptions, extrapolations,
        temperature), or the recipe's own.
    """

    title: str
    recipe: str
    volume_l: float
    use_temp_c: float
    form: str
    target: str | None
    verdict: str | None
    predictions: tuple[str, ...]
    items: tuple[SheetItem, ...]
    missing: tuple[str, ...]
    fabrication_ready: bool
    equipment: tuple[str, ...]
    steps: tuple[SheetStep, ...]
    ready_after_h: float
    keeps: str
    keeps_days: float | None
    storage: str
    safety: tuple[str, ...]
    warnings: tuple[str, ...] = ()
    caveats: tuple[str, ...] = ()

    # -- output ------------------------------------------------------------
    def to_dict(self) -> dict:
        """A JSON-ready dict (all fields; steps and items as dicts, tuples as lists)."""
        return _plain(asdict(self))

    def _sections(self):
        """(heading, lines) pairs shared by the text, Markdown and HTML forms."""
        head = [f"Recipe: {self.recipe}, {_fmt_l(self.volume_l)}; used at {self.use_temp_c:g} °C",
                f"Form: {self.form}"]
        if self.target:
            head.append(f"Target: {self.target}")
        if self.verdict:
            head.append(f"Plan: {self.verdict}")
        if not self.fabrication_ready:
            head.append("NOT FABRICATION-READY: the source gives no amounts for " + ", ".join(self.missing) + ".")
        out = [("", head)]
        if self.predictions:
            out.append(("Expected properties", list(self.predictions)))
        if self.warnings:
            out.append(("Warnings", list(self.warnings)))
        shop = []
        for it in self.items:
            parts = [f"{it.display} {it.name}"]
            extra = []
            if it.unit.startswith("ml") and it.mass_g is not None:
                extra.append(f"= {it.mass_g:.1f} g")
            if not it.from_source:
                extra.append("[not from the source]")
            if extra:
                parts.append(" ".join(extra))
            line = " ".join(parts)
            if it.buy:
                line += f" -- buy: {it.buy}"
            if it.note:
                line += f" ({it.note})"
            shop.append(line)
        out.append(("Shopping list", shop or ["(no ingredients given by the source)"]))
        out.append(("Equipment", list(self.equipment)))
        steps = []
        for s in self.steps:
            meta = []
            if s.temp_c is not None:
                meta.append(f"{s.temp_c:g} °C")
            if s.duration_min is not None:
                meta.append(_fmt_duration(s.duration_min))
            line = f"{s.number}. {s.text}" + (f" [{', '.join(meta)}]" if meta else "")
            if not s.from_source:
                line += " [not in the source]"
            steps.append((line, s.safety))
        out.append(("Steps", steps))
        out.append(("Use and storage", [f"Ready after: at least {_fmt_hours(self.ready_after_h)} (the timed steps "
                                        f"added up), then the time to reach {self.use_temp_c:g} °C.",
                                        f"Keeps: {self.keeps}", f"Storage: {self.storage}"]))
        out.append(("Safety (this toolkit's advice; the source gives none)", list(self.safety)))
        if self.caveats:
            out.append(("Caveats", list(self.caveats)))
        return out

    def __str__(self) -> str:
        head = f"Fabrication sheet: {self.title} ({_fmt_l(self.volume_l)})"
        lines = [head, "=" * min(100, len(head))]
        for heading, body in self._sections():
            if heading:
                lines += ["", heading + ":"]
            for item in body:
                if isinstance(item, tuple):
                    text, safety = item
                    lines.append(f"  {text}")
                    lines += [f"       ! {x}" for x in safety]
                else:
                    lines.append(f"  {item}" if heading else item)
        return "\n".join(lines)

    def to_markdown(self) -> str:
        """The sheet as Markdown (headings, lists, numbered steps with their safety notes)."""
        lines = [f"# Fabrication sheet: {self.title} ({_fmt_l(self.volume_l)})", ""]
        for heading, body in self._sections():
            if heading:
                lines += [f"## {heading}", ""]
            for item in body:
                if isinstance(item, tuple):
                    text, safety = item
                    lines.append(text)
                    lines += [f"   - ⚠ {x}" for x in safety]
                else:
                    lines.append(f"- {item}" if heading else f"**{item}**  " if item.startswith("NOT FAB")
                                 else f"{item}  ")
            lines.append("")
        return "\n".join(lines).rstrip() + "\n"

    def to_html(self) -> str:
        """The sheet as a self-contained, printable HTML page."""
        e = _html.escape
        parts = ["<!DOCTYPE html>", "<html><head><meta charset='utf-8'>",
                 f"<title>Fabrication sheet: {e(self.title)}</title>",
                 "<style>body{font-family:sans-serif;max-width:52em;margin:2em auto;line-height:1.35}"
                 "h1{font-size:1.4em}h2{font-size:1.1em;border-bottom:1px solid #999}"
                 ".safety{color:#a00;font-size:.92em}.warn{color:#a00;font-weight:bold}"
                 "@media print{body{margin:1cm}}</style></head><body>",
                 f"<h1>Fabrication sheet: {e(self.title)} ({e(_fmt_l(self.volume_l))})</h1>"]
        for heading, body in self._sections():
            if heading:
                parts.append(f"<h2>{e(heading)}</h2>")
            if heading == "Steps":
                parts.append("<ol>")
                for text, safety in body:
                    text = text.split(". ", 1)[1] if ". " in text else text
                    parts.append(f"<li>{e(text)}" + "".join(f"<div class='safety'>&#9888; {e(x)}</div>"
                                                            for x in safety) + "</li>")
                parts.append("</ol>")
            elif heading:
                parts.append("<ul>" + "".join(f"<li>{e(x)}</li>" for x in body) + "</ul>")
            else:
                parts += [f"<p class='warn'>{e(x)}</p>" if x.startswith("NOT FAB") else f"<p>{e(x)}</p>"
                          for x in body]
        parts.append("</body></html>")
        return "\n".join(parts) + "\n"

    def _repr_html_(self) -> str:  # notebooks
        body = self.to_html()
        return body[body.index("<h1>"):body.index("</body>")]


# --------------------------------------------------------------------------
def fabrication_sheet(recipe: Recipe, *, use_temp_c=25.0, candidate=None, plan=None) -> FabricationSheet:
    """The fabrication sheet of a recipe at its current volume.

    Parameters
    ----------
    recipe : phantomkit.recipes.Recipe
        The recipe, scaled to the mould volume (``recipes.get("agar").scale(1.5)``,
        or ``plan(...).best.recipe``).
    use_temp_c : float, optional
        Temperature the phantom is used and checked at, °C (0-100; default 25).
    candidate : phantomkit.planner.Candidate, optional
        The plan's candidate for this recipe: adds its predictions (with
        uncertainties), warnings and caveats.
    plan : phantomkit.planner.Plan, optional
        The plan: adds its target and verdict.

    Returns
    -------
    FabricationSheet

    Raises
    ------
    TypeError
        ``recipe`` is not a Recipe.
    ValueError
        ``use_temp_c`` outside 0-100 °C.

    Examples
    --------
    >>> from phantomkit import recipes
    >>> sheet = fabrication_sheet(recipes.get("gelatin").scale(2))
    >>> [it.display for it in sheet.items if it.name == "gelatin"]
    ['160 g']
    >>> sheet.to_markdown().startswith("# Fabrication sheet")
    True
    """
    if not isinstance(recipe, Recipe):
        raise TypeError(f"recipe must be a phantomkit.recipes.Recipe, got {type(recipe).__name__}")
    t_use = float(as_array(use_temp_c, "use_temp_c", "C"))
    if not 0.0 <= t_use <= 100.0:
        raise ValueError(f"use_temp_c must lie in [0, 100] (in C), got {t_use:g}")
    form = recipe.form
    items = _items(recipe)
    steps = _steps(recipe, t_use, candidate)
    ready_min = 0.0
    for s in steps:
        d = s.duration_min
        if d is not None:
            ready_min += d[0] if isinstance(d, tuple) else d
    hazards = [str(n) for n in recipe.safety() if n.hazardous]
    safety = tuple(hazards) + _recipes.general_safety()
    if candidate is not None:
        predictions = tuple(str(p) for p in candidate.predictions)
        warnings_ = tuple(candidate.warnings)
        caveats = tuple(candidate.caveats)
    else:
        predictions = _recipe_predictions(recipe)
        warnings_ = ()
        caveats = tuple(f"extrapolated beyond the source's data: {x}" for x in recipe.expected.extrapolated)
        if recipe.expected.design_target:
            caveats += ("the expected values are the source's design target, not a measurement",)
        if not recipe.recommended:
            caveats += (recipe.recommendation,)
    keeps = recipe.shelf_life or "not stated in the source"
    return FabricationSheet(
        title=recipe.title, recipe=recipe.name, volume_l=float(recipe.volume_l), use_temp_c=t_use,
        form=form.describe() if form else "not stated", target=None if plan is None else str(plan.target),
        verdict=None if plan is None else (("feasible: " if plan.feasible else "not feasible: ") + plan.verdict),
        predictions=predictions, items=items, missing=recipe.missing_amounts(),
        fabrication_ready=recipe.fabrication_ready, equipment=_equipment(recipe, steps), steps=steps,
        ready_after_h=ready_min / 60.0, keeps=keeps, keeps_days=None if form is None else form.shelf_life_days,
        storage=_storage(recipe), safety=safety, warnings=warnings_, caveats=caveats)


# --------------------------------------------------------------------------
def _items(recipe: Recipe) -> tuple[SheetItem, ...]:
    agg: dict[tuple, dict] = {}
    for i in recipe.ingredients:
        if i.intermediate:
            continue
        k = (normalize_key(i.name), i.unit)
        e = agg.setdefault(k, {"name": i.name, "unit": i.unit, "total": Fraction(0), "none": False,
                               "from_source": True, "notes": [], "parts": []})
        if i.amount is None:
            e["none"] = True
        else:
            e["total"] += i.amount
            e["parts"].append(i)
        e["from_source"] &= i.from_source
        for x in (i.basis, i.note):
            if x and x not in e["notes"]:
                e["notes"].append(x)
    out = []
    for e in agg.values():
        amount = None if e["none"] else e["total"]
        unit = e["unit"]
        rec = _recipes._chemical_record(e["name"]) or {}
        mass = vol = None
        if amount is not None:
            if unit == "g":
                mass = float(amount)
            elif unit == "ml":
                vol = float(amount)
                if rec.get("density_g_per_ml"):
                    mass = vol * float(rec["density_g_per_ml"])
        note = "; ".join(e["notes"])
        if len(e["parts"]) > 1:
            note = " + ".join(f"{p.display()} {p.group or 'main'}" for p in e["parts"]) + ("; " + note if note else "")
        out.append(SheetItem(name=e["name"], amount=None if amount is None else float(amount), unit=unit,
                             display=_recipes._fmt_amount(amount, unit), mass_g=mass, volume_ml=vol,
                             buy=rec.get("buy", ""), note=note, from_source=e["from_source"]))
    return tuple(out)


def _has_alcohol(recipe: Recipe) -> bool:
    return any(any(a in normalize_key(i.name) for a in _ALCOHOLS) and (i.amount is None or i.amount > 0)
               for i in recipe.ingredients)


def _pour_index(steps: tuple[Step, ...]) -> int | None:
    for k, s in enumerate(steps):
        if s.key in ("pour", "mould") or s.text.lower().startswith("pour"):
            return k
    for k, s in enumerate(steps):
        if s.key == "freeze":
            return k
    return None


def _steps(recipe: Recipe, t_use: float, candidate) -> tuple[SheetStep, ...]:
    form = recipe.form
    mouldable = bool(form and form.mouldable)
    liquid = bool(form and form.state == "liquid")
    raw: list[tuple] = []  # (text, temp, duration, stage, from_source, safety)
    if mouldable:
        raw.append((f"Prepare the mould (the source pours into a polyurethane mould or a plastic container): "
                    f"clean and dry, watertight, standing level, at room temperature. The amounts below fill "
                    f"{_fmt_l(float(recipe.volume_l))}; make about 10 % more for what stays in the beakers (plan "
                    f"with a larger volume).", None, None, "mould", False, ()))
    pour = _pour_index(recipe.steps)
    set_keys = ("fridge", "freeze", "thaw", "repeat", "mould", "cacl2", "rest")
    for k, s in enumerate(recipe.steps):
        if k == pour and mouldable:
            raw.append(_degas_step(recipe))
        stage = "set" if s.key in set_keys else "make"
        raw.append((s.text, s.temp_c, s.duration_min, stage, s.from_source, s.safety))
    if not recipe.steps:
        raw.append(("The source gives no procedure for this recipe.", None, None, "make", True, ()))
    speed = None if candidate is None else candidate.prediction("speed_m_per_s")
    att = None if candidate is None else candidate.prediction("attenuation_db_per_cm_mhz")
    if mouldable:
        raw.append((f"Before use, let the phantom reach its use temperature, {t_use:g} °C, in its mould and covered "
                    f"(so that it does not dry out); check with a thermometer in a sample of the same batch or in "
                    f"the coupling water.", t_use, None, "use", False, ()))
        sample = "cast a sample of known thickness (e.g. 10-20 mm) from the same batch, wrapped in cling film"
    elif liquid:
        raw.append((f"Before use, bring the liquid to its use temperature, {t_use:g} °C, and measure its "
                    f"temperature with a digital thermometer.", t_use, None, "use", False, ()))
        sample = "fill a sample cell of known thickness (e.g. 10-20 mm) with the liquid"
    else:
        sample = None
    if sample is not None:
        known = [str(p) for p in (speed, att) if p is not None and p.value is not None]
        pred = f" The plan predicts {' and '.join(known)}." if known else ""
        raw.append((f"Check it in the water tank (notebook 01, thesis eqs. 1 and 2): {sample}; measure the delay "
                    f"against water at {t_use:g} °C and compute the speed with `phantomkit tank speed --delay-us "
                    f"DT --thickness-mm D --water-temp-c {t_use:g}`, and the attenuation with `phantomkit tank "
                    f"attenuation --ratio A_OVER_A0 --thickness-mm D --kind amplitude --frequency-mhz F`.{pred} "
                    f"Record the measured values on the label.", t_use, None, "check", False, ()))
    return tuple(SheetStep(number=n, text=t, temp_c=tc, duration_min=d, stage=st, from_source=fs, safety=tuple(sf))
                 for n, (t, tc, d, st, fs, sf) in enumerate(raw, 1))


def _degas_step(recipe: Recipe) -> tuple:
    if _has_alcohol(recipe):
        return ("Do not degas under vacuum: the solution holds n-propanol (or ethanol), which boils off under "
                "vacuum and lowers the speed of sound. Degas by resting instead (the source's rest after pouring, "
                "longer if needed), keep it covered, and skim the bubbles off the surface.", None, None, "degas",
                False, ())
    return ("Degas before pouring: put the beaker in a vacuum desiccator and pump down (about 10-20 kPa absolute) "
            "for 10-15 min, until no more bubbles rise; release slowly, keep the solution warm enough to stay "
            "liquid, and skim the foam off. Without a vacuum pump, rest it 15-30 min as the source does.",
            None, (10.0, 15.0), "degas", False, ())


def _equipment(recipe: Recipe, steps) -> tuple[str, ...]:
    temps = [s.temp_c for s in recipe.steps if s.temp_c is not None]
    out = []
    if any(t >= 30 for t in temps):
        out.append("electric stirring hot plate with a magnetic stirrer (no open flame, no gas burner)")
    out.append("digital thermometer (0-100 °C)")
    out.append("balance (0.1 g; 0.01 g for small amounts) and graduated cylinders or pipettes")
    groups = {i.group for i in recipe.ingredients if i.group}
    n = max(1, sum(1 for g in groups if "beaker" in g))
    out.append(f"{n} heat-resistant beaker(s) with watch-glass covers" if n > 1 else
               "heat-resistant beaker with a watch-glass cover")
    if recipe.form is not None and recipe.form.mouldable:
        out.append("the mould (polyurethane or plastic), and cling film")
    if any(s.stage == "degas" and "vacuum desiccator" in s.text for s in steps):
        out.append("vacuum desiccator and pump (optional, for degassing)")
    texts = " ".join(s.text.lower() for s in recipe.steps)
    if "refrigerat" in texts or "fridge" in texts:
        out.append("refrigerator (about 4 °C)")
    if "freeze" in texts:
        out.append("freezer (-20 °C) with a timer")
    if any(n.key in ("n-propanol", "ethanol", "formalin") for n in recipe.safety()):
        out.append("fume hood (or a well-ventilated place away from the hot plate)")
    out.append("lab coat, goggles, nitrile gloves, heat-resistant gloves")
    out.append("water tank with transducer and reference (notebook 01), for the check")
    return tuple(out)


def _storage(recipe: Recipe) -> str:
    form = recipe.form
    if form is None:
        return "not stated"
    if form.state == "gel":
        return ("covered (a lid or cling film) in the refrigerator at about 4 °C between uses: gels dry out in air "
                "after demoulding, which changes their acoustic properties (section 3.3); bring it back to the use "
                "temperature before imaging")
    if form.state == "liquid":
        return "in a closed container (alcohols evaporate); mix before use"
    return "covered, at room temperature, away from heat"


def _recipe_predictions(recipe: Recipe) -> tuple[str, ...]:
    from phantomkit.planner import UNCERTAINTY, _LABEL, _UNIT, _fmt, _fmt_pred

    exp = recipe.expected
    out = []
    for q in ("speed_m_per_s", "attenuation_db_per_cm_mhz", "elasticity_kpa"):
        v = getattr(exp, q)
        if v is None:
            out.append(f"{_LABEL[q]} not known (the source gives no value)")
            continue
        basis = exp.basis(q) or "source"
        unc = exp.uncertainty_of(q)
        if unc is None and not isinstance(v, tuple) and basis in UNCERTAINTY:
            a, r = UNCERTAINTY[basis][q]
            unc = max(a, r * abs(float(v)))
        pm = "" if unc is None or isinstance(v, tuple) else f" ± {_fmt(unc, q)}"
        out.append(f"{_LABEL[q]} {_fmt_pred(v, q)}{pm} {_UNIT[q]} ({basis})")
    return tuple(out)


def _plain(obj):
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


def _fmt_l(v: float) -> str:
    return f"{v:g} l"


def _fmt_duration(d) -> str:
    def one(m):
        return f"{m / 60:g} h" if m >= 60 and m % 60 == 0 else (f"{m / 60:.1f} h" if m >= 120 else f"{m:g} min")
    if isinstance(d, tuple):
        lo, hi = d
        if lo >= 60 and hi >= 60:
            return f"{lo / 60:g}-{hi / 60:g} h"
        return f"{lo:g}-{hi:g} min"
    return "at least " + one(d) if d >= 60 else one(d)


def _fmt_hours(h: float) -> str:
    if h < 1:
        return f"{h * 60:.0f} min"
    return f"{h:.1f} h" if h % 1 else f"{h:g} h"
