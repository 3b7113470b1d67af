"""Issue 11: plausibility warnings in tank, signals and water; impossible input still raises.

Each case is a value that is possible but almost certainly a slip. The
numbers the functions still return are checked against the equations
written out by hand (eqs. 1, 2, 3, 5 of the thesis; the corrected forms of docs/errata.md).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from phantomkit import PlausibilityWarning, ValidityWarning, ethanol, signals, tank, water

CW = 1482.346  # water at 20 C, the reference of docs/errata.md for eq. 1


def test_plausibility_warning_is_a_user_warning_and_exported():
    assert issubclass(PlausibilityWarning, UserWarning) and not issubclass(PlausibilityWarning, ValidityWarning)
    from phantomkit._validate import PlausibilityWarning as P2

    assert P2 is PlausibilityWarning


def test_ratio_above_one_gives_negative_attenuation_with_a_warning():
    with pytest.warns(PlausibilityWarning, match=r"ratio = 1\.2 is above 1.*swapped"):
        a = tank.attenuation(1.2, 2.0, kind="amplitude")
    assert a == pytest.approx(-(20 / 2.0) * math.log10(1.2))  # -0.7918 dB/cm, still returned
    with pytest.warns(PlausibilityWarning, match="ratio"):
        tank.attenuation([0.5, 1.5], 2.0, kind="power")
    with pytest.raises(ValueError, match="ratio"):
        tank.attenuation(0.0, 2.0, kind="amplitude")  # impossible: raises


def test_one_millisecond_delay_gives_a_warning_not_silence():
    # the issue: a 1 ms tank delay (1000 us passed as 1000e-6 s ... or ms for us) gives 9.9 m/s
    with pytest.warns(PlausibilityWarning, match=r"delay_s = 0\.001 s gives 9\.93"):
        c = tank.speed_of_sound(1e-3, 0.01, CW)
    assert c == pytest.approx(CW / (1 + CW * 1e-3 / 0.01))
    with pytest.raises(ValueError, match="too negative"):
        tank.speed_of_sound(-1e-5, 0.01, CW)  # impossible: faster than instantaneous


@pytest.mark.filterwarnings("ignore::phantomkit.PlausibilityWarning")  # a slip may trip a second check too
@pytest.mark.parametrize("call, name", [
    (lambda: tank.speed_of_sound(-0.25256e-6, 0.01, 1.482), "water_speed"),
    (lambda: tank.speed_of_sound(-0.25256e-6, 10.0, CW), "thickness_m"),
    (lambda: tank.expected_delay(1.54, 0.01, CW), "speed"),
    (lambda: tank.attenuation(0.5, 20.0 * 10, kind="amplitude"), "thickness_cm"),
    (lambda: tank.wavelength(1540.0, 5.0), "frequency_hz"),
    (lambda: tank.near_field_distance(10.0, 5e6, 1540.0), "diameter_m"),
    (lambda: tank.near_field_aperture(26.4, 8e6, 1484.0), "near_field_m"),
    (lambda: tank.attenuation_slope([2, 4, 6], [1.0, 2.0, 3.0]), "frequency_hz"),
    (lambda: tank.impedance(1.043, 1561.0), "density"),
    (lambda: tank.reflection_coefficient(1.63, 1.63e6), "z1 and z2"),
    (lambda: tank.backscatter(2.0), "ratio"),
])
def test_each_entry_point_names_the_implausible_input(call, name):
    with pytest.warns(PlausibilityWarning, match=name):
        call()


def test_negative_frequency_raises():
    for bad in (-5e6, 0.0):
        with pytest.raises(ValueError, match="frequency_hz"):
            tank.wavelength(1540.0, bad)
        with pytest.raises(ValueError, match="frequency_hz"):
            tank.near_field_distance(0.01, bad, 1540.0)


def test_errata_checks_stay_quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert tank.speed_of_sound(-0.25256e-6, 0.01, CW) == pytest.approx(1540.0, abs=0.01)
        assert tank.expected_delay(1540.0, 0.01, CW, setup="pulse-echo") == pytest.approx(-0.50511e-6, abs=5e-12)
        assert tank.attenuation(0.5, 2.0, kind="amplitude") == pytest.approx(3.0103, abs=1e-4)
        assert tank.near_field_distance(0.010, 5e6, 1540.0) == pytest.approx(0.081169, abs=1e-6)
        assert tank.impedance(1043, 1561) / 1e6 == pytest.approx(1.628, abs=1e-3)
        assert tank.reflection_coefficient(1.63e6, 400.0, kind="intensity") > 0.99  # tissue to air
        tank.impedance(1.2, 343.0)  # air: a gas's density with a gas's speed is fine


@pytest.mark.filterwarnings("ignore::phantomkit.PlausibilityWarning")  # f0 in MHz as well as fs
def test_signals_warn_on_swapped_recordings_and_fs_in_mhz():
    fs, f0 = 50e6, 5e6
    p = signals.tone_burst(fs, f0, 3, duration_s=20e-6, t0_s=5e-6)
    # hand: 0.5 dB/(cm MHz) over 2 cm at 5 MHz is a 5 dB loss, an amplitude ratio of 10^(-0.25)
    s = signals.through_sample(p, fs, -0.25e-6, 0.5, 2.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = signals.measure_attenuation(p, s, fs, 2.0)
    assert m.slope_db_per_cm_mhz == pytest.approx(0.5, rel=1e-3)
    with pytest.warns(PlausibilityWarning, match="swapped"):
        signals.measure_attenuation(s, p, fs, 2.0)
    with pytest.warns(PlausibilityWarning, match="fs"):
        signals.tone_burst(50.0, 5.0, 3)  # MHz passed as Hz
    with pytest.warns(PlausibilityWarning, match="speed_of_sound"):
        # a 1 mm sample (0.001 m) passed as 1 m with a -0.025 us delay -> a nonsense speed
        signals.measure_speed(p, signals.through_sample(p, fs, 2e-6, 0.0, 1.0), fs, 0.001, CW)


@pytest.mark.filterwarnings("ignore::phantomkit.ValidityWarning")  # 1 C is outside the ethanol model's range
def test_bool_temperature_warns():
    # the issue: water.sound_speed(True) was taken as 1 C without a word
    with pytest.warns(PlausibilityWarning, match=r"temp_c is a bool \(True\)"):
        c = water.sound_speed(True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert c == water.sound_speed(1.0)
    # Marczak at 1 C, written out: 1402.385 + 5.038813 - 0.05799136 + ... = 1407.366 m/s
    assert c == pytest.approx(1402.385 + 5.038813 - 5.799136e-2 + 3.287156e-4 - 1.398845e-6 + 2.787860e-9,
                              abs=1e-6)
    with pytest.warns(PlausibilityWarning, match="bool"):
        water.density(np.array([True, False]))
    with pytest.warns(PlausibilityWarning, match="temp_c"):
        ethanol.sound_speed(0.1, True)
    with warnings.catch_warnings():
        warnings.simplefilter("error", PlausibilityWarning)
        water.sound_speed(25)           # ints and floats are fine
        water.sound_speed(np.float64(25.0))


def _pulse_at(fs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PlausibilityWarning)
        return signals.tone_burst(fs, fs / 10, 3)


@pytest.mark.parametrize("call", [
    lambda p: signals.time_shift(p, np.roll(p, 3), 50.0),
    lambda p: signals.amplitude_spectrum(p, 50.0),
    lambda p: signals.power_spectrum(p, 50.0),
    lambda p: signals.welch_power(p, 50.0),
    lambda p: signals.scatterer_echo(p, 50.0, 2.0, density_per_us=1e-6, rng=0),
    lambda p: signals.through_sample(p, 50.0, 0.0, 0.5, 2.0),
], ids=["time_shift", "amplitude_spectrum", "power_spectrum", "welch_power", "scatterer_echo", "through_sample"])
def test_every_signals_entry_point_flags_fs_given_in_mhz(call):
    # 50 MHz typed as 50: a sampling rate of 50 Hz is possible, but not for an ultrasound recording
    p = _pulse_at(50.0)
    with pytest.warns(PlausibilityWarning, match=r"fs = 50 Hz.*MHz"):
        call(p)


def test_signals_flag_a_thickness_in_mm_and_bool_inputs():
    fs = 50e6
    p = signals.tone_burst(fs, 5e6, 3, duration_s=20e-6, t0_s=5e-6)
    with pytest.warns(PlausibilityWarning, match="thickness_cm"):
        signals.through_sample(p, fs, 0.0, 0.0, 60.0)  # 60 cm of phantom: 60 mm typed as cm
    with pytest.warns(PlausibilityWarning, match="thickness_cm"):
        signals.measure_attenuation(p, p * 0.5, fs, 60.0)
    with pytest.warns(PlausibilityWarning, match="f0_hz"):
        signals.tone_burst(fs, 5.0, 3)  # 5 MHz typed as 5
    with pytest.warns(PlausibilityWarning, match="bool"):
        tank.attenuation(0.5, True, kind="amplitude")
