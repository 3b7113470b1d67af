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
                  comparison, the single-frame localizer), ``tracked.gif`` (a title, then
                  every frame at full resolution: measured tip red, filtered tip green,
                  truth magenta, a caption band with the decision and the error) and
                  ``sequences.json`` / ``sequences.txt``: data/sequence, the development
                  sequences ``data/sequence_dev*`` and the unseen sequences (every
                  other ``data/sequence_*``) scored with both measures
                  (:func:`needleloc.evaluate.evaluate_sequence`: RMS, largest error, first
                  detection, beside the targets);
- ``bench/bench.json``  ``needleloc bench --json`` (per-stage times, the reference budget,
                  the bin-packed pipeline, ``per_frame_ms``);
- ``notebooks/NN_*.html``  every teaching notebook executed (in a temporary copy, so the
                  repository's files stay without outputs) and rendered to HTML that works
                  offline: MathJax from ``notebooks/mathjax/`` (copied from the locked
                  package jupyter-server-mathjax), each widget as a snapshot of its output;
- ``summary.txt`` and ``summary.json``  the summary table printed at the end: accuracy
                  next to the source's figures and timing next to its sequential / bin-packed ms;
- ``index.html``  one page linking all of it (:func:`write_index`).

Every time per frame is **warm, per frame, median** (:data:`needleloc.cli.TIMING_DEFINITION`),
in the log, the summary, ``bench.json`` and the README alike.

The log is short: one line per part and one or two with its result and where it went;
the details (recipes, tables, per-image rows) are in the files.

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

#: The evaluation sets, in the order of the table, and their kind: never fitted or tuned on, but
#: for the 11 frames of ``real/no-needle`` that are also backgrounds of ``hybrid/dev``
EVAL_SETS = (("real/needle", "real"), ("real/no-needle", "real"), ("hybrid/eval", "eval"),
             ("realistic/linear_eval", "eval"), ("realistic/convex_eval", "eval"),
             ("realistic/artefacts_eval", "eval"))

__all__ = ["run", "main", "run_notebooks", "copy_for_execution", "render_offline", "embed_widget_snapshots",
           "widget_snapshot_html", "install_mathjax", "write_index", "per_frame", "track_part", "write_gif", "bench_part",
           "sequences_part", "sequence_use", "unseen_sequences", "development_sequences",
           "evaluation_part", "format_evaluation", "fitted_backgrounds", "summary_rows", "format_summary", "SOURCE", "EVAL_SETS"]


# ----------------------------------------------------------------------------- evaluation sets
def evaluation_part(out: Path, data: Path = ROOT / "data", sets=EVAL_SETS) -> list[dict]:
    """The localizer on every evaluation set present under ``data``.

    Writes ``out/evaluation/<set>/`` (:func:`needleloc.demo.run`: ``results.csv``,
    ``summary.txt``, overlays) for each set whose ``truth.json`` exists, and
    ``out/evaluation/summary.txt`` (:func:`format_evaluation`). Returns one dict per set:
    ``set``, ``kind`` (``real`` or ``eval``), ``metrics`` (``EvaluationReport.metrics()``)
    and ``n_within_tip`` (needle frames with the axis within 5 deg and the tip within
    1.5 mm: the real frames' target); for a set holding frames the score was fitted on
    (:func:`fitted_backgrounds`), ``no_needle_fitted`` and ``no_needle_unseen``: (rejected,
    frames) of each part.
    """
    from needleloc import demo

    rows = []
    fitted = fitted_backgrounds(data)
    for name, kind in sets:
        truth = Path(data) / name / "truth.json"
        if not truth.exists():
            continue
        report, _ = demo.run(Path(out) / "evaluation", truth, folder=name.replace("/", "_"))
        n_tip = sum(1 for r in report.rows if r.needle and r.found and r.angle_error_deg is not None
                    and r.angle_error_deg <= 5.0 and r.tip_error_mm is not None and r.tip_error_mm <= 1.5)
        row = dict(set=name, kind=kind, metrics=report.metrics(), n_within_tip=n_tip)
        empty = [r for r in report.rows if not r.needle]
        seen = [r for r in empty if Path(r.image).stem in fitted]
        if seen:
            unseen = [r for r in empty if Path(r.image).stem not in fitted]
            row["no_needle_fitted"] = (sum(not r.found for r in seen), len(seen))
            row["no_needle_unseen"] = (sum(not r.found for r in unseen), len(unseen))
        rows.append(row)
    text = format_evaluation(rows)
    (Path(out) / "evaluation").mkdir(parents=True, exist_ok=True)
    (Path(out) / "evaluation" / "summary.txt").write_text(text + "\n")
    return rows


def fitted_backgrounds(data: Path = ROOT / "data") -> set:
    """Names (stems) of the real frames the needle score was fitted on as frames without a needle:
    the backgrounds of ``data/hybrid/dev`` (empty if that set is not made)."""
    f = Path(data) / "hybrid" / "dev" / "truth.json"
    if not f.is_file():
        return set()
    return {im["background"] for im in json.loads(f.read_text()).get("images", []) if im.get("background")}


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
    for r in rows:
        if "no_needle_fitted" in r:
            (kf, nf), (ku, nu) = r["no_needle_fitted"], r["no_needle_unseen"]
            lines += ["", f"{r['set']}: {nf} of its frames are backgrounds of hybrid/dev, which the score was "
                          f"fitted on ({kf}/{nf} rejected); of the {nu} unseen ones {ku}/{nu} are rejected."]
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


def write_gif(path: Path, records, seq, *, fps: float | None = None, errors: dict | None = None,
              name: str = "data/sequence") -> Path:
    """Animated GIF of a tracked sequence: a title picture, then one GIF frame per sequence
    frame, at the frames' full resolution.

    :func:`needleloc.track.write_track_gif`: each frame is the B-mode image with
    the truth (magenta ``+``), the measured tip (red ``x``, orange when the
    tracker rejected it), the prediction (blue dot) and the Kalman-filtered
    tip (green circle), and a caption band (frame, decision, error in mm, the
    legend). The title (2.5 s, on the last frame with a tip: the needle, not
    plain speckle) names the sequence, the frame where the needle is first measured
    and, with ``errors`` (:func:`needleloc.track.track_errors`), the RMS error.
    """
    from needleloc.track import write_track_gif

    if not records:
        raise ValueError("no records to draw")
    fps = float(seq.get("fps") or 30.0) if fps is None else float(fps)
    first = next((r.frame for r in records if r.tip is not None), None)
    title = [f"Kalman tip tracking: {name}",
             f"{len(records)} frames at {fps:g} fps"
             + (f", pixel {seq['pixel_mm']:g} mm" if seq.get("pixel_mm") else ""),
             "needle first measured at frame " + (str(first) if first is not None else "-")]
    if errors and errors.get("filtered_rms_mm") is not None:
        title.append(f"filtered tip RMS error {errors['filtered_rms_mm']:.2f} mm")
    return write_track_gif(path, seq["paths"][:len(records)], records,
                           truth_tips=seq["tips"][:len(records)], pixel_mm=seq.get("pixel_mm"), fps=fps,
                           title=title)


_USE_TEXT = {"tuned": "the tracker's parameters were set on it", "development": "development sequence, looked at",
             "unseen": "unseen, never tuned on"}


def sequence_use(folder) -> str:
    """What a sequence folder is for: ``"tuned"`` (``data/sequence``, the tracker's
    parameters were set on it), ``"development"`` (``data/sequence_dev*``, looked at while
    developing) or ``"unseen"`` (every other ``data/sequence_*``: never tuned on)."""
    name = Path(folder).name
    if name == "sequence":
        return "tuned"
    return "development" if name.startswith("sequence_dev") else "unseen"


def _sequence_folders(data: Path, use: str) -> list[Path]:
    return sorted(p for p in Path(data).glob("sequence_*")
                  if (p / "truth.json").is_file() and sequence_use(p) == use)


def unseen_sequences(data: Path = ROOT / "data") -> list[Path]:
    """The folders ``data/sequence_*`` that hold a ``truth.json`` and are not development
    sequences (``sequence_dev*``): the unseen tracking sequences, never tuned on."""
    return _sequence_folders(data, "unseen")


def development_sequences(data: Path = ROOT / "data") -> list[Path]:
    """The development sequences ``data/sequence_dev*`` that hold a ``truth.json``."""
    return _sequence_folders(data, "development")


def sequences_part(out: Path, sequences=None) -> list[dict]:
    """Score the tracker on ``data/sequence``, the development and the unseen sequences, both measures.

    Writes ``tracking/sequences.json`` (one entry per sequence and measure: its ``use``,
    :func:`sequence_use`, and :meth:`needleloc.evaluate.SequenceReport.metrics`) and
    ``tracking/sequences.txt`` (their summaries, the targets beside).
    """
    from needleloc.evaluate import evaluate_sequence

    if sequences is None:
        seqs = [SEQUENCE] + development_sequences() + unseen_sequences()
    else:
        seqs = [Path(p) for p in sequences]
    rows, texts = [], []
    for d in seqs:
        use = sequence_use(d)
        name = str(d.relative_to(ROOT)) if d.is_relative_to(ROOT) else str(d)
        for measure in ("locate", "difference"):
            rep = evaluate_sequence(d / "truth.json", measure=measure)
            rows.append(dict(sequence=name, use=use, measure=measure, metrics=rep.metrics()))
            texts.append(f"[{name}: {_USE_TEXT[use]}]\n" + rep.summary())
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
#: Where the rendered notebooks find MathJax: a copy of the files of the locked package
#: ``jupyter-server-mathjax`` (MathJax 2.7) next to the HTML, so that equations render
#: without network access (nbconvert's default loads MathJax from a CDN).
MATHJAX_DIR = "mathjax"
MATHJAX_CONFIG = "TeX-AMS-MML_HTMLorMML-full,Safe"
#: jupyter-server-mathjax ships the STIX-Web fonts only (as Jupyter's own pages use it):
#: without this, MathJax looks for its TeX fonts and fails on stretchy delimiters and
#: primes ("Math Processing Error").
MATHJAX_FONTS = ('<script type="text/x-mathjax-config">MathJax.Hub.Config({"HTML-CSS": '
                 '{availableFonts: [], preferredFont: null, webFont: "STIX-Web", imageFont: null}});'
                 "</script>\n")
WIDGET_STATE = "application/vnd.jupyter.widget-state+json"
WIDGET_VIEW = "application/vnd.jupyter.widget-view+json"


def copy_for_execution(src: Path, tmp: Path) -> Path:
    """Copy notebook ``src`` into the temporary folder ``tmp`` where it is executed.

    The kernel runs with ``tmp`` as its working directory, so the repository's
    ``notebooks/`` are never written and stay without outputs; the helper package
    beside the notebooks (``coursework/``) is copied with it, as the notebooks
    import it from their own folder. This is the one place that decides what a
    notebook's execution copy holds.
    """
    copy = Path(tmp) / Path(src).name
    shutil.copyfile(src, copy)
    helpers = Path(src).parent / "coursework"      # the notebooks' helper package, a sibling import
    if helpers.is_dir() and not (Path(tmp) / helpers.name).exists():
        shutil.copytree(helpers, Path(tmp) / helpers.name, ignore=shutil.ignore_patterns("__pycache__"))
    return copy


def mathjax_source() -> Path:
    """The MathJax 2 files shipped by the package ``jupyter-server-mathjax``."""
    import jupyter_server_mathjax

    static = Path(jupyter_server_mathjax.__file__).parent / "static"
    if not (static / "MathJax.js").is_file():
        raise FileNotFoundError(f"MathJax.js not found in {static} (is jupyter-server-mathjax installed?)")
    return static


def install_mathjax(out_dir: Path) -> Path:
    """Copy MathJax (:func:`mathjax_source`) to ``out_dir/mathjax`` (once); return that folder."""
    dest = Path(out_dir) / MATHJAX_DIR
    if not (dest / "MathJax.js").is_file():
        shutil.copytree(mathjax_source(), dest, dirs_exist_ok=True)
    return dest


def _html_escape(text: str) -> str:
    import html

    return html.escape(str(text), quote=True)


def _widget_output_html(o: dict) -> str:
    """One output of a widget Output as HTML: an image, HTML, or text."""
    data = o.get("data") or {}
    if o.get("output_type") == "stream":
        return f"<pre>{_html_escape(o.get('text', ''))}</pre>"
    if o.get("output_type") == "error":
        return f"<pre>{_html_escape(o.get('ename', ''))}: {_html_escape(o.get('evalue', ''))}</pre>"
    for mime in ("image/png", "image/jpeg"):
        if mime in data:
            b64 = "".join(data[mime]) if isinstance(data[mime], list) else data[mime]
            return f'<img alt="widget output" src="data:{mime};base64,{b64.strip()}">'
    if "image/svg+xml" in data:
        svg = data["image/svg+xml"]
        return "".join(svg) if isinstance(svg, list) else svg
    if "text/html" in data:
        h = data["text/html"]
        return "".join(h) if isinstance(h, list) else h
    if "text/plain" in data:
        t = data["text/plain"]
        return f"<pre>{_html_escape(''.join(t) if isinstance(t, list) else t)}</pre>"
    return ""


def widget_snapshot_html(model_id: str, state: dict) -> str | None:
    """A static picture of the widget ``model_id``: its controls' values and its outputs.

    ``state`` is the notebook's saved widget state (``model_id -> {model_name,
    state}``, as nbclient stores it). The widget tree is walked from the view's
    model (children ``IPY_MODEL_<id>``): every control with a description and a
    value is listed as ``description = value``, every ``Output`` widget's current
    outputs are embedded (images as base64). Returns None when the model is
    not in the state.
    """
    if model_id not in state:
        return None
    controls, outputs, seen = [], [], set()

    def walk(mid):
        if mid in seen or mid not in state:
            return
        seen.add(mid)
        m = state[mid]
        st = m.get("state", {})
        name = m.get("model_name", "")
        if name == "OutputModel":
            outputs.extend(st.get("outputs", []))
        elif "value" in st and name not in ("HTMLModel", "HTMLMathModel", "LabelModel"):
            desc = st.get("description") or name.replace("Model", "")
            controls.append(f"{desc} = {st['value']}")
        elif name in ("HTMLModel", "HTMLMathModel", "LabelModel") and st.get("value"):
            outputs.append({"output_type": "display_data", "data": {"text/html": str(st["value"])}})
        for ch in st.get("children", []) or []:
            if isinstance(ch, str) and ch.startswith("IPY_MODEL_"):
                walk(ch[len("IPY_MODEL_"):])

    walk(model_id)
    parts = ['<div class="widget-snapshot" style="border:1px solid #ccc;padding:6px;margin:4px 0">',
             '<div class="widget-snapshot-caption" style="font-size:90%;color:#555">'
             "Widget as it was when the notebook ran"
             + (": " + _html_escape(", ".join(controls)) if controls else "")
             + " (move it in JupyterLab: <code>make lab</code>)</div>"]
    parts += [_widget_output_html(o) for o in outputs]
    parts.append("</div>")
    return "\n".join(parts)


def embed_widget_snapshots(nb) -> int:
    """Replace every widget view in ``nb``'s outputs by :func:`widget_snapshot_html`.

    The rendered HTML then needs no widget manager (which nbconvert would load
    from a CDN, and which could not run the widgets' Python callbacks anyway):
    it shows each widget's current output as an image. The saved widget state is
    removed from the metadata, so nbconvert adds no widget script. Returns the
    number of widgets replaced.
    """
    state = (nb.metadata.get("widgets") or {}).get(WIDGET_STATE, {}).get("state", {})
    n = 0
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        new = []
        for o in cell.get("outputs", []):
            view = (o.get("data") or {}).get(WIDGET_VIEW) if o.get("output_type") in (
                "display_data", "execute_result") else None
            html = widget_snapshot_html(view.get("model_id", ""), state) if view else None
            if view is None:
                new.append(o)
                continue
            if html is None:
                html = ('<div class="widget-snapshot">(widget not saved: '
                        + _html_escape((o.get("data") or {}).get("text/plain", "")) + ")</div>")
            new.append(nbformat_output(html))
            n += 1
        cell.outputs = new
    nb.metadata.pop("widgets", None)
    return n


def nbformat_output(html: str):
    from nbformat.v4 import new_output

    return new_output("display_data", data={"text/html": html, "text/plain": "(widget snapshot)"})


def offline_exporter():
    """nbconvert's HTMLExporter with MathJax from ``mathjax/`` next to the HTML (no CDN)."""
    from nbconvert import HTMLExporter

    return HTMLExporter(mathjax_url=f"{MATHJAX_DIR}/MathJax.js?config={MATHJAX_CONFIG}",
                        require_js_url="")


def render_offline(nb, path: Path, exporter=None) -> Path:
    """Write ``nb`` (executed) as a self-contained HTML file that needs no network.

    Widgets become snapshots (:func:`embed_widget_snapshots`), MathJax is loaded
    from ``mathjax/`` beside the file (:func:`install_mathjax`), the (unused)
    require.js tag is dropped.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    install_mathjax(path.parent)
    embed_widget_snapshots(nb)
    body, _ = (exporter or offline_exporter()).from_notebook_node(nb)
    body = body.replace('<script src=""></script>', "")
    tag = f'<script src="{MATHJAX_DIR}/MathJax.js'
    body = body.replace(tag, MATHJAX_FONTS + tag, 1)
    path.write_text(body, encoding="utf-8")
    return path


def run_notebooks(out_dir: Path, nb_dir: Path = NOTEBOOKS, *, pattern: str = "[0-9][0-9]_*.ipynb",
                  timeout: int = 180, kernel_name: str = "python3") -> list[dict]:
    """Execute every notebook ``nb_dir/pattern`` and render it to ``out_dir/<name>.html``.

    Each notebook is executed with nbclient in a temporary copy
    (:func:`copy_for_execution`: the notebook and the helper package beside it,
    ``coursework/``), so the repository's files are never written and
    stay without outputs, then rendered for offline reading (:func:`render_offline`:
    MathJax next to the HTML, widgets as snapshots of their output). A notebook
    that raises is still rendered (with the error in its cell) and reported; the
    others go on.

    Returns
    -------
    list of dict
        One per notebook: ``name``, ``ok``, ``seconds``, ``html`` (path or None),
        ``error`` (None, or the exception's first line).
    """
    import nbformat
    from nbclient import NotebookClient

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    exporter = offline_exporter()
    results = []
    for src in sorted(Path(nb_dir).glob(pattern)):
        rec = dict(name=src.name, ok=False, seconds=0.0, html=None, error=None)
        t0 = time.perf_counter()
        nb = None
        try:
            with tempfile.TemporaryDirectory(prefix="nb_") as tmp:
                copy = copy_for_execution(src, Path(tmp))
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
                rec["html"] = str(render_offline(nb, out_dir / (src.stem + ".html"), exporter))
            except Exception as exc:
                rec["ok"] = False
                rec["error"] = (rec["error"] or "") + f" (HTML export failed: {exc})"
        results.append(rec)
    return results


# ----------------------------------------------------------------------------- summary
def _f(v, nd=2, unit=""):
    return "n/a" if v is None else f"{v:.{nd}f}{unit}"


def per_frame(bench) -> dict:
    """The bench's per-frame times by the toolkit's one definition (warm, per frame, median).

    :func:`needleloc.cli.per_frame_ms`; ``{}`` without a bench.
    """
    from needleloc.cli import per_frame_ms

    if not bench:
        return {}
    return bench.get("per_frame_ms") or per_frame_ms(bench)


def summary_rows(report=None, tracking=None, bench=None) -> list[tuple[str, str, str]]:
    """(metric, this toolkit, source) rows of the summary table; 'n/a' where a part is missing.

    Times are per frame, warm, median (:func:`per_frame`; the source gives means).
    """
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
    p = per_frame(bench)
    rows += [
        ("ms per frame, sequential", _f(p.get("sequential", p.get("locate")), 1), f"{SOURCE['sequential_ms']:.2f}"),
        ("ms per frame, pipelined", _f(p.get("pipelined"), 1), f"{SOURCE['pipelined_ms']:.2f}"),
        ("speed-up", _f(p.get("speedup")), f"{SOURCE['speedup']:.2f}"),
    ]
    return rows


def format_summary(rows, *, bench=None, parts=None) -> str:
    """The summary table as text (with the timing definition, the bins/cores note and the parts' status)."""
    from needleloc.cli import TIMING_DEFINITION

    w0 = max(len(r[0]) for r in rows)
    w1 = max(len("this toolkit"), *(len(r[1]) for r in rows))
    lines = [f"{'metric':<{w0}}  {'this toolkit':>{w1}}  source",
             f"{'-' * w0}  {'-' * w1}  {'-' * 24}"]
    lines += [f"{a:<{w0}}  {b:>{w1}}  {c}" for a, b, c in rows]
    lines.append("")
    lines.append("Source: real phantom images vs an optical tracker (1 mm / 1 deg), C++ on a Xeon 2 GHz "
                 "with 4 bins; here: simulated PyMUST images vs exact truth, Python.")
    lines.append(f"ms per frame: {TIMING_DEFINITION} (the source's are means).")
    if bench and "bins" in bench:
        lines.append(f"Pipelined: {len(bench['bins'])} bins, one {bench.get('backend', 'process')} per bin, "
                     f"{bench.get('cores')} cores; sequential = OpenCV 1 thread "
                     f"(data: {bench.get('source', '?')}, {bench.get('frames')} frames x "
                     f"{bench.get('repeat')} repeats).")
    if parts:
        lines.append("")
        lines.append("Parts: " + ", ".join(f"{k} {'ok' if ok else 'FAILED'}" for k, ok in parts.items()))
    return "\n".join(lines)


# ----------------------------------------------------------------------------- index page
def _rel(path: Path, out: Path) -> str:
    import urllib.parse

    return urllib.parse.quote(Path(path).relative_to(out).as_posix())


def _gallery(out: Path, folder: Path, limit: int | None = None) -> str:
    from html import escape

    pngs = sorted(Path(folder).glob("*.png"))
    if not pngs:
        return "<p>(no overlays)</p>"
    shown = pngs if limit is None else pngs[:limit]
    cells = [f'<a href="{_rel(p, out)}" title="{escape(p.stem)}"><figure><img loading="lazy" '
             f'src="{_rel(p, out)}" alt="{escape(p.stem)}"><figcaption>{escape(p.stem)}</figcaption>'
             f"</figure></a>" for p in shown]
    more = "" if len(shown) == len(pngs) else f"<p>... and {len(pngs) - len(shown)} more in " \
        f'<a href="{_rel(folder, out)}/">{escape(folder.relative_to(out).as_posix())}/</a></p>'
    return '<div class="gallery">' + "".join(cells) + "</div>" + more


def write_index(out: Path, res: dict) -> Path:
    """``out/index.html``: one page linking every result of the job.

    The summary table, the overlays as galleries of thumbnails (the sample
    images and each evaluation set), the tracking GIF and files, the rendered
    notebooks, the bench and the phantom plan. Links are relative: the page
    works from the folder, offline, and after copying it elsewhere.
    """
    from html import escape

    from needleloc.cli import TIMING_DEFINITION

    out = Path(out)

    def link(p: Path, text: str | None = None) -> str:
        return (f'<a href="{_rel(p, out)}">{escape(text or p.relative_to(out).as_posix())}</a>'
                if p.exists() else f"{escape(text or p.name)} (missing)")

    summary = (out / "summary.txt").read_text() if (out / "summary.txt").is_file() else "(no summary)"
    h = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
         "<title>needleloc main job: results</title>",
         "<style>body{font-family:sans-serif;margin:1.5em;max-width:1200px}"
         "pre{background:#f6f6f6;padding:8px;white-space:pre-wrap;font-size:13px}"
         ".gallery{display:flex;flex-wrap:wrap;gap:6px}.gallery figure{margin:0;width:170px}"
         ".gallery img{width:170px;height:128px;object-fit:cover;border:1px solid #bbb}"
         ".gallery figcaption{font-size:11px;overflow:hidden;white-space:nowrap;text-overflow:ellipsis}"
         "h2{border-bottom:1px solid #ddd;margin-top:1.5em}</style></head><body>",
         "<h1>needleloc main job: results</h1>",
         f"<p>Written by <code>make demo</code> (<code>python -m needleloc.mainjob --out {escape(str(out))}</code>) "
         f"on {time.strftime('%Y-%m-%d %H:%M')}. Every link is relative to this folder.</p>",
         "<h2>Contents</h2><ul>"
         '<li><a href="#summary">Summary</a></li><li><a href="#needle">Needle localization: overlays</a></li>'
         '<li><a href="#evaluation">Evaluation sets</a></li><li><a href="#tracking">Tracking</a></li>'
         '<li><a href="#notebooks">Notebooks</a></li><li><a href="#bench">Benchmark</a></li>'
         '<li><a href="#phantom">Phantom plan</a></li></ul>',
         '<h2 id="summary">Summary: this toolkit next to the source</h2>', f"<pre>{escape(summary)}</pre>",
         '<h2 id="needle">Needle localization on the sample images</h2>',
         f"<p>{link(out / 'needle' / 'summary.txt')}, {link(out / 'needle' / 'results.csv')}. "
         "Overlays: axis green, ROI amber, tip red, truth magenta.</p>",
         _gallery(out, out / "needle" / "overlays"),
         '<h2 id="evaluation">Evaluation sets (never tuned on; half of real/no-needle are backgrounds '
         'the score was fitted on, see the summary)</h2>',
         f"<p>{link(out / 'evaluation' / 'summary.txt')}</p>"]
    for name, _ in EVAL_SETS:
        d = out / "evaluation" / name.replace("/", "_")
        if d.is_dir():
            h.append(f"<h3>{escape(name)}</h3><p>{link(d / 'summary.txt')}, {link(d / 'results.csv')}</p>")
            h.append(_gallery(out, d / "overlays", limit=24))
    gif = out / "tracking" / "tracked.gif"
    h += ['<h2 id="tracking">Tracking (Kalman filter, data/sequence)</h2>',
          f"<p>{link(out / 'tracking' / 'track.csv')}, {link(out / 'tracking' / 'errors.json')}, "
          f"{link(out / 'tracking' / 'sequences.txt')} (every sequence, both measures), "
          f"{link(out / 'tracking' / 'sequences.json')}</p>",
          f'<p><img src="{_rel(gif, out)}" alt="tracked sequence"></p>' if gif.is_file() else "<p>(no GIF)</p>",
          '<h2 id="notebooks">Teaching notebooks, executed and rendered</h2>',
          "<p>Equations and widgets render without network access (MathJax from "
          "<code>notebooks/mathjax/</code>; each widget as it was when the notebook ran).</p><ul>"]
    for r in res.get("notebooks") or []:
        status = "" if r.get("ok") else f" <b>FAILED</b>: {escape(str(r.get('error')))}"
        p = out / "notebooks" / (Path(r["name"]).stem + ".html")
        h.append(f"<li>{link(p, Path(r['name']).stem)} ({r.get('seconds', 0):.0f} s){status}</li>")
    if not res.get("notebooks"):
        h.append("<li>(not rendered in this run)</li>")
    h.append("</ul>")
    pf = per_frame(res.get("bench"))
    from needleloc.cli import format_per_frame

    h += ['<h2 id="bench">Benchmark (<code>needleloc bench</code>)</h2>',
          f"<p>{link(out / 'bench' / 'bench.json')}</p>",
          f"<p>{escape(format_per_frame(pf)) if pf else '(not run)'}</p>",
          f"<p>Definition: {escape(TIMING_DEFINITION)}.</p>",
          '<h2 id="phantom">Phantom plan</h2><ul>']
    ph = out / "phantom"
    for p in sorted(ph.glob("*")) if ph.is_dir() else []:
        h.append(f"<li>{link(p)}</li>")
    h.append("</ul>")
    plans = sorted(ph.glob("plan_*.txt")) if ph.is_dir() else []
    if plans:
        h.append(f"<pre>{escape(plans[0].read_text())}</pre>")
    h.append("</body></html>")
    f = out / "index.html"
    f.write_text("\n".join(h) + "\n", encoding="utf-8")
    return f


# ----------------------------------------------------------------------------- job
def run(out: Path, *, skip_notebooks: bool = False, skip_bench: bool = False, bench_repeat: int = 2,
        bench_images=None, nb_dir: Path = NOTEBOOKS, sequence: Path = SEQUENCE) -> dict:
    """Run every part of the main job into ``out``; returns what each part produced.

    Prints a short progress log (one line per part, one with its result and
    where it went), then the summary table and the path of ``out/index.html``
    (:func:`write_index`). The details go to files, not to the log.

    Returns
    -------
    dict
        ``parts`` (name -> True/False/None for skipped), ``report``, ``evaluation``
        (:func:`evaluation_part`), ``tracking``,
        ``bench``, ``notebooks`` (list from :func:`run_notebooks`), ``summary`` (text),
        ``index`` (path) and ``exit_code`` (0 when every part ran, 1 otherwise).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    parts: dict[str, bool | None] = {}
    res: dict = dict(report=None, evaluation=None, tracking=None, bench=None, notebooks=[])
    n_parts = 6 + (not skip_bench) + (not skip_notebooks)
    t_job = time.perf_counter()
    print(f"needleloc main job -> {out}/  ({n_parts} parts; details go to files, listed in "
          f"{out / 'index.html'})", flush=True)

    said: list[str] = []

    def say(text):
        said.append(text)

    def part(name, fn):
        print(f"[{len(parts) + 1}/{n_parts}] {name} ...", flush=True)
        t0 = time.perf_counter()
        said.clear()
        try:
            value = fn()
        except Exception:
            traceback.print_exc()
            said.append("FAILED (traceback on stderr); going on")
            parts[name] = False
            value = None
        else:
            parts[name] = True
        if said:
            said[-1] += f"  [{time.perf_counter() - t0:.1f} s]"
        for line in said:
            print(f"      {line}", flush=True)
        return value

    def needle():
        from needleloc import demo

        report, written = demo.run(out)
        m = report.metrics()
        say(f"{m['n_detected']}/{m['n_needle']} needles found, RMS angle {_f(m.get('angle_rms_deg'))} deg, "
            f"RMS tip {_f(m.get('tip_rms_mm'))} mm, {m['n_rejected']}/{m['n_no_needle']} no-needle rejected")
        say(f"-> {out / 'needle'}/ ({sum(1 for f in written if f.parent.name == 'overlays')} overlays)")
        return report

    def evaluation():
        rows = evaluation_part(out)
        say(f"{len(rows)} sets (table in the summary) -> {out / 'evaluation'}/")
        return rows

    def phantom():
        from phantomkit import demo

        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):    # the recipes go to files, not to the log
            written = demo.run(out)
        (out / "phantom").mkdir(parents=True, exist_ok=True)
        (out / "phantom" / "log.txt").write_text(buf.getvalue())
        plans = sorted((f for f in written if Path(f).name.startswith("plan_")),
                       key=lambda f: Path(f).suffix != ".txt")
        say(f"-> {out / 'phantom'}/ ({len(written)} files; the plan: "
            f"{Path(plans[0]).name if plans else 'log.txt'})")
        return written

    def tracking():
        tr = track_part(out, sequence)
        e, el = tr["errors"], tr["errors_locate"]
        s = (f"filtered tip RMS {_f(e['filtered_rms_mm'])} mm over {e['n_filtered']}/{e['n_needle']} "
             f"needle frames (difference measure)")
        if el:
            s += f"; single-frame localizer {_f(el['filtered_rms_mm'])} mm"
        say(s)
        say(f"-> {out / 'tracking'}/track.csv, errors.json")
        return tr

    def gif():
        tr = res["tracking"]
        if tr is None:
            raise RuntimeError("no track to draw (the tracking part failed)")
        f = write_gif(out / "tracking" / "tracked.gif", tr["records"], tr["seq"], errors=tr["errors"])
        say(f"-> {f}")
        return f

    def sequences():
        rows = sequences_part(out)
        worst = max((r["metrics"]["rms_mm"] for r in rows
                     if r["measure"] == "difference" and r["metrics"].get("rms_mm") is not None), default=None)
        say(f"{len(rows) // 2} sequences x 2 measures; difference measure worst RMS {_f(worst, 3)} mm")
        say(f"-> {out / 'tracking'}/sequences.txt, sequences.json")
        return rows

    def bench():
        from needleloc.cli import format_per_frame

        b = bench_part(out, repeat=bench_repeat, images=bench_images)
        say(format_per_frame(per_frame(b)))
        say(f"-> {out / 'bench' / 'bench.json'}")
        return b

    def notebooks():
        recs = run_notebooks(out / "notebooks", nb_dir)
        res["notebooks"] = recs
        for r in recs:
            say(f"{r['name']:<36} {'ok' if r['ok'] else 'FAILED'} {r['seconds']:5.1f} s"
                + (f"  {r['error']}" if r["error"] else ""))
        if not recs:
            say("(no notebooks found)")
        say(f"-> {out / 'notebooks'}/ ({sum(r['html'] is not None for r in recs)} HTML files, "
            f"readable offline)")
        bad = [r["name"] for r in recs if not r["ok"]]
        if bad:
            raise RuntimeError(f"{len(bad)} notebook(s) failed: {', '.join(bad)}")
        return recs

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
        text += ("\n\nEvaluation sets (never tuned on; frames the score was fitted on are said below the "
                 "table):\n" + format_evaluation(res["evaluation"]))
    (out / "summary.txt").write_text(text + "\n")
    (out / "summary.json").write_text(json.dumps(
        {"rows": [dict(metric=a, toolkit=b, source=c) for a, b, c in rows],
         "per_frame_ms": per_frame(res["bench"]),
         "parts": parts, "notebooks": res["notebooks"]}, indent=1) + "\n")
    index = write_index(out, res)
    print(f"\n===== summary: this toolkit next to the source ({time.perf_counter() - t_job:.0f} s) =====\n")
    print(text)
    print(f"\nEvery result, linked from one page: {index}")
    res.update(parts=parts, summary=text, index=index,
               exit_code=0 if all(v is not False for v in parts.values()) else 1)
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
