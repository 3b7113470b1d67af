"""Tests for needleloc.gabor (thesis eqs. 8-12, errata E7)."""

import math

import numpy as np
import pytest
from scipy.signal import convolve2d

from needleloc import gabor, synth


def test_kernel_hand_values():
    # theta = 0, sigma = 2, lambda = 4: x' = x, envelope exp(-(x^2+y^2)/8)
    k = gabor.gabor_kernel(0.0, 2.0, 4.0, ksize=7)
    c = 3
    assert k[c, c] == 0.0                                           # sin(0)
    assert k[c, c + 1] == pytest.approx(math.exp(-1 / 8) * math.sin(math.pi / 2))
    assert k[c + 1, c + 1] == pytest.approx(math.exp(-2 / 8) * 1.0)
    assert k[c, c + 2] == pytest.approx(0.0, abs=1e-12)             # sin(pi)
    kr = gabor.gabor_kernel(0.0, 2.0, 4.0, ksize=7, part="real")
    assert kr[c, c + 2] == pytest.approx(math.exp(-4 / 8) * -1.0)
    # theta = 90: x' = y (row, downward)
    k90 = gabor.gabor_kernel(90.0, 2.0, 4.0, ksize=7)
    assert k90[c + 1, c] == pytest.approx(math.exp(-1 / 8))
    assert k90[c, c + 1] == pytest.approx(0.0, abs=1e-12)
    # theta = 30 at (x, y) = (2, 1): x' = 2 cos30 + sin30
    k30 = gabor.gabor_kernel(30.0, 2.0, 4.0, ksize=7)
    xp = 2 * math.cos(math.radians(30)) + 1 * math.sin(math.radians(30))
    assert k30[c + 1, c + 2] == pytest.approx(math.exp(-5 / 8) * math.sin(2 * math.pi * xp / 4))
    kc = gabor.gabor_kernel(30.0, 2.0, 4.0, ksize=7, part="complex")
    np.testing.assert_allclose(kc.imag, k30)


def test_kernel_symmetry_and_size():
    k = gabor.gabor_kernel(37.0, 3.0, 6.0)
    assert k.shape == (2 * math.ceil(9) + 1,) * 2
    np.testing.assert_allclose(k[::-1, ::-1], -k, atol=1e-15)      # odd
    kr = gabor.gabor_kernel(37.0, 3.0, 6.0, part="real")
    np.testing.assert_allclose(kr[::-1, ::-1], kr, atol=1e-15)     # even
    with pytest.raises(ValueError):
        gabor.gabor_kernel(0.0, 2.0, ksize=8)
    with pytest.raises(ValueError):
        gabor.gabor_kernel(0.0, 2.0, part="abs")


def test_relations():
    assert gabor.lambda_from_sigma(10.0, "thesis") == pytest.approx(5.6)
    assert gabor.lambda_from_sigma(5.6, "octave") == pytest.approx(10.0)
    with pytest.raises(ValueError):
        gabor.lambda_from_sigma(1.0, "foo")
    # the relation fills in lambda
    np.testing.assert_allclose(gabor.gabor_kernel(0, 10.0, relation="thesis"),
                               gabor.gabor_kernel(0, 10.0, 5.6), atol=1e-12)
    np.testing.assert_allclose(gabor.gabor_kernel(0, 5.6, relation="octave"),
                               gabor.gabor_kernel(0, 5.6, 10.0), atol=1e-12)


def test_default_params_from_pixel_spacing():
    s, lam = gabor.default_gabor_params(0.06)
    assert lam == pytest.approx(2 * 0.7 / 0.06)
    assert s == pytest.approx(0.56 * lam)
    s2, lam2 = gabor.default_gabor_params(0.12)
    assert lam2 == pytest.approx(lam / 2) and s2 == pytest.approx(s / 2)
    st, lt = gabor.default_gabor_params(0.06, relation="thesis")
    assert lt == pytest.approx(lam) and st == pytest.approx(lam / 0.56)


def test_filter_is_true_convolution():
    rng = np.random.default_rng(0)
    img = rng.random((30, 41)) * 255
    for part in ("imag", "real"):
        k = gabor.gabor_kernel(63.0, 2.5, 5.0, ksize=11, part=part)
        ref = convolve2d(img, k, mode="same", boundary="symm")
        out = gabor.gabor_filter(img, 63.0, 2.5, 5.0, ksize=11, part=part)
        np.testing.assert_allclose(out, ref, rtol=1e-4, atol=1e-2)
    # a plain correlation (no flip) would give the opposite sign for the odd part
    import cv2
    k = gabor.gabor_kernel(63.0, 2.5, 5.0, ksize=11)
    corr = cv2.filter2D(img.astype(np.float32), cv2.CV_32F, k.astype(np.float32),
                        borderType=cv2.BORDER_REFLECT)
    np.testing.assert_allclose(corr, -gabor.gabor_filter(img, 63.0, 2.5, 5.0, ksize=11),
                               rtol=1e-4, atol=1e-2)
    c = gabor.gabor_filter(img, 63.0, 2.5, 5.0, ksize=11, part="complex")
    np.testing.assert_allclose(c.imag, gabor.gabor_filter(img, 63.0, 2.5, 5.0, ksize=11),
                               rtol=1e-5, atol=1e-3)


def test_theta_angle_mapping():
    assert gabor.angle_from_theta(122.43) == pytest.approx(32.43)
    assert gabor.angle_from_theta(230.44) == pytest.approx(140.44)
    assert gabor.angle_from_theta(135) == pytest.approx(45)
    assert gabor.angle_from_theta(225) == pytest.approx(135)
    assert gabor.theta_from_angle(45) == pytest.approx(135)
    assert gabor.theta_from_angle(140.44) == pytest.approx(230.44)
    a = np.array([0.0, 5.0, 89.0, 120.0, 179.0])
    np.testing.assert_allclose(gabor.angle_from_theta(gabor.theta_from_angle(a)), a)


@pytest.mark.parametrize("angle", [30.0, 150.0])
def test_bank_peaks_at_needle_orientation_and_lobe_side(angle):
    s = synth.needle_image(angle_deg=angle, rng=3)
    thetas = np.arange(90, 270, 15)
    bank = gabor.filter_bank(s.image, thetas)
    t = s.truth
    h, w = t.shape
    y, x = np.mgrid[0:h, 0:w]
    a = np.deg2rad(angle)
    sv = (x - t.tip[0]) * np.cos(a) + (y - t.tip[1]) * np.sin(a)
    d = -(x - t.tip[0]) * np.sin(a) + (y - t.tip[1]) * np.cos(a)
    shaft = (sv < -30) & (sv > -200)
    energy = [np.abs(b[shaft & (np.abs(d) < 12)]).mean() for b in bank]
    assert thetas[int(np.argmax(energy))] == pytest.approx(angle + 90, abs=15)
    # at theta = angle + 90 the positive lobe lies on the +n side, n = (cos th, sin th)
    r = gabor.gabor_filter(s.image, angle + 90)
    above = r[shaft & (d > 2) & (d < 10)].mean()
    below = r[shaft & (d < -2) & (d > -10)].mean()
    assert above > 0 > below
