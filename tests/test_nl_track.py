"""Tests for needleloc.track: tip tracking over frame sequences (localizer + Kalman, eq. 34).

The tracker's logic is tested with a scripted ``locate_fn`` (known
measurements), the whole chain on synthetic sequences with known tips and on
the PyMUST sequence in data/sequence (target: filtered RMS <= 0.5 mm over all
frames with a needle, the invisible ones included), and the CLI through a
parser built from ``add_parser``.
"""

import argparse
import json
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from needleloc.io import ImageReadError
from needleloc.kalman import KalmanTip
from needleloc.sequence import synthetic_sequence
from needleloc.track import (DEFAULT_TRACKER, TrackerSettings, TrackRecord, add_parser, cmd_track,
                             load_sequence, iter_track, make_kalman, read_video, track, track_errors)

SEQ = Path(__file__).resolve().parents[1] / "data" / "sequence"
PIXEL_MM = 0.06
FRAME_KEYS = {"frame", "t_s", "found", "measured", "tip", "tip_mm"}


class Scripted:
    """A locate_fn returning scripted answers: per call, None (not found) or (tip, angle, score)."""

    def __init__(self, script):
        self.script = list(script)
        self.calls = []

    def __call__(self, image, **kw):
        self.calls.append(kw)
        item = self.script[len(self.calls) - 1]
        if item is None:
            return SimpleNamespace(found=False, tip=None, score=0.1, angle_deg=None, axis=None,
                                   reason="nothing")
        tip, angle, score = item
        tip = np.asarray(tip, float)
        return SimpleNamespace(found=True, tip=tip, score=score, angle_deg=angle,
                               axis=np.vstack([tip - 200 * np.array([1.0, 0.7]), tip]),
                               reason="")


def _frames(n, shape=(64, 64)):
    rng = np.random.default_rng(0)
    return [rng.integers(0, 255, shape, dtype=np.uint8) for _ in range(n)]


# ----------------------------------------------------------------------------- logic
def test_records_before_and_after_first_detection():
    v = np.array([300.0, 210.0])                       # px/s
    tips = [np.array([50.0, 40.0]) + v * k / 30 for k in range(12)]
    script = [None, None] + [(t, 35.0, 0.9) for t in tips[2:]]
    recs = track(_frames(12), fps=30.0, pixel_mm=PIXEL_MM, locate_fn=Scripted(script))
    assert len(recs) == 12 and all(isinstance(r, TrackRecord) for r in recs)
    assert [r.frame for r in recs] == list(range(12))
    np.testing.assert_allclose([r.t_s for r in recs], np.arange(12) / 30)
    for r in recs[:2]:                                 # no estimate before the first detection
        assert not r.found and r.tip is None and r.tip_mm is None and r.measured is None
        assert r.reason == "nothing"
    np.testing.assert_allclose(recs[2].tip, tips[2], atol=1e-9)   # initialised on the first measurement
    assert recs[2].decision == "initialised" and recs[1].decision == "no estimate"
    for r, t in zip(recs[2:], tips[2:]):
        assert r.found and not r.gated
        np.testing.assert_allclose(r.measured, t, atol=1e-9)
        np.testing.assert_allclose(r.tip_mm, r.tip * PIXEL_MM)
    assert np.hypot(*(recs[-1].tip - tips[-1])) < 3.0
    np.testing.assert_allclose(recs[-1].velocity, v, rtol=0.25)


def test_missed_frames_predicted_and_outlier_gated():
    v = np.array([240.0, 168.0])
    tips = [np.array([40.0, 30.0]) + v * k / 30 for k in range(30)]
    script = [(t, 35.0, 0.9) for t in tips]
    for k in (15, 16, 17, 18):
        script[k] = None                               # out of plane
    script[24] = (tips[24] + [90.0, -60.0], 35.0, 0.9)   # a wrong detection
    recs = track(_frames(30), fps=30.0, pixel_mm=PIXEL_MM, locate_fn=Scripted(script))
    for k in (15, 16, 17, 18):
        assert not recs[k].found and recs[k].tip is not None and recs[k].decision == "coasting"
        assert np.hypot(*(recs[k].tip - tips[k])) < 2.0   # the prediction goes on
    # the wrong detection is 6 mm off the shaft's line: rejected with the reason, not used
    assert recs[24].gated and not recs[24].found and recs[24].decision == "rejected"
    assert "off the shaft's line" in recs[24].reason
    np.testing.assert_allclose(recs[24].measured, tips[24] + [90.0, -60.0])
    assert np.hypot(*(recs[24].tip - tips[24])) < 2.0
    assert not recs[25].gated
    e = track_errors(recs, np.array(tips), PIXEL_MM)
    assert e["n_needle"] == 30 and e["n_filtered"] == 30 and e["n_without_estimate"] == 0
    assert e["n_raw"] == 25 and e["raw_max_px"] < 1e-6     # only accepted measurements count
    assert e["filtered_max_px"] < 5.0
    assert e["filtered_rms_mm"] == pytest.approx(e["filtered_rms_px"] * PIXEL_MM)


def test_angle_fixed_from_first_long_detections():
    tip = np.array([200.0, 150.0])
    script = [(tip, 35.0, 0.9), (tip, 36.0, 0.9), (tip, 34.0, 0.9),   # fixes 35 deg
              (tip, 60.0, 0.9),                                         # 25 deg off
              (tip, 38.0, 0.9),                                         # within 5 deg
              (tip, 35.0, 0.3)]                                         # low score
    # a weak detection on the track's line is a measurement from prior_min_score on
    recs = track(_frames(6), locate_fn=Scripted(script))
    assert [r.found for r in recs] == [True, True, True, False, True, True]
    assert "off the insertion angle 35.0" in recs[3].reason and recs[3].decision == "rejected"
    recs = track(_frames(6), locate_fn=Scripted(script), settings=TrackerSettings(prior_min_score=0.5))
    assert [r.found for r in recs] == [True, True, True, False, True, False]
    assert "score" in recs[5].reason
    # a known angle is used from the first frame on
    recs = track(_frames(2), locate_fn=Scripted([(tip, 120.0, 0.9), (tip, 36.0, 0.9)]),
                 angle_deg=35.0)
    assert [r.found for r in recs] == [False, True]
    # angle check disabled
    recs = track(_frames(6), locate_fn=Scripted(script), settings=TrackerSettings(fix_angle=False))
    assert [r.found for r in recs] == [True, True, True, True, True, False]


def test_bad_frames_do_not_stop_the_stream(tmp_path):
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not a png")
    good = tmp_path / "good.png"
    cv2.imwrite(str(good), _frames(1)[0])
    tip = np.array([20.0, 20.0])
    frames = [good, tmp_path / "missing.png", junk, np.zeros((5, 5, 5)), good]
    loc = Scripted([(tip, 35.0, 0.9), (tip, 35.0, 0.9)])
    recs = track(frames, locate_fn=loc)
    assert len(recs) == 5 and len(loc.calls) == 2
    for r in recs[1:4]:
        assert not r.found and r.error and r.tip is not None
    assert "missing.png" in recs[1].error and recs[1].image.endswith("missing.png")
    assert recs[0].error is None and recs[4].found
    d = recs[2].to_dict()
    assert "error" in d and FRAME_KEYS <= set(d)
    json.dumps(d)


def test_kalman_instance_and_parameters():
    kf = KalmanTip.constant_velocity(1 / 10, 10.0, 1.0)
    tip = np.array([20.0, 20.0])
    recs = track(_frames(2), fps=10.0, locate_fn=Scripted([(tip, 35.0, 0.9)] * 2), kalman=kf)
    assert kf.initialized and recs[1].t_s == pytest.approx(0.1)
    with pytest.raises(TypeError):
        track(_frames(1), locate_fn=Scripted([None]), kalman=kf, accel_std_mm_s2=5.0)
    with pytest.raises(ValueError):
        track(_frames(1), fps=0.0)
    with pytest.raises(ValueError):
        track(_frames(1), measure="magic")
    with pytest.raises(ValueError):                     # checked at the call, not lazily
        iter_track(_frames(1), pixel_mm=-1.0)
    with pytest.raises(ImageReadError):
        iter_track("no_such_video.avi")
    with pytest.raises(TypeError):
        track(_frames(1), settings=dict(min_score=0.2))
    with pytest.raises(ValueError):
        TrackerSettings(gate_min_mm=0.0)
    with pytest.raises(ValueError):
        TrackerSettings(max_speed_mm_s=float("inf"))
    # the filter works in mm with the physical defaults (Q from sigma_a in mm/s^2, R in mm)
    kf = make_kalman(30.0)
    s = DEFAULT_TRACKER
    np.testing.assert_allclose(kf.R, s.measurement_noise_mm ** 2 * np.eye(2))
    assert kf.Q[2, 2] == pytest.approx(s.accel_std_mm_s2 ** 2 / 30 ** 2)
    assert kf.Q[0, 0] == pytest.approx(s.accel_std_mm_s2 ** 2 / 30 ** 4 / 4)
    assert kf.dt == pytest.approx(1 / 30) and kf.reinit_after is None
    # the gate never beyond what the fastest hand-held insertion moves in one frame interval
    assert kf.gate_min == s.gate_min_mm
    assert kf.gate_max == pytest.approx(s.gate_min_mm + s.max_speed_mm_s / 30.0)
    # along a shaft: R and Q along / across it
    kf = make_kalman(10.0, direction=(1.0, 0.0))
    np.testing.assert_allclose(kf.R, np.diag([s.measurement_noise_mm ** 2, s.measurement_across_mm ** 2]))
    np.testing.assert_allclose(np.diag(kf.Q)[2:], [s.accel_std_mm_s2 ** 2 / 100,
                                                   s.accel_across_mm_s2 ** 2 / 100])


def test_track_errors_counts():
    recs = [TrackRecord(0, 0.0, False, None, None, None, False, None),
            TrackRecord(1, 0.1, True, np.array([3.0, 4.0]), np.array([0.0, 0.0]), None, False, 0.9),
            TrackRecord(2, 0.2, False, None, np.array([6.0, 8.0]), None, False, None)]
    truth = np.array([[1.0, 1.0], [0.0, 0.0], [0.0, 0.0]])
    e = track_errors(recs, truth, 0.5)
    assert e["n_needle"] == 3 and e["n_filtered"] == 2 and e["n_without_estimate"] == 1
    assert e["filtered_rms_px"] == pytest.approx(np.sqrt((0 + 100) / 2))
    assert e["raw_rms_px"] == pytest.approx(5.0) and e["raw_rms_mm"] == pytest.approx(2.5)
    assert e["filtered_rms_px_on_raw_frames"] == pytest.approx(0.0)
    with pytest.raises(ValueError):
        track_errors(recs, truth[:2])


# ----------------------------------------------------------------------------- video
def _write_video(path, frames, fps=25.0):
    h, w = frames[0].shape
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h), isColor=False)
    if not vw.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG video")
    for f in frames:
        vw.write(f)
    vw.release()


def test_read_video(tmp_path):
    frames = [np.full((48, 64), 40 * k, np.uint8) for k in range(5)]
    p = tmp_path / "clip.avi"
    _write_video(p, frames)
    got = list(read_video(p))
    assert len(got) == 5
    for g, f in zip(got, frames):
        assert g.dtype == np.uint8 and g.shape == (48, 64)
        assert abs(float(g.mean()) - float(f.mean())) < 3       # MJPG is lossy
    with pytest.raises(ImageReadError, match="no such file"):
        read_video(tmp_path / "none.avi")
    bad = tmp_path / "bad.avi"
    bad.write_bytes(b"junk" * 10)
    with pytest.raises(ImageReadError, match="cannot be opened"):
        read_video(bad)
    # track() takes the video path directly
    recs = track(p, locate_fn=Scripted([None] * 5))
    assert len(recs) == 5 and recs[0].image is None


# ----------------------------------------------------------------------------- whole chain
@pytest.mark.parametrize("angle,seed", [(30, 5), (145, 5)])
def test_track_synthetic_with_locate(angle, seed):
    # long needles (the single-frame localizer needs ~15 mm of shaft), 6 px/frame, 2 invisible
    s = synthetic_sequence(260 + 6.0 * np.arange(16), angle_deg=angle, invisible=(8, 9),
                           rng=seed)
    recs = track(s.frames, fps=s.fps, pixel_mm=PIXEL_MM)
    e = track_errors(recs, s.tips, PIXEL_MM)
    # measured: 14 of 14 visible frames found; filtered RMS 0.31 / 0.51 mm, raw 0.31 / 0.54 mm
    assert e["n_raw"] >= 12 and e["n_without_estimate"] == 0
    assert e["filtered_rms_mm"] < 0.6 and e["raw_rms_mm"] < 0.6
    for k in (8, 9):
        assert not recs[k].found and recs[k].tip is not None
        assert np.hypot(*(recs[k].tip - s.tips[k])) < 20.0


def test_track_synthetic_with_difference():
    # insertion from the border, a stop, a retraction, 4 invisible frames
    ins = np.concatenate([np.zeros(3), 8.0 * np.arange(1, 26), np.full(6, 200.0),
                          200 - 6.0 * np.arange(1, 7)])
    s = synthetic_sequence(ins, angle_deg=30, invisible=range(14, 18), rng=3)
    recs = track(s.frames, fps=s.fps, pixel_mm=PIXEL_MM, measure="difference")
    e = track_errors(recs, s.tips, PIXEL_MM)
    # measured: filtered RMS 0.20 mm over all 37 needle frames, raw 0.12 mm over 33
    assert e["n_without_estimate"] == 0 and e["n_raw"] == 33
    assert e["filtered_rms_mm"] < 0.35 and e["filtered_max_mm"] < 1.0
    assert not any(r.found for r in recs[:3])
    for k in range(14, 18):
        assert not recs[k].found and np.hypot(*(recs[k].tip - s.tips[k])) < 5.0


def test_data_sequence_target():
    if not (SEQ / "truth.json").is_file():
        pytest.skip("data/sequence not present")
    seq = load_sequence(SEQ)
    assert seq["needle"].sum() == 57 and (seq["needle"] & ~seq["visible"]).sum() == 4
    recs = track(seq["paths"], fps=seq["fps"], pixel_mm=seq["pixel_mm"], measure="difference")
    e = track_errors(recs, seq["tips"], seq["pixel_mm"])
    # target: filtered RMS <= 0.5 mm over ALL 57 frames with a needle (4 invisible included);
    # measured 0.37 mm filtered (largest 0.75 mm), 0.34 mm raw over the 53 frames accepted
    assert e["n_filtered"] == 57 and e["n_without_estimate"] == 0
    assert e["filtered_rms_mm"] <= 0.5 and e["filtered_max_mm"] <= 1.5, e
    assert e["n_raw"] >= 50 and e["raw_rms_mm"] <= 0.5
    for r, vis, has in zip(recs, seq["visible"], seq["needle"]):
        if has and not vis:                       # out of plane: predicted, within 0.5 mm
            assert not r.found
            assert np.hypot(*(r.tip - seq["tips"][r.frame])) * seq["pixel_mm"] < 0.5
        if not has:
            assert not r.found and r.tip is None


# ----------------------------------------------------------------------------- CLI
def _parser():
    p = argparse.ArgumentParser(prog="needleloc")
    sub = p.add_subparsers(dest="command")
    add_parser(sub)
    return p


def _run(argv, capsys):
    args = _parser().parse_args(argv)
    code = args.func(args)
    assert args.func is cmd_track
    return code, capsys.readouterr()


@pytest.fixture(scope="module")
def frame_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("seq")
    s = synthetic_sequence(280 + 6.0 * np.arange(3), angle_deg=35, rng=2)
    paths = []
    for k, f in enumerate(s.frames):
        p = d / f"f{k}.png"
        cv2.imwrite(str(p), f)
        paths.append(str(p))
    return paths, s


def test_cli_json_schema(frame_files, capsys):
    paths, s = frame_files
    code, out = _run(["track", *paths, "--json", "--pixel-mm", "0.06", "--fps", "10"], capsys)
    assert code == 0
    lines = [json.loads(x) for x in out.out.strip().splitlines()]
    assert len(lines) == 3
    for k, d in enumerate(lines):
        assert FRAME_KEYS <= set(d)
        assert d["frame"] == k and d["t_s"] == pytest.approx(k / 10)
        assert d["found"] is True and len(d["measured"]) == 2 and len(d["tip"]) == 2
        assert d["tip_mm"] == pytest.approx([v * 0.06 for v in d["tip"]], abs=1e-3)
        assert np.hypot(*(np.array(d["tip"]) - s.tips[k])) < 10
        assert d["image"] == paths[k]


def test_cli_human_and_unreadable(frame_files, tmp_path, capsys):
    paths, _ = frame_files
    code, out = _run(["track", paths[0], str(tmp_path / "missing.png"), paths[1]], capsys)
    assert code == 1
    rows = out.out.strip().splitlines()
    assert len(rows) == 3 and rows[0].startswith("frame    0") and "ERROR" in rows[1]
    assert "tip (" in rows[2] and "mm" not in rows[2]
    code, out = _run(["track", paths[0], str(tmp_path / "missing.png"), "--json"], capsys)
    recs = [json.loads(x) for x in out.out.strip().splitlines()]
    assert code == 1 and "error" in recs[1] and recs[1]["found"] is False
    assert recs[1]["measured"] is None and recs[1]["tip"] is not None


def test_cli_video_and_errors(frame_files, tmp_path, capsys):
    paths, _ = frame_files
    vid = tmp_path / "clip.avi"
    _write_video(vid, [cv2.imread(p, cv2.IMREAD_GRAYSCALE) for p in paths], fps=20.0)
    code, out = _run(["track", str(vid), "--json"], capsys)
    recs = [json.loads(x) for x in out.out.strip().splitlines()]
    assert code == 0 and len(recs) == 3
    assert recs[1]["t_s"] == pytest.approx(1 / 20)            # the video's own frame rate
    bad = tmp_path / "bad.avi"
    bad.write_bytes(b"junk")
    code, out = _run(["track", str(bad)], capsys)
    assert code == 1 and "cannot be opened" in out.err
    for argv in (["track"], ["track", paths[0], "--fps", "0"], ["track", paths[0], "--fps", "x"],
                 ["track", paths[0], "--pixel-mm", "-1"], ["track", paths[0], "--entry", "up"]):
        with pytest.raises(SystemExit) as exc:
            _parser().parse_args(argv)
        assert exc.value.code == 2
    capsys.readouterr()


# ----------------------------------------------------------------------------- issue 13: gate, coasting, prior
def _insertion(n, fps, mm_per_frame, angle=35.0, start=(10.0, 8.0)):
    """True tips (px) of a constant insertion along ``angle`` at ``mm_per_frame``."""
    u = np.array([np.cos(np.radians(angle)), np.sin(np.radians(angle))])
    return [np.asarray(start) + u * (mm_per_frame / PIXEL_MM) * k for k in range(n)], u


def test_a_jump_along_the_shaft_is_gated_in_mm():
    # 5 fps, 0.75 mm per frame; the last measurement lies ON the shaft's line but 7 mm ahead:
    # the axis check cannot see it, the gate in mm (1 mm + 25 mm/s x 0.2 s = 6 mm) must
    tips, u = _insertion(12, 5.0, 0.75)
    script = [(t, 35.0, 0.9) for t in tips]
    script[-1] = (tips[-1] + u * 7.0 / PIXEL_MM, 35.0, 0.9)
    recs = track(_frames(12), fps=5.0, pixel_mm=PIXEL_MM, locate_fn=Scripted(script))
    last = recs[-1]
    assert last.decision == "rejected" and last.gated and not last.found
    assert "outside the Kalman gate" in last.reason
    assert last.gate_mm == pytest.approx(DEFAULT_TRACKER.gate_min_mm + DEFAULT_TRACKER.max_speed_mm_s / 5.0)
    assert last.innovation_mm > 6.5
    # the filtered tip coasts on: within 0.1 mm of the true tip (it does not jump 7 mm)
    assert np.hypot(*(last.tip - tips[-1])) * PIXEL_MM < 0.1


def test_coasting_through_missed_frames_holds_a_constant_insertion():
    # 5 fps, 0.75 mm per frame, localizer noise 0.1 mm; three frames out of plane
    tips, u = _insertion(30, 5.0, 0.75)
    noise = np.random.default_rng(4).normal(0.0, 0.1 / PIXEL_MM, (30, 2))
    script = [(t + e, 35.0, 0.9) for t, e in zip(tips, noise)]
    for k in (24, 25, 26):
        script[k] = None
    recs = track(_frames(30), fps=5.0, pixel_mm=PIXEL_MM, locate_fn=Scripted(script))
    err = [np.hypot(*(recs[k].tip - tips[k])) * PIXEL_MM for k in (24, 25, 26)]
    assert [recs[k].decision for k in (24, 25, 26)] == ["coasting"] * 3
    # a fraction of a millimetre per missed frame (the issue measured 0.65, 1.26, 1.86 mm)
    assert max(err) < 0.3, err
    # the coasting runs along the shaft: its velocity is parallel to u, at 0.75 mm / 0.2 s
    v = recs[25].velocity * PIXEL_MM
    assert abs(float(u[0] * v[1] - u[1] * v[0])) < 0.05 and float(u @ v) == pytest.approx(3.75, rel=0.05)
    assert recs[27].decision == "accepted"


def test_a_run_of_consistent_rejections_reacquires():
    # the needle is pulled out and re-inserted 3 mm deeper, parallel: the detections leave the
    # shaft's line; the third one in a row that agrees with the others re-starts the track
    tips, u = _insertion(20, 10.0, 0.5)
    n = np.array([-u[1], u[0]])
    shifted = [t + n * 3.0 / PIXEL_MM for t in tips]
    script = [(t, 35.0, 0.9) for t in tips[:10]] + [(t, 35.0, 0.9) for t in shifted[10:]]
    recs = track(_frames(20), fps=10.0, pixel_mm=PIXEL_MM, locate_fn=Scripted(script))
    assert [recs[k].decision for k in (10, 11)] == ["rejected", "rejected"]
    assert all("off the shaft's line" in recs[k].reason for k in (10, 11))
    assert recs[12].decision == "re-acquired" and recs[12].found
    assert all(r.decision == "accepted" for r in recs[13:])
    assert np.hypot(*(recs[-1].tip - shifted[-1])) * PIXEL_MM < 0.1
    # without re-acquisition the tracker would stay locked out
    recs = track(_frames(20), fps=10.0, pixel_mm=PIXEL_MM, locate_fn=Scripted(script),
                 settings=TrackerSettings(reacquire_after=None))
    assert all(r.decision == "rejected" for r in recs[10:])


def test_previous_axis_is_the_next_frames_hint_and_a_miss_searches_freely():
    tips, _ = _insertion(8, 30.0, 0.5)
    script = [(t, 35.0, 0.9) for t in tips]
    script[4] = None
    loc = Scripted(script)
    loc.accepts_hints = True
    recs = track(_frames(8), pixel_mm=PIXEL_MM, locate_fn=loc)
    assert "prior_axis" not in loc.calls[0]                  # nothing known yet
    for k in (1, 2, 3, 6, 7):                                 # after an accepted measurement
        assert recs[k].prior
        np.testing.assert_allclose(loc.calls[k]["prior_axis"], recs[k - 1].axis)
    # frame 4 missed: frame 5 searches without the prior, with the insertion angle only
    assert "prior_axis" not in loc.calls[5] and not recs[5].prior
    assert loc.calls[5]["angle_deg"] == pytest.approx(35.0, abs=0.01)
    # a locate_fn that does not say it takes hints gets none
    loc = Scripted(script)
    track(_frames(8), pixel_mm=PIXEL_MM, locate_fn=loc)
    assert all("prior_axis" not in kw and "angle_deg" not in kw for kw in loc.calls)


class _WeakThenConfident:
    """Frame 0: a weak candidate (score 0.2, not found) from the image border; then confident ones."""

    def __init__(self, tips, u):
        self.tips, self.u = tips, u

    def __call__(self, image, **kw):
        k = getattr(self, "k", 0)
        self.k = k + 1
        tip = self.tips[k]
        entry = tip - self.u * (tip[0] / self.u[0])          # on the left border (x = 0)
        return SimpleNamespace(found=k > 0, tip=tip, score=0.2 if k == 0 else 0.9,
                               angle_deg=35.0, axis=np.vstack([entry, tip]), reason="weak")


def test_first_detection_after_a_tentative_one_starts_with_their_velocity():
    tips, u = _insertion(3, 10.0, 0.8, start=(40.0, 28.0))
    recs = track(_frames(3, shape=(200, 200)), fps=10.0, pixel_mm=PIXEL_MM,
                 locate_fn=_WeakThenConfident(tips, u))
    assert recs[0].decision == "no estimate" and recs[0].reason.startswith("tentative")
    assert recs[1].decision == "initialised"
    # 0.8 mm per 0.1 s = 8 mm/s along the shaft, from the pair (frame 0's weak candidate and frame 1)
    np.testing.assert_allclose(recs[1].velocity * PIXEL_MM, 8.0 * u, atol=1e-6)


@pytest.mark.parametrize("fps, mm_per_frame", [(10.0, 1.0), (25.0, 1.1)])
def test_a_stop_just_before_a_dropout_is_not_coasted_through(fps, mm_per_frame):
    # the needle advances, stops (frame 10 = frame 9), then three frames are out of plane;
    # the window's Theil-Sen slope is the motion before the stop, the last tip lies a whole
    # step off its line: the coasting holds the tip instead of running on. (A step below
    # 3 x measurement_noise_mm = 0.9 mm cannot be told from the localizer's noise in one
    # frame and is coasted through at the old speed.)
    tips, u = _insertion(10, fps, mm_per_frame)
    tips = tips + [tips[-1]] * 6
    script = [(t, 35.0, 0.9) for t in tips]
    for k in (11, 12, 13):
        script[k] = None
    recs = track(_frames(16), fps=fps, pixel_mm=PIXEL_MM, locate_fn=Scripted(script))
    held = max(np.hypot(*(recs[k].tip - tips[k])) * PIXEL_MM for k in (11, 12, 13))
    assert [recs[k].decision for k in (11, 12, 13)] == ["coasting"] * 3
    assert held < 0.5                 # the filtered stop itself lags the measured one by < 0.4 mm
    run_on = track(_frames(16), fps=fps, pixel_mm=PIXEL_MM, locate_fn=Scripted(script),
                   settings=TrackerSettings(velocity_change_sigma=0.0))
    assert max(np.hypot(*(run_on[k].tip - tips[k])) * PIXEL_MM for k in (11, 12, 13)) > 1.5


def test_velocity_change_sigma_is_checked():
    for bad in (-1.0, float("nan"), True):
        with pytest.raises(ValueError, match="velocity_change_sigma"):
            TrackerSettings(velocity_change_sigma=bad)
    assert TrackerSettings(velocity_change_sigma=0).velocity_change_sigma == 0
