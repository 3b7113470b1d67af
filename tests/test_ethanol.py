"""Tests for phantomkit.ethanol (thesis eq. 7, errata E5)."""

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from phantomkit import ValidityWarning, ethanol, water


def test_eq7_pure_water_at_25c_is_1525():
    # By hand, E = 0, W = 1, T = 25: only the W and T terms survive:
    # 1606.9 + 121.7 - 4.7*25 + 1.1*25 - 245.5 - 0.01*625 - 0.003*625 + 5.6*25
    by_hand = 1606.9 + 121.7 - 117.5 + 27.5 - 245.5 - 6.25 - 1.875 + 140.0
    assert by_hand == pytest.approx(1524.975)
    assert ethanol.thesis_eq7(0.0, 25.0) == pytest.approx(by_hand, abs=1e-9)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # inside the validity range: no warning
        c = ethanol.sound_speed(0.0, 25.0, model="thesis-eq7")
    assert c == pytest.approx(1525.0, abs=0.1)
    # ... which is ~28 m/s above pure water (errata E5)
    assert c - water.sound_speed(25.0) == pytest.approx(28.25, abs=0.05)


def test_eq7_thesis_example_does_not_give_1560():
    # E = 0.072, W = 0.9993, T = 25, term by term (as printed):
    E, W, T = 0.072, 0.9993, 25.0
    terms = [1606.9, -121.7 * E, 121.7 * W, -4.7 * T, 245.5 * E * W, -1.1 * E * T, 1.1 * W * T,
             -245.5 * E**2, -245.5 * W**2, -0.01 * T**2, 521.8 * E * W**2, -521.8 * W * E**2,
             0.003 * E * T**2, 2.9 * E * T, -0.003 * W * T**2, 5.6 * W**2 * T]
    assert sum(terms) == pytest.approx(1570.837, abs=0.001)
    assert ethanol.thesis_eq7(E, T, water_fraction=W) == pytest.approx(sum(terms), abs=1e-9)
    assert ethanol.thesis_eq7(E, T) == pytest.approx(1568.600, abs=0.001)  # W = 1 - E
    assert abs(ethanol.thesis_eq7(E, T) - 1560.0) > 8


@pytest.mark.parametrize("temp_c", [0.0, 10.0, 15.0, 20.0, 25.0, 30.0, 37.0, 50.0])
@pytest.mark.parametrize("water_model", water.MODELS)
def test_corrected_equals_water_at_zero_ethanol(temp_c, water_model):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ValidityWarning)
        c = ethanol.sound_speed(0.0, temp_c, water_model=water_model)
        cw = water.sound_speed(temp_c, model=water_model)
    assert c == pytest.approx(cw, abs=1e-9)


def test_corrected_is_water_plus_excess_of_eq7():
    # second method: difference of two eq7 evaluations
    E, T = 0.1, 22.0
    expected = water.sound_speed(T) + ethanol.thesis_eq7(E, T) - ethanol.thesis_eq7(0.0, T)
    assert ethanol.sound_speed(E, T) == pytest.approx(expected, abs=1e-9)


def test_corrected_at_thesis_mixture():
    # 7.2 % at 25 C: 1496.728 + (1568.600 - 1524.975) = 1540.353 m/s
    assert ethanol.sound_speed(0.072, 25.0) == pytest.approx(1496.728 + 43.625, abs=0.002)


@pytest.mark.parametrize("temp_c", [15.0, 20.0, 25.0, 30.0, 35.0])
def test_monotonic_increase_over_validity_range(temp_c):
    e = np.linspace(*ethanol.VALID_FRACTION, 301)
    c = ethanol.sound_speed(e, temp_c)
    assert np.all(np.diff(c) > 0)


def test_rise_then_fall_with_maximum_near_20_percent():
    for t, lo, hi in [(20.0, 0.20, 0.23), (25.0, 0.19, 0.22), (30.0, 0.18, 0.21)]:
        p = ethanol.peak_fraction(t)
        assert lo < p < hi
        with pytest.warns(ValidityWarning):
            c_peak = ethanol.sound_speed(p, t)
            c_more = ethanol.sound_speed(min(p + 0.1, 1.0), t)
            grid = ethanol.sound_speed(np.linspace(0, 1, 1001), t)
        assert c_peak == pytest.approx(grid.max(), abs=0.01)
        assert c_more < c_peak
    # pure ethanol is far slower than water (measured ~1162 m/s at 20 C)
    with pytest.warns(ValidityWarning):
        c_eth = ethanol.sound_speed(1.0, 20.0)
    assert c_eth == pytest.approx(1162.0, rel=0.03)


def test_validity_warnings():
    with pytest.warns(ValidityWarning, match="ethanol_fraction"):
        ethanol.sound_speed(0.3, 25.0)
    with pytest.warns(ValidityWarning, match="temp_c"):
        ethanol.sound_speed(0.05, 45.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ethanol.sound_speed([0.0, 0.07, 0.15], [15.0, 25.0, 35.0])


@pytest.mark.parametrize("bad", [-0.01, 1.01, [0.1, 2.0]])
def test_fraction_outside_0_1_raises(bad):
    with pytest.raises(ValueError, match="ethanol_fraction"):
        ethanol.sound_speed(bad, 25.0)


def test_bad_temperature_and_model():
    with pytest.raises(ValueError, match="temp_c"):
        ethanol.sound_speed(0.05, -5.0)
    with pytest.raises(ValueError, match="corrected"):
        ethanol.sound_speed(0.05, 25.0, model="corected")
    with pytest.raises(ValueError):
        ethanol.sound_speed(float("nan"), 25.0)


def test_broadcasting():
    out = ethanol.sound_speed(np.array([0.0, 0.05, 0.1]), np.array([[20.0], [25.0]]))
    assert out.shape == (2, 3)
    assert isinstance(ethanol.sound_speed(0.05, 25.0), float)


# ---------------------------------------------------------------- inverse
def test_fraction_for_speed_known_values():
    assert ethanol.fraction_for_speed(1540.0, 25.0) == pytest.approx(0.0712, abs=0.0001)
    assert ethanol.fraction_for_speed(water.sound_speed(25.0), 25.0) == 0.0
    # thesis-eq7 needs only ~5.5 % for 1560 m/s, the corrected model ~12.7 %
    assert ethanol.fraction_for_speed(1560.0, 25.0, model="thesis-eq7") == pytest.approx(0.0546, abs=0.0005)
    assert ethanol.fraction_for_speed(1560.0, 25.0) == pytest.approx(0.1269, abs=0.0005)


def test_fraction_for_speed_unreachable_names_range():
    with pytest.raises(ValueError, match=r"achievable range is \[1496\.73, 15\d\d\.\d\d\]"):
        ethanol.fraction_for_speed(1700.0, 25.0)
    with pytest.raises(ValueError, match="achievable"):
        ethanol.fraction_for_speed(1450.0, 25.0)  # slower than water
    with pytest.raises(ValueError, match="speed"):
        ethanol.fraction_for_speed(-1.0, 25.0)


def test_fraction_for_speed_warns_beyond_validity():
    with pytest.warns(ValidityWarning):
        e = ethanol.fraction_for_speed(1568.0, 25.0)
    assert ethanol.VALID_FRACTION[1] < e < ethanol.peak_fraction(25.0)


def test_fraction_for_speed_vectorized():
    out = ethanol.fraction_for_speed([1520.0, 1540.0], 25.0)
    assert out.shape == (2,)
    assert out[0] < out[1]


@settings(max_examples=60, deadline=None)
@given(
    e=st.floats(min_value=0.0, max_value=0.15),
    t=st.floats(min_value=15.0, max_value=35.0),
    model=st.sampled_from(ethanol.MODELS),
)
def test_round_trip(e, t, model):
    c = ethanol.sound_speed(e, t, model=model)
    assert ethanol.fraction_for_speed(c, t, model=model) == pytest.approx(e, abs=1e-9)


@settings(max_examples=40, deadline=None)
@given(
    c=st.floats(min_value=1510.0, max_value=1545.0),  # above water at 30 C (1509.2)
    t=st.floats(min_value=20.0, max_value=30.0),
)
def test_round_trip_from_speed(c, t):
    e = ethanol.fraction_for_speed(c, t)
    assert ethanol.sound_speed(e, t) == pytest.approx(c, abs=1e-7)


# -------------------------------------------------------------------- mix
def test_mix_thesis_example_by_volume():
    m = ethanol.mix(1.0, 0.072)
    assert m.ethanol_ml == pytest.approx(72.0)
    assert m.water_ml == pytest.approx(928.0)
    assert m.basis == "volume"
    # by hand at 20 C: 72 ml * 0.7893 g/ml, 928 ml * 0.99821 g/ml
    assert m.ethanol_g == pytest.approx(72 * 0.7893, abs=1e-6)
    assert m.water_g == pytest.approx(928 * 0.99821, abs=0.01)
    assert m.ethanol_mass_fraction == pytest.approx(56.8296 / (56.8296 + 926.339), abs=1e-5)
    assert "unmixed" in m.note and "contract" in m.note


def test_mix_mass_basis_by_hand():
    # 10 % ethanol by mass in 1 l of unmixed liquids at 20 C.
    # total mass M from M*(0.1/0.7893 + 0.9/0.99821) = 1000 ml:
    #   0.1/0.7893 = 0.126695, 0.9/0.99821 = 0.901614, sum 1.028309 -> M = 972.470 g
    m = ethanol.mix(1.0, 0.1, basis="mass")
    M = 1000.0 / (0.1 / 0.7893 + 0.9 / 0.99821)
    assert M == pytest.approx(972.470, abs=0.005)
    assert m.ethanol_g == pytest.approx(0.1 * M, abs=0.01)
    assert m.water_g == pytest.approx(0.9 * M, abs=0.01)
    assert m.ethanol_ml + m.water_ml == pytest.approx(1000.0)
    assert m.ethanol_mass_fraction == pytest.approx(0.1)
    assert m.ethanol_volume_fraction == pytest.approx(0.1232, abs=0.0001)


def test_mix_scales_linearly_and_is_frozen():
    a, b = ethanol.mix(1.0, 0.05), ethanol.mix(2.5, 0.05)
    assert b.ethanol_ml == pytest.approx(2.5 * a.ethanol_ml)
    assert b.water_g == pytest.approx(2.5 * a.water_g)
    with pytest.raises(Exception):
        a.ethanol_ml = 1.0  # frozen dataclass


def test_mix_bad_inputs():
    with pytest.raises(ValueError, match="volume_l"):
        ethanol.mix(0.0, 0.1)
    with pytest.raises(ValueError, match="ethanol_fraction"):
        ethanol.mix(1.0, 1.5)
    with pytest.raises(ValueError, match="basis"):
        ethanol.mix(1.0, 0.1, basis="weight")


def test_ethanol_density():
    assert ethanol.ethanol_density(20.0) == pytest.approx(789.3)
    # about -0.85 kg/m^3 per C near room temperature
    slope = (ethanol.ethanol_density(25.0) - ethanol.ethanol_density(15.0)) / 10
    assert -0.95 < slope < -0.75
