"""Tests for phantomkit.water against published values (errata E6)."""

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from phantomkit import ValidityWarning, water

# errata E6 (docs/errata.md) reference values (m/s), tolerance 0.05 m/s.
E6_SPEEDS = {20.0: 1482.35, 25.0: 1496.70, 37.0: 1523.66}


@pytest.mark.parametrize("model", water.MODELS)
@pytest.mark.parametrize("temp_c, expected", sorted(E6_SPEEDS.items()))
def test_speed_matches_spec_values(model, temp_c, expected):
    assert water.sound_speed(temp_c, model=model) == pytest.approx(expected, abs=0.05)


def test_marczak_is_not_the_kwave_typo():
    # k-Wave's waterSoundSpeed uses a2 = -5.779136e-2 instead of -5.799136e-2.
    # Hand calculation of its value at 37 C, written out term by term:
    t = 37.0
    typo = (1402.385 + 5.038813 * t - 5.779136e-2 * t**2 + 3.287156e-4 * t**3
            - 1.398845e-6 * t**4 + 2.787860e-9 * t**5)
    c = water.sound_speed(t)
    assert typo - c == pytest.approx(0.02e-2 * t**2, rel=1e-9)  # 0.2738 m/s
    assert abs(c - typo) > 0.25
    assert abs(water.sound_speed(20.0) - 1482.35) < 0.05 < abs(
        (1402.385 + 5.038813 * 20 - 5.779136e-2 * 400 + 3.287156e-4 * 8000
         - 1.398845e-6 * 160000 + 2.787860e-9 * 3.2e6) - 1482.35)


def test_published_checks_from_other_implementations():
    # CRAN sonar documentation examples: Marczak(20) -> 1482.38,
    # Del Grosso & Mader(25) -> 1496.688.
    assert water.sound_speed(20.0, "marczak") == pytest.approx(1482.38, abs=0.005)
    assert water.sound_speed(25.0, "del-grosso") == pytest.approx(1496.688, abs=0.005)
    # At 0 C every fit gives its intercept a0.
    assert water.sound_speed(0.0, "bilaniuk-wong") == pytest.approx(1402.38744, abs=1e-9)


def test_models_agree_with_each_other():
    t = np.linspace(0.0, 60.0, 61)
    c = np.array([water.sound_speed(t, model=m) for m in water.MODELS])
    assert np.ptp(c, axis=0).max() < 0.05


def test_speed_maximum_near_74_c():
    # Pure water's speed peaks near 74 C (about 1555 m/s).
    t = np.linspace(50, 90, 4001)
    c = water.sound_speed(t)
    assert 73.0 < t[np.argmax(c)] < 75.0
    assert c.max() == pytest.approx(1555.1, abs=0.2)


def test_scalar_in_float_out_and_vectorized():
    assert isinstance(water.sound_speed(20), float)
    out = water.sound_speed(np.array([[20.0, 25.0], [37.0, 0.0]]))
    assert out.shape == (2, 2)
    assert out[0, 1] == pytest.approx(water.sound_speed(25.0))


@pytest.mark.parametrize("bad", [-0.1, 100.5, [20.0, -5.0]])
def test_not_liquid_raises(bad):
    with pytest.raises(ValueError, match="not liquid"):
        water.sound_speed(bad)
    with pytest.raises(ValueError, match="not liquid"):
        water.density(bad)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_nan_raises(bad):
    with pytest.raises(ValueError, match="temp_c"):
        water.sound_speed(bad)


def test_type_errors():
    with pytest.raises(TypeError):
        water.sound_speed("20")
    with pytest.raises(TypeError):
        water.sound_speed(None)


def test_outside_fitted_range_warns():
    with pytest.warns(ValidityWarning, match="marczak"):
        c = water.sound_speed(97.0)
    assert 1540 < c < 1550
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        water.sound_speed(97.0, model="bilaniuk-wong")  # fitted to 100 C
        water.sound_speed([0.0, 95.0])


def test_unknown_model_suggests():
    with pytest.raises(ValueError, match="marczak"):
        water.sound_speed(20, model="marzak")
    with pytest.raises(ValueError, match="bilaniuk-wong"):
        water.sound_speed(20, model="bilaniuk")
    # case/underscore-insensitive
    assert water.sound_speed(20, model="Del_Grosso") == water.sound_speed(20, model="del-grosso")


def test_models_tuple():
    assert water.MODELS == ("marczak", "bilaniuk-wong", "del-grosso")


# ------------------------------------------------------------------ density
def test_density_published_values():
    # Tanaka et al. (2001) / CIPM table: 998.2067 at 20 C, 997.0470 at 25 C.
    assert water.density(20.0) == pytest.approx(998.21, abs=0.005)
    assert water.density(25.0) == pytest.approx(997.05, abs=0.005)
    # Kell (1975) tabulated 997.045 at 25 C and 958.364 at 100 C.
    assert water.density(25.0, model="kell") == pytest.approx(997.045, abs=0.002)
    with pytest.warns(ValidityWarning):
        assert water.density(100.0, model="tanaka") > 950
    assert water.density(100.0, model="kell") == pytest.approx(958.36, abs=0.01)


def test_density_maximum_at_4c():
    t = np.linspace(0.0, 10.0, 10001)
    rho = water.density(t)
    t_max = t[np.argmax(rho)]
    assert t_max == pytest.approx(3.98, abs=0.01)
    assert rho.max() == pytest.approx(999.97, abs=0.01)
    assert water.density(4.0) == pytest.approx(999.97, abs=0.01)
    assert water.density(4.0) > water.density(0.0) and water.density(4.0) > water.density(8.0)


def test_density_models_agree():
    t = np.linspace(0, 40, 41)
    assert np.abs(water.density(t) - water.density(t, model="kell")).max() < 0.01


# -------------------------------------------------------------- attenuation
def test_attenuation_at_20c():
    # Pinkerton (1949): alpha/f^2 = 25.3e-17 s^2/cm at 20 C (Np). By hand:
    # 25.3e-17 s^2/cm * 1e12 Hz^2/MHz^2 * 8.6859 dB/Np = 2.1975e-3 dB/(cm MHz^2)
    expected = 25.3e-17 * 1e12 * 20 / math.log(10)
    assert water.attenuation_db_per_cm_mhz2(20.0) == pytest.approx(expected, rel=1e-9)
    assert water.attenuation_db_per_cm_mhz2() == pytest.approx(0.0022, abs=0.00005)
    assert water.attenuation_db_per_cm(1e6) == pytest.approx(0.0022, abs=0.00005)


def test_attenuation_is_f_squared_not_f():
    a1 = water.attenuation_db_per_cm(1e6)
    a5 = water.attenuation_db_per_cm(5e6)
    a10 = water.attenuation_db_per_cm(10e6)
    assert a5 / a1 == pytest.approx(25.0)
    assert a10 / a1 == pytest.approx(100.0)
    # The thesis's 0.022 "dB/(cm MHz)" is 10x too high at 1 MHz.
    assert 0.022 / a1 == pytest.approx(10.0, rel=0.02)


def test_attenuation_temperature_dependence():
    # Table values are reproduced at the nodes: 0 C 56.9, 60 C 10.15 (1e-17 s^2/cm).
    k = 1e-5 * 20 / math.log(10)
    assert water.attenuation_db_per_cm_mhz2(0.0) == pytest.approx(56.9 * k, rel=1e-9)
    assert water.attenuation_db_per_cm_mhz2(60.0) == pytest.approx(10.15 * k, rel=1e-9)
    t = np.linspace(0, 60, 121)
    a = water.attenuation_db_per_cm_mhz2(t)
    assert np.all(np.diff(a) < 0)  # falls monotonically with temperature
    with pytest.warns(ValidityWarning):
        a80 = water.attenuation_db_per_cm_mhz2(80.0)
    assert 0 < a80 < water.attenuation_db_per_cm_mhz2(60.0)


def test_attenuation_broadcasts():
    out = water.attenuation_db_per_cm(np.array([1e6, 2e6, 3e6]), temp_c=np.array([[20.0], [30.0]]))
    assert out.shape == (2, 3)
    assert out[1, 0] < out[0, 0]


@pytest.mark.parametrize("bad", [0.0, -1e6])
def test_attenuation_rejects_non_positive_frequency(bad):
    with pytest.raises(ValueError, match="frequency_hz"):
        water.attenuation_db_per_cm(bad)


# ---------------------------------------------------------------- impedance
def test_impedance_is_density_times_speed():
    # By hand at 20 C: 998.2067 kg/m^3 * 1482.3795 m/s = 1.479721e6 Pa s/m.
    assert water.impedance(20.0) == pytest.approx(998.2067 * 1482.3795, rel=1e-6)
    assert water.impedance(20.0) / 1e6 == pytest.approx(1.48, abs=0.005)  # Table 1
    # above 40 C the Kell density is used, without a warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        z = water.impedance(60.0)
    assert z == pytest.approx(water.density(60.0, model="kell") * water.sound_speed(60.0))


@settings(max_examples=50, deadline=None)
@given(st.floats(min_value=0.0, max_value=95.0))
def test_speed_between_1400_and_1556(t):
    c = water.sound_speed(t)
    assert 1402.0 <= c <= 1555.5
