"""``needleloc track`` wired into the main command line."""

import json
from pathlib import Path

import pytest

from needleloc.cli import main

SEQ = Path(__file__).resolve().parents[1] / "data" / "sequence"


@pytest.mark.skipif(not (SEQ / "truth.json").exists(), reason="data/sequence not present")
def test_track_subcommand_json_schema(capsys):
    frames = sorted(SEQ.glob("frame_*.png"))[:6]
    assert main(["track", *map(str, frames), "--fps", "30", "--pixel-mm", "0.06", "--json"]) == 0
    lines = [json.loads(l) for l in capsys.readouterr().out.splitlines() if l.strip()]
    assert [r["frame"] for r in lines] == list(range(6))
    for r in lines:
        assert {"frame", "t_s", "found", "measured", "tip", "tip_mm"} <= set(r)
    assert lines[3]["t_s"] == pytest.approx(3 / 30, abs=1e-6)


def test_track_unreadable_frame_reported_and_stream_goes_on(tmp_path, capsys):
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"not a png")
    good = sorted(SEQ.glob("frame_*.png"))[:2] if SEQ.exists() else []
    rc = main(["track", str(bad), *map(str, good), "--json"])
    lines = [json.loads(l) for l in capsys.readouterr().out.splitlines() if l.strip()]
    assert rc == 1
    assert len(lines) == 1 + len(good)
    assert lines[0]["found"] is False and "error" in lines[0]


def test_an_overlay_folder_that_cannot_be_made_is_a_clear_error(tmp_path, capsys):
    # a file where the folder should go: both commands say so, exit 2, and run nothing
    blocker = tmp_path / "taken"
    blocker.write_text("a file, not a folder")
    frame = sorted(SEQ.glob("frame_*.png"))[0] if SEQ.exists() else tmp_path / "missing.png"
    for cmd in ("locate", "track"):
        rc = main([cmd, str(frame), "--save-overlay", str(blocker / "sub")])
        err = capsys.readouterr().err
        assert rc == 2, (cmd, err)
        assert f"needleloc {cmd}: cannot create overlay folder {blocker / 'sub'}" in err
        assert "Traceback" not in err


@pytest.mark.skipif(not (SEQ / "truth.json").exists(), reason="data/sequence not present")
def test_track_takes_a_folder_of_frames(tmp_path, capsys):
    d = tmp_path / "seq"
    d.mkdir()
    frames = sorted(SEQ.glob("frame_*.png"))[:4]
    for f in frames:
        (d / f.name).write_bytes(f.read_bytes())
    assert main(["track", str(d), "--fps", "30", "--json"]) == 0
    lines = [json.loads(l) for l in capsys.readouterr().out.splitlines() if l.strip()]
    assert [Path(r["image"]).name for r in lines] == [f.name for f in frames]
