"""Every phantom recipe of thesis chapter III (sections 3.2-3.10), scalable exactly.

The recipe *data* live in ``phantomkit/data/recipes.json``; this module loads
them and models them as small frozen dataclasses.

Functions
---------
get(name)             one recipe at the source's volume (case/hyphen-insensitive,
                      aliases such as "agar gelatin", "soft-tissue agar-gelatin")
names()               the canonical recipe names
all_recipes()         every recipe at the source's volume
planner_recipes()     the recipes :func:`phantomkit.planner.plan` ranks
chemicals()           the safety notes of the source's chemicals
general_safety()      safety notes that apply to every recipe
water_ethanol(...)    the water-ethanol mixture for a target speed
table2_modulus(g, a)  Young's modulus along the rows of thesis Table 2
table2_compositions(E) the Table 2 compositions with a given modulus

The recipes
-----------
``water`` (3.2), ``water-ethanol`` (3.2, eq. 7), ``gelatin`` (3.3; additives
``n-propanol``, ``metamucil``, ``graphite``, ``formalin``, treatment
``cacl2``), ``agar`` (3.4), ``agar-gelatin`` (3.5, soft tissue; additive
``cellulose``), ``agar-gelatin-inclusion`` (3.5, cancerous inclusion),
``evaporated-milk`` (3.6, the base), ``evaporated-milk-liquid``,
``evaporated-milk-solid`` (3.6), ``pva`` (3.7; additive ``enamel-paint``),
``paraffin`` (3.8), ``silicone`` (3.9, **not recommended**; additives
``silicone-oil``, ``glycerol``) and ``magnesium-silicate`` (3.10; additives
``n-propanol``, ``magnesium``, ``tetrasodium-pyrophosphate``, ``graphite``).

Design: one mechanism for variants
----------------------------------
A recipe is a template with named *levels*. Two kinds of level, both
documented in the data and listed by :meth:`Recipe.describe`:

- **additives and treatments** are optional: ``recipe.with_additive(name,
  amount=None)`` switches one on at ``amount`` (in the unit its level
  names; the source's amount by default), ``recipe.without_additive(name)``
  switches it off. E.g. ``get("gelatin").with_additive("metamucil")``,
  ``get("gelatin").with_additive("formalin")``,
  ``get("gelatin").with_additive("cacl2")``,
  ``get("gelatin").with_additive("n-propanol", 8.2)`` (% v/v).
- **parameters** are built in: ``recipe.with_params(**values)`` changes
  them, e.g. ``get("agar-gelatin").with_params(gelatin_pct=5, agar_pct=2)``,
  ``get("agar").with_params(n_propanol_pct=14.9)``,
  ``get("pva").with_params(cycles=4)``,
  ``get("water-ethanol").with_params(speed_m_per_s=1540, temp_c=20)``.

Every call returns a new :class:`Recipe`; amounts, step texts, expected
properties, concentrations and notes are all recomputed from the source's
*unscaled* amounts, so the order of the calls does not matter.

Exact scaling
-------------
:meth:`Recipe.scale` computes every amount from the base amounts with
:class:`fractions.Fraction` (``Fraction(str(volume_l)) / base_volume``), so
``r.scale(k * v).scale(v) == r.scale(v)`` exactly. Amounts are rounded only
for display (g to 0.1 g, below 1 g to 0.01 g; ml to 1 ml from 100 ml, to
0.1 ml from 1 ml, to 0.01 ml below).
Step texts are rendered from templates, so "Add 220 g gelatin to 1780 ml
water at 55 °C" appears after scaling the agar-gelatin recipe to 4 l; times
and temperatures do not scale. Amounts the source states per litre of
something else (the CaCl2 bath, per 100 g of magnesium silicate) do not
scale with the batch.

Physical form, use and safety
-----------------------------
Every recipe carries its :class:`Form` (thesis chapter III): liquid, gel,
solid or paste; mouldable or not; whether it holds a needle track; the
uses it suits (``"needle"``: a needle-insertion phantom; ``"liquid-bath"``:
a liquid test medium); stability and shelf life. :meth:`Recipe.safety`
lists the hazards and handling of the chemicals in it (flammable
n-propanol and ethanol, formalin, thimerosal, the preservatives, graphite
dust, hot wax); the source gives none of these, so they are flagged as this
toolkit's advice. Steps carry their own safety notes (:attr:`Step.safety`).
:meth:`Recipe.sheet` gives a printable fabrication sheet
(:mod:`phantomkit.fabrication`).

Where the source is wrong or silent (each stated in the recipe objects)
------------------------------------------------------------------------
- Errata E10: the agar-gelatin "11 % and 2 %" are per beaker (110 g
  gelatin in 890 ml water is 110/(890+110) = 11 % w/w of beaker A; 20 g agar
  in 980 ml is 2 % w/w of beaker B), not per final volume, and the text
  names them in swapped order. Parameters ``gelatin_pct``/``agar_pct`` use
  this per-beaker basis (assumed for Table 2 too, as in
  :func:`phantomkit.tables.agar_gelatin`); :attr:`Recipe.concentrations`
  gives both the per-beaker and the combined-gel percentages.
- Errata E10: the solid evaporated-milk phantom prepares 700 ml of agar
  solution and uses 500 ml; the recipe lists what to prepare and what is
  used, and states the surplus (200 ml per litre, 2/7) and the agar that
  actually ends up in the phantom (20 g per litre, 2 % w/v).
- Errata E5: the water-ethanol "7.2 ml + 928 ml" is inconsistent; the
  amounts are computed with :mod:`phantomkit.ethanol` (default 1560 m/s at
  25 °C needs about 12.7 % v/v with the corrected model).
- Errata E6: water's attenuation is 0.0022 (Table 1), not the 0.022 of
  section 3.2.
- Paraffin: the thesis quotes 0.32-2.04 dB/(cm MHz), but its reference [48]
  (Vieira et al. 2013, abstract) gives 0.32-2.04 dB/cm *at 7.5 MHz*, i.e.
  0.043-0.27 dB/(cm MHz); the expected values use the corrected figure.
- No amounts in the source: PVA concentration (a typical 10 % is offered,
  flagged "not from the source", with citations), paraffin composition and
  the magnesium silicate base (ingredients listed without amounts).
- Every percentage carries its basis (w/w of what, w/v, v/v); where the
  source gives none (Metamucil "4 %", n-propanol "1 %", enamel paint
  "0.8 %") the assumed basis is stated.
- Linear interpolation of the additive effects (Metamucil, graphite,
  n-propanol in agar, magnesium silicate additives) between the source's
  end points is an assumption of this toolkit, stated in each note.
"""

from __future__ import annotations

import ast
import copy
import functools
import json
import math
import operator
import re
import warnings
from dataclasses import dataclass, field
from fractions import Fraction
from importlib import resources
from typing import Any

import numpy as np
import pandas as pd

from phantomkit._validate import ValidityWarning, as_array, normalize_key, positive, unknown

__all__ = [
    "Ingredient",
    "Step",
    "Expected",
    "Concentration",
    "Quantity",
    "Lever",
    "Recipe",
    "get",
    "names",
    "all_recipes",
    "planner_recipes",
    "water_ethanol",
    "table2_modulus",
    "table2_compositions",
    "chemicals",
    "general_safety",
    "Form",
    "SafetyNote",
    "USES",
    "PROPERTIES",
]

#: What a phantom can be used for (:attr:`Form.uses`): a needle-insertion
#: phantom (a mouldable gel or solid that holds a needle track) or a liquid
#: test medium in a container.
USES = ("needle", "liquid-bath")

#: Expected-property names (attributes of :class:`Expected`) and their units.
PROPERTIES = {
    "speed_m_per_s": "m/s",
    "attenuation_db_per_cm_mhz": "dB/(cm MHz)",
    "density_kg_per_m3": "kg/m^3",
    "elasticity_kpa": "kPa",
    "melting_point_c": "°C",
}

_PROPERTY_LABELS = {
    "speed_m_per_s": "speed of sound",
    "attenuation_db_per_cm_mhz": "attenuation",
    "density_kg_per_m3": "density",
    "elasticity_kpa": "Young's modulus",
    "melting_point_c": "melting point",
}


# --------------------------------------------------------------------------
# Result dataclasses
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class Ingredient:
    """One ingredient of a recipe, at the recipe's current volume.

    Attributes
    ----------
    key : str
        Identifier used in the data and in step templates (``"water_a"``).
    name : str
        What to buy or measure (``"distilled water"``).
    amount : fractions.Fraction or None
        Exact amount in ``unit``; None where the source gives no amount.
    unit : str
        ``"g"``, ``"ml"``, or a unit that says what it is per
        (``"g/l of bath"``, ``"g per 100 g magnesium silicate"``).
    basis : str
        What a percentage refers to, or how the amount was obtained.
    note : str
        Remarks (concentration of a stock solution not stated, safety, ...).
    group : str
        Where it goes (``"beaker A (gelatin)"``); empty for a single vessel.
    from_source : bool
        False for amounts this toolkit supplies (flagged "not from the source").
    scales : bool
        False for amounts per something other than the batch (not scaled).
    intermediate : bool
        True for something made within the recipe (not bought), e.g. the
        agar solution of the solid evaporated-milk phantom.
    """

    key: str
    name: str
    amount: Fraction | None
    unit: str
    basis: str = ""
    note: str = ""
    group: str = ""
    from_source: bool = True
    scales: bool = True
    intermediate: bool = False

    @property
    def value(self) -> float | None:
        """The amount as a float (None where the source gives none)."""
        return None if self.amount is None else float(self.amount)

    def display(self) -> str:
        """Rounded amount with unit, e.g. ``"220 g"``."""
        return _fmt_amount(self.amount, self.unit)

    def __str__(self) -> str:
        return f"{self.display()} {self.name}"


@dataclass(frozen=True)
class Step:
    """One preparation step.

    Attributes
    ----------
    text : str
        The instruction, with the amounts of the current volume.
    temp_c : float or None
        Temperature the step works at, in °C (does not scale).
    duration_min : float, (float, float) or None
        Duration or minimum duration in minutes, or a (min, max) range.
    from_source : bool
        False for steps (or their timing) that the source does not give.
    key : str
        Identifier of the step in the data.
    safety : tuple of str
        Safety notes for this step: the step's own (e.g. n-propanol near its
        boiling point) and the handling of the hazardous chemicals it names
        (this toolkit's advice; the source gives none).
    """

    text: str
    temp_c: float | None = None
    duration_min: float | tuple[float, float] | None = None
    from_source: bool = True
    key: str = ""
    safety: tuple[str, ...] = ()

    def __str__(self) -> str:
        return self.text + ("" if self.from_source else " [not in the source]")


@dataclass(frozen=True)
class Expected:
    """Expected properties of the phantom.

    Each value is a float, a ``(min, max)`` range, or None (not known).

    Attributes
    ----------
    speed_m_per_s : float, tuple or None
        Speed of sound, m/s.
    attenuation_db_per_cm_mhz : float, tuple or None
        Attenuation coefficient, dB/(cm MHz).
    density_kg_per_m3 : float, tuple or None
        Density, kg/m^3 (known for water only).
    elasticity_kpa : float, tuple or None
        Young's modulus, kPa (agar-gelatin, from Table 2).
    melting_point_c : float, tuple or None
        Melting point, °C.
    notes : tuple of str
        Where the values come from.
    extrapolated : tuple of str
        Properties computed outside the source's data (e.g. graphite above
        0.073 g/cm^3 in gelatin).
    design_target : bool
        True where the values are the source's design target rather than a
        reported measurement (evaporated-milk phantoms).
    provenance : tuple of (str, str)
        For each known property, where its value comes from: ``"source"``
        (a value the source reports for this composition), ``"range"`` (the
        source gives a range and no amounts to set it within it),
        ``"design target"``, ``"interpolated"`` (on a straight line between
        the source's data points, an assumption of this toolkit),
        ``"extrapolated"`` (beyond the source's data), ``"model"``
        (:mod:`phantomkit.water`, :mod:`phantomkit.ethanol`) or
        ``"physics"`` (a liquid's zero Young's modulus). See :meth:`basis`.
    uncertainty : tuple of (str, float)
        Uncertainties (+-, in the property's unit) where the source or the
        model gives one: Table 2's standard deviations, the water model at
        +-0.5 C, the water-ethanol model's +-10 m/s.
    """

    speed_m_per_s: float | tuple[float, float] | None = None
    attenuation_db_per_cm_mhz: float | tuple[float, float] | None = None
    density_kg_per_m3: float | tuple[float, float] | None = None
    elasticity_kpa: float | tuple[float, float] | None = None
    melting_point_c: float | tuple[float, float] | None = None
    notes: tuple[str, ...] = ()
    extrapolated: tuple[str, ...] = ()
    design_target: bool = False
    provenance: tuple[tuple[str, str], ...] = ()
    uncertainty: tuple[tuple[str, float], ...] = ()

    def basis(self, prop: str) -> str | None:
        """Where the value of ``prop`` comes from (see :attr:`provenance`); None if unknown."""
        return dict(self.provenance).get(prop)

    def uncertainty_of(self, prop: str) -> float | None:
        """The +- the source or the model gives for ``prop`` (None: none given)."""
        return dict(self.uncertainty).get(prop)

    def __str__(self) -> str:
        lines = []
        for prop, unit in PROPERTIES.items():
            v = getattr(self, prop)
            lines.append(f"{_PROPERTY_LABELS[prop]}: {_fmt_property(v, prop)}")
        return "\n".join(lines)


@dataclass(frozen=True)
class Form:
    """Physical form and use of a phantom (thesis chapter III).

    Attributes
    ----------
    state : str
        ``"liquid"``, ``"gel"``, ``"solid"`` or ``"paste"`` (magnesium
        silicate: thixotropic, fluid when agitated).
    mouldable : bool
        Cast in a mould and keeps its shape once set.
    holds_needle : bool
        A needle can be inserted and the material keeps its shape around
        the track (where the source does not say so, :attr:`source` says it
        is this toolkit's reading).
    uses : tuple of str
        Uses of :data:`USES` it suits: ``"needle"`` (needle-insertion
        phantom), ``"liquid-bath"`` (liquid test medium); empty for an
        ingredient or a material that suits neither.
    stability : str
        Thermal, dehydration and microbial stability, as the source gives it.
    shelf_life_days : float or None
        How long it keeps, where the source gives a duration (agar: 6 months
        with a preservative; evaporated milk: 2.5 years with thimerosal).
    source : str
        Where this comes from (thesis section, this toolkit's reading).
    notes : tuple of str
        Remarks on its use.
    """

    state: str
    mouldable: bool
    holds_needle: bool
    uses: tuple[str, ...]
    stability: str
    shelf_life_days: float | None = None
    source: str = ""
    notes: tuple[str, ...] = ()

    def suits(self, use: str) -> bool:
        """Whether the phantom suits ``use`` (``"any"`` always does)."""
        return use == "any" or use in self.uses

    def describe(self) -> str:
        """One line: state, mouldable, needle, uses."""
        uses = ", ".join(self.uses) if self.uses else "none (ingredient or unsuitable)"
        return (f"{self.state}; {'mouldable' if self.mouldable else 'not mouldable'}; "
                f"{'holds a needle track' if self.holds_needle else 'does not hold a needle track'}; uses: {uses}")


@dataclass(frozen=True)
class SafetyNote:
    """Hazard and handling of one chemical of a recipe (this toolkit's advice).

    Attributes
    ----------
    key : str
        Identifier (``"n-propanol"``).
    name : str
        The chemical.
    hazard : str
        What it does (flammable, toxic, carcinogenic, ...).
    handling : str
        How to handle and dispose of it.
    buy : str
        What to buy (grade, concentration), where it matters.
    hazardous : bool
        False for benign ingredients (gelatin, agar, water, food).
    """

    key: str
    name: str
    hazard: str
    handling: str
    buy: str = ""
    hazardous: bool = True

    def __str__(self) -> str:
        text = f"{self.name}: {self.hazard}"
        return text + (f". {self.handling[0].upper()}{self.handling[1:]}." if self.handling else ".")


@dataclass(frozen=True)
class Concentration:
    """A concentration computed from the amounts, with its basis.

    Attributes
    ----------
    key, label : str
        Identifier and description (``"gelatin in beaker A"``).
    fraction : fractions.Fraction
        Exact fraction (0.11 for 11 %).
    basis : str
        What it is a fraction of (``"w/w of beaker A (gelatin + water, ...)"``).
    """

    key: str
    label: str
    fraction: Fraction
    basis: str

    @property
    def percent(self) -> float:
        """The concentration in percent."""
        return float(self.fraction * 100)

    def display(self) -> str:
        return f"{_fmt_percent(self.fraction)} {self.basis}"

    def __str__(self) -> str:
        return f"{self.label}: {self.display()}"


@dataclass(frozen=True)
class Quantity:
    """A derived amount (e.g. the surplus agar solution), exact."""

    key: str
    label: str
    value: Fraction
    unit: str

    def display(self) -> str:
        return _fmt_amount(self.value, self.unit)

    def __str__(self) -> str:
        return f"{self.label}: {self.display()}"


@dataclass(frozen=True)
class Lever:
    """How the source lets a recipe move one property (used by the planner).

    Attributes
    ----------
    name : str
        Parameter name (``kind == "param"``) or additive name (``"additive"``).
    kind : str
        ``"param"`` (use :meth:`Recipe.with_params`) or ``"additive"``
        (use :meth:`Recipe.with_additive`).
    level : str
        Name of the level (``"n_propanol_pct"``); for parameters the same
        as ``name``; empty for additives without a level.
    property : str
        The property it moves (a key of :data:`PROPERTIES`).
    model : str
        ``"linear"`` (two points, ``points``), ``"table"`` (``levels`` and
        ``values``; ``modifiers`` are additives that switch to another
        table), ``"set"`` (the additive sets ``values[0]``), or
        ``"table2"`` (agar-gelatin composition, thesis Table 2).
    unit : str
        Unit of the level.
    min, max : fractions.Fraction or None
        Allowed level range.
    points : tuple
        Linear model: ``((level0, value0), (level1, value1))``.
    valid : tuple or None
        Level range within the source's data (outside: extrapolated).
    levels, values : tuple
        Table model.
    modifiers : tuple of str
        Table model: additives that select another row of values.
    excludes : tuple of str
        Additives that cannot be combined with this one.
    note : str
        Where the model comes from.
    """

    name: str
    kind: str
    level: str
    property: str
    model: str
    unit: str = ""
    min: Fraction | None = None
    max: Fraction | None = None
    points: tuple = ()
    valid: tuple | None = None
    levels: tuple = ()
    values: tuple = ()
    modifiers: tuple[str, ...] = ()
    excludes: tuple[str, ...] = ()
    note: str = ""


# --------------------------------------------------------------------------
# Number formatting (display only; amounts stay exact)
# --------------------------------------------------------------------------
def _round_half_up(x: Fraction, decimals: int) -> int:
    q = Fraction(10) ** decimals
    y = abs(x) * q
    n = math.floor(y + Fraction(1, 2))
    return -n if x < 0 else n


def _fmt_decimal(x, decimals: int, strip: bool = True) -> str:
    x = Fraction(x)
    n = _round_half_up(x, decimals)
    sign = "-" if n < 0 else ""
    n = abs(n)
    if decimals <= 0:
        return f"{sign}{n}"
    ip, fp = divmod(n, 10**decimals)
    s = f"{ip}.{fp:0{decimals}d}"
    if strip:
        s = s.rstrip("0").rstrip(".")
    if s in ("0", "") and n == 0:
        sign = ""
    return sign + s


def _decimals(x: Fraction, unit: str) -> int:
    a = abs(x)
    u = unit.strip()
    if u.startswith("ml"):
        return 0 if a >= 100 else (1 if a >= 1 else 2)
    if u.startswith("g"):
        if u.startswith("g/cm"):
            return 4
        return 1 if a >= 1 else (2 if a >= Fraction(1, 10) else 3)
    if u == "l":
        return 3
    if u.startswith("%"):
        return 1 if a >= 10 else 2
    if u in ("m/s", "°C", "kPa"):
        return 1
    if u.startswith("(v/v)"):
        return 4
    if u == "":
        return 0 if a == int(a) else 2
    return 3


def _fmt_amount(x, unit: str) -> str:
    if x is None:
        return "(amount not given by the source)"
    x = Fraction(x)
    num = _fmt_decimal(x, _decimals(x, unit))
    return f"{num} {unit}".strip()


def _fmt_percent(frac: Fraction) -> str:
    p = Fraction(frac) * 100
    return f"{_fmt_decimal(p, 1 if abs(p) >= 1 else 2)} %"


def _fmt_float(v: float, prop: str) -> str:
    dec = {"speed_m_per_s": 1, "attenuation_db_per_cm_mhz": 4, "density_kg_per_m3": 2,
           "elasticity_kpa": 1, "melting_point_c": 0}.get(prop, 3)
    return _fmt_decimal(Fraction(v), dec)


def _fmt_property(v, prop: str) -> str:
    unit = PROPERTIES[prop]
    if v is None:
        return "not given by the source"
    if isinstance(v, tuple):
        return f"{_fmt_float(v[0], prop)}-{_fmt_float(v[1], prop)} {unit}"
    return f"{_fmt_float(v, prop)} {unit}"


# --------------------------------------------------------------------------
# Safe expressions over exact fractions (the '=...' amounts of the data)
# --------------------------------------------------------------------------
_OPS = {ast.Add: operator.add, ast.Sub: operator.sub, ast.Mult: operator.mul, ast.Div: operator.truediv}


def _parse_expr(text: str) -> ast.Expression:
    tree = ast.parse(text, mode="eval")
    for node in ast.walk(tree):
        ok = isinstance(node, (ast.Expression, ast.BinOp, ast.UnaryOp, ast.Name, ast.Load,
                               ast.Constant, ast.USub, ast.UAdd)) or type(node) in _OPS
        if not ok:
            raise ValueError(f"recipe data: unsupported expression {text!r}")
        if isinstance(node, ast.Constant) and (isinstance(node.value, bool)
                                               or not isinstance(node.value, (int, float))):
            raise ValueError(f"recipe data: unsupported constant in {text!r}")
    return tree


def _eval_expr(node, lookup) -> Fraction:
    if isinstance(node, ast.Expression):
        return _eval_expr(node.body, lookup)
    if isinstance(node, ast.BinOp):
        return _OPS[type(node.op)](_eval_expr(node.left, lookup), _eval_expr(node.right, lookup))
    if isinstance(node, ast.UnaryOp):
        v = _eval_expr(node.operand, lookup)
        return -v if isinstance(node.op, ast.USub) else v
    if isinstance(node, ast.Constant):
        return Fraction(repr(node.value))  # the literal as written, exactly
    if isinstance(node, ast.Name):
        return lookup(node.id)
    raise ValueError("unsupported expression")  # pragma: no cover (checked at parse)


def _names_in(tree) -> set[str]:
    return {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}


def _frac(text) -> Fraction | None:
    if text is None:
        return None
    return Fraction(str(text))


def _exact(value, name: str, unit: str = "") -> Fraction:
    """A user's number as an exact Fraction: ints and Fractions as they are,
    floats by their shortest decimal repr (0.1 -> 1/10). Rejects bools,
    strings, arrays, NaN and infinities."""
    if isinstance(value, Fraction):
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float, np.number, np.ndarray)):
        raise TypeError(f"{name} must be a number{f' (in {unit})' if unit else ''}, got {value!r}")
    arr = as_array(value, name, unit)  # ValueError for NaN and infinities
    if arr.ndim != 0:
        raise TypeError(f"{name} must be a scalar, got an array of shape {arr.shape}")
    if isinstance(value, (int, np.integer)):
        return Fraction(int(value))
    return Fraction(str(value if isinstance(value, (float, np.floating)) else float(arr)))


# --------------------------------------------------------------------------
# The data model (parsed once from JSON)
# --------------------------------------------------------------------------
@dataclass
class _Amount:
    literal: Fraction | None = None
    expr: ast.Expression | None = None
    text: str = ""


def _amount(value) -> _Amount | None:
    if value is None:
        return None
    s = str(value).strip()
    if s.startswith("="):
        return _Amount(expr=_parse_expr(s[1:].strip()), text=s)
    return _Amount(literal=Fraction(s), text=s)


@dataclass
class _IngSpec:
    key: str
    name: str
    amount: _Amount | None
    unit: str
    basis: str = ""
    note: str = ""
    group: str = ""
    from_source: bool = True
    scales: bool = True
    intermediate: bool = False
    replaces: str | None = None

    @classmethod
    def parse(cls, d: dict) -> "_IngSpec":
        return cls(key=d["key"], name=d["name"], amount=_amount(d.get("amount")), unit=d["unit"],
                   basis=d.get("basis", ""), note=d.get("note", ""), group=d.get("group", ""),
                   from_source=d.get("from_source", True), scales=d.get("scales", True),
                   intermediate=d.get("intermediate", False), replaces=d.get("replaces"))


@dataclass
class _StepSpec:
    id: str
    text: str
    temp_c: float | None = None
    duration_min: Any = None
    from_source: bool = True
    after: str | None = None
    before: str | None = None
    safety: tuple[str, ...] = ()
    duration_expr: Any = None

    @classmethod
    def parse(cls, d: dict) -> "_StepSpec":
        dur = d.get("duration_min")
        expr = None
        if isinstance(dur, list):
            dur = (float(dur[0]), float(dur[1]))
        elif isinstance(dur, str) and dur.strip().startswith("="):
            expr, dur = _parse_expr(dur.strip()[1:].strip()), None
        elif dur is not None:
            dur = float(dur)
        t = d.get("temp_c")
        return cls(id=d["id"], text=d["text"], temp_c=None if t is None else float(t), duration_min=dur,
                   from_source=d.get("from_source", True), after=d.get("after"), before=d.get("before"),
                   safety=tuple(d.get("safety", ())), duration_expr=expr)


@dataclass
class _ParamSpec:
    name: str
    default: Fraction | None
    min: Fraction | None
    max: Fraction | None
    unit: str
    basis: str = ""
    label: str = ""
    integer: bool = False
    resets: tuple[str, ...] = ()
    effects: dict = field(default_factory=dict)

    @classmethod
    def parse(cls, name: str, d: dict, effects: dict | None = None) -> "_ParamSpec":
        return cls(name=name, default=_frac(d.get("default")), min=_frac(d.get("min")),
                   max=_frac(d.get("max")), unit=d.get("unit", ""), basis=d.get("basis", ""),
                   label=d.get("label", name), integer=d.get("integer", False),
                   resets=tuple(d.get("resets", ())),
                   effects=_parse_effects(effects if effects is not None else d.get("effects", {})))

    def check(self, value, what: str) -> Fraction | None:
        """Validate a user value for this level; return it exactly."""
        if value is None:
            return self.default
        v = _exact(value, what, self.unit)
        if self.integer and v.denominator != 1:
            raise ValueError(f"{what} must be a whole number, got {float(v):g}")
        lo, hi = self.min, self.max
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            rng = f"[{_fmt_decimal(lo, 6) if lo is not None else '-inf'}, " \
                  f"{_fmt_decimal(hi, 6) if hi is not None else 'inf'}]"
            raise ValueError(f"{what} must lie in {rng} {self.unit}, got {float(v):g}".rstrip())
        return v


def _parse_effects(d: dict) -> dict:
    out = {}
    for prop, e in (d or {}).items():
        if prop not in PROPERTIES:
            raise ValueError(f"recipe data: unknown property {prop!r}")
        e = dict(e)
        if e["model"] == "linear":
            e["points"] = tuple((Fraction(a), Fraction(b)) for a, b in e["points"])
            e["valid"] = tuple(Fraction(x) for x in e.get("valid", ())) or None
        out[prop] = e
    return out


@dataclass
class _OptionSpec:
    name: str
    kind: str
    title: str
    aliases: tuple[str, ...]
    description: str
    excludes: tuple[str, ...]
    level: _ParamSpec | None
    ingredients: list[_IngSpec]
    steps: list[_StepSpec]
    effects: dict
    notes: list[str]

    @classmethod
    def parse(cls, name: str, d: dict) -> "_OptionSpec":
        lv = d.get("level")
        level = _ParamSpec.parse(lv["name"], lv, d.get("effects", {})) if lv else None
        return cls(name=name, kind=d.get("kind", "additive"), title=d.get("title", name),
                   aliases=tuple(d.get("aliases", ())), description=d.get("description", ""),
                   excludes=tuple(d.get("excludes", ())), level=level,
                   ingredients=[_IngSpec.parse(i) for i in d.get("ingredients", [])],
                   steps=[_StepSpec.parse(s) for s in d.get("steps", [])],
                   effects=_parse_effects(d.get("effects", {})), notes=list(d.get("notes", [])))


@dataclass
class _RecipeSpec:
    name: str
    aliases: tuple[str, ...]
    title: str
    section: str
    source: str
    volume: Fraction
    planner: bool
    recommended: bool
    recommendation: str
    hook: str | None
    params: dict
    ingredients: list[_IngSpec]
    quantities: list[dict]
    concentrations: list[dict]
    steps: list[_StepSpec]
    expected: dict
    basis: str
    shelf_life: str | None
    preservative: str | None
    notes: list[str]
    errata: list[str]
    options: dict
    order: int = 0
    form: "Form | None" = None

    @classmethod
    def parse(cls, d: dict, order: int) -> "_RecipeSpec":
        params = {k: _ParamSpec.parse(k, v) for k, v in d.get("params", {}).items()}
        for k, v in d.get("param_defaults", {}).items():
            params[k].default = _frac(v)
        quantities = [dict(q, expr=_parse_expr(q["expr"])) for q in d.get("quantities", [])]
        concentrations = [dict(c, expr=_parse_expr(c["expr"])) for c in d.get("concentrations", [])]
        return cls(
            name=d["name"], aliases=tuple(d.get("aliases", ())), title=d["title"],
            section=d.get("section", ""), source=d.get("source", f"thesis section {d.get('section', '')}"),
            volume=Fraction(d["volume_l"]), planner=d.get("planner", True),
            recommended=d.get("recommended", True), recommendation=d.get("recommendation", ""),
            hook=d.get("hook"), params=params,
            ingredients=[_IngSpec.parse(i) for i in d.get("ingredients", [])],
            quantities=quantities, concentrations=concentrations,
            steps=[_StepSpec.parse(s) for s in d.get("steps", [])],
            expected=dict(d.get("expected", {})), basis=d.get("basis", ""),
            shelf_life=d.get("shelf_life"), preservative=d.get("preservative"),
            notes=list(d.get("notes", [])), errata=list(d.get("errata", [])),
            options={k: _OptionSpec.parse(k, v) for k, v in d.get("options", {}).items()},
            order=order, form=_parse_form(d.get("form")),
        )


def _parse_form(d: dict | None) -> Form | None:
    if d is None:
        return None
    uses = tuple(d.get("uses", ()))
    bad = [u for u in uses if u not in USES]
    if bad:
        raise ValueError(f"recipe data: unknown use(s) {bad}; uses are {USES}")
    return Form(state=d["state"], mouldable=bool(d["mouldable"]), holds_needle=bool(d["holds_needle"]), uses=uses,
                stability=d.get("stability", ""),
                shelf_life_days=None if d.get("shelf_life_days") is None else float(d["shelf_life_days"]),
                source=d.get("source", ""), notes=tuple(d.get("notes", ())))


@functools.lru_cache(maxsize=None)
def _data() -> dict:
    path = resources.files("phantomkit").joinpath("data", "recipes.json")
    with path.open("r", encoding="utf-8") as fh:
        return json.load(fh)


@functools.lru_cache(maxsize=None)
def _chemicals() -> tuple[tuple[SafetyNote, tuple[str, ...], tuple[str, ...]], ...]:
    out = []
    for c in _data().get("chemicals", []):
        note = SafetyNote(key=c["key"], name=c["name"], hazard=c["hazard"], handling=c.get("handling", ""),
                          buy=c.get("buy", ""), hazardous=c.get("hazardous", True))
        out.append((note, tuple(normalize_key(m) for m in c["match"]),
                    tuple(normalize_key(x) for x in c.get("exclude", ()))))
    return tuple(out)


def _chemical_of(name: str) -> SafetyNote | None:
    """The safety note whose match terms start the (normalised) ingredient name."""
    k = normalize_key(name)
    for note, match, exclude in _chemicals():
        if any(k.startswith(m) for m in match) and not any(x in k for x in exclude):
            return note
    return None


def _chemical_record(name: str) -> dict | None:
    """The raw data of the chemical an ingredient name refers to (density, what to buy)."""
    k = normalize_key(name)
    for c in _data().get("chemicals", []):
        match = [normalize_key(m) for m in c["match"]]
        exclude = [normalize_key(x) for x in c.get("exclude", ())]
        if any(k.startswith(m) for m in match) and not any(x in k for x in exclude):
            return c
    return None


def chemicals() -> tuple[SafetyNote, ...]:
    """Safety notes for the chemicals of the source's recipes (this toolkit's advice).

    The source gives no safety information; these notes (hazard, handling,
    what to buy) are general laboratory advice, to be read with the
    supplier's safety data sheet.
    """
    return tuple(n for n, _, _ in _chemicals())


def general_safety() -> tuple[str, ...]:
    """Safety notes for every recipe (protective equipment, hot solutions, labelling, waste)."""
    note = _data().get("safety_note", "")
    return tuple(_data().get("safety_general", ())) + ((f"({note}.)",) if note else ())


def _step_safety(text: str, own: tuple[str, ...], temp_c) -> tuple[str, ...]:
    out = list(own)
    low = normalize_key(text)
    for note, match, exclude in _chemicals():
        if not note.hazardous:
            continue
        if any(m in low for m in match) and not any(x in low for x in exclude):
            out.append(f"{note.name}: {note.handling}.")
    if temp_c is not None and temp_c >= 60:
        out.append(f"Hot liquid at {temp_c:g} °C: heat-resistant gloves and goggles; never heat a closed container.")
    return tuple(dict.fromkeys(out))


@functools.lru_cache(maxsize=None)
def _specs() -> dict[str, _RecipeSpec]:
    raw = _data()["recipes"]
    by_name = {r["name"]: r for r in raw}
    out = {}
    for i, r in enumerate(raw):
        if "extends" in r:
            parent = copy.deepcopy(by_name[r["extends"]])
            inherit = r.get("inherit_steps")
            child = {k: v for k, v in r.items() if k not in ("extends", "inherit_steps")}
            merged = {**parent, **child}
            if inherit is not None:
                psteps = {s["id"]: s for s in parent["steps"]}
                merged["steps"] = [psteps[s] for s in inherit] + list(r.get("steps", []))
            r = merged
        out[r["name"]] = _RecipeSpec.parse(r, i)
    return out


# --------------------------------------------------------------------------
# Hooks: recipes whose amounts or properties come from other modules
# --------------------------------------------------------------------------
@dataclass
class _HookOut:
    numbers: dict = field(default_factory=dict)     # name -> Fraction, usable in expressions
    derived: dict = field(default_factory=dict)     # name -> (Fraction, unit, label), for display
    expected: dict = field(default_factory=dict)    # property -> value
    provenance: dict = field(default_factory=dict)  # property -> basis
    uncertainty: dict = field(default_factory=dict)  # property -> +- in its unit
    notes: list = field(default_factory=list)
    settings: list = field(default_factory=list)


def _hook_water(params: dict) -> _HookOut:
    from phantomkit import water

    t = float(params["temp_c"])
    c = float(water.sound_speed(t))
    rho = float(water.density(t, model="kell" if t > 40 else "tanaka"))
    import warnings

    with warnings.catch_warnings():  # +-0.5 C around the ends of the model's range
        warnings.simplefilter("ignore")
        lo, hi = max(t - 0.5, 0.0), min(t + 0.5, 100.0)
        du = abs(float(water.sound_speed(hi)) - float(water.sound_speed(lo))) * 0.5 / (hi - lo)
    return _HookOut(derived={"speed_m_per_s": (Fraction(c), "m/s", "speed of sound (phantomkit.water)")},
                    expected={"speed_m_per_s": c, "density_kg_per_m3": rho},
                    provenance={"speed_m_per_s": "model", "density_kg_per_m3": "model"},
                    uncertainty={"speed_m_per_s": du})


def _hook_water_ethanol(params: dict) -> _HookOut:
    from phantomkit import ethanol

    t = float(params["temp_c"])
    f = params.get("ethanol_fraction")
    speed = params.get("speed_m_per_s")
    if f is None:
        if speed is None:
            raise ValueError("water-ethanol needs speed_m_per_s or ethanol_fraction")
        f = float(ethanol.fraction_for_speed(float(speed), t))
    else:
        f = float(f)
    m = ethanol.mix(1.0, f, basis="volume", temp_c=t)
    c = float(ethanol.sound_speed(f, t))
    ff = Fraction(f)
    out = _HookOut(
        numbers={"ethanol_ml_per_l": Fraction(m.ethanol_ml), "water_ml_per_l": Fraction(m.water_ml)},
        derived={"speed_m_per_s": (Fraction(c), "m/s", "speed of sound (phantomkit.ethanol.sound_speed)"),
                 "ethanol_fraction": (ff, "(v/v)", "ethanol volume fraction of the unmixed liquids"),
                 "ethanol_pct": (ff * 100, "% v/v", "ethanol, percent by volume")},
        expected={"speed_m_per_s": c},
        provenance={"speed_m_per_s": "model"},
        uncertainty={"speed_m_per_s": 10.0},  # the recipe's note: good to perhaps +-10 m/s
        notes=[m.note],
    )
    out.settings.append(f"ethanol {_fmt_amount(ff * 100, '% v/v')}")
    return out


_HOOKS = {"water": _hook_water, "water_ethanol": _hook_water_ethanol}


# --------------------------------------------------------------------------
# Table 2 (agar-gelatin elasticity)
# --------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _table2_rows() -> tuple:
    from phantomkit import tables

    df = tables.agar_gelatin()
    rows = []
    for _, r in df.iterrows():
        rows.append((Fraction(str(float(r["gelatin_pct"]))), Fraction(str(float(r["agar_pct"]))),
                     Fraction(str(float(r["modulus_kpa"]))), float(r["modulus_sd_kpa"]),
                     str(r["mechanical_tissue_type"]), str(r["acoustic_tissue_type"])))
    return tuple(rows)


def table2_modulus(gelatin_pct, agar_pct) -> float | None:
    """Young's modulus of an agar-gelatin gel along the rows of thesis Table 2.

    Table 2 [45] (Dang et al. 2009) lists five compositions (gelatin 1-15 %,
    agar 0.5-5 %) and their moduli (22-117 kPa). A composition on a row
    gives that row's modulus; one on the straight line between two
    consecutive rows (both percentages at the same fraction t of the way)
    gives the modulus interpolated linearly at t -- an assumption of this
    toolkit. Anything else is not covered by the table.

    Parameters
    ----------
    gelatin_pct, agar_pct : float or fractions.Fraction
        Per-beaker percentages, % w/w (the convention of the thesis's own
        recipe, errata E10, assumed for Table 2 as well; see
        :func:`phantomkit.tables.agar_gelatin`).

    Returns
    -------
    float or None
        Modulus in kPa, or None if the composition is not on the table's
        polyline.

    Examples
    --------
    >>> table2_modulus(5, 2)
    33.0
    >>> table2_modulus(3.5, 1.5)   # half way between the 2/1 and 5/2 rows
    34.5
    >>> table2_modulus(11, 2) is None
    True
    """
    g = Fraction(str(gelatin_pct)) if not isinstance(gelatin_pct, Fraction) else gelatin_pct
    a = Fraction(str(agar_pct)) if not isinstance(agar_pct, Fraction) else agar_pct
    rows = _table2_rows()
    for r in rows:
        if r[0] == g and r[1] == a:
            return float(r[2])
    for r0, r1 in zip(rows, rows[1:]):
        tg = (g - r0[0]) / (r1[0] - r0[0])
        ta = (a - r0[1]) / (r1[1] - r0[1])
        if tg == ta and 0 <= tg <= 1:
            return float(r0[2] + tg * (r1[2] - r0[2]))
    return None


def table2_compositions(modulus_kpa) -> list[tuple[Fraction, Fraction, Fraction]]:
    """Compositions on the rows of thesis Table 2 with a given Young's modulus.

    Walks the table's rows in order (the polyline gelatin 1 %/agar 0.5 % ->
    2/1 -> 5/2 -> 12/4 -> 15/5) and returns every point where the linearly
    interpolated modulus equals ``modulus_kpa``. The modulus is not
    monotonic along the table (36 kPa at 2/1, 33 kPa at 5/2), so there can
    be up to three answers. Outside the table's range (22-117 kPa) the end
    row nearest in modulus is returned.

    Parameters
    ----------
    modulus_kpa : float
        Target Young's modulus, kPa (> 0).

    Returns
    -------
    list of (gelatin_pct, agar_pct, offset)
        Exact fractions; ``offset`` is how far the point is from the nearest
        measured row, as a fraction of its segment (0 on a row, at most
        1/2), so that callers can prefer measured compositions.

    Examples
    --------
    >>> [(float(g), float(a), float(o)) for g, a, o in table2_compositions(117)]
    [(15.0, 5.0, 0.0)]
    """
    e = Fraction(str(float(positive(modulus_kpa, "modulus_kpa", "kPa"))))
    rows = _table2_rows()
    out: list[tuple[Fraction, Fraction, Fraction]] = []
    for r0, r1 in zip(rows, rows[1:]):
        lo, hi = sorted((r0[2], r1[2]))
        if not lo <= e <= hi:
            continue
        t = Fraction(0) if r1[2] == r0[2] else (e - r0[2]) / (r1[2] - r0[2])
        g = r0[0] + t * (r1[0] - r0[0])
        a = r0[1] + t * (r1[1] - r0[1])
        if all((g, a) != (x[0], x[1]) for x in out):
            out.append((g, a, min(t, 1 - t)))
    if not out:
        r = min(rows, key=lambda r: abs(r[2] - e))
        out.append((r[0], r[1], Fraction(0)))
    return out


def _table2_row(g: Fraction, a: Fraction):
    for r in _table2_rows():
        if (r[0], r[1]) == (g, a):
            return r
    return None


def _table2_note(g: Fraction, a: Fraction) -> str:
    for r in _table2_rows():
        if (r[0], r[1]) == (g, a):
            return (f"Table 2 row gelatin {_fmt_decimal(g, 2)} %, agar {_fmt_decimal(a, 2)} %: "
                    f"{_fmt_decimal(r[2], 1)} ± {_fmt_decimal(Fraction(r[3]), 1)} kPa, mechanically "
                    f"{r[4]}, acoustically {r[5]} [45].")
    if table2_modulus(g, a) is not None:
        return ("Young's modulus interpolated linearly between two rows of Table 2 [45] "
                "(assumption of this toolkit).")
    return (f"Composition gelatin {_fmt_decimal(g, 2)} %, agar {_fmt_decimal(a, 2)} % (per beaker) is not "
            "on the rows of Table 2 [45]: Young's modulus not known.")


# --------------------------------------------------------------------------
# Building a recipe
# --------------------------------------------------------------------------
_PLACEHOLDER = re.compile(r"\{([A-Za-z_][A-Za-z0-9_]*)\}")


class _Ctx:
    """Exact amounts of one build, evaluated lazily (expressions may refer to
    later keys) and rendered into templates."""

    def __init__(self, spec: _RecipeSpec, volume: Fraction, params: dict, levels: dict,
                 applied: list[_OptionSpec], hook: _HookOut):
        self.spec = spec
        self.factor = volume / spec.volume
        self.volume = volume
        self.params = params
        self.levels = levels
        self.hook = hook
        self.ings: dict[str, _IngSpec] = {}
        for ing in spec.ingredients:
            self.ings[ing.key] = ing
        self.replacers: dict[str, list[str]] = {}
        for opt in applied:
            for ing in opt.ingredients:
                self.ings[ing.key] = ing
                if ing.replaces:
                    self.replacers.setdefault(ing.replaces, []).append(ing.key)
        # ingredients of additives that are not applied count as 0 in expressions
        self.absent = {ing.key for o in spec.options.values() for ing in o.ingredients} - set(self.ings)
        self.quant = {q["key"]: q for q in spec.quantities}
        self.cache: dict[str, Fraction | None] = {}
        self.busy: set[str] = set()
        self.conc: dict[str, Concentration] = {}

    # -- numbers -------------------------------------------------------
    def number(self, name: str) -> Fraction:
        if name == "volume_ml":
            return self.volume * 1000
        if name == "volume_l":
            return self.volume
        if name in self.ings or name in self.quant:
            v = self.amount(name)
            if v is None:
                raise ValueError(f"recipe {self.spec.name!r}: {name!r} has no amount but is used in an expression")
            return v
        if name in self.absent:
            return Fraction(0)
        if name in self.hook.numbers:
            return self.hook.numbers[name]
        if name in self.levels:
            return self.levels[name]
        if name in self.params:
            v = self.params[name]
            if v is None:
                raise ValueError(f"recipe {self.spec.name!r}: parameter {name!r} is not set")
            return v
        raise KeyError(f"recipe {self.spec.name!r}: unknown name {name!r} in an expression")

    def amount(self, key: str) -> Fraction | None:
        if key in self.cache:
            return self.cache[key]
        if key in self.busy:
            raise ValueError(f"recipe {self.spec.name!r}: circular amounts at {key!r}")
        self.busy.add(key)
        if key in self.quant:
            v = _eval_expr(self.quant[key]["expr"], self.number)
        else:
            ing = self.ings[key]
            if ing.amount is None:
                v = None
            elif ing.amount.expr is not None:
                v = _eval_expr(ing.amount.expr, self.number)
            else:
                v = ing.amount.literal * (self.factor if ing.scales else 1)
            if v is not None:
                for r in self.replacers.get(key, ()):
                    v -= self.number(r)
                if v < 0:
                    raise ValueError(f"recipe {self.spec.name!r}: the amount of {ing.name} would be negative "
                                     f"({float(v):g} {ing.unit}); the additives take more than it holds")
        self.busy.discard(key)
        self.cache[key] = v
        return v

    def concentrations(self) -> list[Concentration]:
        out = []
        for c in self.spec.concentrations:
            frac = _eval_expr(c["expr"], self.number)
            con = Concentration(key=c["key"], label=c["label"], fraction=frac, basis=c["basis"])
            self.conc[c["key"]] = con
            out.append(con)
        return out

    # -- text ----------------------------------------------------------
    def render(self, text: str | None) -> str | None:
        if text is None:
            return None
        return _PLACEHOLDER.sub(lambda m: self._render_one(m.group(1)), text)

    def _render_one(self, name: str) -> str:
        if name in self.hook.derived:
            v, unit, _ = self.hook.derived[name]
            return _fmt_amount(v, unit)
        if name in self.ings:
            return _fmt_amount(self.amount(name), self.ings[name].unit)
        if name in self.quant:
            return _fmt_amount(self.amount(name), self.quant[name]["unit"])
        if name in self.conc:
            c = self.conc[name]
            head = c.basis.split(" ")[0]
            return _fmt_percent(c.fraction) + (f" {head}" if head in ("w/w", "w/v", "v/v") else "")
        if name in self.levels or name in self.params:
            spec = self._level_spec(name)
            v = self.levels.get(name, self.params.get(name))
            return "(not set)" if v is None else _fmt_amount(v, spec.unit)
        if name == "volume":
            return _fmt_amount(self.volume, "l")
        raise KeyError(f"recipe {self.spec.name!r}: unknown placeholder {{{name}}}")

    def _level_spec(self, name: str) -> _ParamSpec:
        if name in self.spec.params:
            return self.spec.params[name]
        for o in self.spec.options.values():
            if o.level is not None and o.level.name == name:
                return o.level
        raise KeyError(name)  # pragma: no cover


def _apply_effect(eff: dict, level, prop: str, applied_names: set[str], extrapolated: list[str]):
    """Value of ``prop`` and its provenance (see :attr:`Expected.provenance`)."""
    model = eff["model"]
    if model == "set":
        return float(eff["value"]), "source"
    if level is None:
        return None, None
    if model == "linear":
        (l0, v0), (l1, v1) = eff["points"]
        v = v0 + (level - l0) * (v1 - v0) / (l1 - l0)
        valid = eff.get("valid")
        if valid is not None and not (valid[0] <= level <= valid[1]):
            extrapolated.append(f"{_PROPERTY_LABELS[prop]} ({eff.get('note', 'linear model')})")
            return float(v), "extrapolated"
        on_data = level == l0 or (level == l1 and _end_is_data(eff))
        return float(v), ("source" if on_data else "interpolated")
    if model == "table":
        levels = [Fraction(str(x)) for x in eff["levels"]]
        values = eff["values"]
        for mod, vals in eff.get("values_with", {}).items():
            if mod in applied_names:
                values = vals
        if level not in levels:
            raise ValueError(f"level {float(level):g} is not one of the source's levels "
                             f"{[float(x) for x in levels]}")
        return float(values[levels.index(level)]), "source"
    raise ValueError(f"recipe data: unknown effect model {model!r}")  # pragma: no cover


def _warn_beyond_data(opt, level) -> None:
    """ValidityWarning when an additive amount lies outside the range the source (or its reference) measured.

    The amount is still applied (within the additive's allowed range); the
    property it sets is then extrapolated along the straight line
    (:attr:`Expected.extrapolated` says so too).
    """
    for prop, eff in opt.effects.items():
        valid = eff.get("valid")
        if eff.get("model") != "linear" or valid is None or valid[0] <= level <= valid[1]:
            continue
        unit = opt.level.unit
        ratio = f" ({float(level / valid[1]):.1f}x the largest)" if valid[1] > 0 and level > valid[1] else ""
        warnings.warn(
            f"{opt.name} {_fmt_amount(level, unit)} lies outside the amounts the source measured "
            f"({_fmt_amount(valid[0], unit)} to {_fmt_amount(valid[1], unit)}){ratio}: the "
            f"{_PROPERTY_LABELS.get(prop, prop)} is extrapolated along a straight line, not known; make a test "
            f"batch and measure it, or stay within {_fmt_amount(valid[1], unit)}",
            ValidityWarning, stacklevel=3)


def _end_is_data(eff: dict) -> bool:
    """Whether the second point of a linear effect is a data point of the source.

    It is for the additives the source gives an amount and a value for
    (Metamucil 4 % -> 0.54, graphite 0.073 g/cm^3 -> 0.54, magnesium
    silicate's additives), whose second point is the end of the valid range;
    not for a slope (n-propanol in gelatin, +5 m/s at 1 %; in agar, a slope
    borrowed from gelatin), whose second point lies inside it.
    """
    valid = eff.get("valid")
    (_, _), (l1, _) = eff["points"]
    return valid is not None and l1 == valid[1]


def _expected(spec: _RecipeSpec, params: dict, levels: dict, applied: list[_OptionSpec],
              hook: _HookOut, render) -> Expected:
    e = spec.expected
    vals = {}
    prov: dict[str, str] = {}
    unc: dict[str, float] = {}
    given_prov = e.get("provenance", {})
    for prop in PROPERTIES:
        v = e.get(prop)
        vals[prop] = (float(v[0]), float(v[1])) if isinstance(v, list) else (None if v is None else float(v))
        if v is not None:
            prov[prop] = given_prov.get(prop) or ("range" if isinstance(v, list) else
                                                  "design target" if e.get("design_target") else "source")
    notes = [render(n) for n in e.get("notes", [])]
    extrapolated: list[str] = []
    names_applied = {o.name for o in applied}

    def put(prop, value_basis):
        value, basis = value_basis
        vals[prop] = value
        if value is None:
            prov.pop(prop, None)
        else:
            prov[prop] = basis

    for p in spec.params.values():
        for prop, eff in p.effects.items():
            if eff["model"] == "table2":
                g, a = params["gelatin_pct"], params["agar_pct"]
                vals[prop] = table2_modulus(g, a)
                notes.append(_table2_note(g, a))
                row = _table2_row(g, a)
                if vals[prop] is None:
                    prov.pop(prop, None)
                elif row is not None:
                    prov[prop], unc[prop] = "source", float(row[3])
                else:
                    prov[prop] = "interpolated"
            else:
                put(prop, _apply_effect(eff, params.get(p.name), prop, names_applied, extrapolated))
    for o in applied:
        lvl = levels.get(o.level.name) if o.level else None
        for prop, eff in o.effects.items():
            put(prop, _apply_effect(eff, lvl, prop, names_applied, extrapolated))
    vals.update(hook.expected)
    prov.update(hook.provenance)
    unc.update(hook.uncertainty)
    order = list(PROPERTIES)
    return Expected(**vals, notes=tuple(notes), extrapolated=tuple(extrapolated),
                    design_target=bool(e.get("design_target", False)),
                    provenance=tuple(sorted(((k, v) for k, v in prov.items() if vals.get(k) is not None),
                                            key=lambda kv: order.index(kv[0]))),
                    uncertainty=tuple(sorted(unc.items(), key=lambda kv: order.index(kv[0]))))


def _build(spec: _RecipeSpec, volume: Fraction, params: dict, additives: tuple) -> "Recipe":
    order = list(spec.options)
    additives = tuple(sorted(additives, key=lambda x: order.index(x[0])))
    applied = [spec.options[n] for n, _ in additives]
    levels = {spec.options[n].level.name: lv for n, lv in additives if spec.options[n].level is not None}
    hook = _HOOKS[spec.hook](params) if spec.hook else _HookOut()
    ctx = _Ctx(spec, volume, params, levels, applied, hook)

    ingredients = []
    for ing in spec.ingredients + [i for o in applied for i in o.ingredients]:
        ingredients.append(ing)
    concentrations = ctx.concentrations()
    render = ctx.render
    ing_objs = tuple(
        Ingredient(key=i.key, name=i.name, amount=ctx.amount(i.key), unit=i.unit, basis=render(i.basis),
                   note=render(i.note), group=i.group, from_source=i.from_source, scales=i.scales,
                   intermediate=i.intermediate)
        for i in ingredients)

    # steps: base steps, then each applied option's steps at its anchor
    # (earlier additives' steps at the same anchor stay first)
    seq: list[_StepSpec] = list(spec.steps)
    for o in applied:
        for s in o.steps:
            ids = [x.id for x in seq]
            if s.after is not None:
                i = ids.index(s.after) + 1
                while i < len(seq) and seq[i].after == s.after:
                    i += 1
                seq.insert(i, s)
            elif s.before is not None:
                seq.insert(ids.index(s.before), s)
            else:
                seq.append(s)
    def duration(s: _StepSpec):
        if s.duration_expr is not None:
            return float(_eval_expr(s.duration_expr, ctx.number))
        return s.duration_min

    steps = []
    for s in seq:
        text = render(s.text)
        steps.append(Step(text=text, temp_c=s.temp_c, duration_min=duration(s), from_source=s.from_source,
                          key=s.id, safety=_step_safety(text, tuple(render(x) for x in s.safety), s.temp_c)))
    steps = tuple(steps)

    quantities = tuple(Quantity(key=q["key"], label=q["label"], value=ctx.amount(q["key"]), unit=q["unit"])
                       for q in spec.quantities)
    quantities += tuple(Quantity(key=k, label=lab, value=v, unit=u) for k, (v, u, lab) in hook.derived.items())

    title = render(spec.title)
    if applied:
        title += " with " + ", ".join(render(o.title) for o in applied)
    notes = [render(n) for n in spec.notes]
    for o in applied:
        notes += [render(n) for n in o.notes]
    notes += hook.notes
    expected = _expected(spec, params, levels, applied, hook, render)

    r = Recipe(
        name=spec.name, title=title, volume_l=volume, ingredients=ing_objs, steps=steps,
        expected=expected, shelf_life=render(spec.shelf_life), preservative=render(spec.preservative),
        basis=render(spec.basis), notes=tuple(notes), errata=tuple(render(e) for e in spec.errata),
        source=spec.source, recommended=spec.recommended, recommendation=spec.recommendation,
        params=dict(params), additives=additives, concentrations=tuple(concentrations),
        quantities=quantities, form=spec.form,
    )
    object.__setattr__(r, "_spec", spec)
    object.__setattr__(r, "_extra_settings",
                       tuple(hook.settings) + tuple(render(o.title) for o in applied))
    return r


def _volume(volume_l) -> Fraction:
    v = _exact(volume_l, "volume_l", "l")
    if v <= 0:
        raise ValueError(f"volume_l must be positive (in l), got {float(v):g}")
    return v


# --------------------------------------------------------------------------
# Recipe
# --------------------------------------------------------------------------
@dataclass(frozen=True, repr=False)
class Recipe:
    """A phantom recipe at a given volume (frozen; methods return new ones).

    Attributes
    ----------
    name : str
        Canonical name (``"agar-gelatin"``).
    title : str
        Human-readable title, including the applied additives.
    volume_l : fractions.Fraction
        Batch volume, litres (exact).
    ingredients : tuple of Ingredient
        In the order of the source; same ingredient may appear in several
        groups (beakers): :meth:`shopping_list` adds them up.
    steps : tuple of Step
        Ordered steps, rendered with the amounts of this volume.
    expected : Expected
        Expected acoustic (and, where known, mechanical) properties.
    shelf_life, preservative : str or None
        As the source states them (None: not applicable).
    basis : str
        What the amounts and percentages refer to.
    notes, errata : tuple of str
        Remarks; where the source is wrong or ambiguous (errata in docs/errata.md).
    source : str
        Thesis section and reference numbers.
    recommended : bool
        False for silicone (thesis 3.9); ``recommendation`` gives the reason.
    recommendation : str
        Why (not) to use it.
    params : dict
        Current values of the recipe's parameters (exact, or None).
    additives : tuple of (str, Fraction or None)
        Applied additives/treatments and their levels.
    concentrations : tuple of Concentration
        Concentrations computed from the amounts, each with its basis.
    quantities : tuple of Quantity
        Derived amounts (surplus, amounts actually used, solved fractions).
    form : Form
        Physical form and use (liquid/gel/solid/paste, mouldable, holds a
        needle track, uses, stability, shelf life), thesis chapter III.
    """

    name: str
    title: str
    volume_l: Fraction
    ingredients: tuple[Ingredient, ...]
    steps: tuple[Step, ...]
    expected: Expected
    shelf_life: str | None
    preservative: str | None
    basis: str
    notes: tuple[str, ...]
    errata: tuple[str, ...]
    source: str
    recommended: bool
    recommendation: str
    params: dict = field(default_factory=dict, hash=False)
    additives: tuple = ()
    concentrations: tuple[Concentration, ...] = ()
    quantities: tuple[Quantity, ...] = ()
    form: Form | None = None

    # -- form, safety, fabrication ------------------------------------------
    @property
    def fabrication_ready(self) -> bool:
        """True when the source gives an amount for every ingredient to buy."""
        return not self.missing_amounts()

    def missing_amounts(self) -> tuple[str, ...]:
        """Ingredients the source gives no amount for (paraffin, silicone, magnesium silicate)."""
        return tuple(dict.fromkeys(i.name for i in self.ingredients if i.amount is None and not i.intermediate))

    def safety(self) -> tuple[SafetyNote, ...]:
        """Hazard and handling of each chemical in this recipe (this toolkit's advice).

        One :class:`SafetyNote` per chemical, hazardous ones first, in the
        order of the ingredients; see also :func:`general_safety`.
        """
        notes = []
        for i in self.ingredients:
            n = _chemical_of(i.name)
            if n is not None and n not in notes:
                notes.append(n)
        return tuple(sorted(notes, key=lambda n: not n.hazardous))

    def sheet(self, *, use_temp_c=25.0):
        """Printable fabrication sheet of this recipe (:func:`phantomkit.fabrication.fabrication_sheet`)."""
        from phantomkit.fabrication import fabrication_sheet

        return fabrication_sheet(self, use_temp_c=use_temp_c)

    # -- variants --------------------------------------------------------
    def scale(self, volume_l) -> "Recipe":
        """The same recipe for ``volume_l`` litres, computed exactly.

        Every amount is recomputed from the source's unscaled amounts with
        ``Fraction(str(volume_l)) / base_volume``, so scaling is exact and
        ``r.scale(k * v).scale(v) == r.scale(v)``. Times and temperatures do
        not scale; nor do amounts per something other than the batch (g per
        litre of CaCl2 bath, g per 100 g magnesium silicate).

        Parameters
        ----------
        volume_l : float, int or fractions.Fraction
            New batch volume in litres, > 0 and finite.

        Raises
        ------
        ValueError
            ``volume_l`` not positive or not finite.
        """
        return _build(self._spec, _volume(volume_l), self.params, self.additives)

    def with_additive(self, name: str, amount=None) -> "Recipe":
        """Switch on an additive or treatment of this recipe.

        Parameters
        ----------
        name : str
            One of :meth:`available_additives` (case/hyphen-insensitive,
            aliases accepted: "propanol", "calcium chloride", ...).
        amount : float, optional
            Its level, in the unit the additive names (``"% v/v"`` for
            n-propanol, ``"% w/v"`` for Metamucil, ``"g/cm³"`` for graphite).
            Default: the source's amount. Additives with a fixed amount
            (formalin, CaCl2, cellulose) take none.

        Raises
        ------
        ValueError
            Unknown additive (closest names suggested), amount out of range,
            an amount for a fixed additive or none where the source gives no
            default, or an additive the source gives as an alternative to
            one already applied (Metamucil vs graphite).
        """
        opt = self._option(name)
        spec: _RecipeSpec = self._spec
        what = f"amount of {opt.name} ({self.name})"
        if opt.level is None:
            if amount is not None:
                raise ValueError(f"{opt.name} has a fixed amount in the source; amount must be None")
            level = None
        else:
            level = opt.level.check(amount, what)
            if level is None:
                raise ValueError(f"give amount= for {opt.name} (in {opt.level.unit}): the source gives no "
                                 f"default; allowed {float(opt.level.min):g}-{float(opt.level.max):g}")
        current = [n for n, _ in self.additives if n != opt.name]
        for n in current:
            if n in opt.excludes or opt.name in spec.options[n].excludes:
                raise ValueError(f"{opt.name} and {n} are alternatives in the source; remove {n} first "
                                 f"(recipe.without_additive({n!r}))")
        additives = tuple((n, lv) for n, lv in self.additives if n != opt.name) + ((opt.name, level),)
        out = _build(spec, self.volume_l, self.params, additives)
        if level is not None:
            _warn_beyond_data(opt, level)
        return out

    def without_additive(self, name: str) -> "Recipe":
        """The recipe without an additive (no error if it was not applied)."""
        opt = self._option(name)
        return _build(self._spec, self.volume_l, self.params,
                      tuple((n, lv) for n, lv in self.additives if n != opt.name))

    def with_params(self, **values) -> "Recipe":
        """Change built-in parameters (see :meth:`parameters`).

        Examples: ``get("agar-gelatin").with_params(gelatin_pct=5, agar_pct=2)``
        (per-beaker % w/w), ``get("agar").with_params(n_propanol_pct=14.9)``,
        ``get("pva").with_params(cycles=4)``,
        ``get("water-ethanol").with_params(speed_m_per_s=1540, temp_c=20)``.
        ``None`` resets a parameter to the source's value.

        Raises
        ------
        ValueError
            Unknown parameter (closest names suggested), value out of range,
            or two parameters that exclude each other (water-ethanol
            ``speed_m_per_s`` and ``ethanol_fraction``).
        """
        spec: _RecipeSpec = self._spec
        params = dict(self.params)
        for k, v in values.items():
            if k not in spec.params:
                if not spec.params:
                    raise ValueError(f"recipe {self.name!r} has no parameters")
                raise unknown(f"parameter of recipe {self.name!r}", k, list(spec.params))
            p = spec.params[k]
            params[k] = p.check(v, k)
            for r in p.resets:
                if r in values and values[r] is not None and v is not None:
                    raise ValueError(f"give either {k} or {r}, not both")
                if r not in values:
                    params[r] = None
        return _build(spec, self.volume_l, params, self.additives)

    def available_additives(self) -> dict[str, str]:
        """Additives/treatments of this recipe: name -> description (with level unit)."""
        out = {}
        for o in self._spec.options.values():
            desc = o.description
            if o.level is not None:
                dflt = ("no default: give the amount" if o.level.default is None
                        else "default " + _fmt_amount(o.level.default, o.level.unit))
                desc += (f" [amount in {o.level.unit}, {float(o.level.min):g}-{float(o.level.max):g}, "
                         f"{dflt}]")
            out[o.name] = f"{o.kind}: {desc}"
        return out

    def parameters(self) -> dict[str, str]:
        """Built-in parameters: name -> current value, range and basis."""
        out = {}
        for p in self._spec.params.values():
            v = self.params.get(p.name)
            cur = "(not set)" if v is None else _fmt_amount(v, p.unit)
            rng = ""
            if p.min is not None or p.max is not None:
                lo = "" if p.min is None else f"{float(p.min):g}"
                hi = "" if p.max is None else f"{float(p.max):g}"
                rng = f", range {lo}-{hi}"
            out[p.name] = f"{cur}{rng}; {p.basis}"
        return out

    def levers(self) -> tuple[Lever, ...]:
        """How the source lets this recipe move its properties (all parameters
        and additives with an effect), for :mod:`phantomkit.planner`."""
        spec: _RecipeSpec = self._spec
        out = []

        def mk(name, kind, lv: _ParamSpec | None, prop, eff, excludes=()):
            model = eff["model"]
            kw = dict(name=name, kind=kind, level=lv.name if lv else "", property=prop, model=model,
                      unit=lv.unit if lv else "", min=lv.min if lv else None, max=lv.max if lv else None,
                      excludes=tuple(excludes), note=eff.get("note", ""))
            if model == "linear":
                kw.update(points=eff["points"], valid=eff.get("valid"))
            elif model == "table":
                kw.update(levels=tuple(Fraction(str(x)) for x in eff["levels"]),
                          values=tuple(eff["values"]), modifiers=tuple(eff.get("values_with", {})))
            elif model == "set":
                kw.update(values=(float(eff["value"]),))
            return Lever(**kw)

        for p in spec.params.values():
            for prop, eff in p.effects.items():
                out.append(mk(p.name, "param", p, prop, eff))
        for o in spec.options.values():
            for prop, eff in o.effects.items():
                out.append(mk(o.name, "additive", o.level, prop, eff, o.excludes))
        return tuple(out)

    def settings(self) -> tuple[str, ...]:
        """What differs from the source's recipe, in words: the parameters
        (all of them, once one of them differs from the source), solved
        quantities and the applied additives (e.g. ``"n-propanol 8.2 % v/v"``)."""
        spec: _RecipeSpec = self._spec
        out = []
        changed = any(self.params.get(p.name) != p.default for p in spec.params.values())
        for p in spec.params.values():  # all of them once one differs from the source
            v = self.params.get(p.name)
            if changed and v is not None:
                out.append(f"{p.label} {_fmt_amount(v, p.unit)}")
        return tuple(out) + self._extra_settings

    # -- lookups ----------------------------------------------------------
    def ingredient(self, key_or_name: str) -> Ingredient:
        """An ingredient by key (``"water_a"``) or by name if unique (``"gelatin"``)."""
        for i in self.ingredients:
            if i.key == key_or_name:
                return i
        k = normalize_key(key_or_name)
        hits = [i for i in self.ingredients if normalize_key(i.name) == k]
        if len(hits) == 1:
            return hits[0]
        if len(hits) > 1:
            raise ValueError(f"{key_or_name!r} is ambiguous in {self.name!r}; use a key: "
                             f"{[i.key for i in hits]}")
        raise unknown(f"ingredient of {self.name!r}", key_or_name, [i.key for i in self.ingredients])

    def concentration(self, key: str) -> Concentration:
        """A concentration by key (``"gelatin_beaker"``)."""
        for c in self.concentrations:
            if c.key == key:
                return c
        raise unknown(f"concentration of {self.name!r}", key, [c.key for c in self.concentrations])

    def quantity(self, key: str) -> Fraction:
        """A derived amount by key (``"agar_solution_surplus"``, ``"ethanol_fraction"``)."""
        for q in self.quantities:
            if q.key == key:
                return q.value
        raise unknown(f"quantity of {self.name!r}", key, [q.key for q in self.quantities])

    # -- printing ---------------------------------------------------------
    def shopping_list(self) -> str:
        """Printable shopping list: each ingredient once, summed over beakers
        and steps (intermediates made within the recipe are left out)."""
        agg: dict[tuple, dict] = {}
        for i in self.ingredients:
            if i.intermediate:
                continue
            k = (normalize_key(i.name), i.unit)
            e = agg.setdefault(k, {"name": i.name, "unit": i.unit, "total": Fraction(0), "parts": [],
                                   "none": False, "from_source": True, "scales": i.scales})
            if i.amount is None:
                e["none"] = True
            else:
                e["total"] += i.amount
            e["parts"].append(i)
            e["from_source"] &= i.from_source
        lines = [f"Shopping list: {self.title} ({_fmt_amount(self.volume_l, 'l')})"]
        width = max([len(e["name"]) for e in agg.values()] + [10])
        for e in agg.values():
            amt = _fmt_amount(None if e["none"] else e["total"], e["unit"])
            line = f"  {e['name']:<{width}}  {amt}"
            if len(e["parts"]) > 1 and not e["none"]:
                line += "  (" + " + ".join(f"{p.display()} {p.group or 'main'}" for p in e["parts"]) + ")"
            if not e["from_source"]:
                line += "  [not from the source]"
            lines.append(line)
        if len(lines) == 1:
            lines.append("  (no ingredients given by the source)")
        return "\n".join(lines)

    def step_list(self) -> str:
        """Printable numbered steps."""
        lines = [f"Steps: {self.title} ({_fmt_amount(self.volume_l, 'l')})"]
        if not self.steps:
            lines.append("  (the source gives no procedure)")
        for n, s in enumerate(self.steps, 1):
            lines.append(f"  {n:2d}. {s}")
        return "\n".join(lines)

    def describe(self) -> str:
        """Everything: shopping list, ingredients with their basis, steps,
        expected properties, concentrations, notes and errata."""
        out = [self.title, "=" * min(len(self.title), 100),
               f"recipe {self.name!r}, {_fmt_amount(self.volume_l, 'l')}; source: {self.source}"]
        if not self.recommended:
            out.append("")
            out.append(self.recommendation)
        out += ["", self.shopping_list(), "", "Ingredients:"]
        group = None
        for i in self.ingredients:
            if i.group != group:
                if i.group or group:
                    out.append(f"  [{i.group or 'other'}]")
                group = i.group
            extra = "; ".join(x for x in (i.basis, i.note) if x)
            flag = "" if i.from_source else " [not from the source]"
            out.append(f"    {i.display()} {i.name}{flag}" + (f"  ({extra})" if extra else ""))
        if self.concentrations:
            out += ["", "Concentrations (computed from the amounts):"]
            out += [f"  {c}" for c in self.concentrations]
        if self.quantities:
            out += ["", "Derived amounts:"]
            out += [f"  {q}" for q in self.quantities]
        out += ["", self.step_list(), "", "Expected properties:"]
        out += [f"  {line}" for line in str(self.expected).splitlines()]
        out += [f"  ({n})" for n in self.expected.notes]
        if self.expected.extrapolated:
            out += [f"  EXTRAPOLATED beyond the source's data: {x}" for x in self.expected.extrapolated]
        if self.expected.design_target:
            out.append("  (these are the source's design target, not a measurement)")
        if self.form is not None:
            out += ["", f"Form: {self.form.describe()}", f"Stability: {self.form.stability}"]
        hazards = [n for n in self.safety() if n.hazardous]
        if hazards:
            out += ["", "Safety (this toolkit's advice; the source gives none):"] + [f"  - {n}" for n in hazards]
        out += ["", f"Shelf life: {self.shelf_life or 'not stated'}",
                f"Preservative: {self.preservative or 'none'}", f"Basis: {self.basis}",
                f"Recommendation: {self.recommendation}"]
        if self.notes:
            out += ["", "Notes:"] + [f"  - {n}" for n in self.notes]
        if self.errata:
            out += ["", "Errata (where the source is wrong or ambiguous):"] + [f"  - {e}" for e in self.errata]
        if self.settings():
            out += ["", "Changed from the source: " + "; ".join(self.settings())]
        avail = self.available_additives()
        if avail:
            out += ["", "Available additives (command line: phantomkit recipe "
                        f"{self.name} --additive NAME[=AMOUNT]; Python: recipe.with_additive(name, amount=None)):"]
            out += [f"  {k}: {v}" for k, v in avail.items()]
        prm = self.parameters()
        if prm:
            out += ["", f"Parameters (command line: phantomkit recipe {self.name} --param NAME=VALUE; "
                        "Python: recipe.with_params(name=value)):"]
            out += [f"  {k} = {v}" for k, v in prm.items()]
        return "\n".join(out)

    def __str__(self) -> str:
        return self.describe()

    def __repr__(self) -> str:
        extra = f", additives={[n for n, _ in self.additives]}" if self.additives else ""
        return f"<Recipe {self.name!r}, {_fmt_amount(self.volume_l, 'l')}{extra}>"

    def to_frame(self) -> pd.DataFrame:
        """Ingredients as a DataFrame.

        Columns: ``group``, ``ingredient``, ``key``, ``amount`` (float, in
        ``unit``; NaN where the source gives none), ``unit``, ``display``
        (rounded, with unit), ``basis``, ``note``, ``from_source``,
        ``scales``, ``intermediate``.
        """
        rows = [{"group": i.group, "ingredient": i.name, "key": i.key,
                 "amount": np.nan if i.amount is None else float(i.amount), "unit": i.unit,
                 "display": i.display(), "basis": i.basis, "note": i.note, "from_source": i.from_source,
                 "scales": i.scales, "intermediate": i.intermediate} for i in self.ingredients]
        return pd.DataFrame(rows, columns=["group", "ingredient", "key", "amount", "unit", "display", "basis",
                                           "note", "from_source", "scales", "intermediate"])

    # -- internals --------------------------------------------------------
    def _option(self, name: str) -> _OptionSpec:
        spec: _RecipeSpec = self._spec
        if not isinstance(name, str):
            raise TypeError(f"additive name must be a string, got {name!r}")
        if not spec.options:
            raise ValueError(f"recipe {self.name!r} has no additives")
        key = normalize_key(name)
        for o in spec.options.values():
            if key == normalize_key(o.name) or key in {normalize_key(a) for a in o.aliases}:
                return o
        raise unknown(f"additive of recipe {self.name!r}", name, list(spec.options))

    @property
    def base_volume_l(self) -> Fraction:
        """The volume the source's amounts are for, litres."""
        return self._spec.volume


# --------------------------------------------------------------------------
# Module API
# --------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _base(name: str) -> Recipe:
    spec = _specs()[name]
    params = {k: p.default for k, p in spec.params.items()}
    return _build(spec, spec.volume, params, ())


def names() -> list[str]:
    """Canonical names of all recipes, in the order of the thesis."""
    return list(_specs())


def _resolve(name: str) -> str:
    if not isinstance(name, str):
        raise TypeError(f"recipe name must be a string, got {name!r}")
    specs = _specs()
    key = normalize_key(name)
    table = {}
    for s in specs.values():
        table.setdefault(normalize_key(s.name), s.name)
        for a in s.aliases:
            table.setdefault(normalize_key(a), s.name)
    if key in table:
        return table[key]
    bag = sorted(key.split())
    for k, v in table.items():
        if sorted(k.split()) == bag:
            return v
    raise unknown("recipe", name, list(specs))


def get(name: str) -> Recipe:
    """A recipe at the source's volume.

    Parameters
    ----------
    name : str
        Recipe name or alias; case, blanks, hyphens, underscores and word
        order are ignored ("agar-gelatin", "Agar Gelatin", "soft-tissue
        agar-gelatin", "gelatine", "silicon", "liquid evaporated milk").

    Returns
    -------
    Recipe

    Raises
    ------
    ValueError
        Unknown name; the message lists the closest recipe names.
    """
    return _base(_resolve(name))


def all_recipes() -> list[Recipe]:
    """Every recipe at the source's volume, in the order of the thesis."""
    return [_base(n) for n in names()]


def planner_recipes() -> list[Recipe]:
    """The recipes the planner ranks: all phantoms, without the evaporated-milk
    base (an ingredient) and the cancerous inclusion (the planner tunes the
    agar-gelatin composition instead)."""
    return [_base(n) for n, s in _specs().items() if s.planner]


def water_ethanol(speed_m_per_s=1560.0, *, temp_c=25.0, volume_l=1.0) -> Recipe:
    """The water-ethanol mixture for a target speed of sound.

    Parameters
    ----------
    speed_m_per_s : float, optional
        Target speed in m/s (default 1560, the source's).
    temp_c : float, optional
        Mixture temperature in °C (default 25).
    volume_l : float, optional
        Batch volume in litres (default 1).

    Returns
    -------
    Recipe
        Amounts from :func:`phantomkit.ethanol.fraction_for_speed` and
        :func:`phantomkit.ethanol.mix` (corrected model, v/v of the unmixed
        liquids). The source's "7.2 ml + 928 ml" is noted as an erratum
        (errata E5).

    Raises
    ------
    ValueError
        If the speed cannot be reached at that temperature.
    """
    return get("water-ethanol").with_params(speed_m_per_s=speed_m_per_s, temp_c=temp_c).scale(volume_l)
