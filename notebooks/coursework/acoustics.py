"""Teaching helpers for notebook 1, *Acoustics and the water tank*.

Everything notebook ``01_acoustics_water_tank.ipynb`` computes, plots, shows
in a widget or checks in an exercise lives here, so that the tests can run it
without a kernel. The physics itself is in :mod:`phantomkit.water`,
:mod:`phantomkit.tank` and :mod:`phantomkit.signals`; this module only chains
them for the notebook.

Contents
--------
Tables
    :func:`water_speed_table`, :func:`table1_impedance`,
    :func:`interface_table`, :func:`thesis_examples`.
Plots and widget callbacks (each returns a :class:`matplotlib.figure.Figure`)
    :func:`render_water` (speed and wavelength vs temperature, eq. 5),
    :func:`render_near_field` (on-axis pressure of a piston, eq. 6),
    :func:`render_attenuation` (eq. 2, amplitude vs power spectra),
    :func:`render_tank` and :func:`plot_tank_recording` (a synthetic
    water-tank measurement, eqs. 1-2), :func:`plot_backscatter` (eq. 4),
    :func:`plot_interfaces`.
Explorers (ipywidgets)
    :func:`make_water_explorer`, :func:`make_near_field_explorer`,
    :func:`make_attenuation_explorer`, :func:`make_tank_explorer`.
Synthetic recordings
    :func:`simulate_tank`, :func:`analyse_tank`, :func:`simulate_backscatter`.
Exercise checkers
    :func:`check_01_1` (attenuation in dB/cm), :func:`check_01_2` (near-field
    length), :func:`check_01_3` (intensity reflection water/agar).

Units follow the package: SI unless the name says otherwise (``temp_c``,
``thickness_cm``, ``frequency_mhz``, ``diameter_mm``).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from phantomkit import signals, tables, tank, water
from phantomkit._validate import ValidityWarning
from coursework import Check, Explorer, as_number, check_number, first_mistake, near, not_answered

__all__ = [
    "water_speed_table", "table1_impedance", "interface_table", "thesis_examples",
    "render_water", "make_water_explorer",
    "on_axis_pressure", "render_near_field", "make_near_field_explorer",
    "attenuation_demo", "render_attenuation", "make_attenuation_explorer",
    "TankRecording", "simulate_tank", "analyse_tank", "plot_tank_recording", "render_tank",
    "make_tank_explorer", "BackscatterRecording", "simulate_backscatter", "plot_backscatter",
    "plot_interfaces",
    "EX1", "EX2", "EX3", "check_01_1", "check_01_2", "check_01_3",
]

FS_HZ = 50e6          # sampling rate of the synthetic recordings
F0_HZ = 5e6           # centre frequency of the synthetic pulses


def _figure(width: float = 9.0, height: float = 3.4) -> Figure:
    """A pyplot-free figure with an Agg canvas (so it can be drawn and hashed)."""
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _positive(value, name: str, unit: str = "") -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be positive and finite, got {value!r}{' ' + unit if unit else ''}")
    return v


# ---------------------------------------------------------------- tables

def water_speed_table(temps_c=(0, 10, 20, 25, 30, 37, 40, 50, 60)) -> pd.DataFrame:
    """Speed of sound, density and impedance of pure water at some temperatures.

    Parameters
    ----------
    temps_c : sequence of float, optional
        Temperatures in C (0-100).

    Returns
    -------
    pandas.DataFrame
        Columns ``temp_c``, one ``c_<model>_m_per_s`` per model of
        :func:`phantomkit.water.sound_speed` (Marczak 1997, Bilaniuk & Wong
        1993, Del Grosso & Mader 1972), ``density_kg_per_m3`` (Tanaka 2001 /
        Kell 1975) and ``impedance_mrayl`` (eq. 3).
    """
    t = np.asarray(temps_c, dtype=float)
    out = {"temp_c": t}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        for m in water.MODELS:
            out[f"c_{m.replace('-', '_')}_m_per_s"] = np.atleast_1d(water.sound_speed(t, model=m))
        rho = np.array([water.density(x, model="tanaka" if x <= 40 else "kell") for x in t])
        out["density_kg_per_m3"] = rho
        out["impedance_mrayl"] = np.atleast_1d(water.impedance(t)) / tank.MRAYL
    return pd.DataFrame(out)


def table1_impedance() -> pd.DataFrame:
    """Thesis Table 1 with its impedance column recomputed from eq. (3).

    Returns
    -------
    pandas.DataFrame
        ``tissue``, ``speed_m_per_s``, ``density_kg_per_m3``,
        ``impedance_mrayl`` (as printed), ``impedance_eq3_mrayl``
        (density * speed / 1e6) and ``difference_pct`` (eq. 3 vs printed).
        Cortical (-7 %) and trabecular (+37 %) bone disagree with their own
        density and speed; every other row agrees within 1 %.
    """
    t = tables.tissues()
    df = t[["tissue", "speed_m_per_s", "density_kg_per_m3", "impedance_mrayl"]].copy()
    ok = df["density_kg_per_m3"].notna().to_numpy()          # Marrow: density not given
    z = np.full(len(df), np.nan)
    z[ok] = tank.impedance(df["density_kg_per_m3"].to_numpy()[ok], df["speed_m_per_s"].to_numpy()[ok])
    df["impedance_eq3_mrayl"] = z / tank.MRAYL
    df["difference_pct"] = 100 * (df["impedance_eq3_mrayl"] / df["impedance_mrayl"] - 1)
    return df


DEFAULT_PAIRS = (("Water", "Soft Tissue"), ("Water", "Fat"), ("Fat", "Muscle"),
                 ("Soft Tissue", "Bone, Cortical"), ("Soft Tissue", "Air"))


def interface_table(pairs=DEFAULT_PAIRS) -> pd.DataFrame:
    """Normal-incidence reflection and transmission at interfaces of Table 1 media.

    Impedances are the printed ones of Table 1 (MRayl); only ratios matter.

    Parameters
    ----------
    pairs : sequence of (str, str), optional
        ``(medium 1, medium 2)``: the wave goes from 1 into 2. Names as in
        :func:`phantomkit.tables.tissue`.

    Returns
    -------
    pandas.DataFrame
        ``from``, ``to``, ``z1_mrayl``, ``z2_mrayl``, ``R_pressure``
        (:func:`phantomkit.tank.reflection_coefficient`), ``R_intensity_pct``
        and ``T_intensity_pct``.
    """
    rows = []
    for a, b in pairs:
        z1 = float(tables.tissue(a)["impedance_mrayl"])
        z2 = float(tables.tissue(b)["impedance_mrayl"])
        rows.append({"from": tables.tissue(a).name, "to": tables.tissue(b).name, "z1_mrayl": z1,
                     "z2_mrayl": z2, "R_pressure": tank.reflection_coefficient(z1, z2),
                     "R_intensity_pct": 100 * tank.reflection_coefficient(z1, z2, kind="intensity"),
                     "T_intensity_pct": 100 * tank.transmission_coefficient(z1, z2, kind="intensity")})
    return pd.DataFrame(rows)


def thesis_examples() -> pd.DataFrame:
    """The worked numbers of eqs. (5) and (6): as printed and as corrected (errata E3, E4, E6 in docs/errata.md).

    Returns
    -------
    pandas.DataFrame
        One row per quantity: ``quantity``, ``printed``, ``corrected``, ``why``.
    """
    lam = tank.wavelength(1484.0, 8e6)
    lam25 = tank.wavelength(water.sound_speed(25.0), 8e6)
    printed_n = (70e-3) ** 2 / lam             # the printed arithmetic, (70 mm)^2 / 0.1855 mm
    rows = [
        ("eq. (5) frequency", "8 x 10^-6 1/s", "8e6 Hz (8 MHz)", "8e-6 Hz would give 1.9e8 km; the printed result needs 8e6"),
        ("eq. (5) wavelength at 1484 m/s", "0.1855 mm", f"{lam * 1e3:.4f} mm", "right for 8 MHz"),
        ("water speed 'at 25 C'", "1484 m/s", f"{water.sound_speed(25.0):.2f} m/s",
         "Marczak (1997); 1484 m/s is water at about 20.5 C"),
        ("eq. (5) wavelength, water at 25 C", "-", f"{lam25 * 1e3:.4f} mm", "with the 25 C speed"),
        ("eq. (6) (70 mm)^2 / 0.1855 mm", "26.4 mm", f"{printed_n:.1f} m", "the printed arithmetic gives metres, not mm"),
        ("eq. (6) aperture for N = 26.4 mm", "-", f"{tank.near_field_aperture(26.4e-3, 8e6, 1484.0) * 1e3:.2f} mm",
         "D = sqrt(4 lambda N)"),
        ("eq. (6) N for D = 14 mm (a 7 mm radius)", "-",
         f"{tank.near_field_distance(14e-3, 8e6, 1484.0) * 1e3:.0f} mm", "probably what was meant: 26.4 cm"),
    ]
    return pd.DataFrame(rows, columns=["quantity", "printed", "corrected", "why"])


# ---------------------------------------------------------------- water, eq. (5)

def render_water(temp_c: float = 25.0, frequency_mhz: float = 5.0) -> Figure:
    """Speed of sound in water vs temperature, and the wavelength it gives (eq. 5).

    Parameters
    ----------
    temp_c : float, optional
        Tank water temperature in C (0-100).
    frequency_mhz : float, optional
        Transducer frequency in MHz (> 0).

    Returns
    -------
    Figure
        Left: ``c(T)`` (Marczak 1997) from 0 to 60 C, the chosen temperature
        marked, Table 1's round 1480 m/s and the thesis's "1484 m/s at 25 C"
        shown. Right: wavelength ``c/f`` against frequency at that temperature.
    """
    f = _positive(frequency_mhz, "frequency_mhz", "MHz")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        c = water.sound_speed(temp_c)
        t = np.linspace(0, 60, 121)
        ct = water.sound_speed(t)
    lam_mm = tank.wavelength(c, f * 1e6) * 1e3
    fig = _figure(10, 3.6)
    a1, a2 = fig.subplots(1, 2)
    a1.plot(t, ct, "C0", label="pure water (Marczak 1997)")
    a1.axhline(1480, color="0.5", ls=":", label="Table 1: 1480 m/s")
    a1.plot([25], [1484], "kx", label="thesis: '1484 m/s at 25 °C'")
    a1.plot([temp_c], [c], "o", color="C3", label=f"{temp_c:.1f} °C: {c:.1f} m/s")
    a1.set(xlabel="water temperature (°C)", ylabel="speed of sound (m/s)",
           title="Speed of sound in water vs temperature")
    a1.legend(fontsize=8, loc="lower right")
    fm = np.linspace(1, 15, 141)
    a2.plot(fm, tank.wavelength(c, fm * 1e6) * 1e3, "C0")
    a2.plot([f], [lam_mm], "o", color="C3")
    a2.set(xlabel="frequency (MHz)", ylabel="wavelength (mm)",
           title=f"Eq. (5): λ = c/f = {lam_mm:.4f} mm at {f:g} MHz, {temp_c:.1f} °C")
    return fig


def make_water_explorer(temp_c: float = 25.0, frequency_mhz: float = 5.0) -> Explorer:
    """Temperature and frequency sliders bound to :func:`render_water`."""
    import ipywidgets as w

    return Explorer(render=render_water, controls={
        "temp_c": w.FloatSlider(value=temp_c, min=0, max=60, step=0.5, description="T (°C)",
                                continuous_update=False),
        "frequency_mhz": w.FloatSlider(value=frequency_mhz, min=1, max=15, step=0.5,
                                       description="f (MHz)", continuous_update=False)})


# ---------------------------------------------------------------- near field, eq. (6)

def on_axis_pressure(z_m, diameter_m: float, frequency_hz: float, speed: float):
    """On-axis pressure amplitude of a baffled circular piston, relative to ``rho c u0``.

    ``|p(z)| / (rho c u0) = |2 sin( (pi / lambda) (sqrt(z^2 + a^2) - z) )|`` with
    ``a = D/2`` (Kinsler, Frey, Coppens & Sanders, *Fundamentals of Acoustics*, 4th ed., section 7.4;
    continuous wave, lossless medium). Its last maximum is at
    ``z = a^2/lambda - lambda/4``, which eq. (6) rounds to ``N = D^2 / (4 lambda)``.

    Parameters
    ----------
    z_m : array_like
        Distances from the transducer face in m (>= 0).
    diameter_m, frequency_hz, speed : float
        Aperture diameter (m), frequency (Hz), speed of sound (m/s), all > 0.

    Returns
    -------
    numpy.ndarray
        Relative pressure amplitude, between 0 and 2.
    """
    a = _positive(diameter_m, "diameter_m", "m") / 2
    lam = tank.wavelength(_positive(speed, "speed", "m/s"), _positive(frequency_hz, "frequency_hz", "Hz"))
    z = np.asarray(z_m, dtype=float)
    return np.abs(2 * np.sin(np.pi / lam * (np.sqrt(z ** 2 + a ** 2) - z)))


def render_near_field(diameter_mm: float = 10.0, frequency_mhz: float = 5.0, temp_c: float = 25.0) -> Figure:
    """On-axis pressure of a circular transducer in the tank, with eq. (6)'s ``N`` marked.

    Parameters
    ----------
    diameter_mm : float, optional
        Aperture diameter ``D`` in mm (> 0).
    frequency_mhz : float, optional
        Frequency in MHz (> 0).
    temp_c : float, optional
        Tank water temperature in C (for the speed of sound).

    Returns
    -------
    Figure
        Pressure amplitude from the face to 2.5 N; the near field (closer than
        ``N``, where it oscillates) is shaded; a sample belongs beyond ``N``.
    """
    d = _positive(diameter_mm, "diameter_mm", "mm") * 1e-3
    f = _positive(frequency_mhz, "frequency_mhz", "MHz") * 1e6
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        c = water.sound_speed(temp_c)
    n = tank.near_field_distance(d, f, c)
    z = np.linspace(0, 2.5 * n, 2000)
    p = on_axis_pressure(z, d, f, c)
    fig = _figure(9, 3.4)
    ax = fig.subplots()
    ax.plot(z * 1e3, p, "C0", lw=1)
    ax.axvspan(0, n * 1e3, color="C1", alpha=0.12, label="near field (Fresnel zone)")
    ax.axvline(n * 1e3, color="C3", ls="--", label=f"N = D²/(4λ) = {n * 1e3:.1f} mm")
    ax.set(xlabel="distance from the transducer face (mm)", ylabel="|p| / (ρ c u₀)", ylim=(0, 2.15),
           title=f"Eq. (6): D = {diameter_mm:g} mm, f = {frequency_mhz:g} MHz, c = {c:.1f} m/s "
                 f"(λ = {c / f * 1e3:.3f} mm)")
    ax.legend(fontsize=8, loc="lower right")
    return fig


def make_near_field_explorer(diameter_mm: float = 10.0, frequency_mhz: float = 5.0,
                             temp_c: float = 25.0) -> Explorer:
    """Aperture, frequency and temperature sliders bound to :func:`render_near_field`."""
    import ipywidgets as w

    return Explorer(render=render_near_field, controls={
        "diameter_mm": w.FloatSlider(value=diameter_mm, min=2, max=25, step=0.5, description="D (mm)",
                                     continuous_update=False),
        "frequency_mhz": w.FloatSlider(value=frequency_mhz, min=1, max=15, step=0.5, description="f (MHz)",
                                       continuous_update=False),
        "temp_c": w.FloatSlider(value=temp_c, min=10, max=40, step=1, description="T (°C)",
                                continuous_update=False)})


# ---------------------------------------------------------------- attenuation, eq. (2)

AMPLITUDE_OR_POWER = ("amplitude", "power")
FORMULAS = ("20/d", "10/d")


def attenuation_demo(alpha_db_per_cm_mhz: float = 0.54, thickness_cm: float = 2.0,
                     spectrum: str = "amplitude", formula: str = "20/d",
                     frequency_mhz=np.linspace(1.0, 10.0, 19)) -> dict:
    """What eq. (2) returns when a spectrum of one kind meets a formula of the other.

    A sample attenuating ``alpha0 * f`` dB/cm is measured over ``thickness_cm``;
    the spectral ratio sample/water is ``10**(-alpha d / 20)`` for amplitude
    spectra (``|FFT|``) and its square for power spectra (``|FFT|^2``). The
    chosen ``formula`` (``"20/d"``, for amplitudes, or ``"10/d"``, the
    thesis's printed form, for powers) turns the ratio back into dB/cm.

    Parameters
    ----------
    alpha_db_per_cm_mhz : float, optional
        True attenuation slope of the sample, dB/(cm MHz) (>= 0).
    thickness_cm : float, optional
        Sample thickness in cm (> 0).
    spectrum : {"amplitude", "power"}, optional
        What the FFT analysis produced.
    formula : {"20/d", "10/d"}, optional
        Which form of eq. (2) is applied.
    frequency_mhz : array_like, optional
        Frequencies in MHz.

    Returns
    -------
    dict
        ``frequency_mhz``, ``ratio``, ``alpha_true_db_per_cm``,
        ``alpha_db_per_cm`` (with the chosen formula), ``slope_db_per_cm_mhz``
        (least squares through the origin), ``factor`` (measured/true slope:
        1, 2 or 0.5) and ``verdict`` (text).
    """
    if spectrum not in AMPLITUDE_OR_POWER:
        raise ValueError(f"spectrum must be one of {AMPLITUDE_OR_POWER}, got {spectrum!r}")
    if formula not in FORMULAS:
        raise ValueError(f"formula must be one of {FORMULAS}, got {formula!r}")
    a0 = float(alpha_db_per_cm_mhz)
    if not math.isfinite(a0) or a0 < 0:
        raise ValueError(f"alpha_db_per_cm_mhz must be >= 0 and finite, got {alpha_db_per_cm_mhz!r}")
    d = _positive(thickness_cm, "thickness_cm", "cm")
    f = np.asarray(frequency_mhz, dtype=float)
    true = a0 * f
    ratio = 10 ** (-true * d / 20)
    if spectrum == "power":
        ratio = ratio ** 2
    k = 20.0 if formula == "20/d" else 10.0
    meas = -(k / d) * np.log10(ratio)
    slope = tank.attenuation_slope(f * 1e6, meas).slope_db_per_cm_mhz
    factor = slope / a0 if a0 > 0 else 1.0
    matched = (spectrum, formula) in (("amplitude", "20/d"), ("power", "10/d"))
    if matched:
        verdict = "right: the formula matches the spectrum"
    elif spectrum == "amplitude":
        verdict = "wrong, x0.5: 10/d is the power form, amplitude spectra need 20/d"
    else:
        verdict = "wrong, x2: power spectra need 10/d"
    return {"frequency_mhz": f, "ratio": ratio, "alpha_true_db_per_cm": true, "alpha_db_per_cm": meas,
            "slope_db_per_cm_mhz": slope, "factor": factor, "verdict": verdict}


def render_attenuation(alpha_db_per_cm_mhz: float = 0.54, thickness_cm: float = 2.0,
                       spectrum: str = "amplitude", formula: str = "20/d") -> Figure:
    """Plot :func:`attenuation_demo`: the spectral ratio, and eq. (2)'s result against the truth."""
    r = attenuation_demo(alpha_db_per_cm_mhz, thickness_cm, spectrum, formula)
    fig = _figure(10, 3.6)
    a1, a2 = fig.subplots(1, 2)
    f = r["frequency_mhz"]
    a1.semilogy(f, r["ratio"], "o-", ms=3)
    a1.set(xlabel="frequency (MHz)", ylabel=f"{spectrum} ratio  sample / water",
           title=f"{spectrum.capitalize()} spectra, d = {thickness_cm:g} cm")
    a2.plot(f, r["alpha_true_db_per_cm"], "k-", label=f"true: {alpha_db_per_cm_mhz:g} dB/(cm MHz)")
    a2.plot(f, r["alpha_db_per_cm"], "o", ms=4, color="C0" if r["factor"] == 1 else "C3",
            label=f"eq. (2) with {formula}: {r['slope_db_per_cm_mhz']:.3g} dB/(cm MHz)")
    a2.set(xlabel="frequency (MHz)", ylabel="attenuation (dB/cm)",
           title=r["verdict"])
    a2.legend(fontsize=8, loc="upper left")
    return fig


def make_attenuation_explorer(alpha_db_per_cm_mhz: float = 0.54, thickness_cm: float = 2.0) -> Explorer:
    """Attenuation, thickness and spectrum/formula choices bound to :func:`render_attenuation`."""
    import ipywidgets as w

    return Explorer(render=render_attenuation, controls={
        "alpha_db_per_cm_mhz": w.FloatSlider(value=alpha_db_per_cm_mhz, min=0.05, max=2.0, step=0.01,
                                             description="α₀ dB/(cm MHz)", continuous_update=False,
                                             style={"description_width": "initial"}),
        "thickness_cm": w.FloatSlider(value=thickness_cm, min=0.5, max=5.0, step=0.5, description="d (cm)",
                                      continuous_update=False),
        "spectrum": w.ToggleButtons(options=list(AMPLITUDE_OR_POWER), value="amplitude", description="spectrum"),
        "formula": w.ToggleButtons(options=list(FORMULAS), value="20/d", description="eq. (2)")})


# ---------------------------------------------------------------- synthetic tank, eqs. (1)-(2)

@dataclass(frozen=True)
class TankRecording:
    """A synthetic water-tank measurement with known truth.

    Attributes
    ----------
    fs : float
        Sampling rate, Hz.
    water, sample : numpy.ndarray
        Recordings without and with the sample (same trigger and length).
    thickness_cm : float
        Sample thickness ``d`` in cm.
    setup : str
        ``"through"`` or ``"pulse-echo"`` (acoustic path ``d`` or ``2 d``).
    temp_c, water_speed : float
        Tank water temperature (C) and its speed of sound (m/s).
    speed_m_per_s, alpha_db_per_cm_mhz : float
        The sample's true speed and attenuation slope.
    delay_s : float
        True ``t_sample - t_water`` (s).
    """

    fs: float
    water: np.ndarray
    sample: np.ndarray
    thickness_cm: float
    setup: str
    temp_c: float
    water_speed: float
    speed_m_per_s: float
    alpha_db_per_cm_mhz: float
    delay_s: float

    @property
    def time_us(self) -> np.ndarray:
        """Sample times in microseconds."""
        return np.arange(len(self.water)) / self.fs * 1e6

    @property
    def path_cm(self) -> float:
        """Acoustic path inside the sample, cm (``d`` or ``2 d``)."""
        return self.thickness_cm * (2 if self.setup == "pulse-echo" else 1)


def simulate_tank(speed_m_per_s: float = 1540.0, alpha_db_per_cm_mhz: float = 0.54,
                  thickness_cm: float = 1.0, temp_c: float = 25.0, setup: str = "through",
                  f0_hz: float = F0_HZ, fs: float = FS_HZ, noise: float = 0.005, rng=0) -> TankRecording:
    """Make water and sample recordings with :mod:`phantomkit.signals`.

    The water recording is a 3-cycle Gaussian tone burst at ``f0_hz``
    (:func:`phantomkit.signals.tone_burst`, 20 us long, centred at 8 us);
    the sample recording is that pulse delayed by
    :func:`phantomkit.tank.expected_delay` and attenuated by
    ``alpha0 * f`` over the acoustic path (:func:`phantomkit.signals.through_sample`).
    Both get white noise of standard deviation ``noise`` (seeded by ``rng``).

    Parameters
    ----------
    speed_m_per_s : float, optional
        True speed of sound of the sample, m/s.
    alpha_db_per_cm_mhz : float, optional
        True attenuation slope, dB/(cm MHz) (>= 0).
    thickness_cm : float, optional
        Sample thickness in cm (> 0).
    temp_c : float, optional
        Tank water temperature, C.
    setup : {"through", "pulse-echo"}, optional
        Configuration #1 (Fig. 1 of the source) or #2 (Fig. 2).
    f0_hz, fs : float, optional
        Pulse centre frequency and sampling rate, Hz.
    noise : float, optional
        Noise standard deviation relative to the pulse peak (>= 0).
    rng : int or numpy.random.Generator, optional
        Seed.

    Returns
    -------
    TankRecording
    """
    if setup not in ("through", "pulse-echo"):
        raise ValueError(f"setup must be 'through' or 'pulse-echo', got {setup!r}")
    d_cm = _positive(thickness_cm, "thickness_cm", "cm")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        cw = water.sound_speed(temp_c)
    gen = np.random.default_rng(rng)
    pulse = signals.tone_burst(fs, f0_hz, cycles=3, duration_s=20e-6, t0_s=8e-6)
    delay = tank.expected_delay(_positive(speed_m_per_s, "speed_m_per_s", "m/s"), d_cm / 100, cw, setup)
    path = d_cm * (2 if setup == "pulse-echo" else 1)
    sample = signals.through_sample(pulse, fs, delay, alpha_db_per_cm_mhz, path)
    if noise:
        pulse = pulse + gen.normal(0, noise, pulse.size)
        sample = sample + gen.normal(0, noise, sample.size)
    return TankRecording(fs=fs, water=pulse, sample=sample, thickness_cm=d_cm, setup=setup, temp_c=temp_c,
                         water_speed=cw, speed_m_per_s=float(speed_m_per_s),
                         alpha_db_per_cm_mhz=float(alpha_db_per_cm_mhz), delay_s=float(delay))


def analyse_tank(rec: TankRecording) -> dict:
    """Measure speed (eq. 1) and attenuation (eq. 2, amplitude form) from a recording.

    Returns
    -------
    dict
        ``speed`` (:class:`phantomkit.signals.SpeedMeasurement`),
        ``attenuation`` (:class:`phantomkit.signals.AttenuationMeasurement`)
        and a one-row ``summary`` DataFrame: true and measured delay (us),
        speed (m/s) and attenuation slope (dB/(cm MHz)).
    """
    sp = signals.measure_speed(rec.water, rec.sample, rec.fs, rec.thickness_cm / 100, rec.water_speed,
                               setup=rec.setup)
    at = signals.measure_attenuation(rec.water, rec.sample, rec.fs, rec.path_cm)
    summary = pd.DataFrame({
        "quantity": ["delay (us)", "speed of sound (m/s)", "attenuation (dB/(cm MHz))"],
        "true": [rec.delay_s * 1e6, rec.speed_m_per_s, rec.alpha_db_per_cm_mhz],
        "measured": [sp.delay_s * 1e6, sp.speed_m_per_s, at.slope_db_per_cm_mhz]})
    return {"speed": sp, "attenuation": at, "summary": summary}


def plot_tank_recording(rec: TankRecording) -> Figure:
    """Three panels: the two pulses, their amplitude spectra, and eq. (2) with its fit."""
    res = analyse_tank(rec)
    sp, at = res["speed"], res["attenuation"]
    fig = _figure(12, 3.5)
    a1, a2, a3 = fig.subplots(1, 3)
    t = rec.time_us
    a1.plot(t, rec.water, label="water only")
    a1.plot(t, rec.sample, label="with sample")
    centre = 8.0 + rec.delay_s * 1e6 / 2
    a1.set(xlim=(centre - 1.5, centre + 1.5), xlabel="time (µs)", ylabel="amplitude",
           title=f"Δt = {sp.delay_s * 1e6:.4f} µs → c = {sp.speed_m_per_s:.1f} m/s (eq. 1)")
    a1.legend(fontsize=8)
    f, aw = signals.amplitude_spectrum(rec.water, rec.fs)
    _, asm = signals.amplitude_spectrum(rec.sample, rec.fs)
    a2.plot(f / 1e6, aw, label="|A₀(f)| water")
    a2.plot(f / 1e6, asm, label="|A(f)| sample")
    a2.axvspan(at.band_hz[0] / 1e6, at.band_hz[1] / 1e6, color="0.9", label="analysis band")
    a2.set(xlim=(0, 12), xlabel="frequency (MHz)", ylabel="|FFT|", title="Amplitude spectra")
    a2.legend(fontsize=8)
    fm = at.frequency_hz / 1e6
    a3.plot(fm, at.attenuation_db_per_cm, ".", label="-(20/d) log₁₀(|A|/|A₀|)")
    a3.plot(fm, at.fit.predict(at.frequency_hz), "C3-", label=f"fit: {at.slope_db_per_cm_mhz:.3f} dB/(cm MHz)")
    a3.plot(fm, rec.alpha_db_per_cm_mhz * fm, "k:", label=f"true: {rec.alpha_db_per_cm_mhz:g}")
    a3.set(xlabel="frequency (MHz)", ylabel="attenuation (dB/cm)", title="Eq. (2), amplitude form")
    a3.legend(fontsize=8)
    return fig


def render_tank(speed_m_per_s: float = 1540.0, alpha_db_per_cm_mhz: float = 0.54, thickness_cm: float = 1.0,
                noise: float = 0.005, setup: str = "through") -> Figure:
    """Widget callback: :func:`simulate_tank` then :func:`plot_tank_recording` (seed 0, 25 C)."""
    return plot_tank_recording(simulate_tank(speed_m_per_s, alpha_db_per_cm_mhz, thickness_cm,
                                             setup=setup, noise=noise, rng=0))


def make_tank_explorer() -> Explorer:
    """Sample speed, attenuation, thickness, noise and set-up controls bound to :func:`render_tank`."""
    import ipywidgets as w

    return Explorer(render=render_tank, controls={
        "speed_m_per_s": w.FloatSlider(value=1540, min=1450, max=1650, step=5, description="c (m/s)",
                                       continuous_update=False),
        "alpha_db_per_cm_mhz": w.FloatSlider(value=0.54, min=0.0, max=1.5, step=0.02,
                                             description="α₀", continuous_update=False),
        "thickness_cm": w.FloatSlider(value=1.0, min=0.5, max=4.0, step=0.5, description="d (cm)",
                                      continuous_update=False),
        "noise": w.FloatLogSlider(value=0.005, base=10, min=-4, max=-0.5, description="noise",
                                  continuous_update=False),
        "setup": w.ToggleButtons(options=["through", "pulse-echo"], value="through", description="set-up")})


# ---------------------------------------------------------------- backscatter, eq. (4)

@dataclass(frozen=True)
class BackscatterRecording:
    """Synthetic reference-reflector echo and sample echo of equal length.

    Attributes
    ----------
    fs : float
        Sampling rate, Hz.
    reference, sample : numpy.ndarray
        Echo of the plane reflector (no sample) and echo signal from the sample.
    density_per_us, amplitude : float
        Scatterer density (per us of record) and amplitude (std, relative to
        the reflector echo) used to make ``sample``.
    """

    fs: float
    reference: np.ndarray
    sample: np.ndarray
    density_per_us: float
    amplitude: float


def simulate_backscatter(density_per_us: float = 10.0, amplitude: float = 0.1, f0_hz: float = F0_HZ,
                         fs: float = FS_HZ, duration_s: float = 20e-6, rng=0) -> BackscatterRecording:
    """Reflector echo (one tone burst) and sample echo (:func:`phantomkit.signals.scatterer_echo`)."""
    pulse = signals.tone_burst(fs, f0_hz, cycles=3)
    ref = signals.tone_burst(fs, f0_hz, cycles=3, duration_s=duration_s, t0_s=duration_s / 2)
    echo = signals.scatterer_echo(pulse, fs, duration_s, density_per_us=density_per_us, amplitude=amplitude,
                                  rng=rng)
    return BackscatterRecording(fs=fs, reference=ref, sample=echo, density_per_us=float(density_per_us),
                                amplitude=float(amplitude))


def plot_backscatter(rec: BackscatterRecording) -> Figure:
    """Echoes, their Welch powers (Hamming window) and ``mu(f)`` of eq. (4)."""
    b = signals.measure_backscatter(rec.reference, rec.sample, rec.fs)
    f0, p0 = signals.welch_power(rec.reference, rec.fs)
    f1, p1 = signals.welch_power(rec.sample, rec.fs)
    fig = _figure(12, 3.5)
    a1, a2, a3 = fig.subplots(1, 3)
    t = np.arange(len(rec.reference)) / rec.fs * 1e6
    a1.plot(t, rec.reference, label="plane reflector (I₀)")
    a1.plot(t, rec.sample, label="sample scatterers (I)", alpha=0.8)
    a1.set(xlabel="time (µs)", ylabel="echo amplitude", title="Echoes")
    a1.legend(fontsize=8)
    a2.semilogy(f0 / 1e6, p0, label="I₀(f) reflector")
    a2.semilogy(f1 / 1e6, p1, label="I(f) sample")
    a2.axvspan(b.band_hz[0] / 1e6, b.band_hz[1] / 1e6, color="0.9")
    a2.set(xlim=(0, 12), xlabel="frequency (MHz)", ylabel="Welch PSD", title="Welch power (Hamming)")
    a2.legend(fontsize=8)
    a3.plot(b.frequency_hz / 1e6, b.mu_db, ".-")
    a3.axhline(b.mean_db, color="C3", ls="--", label=f"mean {b.mean_db:.1f} dB")
    a3.set(xlabel="frequency (MHz)", ylabel="μ(f) (dB)", title="Eq. (4): μ = -10 log₁₀(I/I₀)")
    a3.legend(fontsize=8)
    return fig


def plot_interfaces(pairs=DEFAULT_PAIRS) -> Figure:
    """Bar chart of the intensity reflected at the interfaces of :func:`interface_table` (log scale)."""
    df = interface_table(pairs)
    fig = _figure(9, 3.2)
    ax = fig.subplots()
    labels = [f"{a} → {b}" for a, b in zip(df["from"], df["to"])]
    ax.barh(labels, df["R_intensity_pct"], color="C0")
    for y, v in enumerate(df["R_intensity_pct"]):
        ax.text(v * 1.1, y, f"{v:.3g} %", va="center", fontsize=8)
    ax.set_xscale("log")
    ax.set(xlabel="intensity reflected (%)", xlim=(0.01, 400),
           title="Reflection at normal incidence, impedances of Table 1")
    ax.invert_yaxis()
    return fig


# ---------------------------------------------------------------- exercises
# Reference answers are computed by hand formulas with the published numbers
# written out here, not by phantomkit.

EX1 = {"water_amplitude": 0.80, "sample_amplitude": 0.21, "thickness_cm": 2.5, "frequency_mhz": 5.0}
EX2 = {"diameter_mm": 13.0, "frequency_mhz": 3.5, "temp_c": 20.0, "water_speed": 1482.38}
EX3 = {"agar_density": 1020.0, "agar_speed": 1540.0, "temp_c": 25.0,
       "water_density": 997.047, "water_speed": 1496.73}


def check_01_1(answer) -> Check:
    """Exercise 1: attenuation in dB/cm at 5 MHz from two amplitude-spectrum values.

    Water-only amplitude 0.80, with a 2.5 cm sample 0.21 (``|FFT|`` at
    5 MHz). Expected ``-(20/2.5) log10(0.21/0.80) = 4.647 dB/cm``.
    """
    e = EX1
    ratio, d = e["sample_amplitude"] / e["water_amplitude"], e["thickness_cm"]
    expected = -(20 / d) * math.log10(ratio)
    if not_answered(answer):
        return Check(False, "no answer yet: set answer_1 to the attenuation at 5 MHz in dB/cm.")
    a = as_number(answer)
    if a is None:
        return check_number(answer, expected, what="the attenuation", unit="dB/cm")
    wrong = [
        (-(10 / d) * math.log10(ratio), "you used 10/d: that is the power form of eq. (2) as the thesis "
         "prints it; |FFT| values are amplitudes, so use 20/d (or square the ratio first). errata E1."),
        (-20 * math.log10(ratio), "that is the loss in dB over the whole sample: divide by the thickness "
         "(2.5 cm) to get dB/cm."),
        (-10 * math.log10(ratio), "that is 10 log10 of the amplitude ratio, not divided by d: use 20/d."),
        (expected / e["frequency_mhz"], "that is dB/(cm MHz) (you divided by 5 MHz); the question asks "
         "for dB/cm at 5 MHz."),
        (-(20 / d) * math.log(ratio), "you used the natural logarithm; eq. (2) uses log10."),
        (-expected, "wrong sign: a loss gives a positive attenuation (the ratio is below 1, its log "
         "negative, and eq. (2) has a minus sign)."),
        (-(20 / d) * math.log10(ratio ** 2), "you squared the ratio (power) and still used 20/d: with a "
         "power ratio use 10/d."),
    ]
    if near(a, expected):
        return Check(True, f"{a:.3f} dB/cm = -(20/d) log10(A/A0) with A/A0 = {ratio:.4f}, d = {d} cm "
                           f"(that is {expected / e['frequency_mhz']:.3f} dB/(cm MHz) if linear in f).")
    why = first_mistake(a, wrong)
    if why:
        return Check(False, f"{a:.4g} dB/cm: " + why)
    return check_number(a, expected, what="the attenuation", unit="dB/cm",
                        hint="Use alpha = -(20/d) log10(A/A0) with the amplitude ratio A/A0 = 0.21/0.80.")


def check_01_2(answer) -> Check:
    """Exercise 2: near-field length in mm of a 13 mm, 3.5 MHz transducer in water at 20 C.

    ``N = D^2 f / (4 c)`` with ``c = 1482.38 m/s`` (Marczak 1997 at 20 C):
    99.76 mm.
    """
    e = EX2
    d, f, c = e["diameter_mm"] * 1e-3, e["frequency_mhz"] * 1e6, e["water_speed"]
    lam = c / f
    expected = d ** 2 / (4 * lam) * 1e3
    if not_answered(answer):
        return Check(False, "no answer yet: set answer_2 to the near-field length N in mm.")
    a = as_number(answer)
    if a is None:
        return check_number(answer, expected, what="the near-field length", unit="mm")
    if near(a, expected):
        return Check(True, f"N = D²/(4λ) = ({e['diameter_mm']} mm)² / (4 × {lam * 1e3:.4f} mm) = {a:.1f} mm: "
                           "put the sample at least this far from the transducer.")
    wrong = [
        (expected * 4, "that is D²/λ: eq. (6)'s (a/2)²/λ needs a = the diameter, so (D/2)²/λ = D²/(4λ). "
         "errata E4."),
        (expected / 4, "that is (D/2)²/(4λ): you halved the diameter and also divided by 4. "
         "N = (D/2)²/λ = D²/(4λ)."),
        (expected / 1e3, "that is in metres: the question asks for mm."),
        (expected / 10, "that is in cm: the question asks for mm."),
        (d ** 2 * f / (4 * 1540.0) * 1e3, "you used 1540 m/s, a tissue speed: the near field is in the "
         "tank water, 1482.4 m/s at 20 °C."),
    ]
    why = first_mistake(a, wrong)
    if why:
        return Check(False, f"{a:.4g}: " + why)
    return check_number(a, expected, what="N", unit="mm",
                        hint="λ = c/f with c = 1482.4 m/s (water, 20 °C); N = D²/(4λ).")


def check_01_3(answer) -> Check:
    """Exercise 3: fraction of the intensity reflected going from water (25 C) into agar.

    ``Z_w = 997.047 * 1496.73``, ``Z_agar = 1020 * 1540``,
    ``R = (Z2 - Z1)/(Z2 + Z1)``, answer ``R**2`` = 6.56e-4 (0.066 %).
    """
    e = EX3
    z1 = e["water_density"] * e["water_speed"]
    z2 = e["agar_density"] * e["agar_speed"]
    r = (z2 - z1) / (z2 + z1)
    expected = r ** 2
    if not_answered(answer):
        return Check(False, "no answer yet: set answer_3 to the reflected intensity fraction "
                            "(a number between 0 and 1, e.g. 0.01 for 1 %).")
    a = as_number(answer)
    if a is None:
        return check_number(answer, expected, what="the intensity reflection coefficient")
    if near(a, expected, 0.02):
        return Check(True, f"R_I = R² = ({r:.4f})² = {a:.3g}: only {100 * a:.3f} % of the intensity is "
                           "reflected, so agar couples well to water (R > 0: no phase inversion).")
    z1_t1 = 1000 * 1480
    r_t1 = (z2 - z1_t1) / (z2 + z1_t1)
    wrong = [
        (r, "that is the pressure (amplitude) coefficient R = (Z2 - Z1)/(Z2 + Z1); the intensity "
            "fraction is R²."),
        (-r, "that is minus the pressure coefficient; the intensity fraction is R², always >= 0."),
        (100 * expected, "that is the percentage; give the fraction (divide by 100)."),
        (1 - expected, "that is the transmitted fraction T_I = 1 - R_I; the question asks for the reflected one."),
        (r_t1 ** 2, "you used Table 1's rounded water (1000 kg/m³ × 1480 m/s): at 25 °C water is "
                    "997.05 kg/m³ × 1496.73 m/s (phantomkit.water)."),
        (100 * r, "that is the pressure coefficient in percent; the intensity fraction is R² (as a fraction)."),
    ]
    why = first_mistake(a, wrong, 0.02)
    if why:
        return Check(False, f"{a:.4g}: " + why)
    if a < 0 or a > 1:
        return Check(False, f"{a:.4g} is not a fraction of the intensity: it must lie between 0 and 1.")
    return check_number(a, expected, rel=0.02, what="R_I",
                        hint="Z = ρc for each medium, R = (Z2 - Z1)/(Z2 + Z1), R_I = R².")
