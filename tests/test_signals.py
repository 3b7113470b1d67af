"""Tests for phantomkit.signals: waveforms -> delay, attenuation, backscatter.

Known properties are built into synthetic recordings; where possible the
reference is independent of the code path under test (an analytically
shifted tone burst instead of the frequency-domain delay, np.roll for
integer shifts, hand-computed dB values, the analytic Gaussian spectrum,
a manual Welch periodogram).
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from phantomkit import signals, tank

FS = 100e6          # 100 MHz sampling
F0 = 5e6            # 5 MHz burst
CW = 1482.346       # errata E2 water speed


@pytest.fixture(scope="module")
def pulse():
    # 3-cycle Gaussian burst centred at 5 us in a 20 us (2000-sample) record
    return signals.tone_burst(FS, F0, cycles=3, duration_s=20e-6, t0_s=5e-6)


# ---------------------------------------------------------------------------
# tone_burst
# ---------------------------------------------------------------------------

def test_tone_burst_shape_and_peak(pulse):
    assert pulse.shape == (2000,)
    assert int(np.argmax(pulse)) == 500          # t0 = 5 us at 100 MHz
    assert pulse[500] == pytest.approx(1.0)
    # Gaussian sigma = T/6 = 0.1 us = 10 samples: envelope at 3 sigma = e^-4.5
    # and the carrier cos(2 pi 5 MHz * 0.3 us) = cos(3 pi) = -1
    assert pulse[530] == pytest.approx(-math.exp(-4.5), rel=1e-9)


def test_tone_burst_hann_support():
    x = signals.tone_burst(FS, F0, cycles=4, duration_s=4e-6, t0_s=2e-6, window="hann")
    # T = 0.8 us -> nonzero only within 2 +- 0.4 us (samples 160..240)
    assert np.all(x[:160] == 0) and np.all(x[241:] == 0)
    assert x[200] == pytest.approx(1.0)


def test_tone_burst_gaussian_spectrum_peak(pulse):
    f, a = signals.amplitude_spectrum(pulse, FS)
    assert f[np.argmax(a)] == pytest.approx(F0, abs=f[1])


def test_tone_burst_errors():
    with pytest.raises(ValueError, match="Nyquist"):
        signals.tone_burst(FS, 60e6)
    with pytest.raises(ValueError, match="window"):
        signals.tone_burst(FS, F0, window="hamming")
    with pytest.raises(ValueError, match="cycles"):
        signals.tone_burst(FS, F0, cycles=0)
    with pytest.raises(ValueError, match="fs"):
        signals.tone_burst(0, F0)


# ---------------------------------------------------------------------------
# time_shift
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("shift", [0.37, -0.37, 0.5, 12.37, -25.256, 0.0])
def test_time_shift_analytic_subsample(shift):
    # Reference independent of the frequency-domain delay: the same burst
    # sampled with its centre moved by `shift` samples.
    ref = signals.tone_burst(FS, F0, 3, duration_s=20e-6, t0_s=5e-6)
    sig = signals.tone_burst(FS, F0, 3, duration_s=20e-6, t0_s=5e-6 + shift / FS)
    est = signals.time_shift(ref, sig, FS) * FS
    assert est == pytest.approx(shift, abs=0.05)


@pytest.mark.parametrize("k", [1, 7, -13, 150])
def test_time_shift_integer_roll_exact(pulse, k):
    assert signals.time_shift(pulse, np.roll(pulse, k), FS) * FS == pytest.approx(k, abs=1e-9)


def test_time_shift_through_sample_subsample(pulse):
    y = signals.through_sample(pulse, FS, 0.37 / FS, 0.5, 2.0)
    assert signals.time_shift(pulse, y, FS) * FS == pytest.approx(0.37, abs=0.05)


def test_time_shift_noisy_seeded(pulse):
    y = signals.through_sample(pulse, FS, 0.37 / FS, 0.5, 2.0, noise=0.02, rng=11)
    assert signals.time_shift(pulse, y, FS) * FS == pytest.approx(0.37, abs=0.05)


def test_time_shift_different_lengths(pulse):
    # a longer signal record with the same trigger
    longer = np.concatenate([np.roll(pulse, 40), np.zeros(500)])
    assert signals.time_shift(pulse, longer, FS) * FS == pytest.approx(40, abs=1e-9)


def test_time_shift_sign_convention(pulse):
    late = np.roll(pulse, 30)
    assert signals.time_shift(pulse, late, FS) > 0
    assert signals.time_shift(late, pulse, FS) < 0


def test_time_shift_max_lag(pulse):
    # two echoes: a strong one at +600 samples and a weak one at +20
    sig = 0.5 * np.roll(pulse, 20) + np.roll(pulse, 600)
    assert signals.time_shift(pulse, sig, FS) * FS == pytest.approx(600, abs=0.05)
    assert signals.time_shift(pulse, sig, FS, max_lag_s=100 / FS) * FS == pytest.approx(
        20, abs=0.05
    )


@settings(max_examples=25, deadline=None)
@given(shift=st.floats(-40.0, 40.0))
def test_time_shift_recovers_any_delay(shift):
    ref = signals.tone_burst(FS, F0, 3, duration_s=10e-6, t0_s=3e-6)
    y = signals.through_sample(ref, FS, shift / FS, 0.3, 1.0)
    assert signals.time_shift(ref, y, FS) * FS == pytest.approx(shift, abs=0.05)


def test_recording_errors(pulse):
    with pytest.raises(ValueError, match="empty"):
        signals.time_shift([], pulse, FS)
    with pytest.raises(ValueError, match="1-D"):
        signals.time_shift(np.ones((3, 4)), pulse, FS)
    bad = pulse.copy()
    bad[10] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        signals.time_shift(pulse, bad, FS)
    with pytest.raises(ValueError, match="fs"):
        signals.time_shift(pulse, pulse, 0.0)
    with pytest.raises(ValueError, match="fs"):
        signals.time_shift(pulse, pulse, -FS)
    with pytest.raises(ValueError, match="all zeros"):
        signals.time_shift(pulse, np.zeros(100), FS)
    with pytest.raises(TypeError):
        signals.time_shift(pulse, "abc", FS)


# ---------------------------------------------------------------------------
# spectra
# ---------------------------------------------------------------------------

def test_amplitude_spectrum_sinusoid():
    n = 1000
    t = np.arange(n) / FS
    x = 3.0 * np.cos(2 * np.pi * 5e6 * t)   # exactly 50 cycles -> bin 50
    f, a = signals.amplitude_spectrum(x, FS)
    assert f.size == n // 2 + 1 and f[1] == pytest.approx(FS / n)
    assert f[np.argmax(a)] == pytest.approx(5e6)
    assert a[50] == pytest.approx(3.0 * n / 2)       # |X| = A N / 2
    f2, p = signals.power_spectrum(x, FS)
    np.testing.assert_allclose(p, a**2)


def test_amplitude_spectrum_parseval(pulse):
    n = 2048
    _, a = signals.amplitude_spectrum(pulse, FS, nfft=n)
    # sum |x|^2 = (1/N) (|X0|^2 + 2 sum_{0<k<N/2} |Xk|^2 + |X_{N/2}|^2)
    total = (a[0] ** 2 + 2 * np.sum(a[1:-1] ** 2) + a[-1] ** 2) / n
    assert total == pytest.approx(np.sum(pulse**2), rel=1e-10)


def test_amplitude_spectrum_window_and_errors(pulse):
    f, a = signals.amplitude_spectrum(pulse, FS, window="hann")
    assert a.shape == f.shape
    with pytest.raises(ValueError, match="nfft"):
        signals.amplitude_spectrum(pulse, FS, nfft=100)
    with pytest.raises(ValueError, match="window"):
        signals.amplitude_spectrum(pulse, FS, window="no-such-window")
    with pytest.raises(ValueError, match="window"):
        signals.amplitude_spectrum(pulse, FS, window=np.ones(3))


def test_welch_power_is_hamming_periodogram_single_segment():
    rng = np.random.default_rng(5)
    x = rng.normal(size=256)
    f, pxx = signals.welch_power(x, FS, nperseg=256)
    # manual: periodic Hamming, mean removed, density scaling, one-sided
    k = np.arange(256)
    w = 0.54 - 0.46 * np.cos(2 * np.pi * k / 256)
    X = np.fft.rfft((x - x.mean()) * w)
    manual = np.abs(X) ** 2 / (FS * np.sum(w**2))
    manual[1:-1] *= 2
    np.testing.assert_allclose(pxx, manual, rtol=1e-10, atol=1e-30)
    np.testing.assert_allclose(f, np.fft.rfftfreq(256, 1 / FS))


def test_welch_power_white_noise_level():
    # one-sided PSD of white noise with variance s^2: 2 s^2 / fs
    rng = np.random.default_rng(6)
    x = rng.normal(0, 2.0, 200_000)
    _, pxx = signals.welch_power(x, FS, nperseg=512)
    assert np.mean(pxx[1:-1]) == pytest.approx(2 * 4.0 / FS, rel=0.02)


def test_welch_power_errors():
    with pytest.raises(ValueError, match="nperseg"):
        signals.welch_power(np.ones(100), FS, nperseg=200)
    with pytest.raises(ValueError, match="1-D"):
        signals.welch_power(np.ones((10, 10)), FS)


# ---------------------------------------------------------------------------
# measure_speed
# ---------------------------------------------------------------------------

def test_measure_speed_spec_through_analytic_pulse():
    dt = -0.25256e-6          # errata E2, through-transmission, 1 cm, 1540 m/s
    water = signals.tone_burst(FS, F0, 3, duration_s=20e-6, t0_s=5e-6)
    sample = signals.tone_burst(FS, F0, 3, duration_s=20e-6, t0_s=5e-6 + dt)
    m = signals.measure_speed(water, sample, FS, 0.01, CW)
    assert m.delay_s == pytest.approx(dt, abs=0.05 / FS)
    # a 0.05-sample (0.5 ns) error is 1540^2 * 0.5e-9 / 0.01 = 0.12 m/s
    assert m.speed_m_per_s == pytest.approx(1540.0, abs=0.12)
    assert m.setup == "through"


def test_measure_speed_spec_pulse_echo_with_loss_and_noise(pulse):
    dt = -0.50511e-6          # errata E2, pulse-echo
    sample = signals.through_sample(pulse, FS, dt, 0.5, 2.0, noise=0.01, rng=3)
    m = signals.measure_speed(pulse, sample, FS, 0.01, CW, setup="pulse-echo")
    assert m.delay_s == pytest.approx(dt, abs=0.05 / FS)
    assert m.speed_m_per_s == pytest.approx(1540.0, abs=0.1)
    assert m.setup == "pulse-echo"


def test_measure_speed_slow_sample(pulse):
    # a 2 cm silicone-like sample at 1100 m/s arrives later than water
    dt = 0.02 * (1 / 1100 - 1 / CW)
    assert dt > 0
    rec = np.concatenate([pulse, np.zeros(1000)])
    sample = signals.through_sample(rec, FS, dt, 0.0, 2.0)
    m = signals.measure_speed(rec, sample, FS, 0.02, CW)
    assert m.speed_m_per_s == pytest.approx(1100.0, abs=0.1)


def test_measure_speed_errors(pulse):
    with pytest.raises(ValueError, match="thickness_m"):
        signals.measure_speed(pulse, pulse, FS, 0.0, CW)
    with pytest.raises(ValueError, match="setup"):
        signals.measure_speed(pulse, pulse, FS, 0.01, CW, setup="sideways")


# ---------------------------------------------------------------------------
# measure_attenuation
# ---------------------------------------------------------------------------

def test_default_band_matches_gaussian_spectrum(pulse):
    # Gaussian envelope sigma_t = T/6 = 0.1 us -> spectral sigma
    # sigma_f = 1/(2 pi sigma_t) = 1.5915 MHz; amplitude is -20 dB (x 0.1)
    # at |f - f0| = sigma_f sqrt(2 ln 10) = 3.4154 MHz
    half = 1 / (2 * math.pi * 0.1e-6) * math.sqrt(2 * math.log(10))
    assert half == pytest.approx(3.4154e6, rel=1e-4)
    y = signals.through_sample(pulse, FS, 0.0, 0.5, 2.0)
    m = signals.measure_attenuation(pulse, y, FS, 2.0)
    step = FS / pulse.size   # 50 kHz
    assert m.band_hz[0] == pytest.approx(F0 - half, abs=step)
    assert m.band_hz[1] == pytest.approx(F0 + half, abs=step)
    assert np.all((m.frequency_hz >= m.band_hz[0]) & (m.frequency_hz <= m.band_hz[1]))


def test_attenuation_scaled_copy_hand_value(pulse):
    # sample = 0.5 x water over 2 cm: -(20/2) log10(0.5) = 3.0103 dB/cm everywhere
    m = signals.measure_attenuation(pulse, 0.5 * pulse, FS, 2.0)
    np.testing.assert_allclose(m.attenuation_db_per_cm, 3.0103, atol=5e-5)
    # through the origin: slope = 3.0103 * sum(f)/sum(f^2) over the band
    f = m.frequency_hz / 1e6
    assert m.slope_db_per_cm_mhz == pytest.approx(
        20 / 2 * math.log10(2) * f.sum() / (f**2).sum(), rel=1e-9
    )
    free = signals.measure_attenuation(pulse, 0.5 * pulse, FS, 2.0, through_origin=False)
    assert free.slope_db_per_cm_mhz == pytest.approx(0.0, abs=1e-9)
    assert free.fit.intercept_db_per_cm == pytest.approx(3.0103, abs=5e-5)


def test_attenuation_linear_slope_recovered(pulse):
    y = signals.through_sample(pulse, FS, -0.25256e-6, 0.5, 2.0)
    m = signals.measure_attenuation(pulse, y, FS, 2.0)
    assert m.slope_db_per_cm_mhz == pytest.approx(0.5, rel=0.01)
    assert m.fit is not None and m.fit.r_squared > 0.999
    # per frequency: 0.5 dB/(cm MHz) * f_MHz
    np.testing.assert_allclose(m.attenuation_db_per_cm, 0.5 * m.frequency_hz / 1e6, rtol=0.01)


def test_attenuation_linear_slope_noisy(pulse):
    y = signals.through_sample(pulse, FS, 1e-6, 0.5, 2.0, noise=0.002, rng=21)
    m = signals.measure_attenuation(pulse, y, FS, 2.0, band_hz=(2e6, 8e6))
    assert m.slope_db_per_cm_mhz == pytest.approx(0.5, rel=0.03)


def test_attenuation_power_law_recovered(pulse):
    y = signals.through_sample(pulse, FS, 0.8e-6, 0.5, 2.0, power=1.2)
    m = signals.measure_attenuation(pulse, y, FS, 2.0)
    pl = m.powerlaw()
    assert pl.exponent == pytest.approx(1.2, rel=0.02)
    assert pl.alpha0_db_per_cm == pytest.approx(0.5, rel=0.03)


def test_attenuation_amplitude_vs_power_factor_two(pulse):
    y = signals.through_sample(pulse, FS, 0.0, 0.5, 2.0)
    m = signals.measure_attenuation(pulse, y, FS, 2.0)
    f, a0 = signals.amplitude_spectrum(pulse, FS)
    _, a1 = signals.amplitude_spectrum(y, FS)
    _, p0 = signals.power_spectrum(pulse, FS)
    _, p1 = signals.power_spectrum(y, FS)
    band = np.isin(f, m.frequency_hz)
    # the power-spectrum route with 10/d gives the same numbers ...
    np.testing.assert_allclose(
        tank.attenuation(p1[band] / p0[band], 2.0, kind="power"), m.attenuation_db_per_cm,
        rtol=1e-10,
    )
    # ... while the thesis's 10/d applied to AMPLITUDE spectra is half of it
    thesis_as_printed = -(10 / 2.0) * np.log10(a1[band] / a0[band])
    np.testing.assert_allclose(2 * thesis_as_printed, m.attenuation_db_per_cm, rtol=1e-10)


def test_attenuation_band_errors(pulse):
    with pytest.raises(ValueError, match="no analysis frequency"):
        signals.measure_attenuation(pulse, pulse, FS, 2.0, band_hz=(5.01e6, 5.02e6))
    with pytest.raises(ValueError, match="band_hz"):
        signals.measure_attenuation(pulse, pulse, FS, 2.0, band_hz=(8e6, 2e6))
    with pytest.raises(ValueError, match="band_hz"):
        signals.measure_attenuation(pulse, pulse, FS, 2.0, band_hz=(1e6, 2e6, 3e6))


def test_attenuation_input_errors(pulse):
    with pytest.raises(ValueError, match="same length"):
        signals.measure_attenuation(pulse, pulse[:-1], FS, 2.0)
    with pytest.raises(ValueError, match="thickness_cm"):
        signals.measure_attenuation(pulse, pulse, FS, -1.0)
    with pytest.raises(ValueError, match="1-D"):
        signals.measure_attenuation(pulse[None, :], pulse[None, :], FS, 2.0)
    with pytest.raises(ValueError, match="zero"):
        signals.measure_attenuation(pulse, np.zeros_like(pulse), FS, 2.0)


# ---------------------------------------------------------------------------
# through_sample
# ---------------------------------------------------------------------------

def test_through_sample_identity_and_integer_shift(pulse):
    np.testing.assert_allclose(signals.through_sample(pulse, FS, 0.0, 0.0, 1.0), pulse,
                               atol=1e-12)
    # an integer delay equals a plain roll of the zero-padded pulse
    np.testing.assert_allclose(signals.through_sample(pulse, FS, 17 / FS, 0.0, 1.0),
                               np.roll(pulse, 17), atol=1e-12)


def test_through_sample_noise_seeded(pulse):
    a = signals.through_sample(pulse, FS, 1e-7, 0.5, 1.0, noise=0.1, rng=7)
    b = signals.through_sample(pulse, FS, 1e-7, 0.5, 1.0, noise=0.1, rng=7)
    c = signals.through_sample(pulse, FS, 1e-7, 0.5, 1.0, noise=0.1, rng=8)
    clean = signals.through_sample(pulse, FS, 1e-7, 0.5, 1.0)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.std(a - clean) == pytest.approx(0.1, rel=0.05)


def test_through_sample_pulse_leaving_record(pulse):
    with pytest.raises(ValueError, match="out of"):
        signals.through_sample(pulse, FS, -6e-6, 0.0, 1.0)
    with pytest.raises(ValueError, match="out of"):
        signals.through_sample(pulse, FS, 16e-6, 0.0, 1.0)


def test_through_sample_errors(pulse):
    with pytest.raises(ValueError, match="alpha_db_per_cm_mhz"):
        signals.through_sample(pulse, FS, 0.0, -0.5, 1.0)
    with pytest.raises(ValueError, match="noise"):
        signals.through_sample(pulse, FS, 0.0, 0.5, 1.0, noise=-1)
    with pytest.raises(ValueError, match="power"):
        signals.through_sample(pulse, FS, 0.0, 0.5, 1.0, power=-1)


# ---------------------------------------------------------------------------
# backscatter
# ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def echoes():
    p = signals.tone_burst(FS, F0, 3)
    n = 4000
    ref = np.zeros(n)
    ref[200:200 + p.size] = p          # reflector echo in a 40 us gate
    return p, ref


@pytest.mark.parametrize("k, hand_db", [(0.3, 10.457575), (2.0, -6.020600), (0.1, 20.0)])
def test_backscatter_scaled_copy_exact(echoes, k, hand_db):
    # -20 log10(k): 0.3 -> 10.4576 dB, 2 -> -6.0206 dB, 0.1 -> 20 dB
    _, ref = echoes
    m = signals.measure_backscatter(ref, k * ref, FS)
    np.testing.assert_allclose(m.mu_db, -20 * np.log10(k), rtol=0, atol=1e-9)
    assert m.mean_db == pytest.approx(hand_db, abs=1e-6)


def test_backscatter_scaled_speckle_exact(echoes):
    p, ref = echoes
    e = signals.scatterer_echo(p, FS, 40e-6, density_per_us=10, rng=1)
    a = signals.measure_backscatter(ref, e, FS)
    b = signals.measure_backscatter(ref, 3.0 * e, FS)
    np.testing.assert_allclose(b.mu_db, a.mu_db - 20 * math.log10(3), atol=1e-9)


def test_backscatter_density_doubling_is_3db(echoes):
    # expected backscattered power is proportional to scatterer density
    p, ref = echoes
    def mean_mu(density):
        return np.mean([signals.measure_backscatter(
            ref, signals.scatterer_echo(p, FS, 40e-6, density, rng=seed), FS).mean_db
            for seed in range(8)])
    assert mean_mu(10) - mean_mu(20) == pytest.approx(10 * math.log10(2), abs=0.6)


def test_scatterer_echo_expected_spectrum(echoes):
    # E|X(f)|^2 / N = p * amplitude^2 * |P(f)|^2, p = density * 1e6 / fs = 0.1
    p, _ = echoes
    n = 2000
    acc = np.zeros(n // 2 + 1)
    for seed in range(100):
        e = signals.scatterer_echo(p, FS, n / FS, density_per_us=10, amplitude=2.0, rng=seed)
        acc += np.abs(np.fft.rfft(e)) ** 2 / n
    acc /= 100
    P2 = np.abs(np.fft.rfft(p, n)) ** 2
    f = np.fft.rfftfreq(n, 1 / FS)
    band = (f > 3e6) & (f < 7e6)
    assert np.mean(acc[band] / (0.1 * 4.0 * P2[band])) == pytest.approx(1.0, rel=0.05)


def test_scatterer_echo_seeded_and_errors(echoes):
    p, _ = echoes
    a = signals.scatterer_echo(p, FS, 10e-6, rng=4)
    np.testing.assert_array_equal(a, signals.scatterer_echo(p, FS, 10e-6, rng=4))
    assert a.shape == (1000,)
    with pytest.raises(ValueError, match="density_per_us"):
        signals.scatterer_echo(p, FS, 10e-6, density_per_us=500)
    with pytest.raises(ValueError, match="duration_s"):
        signals.scatterer_echo(p, FS, 0.0)


def test_backscatter_band_and_errors(echoes):
    _, ref = echoes
    m = signals.measure_backscatter(ref, 0.5 * ref, FS, band_hz=(3e6, 7e6), nperseg=512)
    assert m.band_hz == (3e6, 7e6)
    assert m.frequency_hz.min() >= 3e6 and m.frequency_hz.max() <= 7e6
    with pytest.raises(ValueError, match="no analysis frequency"):
        # Welch grid with nperseg=256 steps 390.625 kHz: 4.6875 -> 5.078 MHz
        signals.measure_backscatter(ref, ref, FS, band_hz=(4.8e6, 5.0e6))
    with pytest.raises(ValueError, match="same length"):
        signals.measure_backscatter(ref, ref[:-10], FS)
    with pytest.raises(ValueError, match="nperseg"):
        signals.measure_backscatter(ref, ref, FS, nperseg=1)
    with pytest.raises(ValueError, match="fs"):
        signals.measure_backscatter(ref, ref, -1.0)
