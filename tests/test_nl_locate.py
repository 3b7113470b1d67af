"""needleloc.locate: the API, the hints, rejection, and accuracy on frames with known truth.

The accuracy thresholds below are regression guards at the level measured when
the localizer was fitted (the closing note of issue 10 gives the numbers and
the targets); the synthetic grids are the fast unit-level check, the PyMUST
and hybrid sets the realistic one.
"""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from needleloc import synth
from needleloc.axis import AxisFit, GaborStage, fit_axis, gabor_stage, refine_axis
from needleloc.io import read_image
from needleloc.hypotheses import Hypotheses, crosses_as_layer
from needleloc.locate import STAGE_NAMES, Localization, Stages, localizer_stages, locate
from needleloc.preprocess import Frame, prepare
from needleloc.settings import DEFAULT_SETTINGS, Hints, RansacSettings, ScoreSettings, ThresholdSettings
from needleloc.tip import TipEstimate

PIXEL_MM = 0.06
TIP_PX = 0.5 / PIXEL_MM
DATA = Path(__file__).resolve().parents[1] / "data"


def _err(a, b):
    return abs((a - b + 90.0) % 180.0 - 90.0)


# ----------------------------------------------------------------------------- API
def test_result_fields_and_json():
    s = synth.needle_image(angle_deg=35, rng=1)
    r = locate(s.image, pixel_mm=PIXEL_MM)
    assert isinstance(r, Localization) and r.found and r.reason == ""
    assert 0.5 <= r.score <= 1.0
    assert r.axis.shape == (2, 2) and r.tip.shape == (2,) and r.roi.shape == (4, 2)
    np.testing.assert_allclose(r.axis[1], r.tip)
    np.testing.assert_allclose(r.entry, r.axis[0])
    np.testing.assert_allclose(r.tip_mm, r.tip * PIXEL_MM)
    assert r.theta_deg == pytest.approx(r.angle_deg + 90)
    assert 0 <= r.angle_deg < 180 and r.pixel_mm == PIXEL_MM
    for k in STAGE_NAMES + ("total",):
        assert k in r.timings_ms and r.timings_ms[k] >= 0
    assert r.intermediates is None and r.region is None          # a plain frame: no layout
    d = r.to_dict()
    assert set(d) == {"found", "angle_deg", "axis", "tip", "tip_mm", "score", "reason"}
    json.dumps(d)
    # the entry is the proximal end of the visible shaft: here the image border
    assert np.hypot(*(r.entry - s.truth.entry)) < 30
    assert locate(s.image).tip_mm is None


def test_intermediates_are_the_typed_stage_results_and_deterministic():
    s = synth.needle_image(angle_deg=140, rng=2)
    a = locate(s.image, return_intermediates=True)
    b = locate(s.image)
    st = a.intermediates
    assert isinstance(st, Stages) and isinstance(st.frame, Frame) and isinstance(st.hypotheses, Hypotheses)
    assert isinstance(st.gabor, GaborStage) and isinstance(st.axis, AxisFit) and isinstance(st.tip, TipEstimate)
    assert st.axis.binary.dtype == np.uint8 and st.frame.filled.shape == s.image.shape
    np.testing.assert_allclose(st.tip.tip, a.tip)
    assert a.score == pytest.approx(float(st.hypotheses.line_probability))
    assert st.hypotheses.line_probability >= st.hypotheses.best_probability
    np.testing.assert_array_equal(a.tip, b.tip)
    assert a.angle_deg == b.angle_deg and a.score == b.score
    c = locate(s.image, rng=None)                          # fresh randomness, same needle
    assert c.found and _err(c.angle_deg, 140) < 1


def test_stages_give_the_same_answer_as_locate():
    for s in (synth.needle_image(angle_deg=50, rng=4), synth.no_needle_image(rng=5)):
        ctx = {"frame": s.image}
        for st in localizer_stages(PIXEL_MM):
            st.fn(ctx)
            if ctx.get("done"):
                break
        assert ctx["result"].to_dict() == locate(s.image, PIXEL_MM).to_dict()
    assert [st.name for st in localizer_stages()] == list(STAGE_NAMES)


def test_constant_and_bad_input():
    r = locate(np.full((480, 640), 37, np.uint8))
    assert not r.found and "constant" in r.reason and r.score == 0.0 and r.tip is None
    with pytest.raises((TypeError, ValueError)):
        locate(np.zeros(100))
    with pytest.raises((TypeError, ValueError)):
        locate("not an image")
    img = synth.needle_image(rng=0).image
    with pytest.raises(TypeError):
        locate(img, no_such_parameter=1)
    with pytest.raises(ValueError, match="entry"):
        locate(img, entry="top")
    with pytest.raises(ValueError, match="pixel_mm"):
        locate(img, pixel_mm=-1)
    with pytest.raises(TypeError, match="pixel_mm"):
        locate(img, pixel_mm="0.06")
    with pytest.raises(TypeError, match="settings"):
        locate(img, settings={"threshold": "otsu"})
    with pytest.raises(TypeError, match="rng"):
        locate(img, rng="seed")
    with pytest.raises(ValueError, match="not both"):
        locate(img, hints=Hints(entry="left"), entry="left")
    with pytest.raises(ValueError, match="shape"):
        locate(img, region=np.ones((10, 10), bool))
    with pytest.raises(ValueError, match="angle_deg must be finite"):
        locate(img, angle_deg=float("nan"))


def test_float_and_rgb_input_same_answer():
    s = synth.needle_image(angle_deg=50, rng=3)
    r8 = locate(s.image)
    rr = locate(np.dstack([s.image] * 3))
    assert rr.found and _err(rr.angle_deg, r8.angle_deg) < 1e-6
    rf = locate(s.image.astype(np.float64) / 255.0)
    assert rf.found and _err(rf.angle_deg, r8.angle_deg) < 0.5


def test_threshold_setting_decides():
    s = synth.needle_image(angle_deg=30, rng=4)
    strict = replace(DEFAULT_SETTINGS, score=ScoreSettings(threshold=0.999999))
    r = locate(s.image, settings=strict)
    assert not r.found and "score" in r.reason and r.score < 0.999999
    otsu = replace(DEFAULT_SETTINGS, threshold=ThresholdSettings(kind="otsu"))
    ro = locate(s.image, settings=otsu, return_intermediates=True)
    assert ro.found and ro.intermediates.axis.threshold_kind in ("otsu", "none")


# ----------------------------------------------------------------------------- hints
def test_hints_entry_angle_range_roi_and_prior_axis():
    mem = [dict(y=150, thickness=8, brightness=6.0, angle_deg=20.0)]      # a strong tilted decoy
    s = synth.needle_image(angle_deg=140, rng=6, membranes=mem)
    for kw in (dict(entry="right"), dict(angle_range_deg=(130, 150)), dict(angle_deg=141.0),
               dict(prior_axis=s.truth.axis), dict(roi=(150, 150, 639, 479))):
        r = locate(s.image, PIXEL_MM, **kw)
        assert r.found and _err(r.angle_deg, 140) < 1.0, kw
    # a hint that excludes the needle gives no needle (or the decoy, never the needle's angle)
    r = locate(s.image, PIXEL_MM, angle_range_deg=(60, 80))
    assert not r.found or _err(r.angle_deg, 140) > 30
    r = locate(s.image, PIXEL_MM, hints=Hints(entry="right", prior_axis=s.truth.axis))
    assert r.found and _err(r.angle_deg, 140) < 1.0


def test_a_shaft_out_of_a_water_gap_has_its_visible_start_as_entry():
    tips, entries = [], []
    for seed in range(7, 12):
        s = synth.needle_image(angle_deg=35, tip=(430, 360), gap_px=120, rng=seed)
        r = locate(s.image, PIXEL_MM)
        assert r.found and _err(r.angle_deg, 35) < 1.0
        tips.append(np.hypot(*(r.tip - s.truth.tip)))
        entries.append(np.hypot(*(r.entry - s.truth.entry)))
        assert r.entry[1] > 100                       # at the gap (y = 120), not the border
    assert np.median(tips) < 1.5 * TIP_PX and max(tips) < 5 * TIP_PX
    assert np.median(entries) < 40


def test_user_region_mask_is_used():
    s = synth.needle_image(angle_deg=40, rng=8, sector=True)
    r = locate(s.image, PIXEL_MM, region=s.truth.support, return_intermediates=True)
    assert r.found and r.intermediates.frame.region.kind == "user"
    assert _err(r.angle_deg, 40) < 1.0


def test_only_a_line_along_the_probe_face_that_crosses_the_region_is_a_layer():
    # a membrane at 10 deg from border to border: no candidate on it is eligible
    m = synth.no_needle_image(rng=31, speckle="dense",
                              membranes=[dict(y=240, thickness=10, brightness=6.0, angle_deg=10.0)]).image
    r = locate(m, PIXEL_MM, return_intermediates=True)
    h = r.intermediates.hypotheses
    on = [i for i, c in enumerate(h.candidates) if _err(c.angle_deg, 10.0) < 4 and c.length_px > 400]
    assert on and all(h.eligible[i] == "crosses the region" for i in on) and not r.found
    # a 40 deg shaft from the left border to the bottom one leaves the field of view: a needle
    s = synth.needle_image(angle_deg=40.0, tip=(560, 476), rng=31, speckle="dense")
    r = locate(s.image, PIXEL_MM)
    assert r.found and _err(r.angle_deg, 40.0) < 1.0
    assert crosses_as_layer(10.0) and crosses_as_layer(170.0) and not crosses_as_layer(40.0)
    assert crosses_as_layer(30.0, replace(DEFAULT_SETTINGS, score=ScoreSettings(crossing_max_angle_deg=35.0)))


@pytest.mark.parametrize("name, angle", [("agar_L20_01.png", 20.0), ("gelatin_L12_01.png", 12.0)])
def test_the_turned_kernel_refines_the_angle(name, angle):
    # PyMUST samples whose shaft the coarser bank scale found: with the source's RANSAC fit
    # (refit_width 1) the wide kernel at the candidate's angle gives a first fit 0.3-0.8 deg
    # off; turned to that fit, the second pass (refine_passes 1) comes within 0.3 deg
    # (measured 0.28 -> 0.05 and 0.79 -> 0.27). The default refit on the whole binarized band
    # makes the first fit better already (0.11 and 0.51 deg), and the default does no second
    # pass
    img = read_image(DATA / "samples" / name)
    source_fit = replace(DEFAULT_SETTINGS, ransac=RansacSettings(refit_width=1.0, refine_passes=1))
    for settings in (source_fit, DEFAULT_SETTINGS):
        r = locate(img, PIXEL_MM, return_intermediates=True, settings=settings)
        fr, c = r.intermediates.frame, r.intermediates.hypotheses.best
        wf = settings.candidates.scales[c.scale]
        first = fit_axis(fr, c, gabor_stage(fr, c, width_factor=wf, settings=settings), settings=settings)
        once = refine_axis(fr, first, c, width_factor=wf, settings=settings)
        assert not once.from_candidate
        te = r.intermediates.tip
        if te.extended:        # the tip stage extended the run: its refit's angle is reported
            assert r.angle_deg == pytest.approx(np.degrees(np.arctan2(te.direction[1], te.direction[0])) % 180)
        else:
            assert r.angle_deg == once.angle_deg                  # what locate() reports
        if settings is source_fit:
            assert _err(once.angle_deg, angle) < 0.3 and _err(once.angle_deg, angle) < 0.5 * _err(first.angle_deg, angle)
        else:
            assert once is first and _err(first.angle_deg, angle) < 0.6
    none = refine_axis(fr, first, c, width_factor=wf,
                       settings=replace(DEFAULT_SETTINGS, ransac=RansacSettings(refine_passes=0)))
    assert none is first


# ----------------------------------------------------------------------------- synthetic grid
GRID = []
for _a in (10, 15, 30, 45, 60, 120, 135, 150, 165, 170):
    GRID.append((_a, dict()))
for _a in (12, 25, 50, 130, 155, 168):
    GRID.append((_a, dict(layer=(360, 30, 7.0))))            # layer brighter than needle
    GRID.append((_a, dict(sector=True)))                      # convex-probe sector
    GRID.append((_a, dict(reverberation=2)))
    GRID.append((_a, dict(bevel=True, noise=0.3)))
    GRID.append((_a, dict(beads=1.5, tail=0.4)))              # beaded shaft, comet tail


@pytest.mark.parametrize("speckle", ["dense", "sparse", "none"])
def test_accuracy_on_synthetic_grid(speckle):
    ang, tip, missed = [], [], []
    for i, (a, kw) in enumerate(GRID):
        s = synth.needle_image(angle_deg=a, speckle=speckle, rng=1000 + i, **kw)
        r = locate(s.image, pixel_mm=PIXEL_MM)
        if not r.found:
            missed.append((a, kw, round(r.score, 2)))
            continue
        ang.append(_err(r.angle_deg, a))
        tip.append(np.hypot(*(r.tip - s.truth.tip)))
    ang, tip = np.array(ang), np.array(tip)
    assert len(missed) <= 2, missed
    assert np.sqrt(np.mean(ang ** 2)) <= 0.6 and ang.max() < 2.0
    assert np.median(tip) <= TIP_PX
    assert np.mean(tip > 3 * TIP_PX) <= 0.1


NO_NEEDLE = [dict(), dict(layer=(240, 30, 7.0)), dict(sector=True), dict(sector=True, layer=200),
             dict(noise=0.4), dict(membranes=[dict(y=200, thickness=8, brightness=5.0, angle_deg=12.0)])]


@pytest.mark.parametrize("speckle", ["dense", "sparse", "none"])
def test_no_needle_frames_rejected(speckle):
    for i, kw in enumerate(NO_NEEDLE):
        for seed in range(2):
            s = synth.no_needle_image(speckle=speckle, rng=2000 + 10 * i + seed, **kw)
            r = locate(s.image, pixel_mm=PIXEL_MM)
            assert not r.found, (speckle, kw, seed, r.score)
            assert r.reason and r.score < 0.5


# ----------------------------------------------------------------------------- sets with truth
def _run(truth_name):
    from needleloc.evaluate import evaluate

    return evaluate(DATA / truth_name)


@pytest.mark.skipif(not (DATA / "samples" / "truth.json").exists(), reason="data/samples not present")
def test_pymust_samples():
    r = _run("samples/truth.json")
    assert r.n_detected >= 26 and r.n_rejected == r.n_no_needle == 5
    assert r.n_within(5.0) == r.n_detected
    assert r.angle_rms_deg <= 0.5 and r.tip_median_mm <= 0.6


@pytest.mark.skipif(not (DATA / "hybrid" / "eval" / "truth.json").exists(), reason="data/hybrid not made (make hybrid)")
def test_hybrid_evaluation_set():
    # measured when the last change was finished: 30/33 found, 28 within 5 deg, 10/11 rejected
    # (the target is 11/11: BoneUltrasound_L14_12, a straight flank of a bone surface, is taken)
    r = _run("hybrid/eval/truth.json")
    assert r.n_detected >= 28 and r.n_within(5.0) >= 27
    assert r.n_rejected >= r.n_no_needle - 1


@pytest.mark.skipif(not (DATA / "real" / "no-needle" / "truth.json").exists(), reason="data/real not present")
def test_real_frames_without_a_needle():
    # BoneUltrasound_L14_12 (a long straight flank of a bone surface, bright on both sides of
    # a thin crest) is the one taken for a needle
    r = _run("real/no-needle/truth.json")
    assert r.n_no_needle == 22 and r.n_rejected >= 21


def test_a_ransac_line_far_from_the_candidate_is_not_its_axis():
    # the candidate moved one wavelength across its shaft: the only line RANSAC finds in the
    # band is then 1 lambda from where the candidate puts it -- another structure, as far as the
    # axis stage can tell -- and the candidate's own line is the axis; without the check the fit
    # jumps to it (a real needle's axis took a parallel band 7 mm away so, wolzenburg frame 45)
    img = synth.needle_image(angle_deg=35, rng=1).image
    r = locate(img, PIXEL_MM, return_intermediates=True)
    fr, c = r.intermediates.frame, r.intermediates.hypotheses.best
    wf = DEFAULT_SETTINGS.candidates.scales[c.scale]
    gab = gabor_stage(fr, c, width_factor=wf)
    on = fit_axis(fr, c, gab)
    assert not on.from_candidate
    moved = replace(c, start=c.start + gab.lambd * c.normal, end=c.end + gab.lambd * c.normal)
    gab_m = gabor_stage(fr, moved, width_factor=wf)
    kept = fit_axis(fr, moved, gab_m)
    jumped = fit_axis(fr, moved, gab_m, settings=replace(
        DEFAULT_SETTINGS, ransac=RansacSettings(max_offset_wavelengths=float("inf"))))
    assert kept.from_candidate and not jumped.from_candidate
    n = c.normal
    assert abs(float((jumped.line.point - on.line.point) @ n)) < 0.1 * gab.lambd
    assert abs(float((kept.line.point - on.line.point) @ n)) > 0.7 * gab.lambd
    with pytest.raises(ValueError, match="max_offset_wavelengths"):
        RansacSettings(max_offset_wavelengths=0.0)


@pytest.mark.skipif(not (DATA / "real" / "needle" / "truth.json").exists(), reason="data/real not present")
def test_a_real_needle_s_axis_stays_on_its_candidate():
    # wolzenburg frame 45: the candidate lies on the shaft, but RANSAC's best line in the
    # 1.5-wavelength band was a broader parallel band 1 lambda (7 mm) above it; the reference is
    # the hand annotation (data/real/needle/truth.json)
    ann = next(i for i in json.loads((DATA / "real" / "needle" / "truth.json").read_text())["images"]
               if i["image"] == "wolzenburg_frame_45.png")
    img = read_image(DATA / "real" / "needle" / "wolzenburg_frame_45.png")
    px = ann["pixel_mm"]
    on = locate(img, px)
    off = locate(img, px, settings=replace(DEFAULT_SETTINGS,
                                           ransac=RansacSettings(max_offset_wavelengths=float("inf"))))
    err = {k: float(np.hypot(*(r.tip - np.array(ann["tip"])))) * px for k, r in (("on", on), ("off", off))}
    assert on.found and err["on"] <= 1.0 and _err(on.angle_deg, ann["angle_deg"]) <= 2.0
    assert err["off"] > 5.0


@pytest.mark.skipif(not (DATA / "real" / "needle" / "truth.json").exists(), reason="data/real not present")
def test_real_needle_frames():
    # measured when the last change was finished: 5/8 found (the three short shafts of
    # wolzenburg 63/69/74 missed), 4 within 5 deg of the annotation; the convex phantom frame
    # 2.0 deg and 1.6 mm from it, within the annotation's own uncertainty (2 deg, 2.15 mm:
    # the tip is the mean of the source's tracked overlay and the visual end, 12 px apart)
    r = _run("real/needle/truth.json")
    assert r.n_needle == 8 and r.n_detected >= 5 and r.n_within(5.0) >= 4
    convex = next(x for x in r.rows if x.image.endswith("piecezhang_wisonic_c5.png"))
    ann = next(i for i in json.loads((DATA / "real" / "needle" / "truth.json").read_text())["images"]
               if i["image"] == "piecezhang_wisonic_c5.png")["uncertainty"]
    assert convex.found and convex.angle_error_deg <= 1.5 * ann["angle_deg"]
    assert convex.tip_error_mm <= ann["tip_mm"]


# the realistic PyMUST sets (data/realistic, data/generate_realistic.py): guards at the level
# measured when the last change was finished -- (found, within 5 deg, rejected) at least
# (the dev sets' separation is in needleloc/data/score_model.json's meta, checked by test_nl_score)
REALISTIC = {"linear_eval": (13, 11, 5), "convex_eval": (21, 20, 6), "artefacts_eval": (15, 14, 5)}


@pytest.mark.parametrize("name", sorted(REALISTIC))
def test_realistic_sets(name):
    path = DATA / "realistic" / name / "truth.json"
    if not path.exists():
        pytest.skip(f"data/realistic/{name} not present")
    r = _run(f"realistic/{name}/truth.json")
    found, within, rejected = REALISTIC[name]
    assert r.n_errors == 0
    assert r.n_detected >= found and r.n_within(5.0) >= within and r.n_rejected >= rejected


def test_a_near_vertical_line_is_not_a_needle():
    # a screen's ruler (a vertical bright line with ticks) in a dark water-tank frame
    rng = np.random.default_rng(41)
    img = rng.integers(0, 4, (480, 640)).astype(np.uint8)
    img[40:440, 500:504] = 210
    r = locate(img, PIXEL_MM, return_intermediates=True)
    h = r.intermediates.hypotheses
    vert = [i for i, c in enumerate(h.candidates) if min(c.angle_deg % 180, 180 - c.angle_deg % 180) > 80]
    assert vert and all(h.eligible[i] == "too steep" for i in vert) and not r.found
    with pytest.raises(ValueError, match="max_steepness_deg"):
        ScoreSettings(max_steepness_deg=95.0)
