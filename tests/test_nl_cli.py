"""needleloc CLI: JSON schemas, exit codes, bad files in a batch, overlays, evaluate, bench, --help.

The localizer is replaced by a stand-in (``cli._locate``) whose answers are
known, so these tests check the command layer; one end-to-end test at the
bottom runs the real ``needleloc.locate`` through ``python -m needleloc.cli``.
"""

import io
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from needleloc import cli
from needleloc.locate import Localization
from needleloc.synth import needle_image
from needleloc.reference import source_figures, source_timings_ms


def fake_locate(image, pixel_mm=None, entry=None, **kw):
    """Stand-in: a needle when pixel [0, 0] is odd (tip from pixels [0, 1] and [0, 2]), else none."""
    if image[0, 0] % 2 == 0:
        return Localization(False, None, None, None, None, 0.2, "no line-like structure", None, None,
                            pixel_mm, {"gabor": 2.0, "axis": 1.0}, None)
    tip = np.array([float(image[0, 1]), float(image[0, 2])])
    entry_pt = np.array([0.0, 0.0]) if entry != "right" else np.array([image.shape[1] - 1.0, 0.0])
    d = tip - entry_pt
    ang = float(np.degrees(np.arctan2(d[1], d[0])) % 180)
    roi = np.array([[tip[0] - 10, tip[1] - 5], [tip[0] + 10, tip[1] - 5], [tip[0] + 10, tip[1] + 5],
                    [tip[0] - 10, tip[1] + 5]])
    return Localization(True, ang, np.array([entry_pt, tip]), tip, None if pixel_mm is None else tip * pixel_mm,
                        0.9, "", ang + 90, roi, pixel_mm, {"gabor": 2.0, "axis": 1.0, "tip": 0.5}, None)


@pytest.fixture()
def stand_in(monkeypatch):
    monkeypatch.setattr(cli, "_locate", fake_locate)


def _img(found: bool, tip=(100, 80), k=0):
    img = needle_image((120, 160), 35.0, rng=k).image.copy()
    img[0, 0] = 1 if found else 2
    img[0, 1], img[0, 2] = tip
    return img


@pytest.fixture()
def images(tmp_path):
    paths = []
    for k, (found, tip) in enumerate([(True, (100, 80)), (False, (0, 0)), (True, (50, 60))]):
        p = tmp_path / f"frame{k}.png"
        assert cv2.imwrite(str(p), _img(found, tip, k))
        paths.append(str(p))
    return paths


def run(argv, capsys):
    code = cli.main(argv)
    out, err = capsys.readouterr()
    return code, out, err


LOCATE_KEYS = {"image", "found", "angle_deg", "axis", "tip", "tip_mm", "score", "reason", "time_ms"}


def _check_locate_schema(rec):
    assert set(rec) == LOCATE_KEYS
    assert isinstance(rec["image"], str) and isinstance(rec["found"], bool)
    assert isinstance(rec["score"], float) and isinstance(rec["time_ms"], float) and rec["time_ms"] >= 0
    assert isinstance(rec["reason"], str)
    if rec["found"]:
        assert isinstance(rec["angle_deg"], float) and 0 <= rec["angle_deg"] < 180
        assert len(rec["axis"]) == 2 and all(len(p) == 2 and all(isinstance(v, float) for v in p) for p in rec["axis"])
        assert len(rec["tip"]) == 2 and all(isinstance(v, float) for v in rec["tip"])
        assert rec["axis"][1] == rec["tip"]
    else:
        assert rec["angle_deg"] is None and rec["axis"] is None and rec["tip"] is None and rec["reason"]


# ---------------------------------------------------------------- locate
def test_locate_json_schema_and_values(stand_in, images, capsys):
    code, out, err = run(["locate", *images, "--json", "--pixel-mm", "0.06"], capsys)
    assert code == 0
    recs = [json.loads(line) for line in out.splitlines()]
    assert [r["image"] for r in recs] == images
    for r in recs:
        _check_locate_schema(r)
    assert [r["found"] for r in recs] == [True, False, True]
    assert recs[0]["tip"] == [100.0, 80.0] and recs[0]["axis"] == [[0.0, 0.0], [100.0, 80.0]]
    assert recs[0]["tip_mm"] == pytest.approx([6.0, 4.8])
    assert recs[0]["angle_deg"] == pytest.approx(np.degrees(np.arctan2(80, 100)))
    assert recs[1]["tip_mm"] is None and recs[1]["reason"] == "no line-like structure"
    assert err == ""  # no progress bar: 3 images and stderr is not a tty


def test_locate_entry_and_no_pixel_mm(stand_in, images, capsys):
    code, out, _ = run(["locate", images[0], "--json", "--entry", "right"], capsys)
    rec = json.loads(out)
    assert code == 0 and rec["axis"][0] == [159.0, 0.0] and rec["tip_mm"] is None
    assert rec["angle_deg"] == pytest.approx(np.degrees(np.arctan2(80, 100 - 159)) % 180)


def test_locate_human_lines(stand_in, images, capsys):
    code, out, _ = run(["locate", *images, "--pixel-mm", "0.06"], capsys)
    lines = out.splitlines()
    assert code == 0 and len(lines) == 3
    assert lines[0].startswith(images[0]) and "found" in lines[0] and "angle  38.66 deg" in lines[0]
    assert "tip (100.0, 80.0) px = (6.00, 4.80) mm" in lines[0] and "score 0.90" in lines[0] and "ms" in lines[0]
    assert "no needle (no line-like structure)" in lines[1]


def test_bad_file_in_batch(stand_in, images, tmp_path, capsys):
    junk = tmp_path / "junk.png"
    junk.write_text("not an image")
    batch = [images[0], str(junk), str(tmp_path / "missing.png"), images[2]]
    code, out, _ = run(["locate", *batch, "--json"], capsys)
    assert code == 1
    recs = [json.loads(line) for line in out.splitlines()]
    assert [r["image"] for r in recs] == batch
    _check_locate_schema(recs[0])
    _check_locate_schema(recs[3])  # processed after the failures
    for r in recs[1:3]:
        assert set(r) == {"image", "found", "error"} and r["found"] is False and isinstance(r["error"], str)
    assert "not an image OpenCV can decode" in recs[1]["error"] and "no such file" in recs[2]["error"]
    code, out, _ = run(["locate", str(junk)], capsys)
    assert code == 1 and "ERROR" in out and "junk.png" in out


def test_a_folder_is_its_frames_in_natural_order(stand_in, tmp_path, capsys):
    d = tmp_path / "cine"
    d.mkdir()
    for k in (10, 2, 1):
        assert cv2.imwrite(str(d / f"frame_{k}.png"), _img(True, (20 + k, 30), k))
    (d / "notes.txt").write_text("not a frame")
    (d / "sub").mkdir()
    assert cv2.imwrite(str(d / "sub" / "frame_0.png"), _img(True))     # sub-folders are not read
    empty = tmp_path / "empty"
    empty.mkdir()
    code, out, _ = run(["locate", str(d), str(empty), "--json"], capsys)
    recs = [json.loads(line) for line in out.splitlines()]
    assert [Path(r["image"]).name for r in recs[:3]] == ["frame_1.png", "frame_2.png", "frame_10.png"]
    assert [r["tip"][0] for r in recs[:3]] == [21.0, 22.0, 30.0]
    # a folder without frames is reported like a bad file, and the batch ends with exit 1
    assert code == 1 and recs[3]["image"] == str(empty) and "without image or DICOM files" in recs[3]["error"]
    code, out, err = run(["bench", str(empty), "--json"], capsys)
    assert code == 1 and "without image or DICOM files" in err


def test_locate_exception_becomes_error_row(monkeypatch, images, capsys):
    def boom(image, **kw):
        raise RuntimeError("kernel exploded")

    monkeypatch.setattr(cli, "_locate", boom)
    code, out, _ = run(["locate", images[0], "--json"], capsys)
    assert code == 1 and json.loads(out)["error"] == "RuntimeError: kernel exploded"


def test_overlays_written(stand_in, images, tmp_path, capsys):
    out_dir = tmp_path / "ov" / "deep"
    code, _, _ = run(["locate", *images, "--save-overlay", str(out_dir), "--json"], capsys)
    assert code == 0
    for p, found in zip(images, (True, False, True)):
        f = out_dir / f"{Path(p).stem}_overlay.png"
        ov = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        assert ov is not None and ov.shape[1:] == (160, 3) and ov.shape[0] > 120  # caption band below
        grey = cv2.imread(p, cv2.IMREAD_GRAYSCALE)
        # the needle is drawn over a found frame; a frame without one stays as it was
        assert np.array_equal(ov[:120, :, 0], grey) != found


@pytest.mark.parametrize(
    "argv",
    [
        ["locate"],
        ["locate", "a.png", "--entry", "up"],
        ["locate", "a.png", "--pixel-mm", "-1"],
        ["locate", "a.png", "--pixel-mm", "abc"],
        ["bench", "--repeat", "0"],
        ["frobnicate"],
        [],
    ],
)
def test_usage_errors_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as ei:
        cli.main(argv)
    assert ei.value.code == 2
    assert "usage:" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [["--help"], ["locate", "--help"], ["evaluate", "--help"], ["bench", "--help"]])
def test_help(argv, capsys):
    with pytest.raises(SystemExit) as ei:
        cli.main(argv)
    assert ei.value.code == 0
    out = capsys.readouterr().out
    assert "usage: needleloc" in out
    if argv == ["--help"]:
        assert all(c in out for c in ("locate", "evaluate", "bench"))
    else:
        assert "--json" in out


# ---------------------------------------------------------------- progress bar
class _TTY(io.StringIO):
    def isatty(self):
        return True


def test_progress_bar_only_for_long_batches_on_a_tty(stand_in, tmp_path, monkeypatch, capsys):
    paths = []
    for k in range(7):
        p = tmp_path / f"f{k}.png"
        cv2.imwrite(str(p), _img(k % 2 == 1, (20 + k, 30), k))
        paths.append(str(p))
    tty = _TTY()
    monkeypatch.setattr(sys, "stderr", tty)
    assert cli.main(["locate", *paths, "--json"]) == 0
    bar = tty.getvalue()
    assert "7/7" in bar and "[" in bar and "#" in bar
    assert len(capsys.readouterr().out.splitlines()) == 7  # rows on stdout, bar on stderr only
    tty2 = _TTY()
    monkeypatch.setattr(sys, "stderr", tty2)
    assert cli.main(["locate", *paths, "--json", "--quiet"]) == 0
    assert tty2.getvalue() == ""
    tty3 = _TTY()
    monkeypatch.setattr(sys, "stderr", tty3)
    assert cli.main(["locate", *paths[:5], "--json"]) == 0  # 5 images: no bar
    assert tty3.getvalue() == ""


def test_progress_disabled_when_not_a_tty():
    s = io.StringIO()
    p = cli._Progress(50, stream=s)
    p.update(10, "x")
    p.close()
    assert not p.enabled and s.getvalue() == ""


# ---------------------------------------------------------------- evaluate
@pytest.fixture()
def truth_file(tmp_path):
    recs = []
    for k, (tip, answer) in enumerate([((100, 80), (103, 84)), ((50, 60), (50, 60))]):
        # truth tip `tip`; the stand-in answers `answer` (read from pixels) and entry (0, 0)
        p = tmp_path / f"n{k}.png"
        cv2.imwrite(str(p), _img(True, answer, k))
        ang = float(np.degrees(np.arctan2(tip[1], tip[0])))
        recs.append({"image": p.name, "needle": True, "tip": list(tip), "entry": [0, 0], "angle_deg": ang,
                     "medium": "agar"})
    p = tmp_path / "e.png"
    cv2.imwrite(str(p), np.full((120, 160), 2, np.uint8))  # even pixel [0, 0]: stand-in finds nothing
    recs.append({"image": "e.png", "needle": False})
    recs.append({"image": "gone.png", "needle": False})
    t = tmp_path / "truth.json"
    t.write_text(json.dumps({"pixel_mm": 0.06, "images": recs}))
    return t


def test_evaluate_json(stand_in, truth_file, capsys):
    code, out, _ = run(["evaluate", str(truth_file), "--json"], capsys)
    assert code == 0
    d = json.loads(out)
    assert set(d) == {"truth", "summary", "source", "images"}
    s = d["summary"]
    for key in ("detection_rate", "angle_rms_deg", "angle_median_deg", "tip_rms_px", "tip_median_px",
                "tip_rms_mm", "tip_median_mm", "n_rejected", "n_no_needle", "n_errors"):
        assert key in s
    assert s["detection_rate"] == 1.0 and s["n_rejected"] == 1 and s["n_no_needle"] == 1 and s["n_errors"] == 1
    # tip errors by hand: (3, 4) -> 5 px and 0 px; RMS sqrt(25 / 2), median 2.5
    assert s["tip_rms_px"] == pytest.approx((25 / 2) ** 0.5) and s["tip_median_px"] == pytest.approx(2.5)
    assert s["tip_rms_mm"] == pytest.approx((25 / 2) ** 0.5 * 0.06)
    # angle: answer atan2(84, 103) vs truth atan2(80, 100), and 0 for the second image
    e0 = abs(np.degrees(np.arctan2(84, 103)) - np.degrees(np.arctan2(80, 100)))
    assert s["angle_rms_deg"] == pytest.approx((e0**2 / 2) ** 0.5)
    src = source_figures()
    assert d["source"]["angle_rms_deg"] == src["angle_rms_deg"] and d["source"]["tip_rms_mm"] == src["tip_rms_mm"]
    assert len(d["images"]) == 4 and "no such file" in d["images"][3]["error"]


def test_evaluate_human_and_pixel_mm(stand_in, truth_file, capsys):
    code, out, _ = run(["evaluate", str(truth_file), "--pixel-mm", "0.1"], capsys)
    assert code == 0
    assert "detection rate:          2/2" in out and "no-needle rejected:      1/1" in out
    assert "at 0.1 mm/px" in out and "RMS 0.35, median 0.25" in out  # 3.54 px and 2.5 px at 0.1 mm
    assert f"{source_figures()['angle_rms_deg']} deg on {source_figures()['angle_n_images']} images" in out


def test_evaluate_takes_the_sets_folder(stand_in, truth_file, tmp_path, capsys):
    code, out, _ = run(["evaluate", str(truth_file.parent), "--json"], capsys)
    assert code == 0 and json.loads(out)["truth"] == str(truth_file)
    empty = tmp_path / "no_truth"
    empty.mkdir()
    code, out, err = run(["evaluate", str(empty)], capsys)
    assert code == 2 and "a folder without a truth.json" in err and out == ""


def test_evaluate_bad_truth_file_exit_2(tmp_path, capsys):
    p = tmp_path / "t.json"
    p.write_text("{")
    code, out, err = run(["evaluate", str(p)], capsys)
    assert code == 2 and "not valid JSON" in err and out == ""


# ---------------------------------------------------------------- bench
STAT_KEYS = {"mean_ms", "std_ms", "median_ms", "min_ms", "n"}


def _check_bench_schema(d, frames, repeat):
    assert set(d) == {"source", "frames", "repeat", "image_shape", "stages", "total", "budget",
                      "threads", "source_timings_ms", "timing", "per_frame_ms"}
    assert d["frames"] == frames and d["repeat"] == repeat
    # the toolkit's one per-frame time: warm, per frame, median
    assert d["timing"].startswith("warm (after a warm-up pass), per frame, median")
    assert d["per_frame_ms"] == {"locate": d["total"]["median_ms"]}
    for st in list(d["stages"].values()) + [d["total"]]:
        assert set(st) == STAT_KEYS and isinstance(st["mean_ms"], float)
        assert st["min_ms"] <= st["median_ms"] and st["min_ms"] <= st["mean_ms"]
    assert d["total"]["n"] == frames * repeat
    seq_mean, seq_std = source_timings_ms()["frame_sequential"]
    assert d["source_timings_ms"]["frame_sequential"] == {"mean_ms": seq_mean, "std_ms": seq_std}
    # the reference budget, measured on the same frames: one Gabor convolution + one median
    b = d["budget"]
    assert set(b) == {"gabor_filter", "median_blur", "total", "ratio", "ratio_median"}
    for k in ("gabor_filter", "median_blur", "total"):
        assert set(b[k]) == STAT_KEYS and b[k]["n"] == frames * repeat and b[k]["min_ms"] > 0
    assert b["total"]["mean_ms"] == pytest.approx(b["gabor_filter"]["mean_ms"] + b["median_blur"]["mean_ms"])
    assert b["ratio"] == pytest.approx(d["total"]["mean_ms"] / b["total"]["mean_ms"])
    assert b["ratio_median"] == pytest.approx(d["total"]["median_ms"] / b["total"]["median_ms"])
    assert isinstance(d["threads"], int) and d["threads"] >= 1


def test_bench_json_on_files(stand_in, images, capsys):
    code, out, _ = run(["bench", *images, "--repeat", "2", "--json"], capsys)
    assert code == 0
    d = json.loads(out)
    _check_bench_schema(d, 3, 2)
    assert d["source"] == "files" and d["image_shape"] == [120, 160]
    # stage statistics: the stand-in reports gabor = 2 ms every time
    assert d["stages"]["gabor"] == {"mean_ms": 2.0, "std_ms": 0.0, "median_ms": 2.0, "min_ms": 2.0, "n": 6}
    assert d["stages"]["tip"]["n"] == 4  # only the 2 found frames x 2 repeats have a tip stage


def test_bench_synthetic_when_no_samples(stand_in, monkeypatch, capsys):
    monkeypatch.setattr(cli, "_default_samples", lambda: [])
    code, out, _ = run(["bench", "--repeat", "1", "--json"], capsys)
    assert code == 0
    d = json.loads(out)
    _check_bench_schema(d, 8, 1)
    assert d["source"].startswith("synthetic") and d["image_shape"] == [480, 640]
    code, out, _ = run(["bench", "--repeat", "1"], capsys)
    assert code == 0 and "total per frame" in out and "gabor" in out \
        and f"{source_timings_ms()['frame_sequential'][0]:.2f}" in out
    assert "reference budget" in out and "total / budget = " in out and "cv2.getNumThreads() = " in out


def test_bench_threads_option_sets_and_restores(stand_in, images, capsys):
    import cv2

    before = cv2.getNumThreads()
    seen = []
    real = cli._locate

    def spy(img, **kw):
        seen.append(cv2.getNumThreads())
        return real(img, **kw)

    cli._locate = spy
    try:
        code, out, _ = run(["bench", images[0], "--repeat", "1", "--threads", "1", "--json"], capsys)
    finally:
        cli._locate = real
    assert code == 0 and json.loads(out)["threads"] == 1
    assert seen and set(seen) == {1}                  # locate ran single-threaded
    assert cv2.getNumThreads() == before              # and the setting was restored
    with pytest.raises(SystemExit) as ei:
        cli.main(["bench", images[0], "--threads", "-1"])
    assert ei.value.code == 2 and "must be >= 0" in capsys.readouterr().err


def test_bench_bad_file(stand_in, images, tmp_path, capsys):
    code, out, err = run(["bench", images[0], str(tmp_path / "nope.png"), "--json"], capsys)
    assert code == 1 and "nope.png: no such file" in err and json.loads(out)["frames"] == 1
    code, out, err = run(["bench", str(tmp_path / "nope.png")], capsys)
    assert code == 1 and out == ""


# ---------------------------------------------------------------- overlay drawing
def test_draw_overlay_colours_where_expected():
    from needleloc.overlay import COLORS, draw_overlay

    img = np.full((200, 300), 60, np.uint8)
    img[0, 0] = 1
    img[0, 1], img[0, 2] = 150, 120
    res = fake_locate(img)  # axis (0, 0) -> (150, 120), ROI 20 x 10 around the tip
    truth = {"entry": [0.0, 199.0], "tip": [250.0, 40.0]}
    ov = draw_overlay(img, res, truth=truth, legend=False)
    assert ov.shape == (200, 300, 3) and ov.dtype == np.uint8
    def near(p, colour):  # anti-aliased lines blend a little with the grey background
        return np.abs(p.astype(int) - colour).max() <= 40

    # a point half-way along the detected axis is green; the tip cross is red
    assert near(ov[60, 75], COLORS["axis"])
    assert near(ov[120, 153], COLORS["tip"]) and near(ov[117, 150], COLORS["tip"])
    # the ROI bottom edge (y = tip + 5) beyond the tip is amber
    assert near(ov[125, 158], COLORS["roi"])
    # the truth line from (0, 199) to (250, 40) at x = 100 -> y = 135.4 is magenta
    assert any(near(p, COLORS["truth"]) for p in ov[133:138, 100])
    # the truth tip square (around (250, 40)) and no detection colour there
    assert any(near(p, COLORS["truth"]) for p in ov[30:50, 244])
    # far from everything the grey image is untouched
    assert tuple(ov[190, 290]) == (60, 60, 60)


def test_draw_overlay_not_found_and_legend():
    from needleloc.overlay import draw_overlay

    img = np.full((200, 300), 60, np.uint8)
    res = fake_locate(img)  # even pixel: not found
    plain = draw_overlay(img, res, legend=False)
    assert np.all(plain == 60)  # nothing to draw
    with_legend = draw_overlay(img, res)
    assert with_legend.shape[0] > 200 and np.all(with_legend[:200] == 60)  # caption below, image untouched
    assert (with_legend[200:] != with_legend[200, 0]).any()  # the caption's text
    assert np.all(draw_overlay(img, None, legend=False) == 60)


# ---------------------------------------------------------------- end to end with the real locate
def test_end_to_end_real_locate_subprocess(tmp_path):
    s = needle_image((480, 640), 35.0, speckle="sparse", rng=11)
    good = tmp_path / "needle.png"
    cv2.imwrite(str(good), s.image)
    missing = tmp_path / "missing.png"
    proc = subprocess.run(
        [sys.executable, "-m", "needleloc.cli", "locate", str(good), str(missing), "--json", "--pixel-mm", "0.06",
         "--save-overlay", str(tmp_path / "ov")],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 1, proc.stderr
    rec, err = (json.loads(line) for line in proc.stdout.splitlines())
    _check_locate_schema(rec)
    assert rec["found"] is True
    assert abs(rec["angle_deg"] - 35.0) < 3.0  # a clean synthetic needle; accuracy is tested in test_nl_locate
    assert rec["tip_mm"] == pytest.approx([v * 0.06 for v in rec["tip"]], abs=1e-3)
    assert "no such file" in err["error"]
    assert (tmp_path / "ov" / "needle_overlay.png").is_file()


def test_evaluate_default_locate_runs(tmp_path):
    from needleloc.evaluate import evaluate

    s = needle_image((480, 640), 140.0, rng=12)
    cv2.imwrite(str(tmp_path / "a.png"), s.image)
    (tmp_path / "t.json").write_text(json.dumps({"pixel_mm": 0.06, "images": [
        {"image": "a.png", "needle": True, "tip": s.truth.tip.tolist(), "angle_deg": s.truth.angle_deg}]}))
    rep = evaluate(tmp_path / "t.json")  # the real needleloc.locate.locate
    assert rep.n_needle == 1 and rep.rows[0].error is None and rep.rows[0].score is not None
