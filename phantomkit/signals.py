"""From raw water-tank recordings to speed, attenuation and backscatter.

Thesis section 3.1 measures a phantom by comparing a recording made through
water only (the reference) with one made with the sample in the beam:

* the **time shift** between the two pulses gives the speed of sound,
  eq. (1), via :func:`phantomkit.tank.speed_of_sound`;
* the ratio of their **spectra** gives the attenuation at each frequency,
  eq. (2), and its slope in dB/(cm MHz);
* the ratio of the **Welch power spectra** (Hamming window) of the echo from
  the sample and from a reference reflector gives the backscatter, eq. (4).

A recording is a 1-D array of samples taken at a sampling rate ``fs`` (Hz),
sample ``k`` at time ``k / fs`` after the trigger. The water and sample
recordings of one measurement must share the trigger (time origin) and
``fs``.

This module also makes synthetic recordings with known properties
(:func:`tone_burst`, :func:`through_sample`, :func:`scatterer_echo`), used by
the tests and for teaching.

Spectra are plain DFT magnitudes (no 1/N or 1/fs scaling) because only
ratios of spectra computed the same way enter eqs. (2) and (4).

Impossible input raises ``ValueError``; input that is possible but almost
certainly a mistake gives a :class:`phantomkit.PlausibilityWarning` naming
it: a sampling rate below 100 kHz (``fs`` in MHz?), a centre frequency
outside 20 kHz-500 MHz, a thickness outside 0.1 mm-50 cm, a speed from the
delay outside 1000-4000 m/s (see :func:`phantomkit.tank.speed_of_sound`), a
negative attenuation slope over the band (the two recordings swapped?).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
from scipy import fft as sp_fft
from scipy import signal as sp_signal

from phantomkit import tank
from phantomkit._validate import PlausibilityWarning, as_array, choice, positive, warn_implausible, \
    warn_unless_within

__all__ = [
    "SpeedMeasurement",
    "AttenuationMeasurement",
    "BackscatterMeasurement",
    "time_shift",
    "amplitude_spectrum",
    "power_spectrum",
    "welch_power",
    "measure_speed",
    "measure_attenuation",
    "measure_backscatter",
    "tone_burst",
    "through_sample",
    "scatterer_echo",
]

#: Default dynamic range for choosing the analysis band: frequencies where
#: the reference spectrum is within this many dB of its peak.
DEFAULT_BAND_DB = 20.0


# ---------------------------------------------------------------------------
# validation helpers
# ---------------------------------------------------------------------------

def _recording(x, name: str) -> np.ndarray:
    """A 1-D, finite, non-empty float recording."""
    if isinstance(x, (str, bytes)) or x is None:
        raise TypeError(f"{name} must be a 1-D array of samples, got {x!r}")
    arr = np.asarray(x)
    if arr.size == 0:
        raise ValueError(f"{name} is empty; a recording needs at least one sample")
    if arr.ndim != 1:
        raise ValueError(
            f"{name} must be a 1-D array of samples, got an array of shape {arr.shape}; "
            "pass one recording (e.g. one A-line) at a time"
        )
    if np.iscomplexobj(arr):
        raise TypeError(f"{name} must be real-valued (an RF recording), got complex samples")
    try:
        arr = arr.astype(float)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be numeric samples") from None
    bad = ~np.isfinite(arr)
    if np.any(bad):
        first = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"{name} has {int(bad.sum())} NaN or infinite sample(s) (first at index {first}); "
            "clean or crop the recording"
        )
    return arr


def _fs(fs) -> float:
    arr = positive(fs, "fs", "Hz")
    if arr.ndim != 0:
        raise ValueError(f"fs must be a single sampling rate in Hz, got shape {arr.shape}")
    warn_unless_within(arr, "fs", 1e5, 1e11, "Hz",
                       "an ultrasound recording is sampled at MHz rates, given in Hz (50 MHz is 50e6): "
                       "was fs given in MHz?", stacklevel=5)
    return float(arr)


def _check_thickness_cm(d: float) -> None:
    warn_unless_within(d, "thickness_cm", 0.01, 50.0, "cm",
                       "a sample thickness in centimetres is expected (10 mm is 1 cm): was it given in mm or m?",
                       stacklevel=5)


def _scalar(value, name: str, unit: str, *, positive_only=False, nonneg=False) -> float:
    arr = positive(value, name, unit) if positive_only else as_array(value, name, unit)
    if arr.ndim != 0:
        raise ValueError(f"{name} must be a single number{f' in {unit}' if unit else ''}")
    v = float(arr)
    if nonneg and v < 0:
        raise ValueError(f"{name} must be >= 0 (in {unit}), got {v:g}")
    return v


def _same_length(a: np.ndarray, b: np.ndarray, name_a: str, name_b: str, why: str) -> None:
    if a.size != b.size:
        raise ValueError(
            f"{name_a} and {name_b} must have the same length ({why}), "
            f"got {a.size} and {b.size} samples; gate both with the same window"
        )


def _window(window, n: int) -> np.ndarray | None:
    if window is None:
        return None
    if isinstance(window, (str, tuple)):
        try:
            return sp_signal.get_window(window, n)
        except ValueError as exc:
            raise ValueError(f"unknown window {window!r}: {exc}") from None
    w = as_array(window, "window")
    if w.shape != (n,):
        raise ValueError(f"window array must have shape ({n},), got {w.shape}")
    return w


def _nfft(nfft, n: int) -> int:
    if nfft is None:
        return n
    if isinstance(nfft, bool) or not isinstance(nfft, (int, np.integer)):
        raise TypeError(f"nfft must be an integer number of points, got {nfft!r}")
    if nfft < n:
        raise ValueError(
            f"nfft must be >= the recording length {n} (zero-padding only; "
            f"crop the recording instead of truncating), got {nfft}"
        )
    return int(nfft)


# ---------------------------------------------------------------------------
# delay
# ---------------------------------------------------------------------------

def time_shift(reference, signal, fs, *, max_lag_s=None):
    """Time by which ``signal`` lags ``reference``, by cross-correlation.

    The lag maximising the cross-correlation
    ``r[k] = sum_n signal[n] * reference[n - k]`` (``scipy.signal.correlate``,
    lags from ``scipy.signal.correlation_lags``) is refined to a fraction of
    a sample by fitting a parabola through the peak and its two neighbours,
    ``p = (r[-1] - r[+1]) / (2 (r[-1] - 2 r[0] + r[+1]))``. For pulses
    sampled well above Nyquist (several samples per period) the bias of this
    estimator is a small fraction of a sample (~0.01 sample at 20 samples
    per period).

    Parameters
    ----------
    reference : array_like, 1-D
        Reference recording (e.g. through water only).
    signal : array_like, 1-D
        Recording to compare (e.g. with the sample); may differ in length.
        Both must share the time origin (trigger).
    fs : float
        Sampling rate in Hz (> 0).
    max_lag_s : float, optional
        Search the peak only for ``|lag| <= max_lag_s`` (s), e.g. to avoid
        locking on a later echo. Default: all lags.

    Returns
    -------
    float
        Delay in s, positive when ``signal`` arrives later than
        ``reference``.

    Notes
    -----
    The peak of the (signed) correlation is used, so an inverted copy of the
    pulse is not matched at its own position; the delay is the shift of the
    pulses' common waveform, which for a zero-phase (non-dispersive) loss is
    exactly the group delay.
    """
    ref = _recording(reference, "reference")
    sig = _recording(signal, "signal")
    fs = _fs(fs)
    if not np.any(ref):
        raise ValueError("reference is all zeros; there is no pulse to align")
    if not np.any(sig):
        raise ValueError("signal is all zeros; there is no pulse to align")
    corr = sp_signal.correlate(sig, ref, mode="full")
    lags = sp_signal.correlation_lags(sig.size, ref.size, mode="full")
    if max_lag_s is not None:
        max_lag = _scalar(max_lag_s, "max_lag_s", "s", positive_only=True) * fs
        keep = np.abs(lags) <= max_lag
        if not np.any(keep):
            raise ValueError(f"max_lag_s = {max_lag_s:g} s is shorter than one sample")
        idx_valid = np.flatnonzero(keep)
    else:
        idx_valid = np.arange(corr.size)
    i = int(idx_valid[np.argmax(corr[idx_valid])])
    frac = 0.0
    if idx_valid[0] < i < idx_valid[-1]:
        a, b, c = corr[i - 1], corr[i], corr[i + 1]
        den = a - 2.0 * b + c
        if den < 0:  # a proper maximum
            frac = 0.5 * (a - c) / den
    return float((lags[i] + frac) / fs)


# ---------------------------------------------------------------------------
# spectra
# ---------------------------------------------------------------------------

def amplitude_spectrum(x, fs, nfft=None, window=None):
    """One-sided amplitude spectrum ``|X(f)|`` of a real recording.

    Parameters
    ----------
    x : array_like, 1-D
        Recording.
    fs : float
        Sampling rate in Hz (> 0).
    nfft : int, optional
        FFT length (>= ``len(x)``, zero-padded); default ``len(x)``.
    window : str, tuple or array_like, optional
        Taper applied before the FFT, any ``scipy.signal.get_window`` name
        (e.g. ``"hann"``, ``"hamming"``) or an array of ``len(x)``. Default:
        none (rectangular). A taper over a whole record weights a pulse by
        its position, so compare tapered spectra only of recordings gated
        around their pulses in the same way.

    Returns
    -------
    freq_hz : numpy.ndarray
        ``nfft // 2 + 1`` frequencies from 0 to ``fs / 2`` in Hz.
    amplitude : numpy.ndarray
        ``|rfft(x * window, nfft)|``, unscaled (in the units of ``x``).
    """
    arr = _recording(x, "x")
    fs = _fs(fs)
    n = _nfft(nfft, arr.size)
    w = _window(window, arr.size)
    if w is not None:
        arr = arr * w
    spec = np.abs(sp_fft.rfft(arr, n))
    return sp_fft.rfftfreq(n, 1.0 / fs), spec


def power_spectrum(x, fs, nfft=None, window=None):
    """One-sided power spectrum ``|X(f)|^2``; see :func:`amplitude_spectrum`.

    Returns
    -------
    freq_hz, power : numpy.ndarray
        Frequencies in Hz and ``|rfft(x * window, nfft)|^2`` (units of x^2).
    """
    f, a = amplitude_spectrum(x, fs, nfft=nfft, window=window)
    return f, a * a


def _nperseg(nperseg, n: int) -> int:
    if nperseg is None:
        return min(256, n)
    if isinstance(nperseg, bool) or not isinstance(nperseg, (int, np.integer)):
        raise TypeError(f"nperseg must be an integer number of samples, got {nperseg!r}")
    if not 2 <= nperseg <= n:
        raise ValueError(f"nperseg must lie in [2, {n}] (the recording length), got {nperseg}")
    return int(nperseg)


def welch_power(x, fs, nperseg=None):
    """Welch power spectral density with a Hamming window (thesis section 3.1).

    The thesis computes backscattered power by tapering with a Hamming
    window (against spectral leakage) and averaging with Welch's method;
    this is ``scipy.signal.welch(x, fs, window="hamming", nperseg=nperseg)``
    with 50 % overlap, mean removal per segment (``detrend="constant"``) and
    density scaling.

    Parameters
    ----------
    x : array_like, 1-D
        Recording.
    fs : float
        Sampling rate in Hz (> 0).
    nperseg : int, optional
        Segment length in samples, 2 <= nperseg <= len(x); default
        ``min(256, len(x))``. Longer segments give finer frequency
        resolution, shorter ones more averaging.

    Returns
    -------
    freq_hz : numpy.ndarray
        Frequencies in Hz.
    pxx : numpy.ndarray
        Power spectral density in units of x^2/Hz.
    """
    arr = _recording(x, "x")
    fs = _fs(fs)
    seg = _nperseg(nperseg, arr.size)
    return sp_signal.welch(arr, fs=fs, window="hamming", nperseg=seg)


def _default_band(freq: np.ndarray, spec_db: np.ndarray, drop_db: float) -> tuple[float, float]:
    """Contiguous band around the spectral peak within ``drop_db`` of it."""
    valid = freq > 0
    ipk = int(np.flatnonzero(valid)[np.argmax(spec_db[valid])])
    above = spec_db >= spec_db[ipk] - drop_db
    lo = ipk
    while lo - 1 >= 0 and above[lo - 1] and freq[lo - 1] > 0:
        lo -= 1
    hi = ipk
    while hi + 1 < freq.size and above[hi + 1]:
        hi += 1
    return float(freq[lo]), float(freq[hi])


def _band_mask(freq: np.ndarray, band_hz, ref_db: np.ndarray, drop_db: float):
    if band_hz is None:
        band = _default_band(freq, ref_db, drop_db)
    else:
        b = as_array(band_hz, "band_hz", "Hz")
        if b.shape != (2,):
            raise ValueError(f"band_hz must be a pair (f_lo, f_hi) in Hz, got {band_hz!r}")
        if not 0 <= b[0] < b[1]:
            raise ValueError(f"band_hz must satisfy 0 <= f_lo < f_hi (Hz), got {band_hz!r}")
        band = (float(b[0]), float(b[1]))
    mask = (freq >= band[0]) & (freq <= band[1]) & (freq > 0)
    if not np.any(mask):
        step = freq[1] - freq[0] if freq.size > 1 else float("nan")
        raise ValueError(
            f"band_hz = ({band[0]:g}, {band[1]:g}) Hz contains no analysis frequency "
            f"(grid 0 to {freq[-1]:g} Hz in steps of {step:g} Hz); widen the band "
            "or use a longer nfft/nperseg"
        )
    return mask, band


# ---------------------------------------------------------------------------
# measurements
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class SpeedMeasurement:
    """Result of :func:`measure_speed`.

    Attributes
    ----------
    delay_s : float
        ``t_sample - t_water`` in s (negative: the sample is faster).
    speed_m_per_s : float
        Speed of sound in the sample, eq. (1), in m/s.
    setup : str
        ``"through"`` or ``"pulse-echo"``.
    """

    delay_s: float
    speed_m_per_s: float
    setup: str


def measure_speed(water_wave, sample_wave, fs, thickness_m, water_speed, setup="through",
                  *, max_lag_s=None):
    """Speed of sound in a sample from two water-tank recordings, eq. (1).

    The delay is :func:`time_shift` (``sample_wave`` relative to
    ``water_wave``) and the speed :func:`phantomkit.tank.speed_of_sound`.

    Parameters
    ----------
    water_wave : array_like, 1-D
        Recording through water only (for pulse-echo: the reflector echo
        without the sample).
    sample_wave : array_like, 1-D
        Recording with the sample in the beam, same trigger and ``fs``.
    fs : float
        Sampling rate in Hz (> 0).
    thickness_m : float
        Sample thickness in m (> 0).
    water_speed : float
        Speed of sound in the tank water in m/s (> 0), e.g. from
        :mod:`phantomkit.water` at the measured temperature.
    setup : {"through", "through-transmission", "pulse-echo"}, optional
    max_lag_s : float, optional
        Passed to :func:`time_shift`.

    Returns
    -------
    SpeedMeasurement
    """
    setup_name = choice(setup, "setup", ("through", "through-transmission", "pulse-echo"))
    setup_name = "pulse-echo" if setup_name == "pulse-echo" else "through"
    d = _scalar(thickness_m, "thickness_m", "m", positive_only=True)
    cw = _scalar(water_speed, "water_speed", "m/s", positive_only=True)
    dt = time_shift(water_wave, sample_wave, fs, max_lag_s=max_lag_s)
    c = tank.speed_of_sound(dt, d, cw, setup=setup_name)
    return SpeedMeasurement(delay_s=dt, speed_m_per_s=float(c), setup=setup_name)


@dataclass(frozen=True)
class AttenuationMeasurement:
    """Result of :func:`measure_attenuation`.

    Attributes
    ----------
    frequency_hz : numpy.ndarray
        Analysis frequencies (inside the band) in Hz.
    attenuation_db_per_cm : numpy.ndarray
        ``-(20/d) log10(|A(f)| / |A0(f)|)`` in dB/cm at those frequencies.
    slope_db_per_cm_mhz : float
        Least-squares slope over the band, dB/(cm MHz) (= ``fit.slope_db_per_cm_mhz``).
    fit : phantomkit.tank.AttenuationFit
        The full straight-line fit.
    band_hz : tuple of float
        ``(f_lo, f_hi)`` in Hz actually used.
    """

    frequency_hz: np.ndarray
    attenuation_db_per_cm: np.ndarray
    slope_db_per_cm_mhz: float
    fit: tank.AttenuationFit
    band_hz: tuple

    def powerlaw(self) -> tank.PowerLawFit:
        """Power-law fit ``alpha0 * f_MHz**n`` of the band (:func:`phantomkit.tank.powerlaw_fit`)."""
        return tank.powerlaw_fit(self.frequency_hz, self.attenuation_db_per_cm)


def measure_attenuation(water_wave, sample_wave, fs, thickness_cm, band_hz=None, *,
                        through_origin=True, nfft=None, window=None,
                        band_db=DEFAULT_BAND_DB):
    """Attenuation spectrum and slope of a sample from two recordings, eq. (2).

    Computes the AMPLITUDE spectra ``|A0(f)|`` (water) and ``|A(f)|``
    (sample) with :func:`amplitude_spectrum` and
    ``alpha(f) = -(20 / d) log10(|A(f)| / |A0(f)|)`` in dB/cm, the amplitude
    form of eq. (2) (errata E1: the thesis's ``10/d`` is the form for
    power spectra and would halve the result here). The slope in
    dB/(cm MHz) is :func:`phantomkit.tank.attenuation_slope` over the band.

    Parameters
    ----------
    water_wave, sample_wave : array_like, 1-D
        Recordings without and with the sample; same length (so the two
        spectra are taken over the same time gate and frequency grid), same
        ``fs`` and trigger.
    fs : float
        Sampling rate in Hz (> 0).
    thickness_cm : float
        Sample thickness in cm (> 0); for pulse-echo, the path ``2 d``.
    band_hz : (float, float), optional
        Frequency band ``(f_lo, f_hi)`` in Hz for the result and the fit.
        Default: the contiguous band around the peak of the water (reference)
        amplitude spectrum where it is within ``band_db`` (20) dB of that
        peak, i.e. above 10 % of the peak amplitude. Outside it the ratio is
        dominated by noise. 0 Hz is always excluded.
    through_origin : bool, optional
        Fit ``alpha = slope * f`` (default, the thesis's linear law) or with
        an intercept (absorbs frequency-independent losses such as interface
        transmission, see :func:`phantomkit.tank.transmission_coefficient`).
    nfft : int, optional
        FFT length (zero padding, >= recording length).
    window : str, tuple or array_like, optional
        Taper before the FFT; default none, since a taper over the whole
        record would weight the shifted sample pulse differently from the
        water pulse.
    band_db : float, optional
        Dynamic range in dB for the default band.

    Returns
    -------
    AttenuationMeasurement

    Warns
    -----
    PlausibilityWarning
        A negative slope (the sample's spectrum above the water's over the
        band: ``water_wave`` and ``sample_wave`` swapped?), ``thickness_cm``
        outside 0.01-50 cm, ``fs`` below 100 kHz. Single frequencies where
        noise makes the ratio exceed 1 are not flagged.

    Notes
    -----
    The substitution method gives the attenuation in excess of the water the
    sample replaces, and includes interface losses; see
    :func:`phantomkit.tank.attenuation`.
    """
    ref = _recording(water_wave, "water_wave")
    sam = _recording(sample_wave, "sample_wave")
    _same_length(ref, sam, "water_wave", "sample_wave", "spectra over the same gate")
    d = _scalar(thickness_cm, "thickness_cm", "cm", positive_only=True)
    drop = _scalar(band_db, "band_db", "dB", positive_only=True)
    freq, a0 = amplitude_spectrum(ref, fs, nfft=nfft, window=window)
    _, a1 = amplitude_spectrum(sam, fs, nfft=nfft, window=window)
    if not np.any(a0[1:] > 0):
        raise ValueError("water_wave has no spectral content above 0 Hz")
    with np.errstate(divide="ignore"):
        ref_db = 20.0 * np.log10(a0)
    mask, band = _band_mask(freq, band_hz, ref_db, drop)
    f, r0, r1 = freq[mask], a0[mask], a1[mask]
    if np.any(r0 <= 0) or np.any(r1 <= 0):
        raise ValueError(
            "a spectrum is exactly zero at some frequencies in the band "
            f"({band[0]:g}-{band[1]:g} Hz); narrow band_hz"
        )
    _check_thickness_cm(d)
    with warnings.catch_warnings():  # noise can push single frequencies above 1; the slope is checked below
        warnings.simplefilter("ignore", PlausibilityWarning)
        alpha = np.atleast_1d(tank.attenuation(r1 / r0, d, kind="amplitude"))
    fit = tank.attenuation_slope(f, alpha, through_origin=through_origin)
    if fit.slope_db_per_cm_mhz < 0:
        warn_implausible(
            f"measure_attenuation: the attenuation slope is negative ({fit.slope_db_per_cm_mhz:.4g} dB/(cm MHz)): "
            "sample_wave carries more energy than water_wave over the band; were the two recordings swapped "
            "(water_wave first)?")
    return AttenuationMeasurement(
        frequency_hz=f,
        attenuation_db_per_cm=alpha,
        slope_db_per_cm_mhz=fit.slope_db_per_cm_mhz,
        fit=fit,
        band_hz=band,
    )


@dataclass(frozen=True)
class BackscatterMeasurement:
    """Result of :func:`measure_backscatter`.

    Attributes
    ----------
    frequency_hz : numpy.ndarray
        Analysis frequencies (inside the band) in Hz.
    mu_db : numpy.ndarray
        Backscatter ``-10 log10(I(f) / I0(f))`` in dB, eq. (4).
    mean_db : float
        Arithmetic mean of ``mu_db`` over the band, in dB.
    band_hz : tuple of float
        ``(f_lo, f_hi)`` in Hz actually used.
    """

    frequency_hz: np.ndarray
    mu_db: np.ndarray
    mean_db: float
    band_hz: tuple


def measure_backscatter(reference_echo, sample_echo, fs, band_hz=None, nperseg=None, *,
                        band_db=DEFAULT_BAND_DB):
    """Backscatter spectrum of a sample, eq. (4), from Welch powers.

    ``I0(f)`` and ``I(f)`` are :func:`welch_power` (Hamming window, Welch
    averaging, as in thesis section 3.1) of the reference echo (from the
    plane reflector, without the sample) and of the echo signal from the
    sample; ``mu(f) = -10 log10(I(f) / I0(f))``.

    Parameters
    ----------
    reference_echo, sample_echo : array_like, 1-D
        Gated recordings of the same length (Welch averages power over the
        gate, so gates of different lengths would not be comparable).
    fs : float
        Sampling rate in Hz (> 0).
    band_hz : (float, float), optional
        Band in Hz. Default: contiguous band around the peak of the
        reference Welch power within ``band_db`` (20) dB of it (power dB,
        i.e. above 1 % of the peak power).
    nperseg : int, optional
        Welch segment length (same for both); default ``min(256, len)``.
    band_db : float, optional
        Dynamic range in dB for the default band.

    Returns
    -------
    BackscatterMeasurement
    """
    ref = _recording(reference_echo, "reference_echo")
    sam = _recording(sample_echo, "sample_echo")
    _same_length(ref, sam, "reference_echo", "sample_echo", "Welch powers over the same gate")
    drop = _scalar(band_db, "band_db", "dB", positive_only=True)
    freq, p0 = welch_power(ref, fs, nperseg=nperseg)
    _, p1 = welch_power(sam, fs, nperseg=nperseg)
    if not np.any(p0[1:] > 0):
        raise ValueError("reference_echo has no spectral content above 0 Hz")
    with np.errstate(divide="ignore"):
        ref_db = 10.0 * np.log10(p0)
    mask, band = _band_mask(freq, band_hz, ref_db, drop)
    f, q0, q1 = freq[mask], p0[mask], p1[mask]
    if np.any(q0 <= 0) or np.any(q1 <= 0):
        raise ValueError(
            "a Welch power is exactly zero at some frequencies in the band "
            f"({band[0]:g}-{band[1]:g} Hz); narrow band_hz"
        )
    with warnings.catch_warnings():
        # The reference is whatever echo the user compares with (a calibrated plane reflector, or a
        # synthetic pulse as in notebook 01), so I > I0 is not flagged here; tank.backscatter flags it
        # when called directly with a ratio.
        warnings.simplefilter("ignore", PlausibilityWarning)
        mu = np.atleast_1d(tank.backscatter(q1 / q0))
    return BackscatterMeasurement(frequency_hz=f, mu_db=mu, mean_db=float(np.mean(mu)),
                                  band_hz=band)


# ---------------------------------------------------------------------------
# synthetic recordings
# ---------------------------------------------------------------------------

_BURST_WINDOWS = ("gaussian", "hann")


def tone_burst(fs, f0_hz, cycles=3, duration_s=None, t0_s=None, *, window="gaussian",
               phase_rad=0.0):
    """A windowed sine burst, the usual test pulse of a water-tank set-up.

    ``x(t) = w(t - t0) * cos(2 pi f0 (t - t0) + phase_rad)`` sampled at
    ``t = k / fs``, ``k = 0 .. round(duration_s * fs) - 1``. With ``T =
    cycles / f0`` the burst length:

    * ``window="gaussian"``: ``w = exp(-(t - t0)^2 / (2 sigma^2))`` with
      ``sigma = T / 6``, so ``t0 +- 3 sigma`` spans the ``cycles`` periods;
    * ``window="hann"``: ``w = cos^2(pi (t - t0) / T)`` for ``|t - t0| <= T/2``,
      0 elsewhere.

    Parameters
    ----------
    fs : float
        Sampling rate in Hz (> 0).
    f0_hz : float
        Centre frequency in Hz (0 < f0 < fs/2).
    cycles : float, optional
        Number of periods in the burst (> 0).
    duration_s : float, optional
        Record length in s; default ``8 T`` (at least 2 samples).
    t0_s : float, optional
        Time of the burst centre in s; default ``T`` (the burst starts about
        at ``T/2``, leaving room for negative delays).
    window : {"gaussian", "hann"}, optional
    phase_rad : float, optional
        Carrier phase at the centre; 0 gives a symmetric (cosine) pulse.

    Returns
    -------
    numpy.ndarray
        The samples (time axis ``np.arange(len(x)) / fs``), peak about 1.
    """
    fs = _fs(fs)
    f0 = _scalar(f0_hz, "f0_hz", "Hz", positive_only=True)
    warn_unless_within(f0, "f0_hz", 20e3, 500e6, "Hz",
                       "an ultrasound centre frequency in Hz is expected (5 MHz is 5e6 Hz): was it given in MHz?")
    if f0 >= fs / 2:
        raise ValueError(f"f0_hz must be below the Nyquist frequency fs/2 = {fs / 2:g} Hz, "
                         f"got {f0:g}")
    ncyc = _scalar(cycles, "cycles", "periods", positive_only=True)
    window = choice(window, "window", _BURST_WINDOWS)
    T = ncyc / f0
    dur = 8.0 * T if duration_s is None else _scalar(duration_s, "duration_s", "s",
                                                     positive_only=True)
    t0 = T if t0_s is None else _scalar(t0_s, "t0_s", "s")
    phase = _scalar(phase_rad, "phase_rad", "rad")
    n = max(2, int(round(dur * fs)))
    t = np.arange(n) / fs - t0
    if window == "gaussian":
        sigma = T / 6.0
        w = np.exp(-0.5 * (t / sigma) ** 2)
    else:
        w = np.where(np.abs(t) <= T / 2, np.cos(np.pi * t / T) ** 2, 0.0)
    return w * np.cos(2.0 * np.pi * f0 * t + phase)


def _rng(rng):
    return np.random.default_rng(rng)


def through_sample(pulse, fs, delay_s, alpha_db_per_cm_mhz, thickness_cm, power=1.0,
                   noise=0.0, rng=None):
    """Synthetic recording through a sample: known delay and attenuation.

    Applies, in the frequency domain, ``Y(f) = X(f) * 10**(-alpha(f) * d / 20)
    * exp(-2j pi f delay_s)`` with ``alpha(f) = alpha0 * f_MHz ** power`` in
    dB/cm and ``d = thickness_cm``: an exact (band-limited, sub-sample)
    delay and a zero-phase, frequency-dependent amplitude loss. The record is
    zero-padded before the FFT so the shift does not wrap around, then
    cropped back to ``len(pulse)``. Optional white Gaussian noise is added.

    Parameters
    ----------
    pulse : array_like, 1-D
        Reference recording through water (e.g. :func:`tone_burst`).
    fs : float
        Sampling rate in Hz (> 0).
    delay_s : float
        Delay to apply in s (negative = earlier, as for a sample faster than
        water; see :func:`phantomkit.tank.expected_delay`).
    alpha_db_per_cm_mhz : float
        ``alpha0`` (>= 0) in dB/(cm MHz^power).
    thickness_cm : float
        Acoustic path in the sample in cm (> 0).
    power : float, optional
        Power-law exponent ``n`` (>= 0); 1 = linear in frequency.
    noise : float, optional
        Standard deviation of the added white noise, in the units of
        ``pulse`` (>= 0). Default 0 (no noise, no random numbers drawn).
    rng : None, int or numpy.random.Generator, optional
        Seed or generator for the noise (``np.random.default_rng(rng)``).

    Returns
    -------
    numpy.ndarray
        The recording, same length as ``pulse``.

    Raises
    ------
    ValueError
        If the delayed pulse would leave the record (more than 1e-6 of its
        energy shifted outside): use a longer record or move the pulse.

    Notes
    -----
    The loss is zero-phase, i.e. the sample is modelled without dispersion
    (the small speed-versus-frequency change that accompanies attenuation in
    real media is neglected), so the cross-correlation delay equals
    ``delay_s`` exactly.
    """
    x = _recording(pulse, "pulse")
    fs = _fs(fs)
    dt = _scalar(delay_s, "delay_s", "s")
    a0 = _scalar(alpha_db_per_cm_mhz, "alpha_db_per_cm_mhz", "dB/(cm MHz^power)", nonneg=True)
    d = _scalar(thickness_cm, "thickness_cm", "cm", positive_only=True)
    _check_thickness_cm(d)
    n_pow = _scalar(power, "power", "", nonneg=True)
    sd = _scalar(noise, "noise", "units of pulse", nonneg=True)
    n = x.size
    shift = abs(dt) * fs
    npad = sp_fft.next_fast_len(n + int(math.ceil(shift)) + n // 2 + 16, real=True)
    f = sp_fft.rfftfreq(npad, 1.0 / fs)
    loss_db = a0 * (f / 1e6) ** n_pow * d
    h = 10.0 ** (-loss_db / 20.0) * np.exp(-2j * np.pi * f * dt)
    if npad % 2 == 0:
        # Nyquist bin of a real signal must stay real: keep only its real part.
        h[-1] = h[-1].real
    y_full = sp_fft.irfft(sp_fft.rfft(x, npad) * h, npad)
    y = y_full[:n]
    e_all = float(np.dot(y_full, y_full))
    if e_all > 0 and float(np.dot(y_full[n:], y_full[n:])) > 1e-6 * e_all:
        raise ValueError(
            f"delay_s = {dt:g} s shifts the pulse out of the {n / fs:g} s record; "
            "use a longer record (duration_s) or move the pulse (t0_s)"
        )
    if sd > 0:
        y = y + _rng(rng).normal(0.0, sd, size=n)
    return y


def scatterer_echo(pulse, fs, duration_s, density_per_us=10.0, amplitude=1.0, rng=None):
    """Synthetic backscatter recording: random point scatterers convolved with a pulse.

    Each sample of the record holds a scatterer with probability
    ``p = density_per_us * 1e6 / fs`` (Bernoulli positions, at most one per
    sample) with a zero-mean Gaussian amplitude of standard deviation
    ``amplitude``; the scatterer sequence is convolved with ``pulse``
    (1-D acoustic model without attenuation or diffraction). Its expected
    power spectrum is ``p * amplitude**2 * |P(f)|^2`` per sample, so the
    backscattered power grows linearly with the density and with
    ``amplitude**2``.

    Parameters
    ----------
    pulse : array_like, 1-D
        Round-trip pulse shape (e.g. :func:`tone_burst`, or the reference
        reflector echo).
    fs : float
        Sampling rate in Hz (> 0).
    duration_s : float
        Record length in s (> 0).
    density_per_us : float, optional
        Mean number of scatterers per microsecond of record (> 0; at most
        ``fs * 1e-6``, one per sample).
    amplitude : float, optional
        Standard deviation of the scatterer amplitudes (> 0), relative to
        ``pulse``.
    rng : None, int or numpy.random.Generator, optional
        Seed or generator (``np.random.default_rng(rng)``).

    Returns
    -------
    numpy.ndarray
        ``round(duration_s * fs)`` samples.
    """
    p = _recording(pulse, "pulse")
    fs = _fs(fs)
    dur = _scalar(duration_s, "duration_s", "s", positive_only=True)
    dens = _scalar(density_per_us, "density_per_us", "1/us", positive_only=True)
    amp = _scalar(amplitude, "amplitude", "units of pulse", positive_only=True)
    prob = dens * 1e6 / fs  # scatterers per sample
    if prob > 1.0:
        raise ValueError(
            f"density_per_us = {dens:g} exceeds one scatterer per sample "
            f"({fs * 1e-6:g} per us at fs = {fs:g} Hz)"
        )
    n = int(round(dur * fs))
    if n < 1:
        raise ValueError(f"duration_s = {dur:g} s is shorter than one sample at fs = {fs:g} Hz")
    g = _rng(rng)
    where = g.random(n) < prob
    s = np.where(where, g.normal(0.0, amp, size=n), 0.0)
    # Centre the pulse on each scatterer: a scatterer at sample k gives the
    # pulse's peak at sample k.
    k_pk = int(np.argmax(np.abs(p)))
    full = sp_signal.fftconvolve(s, p, mode="full")
    return full[k_pk:k_pk + n]
