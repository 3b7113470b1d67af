"""Water-tank measurement equations (thesis section 3.1, eqs. 1-6).

The thesis measures the acoustic properties of a phantom in a water tank,
with water as the reference medium, in one of two set-ups:

* **through-transmission** ("Configuration #1", thesis Fig. 1): transducer
  and hydrophone face each other and the sample (thickness ``d``) sits
  between them; the sound crosses the sample once;
* **pulse-echo** ("Configuration #2", thesis Fig. 2): one transducer sends
  and receives; a plane reflector sits behind the sample, so the sound
  crosses the sample twice (path ``2 d``).

In both, a recording without the sample (water path only) is the reference
and a recording with the sample is compared with it ("substitution"
method). This module holds the closed-form equations; :mod:`phantomkit.signals`
goes from the recorded waveforms to the delays and spectra used here.

Functions
---------
speed_of_sound, expected_delay
    eq. (1) and its exact inverse.
attenuation, attenuation_slope, powerlaw_fit
    eq. (2) (amplitude or power spectra, explicitly) and the fit of
    attenuation against frequency in dB/(cm MHz).
impedance, reflection_coefficient, transmission_coefficient
    eq. (3) and the normal-incidence interface coefficients.
backscatter
    eq. (4).
wavelength, near_field_distance, near_field_aperture
    eqs. (5) and (6).

Units are SI (m, s, Hz, kg/m^3, m/s, Pa*s/m = rayl) unless the parameter
name says otherwise (``thickness_cm``, ``db_per_cm``, ``db_per_cm_mhz``).
Errors in the thesis are corrected as listed in ``docs/errata.md``
(items 1-4); each function says which.

Plausibility
------------
Impossible input (a non-positive thickness, frequency or ratio, a delay
shorter than the sample could be crossed in) raises ``ValueError``. Input
that is possible but almost certainly a mistake is computed and flagged
with :class:`phantomkit.PlausibilityWarning`, naming the input and the
likely slip:

- a sample speed from a delay outside :data:`PLAUSIBLE_SAMPLE_SPEED`
  (1000-4000 m/s: soft tissues, phantoms, bone; 1 ms instead of 1 us gives
  9.9 m/s), or a given sample speed outside it;
- a tank-water speed outside :data:`PLAUSIBLE_WATER_SPEED` (pure water is
  1402-1555 m/s between 0 and 100 C);
- a spectral ratio above 1 for :func:`attenuation` or :func:`backscatter`
  (the sample would amplify the wave: recordings swapped?);
- frequencies outside :data:`PLAUSIBLE_FREQUENCY_HZ` (20 kHz-500 MHz; 5 Hz
  is 5 MHz given in MHz), thicknesses outside 0.1 mm-50 cm, aperture
  diameters outside 0.1 mm-20 cm, impedance ratios above 1e5 (mixed units),
  and a density below 20 kg/m^3 with a liquid's speed (g/cm^3 for kg/m^3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phantomkit._validate import as_array, choice, positive, scalar_or_array, warn_implausible, \
    warn_unless_within

__all__ = [
    "MRAYL",
    "AttenuationFit",
    "PowerLawFit",
    "speed_of_sound",
    "expected_delay",
    "attenuation",
    "attenuation_slope",
    "powerlaw_fit",
    "impedance",
    "reflection_coefficient",
    "transmission_coefficient",
    "backscatter",
    "wavelength",
    "near_field_distance",
    "near_field_aperture",
    "PLAUSIBLE_SAMPLE_SPEED",
    "PLAUSIBLE_WATER_SPEED",
    "PLAUSIBLE_FREQUENCY_HZ",
]

#: Speeds of sound (m/s) of samples measured in a water tank that are
#: plausible: soft tissues and phantoms (about 1400-1650), fat and silicone
#: (down to about 1060), cortical bone (3476, thesis Table 1). Outside: a
#: PlausibilityWarning (a delay in ms or us for s, a thickness in mm for m).
PLAUSIBLE_SAMPLE_SPEED = (1000.0, 4000.0)
#: Speed of sound of pure water between 0 and 100 C is 1402-1555 m/s
#: (phantomkit.water); a tank-water speed outside this range is flagged.
PLAUSIBLE_WATER_SPEED = (1400.0, 1560.0)
#: Ultrasound frequencies (Hz) the equations are used at: 20 kHz to 500 MHz.
PLAUSIBLE_FREQUENCY_HZ = (20e3, 500e6)
#: Sample thicknesses (m) that fit in a water tank: 0.1 mm to 50 cm.
PLAUSIBLE_THICKNESS_M = (1e-4, 0.5)

#: One megarayl in Pa*s/m (rayl). Table 1 of the thesis quotes impedances
#: in MRayl: soft tissue 1.63 MRayl = 1.63e6 Pa*s/m.
MRAYL = 1.0e6

_SETUPS = ("through", "through-transmission", "pulse-echo")
_ATTENUATION_KINDS = ("amplitude", "power", "intensity")
_COEFFICIENT_KINDS = ("pressure", "amplitude", "intensity", "power")


def _check_thickness_m(d, name: str = "thickness_m") -> None:
    warn_unless_within(d, name, *PLAUSIBLE_THICKNESS_M, "m",
                       "a sample thickness in metres is expected (10 mm is 0.01 m): was it given in mm or cm?")


def _check_thickness_cm(d, name: str = "thickness_cm") -> None:
    lo, hi = PLAUSIBLE_THICKNESS_M
    warn_unless_within(d, name, lo * 100, hi * 100, "cm",
                       "a sample thickness in centimetres is expected (10 mm is 1 cm): was it given in mm or m?")


def _check_frequency(f, name: str = "frequency_hz") -> None:
    warn_unless_within(f, name, *PLAUSIBLE_FREQUENCY_HZ, "Hz",
                       "a frequency in Hz is expected (5 MHz is 5e6 Hz): was it given in MHz or kHz?")


def _check_water_speed(cw) -> None:
    warn_unless_within(cw, "water_speed", *PLAUSIBLE_WATER_SPEED, "m/s",
                       "pure water has 1402-1555 m/s between 0 and 100 C (phantomkit.water.sound_speed): "
                       "was it given in another unit, or is the tank liquid not water?")


def _check_sample_speed(c, name: str = "speed") -> None:
    warn_unless_within(c, name, *PLAUSIBLE_SAMPLE_SPEED, "m/s",
                       "tissues and phantoms lie between about 1060 and 3500 m/s: was the speed given in "
                       "another unit (1.54 mm/us is 1540 m/s)?")


def _check_any_speed(c, name: str = "speed") -> None:
    warn_unless_within(c, name, 100.0, 10000.0, "m/s",
                       "speeds of sound lie between about 330 m/s (air) and 6000 m/s (metals): was it given "
                       "in another unit (1.54 mm/us is 1540 m/s)?")


# ---------------------------------------------------------------------------
# eq. (1): speed of sound
# ---------------------------------------------------------------------------

def _path_length(thickness_m, setup: str) -> tuple[np.ndarray, str]:
    setup = choice(setup, "setup", _SETUPS)
    d = positive(thickness_m, "thickness_m", "m")
    if setup == "pulse-echo":
        return 2.0 * d, setup
    return d, "through"


def speed_of_sound(delay_s, thickness_m, water_speed, setup="through"):
    """Speed of sound in a sample from the water-tank time shift, eq. (1).

    With ``delay_s = t_sample - t_water`` (the arrival time with the sample
    in the beam minus the arrival time through water only),

    * through-transmission: ``c = c_w / (1 + c_w * delay_s / d)``
    * pulse-echo (sound crosses the sample twice, path ``2 d``):
      ``c = c_w / (1 + c_w * delay_s / (2 d))``

    which is eq. (1) of the thesis with the sign convention fixed by
    Errata E2. Both follow from ``delay_s = L (1/c - 1/c_w)`` with ``L``
    the acoustic path inside the sample.

    Parameters
    ----------
    delay_s : float or array_like
        Time shift ``t_sample - t_water`` in s. Negative when the sample is
        faster than water (the usual case for tissue-mimicking phantoms).
    thickness_m : float or array_like
        Sample thickness ``d`` in m (> 0).
    water_speed : float or array_like
        Speed of sound in the tank water ``c_w`` in m/s (> 0); it depends
        on the water temperature (see :mod:`phantomkit.water`).
    setup : {"through", "through-transmission", "pulse-echo"}, optional
        Measurement geometry ("Configuration #1" and "#2" of the thesis).

    Returns
    -------
    float or numpy.ndarray
        Speed of sound in the sample in m/s.

    Raises
    ------
    ValueError
        If ``1 + c_w * delay_s / L <= 0``: such a negative delay would need
        an infinite or negative speed (the sample would have to be crossed
        in zero or negative time).

    Warns
    -----
    PlausibilityWarning
        A result outside :data:`PLAUSIBLE_SAMPLE_SPEED` (1000-4000 m/s; e.g.
        a 1 ms delay through 1 cm gives 9.9 m/s: the delay was probably in
        us), ``water_speed`` outside 1400-1560 m/s, ``thickness_m`` outside
        0.1 mm-0.5 m.

    Examples
    --------
    Errata E2 check: water at 1482.346 m/s, a 1 cm sample at 1540 m/s.

    >>> round(speed_of_sound(-0.25256e-6, 0.01, 1482.346), 1)
    1540.0
    >>> round(speed_of_sound(-0.50511e-6, 0.01, 1482.346, setup="pulse-echo"), 1)
    1540.0
    """
    dt = as_array(delay_s, "delay_s", "s")
    path, setup = _path_length(thickness_m, setup)
    cw = positive(water_speed, "water_speed", "m/s")
    denom = 1.0 + cw * dt / path
    if np.any(denom <= 0):
        limit = -path / cw
        raise ValueError(
            f"delay_s is too negative for a physical speed ({setup} set-up): "
            f"delay_s must be greater than -L/c_w = {_fmt(limit)} s "
            f"(L = {_fmt(path)} m sample path, c_w = {_fmt(cw)} m/s), "
            f"got delay_s = {_fmt(dt)} s; check the sign convention "
            f"(t_sample - t_water), the thickness and the set-up"
        )
    _check_water_speed(cw)
    _check_thickness_m(thickness_m)
    c = cw / denom
    lo, hi = PLAUSIBLE_SAMPLE_SPEED
    bad = (c < lo) | (c > hi)
    if np.any(bad):
        warn_implausible(
            f"speed_of_sound: delay_s = {_fmt(np.broadcast_to(dt, c.shape)[bad] if c.ndim else dt)} s gives "
            f"{_fmt(c[bad] if c.ndim else c)} m/s ({setup} set-up, L = {_fmt(path)} m), outside the plausible "
            f"{lo:g}-{hi:g} m/s of tissues and phantoms: was the delay given in us or ms instead of s "
            f"(-0.25 us is -0.25e-6 s), or the thickness in mm instead of m?")
    return scalar_or_array(c)


def expected_delay(speed, thickness_m, water_speed, setup="through"):
    """Time shift ``t_sample - t_water`` for a known sample speed (inverse of eq. 1).

    ``delay_s = L * (1/c - 1/c_w)`` with ``L = d`` (through-transmission) or
    ``L = 2 d`` (pulse-echo). Exact inverse of :func:`speed_of_sound`.

    Parameters
    ----------
    speed : float or array_like
        Speed of sound in the sample in m/s (> 0).
    thickness_m : float or array_like
        Sample thickness in m (> 0).
    water_speed : float or array_like
        Speed of sound in the tank water in m/s (> 0).
    setup : {"through", "through-transmission", "pulse-echo"}, optional
        Measurement geometry.

    Returns
    -------
    float or numpy.ndarray
        Delay in s; negative when the sample is faster than water.

    Examples
    --------
    >>> round(expected_delay(1540.0, 0.01, 1482.346) * 1e6, 5)   # us
    -0.25256
    >>> round(expected_delay(1540.0, 0.01, 1482.346, "pulse-echo") * 1e6, 5)
    -0.50511
    """
    c = positive(speed, "speed", "m/s")
    path, _ = _path_length(thickness_m, setup)
    cw = positive(water_speed, "water_speed", "m/s")
    _check_sample_speed(c)
    _check_water_speed(cw)
    _check_thickness_m(thickness_m)
    return scalar_or_array(path * (1.0 / c - 1.0 / cw))


# ---------------------------------------------------------------------------
# eq. (2): attenuation
# ---------------------------------------------------------------------------

def attenuation(ratio, thickness_cm, *, kind):
    """Attenuation coefficient in dB/cm from a spectral ratio, eq. (2).

    * ``kind="amplitude"`` (ratio of amplitude spectra ``|A(f)| / |A0(f)|``,
      e.g. ``|FFT|``): ``alpha = -(20 / d) log10(A / A0)``
    * ``kind="power"`` (ratio of power spectra ``|A|^2 / |A0|^2``; alias
      ``"intensity"``): ``alpha = -(10 / d) log10(P / P0)``

    Both give the same number for the same measurement. The thesis prints
    ``-(10/d) log10(A/A0)`` while calling ``A`` both "amplitude" and "power"
    (errata E1); with an amplitude ratio that formula is low by a factor
    of 2. ``kind`` is therefore required.

    Parameters
    ----------
    ratio : float or array_like
        Spectral ratio sample / water (> 0), e.g. one value per frequency.
    thickness_cm : float or array_like
        Sample thickness ``d`` in cm (> 0). For a pulse-echo set-up pass the
        acoustic path inside the sample, ``2 d``.
    kind : {"amplitude", "power", "intensity"}
        What the ratio compares; keyword-only and required.

    Returns
    -------
    float or numpy.ndarray
        Attenuation in dB/cm (positive for a loss).

    Warns
    -----
    PlausibilityWarning
        ``ratio`` above 1 (the sample would pass more than water does: the
        attenuation comes out negative; sample and water swapped?), or
        ``thickness_cm`` outside 0.01-50 cm.

    Notes
    -----
    The substitution method measures the sample's attenuation *in excess of
    the water it displaces* and includes the two interface transmission
    losses (see :func:`transmission_coefficient`); both are small for
    water-like phantoms. Water itself attenuates about 0.0022 dB/(cm MHz^2)
    (the thesis gives both 0.0022 and 0.022, errata E6).

    Examples
    --------
    Errata E1 check: amplitude ratio 0.5 over 2 cm.

    >>> round(attenuation(0.5, 2.0, kind="amplitude"), 4)
    3.0103
    >>> round(attenuation(0.25, 2.0, kind="power"), 4)
    3.0103
    """
    kind = choice(kind, "kind", _ATTENUATION_KINDS)
    r = positive(ratio, "ratio", "sample/water spectral ratio")
    d = positive(thickness_cm, "thickness_cm", "cm")
    factor = 20.0 if kind == "amplitude" else 10.0
    a = -(factor / d) * np.log10(r)
    if np.any(r > 1.0):
        shown = r if r.ndim == 0 else r[r > 1.0]
        warn_implausible(
            f"attenuation: ratio = {_fmt(shown)} is above 1, so the sample would pass more than the water path "
            f"and the attenuation comes out negative ({_fmt(np.min(a))} dB/cm); ratio must be sample / water "
            f"(A/A0): were the two recordings swapped?")
    _check_thickness_cm(thickness_cm)
    return scalar_or_array(a)


@dataclass(frozen=True)
class AttenuationFit:
    """Straight-line fit of attenuation against frequency.

    ``alpha(f) = slope_db_per_cm_mhz * f_MHz + intercept_db_per_cm``.

    Attributes
    ----------
    slope_db_per_cm_mhz : float
        Slope in dB/(cm MHz), the figure tables quote (thesis Table 1).
    intercept_db_per_cm : float
        Intercept in dB/cm (exactly 0 for a fit through the origin).
    r_squared : float
        Coefficient of determination; centred (``1 - SS_res/SS_tot``) for a
        fit with intercept, uncentred (``1 - SS_res / sum(alpha^2)``) for a
        fit through the origin, the convention of statsmodels
        ``RegressionResults.rsquared``.
    n : int
        Number of frequencies used.
    through_origin : bool
        Whether the intercept was fixed at 0.
    """

    slope_db_per_cm_mhz: float
    intercept_db_per_cm: float
    r_squared: float
    n: int
    through_origin: bool

    def predict(self, frequency_hz):
        """Fitted attenuation in dB/cm at ``frequency_hz`` (Hz)."""
        f = as_array(frequency_hz, "frequency_hz", "Hz") / 1e6
        return scalar_or_array(self.slope_db_per_cm_mhz * f + self.intercept_db_per_cm)


@dataclass(frozen=True)
class PowerLawFit:
    """Power-law fit ``alpha(f) = alpha0_db_per_cm * f_MHz ** exponent``.

    Attributes
    ----------
    alpha0_db_per_cm : float
        Attenuation at 1 MHz in dB/cm, i.e. the coefficient in
        dB/(cm MHz^exponent).
    exponent : float
        Power-law exponent ``n`` (1 for the linear law of the thesis; soft
        tissues are typically 1-1.5, water 2).
    r_squared : float
        Centred coefficient of determination of the straight line in
        log-log space.
    n : int
        Number of frequencies used.
    """

    alpha0_db_per_cm: float
    exponent: float
    r_squared: float
    n: int

    def predict(self, frequency_hz):
        """Fitted attenuation in dB/cm at ``frequency_hz`` (Hz)."""
        f = positive(frequency_hz, "frequency_hz", "Hz") / 1e6
        return scalar_or_array(self.alpha0_db_per_cm * f ** self.exponent)


def _fit_inputs(frequency_hz, attenuation_db_per_cm):
    f = positive(frequency_hz, "frequency_hz", "Hz")
    _check_frequency(f)
    a = as_array(attenuation_db_per_cm, "attenuation_db_per_cm", "dB/cm")
    f = np.atleast_1d(f)
    a = np.atleast_1d(a)
    if f.ndim != 1 or a.ndim != 1:
        raise ValueError("frequency_hz and attenuation_db_per_cm must be 1-D")
    if f.shape != a.shape:
        raise ValueError(
            f"frequency_hz and attenuation_db_per_cm must have the same length, "
            f"got {f.size} and {a.size}"
        )
    return f / 1e6, a


def _r_squared(ss_res: float, ss_tot: float) -> float:
    if ss_tot <= 0.0:
        # All values identical (centred) or all zero (uncentred): a perfect
        # fit is 1, anything else explains nothing.
        return 1.0 if ss_res <= 1e-24 else 0.0
    return float(1.0 - ss_res / ss_tot)


def attenuation_slope(frequency_hz, attenuation_db_per_cm, through_origin=True):
    """Least-squares slope of attenuation against frequency, in dB/(cm MHz).

    The thesis (section 3.1, after eq. 2) takes attenuation as linear in
    frequency and divides by frequency to quote dB/(cm MHz). This fits
    ``alpha = slope * f_MHz`` (``through_origin=True``) or
    ``alpha = slope * f_MHz + intercept`` by ordinary least squares.

    Parameters
    ----------
    frequency_hz : array_like
        Frequencies in Hz (> 0), one per attenuation value.
    attenuation_db_per_cm : array_like
        Attenuation in dB/cm at those frequencies (e.g. from
        :func:`attenuation`); may be negative for noisy data.
    through_origin : bool, optional
        Fix the intercept at 0 (default). Use ``False`` when a
        frequency-independent loss is present (interface transmission
        losses, misalignment, diffraction differences).

    Returns
    -------
    AttenuationFit

    Raises
    ------
    ValueError
        With fewer than 1 frequency (through the origin) or fewer than 2
        distinct frequencies (with intercept), or mismatched lengths.

    Examples
    --------
    >>> fit = attenuation_slope([2e6, 4e6, 6e6], [1.0, 2.0, 3.0])
    >>> fit.slope_db_per_cm_mhz, fit.r_squared
    (0.5, 1.0)
    """
    f, a = _fit_inputs(frequency_hz, attenuation_db_per_cm)
    if through_origin:
        slope = float(np.dot(f, a) / np.dot(f, f))
        intercept = 0.0
        resid = a - slope * f
        r2 = _r_squared(float(np.dot(resid, resid)), float(np.dot(a, a)))
    else:
        if np.unique(f).size < 2:
            raise ValueError(
                "a fit with intercept needs at least 2 distinct frequencies, "
                f"got {np.unique(f).size}; use through_origin=True for a single frequency"
            )
        fm, am = f.mean(), a.mean()
        slope = float(np.dot(f - fm, a - am) / np.dot(f - fm, f - fm))
        intercept = float(am - slope * fm)
        resid = a - (slope * f + intercept)
        r2 = _r_squared(float(np.dot(resid, resid)), float(np.dot(a - am, a - am)))
    return AttenuationFit(slope, intercept, r2, int(f.size), bool(through_origin))


def powerlaw_fit(frequency_hz, attenuation_db_per_cm):
    """Fit ``alpha(f) = alpha0 * f_MHz ** n`` by least squares in log-log space.

    ``log10(alpha) = log10(alpha0) + n log10(f_MHz)`` is fitted as a
    straight line, which weights relative (not absolute) errors equally.

    Parameters
    ----------
    frequency_hz : array_like
        Frequencies in Hz (> 0).
    attenuation_db_per_cm : array_like
        Attenuation in dB/cm (> 0 at every frequency: the logarithm needs it).

    Returns
    -------
    PowerLawFit

    Raises
    ------
    ValueError
        With fewer than 2 distinct frequencies or any attenuation <= 0.

    Examples
    --------
    >>> fit = powerlaw_fit([1e6, 2e6, 4e6], [0.5, 1.0, 2.0])
    >>> round(fit.alpha0_db_per_cm, 6), round(fit.exponent, 6)
    (0.5, 1.0)
    """
    f, a = _fit_inputs(frequency_hz, attenuation_db_per_cm)
    if np.any(a <= 0):
        raise ValueError(
            "powerlaw_fit needs attenuation_db_per_cm > 0 at every frequency "
            "(log-log fit); restrict the band or use attenuation_slope"
        )
    if np.unique(f).size < 2:
        raise ValueError(
            f"powerlaw_fit needs at least 2 distinct frequencies, got {np.unique(f).size}"
        )
    x, y = np.log10(f), np.log10(a)
    xm, ym = x.mean(), y.mean()
    expo = float(np.dot(x - xm, y - ym) / np.dot(x - xm, x - xm))
    log_a0 = float(ym - expo * xm)
    resid = y - (log_a0 + expo * x)
    r2 = _r_squared(float(np.dot(resid, resid)), float(np.dot(y - ym, y - ym)))
    return PowerLawFit(float(10.0 ** log_a0), expo, r2, int(f.size))


# ---------------------------------------------------------------------------
# eq. (3): impedance, reflection and transmission
# ---------------------------------------------------------------------------

def impedance(density, speed):
    """Characteristic acoustic impedance ``z = rho * c``, eq. (3).

    Parameters
    ----------
    density : float or array_like
        Density in kg/m^3 (> 0).
    speed : float or array_like
        Speed of sound in m/s (> 0).

    Returns
    -------
    float or numpy.ndarray
        Impedance in Pa*s/m (rayl, kg m^-2 s^-1). Divide by :data:`MRAYL`
        (1e6) for the MRayl of thesis Table 1.

    Examples
    --------
    Soft tissue, Table 1: 1043 kg/m^3, 1561 m/s.

    >>> round(impedance(1043, 1561) / MRAYL, 2)
    1.63
    """
    rho = positive(density, "density", "kg/m^3")
    c = positive(speed, "speed", "m/s")
    _check_any_speed(c)
    rho_b, c_b = np.broadcast_arrays(rho, c)
    slip = (rho_b < 20.0) & (c_b > 1000.0)
    if np.any(slip):
        warn_implausible(
            f"impedance: density = {_fmt(rho_b[slip] if rho_b.ndim else rho_b)} kg/m^3 with a speed of "
            f"{_fmt(c_b[slip] if c_b.ndim else c_b)} m/s: a gas's density with a liquid's or solid's speed; "
            f"was the density given in g/cm^3 (1.043 g/cm^3 is 1043 kg/m^3)?")
    warn_unless_within(rho, "density", 0.05, 25000.0, "kg/m^3",
                       "densities lie between about 0.1 kg/m^3 (light gases) and 22600 kg/m^3 (osmium)")
    return scalar_or_array(rho * c)


def _check_impedance_ratio(a, b) -> None:
    ratio = np.maximum(a / b, b / a)
    if np.any(ratio > 1e5):
        warn_implausible(
            f"z1 and z2 differ by a factor of {_fmt(np.max(ratio))}, more than any pair of media (tissue to air "
            f"is about 4000): were they given in different units (MRayl and Pa*s/m)?")


def _coefficient_kind(kind: str) -> str:
    kind = choice(kind, "kind", _COEFFICIENT_KINDS)
    return {"amplitude": "pressure", "power": "intensity"}.get(kind, kind)


def reflection_coefficient(z1, z2, kind="pressure"):
    """Reflection coefficient at a flat interface, normal incidence.

    The wave travels in medium 1 (impedance ``z1``) towards medium 2 (``z2``).

    * ``kind="pressure"`` (alias ``"amplitude"``): ``R = (z2 - z1) / (z2 + z1)``,
      negative (phase inversion) when medium 2 is softer, e.g. tissue to air.
    * ``kind="intensity"`` (alias ``"power"``): ``R_I = R ** 2``, the fraction
      of the incident intensity reflected.

    Parameters
    ----------
    z1, z2 : float or array_like
        Impedances in Pa*s/m (> 0); any common unit (e.g. MRayl) works,
        since only their ratio matters.
    kind : {"pressure", "amplitude", "intensity", "power"}, optional

    Returns
    -------
    float or numpy.ndarray
        Dimensionless coefficient.

    Examples
    --------
    Water (1.48 MRayl) to soft tissue (1.63 MRayl), thesis Table 1: about
    0.23 % of the intensity is reflected; soft tissue to air (0.0004 MRayl):
    99.9 % is reflected, hence the coupling gel.

    >>> round(reflection_coefficient(1.48, 1.63, kind="intensity") * 100, 2)
    0.23
    >>> round(reflection_coefficient(1.63, 0.0004, kind="intensity") * 100, 1)
    99.9
    """
    kind = _coefficient_kind(kind)
    a = positive(z1, "z1", "Pa*s/m")
    b = positive(z2, "z2", "Pa*s/m")
    _check_impedance_ratio(a, b)
    r = (b - a) / (b + a)
    return scalar_or_array(r if kind == "pressure" else r * r)


def transmission_coefficient(z1, z2, kind="pressure"):
    """Transmission coefficient at a flat interface, normal incidence.

    The wave travels in medium 1 (``z1``) into medium 2 (``z2``).

    * ``kind="pressure"`` (alias ``"amplitude"``): ``T = 2 z2 / (z1 + z2)``
      (``T = 1 + R``; it exceeds 1 into a harder medium, without violating
      energy conservation).
    * ``kind="intensity"`` (alias ``"power"``): ``T_I = 4 z1 z2 / (z1 + z2)^2
      = T**2 * z1 / z2``, so that ``R_I + T_I = 1``.

    Parameters
    ----------
    z1, z2 : float or array_like
        Impedances in Pa*s/m (> 0), or any common unit.
    kind : {"pressure", "amplitude", "intensity", "power"}, optional

    Returns
    -------
    float or numpy.ndarray
        Dimensionless coefficient.

    Examples
    --------
    >>> round(transmission_coefficient(1.48, 1.63, kind="intensity"), 5)
    0.99767
    """
    kind = _coefficient_kind(kind)
    a = positive(z1, "z1", "Pa*s/m")
    b = positive(z2, "z2", "Pa*s/m")
    _check_impedance_ratio(a, b)
    if kind == "pressure":
        return scalar_or_array(2.0 * b / (a + b))
    return scalar_or_array(4.0 * a * b / (a + b) ** 2)


# ---------------------------------------------------------------------------
# eq. (4): backscatter
# ---------------------------------------------------------------------------

def backscatter(ratio):
    """Backscatter in dB from a power ratio, eq. (4): ``mu = -10 log10(I / I0)``.

    Parameters
    ----------
    ratio : float or array_like
        ``I(f) / I0(f)`` (> 0): power (e.g. Welch power spectral density) of
        the echo from the sample over that of the reference reflector echo.
        For an *amplitude* ratio ``r`` pass ``r ** 2``.

    Returns
    -------
    float or numpy.ndarray
        ``mu`` in dB; positive when the sample returns less power than the
        reference.

    Examples
    --------
    >>> round(backscatter(0.01), 6)
    20.0
    """
    r = positive(ratio, "ratio", "I/I0 power ratio")
    if np.any(r > 1.0):
        shown = r if r.ndim == 0 else r[r > 1.0]
        warn_implausible(
            f"backscatter: ratio = {_fmt(shown)} is above 1: the sample would scatter back more than the plane "
            f"reference reflector returns; ratio must be I / I0 (sample / reference): were they swapped?")
    return scalar_or_array(-10.0 * np.log10(r))


# ---------------------------------------------------------------------------
# eqs. (5), (6): wavelength and near field
# ---------------------------------------------------------------------------

def wavelength(speed, frequency_hz):
    """Wavelength ``lambda = c / f`` in m, eq. (5).

    Parameters
    ----------
    speed : float or array_like
        Speed of sound in m/s (> 0).
    frequency_hz : float or array_like
        Frequency in Hz (> 0).

    Returns
    -------
    float or numpy.ndarray
        Wavelength in m.

    Notes
    -----
    The thesis writes the frequency of its example as ``8 x 10^-6 1/s``; it
    is 8 MHz = ``8e6`` Hz (errata E3), and its result 1.855e-4 m is right
    for 8e6. The thesis also calls 1484 m/s the speed in water at 25 C; pure
    water is 1496.7 m/s at 25 C (1484 m/s is water near 20.5 C, errata
    E6), giving 0.1871 mm.

    Examples
    --------
    >>> round(wavelength(1484.0, 8e6) * 1e3, 4)   # mm
    0.1855
    """
    c = positive(speed, "speed", "m/s")
    f = positive(frequency_hz, "frequency_hz", "Hz")
    _check_any_speed(c)
    _check_frequency(f)
    return scalar_or_array(c / f)


def near_field_distance(diameter_m, frequency_hz, speed):
    """Near-field (Fresnel zone) length of a circular transducer, eq. (6).

    ``N = D^2 / (4 lambda) = (D/2)^2 / lambda`` with ``D`` the aperture
    **diameter** and ``lambda = c / f``: the last axial pressure maximum,
    beyond which the beam diverges smoothly. A sample in the water tank
    should sit beyond ``N`` from the transducer.

    Parameters
    ----------
    diameter_m : float or array_like
        Aperture diameter ``D`` in m (> 0).
    frequency_hz : float or array_like
        Frequency in Hz (> 0).
    speed : float or array_like
        Speed of sound of the medium (the tank water) in m/s (> 0).

    Returns
    -------
    float or numpy.ndarray
        Near-field length in m.

    Notes
    -----
    Errata E4. The thesis writes ``d_n = (a/2)^2 / lambda`` with ``a`` the
    "aperture size", which is this formula only when ``a`` is the diameter,
    and its worked numbers are inconsistent:
    ``(70 mm)^2 / 0.1855 mm = 26 415 mm = 26.4 m``, not 26.4 mm.
    The printed value 26.4 mm at 0.1855 mm wavelength would need
    ``D = sqrt(4 * 0.1855 mm * 26.4 mm) = 4.43 mm``; a 7.0 mm *radius*
    (14 mm diameter) gives 264 mm = 26.4 cm, probably what was meant.
    See :func:`near_field_aperture` for the inverse.

    Examples
    --------
    errata E4 check: D = 10 mm, 5 MHz, 1540 m/s.

    >>> round(near_field_distance(0.010, 5e6, 1540.0) * 1e3, 2)   # mm
    81.17
    """
    D = positive(diameter_m, "diameter_m", "m")
    warn_unless_within(D, "diameter_m", 1e-4, 0.2, "m",
                       "an aperture diameter in metres is expected (10 mm is 0.01 m): was it given in mm?")
    lam = wavelength(speed, frequency_hz)
    return scalar_or_array(D * D / (4.0 * np.asarray(lam)))


def near_field_aperture(near_field_m, frequency_hz, speed):
    """Aperture diameter whose near field has length ``near_field_m`` (inverse of eq. 6).

    ``D = sqrt(4 lambda N)``.

    Parameters
    ----------
    near_field_m : float or array_like
        Near-field length ``N`` in m (> 0).
    frequency_hz : float or array_like
        Frequency in Hz (> 0).
    speed : float or array_like
        Speed of sound in m/s (> 0).

    Returns
    -------
    float or numpy.ndarray
        Aperture diameter in m.

    Examples
    --------
    The thesis's 26.4 mm near field at 1484 m/s, 8 MHz:

    >>> round(near_field_aperture(26.4e-3, 8e6, 1484.0) * 1e3, 2)   # mm
    4.43
    """
    n = positive(near_field_m, "near_field_m", "m")
    warn_unless_within(n, "near_field_m", 1e-4, 10.0, "m",
                       "a near-field length in metres is expected (26.4 mm is 0.0264 m): was it given in mm?")
    lam = wavelength(speed, frequency_hz)
    return scalar_or_array(np.sqrt(4.0 * np.asarray(lam) * n))


def _fmt(arr) -> str:
    arr = np.asarray(arr, dtype=float)
    if arr.ndim == 0:
        return f"{float(arr):.6g}"
    flat = arr.ravel()
    return np.array2string(flat[:6], precision=6) + (" ..." if flat.size > 6 else "")
