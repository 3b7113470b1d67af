"""Propose a phantom recipe for a target tissue and a use (thesis chapter III).

:func:`plan` ranks the phantom recipes of :mod:`phantomkit.recipes` against
a target -- a tissue of thesis Table 1 (``tables.tissue``) or explicit
values -- after tuning each recipe with the levers the source gives, and
scales the candidates to the volume wanted. It answers four questions, in
this order:

1. **Is the recipe suitable for the use?** Each recipe carries its physical
   form (:class:`phantomkit.recipes.Form`, thesis chapter III). ``use``
   selects what the phantom is for: ``"needle"`` (default; a needle-insertion
   phantom, i.e. a mouldable gel or solid that holds a needle track:
   gelatin, agar, agar-gelatin, solid evaporated milk, PVA, paraffin,
   silicone), ``"liquid-bath"`` (a liquid test medium in a container: water,
   water-ethanol, liquid evaporated milk) or ``"any"``. Unsuitable recipes
   are not ranked; :attr:`Plan.excluded` says why (magnesium silicate:
   thixotropic, "not suitable for mold applications", section 3.10).
2. **Does the source have data for it?** Candidates are ranked in three
   tiers (:attr:`Candidate.tier`):

   0. every target quantity predicted from the source's data (a reported
      value, a range, a design target, a straight line between two of the
      source's points, or the water models) and every amount given;
   1. some target quantity unknown (the source gives no value) or
      extrapolated beyond the source's data -- listed after every
      candidate with data, and marked;
   2. the source gives no amounts (paraffin, silicone, magnesium silicate):
      it cannot be made from the source.

   Within tier 1, candidates with data for the quantities given explicitly
   (``elasticity_kpa=33``) come before those without, then fewer unknown
   quantities first.
3. **How far off is it?** Within a tier, by the normalised distance

   ::

       distance = sqrt( sum_q (error_q / scale_q)^2  +  n_unknown * UNKNOWN_PENALTY^2
                        +  n_extrapolated * UNKNOWN_PENALTY^2 )

   with ``SCALES`` = 10 m/s, 0.1 dB/(cm MHz) and 10 kPa, ``error_q`` the
   predicted minus the target value (for a predicted range, the distance
   from the target to the range, 0 inside it) and ``UNKNOWN_PENALTY`` = 3:
   an unknown quantity counts like an error of three scale units, and an
   extrapolated one adds the same to its error, so that the distance never
   reads 0 for a guess. (Not an equation of the source.)
4. **Does anything fit?** A candidate *fits* (:attr:`Candidate.fits`) when
   it is in tier 0 and every target quantity lies within the tolerance
   :data:`TOLERANCE` (a predicted range must lie within it as a whole: the
   source gives no amounts to land on a point inside it). :attr:`Plan.feasible`
   is True when one does; :attr:`Plan.verdict` says so first -- or that
   nothing fits, and what the closest candidate misses ("No recipe of the
   source reaches attenuation 1.09 dB/(cm MHz) ...").

Tolerance and uncertainty
-------------------------
:data:`TOLERANCE`: speed +-15 m/s (1 %, about three times the 0.3 %
spread of speed measurements between laboratories, Madsen et al. 1986,
J. Ultrasound Med. 5:569), attenuation +-20 % of the target (the spread of
attenuation measurements between those laboratories; at least 0.02
dB/(cm MHz)), Young's modulus +-20 % (at least 2 kPa). ``plan(...,
tolerance={...})`` overrides them (absolute values in the quantity's unit).

Every prediction carries an uncertainty (:class:`Prediction`), from its
basis (:attr:`phantomkit.recipes.Expected.provenance`): the source's
standard deviation where it gives one (Table 2), the model's for water
(+-0.5 C of temperature) and water-ethanol (+-10 m/s, the recipe's note),
half the range for a range, and otherwise :data:`UNCERTAINTY` -- an
assumption of this toolkit, since the source gives none: +-10 m/s and
+-20 % for a value the source reports (the interlaboratory spread of
attenuation, with room for batch-to-batch variation of the speed), +-15 m/s
and +-30 % on a straight line between the source's points, +-20 m/s and
+-40 % for a design target. An extrapolated value has no bounded
uncertainty (None). Measure the phantom in the water tank before relying
on any of them (the fabrication sheet's last step).

Tuning (where the source gives the lever)
-----------------------------------------
- water and water-ethanol are evaluated at ``temp_c``; the water-ethanol
  ethanol fraction is solved for the target speed with
  :func:`phantomkit.ethanol.fraction_for_speed` (rising branch). A target
  below pure water's speed would need no ethanol: the mixture is then pure
  water, listed once (as water). Above the mixture's maximum, the fraction
  of the maximum (:func:`phantomkit.ethanol.peak_fraction`).
- gelatin: n-propanol for the speed (1520 m/s + ~5 m/s per 1 % v/v, up to
  26 % = 1650 m/s [41]); Metamucil or graphite for the attenuation, each a
  separate candidate, linear in the amount between 0.12 dB/(cm MHz) at none
  and the source's value (0.54 at 4 % Metamucil [40]; 0.54 at 0.073 g/cm^3
  graphite [41]) -- the straight lines are an assumption of this toolkit.
- agar: n-propanol for the speed, +5 m/s per 1 % around the recipe's
  10.7 % = 1540 m/s, kept within agar's 1498-1600 m/s (assumption; the
  source gives the slope for gelatin only).
- agar-gelatin: for an elasticity target, the composition is read off thesis
  Table 2 by walking its rows in order and interpolating the modulus
  linearly between consecutive rows (:func:`phantomkit.recipes.table2_compositions`);
  where several compositions give the target, the one closest to a
  measured row wins. Percentages are per beaker (docs/errata.md).
- PVA: number of freeze-thaw cycles (1-4) and 0.8 % enamel paint, from the
  source's table of attenuations.
- magnesium silicate: n-propanol, magnesium or tetrasodium pyrophosphate for
  the speed (alternatives, linear up to the source's amount = 1520 m/s),
  graphite for the attenuation (0.52 at 5 g per 100 g).
- silicone: its additives (40 % silicone oil, 33 % glycerol) as given;
  ranked but flagged NOT RECOMMENDED (thesis 3.9).
- the others (evaporated-milk phantoms, paraffin) at their fixed or ranged
  properties. The evaporated-milk base (an ingredient) and the cancerous
  inclusion (agar-gelatin is tuned instead) are not ranked.

Additive limits
---------------
An additive amount beyond the largest the source (or its reference)
measured -- graphite above 0.073 g/cm^3 in gelatin (the source's only data
point; 1.45 dB/(cm MHz) is graphite's maximum, without its amount), graphite
above 5 g per 100 g of magnesium silicate -- is extrapolated along the
straight line. Such a candidate carries a warning (:attr:`Candidate.warnings`:
how many times the measured amount it is), ranks in tier 1, and comes with
a *bounded alternative*: the same recipe with the additive held at the
source's largest measured amount, ranked on its own.

Temperature
-----------
The source gives no temperature dependence for any gel or solid phantom;
their values are the source's (room-temperature) values, and ``temp_c``
does not change them. The plan says so (:attr:`Plan.notes`, and a caveat on
each such candidate); the reference of the gelatin figures ([41]; Madsen et
al. 1978, Med. Phys. 5:391, whose figures match it) reports that the
properties "change little over the range of room temperatures". ``temp_c``
is used for water and water-ethanol (modelled), and for the last steps of
the fabrication sheet: bring the phantom to ``temp_c`` and measure its
speed in the water tank at that temperature (notebook 01's method).

Each candidate's ``off`` lists in plain words what is still off and in which
direction (``"attenuation 0.52 dB/(cm MHz) below target (0.02 vs 0.54)"``);
``caveats`` lists assumptions, extrapolations, ranges and model warnings;
``warnings`` the additive limits.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from fractions import Fraction

import numpy as np
import pandas as pd

from phantomkit import recipes as _recipes
from phantomkit._validate import ValidityWarning, choice, in_range, positive
from phantomkit.recipes import Recipe

__all__ = ["SCALES", "UNKNOWN_PENALTY", "TOLERANCE", "UNCERTAINTY", "USES", "Target", "Prediction", "Candidate",
           "Plan", "plan"]

#: Normalisation of each error in the distance (value of one "unit").
SCALES = {"speed_m_per_s": 10.0, "attenuation_db_per_cm_mhz": 0.1, "elasticity_kpa": 10.0}
#: Contribution of a quantity the recipe has no value for, in scale units
#: (also added to an extrapolated quantity's error).
UNKNOWN_PENALTY = 3.0
#: What the phantom is for: a needle-insertion phantom (a mouldable gel or
#: solid that holds a needle track), a liquid test medium, or anything.
USES = ("needle", "liquid-bath", "any")
#: Tolerance within which a target quantity counts as reached:
#: ``(absolute, relative, floor)`` -> ``max(absolute, relative * |target|, floor)``
#: in the quantity's unit (see the module notes).
TOLERANCE = {"speed_m_per_s": (15.0, 0.0, 0.0),
             "attenuation_db_per_cm_mhz": (0.0, 0.20, 0.02),
             "elasticity_kpa": (0.0, 0.20, 2.0)}
#: Uncertainty of a prediction by its basis where neither the source nor
#: the model gives one: ``(absolute, relative)`` -> ``max(absolute,
#: relative * |value|)``. An assumption of this toolkit (module notes).
UNCERTAINTY = {
    "source": {"speed_m_per_s": (10.0, 0.0), "attenuation_db_per_cm_mhz": (0.0, 0.20),
               "elasticity_kpa": (0.0, 0.10)},
    "interpolated": {"speed_m_per_s": (15.0, 0.0), "attenuation_db_per_cm_mhz": (0.0, 0.30),
                     "elasticity_kpa": (0.0, 0.20)},
    "design target": {"speed_m_per_s": (20.0, 0.0), "attenuation_db_per_cm_mhz": (0.0, 0.40),
                      "elasticity_kpa": (0.0, 0.40)},
    "model": {"speed_m_per_s": (10.0, 0.0), "attenuation_db_per_cm_mhz": (0.0, 0.20),
              "elasticity_kpa": (0.0, 0.20)},
    "physics": {"speed_m_per_s": (0.0, 0.0), "attenuation_db_per_cm_mhz": (0.0, 0.0),
                "elasticity_kpa": (0.0, 0.0)},
}

_LABEL = {"speed_m_per_s": "speed", "attenuation_db_per_cm_mhz": "attenuation", "elasticity_kpa": "elasticity"}
_UNIT = {"speed_m_per_s": "m/s", "attenuation_db_per_cm_mhz": "dB/(cm MHz)", "elasticity_kpa": "kPa"}
_DEC = {"speed_m_per_s": 0, "elasticity_kpa": 0}
#: An error smaller than this many scale units is not reported as "off".
_OFF_THRESHOLD = 0.1
_USE_TEXT = {"needle": "a needle phantom (a mouldable gel or solid that holds a needle track)",
             "liquid-bath": "a liquid test medium (a bath in a container)",
             "any": "any use"}
_TIER_TEXT = {0: "data for every target quantity",
              1: "some target quantity unknown or extrapolated",
              2: "no amounts in the source"}
_ROOM_C = (18.0, 26.0)


# --------------------------------------------------------------------------
@dataclass(frozen=True)
class Target:
    """What the phantom should mimic.

    Attributes
    ----------
    tissue : str or None
        Tissue of thesis Table 1 (as printed), if one was named.
    speed_m_per_s, attenuation_db_per_cm_mhz, elasticity_kpa : float or None
        Target values (None: not part of the target).
    temp_c : float
        Phantom temperature, °C (used for water and water-ethanol, and for
        the use steps of the fabrication sheet).
    volume_l : float
        Volume to make, litres.
    note : str
        Where the values come from.
    explicit : tuple of str
        The quantities given explicitly (not from Table 1).
    """

    tissue: str | None
    speed_m_per_s: float | None
    attenuation_db_per_cm_mhz: float | None
    elasticity_kpa: float | None
    temp_c: float
    volume_l: float
    note: str = ""
    explicit: tuple[str, ...] = ()

    def given(self) -> dict[str, float]:
        """The quantities that are part of the target: name -> value."""
        return {q: getattr(self, q) for q in SCALES if getattr(self, q) is not None}

    def __str__(self) -> str:
        parts = [f"{_LABEL[q]} {_fmt(v, q)} {_UNIT[q]}" for q, v in self.given().items()]
        head = self.tissue if self.tissue else "explicit values"
        return f"{head}: " + ", ".join(parts) + f" ({self.temp_c:g} °C, {self.volume_l:g} l)"


@dataclass(frozen=True)
class Prediction:
    """One predicted property of a candidate, with its uncertainty.

    Attributes
    ----------
    quantity : str
        ``"speed_m_per_s"``, ``"attenuation_db_per_cm_mhz"`` or ``"elasticity_kpa"``.
    value : float, (float, float) or None
        The prediction (a range where the source gives one; None: unknown).
    uncertainty : float or None
        +- in the quantity's unit (None: unknown, or extrapolated and so
        not bounded by data). See the module notes.
    basis : str
        ``"source"``, ``"interpolated"``, ``"range"``, ``"design target"``,
        ``"model"``, ``"physics"``, ``"extrapolated"`` or ``"unknown"``.
    target : float
        The target value.
    error : float or None
        Predicted minus target (for a range: to its nearest end, 0 inside).
    tolerance : float
        The tolerance for this quantity (:data:`TOLERANCE`), same unit.
    within_tolerance : bool
        The value (for a range: all of it) lies within ``target +- tolerance``;
        says nothing about the basis (an extrapolation may lie within).
    """

    quantity: str
    value: float | tuple | None
    uncertainty: float | None
    basis: str
    target: float
    error: float | None
    tolerance: float
    within_tolerance: bool

    @property
    def known(self) -> bool:
        """A value backed by the source's data (not unknown, not extrapolated)."""
        return self.basis not in ("unknown", "extrapolated")

    def __str__(self) -> str:
        q = self.quantity
        if self.value is None:
            return f"{_LABEL[q]} not known"
        pm = "" if self.uncertainty is None or isinstance(self.value, tuple) else f" ± {_fmt(self.uncertainty, q)}"
        return f"{_LABEL[q]} {_fmt_pred(self.value, q)}{pm} {_UNIT[q]} ({self.basis})"


@dataclass(frozen=True)
class Candidate:
    """One ranked recipe.

    Attributes
    ----------
    rank : int
        1 = best.
    recipe : Recipe
        Tuned and scaled to the target volume.
    speed_m_per_s, attenuation_db_per_cm_mhz, elasticity_kpa : float, tuple or None
        Predicted values (a (min, max) range where the source gives one;
        None where it gives none).
    distance : float
        Normalised distance to the target (see the module notes).
    off : tuple of str
        What is still off, and in which direction.
    caveats : tuple of str
        Assumptions, extrapolations, ranges, model warnings, temperature,
        recommendation.
    settings : tuple of str
        How the recipe was tuned (``"n-propanol 8.2 % v/v"``).
    unknown : tuple of str
        Target quantities the recipe has no value for.
    recommended : bool
        False for silicone (thesis 3.9).
    predictions : tuple of Prediction
        One per target quantity, with uncertainty and basis.
    tier : int
        0: data for every target quantity; 1: some unknown or extrapolated;
        2: no amounts in the source (see the module notes).
    fits : bool
        Tier 0 and every target quantity within tolerance.
    warnings : tuple of str
        Additive amounts beyond the source's data (and the bounded
        alternative), and other things to read before making it.
    extrapolated : tuple of str
        Target quantities predicted beyond the source's data.
    limit : str or None
        ``"bounded"`` for the alternative with an additive held at the
        source's largest measured amount, ``"extrapolated"`` for the one
        beyond it, None otherwise.
    """

    rank: int
    recipe: Recipe
    speed_m_per_s: float | tuple | None
    attenuation_db_per_cm_mhz: float | tuple | None
    elasticity_kpa: float | tuple | None
    distance: float
    off: tuple[str, ...]
    caveats: tuple[str, ...]
    settings: tuple[str, ...]
    unknown: tuple[str, ...]
    recommended: bool
    predictions: tuple[Prediction, ...] = ()
    tier: int = 0
    fits: bool = False
    warnings: tuple[str, ...] = ()
    extrapolated: tuple[str, ...] = ()
    limit: str | None = None

    @property
    def name(self) -> str:
        return self.recipe.name

    @property
    def form(self):
        """The recipe's physical form (:class:`phantomkit.recipes.Form`)."""
        return self.recipe.form

    @property
    def status(self) -> str:
        """The tier in words."""
        return _TIER_TEXT[self.tier]

    def prediction(self, quantity: str) -> Prediction | None:
        """The prediction of one target quantity (None if not part of the target)."""
        for p in self.predictions:
            if p.quantity == quantity:
                return p
        return None

    @property
    def flags(self) -> tuple[str, ...]:
        """Short marks: fits, UNKNOWN, EXTRAPOLATED, no amounts, design target, NOT RECOMMENDED, bounded."""
        out = []
        if self.fits:
            out.append("fits")
        if self.unknown:
            out.append("UNKNOWN " + "+".join(self.unknown))
        if self.extrapolated:
            out.append("EXTRAPOLATED " + "+".join(self.extrapolated))
        if self.limit == "bounded":
            out.append("additive at the source's limit")
        if not self.recipe.fabrication_ready:
            out.append("no amounts in the source")
        if self.recipe.expected.design_target:
            out.append("design target")
        if not self.recommended:
            out.append("NOT RECOMMENDED")
        return tuple(out)


@dataclass(frozen=True)
class Plan:
    """Recipes ranked against a target, for a use.

    Attributes
    ----------
    target : Target
    candidates : tuple of Candidate
        Best first (see the module notes for the order); one per recipe and
        set of additives (the best-tuned one), plus the bounded alternative
        of an extrapolated additive.
    use : str
        ``"needle"``, ``"liquid-bath"`` or ``"any"``.
    feasible : bool
        Some candidate fits (tier 0, every target quantity within tolerance).
    verdict : str
        The answer in one sentence: what fits, or that nothing does and what
        the closest candidate misses.
    notes : tuple of str
        Plan-wide remarks (temperature, duplicates left out).
    excluded : tuple of (str, str)
        Recipes not suitable for the use, and why.
    tolerance : dict
        The tolerance per target quantity, in its unit.
    """

    target: Target
    candidates: tuple[Candidate, ...]
    use: str = "needle"
    feasible: bool = False
    verdict: str = ""
    notes: tuple[str, ...] = ()
    excluded: tuple[tuple[str, str], ...] = ()
    tolerance: dict = field(default_factory=dict, hash=False)

    @property
    def best(self) -> Candidate:
        """The first candidate."""
        if not self.candidates:
            raise ValueError(f"no recipe of the source suits the use {self.use!r}: {self.verdict}")
        return self.candidates[0]

    def sheet(self, rank: int = 1, *, use_temp_c=None):
        """The fabrication sheet of candidate ``rank`` (default the best), scaled to the plan's volume.

        Parameters
        ----------
        rank : int, optional
            Which candidate (1 = best).
        use_temp_c : float, optional
            Temperature the phantom is used at, °C (default: the plan's ``temp_c``).

        Returns
        -------
        phantomkit.fabrication.FabricationSheet
        """
        from phantomkit.fabrication import fabrication_sheet

        if isinstance(rank, bool) or not isinstance(rank, (int, np.integer)):
            raise TypeError(f"rank must be an integer, got {rank!r}")
        if not 1 <= rank <= len(self.candidates):
            raise ValueError(f"rank must lie in [1, {len(self.candidates)}], got {rank}")
        c = self.candidates[rank - 1]
        return fabrication_sheet(c.recipe, use_temp_c=self.target.temp_c if use_temp_c is None else use_temp_c,
                                 candidate=c, plan=self)

    def to_frame(self) -> pd.DataFrame:
        """The candidates as a DataFrame, best first.

        Columns: ``rank``, ``recipe``, ``title``, ``settings``,
        ``speed_min_m_per_s``, ``speed_max_m_per_s``,
        ``attenuation_min_db_per_cm_mhz``, ``attenuation_max_db_per_cm_mhz``,
        ``elasticity_min_kpa``, ``elasticity_max_kpa`` (min = max for a point
        prediction, NaN where unknown), ``speed_unc_m_per_s``,
        ``attenuation_unc_db_per_cm_mhz``, ``elasticity_unc_kpa`` (+-, NaN
        where not bounded), ``speed_basis``, ``attenuation_basis``,
        ``elasticity_basis``, ``distance``, ``tier``, ``status``, ``fits``,
        ``flags``, ``unknown``, ``off``, ``caveats``, ``warnings`` (joined
        with "; "), ``recommended``, ``state``, ``mouldable``,
        ``holds_needle``, ``fabrication_ready``, ``volume_l``.
        """
        rows = []
        for c in self.candidates:
            row = {"rank": c.rank, "recipe": c.name, "title": c.recipe.title, "settings": "; ".join(c.settings)}
            for q, short in (("speed_m_per_s", "speed_{}_m_per_s"),
                             ("attenuation_db_per_cm_mhz", "attenuation_{}_db_per_cm_mhz"),
                             ("elasticity_kpa", "elasticity_{}_kpa")):
                lo, hi = _bounds(getattr(c, q))
                row[short.format("min")] = lo
                row[short.format("max")] = hi
            for q, col, bcol in (("speed_m_per_s", "speed_unc_m_per_s", "speed_basis"),
                                 ("attenuation_db_per_cm_mhz", "attenuation_unc_db_per_cm_mhz", "attenuation_basis"),
                                 ("elasticity_kpa", "elasticity_unc_kpa", "elasticity_basis")):
                p = c.prediction(q)
                row[col] = np.nan if p is None or p.uncertainty is None else float(p.uncertainty)
                row[bcol] = "" if p is None else p.basis
            f = c.form
            row.update(distance=c.distance, tier=c.tier, status=c.status, fits=c.fits, flags="; ".join(c.flags),
                       unknown="; ".join(c.unknown), off="; ".join(c.off), caveats="; ".join(c.caveats),
                       warnings="; ".join(c.warnings), recommended=c.recommended,
                       state=f.state if f else "", mouldable=bool(f and f.mouldable),
                       holds_needle=bool(f and f.holds_needle), fabrication_ready=c.recipe.fabrication_ready,
                       volume_l=float(c.recipe.volume_l))
            rows.append(row)
        return pd.DataFrame(rows)

    def to_text(self, top: int | None = None) -> str:
        """The printout (``str(plan)``), with at most ``top`` candidates (None or 0: all)."""
        if top is not None and (isinstance(top, bool) or not isinstance(top, (int, np.integer)) or top < 0):
            raise ValueError(f"top must be a non-negative integer (0 or None: all), got {top!r}")
        t = self.target
        given = t.given()
        shown = self.candidates if not top else self.candidates[:top]
        head = [f"Plan for {t}",
                ("FEASIBLE: " if self.feasible else "NOT FEASIBLE: ") + self.verdict,
                f"Use: {self.use} -- {_USE_TEXT[self.use]}",
                f"Target from: {t.note}",
                "Tolerance: " + ", ".join(f"{_LABEL[q]} ±{_fmt(v, q)} {_UNIT[q]}" for q, v in self.tolerance.items()),
                "Order: recipes with data for every target quantity first (by distance = sqrt(sum((error/scale)^2) "
                f"+ n_unknown_or_extrapolated * {UNKNOWN_PENALTY:g}^2); scales "
                + ", ".join(f"{SCALES[q]:g} {_UNIT[q]}" for q in SCALES)
                + "), then those with unknown or extrapolated quantities, then recipes without amounts."]
        if self.excluded:
            head.append(f"Not suitable for {self.use}: " + "; ".join(f"{n} ({why})" for n, why in self.excluded))
        head += [f"Note: {n}" for n in self.notes]
        head.append("")
        cols = ["#", "recipe", "settings"] + [f"{_LABEL[q]} ({_UNIT[q]})" for q in given] + ["distance", "flags"]
        table = [cols]
        tiers = []
        for c in shown:
            cells = [str(c.rank), c.name, _short("; ".join(c.settings) or "as in the source", 46)]
            for q in given:
                p = c.prediction(q)
                cells.append(_fmt_with_unc(p))
            cells += [f"{c.distance:.2f}", ", ".join(c.flags)]
            table.append(cells)
            tiers.append(c.tier)
        widths = [max(len(r[i]) for r in table) for i in range(len(cols))]
        lines = list(head)
        lines.append("  ".join(cell.ljust(w) for cell, w in zip(table[0], widths)).rstrip())
        lines.append("  ".join("-" * w for w in widths))
        prev = None
        for row, tier in zip(table[1:], tiers):
            if tier != prev and prev is not None:
                lines.append(f"  -- below: {_TIER_TEXT[tier]} --")
            prev = tier
            lines.append("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip())
        if not self.candidates:
            lines.append("  (no candidate)")
        hidden = len(self.candidates) - len(shown)
        if hidden:
            lines.append(f"  ... {hidden} more candidate(s) (top={top}; all: top=None, or --top 0)")
        lines += ["", "Still off (target " + ", ".join(f"{_LABEL[q]} {_fmt(v, q)}" for q, v in given.items()) + "):"]
        for c in shown:
            lines.append(f"  {c.rank:2d}. {c.name}: " + ("; ".join(c.off) if c.off else "on target"))
        if self.candidates:
            best = self.best
            if best.warnings:
                lines += ["", f"Warnings for #1 ({best.name}):"] + [f"  ! {x}" for x in best.warnings]
            if best.caveats:
                lines += ["", f"Caveats for #1 ({best.name}):"] + [f"  - {x}" for x in best.caveats]
            hazards = [n for n in best.recipe.safety() if n.hazardous]
            if hazards:
                lines += ["", f"Safety for #1 ({best.name}; this toolkit's advice, the source gives none):"]
                lines += [f"  - {n}" for n in hazards]
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.to_text()


# --------------------------------------------------------------------------
def plan(target=None, *, speed_m_per_s=None, attenuation_db_per_cm_mhz=None, elasticity_kpa=None,
         temp_c=25.0, volume_l=1.0, use="needle", tolerance=None) -> Plan:
    """Rank the phantom recipes of the source against a target tissue, for a use.

    Parameters
    ----------
    target : str, optional
        Tissue name of thesis Table 1 (``"soft tissue"``, ``"liver"``,
        ``"breast"``, ...; see :func:`phantomkit.tables.tissue_names`).
    speed_m_per_s : float, optional
        Target speed of sound, m/s; overrides the tissue's.
    attenuation_db_per_cm_mhz : float, optional
        Target attenuation, dB/(cm MHz); overrides the tissue's.
    elasticity_kpa : float, optional
        Target Young's modulus, kPa (Table 1 has none; Table 2 gives the
        agar-gelatin moduli).
    temp_c : float, optional
        Phantom temperature in °C (default 25): for water and water-ethanol
        (modelled) and the use steps of the fabrication sheet; the gel
        values of the source are room-temperature values and do not change
        with it (the plan says so).
    volume_l : float, optional
        Volume to make, litres (default 1); every candidate is scaled to it.
    use : {"needle", "liquid-bath", "any"}, optional
        What the phantom is for (default ``"needle"``: a needle-insertion
        phantom, a mouldable gel or solid that holds a needle track;
        ``"liquid-bath"``: a liquid test medium; ``"any"``: no filter).
    tolerance : dict, optional
        Tolerances that override :data:`TOLERANCE`, quantity name ->
        absolute value in its unit (``{"speed_m_per_s": 10}``).

    Returns
    -------
    Plan
        ``plan.feasible``, ``plan.verdict``, ``plan.best``,
        ``plan.candidates``, ``plan.excluded``, ``plan.to_frame()``,
        ``plan.sheet()``, ``str(plan)``.

    Raises
    ------
    ValueError
        Unknown tissue (closest names suggested), unknown use, no target at
        all, a non-positive/non-finite value, or a bad tolerance.
    TypeError
        ``target`` not a string.

    Examples
    --------
    >>> p = plan("soft tissue")
    >>> p.feasible, p.best.name in ("gelatin", "agar")
    (True, True)
    >>> plan("muscle").feasible      # 1.09 dB/(cm MHz): only by extrapolation
    False
    """
    tgt = _make_target(target, speed_m_per_s, attenuation_db_per_cm_mhz, elasticity_kpa, temp_c, volume_l)
    use = choice(use, "use", USES)
    tol = _tolerances(tgt, tolerance)
    best: dict[tuple, tuple] = {}
    excluded: list[tuple[str, str]] = []
    notes: list[str] = []
    for order, base in enumerate(_recipes.planner_recipes()):
        form = base.form
        if form is not None and not form.suits(use):
            excluded.append((base.name, _why_unsuitable(form, use)))
            continue
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ValidityWarning)
            try:
                variants = _variants(base, tgt)
            except ValueError:  # the recipe cannot be made at all, e.g. water-ethanol above 78 °C
                variants = []
        warned = tuple(dict.fromkeys(f"model warning: {w.message}" for w in caught
                                     if issubclass(w.category, ValidityWarning)))
        for idx, (r, meta) in enumerate(variants):
            if r.name == "water-ethanol" and r.quantity("ethanol_fraction") == 0:
                notes.append("water-ethanol would need no ethanol for this target (it is slower than pure "
                             "water): it is pure water, listed once, as 'water'.")
                continue
            cand, key = _assess(r, meta, tgt, tol, warned, order, idx)
            group = (r.name, tuple(sorted(n for n, _ in r.additives)), meta.get("limit"))
            if group not in best or key < best[group][1]:
                best[group] = (cand, key)
    ranked = sorted(best.values(), key=lambda x: x[1])
    out = []
    for rank, (c, _) in enumerate(ranked, 1):
        with warnings.catch_warnings():  # already recorded as caveats
            warnings.simplefilter("ignore", ValidityWarning)
            scaled = c["recipe"].scale(tgt.volume_l)
        pred = {q: getattr(c["recipe"].expected, q) for q in SCALES}
        out.append(Candidate(rank=rank, recipe=scaled, speed_m_per_s=pred["speed_m_per_s"],
                             attenuation_db_per_cm_mhz=pred["attenuation_db_per_cm_mhz"],
                             elasticity_kpa=pred["elasticity_kpa"], distance=c["distance"],
                             off=tuple(c["off"]), caveats=tuple(c["caveats"]), settings=c["recipe"].settings(),
                             unknown=tuple(c["unknown"]), recommended=c["recipe"].recommended,
                             predictions=tuple(c["predictions"]), tier=c["tier"], fits=c["fits"],
                             warnings=tuple(c["warnings"]), extrapolated=tuple(c["extrapolated"]),
                             limit=c["limit"]))
    cands = tuple(out)
    if any(c.form is not None and "temp_c" not in c.recipe.params for c in cands):
        notes.insert(0, _temperature_note(tgt.temp_c))
    feasible = any(c.fits for c in cands)
    return Plan(target=tgt, candidates=cands, use=use, feasible=feasible,
                verdict=_verdict(cands, tgt, tol, use, excluded), notes=tuple(dict.fromkeys(notes)),
                excluded=tuple(excluded), tolerance=tol)


# --------------------------------------------------------------------------
def _make_target(target, speed, att, elast, temp_c, volume_l) -> Target:
    t = float(in_range(temp_c, "temp_c", 0.0, 100.0, "C"))
    v = float(positive(volume_l, "volume_l", "l"))
    values = {"speed_m_per_s": None, "attenuation_db_per_cm_mhz": None, "elasticity_kpa": None}
    tissue = None
    notes = []
    if target is not None:
        if not isinstance(target, str):
            raise TypeError(f"target must be a tissue name (str) from Table 1, got {target!r}")
        from phantomkit import tables

        row = tables.tissue(target)  # ValueError with suggestions for unknown names
        tissue = str(row.name)
        for q in ("speed_m_per_s", "attenuation_db_per_cm_mhz"):
            x = row.get(q)
            if x is not None and np.isfinite(float(x)):
                values[q] = float(x)
        notes.append(f"thesis Table 1 ({tissue})")
    explicit = {"speed_m_per_s": (speed, "m/s"), "attenuation_db_per_cm_mhz": (att, "dB/(cm MHz)"),
                "elasticity_kpa": (elast, "kPa")}
    given_explicitly = []
    for q, (x, unit) in explicit.items():
        if x is not None:
            values[q] = float(positive(x, q, unit))
            notes.append(f"{_LABEL[q]} given explicitly")
            given_explicitly.append(q)
    if all(x is None for x in values.values()):
        if tissue is not None:
            raise ValueError(f"tissue {tissue!r} has no usable values in Table 1; give speed_m_per_s, "
                             "attenuation_db_per_cm_mhz or elasticity_kpa")
        raise ValueError("no target: give a tissue name from Table 1 (target='soft tissue') or at least one of "
                         "speed_m_per_s, attenuation_db_per_cm_mhz, elasticity_kpa")
    return Target(tissue=tissue, temp_c=t, volume_l=v, note="; ".join(notes), explicit=tuple(given_explicitly),
                  **values)


def _tolerances(tgt: Target, tolerance) -> dict[str, float]:
    out = {}
    override = {}
    if tolerance is not None:
        if not isinstance(tolerance, dict):
            raise TypeError(f"tolerance must be a dict quantity -> value, got {tolerance!r}")
        for q, v in tolerance.items():
            if q not in SCALES:
                raise ValueError(f"unknown quantity {q!r} in tolerance; quantities are {list(SCALES)}")
            override[q] = float(positive(v, f"tolerance[{q!r}]", _UNIT[q]))
    for q, value in tgt.given().items():
        if q in override:
            out[q] = override[q]
        else:
            a, r, floor = TOLERANCE[q]
            out[q] = max(a, r * abs(value), floor)
    return out


def _why_unsuitable(form, use: str) -> str:
    if use == "needle":
        if form.state == "liquid":
            return "a liquid: no shape, no needle track"
        if not form.mouldable:
            return f"a {form.state} that is not mouldable and does not hold a needle track"
        return "does not hold a needle track"
    if use == "liquid-bath":
        return f"a {form.state}, not a liquid"
    return "unsuitable"  # pragma: no cover - "any" suits everything


def _temperature_note(temp_c: float) -> str:
    text = (f"The gel and solid phantoms' values are the source's room-temperature values: the source gives no "
            f"temperature dependence for them, so {temp_c:g} °C does not change their predictions (the "
            f"reference of the gelatin figures, [41], Madsen et al. 1978, reports that they change little over "
            f"room temperatures). {temp_c:g} °C is used for water and water-ethanol and for the last steps of the "
            f"fabrication sheet: bring the phantom to {temp_c:g} °C and measure it in the water tank.")
    if not _ROOM_C[0] <= temp_c <= _ROOM_C[1]:
        text += (f" {temp_c:g} °C is outside room temperature ({_ROOM_C[0]:g}-{_ROOM_C[1]:g} °C): the gel values "
                 "may not hold; gelatin is thermally unstable (section 3.3; formalin raises its melting point "
                 "to 78 °C).")
    return text


def _variants(base: Recipe, tgt: Target) -> list[tuple[Recipe, dict]]:
    given = tgt.given()
    r = base
    if "temp_c" in r.params:
        r = r.with_params(temp_c=tgt.temp_c)
    for q, value in given.items():  # a parameter named after a target quantity (water-ethanol speed)
        if q in r.params:
            r = _set_target_param(r, q, value, tgt.temp_c)
    variants = [(r, {"offset": 0.0, "caveats": (), "warnings": (), "limit": None})]
    levers = [lv for lv in r.levers() if lv.property in given]

    toggles = []
    for lv in levers:
        names = [lv.name] if (lv.model == "set" and lv.kind == "additive") else list(lv.modifiers)
        toggles += [n for n in names if n not in toggles]
    for name in toggles:
        extra = []
        for v, meta in variants:
            try:
                extra.append((v.with_additive(name), meta))
            except ValueError:  # alternatives in the source (e.g. silicone oil vs glycerol)
                pass
        variants += extra
    for lv in levers:
        if lv.model == "table":
            variants = [(v.with_params(**{lv.name: lvl}), meta) for v, meta in variants for lvl in lv.levels]

    for q, value in given.items():
        alts = [lv for lv in levers if lv.property == q and lv.model == "linear"]
        if not alts:
            continue
        new = []
        for v, meta in variants:
            tuned = [x for lv in alts for x in _tune_linear(v, meta, lv, value)]
            new += tuned or [(v, meta)]
        variants = new

    if "elasticity_kpa" in given and any(lv.model == "table2" for lv in levers):
        new = []
        for v, meta in variants:
            for g, a, off in _recipes.table2_compositions(given["elasticity_kpa"]):
                cav = meta["caveats"]
                if off:
                    cav = cav + ("composition interpolated between two rows of Table 2, Young's modulus "
                                 "interpolated linearly (assumption)",)
                new.append((v.with_params(gelatin_pct=g, agar_pct=a), {**meta, "offset": float(off), "caveats": cav}))
        variants = new
    return variants


def _set_target_param(r: Recipe, q: str, value: float, temp_c: float) -> Recipe:
    try:
        return r.with_params(**{q: value})
    except ValueError:
        if r.name != "water-ethanol":
            raise
    from phantomkit import ethanol, water

    cw = float(water.sound_speed(temp_c))
    frac = 0.0 if value < cw else float(ethanol.peak_fraction(temp_c))
    return r.with_params(ethanol_fraction=Fraction(frac))


def _level_text(x, unit: str) -> str:
    return f"{float(x):.4g} {unit}".strip()


def _apply_level(v: Recipe, lv, level):
    if lv.kind == "param":
        return v.with_params(**{lv.name: level})
    if level <= 0:
        return v.without_additive(lv.name)
    with warnings.catch_warnings():  # beyond the source's data: the planner's own warning says so (_tune_linear)
        warnings.filterwarnings("ignore", message=r".* lies outside the amounts the source measured",
                                category=ValidityWarning)
        return v.with_additive(lv.name, level)


def _tune_linear(v: Recipe, meta: dict, lv, target: float) -> list[tuple[Recipe, dict]]:
    """The lever set for the target: one variant, or -- where the target needs an amount
    beyond the source's data -- the extrapolated one (with a warning) and a bounded alternative."""
    (l0, v0), (l1, v1) = lv.points
    level = l0 + (Fraction(str(target)) - v0) * (l1 - l0) / (v1 - v0)
    if lv.min is not None:
        level = max(level, lv.min)
    if lv.max is not None:
        level = min(level, lv.max)
    cav = meta["caveats"]
    if level not in (l0, l1) and lv.note:
        cav = cav + (f"{lv.name}: {lv.note}",)
    out = []
    try:
        valid = lv.valid
        if valid is not None and level > valid[1] and valid[1] > 0:
            ratio = float(level / valid[1])
            what = _LABEL.get(lv.property, lv.property)
            warn = (f"{lv.name} {_level_text(level, lv.unit)} is {ratio:.1f}x the largest amount the source "
                    f"measured ({_level_text(valid[1], lv.unit)}): the {what} is extrapolated along a straight "
                    f"line, not known; make a test batch and measure it. The bounded alternative (at "
                    f"{_level_text(valid[1], lv.unit)}) is listed separately.")
            out.append((_apply_level(v, lv, level),
                        {**meta, "caveats": cav, "warnings": meta["warnings"] + (warn,), "limit": "extrapolated"}))
            bounded = (f"{lv.name} held at the largest amount the source measured, {_level_text(valid[1], lv.unit)} "
                       f"(the target would need {_level_text(level, lv.unit)}, beyond the source's data)")
            out.append((_apply_level(v, lv, valid[1]),
                        {**meta, "caveats": meta["caveats"] + (bounded,), "limit": "bounded"}))
            return out
        return [(_apply_level(v, lv, level), {**meta, "caveats": cav})]
    except ValueError:  # an alternative of an additive already applied
        return []


def _uncertainty(exp, q: str, value, basis: str) -> float | None:
    if basis in ("unknown", "extrapolated"):
        return None
    if isinstance(value, tuple):
        return (float(value[1]) - float(value[0])) / 2.0
    given = exp.uncertainty_of(q)
    if given is not None:
        return float(given)
    a, r = UNCERTAINTY.get(basis, UNCERTAINTY["source"])[q]
    return max(a, r * abs(float(value)))


def _assess(r: Recipe, meta: dict, tgt: Target, tol: dict, warned: tuple, order: int, idx: int):
    exp = r.expected
    given = tgt.given()
    sq = 0.0
    unknown, off, extrap, preds = [], [], [], []
    caveats = list(meta["caveats"])
    ranged = 0
    n_unknown_explicit = 0
    unc_sum = 0.0
    for q, T in given.items():
        v = getattr(exp, q)
        if v is None:
            unknown.append(q)
            n_unknown_explicit += q in tgt.explicit
            off.append(f"{_LABEL[q]} not known (the source gives no value for this recipe)")
            sq += UNKNOWN_PENALTY ** 2
            preds.append(Prediction(q, None, None, "unknown", T, None, tol[q], False))
            continue
        basis = exp.basis(q) or "source"
        if isinstance(v, tuple):
            lo, hi = float(v[0]), float(v[1])
            ranged += 1
            err = 0.0 if lo <= T <= hi else (lo - T if T < lo else hi - T)
            worst = max(abs(lo - T), abs(hi - T))
            if err == 0.0:
                caveats.append(f"{_LABEL[q]}: the source gives only a range ({_fmt_pred(v, q)} {_UNIT[q]}) "
                               "and no amounts to set it within it")
        else:
            err = float(v) - T
            worst = abs(err)
        if basis == "extrapolated":
            extrap.append(q)
            sq += UNKNOWN_PENALTY ** 2
        sq += (err / SCALES[q]) ** 2
        unc = _uncertainty(exp, q, v, basis)
        unc_sum += 0.0 if unc is None else unc / SCALES[q]
        preds.append(Prediction(q, v, unc, basis, T, err, tol[q], worst <= tol[q] + 1e-12))
        if abs(err) / SCALES[q] >= _OFF_THRESHOLD:
            off.append(_off_text(q, err, v, T))
    distance = math.sqrt(sq)
    caveats += [f"extrapolated beyond the source's data: {x}" for x in exp.extrapolated]
    if exp.design_target:
        caveats.append("predicted values are the source's design target, not a measurement")
    if r.form is not None and "temp_c" not in r.params:
        caveats.append(f"predicted for the source's room temperature (no temperature dependence given; "
                       f"not adjusted to {tgt.temp_c:g} °C)")
    missing = r.missing_amounts()
    if missing:
        caveats.append("the source gives no amounts for: " + ", ".join(missing)
                       + " -- it cannot be made from the source alone")
    caveats += list(warned)
    if not r.recommended:
        caveats.append(r.recommendation)
    caveats = list(dict.fromkeys(caveats))
    data_ok = not unknown and not extrap
    tier = 0 if (data_ok and not missing) else (1 if not missing else 2)
    fits = tier == 0 and all(p.within_tolerance for p in preds)
    key = (tier, n_unknown_explicit, len(unknown) + len(extrap), round(distance, 9), ranged,
           meta["offset"], not r.recommended, round(unc_sum, 9), order, idx)
    return {"recipe": r, "distance": distance, "off": off, "caveats": caveats,
            "unknown": [_LABEL[q] for q in unknown], "predictions": preds, "tier": tier, "fits": fits,
            "warnings": list(meta["warnings"]), "extrapolated": [_LABEL[q] for q in extrap],
            "limit": meta.get("limit")}, key


def _target_text(q: str, T: float, tol: dict) -> str:
    return f"{_LABEL[q]} {_fmt(T, q)} {_UNIT[q]} (±{_fmt(tol[q], q)})"


def _verdict(cands: tuple, tgt: Target, tol: dict, use: str, excluded: list) -> str:
    given = tgt.given()
    use_txt = {"needle": "for a needle phantom", "liquid-bath": "for a liquid test medium", "any": ""}[use]
    if not cands:
        return (f"No recipe of the source suits {_USE_TEXT[use]}"
                + (f" (not suitable: {', '.join(n for n, _ in excluded)})" if excluded else "") + ".")
    fits = [c for c in cands if c.fits]

    def settings(c):
        return "; ".join(c.settings) or "as in the source"

    if fits:
        b = fits[0]
        return (f"{len(fits)} candidate(s) reach " + " and ".join(_target_text(q, T, tol) for q, T in given.items())
                + f" with the source's data {use_txt}".rstrip() + f"; the best is {b.name} ({settings(b)}).")
    data = [c for c in cands if c.tier == 0]
    if not data:
        first = cands[0]
        text = (f"No recipe of the source has data for {' and '.join(_LABEL[q] for q in given)} {use_txt}".rstrip()
                + f"; listed first: {first.name} ({settings(first)}): " + ("; ".join(first.off) or "on target")
                + ". Measure what is not known before relying on it.")
        return text
    unreached = [q for q in given if not any(c.prediction(q).within_tolerance for c in data)]
    if unreached:
        text = ("No recipe of the source reaches " + " or ".join(_target_text(q, given[q], tol) for q in unreached)
                + f" with data {use_txt}".rstrip())
    else:
        text = ("No single recipe of the source reaches " + " and ".join(_target_text(q, T, tol)
                                                                        for q, T in given.items())
                + f" together {use_txt}".rstrip())
    closest = data[0]
    text += f"; the closest is {closest.name} ({settings(closest)}): " + ("; ".join(closest.off) or "on target") + "."
    guesses = [c for c in cands if c.tier == 1 and not c.unknown and all(p.within_tolerance for p in c.predictions)]
    if guesses:
        g = guesses[0]
        text += (f" {g.name} ({settings(g)}) would reach it only by extrapolating beyond the source's data: make a "
                 "test batch and measure it.")
    return text


# --------------------------------------------------------------------------
def _fmt(v: float, q: str) -> str:
    if q == "attenuation_db_per_cm_mhz":
        dec = 4 if abs(v) < 0.01 else 3 if abs(v) < 0.1 else 2
    else:
        dec = _DEC[q]
    return f"{v:.{dec}f}"


def _fmt_pred(v, q: str) -> str:
    if v is None:
        return "?"
    if isinstance(v, tuple):
        return f"{_fmt(v[0], q)}-{_fmt(v[1], q)}"
    return _fmt(float(v), q)


def _fmt_with_unc(p: Prediction | None) -> str:
    if p is None or p.value is None:
        return "?"
    q = p.quantity
    text = _fmt_pred(p.value, q)
    if p.basis == "extrapolated":
        return text + " (extrap.)"
    if p.uncertainty is not None and not isinstance(p.value, tuple):
        text += f" ± {_fmt(p.uncertainty, q)}"
    return text


def _off_text(q: str, err: float, v, T: float) -> str:
    direction = "below" if err < 0 else "above"
    if isinstance(v, tuple):
        pv = f"at most {_fmt(v[1], q)}" if err < 0 else f"at least {_fmt(v[0], q)}"
    else:
        pv = _fmt(float(v), q)
    return f"{_LABEL[q]} {_fmt(abs(err), q)} {_UNIT[q]} {direction} target ({pv} vs {_fmt(T, q)} {_UNIT[q]})"


def _bounds(v) -> tuple[float, float]:
    if v is None:
        return (np.nan, np.nan)
    if isinstance(v, tuple):
        return (float(v[0]), float(v[1]))
    return (float(v), float(v))


def _short(text: str, n: int) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."
