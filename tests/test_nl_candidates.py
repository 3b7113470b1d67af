"""needleloc.candidates: the ridge filter, the line candidates and their segments."""

import math
from pathlib import Path

import numpy as np
import pytest

from needleloc import synth
from needleloc.candidates import (CandidateSettings, LineCandidate, angle_diff_deg, angle_in_range,
                                  line_candidates, ridge_bank, ridge_maps)
from needleloc.preprocess import prepare
from needleloc.hypotheses import bank_factor, line_tolerance_px, same_line


def _bar(profile, shape=(120, 160)):
    """A horizontal structure with the given cross profile (row -> grey) plus a little noise."""
    rng = np.random.default_rng(0)
    img = np.zeros(shape, np.float32) + 50
    img += np.asarray(profile, np.float32)[:, None]
    img += rng.normal(0, 2.0, shape).astype(np.float32)
    return img


def test_ridge_not_step():
    y = np.arange(120)
    ridge = _bar(80 * np.exp(-0.5 * ((y - 60) / 2.0) ** 2))          # a bright line
    step = _bar(np.where(y >= 60, 80.0, 0.0))                        # a bright half-plane
    v = np.ones(ridge.shape, bool)
    rr = ridge_maps(ridge, v, 1.5)
    rs = ridge_maps(step, v, 1.5)
    centre = rr.strength[60, 20:140]
    assert np.median(centre) > 10                                   # strong on the line
    np.testing.assert_allclose(np.median(rr.direction_deg[60, 20:140] % 180), 0.0, atol=2.0)
    # a step gives (almost) nothing anywhere: the odd response cancels the even one
    assert np.percentile(rs.strength[:, 20:140], 99) < 0.2 * np.median(centre)


def test_ridge_direction_follows_the_line():
    for a in (20.0, 65.0, 110.0, 160.0):
        s = synth.needle_image(angle_deg=a, rng=int(a))
        fr = prepare(s.image, 0.06)
        rm = ridge_bank(fr.filled, fr.region.mask, bank_factor(fr))[0]
        # the ridge pixels on the shaft (within 2 reduced px of its line, away from its ends)
        t = s.truth
        e, tip = rm.to_work(t.entry), rm.to_work(t.tip)
        u = (tip - e) / np.hypot(*(tip - e))
        yy, xx = np.mgrid[0:rm.strength.shape[0], 0:rm.strength.shape[1]]
        along = (xx - e[0]) * u[0] + (yy - e[1]) * u[1]
        across = -(xx - e[0]) * u[1] + (yy - e[1]) * u[0]
        on = (np.abs(across) <= 2) & (along > 5) & (along < np.hypot(*(tip - e)) - 5) & (rm.strength > 1)
        assert on.sum() > 50
        d, w = rm.direction_deg[on], rm.strength[on]
        # strength-weighted circular mean of the doubled angle
        m = math.degrees(math.atan2((w * np.sin(np.radians(2 * d))).sum(),
                                    (w * np.cos(np.radians(2 * d))).sum())) / 2 % 180
        assert angle_diff_deg(m, a) < 3.0


def test_angle_helpers():
    assert angle_diff_deg(179.0, 1.0) == pytest.approx(2.0)
    assert angle_diff_deg(90.0, 0.0) == pytest.approx(90.0)
    assert angle_in_range(5.0, 170.0, 10.0) and angle_in_range(175.0, 170.0, 10.0)
    assert not angle_in_range(90.0, 170.0, 10.0)
    assert angle_in_range(45.0, 30.0, 60.0) and not angle_in_range(61.0, 30.0, 60.0)


def _cands(img, pixel_mm=0.06, **kw):
    fr = prepare(img, pixel_mm)
    bank = ridge_bank(fr.filled, fr.region.mask, bank_factor(fr))
    return bank, line_candidates(bank, merge_offset_px=0.5 * fr.scale.shaft_px, **kw)


@pytest.mark.parametrize("angle", [12.0, 30.0, 48.0, 62.0, 118.0, 135.0, 150.0, 168.0])
def test_the_needle_is_a_candidate_with_its_ends(angle):
    s = synth.needle_image(angle_deg=angle, rng=int(angle), speckle="dense")
    bank, cands = _cands(s.image)
    assert cands and all(isinstance(c, LineCandidate) for c in cands)
    best = cands[0]                                        # the strongest segment
    assert angle_diff_deg(best.angle_deg, angle) < 2.0
    # start = proximal (upper) end, end = distal: the tip side
    assert best.start[1] <= best.end[1]
    assert np.hypot(*(best.end - s.truth.tip)) < 25.0
    assert np.hypot(*(best.start - s.truth.entry)) < 40.0
    # strongest first
    gains = [c.gain for c in cands]
    assert gains[:3] == sorted(gains[:3], reverse=True)


def test_a_shaft_starting_inside_the_image_keeps_its_visible_start():
    s = synth.needle_image(angle_deg=35.0, tip=(450, 330), visible_length_px=220, rng=5)
    _, cands = _cands(s.image)
    best = cands[0]
    assert np.hypot(*(best.start - s.truth.entry)) < 25.0     # not the image border
    assert np.hypot(*(best.end - s.truth.tip)) < 25.0


def test_no_spokes_around_the_shaft():
    # the progressive Hough withdraws a found shaft's votes: no second candidate crosses it
    # at a neighbouring angle
    s = synth.needle_image(angle_deg=35.0, rng=8, speckle="sparse")
    _, cands = _cands(s.image)
    best = cands[0]
    for c in cands[1:]:
        if angle_diff_deg(c.angle_deg, best.angle_deg) < 15:
            mid = 0.5 * (c.start + c.end)
            assert abs(float((mid - best.start) @ best.normal)) > 10


def test_hints_restrict_angle_and_region():
    s = synth.needle_image(angle_deg=40.0, rng=3, membranes=[dict(y=380, thickness=8, brightness=6)])
    _, cands = _cands(s.image, angle_range_deg=(100.0, 170.0))
    assert all(angle_in_range(c.angle_deg, 100.0, 170.0) for c in cands)
    _, cands = _cands(s.image, angle_range_deg=(30.0, 50.0))
    assert cands and angle_diff_deg(cands[0].angle_deg, 40.0) < 2.0
    roi = np.zeros(s.image.shape, bool)
    roi[350:420, :] = True                                  # only the membrane's band
    _, cands = _cands(s.image, roi_mask=roi)
    assert cands and all(min(c.angle_deg, 180 - c.angle_deg) < 10 for c in cands[:1])


def test_sectors_keep_a_short_oblique_shaft_among_long_layers():
    mem = [dict(y=y, thickness=5, brightness=5.0, angle_deg=2.0) for y in (80, 150, 220, 290, 360, 430)]
    s = synth.needle_image(angle_deg=40.0, tip=(330, 320), visible_length_px=120, membranes=mem, rng=9)
    _, cands = _cands(s.image)
    assert any(angle_diff_deg(c.angle_deg, 40.0) < 4 and np.hypot(*(c.end - s.truth.tip)) < 30
               for c in cands)


def test_empty_frame_gives_no_candidates():
    img = np.full((200, 300), 40, np.uint8)
    _, cands = _cands(img)
    assert cands == ()


def test_settings_are_checked():
    with pytest.raises(ValueError, match="sigma_work"):
        CandidateSettings(sigma_work=0)
    with pytest.raises(ValueError, match="scales"):
        CandidateSettings(scales=())


def test_a_layer_the_line_crosses_adds_nothing_to_its_segment():
    # a shaft that ends 40 px above a bright horizontal layer: the line through it runs on
    # into the layer, but the layer's ridge runs the other way and the segment stops at the tip
    s = synth.needle_image(angle_deg=45.0, tip=(380, 330), rng=21, speckle="sparse",
                           membranes=[dict(y=400, thickness=14, brightness=6.0, angle_deg=0.0)])
    _, cands = _cands(s.image)
    best = min(cands, key=lambda c: angle_diff_deg(c.angle_deg, 45.0) + np.hypot(*(c.end - s.truth.tip)))
    assert angle_diff_deg(best.angle_deg, 45.0) < 2.0
    assert np.hypot(*(best.end - s.truth.tip)) < 25.0 and best.end[1] < 380


def test_a_shaft_interrupted_by_a_layer_is_one_segment():
    # agar_gelatin_L42_01 (PyMUST): the shaft crosses a 2 mm bright layer (rows 92-125) that
    # shadows it below; the pieces above and below are found apart and joined into one
    # segment from above the layer to the tip (truth: entry (182, 0), tip (460, 250))
    from needleloc.io import read_image
    img = read_image(Path(__file__).resolve().parents[1] / "data" / "samples" / "agar_gelatin_L42_01.png")
    _, apart = _cands(img)
    _, joined = _cands(img, join_gap_px=15 * 0.7 / 0.06)
    tip = np.array([460.0, 250.0])

    def shaft(cands):
        on = [c for c in cands if angle_diff_deg(c.angle_deg, 42.0) < 4.0]
        return max(on, key=lambda c: c.length_px) if on else None
    a, j = shaft(apart), shaft(joined)
    assert a is not None and j is not None
    assert not (a.start[1] < 90 and a.end[1] > 200)          # apart: no piece spans the layer
    assert j.start[1] < 90 and np.hypot(*(j.end - tip)) < 30.0
    assert angle_diff_deg(j.angle_deg, 42.0) < 1.5


def test_a_region_of_interest_does_not_cut_the_segment():
    s = synth.needle_image(angle_deg=40.0, tip=(420, 320), rng=23, speckle="dense")
    roi = np.zeros(s.image.shape, bool)
    roi[200:480, 250:640] = True                 # the lower part of the shaft only
    _, cands = _cands(s.image, roi_mask=roi)
    best = cands[0]
    assert angle_diff_deg(best.angle_deg, 40.0) < 2.0
    assert best.start[1] < 150                   # runs on above the ROI, to the shaft's start
    # a segment that lies outside the ROI is no candidate
    far = np.zeros(s.image.shape, bool)
    far[:40, 560:] = True
    _, none = _cands(s.image, roi_mask=far)
    assert not any(angle_diff_deg(c.angle_deg, 40.0) < 4.0 for c in none)


# ----------------------------------------------------------------------------- one line, several candidates
def _seg(x0, y0, x1, y1):
    import math as _m
    return LineCandidate(start=np.array([x0, y0], float), end=np.array([x1, y1], float),
                         angle_deg=_m.degrees(_m.atan2(y1 - y0, x1 - x0)) % 180.0, votes=0.0, gain=0.0, scale=0)


def test_same_line_takes_collinear_pieces_only():
    a = _seg(100, 100, 300, 200)                      # 26.57 deg
    assert same_line(a, _seg(320, 212, 400, 250), tol_px=12)        # further along, 2 px off the line
    assert same_line(a, _seg(150, 125, 250, 175), tol_px=12)        # a piece of it
    assert not same_line(a, _seg(100, 130, 300, 230), tol_px=12)    # parallel, 27 px below
    assert not same_line(a, _seg(100, 100, 300, 150), tol_px=12)    # same start, 12.5 deg off
    assert same_line(a, _seg(100, 130, 300, 230), tol_px=30)        # within a wider tolerance


def test_line_probability_pools_the_pieces_of_the_best_line():
    from needleloc.hypotheses import Hypotheses
    cands = (_seg(100, 100, 300, 200), _seg(320, 212, 400, 250), _seg(50, 300, 400, 310), _seg(150, 125, 250, 175))
    p = np.array([0.40, 0.25, 0.30, 0.0])             # the last one is not scored (ineligible)
    h = Hypotheses(bank=(), candidates=cands, evidence=(None,) * 4, probabilities=p, line_tol_px=12.0)
    assert h.best_index == 0 and h.best_probability == pytest.approx(0.40)
    assert h.line_members == [0, 1]                   # the unscored piece does not count
    assert h.line_probability == pytest.approx(0.65)  # 0.40 + 0.25, not the other line's 0.30
    np.testing.assert_allclose(h.line_end, [400, 250])  # the farther piece's end
    empty = Hypotheses(bank=(), candidates=(), evidence=(), probabilities=np.zeros(0))
    assert empty.line_probability == 0.0 and empty.line_end is None


def test_line_tolerance_follows_the_frame_size():
    assert line_tolerance_px((480, 640)) == 16.0      # 2 % of the 800 px diagonal
    assert line_tolerance_px((100, 100)) == 12.0      # never below 12 px


def test_a_frame_without_speckle_has_the_noise_floor_as_its_unit():
    # nearly black (a few grey levels on a third of the pixels, some wire echoes): the
    # curvature spread is a fraction of a grey level, and without the floor every halo pixel of
    # an echo would be a strong ridge
    import needleloc.candidates as C

    rng = np.random.default_rng(0)
    img = np.zeros((240, 320), np.float32)
    m = rng.random(img.shape) < 0.3
    img[m] = rng.integers(1, 4, int(m.sum()))
    valid = np.ones(img.shape, bool)
    rm = C.ridge_maps(img, valid, 1.5)
    assert rm.noise == C.NOISE_FLOOR == 0.5
    # a frame with speckle keeps its own unit
    sp = synth.no_needle_image((240, 320), rng=1).image.astype(np.float32)
    assert C.ridge_maps(sp, valid, 1.5).noise > C.NOISE_FLOOR


HYBRID = Path(__file__).resolve().parents[1] / "data" / "hybrid" / "dev"


@pytest.mark.skipif(not (HYBRID / "truth.json").exists(), reason="data/hybrid not made (make hybrid)")
def test_a_shaft_on_a_black_screen_ends_where_it_ends():
    # a PLUS test frame, black but for a few wire echoes, with a synthetic needle of known truth:
    # with the 8-bit rounding as the unit, the needle's segment ran 350 px on into the black,
    # its median grey level was the background's and it was no ridge
    from needleloc import locate, read_image
    from needleloc.evaluate import load_truth

    t = next(x for x in load_truth(HYBRID / "truth.json")
             if x.image.endswith("RandomStepperMotionData2_f200_n1.png"))
    r = locate(read_image(t.path), return_intermediates=True)
    assert r.found and angle_diff_deg(r.angle_deg, t.angle_deg) <= 2.0
    true_len = float(np.hypot(*(np.asarray(t.tip) - np.asarray(t.entry))))
    assert r.intermediates.hypotheses.best.length_px <= 1.3 * true_len


def _at_offset(a, offset):
    """A copy of ``a`` starting ``offset`` bytes into a fresh buffer (another memory alignment)."""
    buf = np.empty(a.nbytes + 64, np.uint8)
    out = buf[offset:offset + a.nbytes].view(a.dtype).reshape(a.shape)
    out[...] = a
    return out


def test_ridge_maps_do_not_depend_on_where_the_image_lies_in_memory():
    # cv2.magnitude rounds the last bit differently on its vector and scalar paths, and which
    # elements take which path depends on the arrays' addresses: the same frame gave maps 1e-6
    # apart from call to call, enough to move a score in the second decimal
    s = synth.needle_image(angle_deg=35.0, rng=5)
    fr = prepare(s.image, 0.06)
    rm = ridge_bank(fr.filled, fr.region.mask, bank_factor(fr))[0]
    ref = ridge_maps(_at_offset(rm.image, 0), rm.valid, rm.sigma)
    for off in range(4, 64, 4):
        m = ridge_maps(_at_offset(rm.image, off), rm.valid, rm.sigma)
        for name in ("strength", "even", "odd", "direction_deg"):
            assert np.array_equal(getattr(m, name), getattr(ref, name)), (name, off)
    assert float(ref.direction_deg.min()) >= 0.0 and float(ref.direction_deg.max()) < 180.0


def test_mod180_gives_the_bits_of_fmod():
    # ridge_maps folds the line direction (phase + 90 deg, in [90, 450)) into [0, 180) by
    # subtraction, not np.fmod (C's fmodf element by element: 30 times slower); both are exact
    from needleloc.candidates import _mod180
    rng = np.random.default_rng(3)
    edges = np.array([90, 180, 360, 450], np.float32)
    a = np.concatenate([rng.uniform(0.0, 540.0, 20000).astype(np.float32), edges,
                        np.nextafter(edges, np.float32(0)), np.nextafter(edges, np.float32(1000)),
                        np.float32([0.0, 1e-7, 179.99998, 539.99994])]).astype(np.float32)
    ref = np.fmod(a, np.float32(180.0))
    out = _mod180(a.copy().reshape(4, -1))
    assert out.dtype == np.float32
    assert np.array_equal(out.ravel().view(np.int32), ref.view(np.int32))


def _votes_by_loop(rm, settings):
    """The Hough votes of :class:`needleloc.candidates._Votes` written as one loop over the
    directions and one bincount, and their withdrawal over the span of cells: the reference
    that the vectorised code must match bit for bit."""
    h, w = rm.strength.shape
    ys, xs = np.nonzero(rm.strength >= settings.vote_level)
    D = int(math.ceil(math.hypot(w, h) / 2.0)) + 2
    ncol = 2 * D + 1
    wts = rm.strength[ys, xs].astype(np.float64)
    ang = rm.direction_deg[ys, xs].astype(np.float64)
    qx, qy = xs - (w - 1) / 2.0, ys - (h - 1) / 2.0
    sp = int(settings.angle_spread_deg)
    idx, wgt = [], []
    for da in range(-sp, sp + 1):
        ai = np.round(ang + da).astype(np.int64) % 180
        th = np.radians(ai.astype(np.float64))
        rho = -qx * np.sin(th) + qy * np.cos(th) + D
        r0 = np.clip(np.floor(rho).astype(np.int64), 0, 2 * D - 1)
        fr = np.clip(rho - r0, 0.0, 1.0)
        g = wts * math.exp(-0.5 * (da / max(sp, 1)) ** 2)
        idx += [ai * ncol + r0, ai * ncol + r0 + 1]
        wgt += [g * (1.0 - fr), g * fr]
    idx, wgt = np.stack(idx, axis=1), np.stack(wgt, axis=1)
    acc = np.bincount(idx.ravel(), weights=wgt.ravel(), minlength=180 * ncol).reshape(180, ncol)
    return xs.astype(np.float64), ys.astype(np.float64), idx, wgt, acc


def test_hough_votes_and_their_withdrawal_match_the_plain_loop():
    from needleloc.candidates import _Votes
    s = synth.needle_image(angle_deg=28.0, rng=11)
    fr = prepare(s.image, 0.06)
    settings = CandidateSettings()
    rm = ridge_bank(fr.filled, fr.region.mask, bank_factor(fr))[0]
    v = _Votes(rm, settings, None, None)
    xs, ys, idx, wgt, acc = _votes_by_loop(rm, settings)
    assert len(xs) > 500
    assert np.array_equal(v.idx, idx) and np.array_equal(v.wts, wgt) and np.array_equal(v.acc, acc)
    alive = np.ones(len(xs), bool)
    radius = settings.nms_offset * rm.sigma
    h, w = rm.strength.shape
    # withdraw a few segments: the needle's, one across it, a short one, one on a single point
    segs = [((5.0, 10.0), (w - 8.0, h - 12.0)), ((w - 20.0, 4.0), (15.0, h - 6.0)),
            ((30.0, 40.0), (42.0, 47.0)), ((60.0, 50.0), (60.0, 50.0))]
    for a, b in segs:
        a, b = np.array(a), np.array(b)
        v.remove_near(a, b, radius)
        d = b - a
        L = float(np.hypot(*d))
        u = d / L if L > 0 else np.array([1.0, 0.0])
        px, py = xs - a[0], ys - a[1]
        s_ = px * u[0] + py * u[1]
        nrm = np.abs(-px * u[1] + py * u[0])
        gone = np.flatnonzero(alive & (nrm <= radius) & (s_ >= -radius) & (s_ <= L + radius))
        alive[gone] = False
        if len(gone):
            cells = idx[gone].ravel()
            lo, hi = int(cells.min()), int(cells.max())
            span = acc.reshape(-1)[lo:hi + 1]
            span -= np.bincount(cells - lo, weights=wgt[gone].ravel(), minlength=hi - lo + 1)
            np.maximum(span, 0.0, out=span)
        assert np.array_equal(v.alive, alive)
        assert np.array_equal(v.acc, acc), (a, b)
    assert (~alive).sum() > 50
