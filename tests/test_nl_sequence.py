"""Tests for needleloc.sequence: insertion angle from frame sequences (eqs. 14-19, Fig. 13).

Ground truth: hand-computed differences and covariances, lines drawn with
known endpoints, synthetic sequences with a fixed speckle background
(needleloc.synth with one seed), and the PyMUST sequence in data/sequence.
"""

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from needleloc import gabor
from needleloc.sequence import (DifferenceLocator, binarize_difference, difference_part,
                                difference_tip, eq18_19_literal, frame_difference, pca_angle,
                                pca_axis, sequence_angle, synthetic_sequence)

SEQ = Path(__file__).resolve().parents[1] / "data" / "sequence"
PIXEL_MM = 0.06


def _err(a, b):
    return abs((a - b + 90.0) % 180.0 - 90.0)


# ----------------------------------------------------------------------------- eq. 14
def test_frame_difference_sign_and_values(tmp_path):
    a = np.full((40, 50), 30, np.uint8)
    b = a.copy()
    b[10:14, 5:45] = 200                      # needle appears in the later frame
    b[30, 20] = 10                            # something darker
    d = frame_difference(a, b)
    assert d.dtype == np.float32 and d.shape == (40, 50)
    assert d[12, 20] == 170.0 and d[30, 20] == -20.0 and d[0, 0] == 0.0
    # eq. (14): I[kn] - I[k(n-1)]: swapping the frames negates it
    np.testing.assert_array_equal(frame_difference(b, a), -d)
    # paths are read like arrays
    cv2.imwrite(str(tmp_path / "a.png"), a)
    cv2.imwrite(str(tmp_path / "b.png"), b)
    np.testing.assert_array_equal(frame_difference(tmp_path / "a.png", str(tmp_path / "b.png")), d)
    with pytest.raises(ValueError):
        frame_difference(a, b[:, :40])


def test_difference_part():
    d = np.array([[-3.0, 0.0, 5.0]] * 2)
    np.testing.assert_array_equal(difference_part(d, "positive"), [[0, 0, 5]] * 2)
    np.testing.assert_array_equal(difference_part(d, "negative"), [[3, 0, 0]] * 2)
    np.testing.assert_array_equal(difference_part(d, "abs"), [[3, 0, 5]] * 2)
    np.testing.assert_array_equal(difference_part(d, "signed"), d)
    with pytest.raises(ValueError):
        difference_part(d, "square")
    with pytest.raises(ValueError):
        binarize_difference(d, part="signed")


def test_binarize_difference_two_levels_and_cleanup():
    d = np.zeros((60, 80), np.float32)
    d[20:30, 10:70] = 100.0                   # the shaft
    d[50, 5] = 100.0                          # an isolated speck
    b = binarize_difference(d, smooth_px=0, open_px=0)
    assert b.dtype == np.uint8 and set(np.unique(b)) == {0, 255}
    expect = d > 0
    np.testing.assert_array_equal(b > 0, expect)
    # the 5 x 5 opening removes the speck and keeps the 10 px band
    b = binarize_difference(d, smooth_px=0, open_px=5)
    assert b[50, 5] == 0 and np.all(b[20:30, 10:70] == 255)
    # the largest component only
    d[45:48, 10:20] = 100.0
    b = binarize_difference(d, smooth_px=0, open_px=0, largest_only=True)
    assert b[46, 15] == 0 and b[25, 40] == 255
    b = binarize_difference(d, smooth_px=0, open_px=0, min_area_px=31)
    assert b[46, 15] == 0 and b[50, 5] == 0 and b[25, 40] == 255
    # negative part: a withdrawn needle
    assert binarize_difference(-d, part="negative", smooth_px=0, open_px=0)[25, 40] == 255
    assert not binarize_difference(-d, smooth_px=0, open_px=0).any()
    # nothing changed: all black
    assert not binarize_difference(np.zeros((30, 30))).any()


# ----------------------------------------------------------------------------- eqs. 15-19
def test_pca_axis_by_hand():
    b = np.zeros((10, 10), np.uint8)
    for x, y in ((0, 0), (2, 1), (4, 2)):
        b[y, x] = 1
    ax = pca_axis(b)
    # mean (2, 1); s_xx = 8/3, s_yy = 2/3, s_xy = 4/3 (eq. 16, divided by N = 3)
    np.testing.assert_allclose(ax.centroid, [2, 1])
    np.testing.assert_allclose(ax.cov, [[8 / 3, 4 / 3], [4 / 3, 2 / 3]])
    assert ax.n_pixels == 3
    assert ax.angle_deg == pytest.approx(math.degrees(math.atan2(1, 2)))
    assert ax.theta_deg == pytest.approx(ax.angle_deg + 90)
    np.testing.assert_allclose(ax.eigenvalues, [10 / 3, 0], atol=1e-12)
    assert ax.elongation == math.inf
    with pytest.raises(ValueError):
        pca_axis(np.zeros((5, 5)))
    one = np.zeros((5, 5))
    one[2, 2] = 1
    with pytest.raises(ValueError):
        pca_axis(one)


def test_pca_cov_matches_numpy():
    rng = np.random.default_rng(1)
    b = (rng.random((50, 70)) < 0.1).astype(np.uint8)
    ys, xs = np.nonzero(b)
    np.testing.assert_allclose(pca_axis(b).cov, np.cov(np.stack([xs, ys]), bias=True), atol=1e-10)


@pytest.mark.parametrize("angle", [2, 10, 17.5, 25, 33, 45, 58, 70, 85, 90, 95, 110, 122.4, 135,
                                   150, 163, 172, 179])
def test_pca_angle_on_drawn_lines(angle):
    h, w = 480, 640
    a = math.radians(angle)
    c = np.array([w / 2 + 13.3, h / 2 - 7.7])
    d = np.array([math.cos(a), math.sin(a)])
    p0, p1 = c - 150 * d, c + 150 * d
    img = np.zeros((h, w), np.uint8)
    s = 16                                  # 4 fractional bits
    cv2.line(img, tuple(int(round(v * s)) for v in p0), tuple(int(round(v * s)) for v in p1),
             255, 9, cv2.LINE_8, 4)
    truth = math.degrees(math.atan2(p1[1] - p0[1], p1[0] - p0[0])) % 180.0
    got = pca_angle(img)
    assert _err(got, truth) < 0.5, (got, truth)
    assert gabor.angle_from_theta(pca_axis(img).theta_deg) == pytest.approx(got)


def test_eq18_19_literal_only_right_at_45_and_135():
    for a in (45.0, 135.0):
        vx, vy = math.cos(math.radians(a)), math.sin(math.radians(a))
        tm, th = eq18_19_literal(vx, -vy)          # y-up components
        assert th == pytest.approx(gabor.theta_from_angle(a))
        tm2, th2 = eq18_19_literal(-vx, vy)       # the eigenvector's sign does not matter
        assert th2 == pytest.approx(th)
    # at 30 deg the printed formula gives 150, the Gabor orientation is 120
    tm, th = eq18_19_literal(math.cos(math.radians(30)), -math.sin(math.radians(30)))
    assert tm == pytest.approx(-30) and th == pytest.approx(150)
    assert gabor.theta_from_angle(30) == pytest.approx(120)
    # at 150 deg: 210 (= 360 - a) instead of 240
    assert eq18_19_literal(math.cos(math.radians(150)), -math.sin(math.radians(150)))[1] == \
        pytest.approx(210)
    # with image (row-down) components it is wrong at 45 too: 225 instead of 135
    assert eq18_19_literal(math.cos(math.radians(45)), math.sin(math.radians(45)))[1] == \
        pytest.approx(225)
    assert eq18_19_literal(0.0, 1.0) == (90.0, 270.0)


# ----------------------------------------------------------------------------- synthetic sequences
def test_synthetic_sequence_has_fixed_background():
    s = synthetic_sequence([0, 0, 120, 240], angle_deg=40, noise_grey=0, rng=4)
    f = s.frames
    np.testing.assert_array_equal(f[0], f[1])               # same speckle, no needle
    assert not s.has_needle[0] and s.has_needle[2] and np.isnan(s.tips[0]).all()
    # frame 3 differs from frame 0 only near the shaft segment (PSF blur: a few px)
    diff = f[3].astype(int) != f[0].astype(int)
    ys, xs = np.nonzero(diff)
    a = math.radians(40)
    rel = np.stack([xs, ys], 1) - s.entry
    across = np.abs(rel @ [-math.sin(a), math.cos(a)])
    along = rel @ [math.cos(a), math.sin(a)]
    assert across.max() < 20 and along.max() < 240 + 20
    np.testing.assert_allclose(s.tips[3], s.entry + 240 * np.array([math.cos(a), math.sin(a)]))
    # per-frame noise changes every frame but keeps the background
    n = synthetic_sequence([0, 0], angle_deg=40, noise_grey=2, rng=4)
    d = n.frames[1].astype(float) - n.frames[0]
    assert 1.5 < d.std() < 4.0
    # invisible frames: the needle is there but not drawn
    v = synthetic_sequence([0, 100, 200], angle_deg=140, invisible=[2], noise_grey=0, rng=4)
    assert v.has_needle[2] and not v.visible[2]
    np.testing.assert_array_equal(v.frames[2], v.frames[0])
    with pytest.raises(ValueError):
        synthetic_sequence([5000.0], angle_deg=40)


@pytest.mark.parametrize("angle,seed", [(20, 0), (35, 1), (55, 2), (125, 3), (145, 4), (165, 5)])
def test_sequence_angle_synthetic_one_pair(angle, seed):
    s = synthetic_sequence([0.0, 150.0, 300.0], angle_deg=angle, rng=seed)
    r = sequence_angle(s.frames, k=2, pixel_mm=PIXEL_MM)
    assert r.found and r.refined and r.pairs == ((0, 2),)
    # measured: refined within 0.43 deg, PCA alone within 0.2 deg on these sequences
    assert _err(r.angle_deg, angle) < 0.75, (r.angle_deg, r.pca_angle_deg)
    assert _err(r.pca_angle_deg, angle) < 0.5
    assert r.theta_deg == pytest.approx(gabor.theta_from_angle(r.angle_deg))
    assert r.accumulated.dtype == np.uint8 and r.n_pixels == np.count_nonzero(r.accumulated)
    assert r.line is not None


def test_sequence_angle_accumulates_pairs():
    s = synthetic_sequence([0.0, 100.0, 200.0, 300.0, 400.0], angle_deg=140, rng=7)
    r1 = sequence_angle(s.frames, k=1, pixel_mm=PIXEL_MM)
    assert r1.pairs == ((0, 1), (1, 2), (2, 3), (3, 4))
    assert _err(r1.angle_deg, 140) < 0.5
    # each pair adds its own segment: more pixels than any single pair
    single = sequence_angle(s.frames[:2], k=1, pixel_mm=PIXEL_MM)
    assert r1.n_pixels > 2.5 * single.n_pixels
    # k larger than the sequence: one pair, first and last
    assert sequence_angle(s.frames, k=30, pixel_mm=PIXEL_MM).pairs == ((0, 4),)


def test_sequence_angle_no_motion_and_bad_input():
    s = synthetic_sequence([0.0, 0.0, 0.0], angle_deg=40, rng=2)
    r = sequence_angle(s.frames, k=1)
    assert not r.found and r.angle_deg is None and r.reason and r.pairs == ()
    with pytest.raises(ValueError):
        sequence_angle(s.frames[:1])
    with pytest.raises(ValueError):
        sequence_angle(s.frames, k=0)
    with pytest.raises(ValueError):
        sequence_angle([s.frames[0], s.frames[1][:, :100]])


# ----------------------------------------------------------------------------- difference tip
@pytest.mark.parametrize("angle", [30, 150])
def test_difference_tip_synthetic(angle):
    s = synthetic_sequence([0.0, 60.0, 250.0], angle_deg=angle, rng=11)
    for i in (1, 2):
        r = difference_tip(s.frames[i], s.frames[0], pixel_mm=PIXEL_MM)
        assert r.found and r.score >= 0.5 and r.reason == ""
        assert np.hypot(*(r.tip - s.tips[i])) < 5.0, (r.tip, s.tips[i])
        np.testing.assert_allclose(r.tip_mm, r.tip * PIXEL_MM)
        np.testing.assert_allclose(r.axis[1], r.tip)
    assert _err(r.angle_deg, angle) < 1.0
    # the entry end lies on the image border
    ex, ey = r.axis[0]
    assert min(ex, ey, 639 - ex, 479 - ey) < 1e-6
    # nothing changed: no needle
    nr = difference_tip(s.frames[0], s.frames[0])
    assert not nr.found and nr.reason
    with pytest.raises(ValueError):
        difference_tip(s.frames[0], s.frames[0][:, :200])


def test_difference_locator_uses_first_frame_as_reference():
    s = synthetic_sequence([0.0, 0.0, 200.0], angle_deg=45, rng=12)
    loc = DifferenceLocator()
    first = loc(s.frames[0])
    assert not first.found                            # the reference itself
    assert not loc(s.frames[1]).found                 # noise only
    r = loc(s.frames[2], pixel_mm=PIXEL_MM)
    assert r.found and np.hypot(*(r.tip - s.tips[2])) < 5.0
    loc.reset(s.frames[2])
    assert not loc(s.frames[2]).found


# ----------------------------------------------------------------------------- data/sequence
def _sequence():
    if not (SEQ / "truth.json").is_file():
        pytest.skip("data/sequence not present")
    truth = json.loads((SEQ / "truth.json").read_text())
    frames = [cv2.imread(str(SEQ / f["image"]), cv2.IMREAD_GRAYSCALE) for f in truth["frames"]]
    return truth, frames


def test_sequence_angle_on_data_sequence():
    truth, frames = _sequence()
    a_true = truth["angle_deg"]
    r = sequence_angle(frames[:31], k=30, pixel_mm=truth["pixel_mm"])   # frames 0 and 30
    assert r.found and r.pairs == ((0, 30),)
    assert _err(r.angle_deg, a_true) < 1.0, r.angle_deg      # measured 35.29 (refined)
    assert _err(r.pca_angle_deg, a_true) < 2.0               # measured 33.89 (PCA alone)


def test_difference_tip_on_data_sequence():
    truth, frames = _sequence()
    px = truth["pixel_mm"]
    errs = []
    for rec, img in zip(truth["frames"], frames):
        r = difference_tip(img, frames[0], pixel_mm=px)
        if not rec["needle"]:
            assert not r.found, rec["frame"]
        elif rec["visible"]:
            assert r.found, rec["frame"]
            errs.append(np.hypot(*(r.tip - rec["tip"])))
    rms_mm = float(np.sqrt(np.mean(np.square(errs)))) * px
    assert rms_mm < 0.5, rms_mm                               # measured 0.34 mm


# ----------------------------------------------------------------------------- difference mode's assumption
def test_difference_locator_keeps_the_difference_when_its_assumption_holds():
    s = synthetic_sequence(np.concatenate([np.zeros(2), 150 + 8.0 * np.arange(4)]), angle_deg=35, rng=6)
    loc = DifferenceLocator()
    res = [loc(f, pixel_mm=PIXEL_MM) for f in s.frames]
    assert loc.fallback_reason is None and loc.fallback_frame is None
    assert all(r.found for r in res[2:])
    assert all(np.hypot(*(r.tip - t)) < 5 for r, t in zip(res[2:], s.tips[2:]))


def test_difference_locator_falls_back_when_the_reference_holds_a_needle():
    # the needle is 150 px (9 mm) in from frame 0 on: the difference would see only the advance
    s = synthetic_sequence(150 + 8.0 * np.arange(6), angle_deg=35, rng=7)
    loc = DifferenceLocator()
    res = [loc(f, pixel_mm=PIXEL_MM) for f in s.frames]
    assert loc.fallback_reason is not None and "reference" in loc.fallback_reason
    assert loc.fallback_frame == 0
    # from then on the single-frame localizer answers: tips within 0.5 mm of the truth
    assert all(r.found and np.hypot(*(r.tip - t)) * PIXEL_MM < 0.5 for r, t in zip(res, s.tips))


def test_difference_locator_falls_back_when_the_probe_moves():
    s = synthetic_sequence(np.concatenate([np.zeros(2), 150 + 8.0 * np.arange(5)]), angle_deg=35, rng=8)
    frames = list(s.frames[:4]) + [np.roll(f, (6, 9), axis=(0, 1)) for f in s.frames[4:]]
    loc = DifferenceLocator(check_reference=False)
    [loc(f, pixel_mm=PIXEL_MM) for f in frames]
    assert loc.fallback_frame == 4 and "moved" in loc.fallback_reason
    # without the check the difference answers on: no reason is ever given
    loc = DifferenceLocator(fallback=False)
    [loc(f, pixel_mm=PIXEL_MM) for f in frames]
    assert loc.fallback_reason is None


def test_difference_locator_takes_difference_tip_keywords_explicitly():
    s = synthetic_sequence(np.concatenate([np.zeros(2), 150 + 8.0 * np.arange(3)]), angle_deg=35, rng=6)
    # an unreachable detection threshold: the difference finds nothing, and without the
    # fallback nothing is found
    plain = DifferenceLocator(fallback=False)
    assert all([plain(f, pixel_mm=PIXEL_MM) for f in s.frames][k].found for k in (2, 3, 4))
    loc = DifferenceLocator(fallback=False, min_z=1e6)
    assert not any([loc(f, pixel_mm=PIXEL_MM) for f in s.frames][k].found for k in (2, 3, 4))
    # the same keyword passed to difference_tip itself gives the same answer frame by frame
    ref = s.frames[0]
    for f in s.frames[2:]:
        assert not difference_tip(f, ref, pixel_mm=PIXEL_MM, min_z=1e6).found
    # a misspelt keyword is an error naming it, not silently passed on
    with pytest.raises(TypeError, match="min_zz"):
        DifferenceLocator(min_zz=3.0)
