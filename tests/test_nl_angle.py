"""Tests for needleloc.angle (thesis section 4.2.1, eq. 13, errata E8)."""

import math

import numpy as np
import pytest

from needleloc import angle, gabor, synth


def _err(a, b):
    return abs((a - b + 90.0) % 180.0 - 90.0)


# ----------------------------------------------------------------------------- eq. 13
def test_eq13_left_side_literal_is_right():
    # needle at 32.43 deg entering at the left: slope m = tan(32.43) > 0 (y down)
    m = math.tan(math.radians(32.43))
    assert angle.eq13_literal(135, m) == pytest.approx(122.43)
    assert angle.eq13_corrected(135, m) == pytest.approx(122.43)


def test_eq13_right_side_literal_is_wrong():
    # needle at 140.44 deg entering at the right: m = tan(140.44) = -0.8258 < 0
    m = math.tan(math.radians(140.44))
    assert m < 0
    # |atan m| = 39.56: literal 225 + 39.56 - 45 = 219.56, corrected 225 + 45 - 39.56 = 230.44
    assert angle.eq13_literal(225, m) == pytest.approx(219.56)
    assert angle.eq13_corrected(225, m) == pytest.approx(230.44)
    assert gabor.angle_from_theta(230.44) == pytest.approx(140.44)
    with pytest.raises(ValueError):
        angle.eq13_corrected(180, m)


@pytest.mark.parametrize("a", [5.0, 20.0, 45.0, 60.0, 89.0])
def test_eq13_corrected_is_angle_plus_90(a):
    for ang, alpha in ((a, 135.0), (180.0 - a, 225.0)):
        m = math.tan(math.radians(ang))
        assert angle.eq13_corrected(alpha, m) == pytest.approx(ang + 90.0)
        assert angle.eq13_corrected(alpha, m) == pytest.approx(gabor.theta_from_angle(ang))
    # the literal form agrees only on the left side: on the right |atan m| = a and
    # it gives 225 + a - 45 = 180 + a instead of (180 - a) + 90 = 270 - a
    assert angle.eq13_literal(135, math.tan(math.radians(a))) == pytest.approx(a + 90)
    lit_right = angle.eq13_literal(225, math.tan(math.radians(180 - a)))
    assert lit_right == pytest.approx(180 + a)
    if a != 45.0:
        assert abs(lit_right - (270 - a)) > 1


# ----------------------------------------------------------------------------- preprocessing
def test_suppress_horizontal_removes_layer_keeps_needle():
    s = synth.needle_image(angle_deg=30, layer=(400, 24, 6.0), rng=1)
    img = s.image
    assert img[394:406].mean() > img[200:300].mean() + 20   # the layer is bright
    pre = angle.suppress_horizontal(img)
    # row levels are gone: the layer rows' median is the background rows' median
    assert abs(np.median(pre[394:406]) - np.median(pre[200:300])) < 3
    # the needle stays bright
    t = s.truth
    y, x = np.mgrid[0:480, 0:640]
    a = np.deg2rad(30)
    d = -(x - t.tip[0]) * np.sin(a) + (y - t.tip[1]) * np.cos(a)
    sv = (x - t.tip[0]) * np.cos(a) + (y - t.tip[1]) * np.sin(a)
    shaft = (np.abs(d) < 4) & (sv < -20) & (y < 380)
    assert pre[shaft].mean() > np.median(pre) + 20
    # zero mean over the support, 0 outside
    sec = synth.no_needle_image(sector=True, rng=2)
    p2 = angle.suppress_horizontal(sec.image, sec.truth.support)
    assert abs(p2[sec.truth.support].mean()) < 1e-3 and np.all(p2[~sec.truth.support] == 0)


def test_row_quantiles_match_numpy():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (20, 64), dtype=np.uint8)
    (lo, hi), n = angle._row_quantiles(img, None, (0.3, 0.6), col_step=1)
    for r in range(20):
        v = np.sort(img[r])
        assert lo[r] == v[int(np.ceil(0.3 * 64)) - 1]
        assert hi[r] == v[int(np.ceil(0.6 * 64)) - 1]
    assert np.all(n == 64)


def test_estimate_support():
    s = synth.no_needle_image(sector=True, rng=3)
    sup = angle.estimate_support(s.image)
    assert sup is not None
    inter = (sup & s.truth.support).sum()
    union = (sup | s.truth.support).sum()
    assert inter / union > 0.97
    assert angle.estimate_support(synth.no_needle_image(rng=3).image) is None
    # a water frame is nearly black: no mask (its border is no edge)
    assert angle.estimate_support(synth.no_needle_image(speckle="none", rng=3).image) is None


# ----------------------------------------------------------------------------- search
SEARCH_ANGLES = [5, 10, 20, 35, 50, 60, 120, 135, 150, 165, 170, 175]


# ----------------------------------------------------------------------------- quadrant
@pytest.mark.parametrize("a", [30, 45, 60, 120, 135, 150])
def test_quadrant_angle_both_sides(a):
    s = synth.needle_image(angle_deg=a, rng=a + 1)
    side = "left" if a < 90 else "right"
    q = angle.quadrant_angle(s.image, side)
    assert q.alpha_deg == (135.0 if side == "left" else 225.0)
    assert _err(q.angle_deg, a) < 1.0
    assert q.theta_deg == pytest.approx(q.angle_deg + 90.0)
    # the one-step corrected eq. (13) is within the Gabor's reach of the truth,
    # the literal one is right only on the left side
    assert _err(gabor.angle_from_theta(q.theta_eq13_deg), a) < 5.0
    lit = gabor.angle_from_theta(q.theta_literal_deg)
    if side == "left":
        assert q.theta_literal_deg == pytest.approx(q.theta_eq13_deg)
    else:
        assert _err(lit, a) > 5.0 or abs(a - 135) < 3


def test_quadrant_angle_no_needle_and_bad_entry():
    s = synth.no_needle_image(speckle="none", rng=1)
    q = angle.quadrant_angle(s.image, "left")
    assert q.alpha_deg == 135.0     # may or may not find a (noise) line, but does not raise
    with pytest.raises(ValueError):
        angle.quadrant_angle(s.image, "top")


# ----------------------------------------------------------------------------- batched projections
def _direct_projection(img, m, d):
    """Row sums of the bilinear resampling ``img(m @ (x, y, 1))`` over the D x D frame (numpy)."""
    h, w = img.shape
    x = np.arange(d, dtype=np.float64)[None, :]
    y = np.arange(d, dtype=np.float64)[:, None]
    X = m[0, 0] * x + m[0, 1] * y + m[0, 2]
    Y = m[1, 0] * x + m[1, 1] * y + m[1, 2]
    x0, y0 = np.floor(X).astype(int), np.floor(Y).astype(int)
    fx, fy = X - x0, Y - y0
    out = np.zeros((d, d))
    for dx, dy, wt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                       (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        xi, yi = x0 + dx, y0 + dy
        ok = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
        out[ok] += wt[ok] * img[yi[ok], xi[ok]]
    return out.sum(axis=1)
