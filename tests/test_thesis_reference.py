"""The source's reference figures live in one data file, needleloc/data/thesis_reference.json.

This is the one test that spells the thesis' numbers out (typed from chapter VI and
Table 3; explained in docs/errata.md): every other module, notebook and test reads
them from the file through needleloc.reference.
"""

import json
import re
from pathlib import Path

import pytest

from needleloc import reference

ROOT = Path(__file__).resolve().parents[1]


def test_the_file_holds_the_thesis_numbers():
    s = reference.source_figures()
    assert (s["angle_rms_deg"], s["angle_n_images"]) == (2.29, 54)
    assert (s["tip_rms_mm"], s["tip_n_images"]) == (1.17, 38)
    assert s["detected"] == s["n_images"] == 1417 and (s["tracker_mm"], s["tracker_deg"]) == (1.0, 1.0)
    assert (s["tracking_rms_mm_best"], s["tracking_rms_mm_worst"]) == (0.25, 0.84)
    t = reference.source_timings_ms()
    assert t == {"axis": (17.00, 2.03), "tip": (12.95, 1.54),
                 "frame_sequential": (35.01, 3.04), "frame_bin_packed": (13.28, 3.30)}
    assert (s["no_entropy_tuning_ms"], s["bin_packed_n_frames"]) == (46.05, 112)


def test_table3_in_processing_order():
    t3 = reference.table3_stages_ms()
    assert list(t3) == ["image read", "gabor", "median", "otsu", "tuning", "morphology", "ransac",
                        "gabor 2", "median 2", "otsu 2", "tuning 2", "tip"]
    assert sum(m for m, _ in t3.values()) == pytest.approx(30.23)
    assert t3["median"] == (7.43, 1.22) and t3["tip"] == (3.31, 0.34)


def test_the_library_reads_the_file():
    from needleloc import cli, evaluate, mainjob, pipeline

    s = reference.source_figures()
    assert pipeline.TABLE3_STAGES_MS == reference.table3_stages_ms()
    assert cli.SOURCE_TIMINGS_MS == reference.source_timings_ms()
    assert all(evaluate.SOURCE_FIGURES[k] == s[k] for k in evaluate.SOURCE_FIGURES)
    assert (mainjob.SOURCE["sequential_ms"], mainjob.SOURCE["pipelined_ms"]) == \
        (s["frame_sequential_ms"], s["frame_bin_packed_ms"])


def test_a_copy_cannot_change_the_file():
    d = reference.thesis_reference()
    d["accuracy"]["tip_rms_mm"] = 0.0
    assert reference.source_figures()["tip_rms_mm"] == json.loads(reference.PATH.read_text())["accuracy"]["tip_rms_mm"]


def test_no_repeated_literal():
    """The sequential frame time is written once, in the data file (and pinned in this test)."""
    pattern = re.compile(r"35\.01")
    allowed = {reference.PATH, Path(__file__).resolve()}
    hits = []
    for top in ("phantomkit", "needleloc", "notebooks", "tests"):
        for p in (ROOT / top).rglob("*"):
            if p.suffix in (".py", ".ipynb", ".json", ".md") and p.resolve() not in allowed \
                    and "__pycache__" not in p.parts and pattern.search(p.read_text(errors="replace")):
                hits.append(str(p.relative_to(ROOT)))
    assert not hits, hits
