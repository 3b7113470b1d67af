"""needleloc.evaluate: truth files, angle errors, metrics computed by hand for a stand-in locate."""

import json
import math

import cv2
import numpy as np
import pytest

from needleloc.evaluate import (
    EvaluationReport,
    TruthFileError,
    angle_error_deg,
    evaluate,
    load_truth,
)
from needleloc.locate import Localization
from needleloc.reference import source_figures
from needleloc.synth import needle_image, no_needle_image

PIXEL_MM = 0.06


def make_loc(found, angle=None, tip=None, entry=None, score=None, reason="", pixel_mm=None):
    """A Localization as the real locate would build it (stand-in answers)."""
    tip = None if tip is None else np.asarray(tip, float)
    axis = None if tip is None or entry is None else np.array([entry, tip], float)
    return Localization(
        found=found,
        angle_deg=angle,
        axis=axis,
        tip=tip,
        tip_mm=None if tip is None or pixel_mm is None else tip * pixel_mm,
        score=(0.9 if found else 0.1) if score is None else score,
        reason="" if found else (reason or "no line-like structure"),
        theta_deg=None if angle is None else angle + 90.0,
        roi=None,
        pixel_mm=pixel_mm,
        timings_ms={"gabor": 1.0, "tip": 0.5},
        intermediates=None,
    )


# ---------------------------------------------------------------- angle errors
@pytest.mark.parametrize(
    "a, b, err",
    [(179, 1, 2), (1, 179, 2), (30, 33, 3), (0, 90, 90), (10, 190, 0), (-5, 5, 10), (45, 225, 0), (170, 20, 30)],
)
def test_angle_error_deg_cases(a, b, err):
    assert angle_error_deg(a, b) == pytest.approx(err)
    assert isinstance(angle_error_deg(a, b), float)


def test_angle_error_vectorized():
    np.testing.assert_allclose(angle_error_deg([179, 30], [1, 40]), [2, 10])


# ---------------------------------------------------------------- a tiny truth set in tmp_path
def _write(path, img):
    assert cv2.imwrite(str(path), img)


@pytest.fixture()
def truth_set(tmp_path):
    """4 needle images, 2 no-needle images, 1 missing file; pixel [0, 0] of each frame holds its id."""
    specs = [(30.0, (400.0, 300.0)), (150.0, (240.0, 280.0)), (20.0, (350.0, 240.0)), (45.0, (380.0, 260.0))]
    records, answers = [], {}
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for k, (ang, tip) in enumerate(specs):
        s = needle_image((480, 640), ang, tip, rng=k)
        img = s.image.copy()
        img[0, 0] = k
        _write(imgs / f"n{k}.png", img)
        records.append(
            {
                "image": f"imgs/n{k}.png",
                "needle": True,
                "entry": s.truth.entry.tolist(),
                "tip": s.truth.tip.tolist(),
                "tip_mm": (s.truth.tip * PIXEL_MM).tolist(),
                "angle_deg": s.truth.angle_deg,
                "medium": "agar",
            }
        )
    for k in (10, 11):
        img = no_needle_image((480, 640), rng=k).image.copy()
        img[0, 0] = k
        _write(tmp_path / f"e{k}.png", img)
        records.append({"image": f"e{k}.png", "needle": False, "medium": "water"})
    records.append({"image": "missing.png", "needle": False, "medium": "water"})
    truth = tmp_path / "truth.json"
    truth.write_text(json.dumps({"pixel_mm": PIXEL_MM, "images": records}))
    t = [r for r in records if r["needle"]]
    # stand-in answers, errors chosen by hand:
    #   n0: angle 30 -> 33 (3 deg), tip + (3, 4)  -> 5 px
    #   n1: angle 150 -> 146 (4 deg), tip + (-6, 8) -> 10 px
    #   n2: angle 20 -> 22 (2 deg), tip exact -> 0 px
    #   n3: not found
    #   e10: correctly rejected; e11: a false positive at 90 deg
    answers[0] = make_loc(True, 33.0, np.add(t[0]["tip"], [3, 4]), t[0]["entry"])
    answers[1] = make_loc(True, 146.0, np.add(t[1]["tip"], [-6, 8]), t[1]["entry"])
    answers[2] = make_loc(True, 22.0, t[2]["tip"], t[2]["entry"])
    answers[3] = make_loc(False)
    answers[10] = make_loc(False, reason="no line-like structure")
    answers[11] = make_loc(True, 90.0, [100.0, 100.0], [100.0, 0.0])
    calls = []

    def fake_locate(image, pixel_mm=None, **kw):
        calls.append(pixel_mm)
        assert image.dtype == np.uint8 and image.ndim == 2
        return answers[int(image[0, 0])]

    return truth, fake_locate, calls


def test_evaluate_metrics_by_hand(truth_set):
    truth, fake, calls = truth_set
    seen = []
    rep = evaluate(truth, locate_fn=fake, progress=lambda i, n, name: seen.append((i, n, name)))
    assert isinstance(rep, EvaluationReport)
    assert calls == [PIXEL_MM] * 6  # pixel_mm from the file; the missing image is never located
    assert [s[0] for s in seen] == list(range(1, 8)) and {s[1] for s in seen} == {7}
    assert rep.n_images == 7 and rep.n_errors == 1
    assert rep.n_needle == 4 and rep.n_detected == 3 and rep.detection_rate == pytest.approx(0.75)
    assert rep.angle_rms_deg == pytest.approx(math.sqrt((9 + 16 + 4) / 3))
    assert rep.angle_median_deg == pytest.approx(3.0)
    assert rep.tip_rms_px == pytest.approx(math.sqrt((25 + 100 + 0) / 3))
    assert rep.tip_median_px == pytest.approx(5.0)
    assert rep.tip_rms_mm == pytest.approx(math.sqrt((25 + 100) / 3) * PIXEL_MM)
    assert rep.tip_median_mm == pytest.approx(0.3)
    assert rep.n_no_needle == 2 and rep.n_rejected == 1 and rep.rejection_rate == pytest.approx(0.5)
    rows = {r.image: r for r in rep.rows}
    assert rows["missing.png"].error and "no such file" in rows["missing.png"].error
    assert rows["missing.png"].found is None
    assert rows["imgs/n0.png"].angle_error_deg == pytest.approx(3.0)
    assert rows["imgs/n1.png"].tip_error_mm == pytest.approx(0.6)
    assert rows["imgs/n3.png"].found is False and rows["imgs/n3.png"].angle_error_deg is None
    assert rows["e11.png"].found is True and rows["e11.png"].tip_error_px is None  # no truth tip
    assert all(r.time_ms is not None and r.time_ms >= 0 for r in rep.rows if r.error is None)


def test_evaluate_pixel_mm_override_and_outputs(truth_set):
    truth, fake, calls = truth_set
    rep = evaluate(truth, pixel_mm=0.1, locate_fn=fake)
    assert calls == [0.1] * 6
    assert rep.tip_median_mm == pytest.approx(0.5)  # 5 px * 0.1 mm
    df = rep.to_frame()
    assert len(df) == 7
    for col in ("image", "medium", "needle", "found", "angle_error_deg", "tip_error_px", "tip_error_mm",
                "score", "time_ms", "error"):
        assert col in df.columns
    assert df.loc[df.image == "missing.png", "error"].notna().all()
    text = rep.summary()
    src = source_figures()
    for s in ("detection rate", "3/4", "75.0 %", "RMS 3.11, median 3.00", "1/2",
              f"{src['angle_rms_deg']} deg on {src['angle_n_images']} images",
              f"{src['tip_rms_mm']} mm on {src['tip_n_images']} images", "unreadable"):
        assert s in text, s
    d = rep.to_dict()
    json.dumps(d)  # JSON-ready
    assert d["summary"]["n_detected"] == 3 and len(d["images"]) == 7


def test_evaluate_without_pixel_mm(tmp_path):
    img = needle_image((480, 640), 40.0, rng=0)
    _write(tmp_path / "a.png", img.image)
    (tmp_path / "t.json").write_text(
        json.dumps({"images": [{"image": "a.png", "needle": True, "tip": img.truth.tip.tolist(), "angle_deg": 40.0}]})
    )
    rep = evaluate(tmp_path / "t.json", locate_fn=lambda im, pixel_mm=None: make_loc(True, 41.0, img.truth.tip + [0, 2]))
    assert rep.pixel_mm is None and rep.tip_rms_mm is None and rep.tip_rms_px == pytest.approx(2.0)
    assert "n/a" in rep.summary()


# ---------------------------------------------------------------- load_truth
def test_load_truth_resolves_paths_and_derives_angle(tmp_path):
    (tmp_path / "sub").mkdir()
    doc = {
        "pixel_mm": 0.06,
        "images": [
            {"image": "sub/a.png", "needle": True, "entry": [0, 0], "tip": [100, 100]},
            {"image": "/abs/b.png", "needle": False},
        ],
    }
    p = tmp_path / "t.json"
    p.write_text(json.dumps(doc))
    ts = load_truth(p)
    assert ts.pixel_mm == 0.06 and len(ts) == 2
    a, b = ts.images
    assert a.path == tmp_path / "sub" / "a.png" and str(b.path) == "/abs/b.png"
    assert a.angle_deg == pytest.approx(45.0)  # atan2(100, 100)
    np.testing.assert_array_equal(a.axis, [[0, 0], [100, 100]])
    assert b.tip is None and b.angle_deg is None


@pytest.mark.parametrize(
    "content, words",
    [
        ("not json", "not valid JSON"),
        ("[1, 2]", "top level"),
        ('{"pixel_mm": 0.06}', "'images' list"),
        ('{"images": [3]}', r"images\[0\]: must be an object"),
        ('{"images": [{"needle": true}]}', r"images\[0\]: needs an 'image'"),
        ('{"images": [{"image": "a.png", "needle": "yes"}]}', "'needle' must be true or false"),
        ('{"images": [{"image": "a.png", "needle": true, "angle_deg": 30}]}', "needs 'tip'"),
        ('{"images": [{"image": "a.png", "needle": true, "tip": [1]}]}', "'tip' must be two finite numbers"),
        ('{"images": [{"image": "a.png", "needle": true, "tip": [1, 2]}]}', "'angle_deg' or 'entry'"),
        ('{"images": [{"image": "a.png", "needle": true, "tip": [1, 2], "angle_deg": "x"}]}', "'angle_deg' must be"),
        ('{"pixel_mm": -1, "images": []}', "'pixel_mm' must be a positive number"),
        ('{"images": [{"image": "a.png", "needle": true, "tip": [1, 2], "entry": [1, 2]}]}', "entry' equals 'tip'"),
    ],
)
def test_load_truth_malformed(tmp_path, content, words):
    p = tmp_path / "bad.json"
    p.write_text(content)
    with pytest.raises(TruthFileError, match=words) as ei:
        load_truth(p)
    assert "bad.json" in str(ei.value)


def test_load_truth_missing_file(tmp_path):
    with pytest.raises(TruthFileError, match="no such truth file"):
        load_truth(tmp_path / "none.json")
    with pytest.raises(TruthFileError, match="not a file"):
        load_truth(tmp_path)
