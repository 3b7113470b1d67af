"""Tests for phantomkit.tank (thesis eqs. 1-6, errata E1-E4 of docs/errata.md).

Reference values are hand calculations written out here, the check numbers
of errata E1, E2 and E4, thesis Table 1 values, or a second method (numpy.polyfit).
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from phantomkit import tank

CW = 1482.346  # errata E2 water speed, m/s


# ---------------------------------------------------------------------------
# eq. (1)
# ---------------------------------------------------------------------------

def test_expected_delay_spec_item2_through():
    # dt = d (1/c - 1/c_w) = 0.01 * (1/1540 - 1/1482.346) = -0.25256 us
    hand = 0.01 * (1 / 1540 - 1 / CW)
    assert hand == pytest.approx(-0.25256e-6, abs=5e-12)
    assert tank.expected_delay(1540.0, 0.01, CW) == pytest.approx(-0.25256e-6, abs=5e-12)


def test_expected_delay_spec_item2_pulse_echo():
    assert tank.expected_delay(1540.0, 0.01, CW, setup="pulse-echo") == pytest.approx(
        -0.50511e-6, abs=5e-12
    )


def test_speed_of_sound_spec_item2():
    assert tank.speed_of_sound(-0.25256e-6, 0.01, CW) == pytest.approx(1540.0, abs=0.01)
    assert tank.speed_of_sound(-0.50511e-6, 0.01, CW, setup="pulse-echo") == pytest.approx(
        1540.0, abs=0.01
    )


def test_speed_of_sound_hand_formula():
    # c = c_w / (1 + c_w dt / d): 1500 / (1 + 1500 * 1e-6 / 0.02) = 1500 / 1.075
    assert tank.speed_of_sound(1e-6, 0.02, 1500.0) == pytest.approx(1500 / 1.075, rel=1e-12)
    # pulse-echo uses 2d: 1500 / (1 + 1500 * 1e-6 / 0.04) = 1500 / 1.0375
    assert tank.speed_of_sound(1e-6, 0.02, 1500.0, "pulse-echo") == pytest.approx(
        1500 / 1.0375, rel=1e-12
    )
    assert tank.speed_of_sound(0.0, 0.02, 1500.0) == 1500.0


def test_speed_of_sound_slower_sample_positive_delay():
    assert tank.speed_of_sound(1e-6, 0.01, CW) < CW
    assert tank.speed_of_sound(-1e-6, 0.01, CW) > CW


@pytest.mark.parametrize(
    "name", ["through", "through-transmission", "Through Transmission", "THROUGH_TRANSMISSION"]
)
def test_setup_aliases_through(name):
    assert tank.speed_of_sound(-0.25256e-6, 0.01, CW, setup=name) == pytest.approx(1540, abs=0.01)


@pytest.mark.parametrize("name", ["pulse-echo", "pulse echo", "Pulse_Echo"])
def test_setup_aliases_pulse_echo(name):
    assert tank.expected_delay(1540.0, 0.01, CW, setup=name) == pytest.approx(-0.50511e-6, abs=5e-12)


def test_unknown_setup_suggests():
    with pytest.raises(ValueError, match="pulse-echo"):
        tank.speed_of_sound(-1e-7, 0.01, CW, setup="pulse-eco")


@pytest.mark.filterwarnings("ignore::phantomkit.PlausibilityWarning")  # boundary values
def test_too_negative_delay_rejected():
    # 1 + c_w dt / d <= 0  <=>  dt <= -d / c_w
    limit = -0.01 / CW
    with pytest.raises(ValueError, match="delay_s"):
        tank.speed_of_sound(limit, 0.01, CW)
    with pytest.raises(ValueError, match="delay_s"):
        tank.speed_of_sound(2 * limit, 0.01, CW)
    # pulse-echo has twice the path, so this delay is still physical there
    assert tank.speed_of_sound(1.5 * limit, 0.01, CW, "pulse-echo") == pytest.approx(
        CW / (1 - 0.75), rel=1e-12
    )


def test_speed_vectorized_and_scalar_type():
    out = tank.speed_of_sound(np.array([-1e-7, 0.0, 1e-7]), 0.01, CW)
    assert isinstance(out, np.ndarray) and out.shape == (3,)
    assert out[1] == CW
    assert isinstance(tank.speed_of_sound(-1e-7, 0.01, CW), float)


@pytest.mark.parametrize("bad", [0.0, -0.01, float("nan")])
def test_thickness_validated(bad):
    with pytest.raises(ValueError, match="thickness_m"):
        tank.speed_of_sound(-1e-7, bad, CW)


def test_water_speed_validated():
    with pytest.raises(ValueError, match="water_speed"):
        tank.expected_delay(1540, 0.01, 0.0)
    with pytest.raises(ValueError, match="speed"):
        tank.expected_delay(-1540, 0.01, CW)
    with pytest.raises(TypeError, match="delay_s"):
        tank.speed_of_sound("fast", 0.01, CW)


@pytest.mark.filterwarnings("ignore::phantomkit.PlausibilityWarning")  # wide property ranges on purpose
@settings(max_examples=200, deadline=None)
@given(
    c=st.floats(300.0, 5000.0),
    d=st.floats(1e-4, 0.2),
    cw=st.floats(1400.0, 1600.0),
    setup=st.sampled_from(["through", "pulse-echo"]),
)
def test_speed_delay_round_trip(c, d, cw, setup):
    dt = tank.expected_delay(c, d, cw, setup=setup)
    assert tank.speed_of_sound(dt, d, cw, setup=setup) == pytest.approx(c, rel=1e-9)


@settings(max_examples=100, deadline=None)
@given(d=st.floats(1e-3, 0.1), c=st.floats(1000.0, 3000.0))
def test_pulse_echo_delay_is_twice_through(d, c):
    assert tank.expected_delay(c, d, CW, "pulse-echo") == pytest.approx(
        2 * tank.expected_delay(c, d, CW, "through"), rel=1e-12
    )


# ---------------------------------------------------------------------------
# eq. (2)
# ---------------------------------------------------------------------------

def test_attenuation_spec_item1_amplitude():
    # -(20/2) log10(0.5) = 10 * 0.30103 = 3.0103 dB/cm
    assert tank.attenuation(0.5, 2.0, kind="amplitude") == pytest.approx(3.0103, abs=5e-5)


def test_attenuation_power_equivalent():
    # the power ratio of the same measurement is 0.5**2
    assert tank.attenuation(0.25, 2.0, kind="power") == pytest.approx(3.0103, abs=5e-5)
    assert tank.attenuation(0.25, 2.0, kind="intensity") == pytest.approx(3.0103, abs=5e-5)


def test_attenuation_factor_two_between_kinds():
    # The thesis's 10/d applied to an amplitude ratio is half the right value.
    r = np.array([0.9, 0.5, 0.1])
    amp = tank.attenuation(r, 1.5, kind="amplitude")
    pw = tank.attenuation(r, 1.5, kind="power")
    np.testing.assert_allclose(amp, 2 * pw, rtol=1e-12)


def test_attenuation_vectorized_per_frequency():
    ratios = 10 ** (-np.array([1.0, 2.0, 3.0]) * 2.0 / 20)  # 1, 2, 3 dB/cm over 2 cm
    np.testing.assert_allclose(tank.attenuation(ratios, 2.0, kind="amplitude"), [1, 2, 3])


def test_attenuation_kind_required_keyword():
    with pytest.raises(TypeError):
        tank.attenuation(0.5, 2.0)
    with pytest.raises(TypeError):
        tank.attenuation(0.5, 2.0, "amplitude")
    with pytest.raises(ValueError, match="amplitude"):
        tank.attenuation(0.5, 2.0, kind="amplitud")


@pytest.mark.parametrize("bad", [0.0, -0.5, float("nan")])
def test_attenuation_ratio_positive(bad):
    with pytest.raises(ValueError, match="ratio"):
        tank.attenuation(bad, 2.0, kind="amplitude")


def test_attenuation_thickness_positive():
    with pytest.raises(ValueError, match="thickness_cm"):
        tank.attenuation(0.5, 0.0, kind="power")


@settings(max_examples=100, deadline=None)
@given(a=st.floats(0.0, 50.0), d=st.floats(0.1, 20.0))
def test_attenuation_inverse(a, d):
    ratio = 10 ** (-a * d / 20)
    assert tank.attenuation(ratio, d, kind="amplitude") == pytest.approx(a, abs=1e-9)
    assert tank.attenuation(ratio**2, d, kind="power") == pytest.approx(a, abs=1e-9)


# ---------------------------------------------------------------------------
# attenuation slope and power law
# ---------------------------------------------------------------------------

def test_slope_exact_line():
    fit = tank.attenuation_slope([2e6, 4e6, 6e6], [1.0, 2.0, 3.0])
    assert fit.slope_db_per_cm_mhz == pytest.approx(0.5)
    assert fit.intercept_db_per_cm == 0.0
    assert fit.r_squared == pytest.approx(1.0)
    assert fit.n == 3 and fit.through_origin


def test_slope_hand_values_through_origin():
    # f = 1, 2, 3 MHz, alpha = 1, 2, 2: slope = sum(f a)/sum(f^2) = 11/14
    fit = tank.attenuation_slope([1e6, 2e6, 3e6], [1.0, 2.0, 2.0])
    assert fit.slope_db_per_cm_mhz == pytest.approx(11 / 14)
    # residuals 3/14, 6/14, -5/14 -> SS_res = 70/196; uncentred SS_tot = 9
    assert fit.r_squared == pytest.approx(1 - (70 / 196) / 9)


def test_slope_hand_values_with_intercept():
    # slope = 1/2, intercept = 5/3 - 1 = 2/3, R^2 = 1 - (1/6)/(2/3) = 0.75
    fit = tank.attenuation_slope([1e6, 2e6, 3e6], [1.0, 2.0, 2.0], through_origin=False)
    assert fit.slope_db_per_cm_mhz == pytest.approx(0.5)
    assert fit.intercept_db_per_cm == pytest.approx(2 / 3)
    assert fit.r_squared == pytest.approx(0.75)
    assert fit.predict(2e6) == pytest.approx(0.5 * 2 + 2 / 3)


def test_slope_matches_polyfit():
    rng = np.random.default_rng(4)
    f = np.linspace(1e6, 10e6, 25)
    a = 0.7 * f / 1e6 + 0.3 + rng.normal(0, 0.1, f.size)
    fit = tank.attenuation_slope(f, a, through_origin=False)
    p = np.polyfit(f / 1e6, a, 1)
    assert fit.slope_db_per_cm_mhz == pytest.approx(p[0], rel=1e-10)
    assert fit.intercept_db_per_cm == pytest.approx(p[1], rel=1e-9)


def test_slope_through_origin_matches_lstsq():
    f = np.array([1.0, 3.0, 4.5, 7.0]) * 1e6
    a = np.array([0.4, 1.7, 2.2, 3.9])
    fit = tank.attenuation_slope(f, a)
    sol, *_ = np.linalg.lstsq((f / 1e6)[:, None], a, rcond=None)
    assert fit.slope_db_per_cm_mhz == pytest.approx(sol[0], rel=1e-12)


def test_slope_minimum_points():
    # one frequency is enough through the origin
    assert tank.attenuation_slope([5e6], [2.5]).slope_db_per_cm_mhz == pytest.approx(0.5)
    with pytest.raises(ValueError, match="2 distinct"):
        tank.attenuation_slope([5e6], [2.5], through_origin=False)
    with pytest.raises(ValueError, match="2 distinct"):
        tank.attenuation_slope([5e6, 5e6], [2.5, 2.6], through_origin=False)
    with pytest.raises(ValueError, match="empty"):
        tank.attenuation_slope([], [])


def test_slope_input_errors():
    with pytest.raises(ValueError, match="same length"):
        tank.attenuation_slope([1e6, 2e6], [1.0])
    with pytest.raises(ValueError, match="frequency_hz"):
        tank.attenuation_slope([0.0, 2e6], [0.0, 1.0])
    with pytest.raises(ValueError, match="attenuation_db_per_cm"):
        tank.attenuation_slope([1e6, 2e6], [1.0, float("nan")])


def test_powerlaw_recovers_parameters():
    f = np.linspace(1e6, 10e6, 10)
    a = 0.5 * (f / 1e6) ** 1.2
    fit = tank.powerlaw_fit(f, a)
    assert fit.alpha0_db_per_cm == pytest.approx(0.5, rel=1e-10)
    assert fit.exponent == pytest.approx(1.2, rel=1e-10)
    assert fit.r_squared == pytest.approx(1.0)
    # hand value of the model at 4 MHz: 0.5 * 4**1.2 = 2.6390
    assert fit.predict(4e6) == pytest.approx(0.5 * 4**1.2)
    assert 0.5 * 4**1.2 == pytest.approx(2.6390, abs=1e-4)


def test_powerlaw_errors():
    with pytest.raises(ValueError, match="> 0"):
        tank.powerlaw_fit([1e6, 2e6], [0.5, -0.1])
    with pytest.raises(ValueError, match="2 distinct"):
        tank.powerlaw_fit([1e6], [0.5])


# ---------------------------------------------------------------------------
# eq. (3): impedance, reflection, transmission
# ---------------------------------------------------------------------------

def test_impedance_table1():
    # Table 1: soft tissue 1043 kg/m^3 * 1561 m/s = 1.628e6 rayl ~ 1.63 MRayl
    assert tank.impedance(1043, 1561) == pytest.approx(1_628_123.0)
    assert tank.impedance(1043, 1561) / tank.MRAYL == pytest.approx(1.63, abs=0.005)
    # water 1000 * 1480 = 1.48 MRayl; liver 1060 * 1595 = 1.69 MRayl
    assert tank.impedance(1000, 1480) == pytest.approx(1.48e6)
    assert tank.impedance(1060, 1595) / 1e6 == pytest.approx(1.69, abs=0.005)
    np.testing.assert_allclose(tank.impedance([1000, 2000], 1500), [1.5e6, 3.0e6])


def test_impedance_validated():
    with pytest.raises(ValueError, match="density"):
        tank.impedance(0, 1500)
    with pytest.raises(ValueError, match="speed"):
        tank.impedance(1000, -1)


def test_reflection_water_soft_tissue():
    # (1.63 - 1.48) / (1.63 + 1.48) = 0.15 / 3.11 = 0.048232
    r = tank.reflection_coefficient(1.48, 1.63)
    assert r == pytest.approx(0.15 / 3.11)
    ri = tank.reflection_coefficient(1.48, 1.63, kind="intensity")
    assert ri == pytest.approx(0.002326, abs=1e-6)  # about 0.2 % reflected


def test_reflection_tissue_air():
    # Table 1: air 0.0004 MRayl. R = (0.0004 - 1.63) / 1.6304 = -0.999509
    r = tank.reflection_coefficient(1.63, 0.0004)
    assert r == pytest.approx(-0.999509, abs=1e-6)
    ri = tank.reflection_coefficient(1.63, 0.0004, kind="intensity")
    assert ri == pytest.approx(0.999019, abs=1e-6)  # 99.9 % reflected
    assert tank.transmission_coefficient(1.63, 0.0004, kind="intensity") == pytest.approx(
        4 * 1.63 * 0.0004 / 1.6304**2
    )


def test_transmission_hand_values():
    # water -> bone (cortical, 7.38 MRayl): T = 2 * 7.38 / 8.86 = 1.6659 (> 1)
    assert tank.transmission_coefficient(1.48, 7.38) == pytest.approx(2 * 7.38 / 8.86)
    assert tank.transmission_coefficient(1.48, 7.38) > 1
    # T_I = 4 * 1.48 * 7.38 / 8.86**2 = 43.6896 / 78.4996 = 0.556558
    assert tank.transmission_coefficient(1.48, 7.38, kind="intensity") == pytest.approx(
        0.556558, abs=1e-6
    )


def test_equal_impedances():
    assert tank.reflection_coefficient(1.5e6, 1.5e6) == 0.0
    assert tank.transmission_coefficient(1.5e6, 1.5e6) == 1.0
    assert tank.transmission_coefficient(1.5e6, 1.5e6, kind="intensity") == 1.0


def test_coefficient_kind_aliases_and_errors():
    assert tank.reflection_coefficient(1, 2, kind="amplitude") == tank.reflection_coefficient(1, 2)
    assert tank.reflection_coefficient(1, 2, kind="power") == pytest.approx(1 / 9)
    with pytest.raises(ValueError, match="intensity"):
        tank.reflection_coefficient(1, 2, kind="intensty")
    with pytest.raises(ValueError, match="z2"):
        tank.transmission_coefficient(1, 0)


@pytest.mark.filterwarnings("ignore::phantomkit.PlausibilityWarning")  # wide property ranges on purpose
@settings(max_examples=200, deadline=None)
@given(z1=st.floats(1e2, 1e8), z2=st.floats(1e2, 1e8))
def test_energy_conservation_and_continuity(z1, z2):
    ri = tank.reflection_coefficient(z1, z2, kind="intensity")
    ti = tank.transmission_coefficient(z1, z2, kind="intensity")
    assert ri + ti == pytest.approx(1.0, abs=1e-12)
    # pressure continuity: 1 + R = T
    r = tank.reflection_coefficient(z1, z2)
    t = tank.transmission_coefficient(z1, z2)
    assert 1 + r == pytest.approx(t, rel=1e-12, abs=1e-12)
    # T_I = T^2 z1 / z2 and R reverses sign when the media swap
    assert ti == pytest.approx(t * t * z1 / z2, rel=1e-9)
    assert tank.reflection_coefficient(z2, z1) == pytest.approx(-r, abs=1e-12)


# ---------------------------------------------------------------------------
# eq. (4)
# ---------------------------------------------------------------------------

@pytest.mark.filterwarnings("ignore::phantomkit.PlausibilityWarning")  # ratio 2 on purpose
def test_backscatter_values():
    assert tank.backscatter(0.01) == pytest.approx(20.0)
    assert tank.backscatter(1.0) == 0.0
    assert tank.backscatter(2.0) == pytest.approx(-10 * math.log10(2))
    np.testing.assert_allclose(tank.backscatter([0.1, 0.001]), [10.0, 30.0])
    with pytest.raises(ValueError, match="ratio"):
        tank.backscatter(0.0)


# ---------------------------------------------------------------------------
# eqs. (5), (6)
# ---------------------------------------------------------------------------

@pytest.mark.filterwarnings("ignore::phantomkit.PlausibilityWarning")  # the source's 8e-6 Hz on purpose
def test_wavelength_spec_item3():
    # 1484 m/s at 8 MHz (not 8e-6 Hz): 1484 / 8e6 = 1.855e-4 m = 0.1855 mm
    assert tank.wavelength(1484.0, 8e6) == pytest.approx(1.855e-4, rel=1e-12)
    # the printed 8e-6 would give 185.5 km
    assert tank.wavelength(1484.0, 8e-6) == pytest.approx(1.855e8)
    with pytest.raises(ValueError, match="frequency_hz"):
        tank.wavelength(1484.0, 0)


def test_near_field_spec_item4():
    # N = D^2 f / (4 c) = 1e-4 * 5e6 / (4 * 1540) = 0.0811688 m
    assert tank.near_field_distance(0.010, 5e6, 1540.0) == pytest.approx(0.0811688, abs=1e-7)
    assert tank.near_field_distance(0.010, 5e6, 1540.0) * 1e3 == pytest.approx(81.17, abs=0.005)


def test_near_field_thesis_numbers_inconsistent():
    lam = 1.855e-4
    # (70 mm)^2 / 0.1855 mm = 26 415 mm: the thesis's "(a/2)^2/lambda" with
    # a/2 = 70 mm is 26.4 m, i.e. D = 140 mm, not the printed 26.4 mm
    assert tank.near_field_distance(0.140, 8e6, 1484.0) == pytest.approx(0.070**2 / lam)
    assert tank.near_field_distance(0.140, 8e6, 1484.0) == pytest.approx(26.415, abs=1e-3)
    # 26.4 mm would need D = sqrt(4 * 0.1855 * 26.4) mm = 4.425 mm
    assert tank.near_field_aperture(26.4e-3, 8e6, 1484.0) == pytest.approx(
        math.sqrt(4 * 0.1855e-3 * 26.4e-3), rel=1e-12
    )
    assert tank.near_field_aperture(26.4e-3, 8e6, 1484.0) * 1e3 == pytest.approx(4.425, abs=1e-3)
    # a 7.0 mm radius (14 mm diameter) gives 264 mm = 26.4 cm
    assert tank.near_field_distance(0.014, 8e6, 1484.0) == pytest.approx(0.26415, abs=1e-4)


def test_near_field_validated():
    with pytest.raises(ValueError, match="diameter_m"):
        tank.near_field_distance(0.0, 5e6, 1540)
    with pytest.raises(ValueError, match="speed"):
        tank.near_field_distance(0.01, 5e6, 0)


@pytest.mark.filterwarnings("ignore::phantomkit.PlausibilityWarning")  # wide property ranges on purpose
@settings(max_examples=100, deadline=None)
@given(D=st.floats(1e-4, 0.2), f=st.floats(1e5, 5e7), c=st.floats(300, 4000))
def test_near_field_round_trip(D, f, c):
    n = tank.near_field_distance(D, f, c)
    assert tank.near_field_aperture(n, f, c) == pytest.approx(D, rel=1e-9)
    # doubling the frequency doubles N
    assert tank.near_field_distance(D, 2 * f, c) == pytest.approx(2 * n, rel=1e-12)
