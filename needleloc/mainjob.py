"""The project's full main job (``make demo``): every part on the bundled data.

Run ``python -m needleloc.mainjob --out out``. It writes, under the output folder:

- ``needle/``     the localizer on every sample image (:func:`needleloc.demo.run`):
                  ``results.csv``, ``summary.txt``, one overlay per image;
- ``evaluation/`` the localizer on every evaluation set present -- the real frames of
                  ``data/real`` (with and without a needle), the hybrid evaluation set and
                  the realistic PyMUST evaluation sets: per set ``results.csv``,
                  ``summary.txt`` and overlays, and ``evaluation/summary.txt``, one row
                  per set next to the targets (:func:`evaluation_part`);
- ``phantom/``    the phantom planner (:func:`phantomkit.demo.run`);
- ``tracking/``   the Kalman tip tracker on ``data/sequence`` (``measure="difference"``):
                  ``track.csv`` (one row per frame: measured, filtered and true tip, px,
                  the filtered tip's error, mm, and the tracker's decision), ``errors.json``
                  (:func:`needleloc.track.track_errors` for the difference measure and, for
                  comparison, the single-frame localizer), ``tracked.gif`` (every frame at
                  full resolution: measured tip red, filtered tip green, truth magenta, the
                  gate's decision) and ``sequences.json`` / ``sequences.txt``: data/sequence
                  and the unseen sequences ``data/sequence_*`` scored with both measures
                  (:func:`needleloc.evaluate.evaluate_sequence`: RMS, largest error, first
                  detection, beside the targets);
- ``bench/bench.json``  ``needleloc bench --json`` (per-stage times, the reference budget,
                  the bin-packed pipeline);
- ``notebooks/NN_*.html``  every teaching notebook executed (in a temporary copy, so the
                  repository's files stay without outputs) and rendered to HTML;
- ``summary.txt`` and ``summary.json``  the summary table printed at the end: accuracy
                  next to the source's figures and timing next to its sequential / bin-packed ms.

Options: ``--out DIR``, ``--skip-notebooks``, ``--skip-bench``, ``--bench-repeat N``.
A part that fails is reported (traceback on stderr) and the job goes on with the
others; a notebook that fails is reported and the others are still rendered. Exit
code 0 when every part ran, 1 when a part (or a notebook) failed.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import shutil
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

from needleloc.reference import source_figures

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"
SEQUENCE = ROOT / "data" / "sequence"

#: The source's figures the summary is set against (thesis chapter VI; read from
#: needleloc/data/thesis_reference.json, explained in docs/errata.md).
_REF = source_figures()   # needleloc/data/thesis_reference.json
SOURCE = {
    "angle_rms_deg": _REF["angle_rms_deg"], "tip_rms_mm": _REF["tip_rms_mm"],
    "detection": f"{_REF['detected']}/{_REF['n_images']}",
    "tracking_rms_mm": f"{_REF['tracking_rms_mm_best']}-{_REF['tracking_rms_mm_worst']} (simulation)",
    "sequential_ms": _REF["frame_sequential_ms"], "pipelined_ms": _REF["frame_bin_packed_ms"],
    "speedup": _REF["frame_sequential_ms"] / _REF["frame_bin_packed_ms"],
}

#: The evaluation sets (never fitted or tuned on), in the order of the table, and their kind
EVAL_SETS = (("real/needle", "real"), ("real/no-needle", "real"), ("hybrid/eval", "eval"),
             ("realistic/linear_eval", "eval"), ("realistic/convex_eval", "eval"),
             ("realistic/artefacts_eval", "eval"))

__all__ = ["run", "main", "run_notebooks", "track_part", "write_gif", "bench_part",
           "sequences_part", "unseen_sequences",
           "evaluation_part", "format_evaluation", "summary_rows", "format_summary", "SOURCE", "EVAL_SETS"]


# ----------------------------------------------------------------------------- evaluation sets
def evaluation_part(out: Path, data: Path = ROOT / "data", sets=EVAL_SETS) -> list[dict]:
    """The localizer on every evaluation set present under ``data``.

    Writes ``out/evaluation/<set>/`` (:func:`needleloc.demo.run`: ``results.csv``,
    ``summary.txt``, overlays) for each set whose ``truth.json`` exists, and
    ``out/evaluation/summary.txt`` (:func:`format_evaluation`). Returns one dict per set:
    ``set``, ``kind`` (``real`` or ``eval``), ``metrics`` (``EvaluationReport.metrics()``)
    and ``n_within_tip`` (needle frames with the axis within 5 deg and the tip within
    1.5 mm: the real frames' target).
    """
    from needleloc import demo

    rows = []
    for name, kind in sets:
        truth = Path(data) / name / "truth.json"
        if not truth.exists():
            continue
        report, _ = demo.run(Path(out) / "evaluation", truth, folder=name.replace("/", "_"))
        n_tip = sum(1 for r in report.rows if r.needle and r.found and r.angle_error_deg is not None
                    and r.angle_error_deg <= 5.0 and r.tip_error_mm is not None and r.tip_error_mm <= 1.5)
        rows.append(dict(set=name, kind=kind, metrics=report.metrics(), n_within_tip=n_tip))
    text = format_evaluation(rows)
    (Path(out) / "evaluation").mkdir(parents=True, exist_ok=True)
    (Path(out) / "evaluation" / "summary.txt").write_text(text + "\n")
    return rows


def format_evaluation(rows) -> str:
    """One line per evaluation set: found, axis within 5 deg, RMS angle, median tip, rejected."""
    head = (f"{'set':<26} {'found':>7} {'within 5':>8} {'RMS angle':>9} {'median tip':>10} "
            f"{'tip<=1.5mm':>10} {'rejected':>8}")
    lines = [head, "-" * len(head)]
    for r in rows:
        m = r["metrics"]
        nn = m["n_needle"]
        tip = m.get("tip_median_mm")
        if tip is None and m.get("tip_median_px") is not None:
            tip_s = f"{m['tip_median_px']:.1f} px"
        else:
            tip_s = _f(tip, 2, " mm")
        lines.append(f"{r['set']:<26} {str(m['n_detected']) + '/' + str(nn) if nn else '-':>7} "
                     f"{m['n_within_5deg'] if nn else '-':>8} "
                     f"{_f(m.get('angle_rms_deg'), 2, ' deg') if nn else '-':>9} {tip_s if nn else '-':>10} "
                     f"{r['n_within_tip'] if nn and tip is not None else '-':>10} "
                     f"{str(m['n_rejected']) + '/' + str(m['n_no_needle']) if m['n_no_needle'] else '-':>8}")
    lines += ["", "Targets (issue 10): evaluation sets >= 95 % found, >= 90 % within 5 deg, median tip <= 1 mm, "
              "RMS angle <= 1 deg, every no-needle frame rejected; real frames: every axis within 5 deg and "
              "tip within 1.5 mm, at most 1 of the 22 no-needle frames found. Hybrid sets have no pixel "
              "size: tips in px."]
    return "\n".join(lines)


# ----------------------------------------------------------------------------- tracking
def track_part(out: Path, sequence: Path = SEQUENCE, *, compare_locate: bool = True) -> dict:
    """Track ``sequence`` with the difference measure; write ``tracking/track.csv`` and ``errors.json``.

    Returns
    -------
    dict
        ``records``, ``seq`` (:func:`needleloc.track.load_sequence`), ``errors``
        (difference measure), ``errors_locate`` (single-frame localizer, or None)
        and ``files``.
    """
    from needleloc.track import load_sequence, track, track_errors

    folder = Path(out) / "tracking"
    folder.mkdir(parents=True, exist_ok=True)
    seq = load_sequence(sequence)
    px = seq["pixel_mm"] or 0.06
    t0 = time.perf_counter()
    recs = track(seq["paths"], fps=seq["fps"], pixel_mm=px, measure="difference")
    secs = time.perf_counter() - t0
    errors = track_errors(recs, seq["tips"], px)
    errors_locate = None
    if compare_locate:
        recs_l = track(seq["paths"], fps=seq["fps"], pixel_mm=px, measure="locate")
        errors_locate = track_errors(recs_l, seq["tips"], px)
    f_csv = folder / "track.csv"
    with f_csv.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "t_s", "image", "needle", "visible", "found", "gated",
                    "measured_x_px", "measured_y_px", "tip_x_px", "tip_y_px",
                    "true_x_px", "true_y_px", "error_mm", "decision", "reason"])
        for r, tt, nd, vis in zip(recs, seq["tips"], seq["needle"], seq["visible"]):
            def xy(p):
                return ["", ""] if p is None else [f"{p[0]:.3f}", f"{p[1]:.3f}"]
            true = [None, None] if not np.all(np.isfinite(tt)) else list(tt)
            err = ""
            if r.tip is not None and true[0] is not None:
                err = f"{np.hypot(*(np.asarray(r.tip) - tt)) * px:.4f}"
            w.writerow([r.frame, f"{r.t_s:.6f}", r.image or "", int(bool(nd)), int(bool(vis)),
                        int(r.found), int(r.gated), *xy(r.measured), *xy(r.tip),
                        *(["", ""] if true[0] is None else [f"{true[0]:.3f}", f"{true[1]:.3f}"]),
                        err, r.decision, r.reason])
    f_err = folder / "errors.json"
    f_err.write_text(json.dumps({"sequence": str(sequence), "n_frames": len(recs), "fps": seq["fps"],
                                 "pixel_mm": px, "seconds": round(secs, 3),
                                 "difference": errors, "locate": errors_locate}, indent=1) + "\n")
    return dict(records=recs, seq=seq, errors=errors, errors_locate=errors_locate,
                files=[f_csv, f_err])


def write_gif(path: Path, records, seq, *, fps: float | None = None) -> Path:
    """Animated GIF of a tracked sequence: one GIF frame per sequence frame, at full resolution.

    :func:`needleloc.track.write_track_gif`: each frame is the B-mode image with
    the truth (magenta ``+``), the measured tip (red ``x``, orange when the
    tracker rejected it), the prediction (blue dot) and the Kalman-filtered
    tip (green circle), the tracker's decision and the error in mm.
    """
    from needleloc.track import write_track_gif

    if not records:
        raise ValueError("no records to draw")
    fps = float(seq.get("fps") or 30.0) if fps is None else float(fps)
    return write_track_gif(path, seq["paths"][:len(records)], records,
                           truth_tips=seq["tips"][:len(records)], pixel_mm=seq.get("pixel_mm"), fps=fps)


def unseen_sequences(data: Path = ROOT / "data") -> list[Path]:
    """The folders ``data/sequence_*`` that hold a ``truth.json``: the unseen tracking
    sequences (never tuned on), scored by :func:`sequences_part`."""
    return sorted(p for p in Path(data).glob("sequence_*") if (p / "truth.json").is_file())


def sequences_part(out: Path, sequences=None) -> list[dict]:
    """Score the tracker on ``data/sequence`` and every unseen sequence, both measures.

    Writes ``tracking/sequences.json`` (one entry per sequence and measure:
    :meth:`needleloc.evaluate.SequenceReport.metrics`) and
    ``tracking/sequences.txt`` (their summaries, the targets beside).
    """
    from needleloc.evaluate import evaluate_sequence

    seqs = [SEQUENCE] + unseen_sequences() if sequences is None else [Path(p) for p in sequences]
    rows, texts = [], []
    for d in seqs:
        for measure in ("locate", "difference"):
            rep = evaluate_sequence(d / "truth.json", measure=measure)
            rows.append(dict(sequence=str(d.relative_to(ROOT)) if d.is_relative_to(ROOT) else str(d),
                             measure=measure, metrics=rep.metrics()))
            texts.append(rep.summary())
    folder = Path(out) / "tracking"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "sequences.json").write_text(json.dumps(rows, indent=1) + "\n")
    (folder / "sequences.txt").write_text("\n\n".join(texts) + "\n")
    return rows


# ----------------------------------------------------------------------------- bench
def bench_part(out: Path, *, repeat: int = 2, images=None) -> dict:
    """Run ``needleloc bench --json --quiet --repeat N --pixel-mm 0.06`` and write ``bench/bench.json``.

    ``images``: frame files to time (default: the bench's own, ``data/sequence``).
    Returns the parsed JSON. Raises ``RuntimeError`` when the bench exits non-zero.
    """
    from needleloc import cli

    argv = ["bench", "--json", "--quiet", "--repeat", str(int(repeat)), "--pixel-mm", "0.06"]
    argv += [str(p) for p in (images or [])]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = cli.main(argv)
    lines = [ln for ln in buf.getvalue().splitlines() if ln.strip().startswith("{")]
    if code != 0 or not lines:
        raise RuntimeError(f"needleloc bench exited with {code}: {buf.getvalue()[-500:]}")
    res = json.loads(lines[-1])
    folder = Path(out) / "bench"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "bench.json").write_text(json.dumps(res, indent=1) + "\n")
    return res


# ----------------------------------------------------------------------------- notebooks
def run_notebooks(out_dir: Path, nb_dir: Path = NOTEBOOKS, *, pattern: str = "[0-9][0-9]_*.ipynb",
                  timeout: int = 180, kernel_name: str = "python3") -> list[dict]:
    """Execute every notebook ``nb_dir/pattern`` and render it to ``out_dir/<name>.html``.

    Each notebook is read into memory and executed with nbclient from a
    temporary folder holding a copy of it and of the helper package beside
    it, ``coursework/`` (the working directory of its kernel), so the
    repository's files are never written and stay without outputs. A
    notebook that raises is still rendered (with the error in its cell) and
    reported; the others go on.

    Returns
    -------
    list of dict
        One per notebook: ``name``, ``ok``, ``seconds``, ``html`` (path or None),
        ``error`` (None, or the exception's first line).
    """
    import nbformat
    from nbclient import NotebookClient
    from nbconvert import HTMLExporter

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    exporter = HTMLExporter()
    results = []
    for src in sorted(Path(nb_dir).glob(pattern)):
        rec = dict(name=src.name, ok=False, seconds=0.0, html=None, error=None)
        t0 = time.perf_counter()
        nb = None
        try:
            with tempfile.TemporaryDirectory(prefix="nb_") as tmp:
                copy = Path(tmp) / src.name
                shutil.copyfile(src, copy)
                helpers = Path(nb_dir) / "coursework"   # the notebooks' helper package, a sibling import
                if helpers.is_dir():
                    shutil.copytree(helpers, Path(tmp) / helpers.name,
                                    ignore=shutil.ignore_patterns("__pycache__"))
                nb = nbformat.read(copy, as_version=4)
                client = NotebookClient(nb, timeout=timeout, kernel_name=kernel_name,
                                        resources={"metadata": {"path": tmp}})
                # the kernel's own log (e.g. ipykernel's "running over TCP" warning) is not the
                # notebook's output: errors still arrive as cell outputs and fail the notebook
                client.execute(stderr=subprocess.DEVNULL)
            rec["ok"] = True
        except Exception as exc:   # a failing notebook is reported, the others go on
            msg = str(exc).strip().splitlines()
            rec["error"] = f"{type(exc).__name__}: " + (msg[-1] if msg else "")
        rec["seconds"] = round(time.perf_counter() - t0, 2)
        if nb is not None:
            try:
                body, _ = exporter.from_notebook_node(nb)
                f = out_dir / (src.stem + ".html")
                f.write_text(body, encoding="utf-8")
                rec["html"] = str(f)
            except Exception as exc:
                rec["ok"] = False
                rec["error"] = (rec["error"] or "") + f" (HTML export failed: {exc})"
        results.append(rec)
    return results


# ----------------------------------------------------------------------------- summary
def _f(v, nd=2, unit=""):
    return "n/a" if v is None else f"{v:.{nd}f}{unit}"


def summary_rows(report=None, tracking=None, bench=None) -> list[tuple[str, str, str]]:
    """(metric, this toolkit, source) rows of the summary table; 'n/a' where a part is missing."""
    m = report.metrics() if report is not None else {}
    e = tracking["errors"] if tracking else {}
    rows = [
        ("RMS angle error (deg)", _f(m.get("angle_rms_deg")), f"{SOURCE['angle_rms_deg']:.2f}"),
        ("RMS tip error (mm)", _f(m.get("tip_rms_mm")), f"{SOURCE['tip_rms_mm']:.2f}"),
        ("detection (needle images)",
         f"{m['n_detected']}/{m['n_needle']}" if m else "n/a", SOURCE["detection"]),
        ("no-needle images rejected",
         f"{m['n_rejected']}/{m['n_no_needle']}" if m else "n/a", "not reported"),
        ("tracking, filtered tip RMS (mm)", _f(e.get("filtered_rms_mm")), SOURCE["tracking_rms_mm"]),
    ]
    b = bench or {}
    seq = b.get("sequential_ms", (b.get("total") or {}).get("mean_ms"))
    rows += [
        ("ms per frame, sequential", _f(seq, 1), f"{SOURCE['sequential_ms']:.2f}"),
        ("ms per frame, pipelined", _f(b.get("pipelined_ms"), 1), f"{SOURCE['pipelined_ms']:.2f}"),
        ("speed-up", _f(b.get("speedup")), f"{SOURCE['speedup']:.2f}"),
    ]
    return rows


def format_summary(rows, *, bench=None, parts=None) -> str:
    """The summary table as text (with the bins/cores note and the parts' status)."""
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len("this toolkit"), *(len(r[1]) for r in rows))
    lines = [f"{'metric':<{w0}}  {'this toolkit':>{w1}}  source",
             f"{'-' * w0}  {'-' * w1}  {'-' * 24}"]
    lines += [f"{a:<{w0}}  {b:>{w1}}  {c}" for a, b, c in rows]
    lines.append("")
    lines.append("Source: real phantom images vs an optical tracker (1 mm / 1 deg), C++ on a Xeon 2 GHz "
                 "with 4 bins; here: simulated PyMUST images vs exact truth, Python.")
    if bench and "bins" in bench:
        lines.append(f"Pipelined: {len(bench['bins'])} bins, one {bench.get('backend', 'process')} per bin, "
                     f"{bench.get('cores')} cores; sequential = OpenCV 1 thread "
                     f"(data: {bench.get('source', '?')}, {bench.get('frames')} frames x "
                     f"{bench.get('repeat')} repeats).")
    if parts:
        lines.append("")
        lines.append("Parts: " + ", ".join(f"{k} {'ok' if ok else 'FAILED'}" for k, ok in parts.items()))
    return "\n".join(lines)


# ----------------------------------------------------------------------------- job
def run(out: Path, *, skip_notebooks: bool = False, skip_bench: bool = False, bench_repeat: int = 2,
        bench_images=None, nb_dir: Path = NOTEBOOKS, sequence: Path = SEQUENCE) -> dict:
    """Run every part of the main job into ``out``; returns what each part produced.

    Returns
    -------
    dict
        ``parts`` (name -> True/False/None for skipped), ``report``, ``evaluation``
        (:func:`evaluation_part`), ``tracking``,
        ``bench``, ``notebooks`` (list from :func:`run_notebooks`), ``summary`` (text)
        and ``exit_code`` (0 when every part ran, 1 otherwise).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    parts: dict[str, bool | None] = {}
    res: dict = dict(report=None, evaluation=None, tracking=None, bench=None, notebooks=[])

    def part(name, fn):
        print(f"\n===== {name} =====", flush=True)
        t0 = time.perf_counter()
        try:
            value = fn()
        except Exception:
            traceback.print_exc()
            print(f"[{name}] FAILED (see the traceback above); going on", flush=True)
            parts[name] = False
            return None
        parts[name] = True
        print(f"[{name}] done in {time.perf_counter() - t0:.1f} s", flush=True)
        return value

    def needle():
        from needleloc import demo

        report, written = demo.run(out)
        print(report.summary())
        print(f"-> {out / 'needle'}/ (results.csv, summary.txt, "
              f"{sum(1 for f in written if f.parent.name == 'overlays')} overlays)")
        return report

    def phantom():
        from phantomkit import demo

        written = demo.run(out)
        print(f"-> {len(written)} files in {out / 'phantom'}/")
        return written

    def tracking():
        tr = track_part(out, sequence)
        e, el = tr["errors"], tr["errors_locate"]
        print(f"difference measure: filtered tip RMS {_f(e['filtered_rms_mm'])} mm over "
              f"{e['n_filtered']}/{e['n_needle']} needle frames; raw {_f(e['raw_rms_mm'])} mm over {e['n_raw']}")
        if el:
            print(f"single-frame localizer (measure='locate'): filtered tip RMS {_f(el['filtered_rms_mm'])} mm "
                  f"({el['n_without_estimate']} needle frames without an estimate)")
        print(f"-> {out / 'tracking'}/track.csv, errors.json")
        return tr

    def sequences():
        rows = sequences_part(out)
        for r in rows:
            m = r["metrics"]
            print(f"  {r['sequence']:<22} {r['measure']:<10} RMS {_f(m['rms_mm'], 3)} mm, max "
                  f"{_f(m['max_mm'], 3)} mm, first detection frame {m['first_detection']} "
                  f"({_f(m['first_detection_shaft_mm'], 1)} mm of shaft)")
        print(f"-> {out / 'tracking'}/sequences.json, sequences.txt")
        return rows

    def gif():
        tr = res["tracking"]
        if tr is None:
            raise RuntimeError("no track to draw (the tracking part failed)")
        f = write_gif(out / "tracking" / "tracked.gif", tr["records"], tr["seq"])
        print(f"-> {f} ({len(tr['records'])} frames)")
        return f

    def bench():
        b = bench_part(out, repeat=bench_repeat, images=bench_images)
        print(f"locate: {b['total']['mean_ms']:.1f} ms per frame (median {b['total']['median_ms']:.1f}); "
              f"sequential {_f(b.get('sequential_ms'), 1)} ms, pipelined {_f(b.get('pipelined_ms'), 1)} ms, "
              f"speed-up {_f(b.get('speedup'))}")
        print(f"-> {out / 'bench' / 'bench.json'}")
        return b

    def notebooks():
        recs = run_notebooks(out / "notebooks", nb_dir)
        for r in recs:
            print(f"  {r['name']:<32} {'ok' if r['ok'] else 'FAILED'}  {r['seconds']:6.1f} s"
                  + (f"  {r['error']}" if r["error"] else ""))
        res["notebooks"] = recs
        bad = [r["name"] for r in recs if not r["ok"]]
        if not recs:
            print("  (no notebooks found)")
        print(f"-> {out / 'notebooks'}/ ({sum(r['html'] is not None for r in recs)} HTML files)")
        if bad:
            raise RuntimeError(f"{len(bad)} notebook(s) failed: {', '.join(bad)}")
        return recs

    def evaluation():
        rows = evaluation_part(out)
        print(format_evaluation(rows))
        print(f"-> {out / 'evaluation'}/ (one folder per set, summary.txt)")
        return rows

    res["report"] = part("needle localization (data/samples)", needle)
    res["evaluation"] = part("evaluation sets (real frames, hybrid, realistic)", evaluation)
    part("phantom planner", phantom)
    res["tracking"] = part("tracking (data/sequence)", tracking)
    part("tracked GIF", gif)
    res["sequences"] = part("tracking, every sequence (data/sequence*)", sequences)
    if skip_bench:
        parts["benchmark"] = None
    else:
        res["bench"] = part("benchmark (needleloc bench)", bench)
    if skip_notebooks:
        parts["notebooks"] = None
    else:
        part("notebooks -> HTML", notebooks)

    shown = {k: v for k, v in parts.items() if v is not None}
    rows = summary_rows(res["report"], res["tracking"], res["bench"])
    text = format_summary(rows, bench=res["bench"], parts=shown)
    if res["evaluation"]:
        text += "\n\nEvaluation sets (never fitted or tuned on):\n" + format_evaluation(res["evaluation"])
    (out / "summary.txt").write_text(text + "\n")
    (out / "summary.json").write_text(json.dumps(
        {"rows": [dict(metric=a, toolkit=b, source=c) for a, b, c in rows],
         "parts": parts, "notebooks": res["notebooks"]}, indent=1) + "\n")
    print("\n===== summary: this toolkit next to the source =====\n")
    print(text)
    print(f"\nResults written to: {out}/")
    res.update(parts=parts, summary=text, exit_code=0 if all(v is not False for v in parts.values()) else 1)
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m needleloc.mainjob", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out", help="output folder (default out/)")
    ap.add_argument("--skip-notebooks", action="store_true", help="do not execute and render the notebooks")
    ap.add_argument("--skip-bench", action="store_true", help="do not run the benchmark")
    ap.add_argument("--bench-repeat", type=int, default=2, metavar="N",
                    help="passes of the benchmark over the frames (default 2)")
    args = ap.parse_args(argv)
    if args.bench_repeat < 1:
        ap.error("--bench-repeat must be >= 1")
    res = run(Path(args.out), skip_notebooks=args.skip_notebooks, skip_bench=args.skip_bench,
              bench_repeat=args.bench_repeat)
    return res["exit_code"]


if __name__ == "__main__":
    sys.exit(main())
