"""The full main job (needleloc.mainjob, ``make demo``): every output file, failures, notebook rendering."""

import csv
import json
from pathlib import Path

import nbformat
import pytest
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

from needleloc import mainjob
from needleloc.reference import source_figures

ROOT = Path(__file__).resolve().parents[1]
SEQ = ROOT / "data" / "sequence"
N_FRAMES = len(json.loads((SEQ / "truth.json").read_text())["frames"])
N_SAMPLES = len(json.loads((ROOT / "data" / "samples" / "truth.json").read_text())["images"])


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    import contextlib
    import io

    out = tmp_path_factory.mktemp("out")
    # a short real bench: 8 frames of the sequence, one repeat
    log = io.StringIO()
    with contextlib.redirect_stdout(log):
        res = mainjob.run(out, skip_notebooks=True, bench_repeat=1,
                          bench_images=sorted(SEQ.glob("*.png"))[20:28])
    res["log"] = log.getvalue()
    return out, res


def test_log_is_short_and_ends_with_the_index(job):
    out, res = job
    log = res["log"]
    progress = log.split("===== summary")[0].strip().splitlines()
    assert len(progress) <= 30, "\n".join(progress)          # 7 parts here (no notebooks)
    assert "[1/7] needle localization" in log and "[7/7] benchmark" in log
    assert "Recipe" not in log and "recipe" not in progress[0]   # recipes go to files
    assert log.rstrip().endswith(str(out / "index.html"))
    assert "warm" in log and "median" in log                   # the one timing definition, said


def test_index_links_every_result(job):
    import re

    out, res = job
    page = (out / "index.html").read_text()
    assert res["index"] == out / "index.html"
    links = re.findall(r'(?:href|src)="([^"#]+)"', page)
    for rel in links:
        assert (out / __import__("urllib.parse").parse.unquote(rel)).exists(), rel
    for must in ("needle/overlays/", "tracking/tracked.gif", "bench/bench.json", "phantom/plan_",
                 "evaluation/summary.txt", "summary.txt"):
        assert any(must in x for x in links), must
    assert page.count('<figure><img loading="lazy"') >= N_SAMPLES
    assert "warm (after a warm-up pass), per frame, median" in page


def test_job_ran_every_part(job):
    out, res = job
    assert res["exit_code"] == 0
    assert res["parts"]["notebooks"] is None            # skipped
    assert all(v for k, v in res["parts"].items() if k != "notebooks")


def test_needle_outputs(job):
    out, _ = job
    rows = list(csv.DictReader((out / "needle" / "results.csv").open()))
    assert len(rows) == N_SAMPLES == 33
    assert len(list((out / "needle" / "overlays").glob("*.png"))) == N_SAMPLES
    # target: at least 90 % of the 28 sample needles found
    text = (out / "needle" / "summary.txt").read_text()
    found, n = map(int, text.split("detection rate:")[1].split("needle images")[0].split("/"))
    assert n == 28 and found >= 0.9 * n
    assert sum(r["found"] == "True" for r in rows if r["needle"] == "True") == found


def test_phantom_outputs(job):
    out, _ = job
    names = {p.name for p in (out / "phantom").iterdir()}
    assert "water_speed.csv" in names and any(n.startswith("plan_") for n in names)


def test_tracking_outputs(job):
    out, _ = job
    rows = list(csv.DictReader((out / "tracking" / "track.csv").open()))
    assert len(rows) == N_FRAMES == 60
    assert [int(r["frame"]) for r in rows] == list(range(60))
    needle = [r for r in rows if r["needle"] == "1"]
    assert needle and all(r["true_x_px"] for r in needle)
    assert all(r["error_mm"] for r in needle)                      # a filtered tip on every needle frame
    assert max(float(r["error_mm"]) for r in needle) < 2.0
    err = json.loads((out / "tracking" / "errors.json").read_text())
    assert err["n_frames"] == 60
    assert err["difference"]["filtered_rms_mm"] < 0.6             # README: 0.41 mm
    # the single-frame localizer misses the first needle frames, the difference measure does not
    assert err["locate"]["n_without_estimate"] > err["difference"]["n_without_estimate"] == 0
    # every sequence scored with both measures, each labelled with what it was used for
    seqs = json.loads((out / "tracking" / "sequences.json").read_text())
    use = {r["sequence"]: r["use"] for r in seqs}
    assert use["data/sequence"] == "tuned"
    assert use["data/sequence_dev1"] == use["data/sequence_dev2"] == "development"
    assert use["data/sequence_b"] == use["data/sequence_c"] == use["data/sequence_d"] == "unseen"
    assert len(seqs) == 2 * len(use)
    text = (out / "tracking" / "sequences.txt").read_text()
    assert "[data/sequence_dev1: development sequence, looked at]" in text
    assert "[data/sequence_b: unseen, never tuned on]" in text


def test_development_sequences_are_not_called_unseen(tmp_path):
    for name in ("sequence_b", "sequence_dev1", "sequence_x", "sequence_notruth"):
        (tmp_path / name).mkdir()
        if name != "sequence_notruth":
            (tmp_path / name / "truth.json").write_text("{}")
    assert [p.name for p in mainjob.unseen_sequences(tmp_path)] == ["sequence_b", "sequence_x"]
    assert [p.name for p in mainjob.development_sequences(tmp_path)] == ["sequence_dev1"]
    assert mainjob.sequence_use(tmp_path / "sequence") == "tuned"


def test_gif_has_one_frame_per_sequence_frame(job):
    from PIL import Image

    out, _ = job
    im = Image.open(out / "tracking" / "tracked.gif")
    assert im.format == "GIF" and im.n_frames == N_FRAMES + 1     # a title, then every frame
    assert im.size == (640, 480)                      # full resolution
    assert im.info.get("duration") == 2500            # the title stays 2.5 s
    im.seek(1)
    assert im.info.get("duration") in (30, 33, 34)
    # the title is not plain speckle: drawn on a frame with the needle, with white text
    im.seek(0)
    assert any(min(c) >= 240 for _, c in im.convert("RGB").getcolors(maxcolors=4096))
    # the markers are drawn in colour: find a magenta (truth) pixel in a needle frame
    im.seek(31)
    rgb = im.convert("RGB")
    assert (255, 0, 255) in {c for _, c in rgb.getcolors(maxcolors=4096)}


def test_bench_output(job):
    out, res = job
    b = json.loads((out / "bench" / "bench.json").read_text())
    assert b["frames"] == 8 and b["repeat"] == 1
    assert b["total"]["mean_ms"] > 0
    assert b == res["bench"]


def test_summary_has_the_source_figures(job):
    out, res = job
    text = (out / "summary.txt").read_text()
    m = res["report"].metrics()
    ref = source_figures()
    for s in (f"{ref['angle_rms_deg']:.2f}", f"{ref['tip_rms_mm']:.2f}", f"{ref['frame_sequential_ms']:.2f}",
              f"{ref['frame_bin_packed_ms']:.2f}", "2.64", f"{ref['detected']}/{ref['n_images']}",
              f"{m['n_detected']}/28", "5/5"):
        assert s in text, s
    # one timing definition: the table's ms are the bench's warm per-frame medians
    b = res["bench"]
    assert "ms per frame: warm (after a warm-up pass), per frame, median" in text
    assert b["per_frame_ms"]["locate"] == b["total"]["median_ms"]
    if "pipelined_ms" in b:
        import numpy as np

        assert b["per_frame_ms"]["sequential"] == pytest.approx(np.median(b["histogram"]["sequential_ms"]))
    assert "RMS angle error (deg)" in text and "ms per frame, pipelined" in text
    rows = {r["metric"]: r for r in json.loads((out / "summary.json").read_text())["rows"]}
    assert rows["detection (needle images)"]["toolkit"] == f"{m['n_detected']}/{m['n_needle']}"
    assert float(rows["RMS tip error (mm)"]["toolkit"]) < 1.0          # target (the source's is larger)
    assert rows["RMS angle error (deg)"]["source"] == f"{ref['angle_rms_deg']:.2f}"
    if "pipelined_ms" in res["bench"]:
        assert rows["ms per frame, pipelined"]["toolkit"] != "n/a"


def test_a_failing_part_is_reported_and_the_rest_runs(tmp_path, monkeypatch, capsys):
    def boom(*a, **k):
        raise RuntimeError("tracking broke")

    monkeypatch.setattr(mainjob, "track_part", boom)
    res = mainjob.run(tmp_path, skip_notebooks=True, skip_bench=True)
    assert res["exit_code"] == 1
    p = res["parts"]
    assert p["tracking (data/sequence)"] is False and p["tracked GIF"] is False
    assert p["needle localization (data/samples)"] and p["phantom planner"]
    assert (tmp_path / "needle" / "results.csv").is_file()
    text = (tmp_path / "summary.txt").read_text()
    assert "tracking (data/sequence) FAILED" in text and "n/a" in text
    assert "tracking broke" in capsys.readouterr().err


def test_cli_options(monkeypatch, tmp_path):
    seen = {}

    def fake_run(out, **kw):
        seen.update(kw, out=out)
        return {"exit_code": 1}

    monkeypatch.setattr(mainjob, "run", fake_run)
    code = mainjob.main(["--out", str(tmp_path), "--skip-notebooks", "--skip-bench", "--bench-repeat", "3"])
    assert code == 1
    assert seen == dict(out=tmp_path, skip_notebooks=True, skip_bench=True, bench_repeat=3)
    with pytest.raises(SystemExit):
        mainjob.main(["--bench-repeat", "0"])


def _nb(path, cells):
    nb = new_notebook(cells=cells, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3",
                                                            "language": "python"}})
    nbformat.write(nb, path)


def test_run_notebooks_renders_and_reports_failures(tmp_path):
    nbs = tmp_path / "nbs"
    nbs.mkdir()
    _nb(nbs / "01_tiny.ipynb", [new_markdown_cell("# Tiny"), new_code_cell("print(6 * 7)")])
    _nb(nbs / "02_bad.ipynb", [new_code_cell("raise ValueError('deliberate failure')"),
                               new_code_cell("print('never')")])
    _nb(nbs / "03_after.ipynb", [new_code_cell("import os; print('cwd', os.getcwd())")])
    _nb(nbs / "notes.ipynb", [new_code_cell("print('not numbered')")])      # not NN_*: ignored
    recs = mainjob.run_notebooks(tmp_path / "html", nbs)
    assert [r["name"] for r in recs] == ["01_tiny.ipynb", "02_bad.ipynb", "03_after.ipynb"]
    ok, bad, after = recs
    assert ok["ok"] and ok["error"] is None
    html = Path(ok["html"]).read_text()
    assert "42" in html and "Tiny" in html
    assert not bad["ok"] and "deliberate failure" in bad["error"]
    assert "deliberate failure" in Path(bad["html"]).read_text()      # rendered with its error
    assert after["ok"]                                                 # the job went on
    # the kernel ran in a temporary copy, not in the notebooks' folder
    assert str(nbs) not in Path(after["html"]).read_text()
    # the source files stay without outputs
    for f in nbs.glob("*.ipynb"):
        for c in nbformat.read(f, as_version=4).cells:
            if c.cell_type == "code":
                assert not c.outputs and c.execution_count is None


def test_evaluation_says_which_real_frames_were_fitted_on(job):
    out, res = job
    rows = {r["set"]: r for r in res["evaluation"]} if isinstance(res.get("evaluation"), list) else None
    text = (out / "evaluation" / "summary.txt").read_text()
    if not (ROOT / "data" / "hybrid" / "dev" / "truth.json").exists():
        pytest.skip("data/hybrid not made")
    # 11 of the 22 real frames without a needle are hybrid/dev backgrounds (data/generate_hybrid.py)
    assert "real/no-needle: 11 of its frames are backgrounds of hybrid/dev" in text
    assert "of the 11 unseen ones" in text
    if rows is not None:
        (kf, nf), (ku, nu) = rows["real/no-needle"]["no_needle_fitted"], rows["real/no-needle"]["no_needle_unseen"]
        assert (nf, nu) == (11, 11) and kf + ku == rows["real/no-needle"]["metrics"]["n_rejected"]


def test_fitted_backgrounds(tmp_path):
    assert mainjob.fitted_backgrounds(tmp_path) == set()
    d = tmp_path / "hybrid" / "dev"
    d.mkdir(parents=True)
    (d / "truth.json").write_text(json.dumps({"images": [
        {"image": "../../real/no-needle/a.png", "needle": False, "background": "a"},
        {"image": "a_n0.png", "needle": True, "background": "a"},
        {"image": "b_n0.png", "needle": True, "background": "b"}, {"image": "c.png", "needle": False}]}))
    assert mainjob.fitted_backgrounds(tmp_path) == {"a", "b"}
