"""Water-ethanol mixtures: speed of sound (thesis eq. 7) and mixing volumes.

Adding a little ethanol to water raises its speed of sound, so a water-ethanol
mixture can be tuned to tissue-like speeds (thesis section 3.2). The thesis
gives a regression for the speed (eq. 7, attributed to [36]: M. Vatandas,
A. Koc and C. Koc, "Ultrasonic velocity measurements in ethanol-water and
methanol-water mixtures", Eur. Food Res. Technol. 225(3-4), 525-532, 2007)::

    C_we = 1606.9 - 121.7 E + 121.7 W - 4.7 T + 245.5 E W - 1.1 E T
           + 1.1 W T - 245.5 E^2 - 245.5 W^2 - 0.01 T^2 + 521.8 E W^2
           - 521.8 W E^2 + 0.003 E T^2 + 2.9 E T - 0.003 W T^2 + 5.6 W^2 T

with E and W the ethanol and water fractions (W = 1 - E) and T in C.

What is wrong with it (errata E5)
-----------------------------------
- At E = 0 it does not give water: 1524.975 m/s at 25 C where pure water
  is 1496.73 m/s (+28 m/s); the offset is +54.5 m/s at 10 C and +13.4 m/s at
  40 C. So either the transcription or the regression's intercept is off.
- The E*T term appears twice (-1.1 ET and +2.9 ET). They are kept as printed
  (net +1.8 ET); model ``"thesis-eq7"`` reproduces the printed formula.
- The worked example ("1560 m/s ... E = 0.072, W = 0.9993, T = 25 C") is
  inconsistent: W should be 1 - E = 0.928; eq. 7 gives 1568.6 m/s with
  W = 0.928 and 1570.8 m/s with W = 0.9993, not 1560 m/s (eq. 7 reaches
  1560 m/s at E = 0.054). And "7.2 ml ethanol and 928 ml distilled water"
  for 1 l is 0.77 % ethanol; 7.2 % of 1 l is 72 ml (72 + 928 = 1000 ml), so
  7.2 ml is a slip for 72 ml.

What this module does instead
-----------------------------
The default model ``"corrected"`` keeps the regression's *excess* over its
own zero-ethanol value and adds it to the speed of pure water::

    c(E, T) = water.sound_speed(T) + [eq7(E, T) - eq7(0, T)]

so it equals pure water at E = 0 by construction. At 25 C it gives
1540.4 m/s at E = 0.072 (the thesis's 7.2 %, which is then a soft-tissue
1540 m/s mixture) and 1560 m/s at E = 0.127.

Fraction basis. The thesis never says whether E is a volume or a mass
fraction; it turns E directly into millilitres ("7.2 % ... ml ethanol"), so
the models take E as the **volume fraction of the unmixed liquids** (v/v;
the alcohol content of beverages is conventionally stated in % vol, e.g.
wein-plus glossary, "volume percent"). I could not
retrieve the original paper [36] through the project's search tool to
confirm the basis, the concentration range or the temperature range it was
fitted over. Every function that takes or returns a fraction also accepts
``basis="mass"``: the mass fraction is converted to and from the volume
fraction with the densities of the two unmixed liquids *at the mixture's
temperature* (:func:`mass_to_volume_fraction`, :func:`volume_to_mass_fraction`;
water from :func:`phantomkit.water.density`, ethanol from
:func:`ethanol_density`), so the same mixture has the same speed on either
basis. (The same authors' companion study of liquids under thermal
cycling, Koc & Vatandas, Food Res. Int. 39, 1076-1083, 2006, worked at
1.0 MHz through-transmission between 5 and 50 C.)

Validity range. Without the original data, the range is chosen
conservatively from what the thesis implies (one mixture, E = 0.072, near
25 C): ``VALID_FRACTION = (0, 0.15)`` and ``VALID_TEMP_C = (15, 35)``. On it
the corrected model rises monotonically with E (its maximum is at
E = 0.218 at 20 C, 0.205 at 25 C, 0.192 at 30 C, 0.179 at 35 C, then it falls,
which is the behaviour reported for real water-ethanol mixtures: the speed
rises with ethanol to a maximum somewhere near 15-20 % ethanol and falls
towards pure ethanol's ~1160 m/s). Outside it a :class:`ValidityWarning` is
emitted; outside [0, 1] a ``ValueError``.

Physics check. The corrected model's excess over water is +35 m/s at 5 %,
+60 m/s at 10 %, +82 m/s at its 22 % maximum (20 C), and pure ethanol would
come out at 1143 m/s at 20 C (measured: about 1162 m/s at 20 C, Kaye & Laby
via the Emerson 7951 manual data table; -1.6 %). I could not find a
published table of measured water-ethanol speeds through the search tool
(Giacomini 1947, J. Acoust. Soc. Am. 19, 701, and Martin & Spinks 2001,
Ultrasound Med. Biol. 27, 289, are the usual sources); the rise-then-fall
shape is confirmed qualitatively (e.g. NIST REFPROP issue #672 notes that
the measured speed *increases* with ethanol below a fraction of about 0.2),
but the size of the excess is not checked against measurements here, so
its accuracy is unknown: measure the mixture in the water tank (eq. 1)
before relying on it.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import Polynomial
from scipy.optimize import brentq

from phantomkit import water
from phantomkit._validate import (
    ValidityWarning,
    choice,
    in_range,
    positive,
    scalar_or_array,
    warn_outside,
)

__all__ = [
    "MODELS",
    "BASES",
    "VALID_FRACTION",
    "VALID_TEMP_C",
    "ETHANOL_DENSITY_20C",
    "thesis_eq7",
    "sound_speed",
    "peak_fraction",
    "fraction_for_speed",
    "ethanol_density",
    "volume_to_mass_fraction",
    "mass_to_volume_fraction",
    "Mix",
    "mix",
]

#: Speed-of-sound models: default ``"corrected"``, and the printed eq. 7.
MODELS = ("corrected", "thesis-eq7")
#: Fraction bases accepted by :func:`mix`.
BASES = ("volume", "mass")
#: Ethanol fractions over which the models are considered valid (see module doc).
VALID_FRACTION = (0.0, 0.15)
#: Temperatures (C) over which the models are considered valid (see module doc).
VALID_TEMP_C = (15.0, 35.0)
#: Density of ethanol at 20 C in kg/m^3.
ETHANOL_DENSITY_20C = 789.3

# Ethanol density vs temperature (K): cubic from Landolt-Boernstein IV/8G
# (2000), as used in tloimer/membrane (ethanol/rho.m), valid 191-400 K. Only
# its relative change is used, anchored to ETHANOL_DENSITY_20C.
_ETHANOL_RHO_K = (1.16239e3, -2.25788, 5.30621e-3, -6.63070e-6)


def _eq7(e, t, w=None):
    """Thesis eq. (7) exactly as printed. Works on arrays and on Polynomials."""
    if w is None:
        w = 1 - e
    return (
        1606.9
        - 121.7 * e
        + 121.7 * w
        - 4.7 * t
        + 245.5 * e * w
        - 1.1 * e * t
        + 1.1 * w * t
        - 245.5 * e**2
        - 245.5 * w**2
        - 0.01 * t**2
        + 521.8 * e * w**2
        - 521.8 * w * e**2
        + 0.003 * e * t**2
        + 2.9 * e * t  # the second E*T term, kept as printed (errata E5)
        - 0.003 * w * t**2
        + 5.6 * w**2 * t
    )


def _fraction(value, name="ethanol_fraction") -> np.ndarray:
    return in_range(value, name, 0.0, 1.0, "fraction, 0-1")


def thesis_eq7(ethanol_fraction, temp_c, water_fraction=None):
    """Thesis eq. (7) exactly as printed, in m/s.

    Parameters
    ----------
    ethanol_fraction : float or array_like
        E, ethanol fraction in [0, 1] (not percent).
    temp_c : float or array_like
        T, temperature in C (0-100).
    water_fraction : float or array_like, optional
        W. Default ``1 - E``. Only given to reproduce the thesis's worked
        example, which uses ``E = 0.072`` with ``W = 0.9993`` (inconsistent,
        errata E5).

    Returns
    -------
    float or numpy.ndarray
        Speed in m/s. ``thesis_eq7(0, 25)`` is 1524.975, not pure water's
        1496.7 (errata E5); ``thesis_eq7(0.072, 25, 0.9993)`` is 1570.84,
        not the 1560 m/s the thesis states.

    Notes
    -----
    No validity warnings are issued here; use :func:`sound_speed` with
    ``model="thesis-eq7"`` for the checked interface.
    """
    e = _fraction(ethanol_fraction)
    t = water._temperature(temp_c)
    w = None if water_fraction is None else _fraction(water_fraction, "water_fraction")
    return scalar_or_array(np.asarray(_eq7(e, t, w), dtype=float))


def _excess(e, t):
    """eq7(E, T) - eq7(0, T), the part of eq. 7 that depends on ethanol."""
    return _eq7(e, t) - _eq7(np.zeros_like(e), t)


def _speed(e, t, key, water_model):
    """Speed without validity warnings (inputs already validated)."""
    if key == "thesis-eq7":
        return np.asarray(_eq7(e, t), dtype=float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        cw = np.asarray(water.sound_speed(t, model=water_model), dtype=float)
    return cw + _excess(e, t)


def sound_speed(ethanol_fraction, temp_c, model: str = "corrected", water_model: str = "marczak", *,
                basis: str = "volume"):
    """Speed of sound in a water-ethanol mixture (thesis eq. 7), in m/s.

    Parameters
    ----------
    ethanol_fraction : float or array_like
        Ethanol fraction E of the unmixed liquids, in [0, 1] (0.072 for
        "7.2 %"), on ``basis``. See the module notes on the fraction basis.
    temp_c : float or array_like
        Mixture temperature in C (0-100). Broadcast against
        ``ethanol_fraction``.
    model : {"corrected", "thesis-eq7"}, optional
        ``"corrected"`` (default): ``water.sound_speed(T) + eq7(E, T) -
        eq7(0, T)``, equal to pure water at E = 0. ``"thesis-eq7"``: eq. 7 as
        printed in the thesis (1525 m/s for pure water at 25 C; errata E5).
    water_model : str, optional
        Pure-water model for ``"corrected"``, see
        :func:`phantomkit.water.sound_speed` (default ``"marczak"``).
    basis : {"volume", "mass"}, optional
        What ``ethanol_fraction`` is a fraction of (keyword only). The
        models are written in the volume fraction; a mass fraction is first
        converted with :func:`mass_to_volume_fraction` at ``temp_c``
        (0.1 by mass at 25 C is 0.1237 by volume: 1559.2 m/s).

    Returns
    -------
    float or numpy.ndarray
        Speed of sound in m/s. Corrected model at 25 C: 1496.73 (E = 0),
        1540.35 (E = 0.072), 1565.0 (E = 0.15).

    Raises
    ------
    ValueError
        ``ethanol_fraction`` outside [0, 1], ``temp_c`` outside 0-100 C, or
        an unknown model name.

    Warns
    -----
    ValidityWarning
        ``ethanol_fraction`` outside ``VALID_FRACTION`` = (0, 0.15) or
        ``temp_c`` outside ``VALID_TEMP_C`` = (15, 35) C.
    """
    key = choice(model, "model", MODELS)
    b = choice(basis, "basis", BASES)
    e = _fraction(ethanol_fraction)
    t = water._temperature(temp_c)
    e, t = np.broadcast_arrays(e, t)
    if b == "mass":
        e = _mass_to_volume(e, t)
    name = "ethanol_fraction" if b == "volume" else "ethanol volume fraction (from the mass fraction)"
    warn_outside(e, name, *VALID_FRACTION, f"the {key} water-ethanol model")
    warn_outside(t, "temp_c", *VALID_TEMP_C, f"the {key} water-ethanol model", "C")
    return scalar_or_array(_speed(e, t, key, water_model))


def _peak(t: float) -> float:
    """Ethanol fraction of the regression's speed maximum at temperature t."""
    p = _eq7(Polynomial([0.0, 1.0]), float(t))  # cubic in E
    d = p.deriv()
    roots = [r.real for r in d.roots() if abs(r.imag) < 1e-12 and 0.0 < r.real < 1.0]
    maxima = [r for r in roots if p.deriv(2)(r) < 0]
    return float(min(maxima)) if maxima else (1.0 if d(0.5) > 0 else 0.0)


def peak_fraction(temp_c):
    """Ethanol fraction at which the eq. (7) speed is largest.

    The same for both models (they differ by a term independent of E).
    The inverse :func:`fraction_for_speed` works on ``[0, peak_fraction]``,
    the rising branch.

    Parameters
    ----------
    temp_c : float or array_like
        Temperature in C (0-100).

    Returns
    -------
    float or numpy.ndarray
        Fraction in [0, 1]: 0.218 at 20 C, 0.205 at 25 C, 0.192 at 30 C.
    """
    t = water._temperature(temp_c)
    out = np.vectorize(_peak, otypes=[float])(t)
    return scalar_or_array(out)


def fraction_for_speed(speed, temp_c, model: str = "corrected", water_model: str = "marczak", *,
                       basis: str = "volume"):
    """Ethanol fraction that gives a target speed of sound (inverse of eq. 7).

    Solved with a bracketing root finder (``scipy.optimize.brentq``) on the
    rising branch ``0 <= E <= peak_fraction(T)``, where the speed is
    monotonic in E (beyond the maximum the same speed recurs at a second,
    higher fraction, which is not returned).

    Parameters
    ----------
    speed : float or array_like
        Target speed in m/s (> 0).
    temp_c : float or array_like
        Mixture temperature in C (0-100). Broadcast against ``speed``.
    model, water_model : str, optional
        As for :func:`sound_speed`.
    basis : {"volume", "mass"}, optional
        The basis of the returned fraction (keyword only). The volume
        fraction is solved and, for ``"mass"``, converted with
        :func:`volume_to_mass_fraction` at ``temp_c``.

    Returns
    -------
    float or numpy.ndarray
        Ethanol fraction E in [0, peak] on ``basis``. Corrected model at
        25 C: 0.0712 for 1540 m/s, 0.1269 for 1560 m/s (by volume; 0.1027 by
        mass).

    Raises
    ------
    ValueError
        If the speed cannot be reached at that temperature; the message
        names the achievable range (pure water up to the maximum).

    Warns
    -----
    ValidityWarning
        If the answer lies outside ``VALID_FRACTION`` or ``temp_c`` outside
        ``VALID_TEMP_C``.
    """
    key = choice(model, "model", MODELS)
    b = choice(basis, "basis", BASES)
    c = positive(speed, "speed", "m/s")
    t = water._temperature(temp_c)
    c, t = np.broadcast_arrays(c, t)
    out = np.empty(c.shape, dtype=float)
    for idx in np.ndindex(c.shape):
        ti, ci = float(t[idx]), float(c[idx])
        e_max = _peak(ti)
        lo = float(_speed(np.asarray(0.0), np.asarray(ti), key, water_model))
        hi = float(_speed(np.asarray(e_max), np.asarray(ti), key, water_model))
        if not lo <= ci <= hi:
            raise ValueError(
                f"speed {ci:g} m/s cannot be reached at {ti:g} C with the {key} water-ethanol "
                f"model: the achievable range is [{lo:.2f}, {hi:.2f}] m/s (ethanol fraction "
                f"0 to {e_max:.3f}, the rising branch up to the speed maximum)"
            )
        if ci == lo:
            out[idx] = 0.0
        elif ci == hi:
            out[idx] = e_max
        else:
            f = lambda e: float(_speed(np.asarray(e), np.asarray(ti), key, water_model)) - ci  # noqa: E731
            out[idx] = brentq(f, 0.0, e_max, xtol=1e-14, rtol=1e-14, maxiter=200)
    hi_valid = VALID_FRACTION[1]
    shown = np.where(np.abs(out - hi_valid) < 1e-9, hi_valid, out)  # ignore root-finder overshoot
    warn_outside(shown, "ethanol fraction", *VALID_FRACTION, f"the {key} water-ethanol model")
    warn_outside(t, "temp_c", *VALID_TEMP_C, f"the {key} water-ethanol model", "C")
    if b == "mass":
        out = _volume_to_mass(out, t)
    return scalar_or_array(out)


def ethanol_density(temp_c=20.0):
    """Density of pure ethanol in kg/m^3.

    ``ETHANOL_DENSITY_20C`` (789.3 kg/m^3) at 20 C, scaled with the relative
    temperature dependence of the Landolt-Boernstein IV/8G (2000) cubic
    (about -0.86 kg/m^3 per C near room temperature: 785.0 at 25 C).

    Parameters
    ----------
    temp_c : float or array_like, optional
        Temperature in C, -80 to 78 (ethanol boils at 78 C). Default 20.

    Returns
    -------
    float or numpy.ndarray
        Density in kg/m^3.
    """
    t = in_range(temp_c, "temp_c", -80.0, 78.0, "C")

    def lb(tc):
        return np.polynomial.polynomial.polyval(np.asarray(tc) + 273.15, _ETHANOL_RHO_K)

    return scalar_or_array(ETHANOL_DENSITY_20C * lb(t) / lb(20.0))


def _densities(t) -> tuple[np.ndarray, np.ndarray]:
    """Densities (kg/m^3) of ethanol and water at t (C), quietly (t already validated)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        rho_w = np.asarray(water.density(t, model="tanaka" if np.all(np.asarray(t) <= 40.0) else "kell"),
                           dtype=float)
    rho_e = np.asarray(ethanol_density(np.minimum(t, 78.0)), dtype=float)
    return rho_e, rho_w


def _volume_to_mass(ev, t):
    rho_e, rho_w = _densities(t)
    me, mw = ev * rho_e, (1.0 - ev) * rho_w
    return me / (me + mw)


def _mass_to_volume(em, t):
    rho_e, rho_w = _densities(t)
    ve, vw = em / rho_e, (1.0 - em) / rho_w
    return ve / (ve + vw)


def _basis_temperature(temp_c) -> np.ndarray:
    t = in_range(temp_c, "temp_c", 0.0, 78.0, "C (ethanol boils at 78 C)")
    return t


def volume_to_mass_fraction(volume_fraction, temp_c=20.0):
    """Ethanol mass fraction of a mixture given by its volume fraction.

    ``w = E rho_e / (E rho_e + (1 - E) rho_w)`` with ``E`` the ethanol volume
    fraction of the *unmixed* liquids and the densities of pure ethanol
    (:func:`ethanol_density`) and pure water (:func:`phantomkit.water.density`)
    at ``temp_c``. Mixing contracts the volume but conserves mass, so the
    mass fraction is exact for the unmixed volumes.

    Parameters
    ----------
    volume_fraction : float or array_like
        E in [0, 1] (v/v of the unmixed liquids).
    temp_c : float or array_like, optional
        Temperature of the liquids when measured out, C (0-78; default 20).

    Returns
    -------
    float or numpy.ndarray
        Mass fraction in [0, 1]. At 25 C: 0.1269 by volume is 0.1027 by mass.
    """
    e = _fraction(volume_fraction, "volume_fraction")
    t = _basis_temperature(temp_c)
    e, t = np.broadcast_arrays(e, t)
    return scalar_or_array(_volume_to_mass(e, t))


def mass_to_volume_fraction(mass_fraction, temp_c=20.0):
    """Ethanol volume fraction (unmixed liquids) of a mixture given by its mass fraction.

    ``E = (w / rho_e) / (w / rho_e + (1 - w) / rho_w)``, the inverse of
    :func:`volume_to_mass_fraction` at the same temperature.

    Parameters
    ----------
    mass_fraction : float or array_like
        Ethanol mass fraction in [0, 1].
    temp_c : float or array_like, optional
        Temperature of the liquids, C (0-78; default 20).

    Returns
    -------
    float or numpy.ndarray
        Volume fraction in [0, 1]. At 25 C: 0.1 by mass is 0.1237 by volume.
    """
    w = _fraction(mass_fraction, "mass_fraction")
    t = _basis_temperature(temp_c)
    w, t = np.broadcast_arrays(w, t)
    return scalar_or_array(_mass_to_volume(w, t))


_MIX_NOTE = (
    "Volumes are of the unmixed liquids, each measured separately at the given "
    "temperature. Water-ethanol mixing contracts: the mixture's volume is a little "
    "less than ethanol_ml + water_ml (about 1 % at 10 % ethanol by mass, 3.6 % for "
    "equal volumes), so for an exact final volume top up with the mixture, or weigh. "
    "The thesis's '7.2 ml ethanol + 928 ml water for 1 l at 7.2 %' should read 72 ml "
    "(errata E5, docs/errata.md)."
)


@dataclass(frozen=True)
class Mix:
    """Amounts of ethanol and distilled water for a water-ethanol mixture.

    Attributes
    ----------
    volume_l : float
        Requested total volume of the unmixed liquids, litres.
    ethanol_fraction : float
        The requested fraction, on ``basis``.
    basis : str
        ``"volume"`` or ``"mass"``: what ``ethanol_fraction`` is a fraction of.
    temp_c : float
        Temperature at which the liquids are measured (for the densities), C.
    ethanol_ml, water_ml : float
        Volumes to measure out, ml (unmixed liquids).
    ethanol_g, water_g : float
        The same amounts as masses, g.
    ethanol_volume_fraction, ethanol_mass_fraction : float
        The ethanol fraction on both bases.
    note : str
        What the volumes mean (unmixed liquids; mixing contracts).
    """

    volume_l: float
    ethanol_fraction: float
    basis: str
    temp_c: float
    ethanol_ml: float
    water_ml: float
    ethanol_g: float
    water_g: float
    ethanol_volume_fraction: float
    ethanol_mass_fraction: float
    note: str = _MIX_NOTE


def mix(volume_l, ethanol_fraction, basis: str = "volume", temp_c=20.0) -> Mix:
    """Ethanol and water to measure out for a given fraction and volume.

    Parameters
    ----------
    volume_l : float
        Total volume of the two unmixed liquids in litres (> 0).
    ethanol_fraction : float
        Ethanol fraction in [0, 1] on ``basis`` (0.072 for 7.2 %).
    basis : {"volume", "mass"}, optional
        ``"volume"`` (default, the basis the thesis's eq. 7 and its example
        appear to use): ``ethanol_ml = E * volume``. ``"mass"``: E is the
        ethanol mass fraction; the volumes are chosen so that the unmixed
        liquids add up to ``volume_l``.
    temp_c : float, optional
        Temperature of the liquids in C (default 20), for the densities:
        water from :func:`phantomkit.water.density`, ethanol from
        :func:`ethanol_density` (789.3 kg/m^3 at 20 C).

    Returns
    -------
    Mix
        Frozen dataclass with ``ethanol_ml``, ``water_ml``, ``ethanol_g``,
        ``water_g``, both fractions and a ``note``.

    Notes
    -----
    Volumes are those of the unmixed liquids. Mixing water and ethanol
    contracts the volume (hydrogen bonding): the final volume is a little
    less than the sum, about 1 % at 10 % ethanol by mass (from the 20 C
    density table at dbaril.neocities.org/Tools/Water-Ethanol.htm) and 3.6 %
    for equal volumes (100 l + 100 l gives 192.75 l, wein-plus glossary,
    "volume percent").

    The thesis example (errata E5): "7.2 % ethanol: 7.2 ml ethanol +
    928 ml water for 1 l" is inconsistent; ``mix(1.0, 0.072)`` gives 72 ml
    ethanol + 928 ml water.

    Examples
    --------
    >>> m = mix(1.0, 0.072)
    >>> round(m.ethanol_ml, 6), round(m.water_ml, 6)
    (72.0, 928.0)
    """
    v_ml = float(positive(volume_l, "volume_l", "l")) * 1000.0
    e = float(_fraction(ethanol_fraction))
    key = choice(basis, "basis", BASES)
    t = float(_basis_temperature(temp_c))
    rho_e, rho_w = (float(x) / 1000.0 for x in _densities(np.asarray(t)))  # g/ml
    if key == "volume":
        eth_ml = e * v_ml
        wat_ml = v_ml - eth_ml
    else:
        total_g = v_ml / (e / rho_e + (1.0 - e) / rho_w)
        eth_ml = e * total_g / rho_e
        wat_ml = (1.0 - e) * total_g / rho_w
    eth_g, wat_g = eth_ml * rho_e, wat_ml * rho_w
    return Mix(
        volume_l=v_ml / 1000.0,
        ethanol_fraction=e,
        basis=key,
        temp_c=t,
        ethanol_ml=eth_ml,
        water_ml=wat_ml,
        ethanol_g=eth_g,
        water_g=wat_g,
        ethanol_volume_fraction=eth_ml / (eth_ml + wat_ml),
        ethanol_mass_fraction=eth_g / (eth_g + wat_g) if (eth_g + wat_g) > 0 else 0.0,
        note=_MIX_NOTE,
    )
