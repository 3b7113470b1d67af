"""Pure (distilled, degassed) water at atmospheric pressure vs temperature.

Water is the reference medium of the water-tank measurements of thesis
chapter III (eqs. 1-6): the speed of sound of a phantom is computed from the
speed in the tank water ``c_w``, which depends on the water temperature. The
thesis gives no formula for ``c_w(T)`` (errata E6); this module provides
the standard published ones, plus density, attenuation and impedance.

Functions
---------
sound_speed(temp_c, model="marczak")      speed of sound in m/s
density(temp_c, model="tanaka")           density in kg/m^3
attenuation_db_per_cm_mhz2(temp_c=20.0)   attenuation coefficient, dB/(cm MHz^2)
attenuation_db_per_cm(frequency_hz, temp_c=20.0)   attenuation in dB/cm
impedance(temp_c, model="marczak")        characteristic impedance in Pa*s/m

All take scalars or arrays (broadcast); a scalar in gives a Python float out.
Temperatures are in degrees Celsius (ITS-90). Water is liquid at 1 atm only
between 0 and 100 C; outside that a ``ValueError`` is raised. Inside it but
outside the range a model was fitted over, the value is returned with a
:class:`phantomkit.ValidityWarning`.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import PchipInterpolator

from phantomkit._validate import (
    as_array,
    choice,
    positive,
    scalar_or_array,
    warn_outside,
)

__all__ = [
    "MODELS",
    "DENSITY_MODELS",
    "LIQUID_RANGE_C",
    "sound_speed",
    "density",
    "attenuation_db_per_cm_mhz2",
    "attenuation_db_per_cm",
    "impedance",
]

#: Water is liquid at 1 atm between these temperatures (C); outside: ValueError.
LIQUID_RANGE_C = (0.0, 100.0)

# --------------------------------------------------------------------------
# Speed of sound: fifth-order polynomials c(T) = sum_k a_k T^k, T in C.
# Coefficients checked against several independent public transcriptions
# (NPL "Speed of sound in pure water" technical guide as reproduced by the
# CRAN package `sonar` (J. Gama), gorbatschow/SonarDocs, and others).
# --------------------------------------------------------------------------
_SPEED = {
    # W. Marczak, "Water as a standard in the measurements of speed of sound
    # in liquids", J. Acoust. Soc. Am. 102(5), 2776-2779 (1997). Fit to
    # combined data sets, 0-95 C. NOTE: k-Wave's waterSoundSpeed.m carries
    # a typo in a_2 (-5.779136e-2 instead of -5.799136e-2, errata E6),
    # which makes it 0.08 m/s too fast at 20 C and 0.27 m/s at 37 C; the
    # value below is the published one.
    "marczak": (
        (1.402385e3, 5.038813, -5.799136e-2, 3.287156e-4, -1.398845e-6, 2.787860e-9),
        (0.0, 95.0),
        "Marczak (1997), J. Acoust. Soc. Am. 102, 2776",
    ),
    # N. Bilaniuk and G. S. K. Wong, "Speed of sound in pure water as a
    # function of temperature", J. Acoust. Soc. Am. 93(3), 1609-1612 (1993);
    # erratum J. Acoust. Soc. Am. 99(5), 3257 (1996). The 148-point fit (all
    # of Del Grosso & Mader's data re-expressed on ITS-90), 0-100 C. (The
    # paper also gives 112-point and 36-point fits; they differ from this one
    # by < 0.01 m/s over 0-40 C and < 0.04 m/s over 0-100 C.)
    "bilaniuk-wong": (
        (1.40238744e3, 5.03836171, -5.81172916e-2, 3.34638117e-4, -1.48259672e-6, 3.16585020e-9),
        (0.0, 100.0),
        "Bilaniuk & Wong (1993/1996), 148-point fit, J. Acoust. Soc. Am. 93, 1609",
    ),
    # V. A. Del Grosso and C. W. Mader, "Speed of sound in pure water",
    # J. Acoust. Soc. Am. 52(5B), 1442-1446 (1972), Table III: least-squares
    # fit to their 148 observations between 0.001 and 95.126 C on the IPTS-68
    # scale. The temperature is used here as given (IPTS-68 and ITS-90 differ
    # by < 0.03 C below 100 C, < 0.02 m/s).
    "del-grosso": (
        (1.40238754e3, 5.03711129, -5.80852166e-2, 3.34198834e-4, -1.47800417e-6, 3.14643091e-9),
        (0.0, 95.0),
        "Del Grosso & Mader (1972), J. Acoust. Soc. Am. 52, 1442",
    ),
}

#: Names accepted by :func:`sound_speed` and :func:`impedance`.
MODELS = tuple(_SPEED)

# --------------------------------------------------------------------------
# Density.
# --------------------------------------------------------------------------
# M. Tanaka, G. Girard, R. Davis, A. Peuto and N. Bignell, "Recommended table
# for the density of water between 0 C and 40 C based on recent experimental
# reports", Metrologia 38(4), 301-309 (2001), eq. (1): air-free SMOW, 1 atm.
_TANAKA = (-3.983035, 301.797, 522528.9, 69.34881, 999.974950)
# G. S. Kell, "Density, thermal expansivity, and compressibility of liquid
# water from 0 to 150 C ...", J. Chem. Eng. Data 20(1), 97-105 (1975),
# eq. (16). The denominator coefficient is 16.879850e-3 (some public code
# has the digits swapped, 16.897850e-3, which is 0.27 kg/m^3 low at 20 C).
_KELL_NUM = (999.83952, 16.945176, -7.9870401e-3, -46.170461e-6, 105.56302e-9, -280.54253e-12)
_KELL_DEN = 16.879850e-3

_DENSITY = {
    "tanaka": ((0.0, 40.0), "Tanaka et al. (2001), Metrologia 38, 301"),
    "kell": ((0.0, 100.0), "Kell (1975), J. Chem. Eng. Data 20, 97"),
}

#: Names accepted by :func:`density`.
DENSITY_MODELS = tuple(_DENSITY)

# --------------------------------------------------------------------------
# Attenuation: J. M. M. Pinkerton, "The absorption of ultrasonic waves in
# liquids and its relation to molecular constitution", Proc. Phys. Soc. B
# 62(2), 129-141 (1949), Table 1: alpha/f^2 of water in 1e-17 s^2/cm, alpha
# the amplitude absorption coefficient in Np/cm (values as transcribed in
# M. F. Schiffner's absorption_water.m; at 20 C they agree with the
# 2.17e-3 dB/(cm MHz^2) power law quoted from Szabo (2004) in the k-Wave
# documentation of waterAbsorption).
# --------------------------------------------------------------------------
_PINKERTON_T_C = np.array([0.0, 5.0, 10.0, 15.0, 20.0, 30.0, 40.0, 50.0, 60.0])
_PINKERTON_ALPHA_F2 = np.array([56.9, 44.1, 35.8, 29.8, 25.3, 19.1, 14.61, 11.99, 10.15])  # 1e-17 s^2/cm
_NP_TO_DB = 20.0 / np.log(10.0)  # 8.686 dB per neper (amplitude)
# 1e-17 s^2/cm * (1e6 Hz/MHz)^2 = 1e-5 Np/(cm MHz^2)
_PINKERTON_DB = _PINKERTON_ALPHA_F2 * 1e-5 * _NP_TO_DB  # dB/(cm MHz^2)
_LOG_ATT = PchipInterpolator(_PINKERTON_T_C, np.log(_PINKERTON_DB), extrapolate=False)
_ATT_RANGE_C = (0.0, 60.0)


def _temperature(temp_c, name: str = "temp_c") -> np.ndarray:
    """Validate a water temperature: finite, and liquid at 1 atm."""
    t = as_array(temp_c, name, "C")
    lo, hi = LIQUID_RANGE_C
    if np.any((t < lo) | (t > hi)):
        bad = t[(t < lo) | (t > hi)] if t.ndim else t
        raise ValueError(
            f"{name} must lie in [{lo:g}, {hi:g}] C: water is not liquid at 1 atm "
            f"outside that range, got {np.ravel(bad)[:6].tolist()}"
        )
    return t


def sound_speed(temp_c, model: str = "marczak"):
    """Speed of sound in pure water at atmospheric pressure.

    The thesis (section 3.1, eq. 1) needs the speed in the tank water but
    gives no formula for it; its round figures (1480 m/s, and "1484 m/s at
    25 C" in eq. 5, which is really water at about 20.5 C) are replaced here
    by the published fits (errata E6).

    Parameters
    ----------
    temp_c : float or array_like
        Water temperature in degrees Celsius, 0 <= temp_c <= 100.
    model : {"marczak", "bilaniuk-wong", "del-grosso"}, optional
        Which published fifth-order polynomial to use:

        - ``"marczak"`` (default): Marczak (1997), J. Acoust. Soc. Am. 102,
          2776-2779, fitted over 0-95 C.
        - ``"bilaniuk-wong"``: Bilaniuk & Wong (1993), J. Acoust. Soc. Am.
          93, 1609-1612, with the 1996 erratum; their 148-point fit on ITS-90,
          0-100 C.
        - ``"del-grosso"``: Del Grosso & Mader (1972), J. Acoust. Soc. Am. 52,
          1442-1446, Table III, 0-95 C (IPTS-68).

        The three agree within 0.05 m/s between 0 and 60 C.

    Returns
    -------
    float or numpy.ndarray
        Speed of sound in m/s: 1482.38 (20 C), 1496.73 (25 C), 1523.65 (37 C)
        with the default model.

    Raises
    ------
    ValueError
        If ``temp_c`` is outside 0-100 C (water not liquid at 1 atm), not
        finite, or ``model`` is unknown (the message suggests close names).

    Warns
    -----
    ValidityWarning
        If ``temp_c`` is outside the fitted range of the chosen model
        (above 95 C for "marczak" and "del-grosso").

    Notes
    -----
    Do not use k-Wave's ``waterSoundSpeed``: it prints Marczak's second
    coefficient as -5.779136e-2 instead of -5.799136e-2 (errata E6), which
    makes it 0.08 m/s fast at 20 C, 0.13 m/s at 25 C, 0.27 m/s at 37 C.

    Examples
    --------
    >>> round(sound_speed(20.0), 2)
    1482.38
    >>> sound_speed([20.0, 37.0], model="bilaniuk-wong").round(2)
    array([1482.36, 1523.64])
    """
    key = choice(model, "model", MODELS)
    coef, (lo, hi), ref = _SPEED[key]
    t = _temperature(temp_c)
    warn_outside(t, "temp_c", lo, hi, f"the {key} water model ({ref})", "C")
    c = np.polynomial.polynomial.polyval(t, coef)
    return scalar_or_array(c)


def density(temp_c, model: str = "tanaka"):
    """Density of air-free pure water at atmospheric pressure.

    Parameters
    ----------
    temp_c : float or array_like
        Water temperature in degrees Celsius, 0 <= temp_c <= 100.
    model : {"tanaka", "kell"}, optional
        - ``"tanaka"`` (default): Tanaka et al. (2001), Metrologia 38,
          301-309, eq. (1), the CIPM recommended formula, fitted over 0-40 C.
        - ``"kell"``: Kell (1975), J. Chem. Eng. Data 20, 97-105, eq. (16),
          valid 0-150 C (used here up to 100 C). Use it for hot water in
          recipes (agar is dissolved at 80-90 C).

    Returns
    -------
    float or numpy.ndarray
        Density in kg/m^3: 999.975 at the maximum (3.98 C), 998.207 at 20 C,
        997.047 at 25 C.

    Raises
    ------
    ValueError
        If ``temp_c`` is outside 0-100 C or ``model`` is unknown.

    Warns
    -----
    ValidityWarning
        If ``temp_c`` is outside the fitted range (above 40 C for "tanaka").

    Notes
    -----
    The thesis rounds water to 1000 kg/m^3 (Table 1). Air-saturated water
    is about 0.003 kg/m^3 lighter than air-free water; tap water differs by
    dissolved salts. Neither matters at the precision of phantom work.
    """
    key = choice(model, "model", DENSITY_MODELS)
    (lo, hi), ref = _DENSITY[key]
    t = _temperature(temp_c)
    warn_outside(t, "temp_c", lo, hi, f"the {key} water density model ({ref})", "C")
    return scalar_or_array(_density_quiet(t, key))


def attenuation_db_per_cm_mhz2(temp_c=20.0):
    """Attenuation coefficient of pure water, in dB/(cm MHz^2).

    Water's attenuation is classical (viscous) absorption and grows with the
    square of the frequency, ``alpha(f) = a(T) f^2``; this returns ``a(T)``.

    Parameters
    ----------
    temp_c : float or array_like, optional
        Water temperature in C (0-100, default 20).

    Returns
    -------
    float or numpy.ndarray
        ``a(T)`` in dB/(cm MHz^2): 0.00220 at 20 C, 0.00494 at 0 C,
        0.00088 at 60 C.

    Warns
    -----
    ValidityWarning
        Outside 0-60 C, the range of Pinkerton's measurements; there the
        value is extrapolated linearly in log(a) from the end intervals.

    Notes
    -----
    Values: Pinkerton (1949), Proc. Phys. Soc. B 62, 129-141, Table 1
    (``alpha/f^2`` at 0, 5, 10, 15, 20, 30, 40, 50, 60 C, amplitude
    absorption in Np), converted with 20/ln 10 = 8.686 dB/Np and
    interpolated monotonically (PCHIP) in ``log a``.

    The thesis quotes water's attenuation twice, as 0.0022 dB/(cm MHz)
    (Table 1) and as 0.022 dB/(cm MHz) (section 3.2) (errata E6).
    0.0022 is right, but the unit is dB/(cm MHz^2): because water's
    attenuation rises with f^2 rather than f, a per-MHz figure only holds at
    1 MHz (at 5 MHz water attenuates 0.055 dB/cm, i.e. 0.011 dB/(cm MHz)).
    0.022 is a factor ten too high (it is water's attenuation in dB/cm near
    3.2 MHz).
    """
    t = _temperature(temp_c)
    lo, hi = _ATT_RANGE_C
    warn_outside(t, "temp_c", lo, hi, "Pinkerton's (1949) water attenuation data", "C")
    tt = np.atleast_1d(t).astype(float)
    log_a = _LOG_ATT(np.clip(tt, lo, hi))
    x, y = _PINKERTON_T_C, np.log(_PINKERTON_DB)
    slope_lo = (y[1] - y[0]) / (x[1] - x[0])
    slope_hi = (y[-1] - y[-2]) / (x[-1] - x[-2])
    log_a = np.where(tt < lo, y[0] + slope_lo * (tt - lo), log_a)
    log_a = np.where(tt > hi, y[-1] + slope_hi * (tt - hi), log_a)
    a = np.exp(log_a).reshape(np.shape(t))
    return scalar_or_array(a)


def attenuation_db_per_cm(frequency_hz, temp_c=20.0):
    """Attenuation of pure water in dB/cm at a given frequency.

    Parameters
    ----------
    frequency_hz : float or array_like
        Ultrasound frequency in Hz (> 0), e.g. ``5e6``.
    temp_c : float or array_like, optional
        Water temperature in C (0-100, default 20). Broadcast against
        ``frequency_hz``.

    Returns
    -------
    float or numpy.ndarray
        ``a(T) * (f / 1 MHz)^2`` in dB/cm, with ``a(T)`` from
        :func:`attenuation_db_per_cm_mhz2`: 0.0022 dB/cm at 1 MHz and 20 C,
        0.055 dB/cm at 5 MHz, 0.22 dB/cm at 10 MHz.

    Raises
    ------
    ValueError
        If ``frequency_hz`` is not positive or ``temp_c`` is outside 0-100 C.

    Notes
    -----
    See :func:`attenuation_db_per_cm_mhz2` for the source and for why the
    thesis's "0.0022 dB/(cm MHz)" is really dB/(cm MHz^2) and its
    "0.022 dB/(cm MHz)" is a factor ten too high (errata E6).
    """
    f = positive(frequency_hz, "frequency_hz", "Hz")
    a = np.asarray(attenuation_db_per_cm_mhz2(temp_c), dtype=float)
    f_mhz, a = np.broadcast_arrays(f / 1e6, a)
    return scalar_or_array(a * f_mhz**2)


def impedance(temp_c, model: str = "marczak"):
    """Characteristic acoustic impedance of pure water, ``Z = rho c`` (eq. 3).

    Parameters
    ----------
    temp_c : float or array_like
        Water temperature in C (0-100).
    model : str, optional
        Speed of sound model, see :func:`sound_speed`. Density is from
        Tanaka et al. (2001) up to 40 C and Kell (1975) above.

    Returns
    -------
    float or numpy.ndarray
        Impedance in Pa*s/m (rayl); divide by 1e6 for MRayl. About 1.4797e6
        at 20 C and 1.4923e6 at 25 C (the thesis's Table 1 gives 1.48 MRayl).
    """
    t = _temperature(temp_c)
    rho = np.where(t <= 40.0, _density_quiet(t, "tanaka"), _density_quiet(t, "kell"))
    c = np.asarray(sound_speed(t, model=model), dtype=float)
    return scalar_or_array(rho * c)


def _density_quiet(t: np.ndarray, model: str) -> np.ndarray:
    """Density without range warnings (the caller picks the right model)."""
    if model == "tanaka":
        a1, a2, a3, a4, a5 = _TANAKA
        return a5 * (1.0 - (t + a1) ** 2 * (t + a2) / (a3 * (t + a4)))
    return np.polynomial.polynomial.polyval(t, _KELL_NUM) / (1.0 + _KELL_DEN * t)
