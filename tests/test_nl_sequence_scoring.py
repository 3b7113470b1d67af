"""Scoring a track against a sequence truth file: ``score_track`` by hand, ``needleloc evaluate
TRUTH.json`` on a sequence, ``needleloc track --truth/--save-overlay/--gif`` (issue 13)."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from needleloc.cli import main
from needleloc.evaluate import SEQUENCE_TARGETS, is_sequence_truth, score_track
from needleloc.sequence import synthetic_sequence
from needleloc.track import TrackRecord

PIXEL_MM = 0.06


def _rec(k, tip, found=True, measured=None):
    tip = None if tip is None else np.asarray(tip, float)
    return TrackRecord(frame=k, t_s=k / 10, found=found, measured=tip if measured is None else measured,
                       tip=tip, tip_mm=None, gated=False, score=0.9,
                       decision="accepted" if found else "coasting")


def _truth(n_pre, n):
    """A truth dict as load_sequence returns it: n_pre frames without needle, then n with one."""
    tips = np.full((n_pre + n, 2), np.nan)
    tips[n_pre:] = [[100.0 + 10 * k, 50.0] for k in range(n)]
    needle = np.arange(n_pre + n) >= n_pre
    ins = np.where(needle, (np.arange(n_pre + n) - n_pre + 1) * 0.6, np.nan)
    return dict(tips=tips, needle=needle, visible=needle.copy(), inserted_mm=ins, pixel_mm=PIXEL_MM,
                fps=10.0, paths=[], frames=[])


def test_score_track_by_hand():
    t = _truth(2, 6)
    # no tip before frame 3 (the needle's first frame is 2); then errors of 0, 3, 4, 0, 12 px
    offs = {3: (0, 0), 4: (3, 0), 5: (0, 4), 6: (0, 0), 7: (12, 0)}
    recs = [_rec(0, None, False), _rec(1, [5.0, 5.0], False), _rec(2, None, False)]
    recs += [_rec(k, t["tips"][k] + offs[k]) for k in range(3, 8)]
    rep = score_track(recs, t, measure="locate")
    px = PIXEL_MM
    assert rep.first_detection == 3 and rep.first_needle == 2
    assert rep.first_detection_shaft_mm == pytest.approx(1.2)
    errs = np.array([0, 3, 4, 0, 12]) * px
    assert rep.rms_mm == pytest.approx(np.sqrt(np.mean(errs ** 2)))
    assert rep.max_mm == pytest.approx(12 * px)
    assert rep.n_false == 1                          # frame 1 has a tip and no needle
    m = rep.metrics()
    assert m["n_scored"] == 5 and m["meets_targets"] == {"rms_mm": True, "max_mm": True,
                                                          "first_detection": True}
    assert m["targets"] == SEQUENCE_TARGETS and "fallback" in m
    # a frame from the first detection on without a filtered tip counts as unscored, not 0
    recs[5] = _rec(5, None, False)
    assert score_track(recs, t).metrics()["n_scored_without_tip"] == 1
    json.dumps(rep.to_dict())


@pytest.fixture(scope="module")
def seq_dir(tmp_path_factory):
    """Six frames of a synthetic insertion (2 without needle) with a sequence truth file."""
    d = tmp_path_factory.mktemp("seq")
    ins = np.concatenate([np.zeros(2), 200 + 8.0 * np.arange(4)])
    s = synthetic_sequence(ins, angle_deg=35, rng=5, fps=10.0)
    frames = []
    for k, img in enumerate(s.frames):
        name = f"frame_{k:03d}.png"
        cv2.imwrite(str(d / name), img)
        has = bool(s.has_needle[k])
        frames.append(dict(frame=k, image=name, needle=has, visible=bool(s.visible[k]),
                           tip=[float(v) for v in s.tips[k]] if has else None,
                           inserted_mm=float(ins[k]) * PIXEL_MM if has else None))
    (d / "truth.json").write_text(json.dumps(dict(fps=10.0, pixel_mm=PIXEL_MM, angle_deg=35.0,
                                                  frames=frames)))
    return d, s


def test_evaluate_scores_a_sequence_truth_file(seq_dir, capsys):
    d, s = seq_dir
    assert is_sequence_truth(d / "truth.json")
    assert main(["evaluate", str(d / "truth.json"), "--json", "--quiet"]) == 0
    out = json.loads(capsys.readouterr().out)
    m = out["summary"]
    assert m["n_frames"] == 6 and m["n_needle"] == 4 and m["first_needle"] == 2
    assert m["first_detection"] == 2 and m["n_false"] == 0
    assert m["rms_mm"] < 0.5 and m["max_mm"] < 1.5
    rows = out["frames"]
    assert [r["frame"] for r in rows] == list(range(6))
    k = 4
    assert rows[k]["error_mm"] == pytest.approx(
        float(np.hypot(*(np.array(rows[k]["tip"]) - s.tips[k]))) * PIXEL_MM, abs=1e-9)
    assert main(["evaluate", str(d / "truth.json"), "--quiet"]) == 0
    assert "first detection:        frame 2" in capsys.readouterr().out


def test_track_truth_overlay_and_gif(seq_dir, tmp_path, capsys):
    d, s = seq_dir
    files = sorted(str(p) for p in Path(d).glob("frame_*.png"))
    ov, gif = tmp_path / "ov", tmp_path / "t.gif"
    assert main(["track", *files, "--truth", str(d / "truth.json"), "--json",
                 "--save-overlay", str(ov), "--gif", str(gif)]) == 0
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.strip()]
    frames, summary = lines[:-1], lines[-1]["summary"]
    assert len(frames) == 6 and summary["n_frames"] == 6 and summary["first_detection"] == 2
    np.testing.assert_allclose([r["t_s"] for r in frames], np.arange(6) / 10.0)   # the truth's fps
    for r in frames[2:]:
        assert r["true_tip"] == pytest.approx(list(s.tips[r["frame"]]), abs=1e-3)
        assert r["error_mm"] == pytest.approx(
            float(np.hypot(*(np.array(r["tip"]) - s.tips[r["frame"]]))) * PIXEL_MM, abs=2e-3)
    assert frames[0]["true_tip"] is None and frames[0]["error_mm"] is None
    pics = sorted(ov.glob("*_track.png"))
    assert [p.name for p in pics] == [f"{k:04d}_track.png" for k in range(6)]
    h, w = s.frames[0].shape
    assert cv2.imread(str(pics[3])).shape == (h, w, 3)              # full resolution
    im = Image.open(gif)
    assert im.size == (w, h) and im.n_frames == 6
    # the human summary names the truth file it scored against
    assert main(["track", *files, "--truth", str(d / "truth.json")]) == 0
    assert f"Tracking evaluation of {d / 'truth.json'} (6 frames" in capsys.readouterr().out
