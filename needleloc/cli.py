"""Command-line interface: ``needleloc locate|evaluate|bench``.

``needleloc locate IMAGE... [--pixel-mm MM] [--entry left|right] [--angle-range LO HI]
[--roi X0 Y0 X1 Y1] [--mask MASK.png] [--json] [--save-overlay DIR]``
    One line per image (a DICOM file: one per frame, ``FILE[k]``, with the
    pixel size of its header unless ``--pixel-mm`` is given). Human form: image, found, angle, tip, score, ms.
    The hints (entry side, a needle guide's angle range in deg, a region of
    interest box in px) narrow the search; ``--mask`` gives the imaging
    region (white = image) instead of detecting it.
    With ``--json`` one JSON object per line with the keys ``image``,
    ``found``, ``angle_deg``, ``axis`` (``[[x_entry, y_entry], [x_tip,
    y_tip]]`` px), ``tip`` (px), ``tip_mm``, ``score``, ``reason`` and
    ``time_ms``; an unreadable file gives ``{"image", "found": false,
    "error"}`` and the batch goes on. Exit code 1 if any image failed, 0
    otherwise, 2 for usage errors. Overlays go to ``DIR/<stem>_overlay.png``.
``needleloc evaluate TRUTH.json [--pixel-mm MM] [--json] [--measure locate|difference]``
    Accuracy against a ground-truth file (see :mod:`needleloc.evaluate`). A
    sequence truth file (a ``frames`` list, e.g. ``data/sequence/truth.json``)
    is tracked (:mod:`needleloc.track`) and scored
    (:func:`needleloc.evaluate.evaluate_sequence`): per-frame error, RMS and
    largest error from the first detection on, the first detection.
``needleloc bench [IMAGES...] [--repeat N] [--threads N] [--bins K] [--json]``
    Per-stage timing of ``locate`` (mean, std, median and min in ms over
    frames and repeats, after a warm-up call), with the source's C++ timings
    beside; and, measured on the same frames (a budget pass after each pass of
    ``locate``), the reference budget of one frame -- one full-resolution ``gabor_filter``
    (eq. 12, the direct ``cv2.filter2D`` convolution) plus one full-frame
    ``cv2.medianBlur(..., 7)`` -- with the ratio total / budget, and
    ``cv2.getNumThreads()`` (``--threads N`` sets it for the run). JSON keys
    ``budget`` (``gabor_filter``, ``median_blur``, ``total``, ``ratio``,
    ``ratio_median``) and ``threads``.
    Default frames: ``data/sequence/*.png``, else ``data/samples/*.png``, else
    synthetic. Then the bin-packed pipeline of section 5.3
    (:mod:`needleloc.pipeline`): the localizer's stages timed sequentially with
    ``cv2.setNumThreads(1)`` (``pipeline_stages``: mean, std, bin), packed into
    ``K`` bins from those times (default 2: this is a 2-core machine; ``0``
    skips it), and per repeat, interleaved: ``sequential_ms`` (ms per frame,
    OpenCV 1 thread), ``sequential_threaded_ms`` (OpenCV default threads),
    ``pipelined_ms`` (steady-state wall time per frame, one process per bin --
    ``backend`` -- OpenCV 1 thread), ``pipelined_threads_ms`` and
    ``speedup_threads`` (one thread per bin), ``throughput_fps``, ``speedup``
    (sequential / pipelined, median of the per-repeat ratios, listed in
    ``speedup_per_repeat``), ``speedup_vs_threaded``, ``frame_parallel_ms`` and
    ``speedup_frame_parallel`` (K processes on alternate whole frames: the
    machine's ceiling for K bins), ``vs_ceiling`` (pipelined throughput / the
    ceiling's, median of ``vs_ceiling_per_repeat``), ``bins_limit_vs_ceiling``
    (the most of the ceiling these bins allow: their work per frame over all the
    frames, summed / (K x the largest); ``BenchResult.bins_limit``), the per-repeat
    ``sequential_ms_per_repeat``, ``pipelined_ms_per_repeat`` and
    ``frame_parallel_ms_per_repeat``, ``ideal_speedup`` (sum of the bins /
    largest bin), ``pipelined_latency_ms``, ``bins`` (stages, ms),
    ``results_identical``, ``cores`` and ``histogram`` (Fig. 28: per-frame ms
    sequential, output intervals pipelined). The pipelined part needs the real
    localizer: with ``_locate`` replaced (the tests' stand-in) it is left out.
    The figures to quote are ``per_frame_ms`` (:func:`per_frame_ms`: ``locate``,
    ``sequential``, ``pipelined``, ``speedup``), by the toolkit's one timing
    definition, ``timing`` (:data:`TIMING_DEFINITION`): **warm, per frame,
    median**; the last line of the text output gives them.

Coordinates are pixels as in conventions C1 of docs/errata.md (x = column, y = row, origin at the
centre of the top-left pixel); angles in degrees in [0, 180).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from needleloc._argtypes import int_at_least, output_folder, positive_float

from needleloc.io import ImageReadError, expand_inputs, read_image
from needleloc.reference import source_timings_ms

# The source's timings (C++/OpenCV, Xeon E5-2620 2 GHz; needleloc/data/thesis_reference.json,
# explained in docs/errata.md), for the bench printout.
SOURCE_TIMINGS_MS = source_timings_ms()


def _locate(image, **kw):
    """The localizer used by the commands (a module attribute so tests can swap it)."""
    from needleloc.locate import locate

    return locate(image, **kw)


_LOCATE = _locate   # the real one: only it can be split into pipeline stages (bench)


# ------------------------------------------------------------------ helpers
def _num(v, nd: int | None = None):
    """float (rounded to ``nd`` decimals if given), None for None / NaN / inf."""
    if v is None:
        return None
    v = float(v)
    if not math.isfinite(v):
        return None
    return v if nd is None else round(v, nd)


def _vec(v, nd: int = 3):
    """Points as nested lists of floats rounded to ``nd`` decimals (px: 0.001 px, mm: 1 um)."""
    if v is None:
        return None
    a = np.asarray(v, dtype=float)
    return [[_num(x, nd) for x in row] for row in a] if a.ndim == 2 else [_num(x, nd) for x in a]


_positive_float = positive_float
_positive_int = int_at_least(1)
_nonnegative_int = int_at_least(0)


class _Progress:
    """Plain-text progress bar on a stream (stderr), for batches of more than ``min_items``."""

    def __init__(self, total: int, *, stream=None, enabled: bool | None = None, min_items: int = 5, width: int = 30):
        self.stream = sys.stderr if stream is None else stream
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty and isatty())
        self.enabled = enabled and total > min_items
        self.total = total
        self.width = width
        self.t0 = time.perf_counter()

    def update(self, i: int, label: str = "") -> None:
        if not self.enabled:
            return
        frac = i / self.total
        n = int(round(frac * self.width))
        el = time.perf_counter() - self.t0
        eta = el / i * (self.total - i) if i else 0.0
        label = label if len(label) <= 30 else "..." + label[-27:]
        self.stream.write(
            f"\r[{'#' * n}{'-' * (self.width - n)}] {i}/{self.total} {100 * frac:3.0f}% eta {eta:4.0f} s {label:<30}"
        )
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


def _result_record(name: str, res, time_ms: float) -> dict:
    return {
        "image": name,
        "found": bool(res.found),
        "angle_deg": _num(res.angle_deg, 4),
        "axis": _vec(res.axis),
        "tip": _vec(res.tip),
        "tip_mm": _vec(res.tip_mm, 4),
        "score": _num(res.score, 4),
        "reason": str(getattr(res, "reason", "") or ""),
        "time_ms": round(float(time_ms), 3),
    }


def _human_line(rec: dict) -> str:
    name = rec["image"]
    if "error" in rec:
        return f"{name}  ERROR  {rec['error']}"
    if not rec["found"]:
        s = f"{name}  no needle"
        if rec["reason"]:
            s += f" ({rec['reason']})"
    else:
        s = f"{name}  found"
        if rec["angle_deg"] is not None:
            s += f"  angle {rec['angle_deg']:6.2f} deg"
        if rec["tip"] is not None:
            s += f"  tip ({rec['tip'][0]:.1f}, {rec['tip'][1]:.1f}) px"
        if rec["tip_mm"] is not None:
            s += f" = ({rec['tip_mm'][0]:.2f}, {rec['tip_mm'][1]:.2f}) mm"
    if rec["score"] is not None:
        s += f"  score {rec['score']:.2f}"
    s += f"  {rec['time_ms']:.1f} ms"
    return s


# ------------------------------------------------------------------ locate
def _write_overlay(img, res, target: Path) -> None:
    import cv2

    from needleloc.overlay import draw_overlay

    if not cv2.imwrite(str(target), draw_overlay(img, res)):
        raise OSError(f"cannot write overlay {target}")


def _read_mask(path):
    """A region mask file (white = image) as a bool array; a clear error otherwise."""
    import cv2

    m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if m is None:
        raise ImageReadError(f"{path}: cannot read the mask (not an image, or missing)")
    return m > 127


def cmd_locate(args) -> int:
    hint_kw = {}
    if args.entry is not None:
        hint_kw["entry"] = args.entry
    if args.angle_range is not None:
        hint_kw["angle_range_deg"] = tuple(args.angle_range)
    if args.roi is not None:
        hint_kw["roi"] = tuple(args.roi)
    if args.mask is not None:
        try:
            hint_kw["region"] = _read_mask(args.mask)
        except ImageReadError as exc:
            print(f"needleloc locate: {exc}", file=sys.stderr)
            return 2
    try:
        out_dir = output_folder(args.save_overlay)
    except OSError as exc:
        print(f"needleloc locate: {exc}", file=sys.stderr)
        return 2
    items = []                       # (file, None), or (folder, its error): a folder is its frames
    for name in args.images:
        try:
            items += [(f, None) for f in expand_inputs([name])]
        except ImageReadError as exc:
            items.append((name, exc))
    prog = _Progress(len(items), enabled=None if not args.quiet else False)
    failed = 0
    for i, (name, bad) in enumerate(items, start=1):
        entries = [(name, None, args.pixel_mm, bad)] if bad is not None else _locate_inputs(name, args.pixel_mm)
        for label, img, px, err in entries:
            try:
                if err is not None:
                    raise err
                t0 = time.perf_counter()
                res = _locate(img, pixel_mm=px, **hint_kw)
                dt = (time.perf_counter() - t0) * 1e3
                rec = _result_record(label, res, dt)
                if out_dir is not None:
                    stem = Path(name).stem + (label[len(name):].replace("[", "_").replace("]", "")
                                              if label != name else "")
                    _write_overlay(img, res, out_dir / f"{stem}_overlay.png")
            except ImageReadError as exc:
                rec = {"image": label, "found": False, "error": str(exc)}
            except Exception as exc:  # noqa: BLE001 - one bad frame must not stop the batch
                rec = {"image": label, "found": False, "error": f"{type(exc).__name__}: {exc}"}
            if "error" in rec:
                failed += 1
            if prog.enabled:
                prog.stream.write("\r\033[K")  # clear the bar, print the row, redraw the bar
            print(json.dumps(rec) if args.json else _human_line(rec), flush=True)
        prog.update(i, Path(name).name)
    prog.close()
    return 1 if failed else 0


def _locate_inputs(name, pixel_mm):
    """``(label, image, pixel_mm, error)`` for each frame of one input file (DICOM: every frame).

    A DICOM file gives its pixel size (unless ``pixel_mm`` is given) and one
    entry per frame, labelled ``name[k]`` when it has several; an unreadable
    file gives one entry with the error.
    """
    from needleloc.io import is_dicom, read_dicom

    try:
        if is_dicom(name):
            d = read_dicom(name, need_spacing=pixel_mm is None)
            px = pixel_mm if pixel_mm is not None else d.pixel_mm
            return [(f"{name}[{k}]" if d.n_frames > 1 else name, f, px, None)
                    for k, f in enumerate(d.frames)]
        return [(name, read_image(name), pixel_mm, None)]
    except ImageReadError as exc:
        return [(name, None, pixel_mm, exc)]


# ------------------------------------------------------------------ evaluate
def cmd_evaluate(args) -> int:
    from needleloc.evaluate import TruthFileError, evaluate, evaluate_sequence, is_sequence_truth, load_truth

    if Path(args.truth).is_dir():                # a set's folder: its truth.json
        if not (Path(args.truth) / "truth.json").is_file():
            print(f"needleloc evaluate: {args.truth}: a folder without a truth.json", file=sys.stderr)
            return 2
        args.truth = str(Path(args.truth) / "truth.json")
    if is_sequence_truth(args.truth):
        n = len(json.loads(Path(args.truth).read_text())["frames"])
        prog = _Progress(n, enabled=None if not args.quiet else False)
        try:
            rep = evaluate_sequence(args.truth, measure=args.measure, pixel_mm=args.pixel_mm,
                                    locate_fn=None if _locate is _LOCATE else _locate,
                                    progress=lambda i, n_, name: prog.update(i, name))
        except TruthFileError as exc:
            prog.close()
            print(f"needleloc evaluate: {exc}", file=sys.stderr)
            return 2
        prog.close()
        print(json.dumps(_clean(rep.to_dict())) if args.json else rep.summary())
        return 0
    try:
        truth = load_truth(args.truth)
    except TruthFileError as exc:
        print(f"needleloc evaluate: {exc}", file=sys.stderr)
        return 2
    prog = _Progress(len(truth), enabled=None if not args.quiet else False)
    report = evaluate(
        truth,
        pixel_mm=args.pixel_mm,
        locate_fn=_locate,
        progress=lambda i, n, name: prog.update(i, name),
    )
    prog.close()
    if args.json:
        print(json.dumps(_clean(report.to_dict())))
    else:
        print(report.summary())
    return 0


def _clean(obj):
    """Make a nested structure JSON-ready (numpy, Path, NaN -> None)."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return _num(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


# ------------------------------------------------------------------ bench
def _default_samples() -> list[Path]:
    """The bench's default frames: data/sequence/*.png (a needle insertion), else data/samples/*.png."""
    for sub in ("sequence", "samples"):
        for root in (Path(__file__).resolve().parents[1], Path.cwd()):
            d = root / "data" / sub
            files = sorted(d.glob("*.png")) if d.is_dir() else []
            if files:
                return files
    return []


def _synthetic_frames(n: int = 8) -> list[tuple[str, np.ndarray]]:
    """Synthetic 640 x 480 frames from :mod:`needleloc.synth`, seeded (both entry sides)."""
    from needleloc.synth import needle_image

    h, w = 480, 640
    frames = []
    for k in range(n):
        left = k % 2 == 0
        angle = 20.0 + 35.0 * (k // 2) / max(1, (n - 1) // 2)
        if not left:
            angle = 180.0 - angle
        tip = (w * (0.62 if left else 0.38), h * 0.55)
        frames.append((f"synth{k}", needle_image((h, w), angle, tip, rng=k).image))
    return frames


def _budget_ops(pixel_mm):
    """The reference budget of one frame: one full-resolution Gabor convolution (eq. 12,
    ``gabor_filter`` with its reference ``cv2.filter2D`` method) and one full-frame
    ``cv2.medianBlur(..., 7)``; returns two callables of the frame."""
    import cv2

    from needleloc.gabor import default_gabor_params, gabor_filter

    sigma, lambd = default_gabor_params(pixel_mm)

    def gabor(img32):
        return gabor_filter(img32, 135.0, sigma, lambd, method="direct")

    def median(img_u8):
        return cv2.medianBlur(img_u8, 7)

    return gabor, median


#: The toolkit's one per-frame time (``needleloc bench``, ``make demo``, the README).
TIMING_DEFINITION = ("warm (after a warm-up pass), per frame, median over every timed frame "
                     "(frames x repeats); pipelined: the median interval between consecutive "
                     "results once the pipeline is full")


def per_frame_ms(out: dict) -> dict:
    """The per-frame times of a bench result by :data:`TIMING_DEFINITION` (ms).

    ``locate``: each warm ``locate`` call's wall time, median; ``sequential`` /
    ``pipelined`` (when the pipeline was benchmarked): the median of the
    sequential pass's frame times and of the pipelined output intervals
    (``histogram``); ``speedup``: their ratio.
    """
    d = {"locate": float(out["total"]["median_ms"])}
    h = out.get("histogram") or {}
    if h.get("sequential_ms"):
        d["sequential"] = float(np.median(h["sequential_ms"]))
    if h.get("pipelined_ms"):
        d["pipelined"] = float(np.median(h["pipelined_ms"]))
    if d.get("sequential") and d.get("pipelined"):
        d["speedup"] = d["sequential"] / d["pipelined"]
    return d


def format_per_frame(d: dict) -> str:
    """One line: the per-frame times of :func:`per_frame_ms` with their definition."""
    s = f"per frame (warm, median): locate {d['locate']:.1f} ms"
    if "sequential" in d:
        s += f"; sequential {d['sequential']:.1f} ms"
    if "pipelined" in d:
        s += f", pipelined {d['pipelined']:.1f} ms"
    if "speedup" in d:
        s += f", speed-up {d['speedup']:.2f}"
    return s


def cmd_bench(args) -> int:
    import cv2

    failed = 0
    if args.images:
        frames, source = [], "files"
        try:
            names = expand_inputs(args.images)
        except ImageReadError as exc:
            print(f"needleloc bench: {exc}", file=sys.stderr)
            return 1
        for name in names:
            try:
                frames.append((name, read_image(name)))
            except ImageReadError as exc:
                print(f"needleloc bench: {exc}", file=sys.stderr)
                failed += 1
        if not frames:
            return 1
    else:
        files = _default_samples()
        if files:
            frames, source = [(str(p), read_image(p)) for p in files], f"data/{files[0].parent.name}"
        else:
            frames, source = _synthetic_frames(), "synthetic (needleloc.synth)"
    threads_before = cv2.getNumThreads()
    if args.threads is not None:
        cv2.setNumThreads(int(args.threads))
    try:
        threads = cv2.getNumThreads()
        out = _run_bench(frames, source, args)
    finally:
        if args.threads is not None:
            cv2.setNumThreads(threads_before)
    out["threads"] = int(threads)
    if _locate is _LOCATE and args.bins > 0:
        out.update(_run_pipeline_bench(frames, args))
    out["timing"] = TIMING_DEFINITION
    out["per_frame_ms"] = per_frame_ms(out)
    if args.json:
        print(json.dumps(out))
    else:
        h, w = out["image_shape"]
        print(
            f"needleloc bench: {len(frames)} frames ({source}, {w} x {h} px) x {args.repeat} repeats, after a warm-up;"
            f" cv2.getNumThreads() = {threads}"
        )
        width = max([len(st) for st in out["stages"]] + [len("total per frame")])
        print(f"  {'stage':<{width}}  {'mean ms':>9}  {'std ms':>8}  {'median':>8}  {'min':>8}  {'n':>5}")

        def row(label, st):
            print(f"  {label:<{width}}  {st['mean_ms']:9.2f}  {st['std_ms']:8.2f}  {st['median_ms']:8.2f}  {st['min_ms']:8.2f}  {st['n']:5d}")

        for st, v in out["stages"].items():
            row(st, v)
        row("total per frame", out["total"])
        b = out["budget"]
        print(
            f"  reference budget on the same frames: one gabor_filter (cv2.filter2D) {b['gabor_filter']['mean_ms']:.2f}"
            f" + one cv2.medianBlur 7x7 {b['median_blur']['mean_ms']:.2f} = {b['total']['mean_ms']:.2f} ms"
            f" (median {b['total']['median_ms']:.2f})"
        )
        print(f"  total / budget = {b['ratio']:.2f} (medians: {b['ratio_median']:.2f})")
        src = ", ".join(f"{k2} {m:.2f} +- {s_:.2f}" for k2, (m, s_) in SOURCE_TIMINGS_MS.items())
        print(f"  source (C++/OpenCV, Xeon E5-2620 2 GHz, 640 x 480): {src} ms")
        if "pipelined_ms" in out:
            _print_pipeline(out)
        print(format_per_frame(out["per_frame_ms"]) + " -- " + TIMING_DEFINITION)
    return 1 if failed else 0


def _print_pipeline(out) -> None:
    k = len(out["bins"])
    print(f"bin-packed pipeline (section 5.3): {out['frames']} frames x {out['repeat']} repeats, "
          f"{k} bins on {out['cores']} cores (default bins = 2 for this 2-core machine)")
    width = max(len(st) for st in out["pipeline_stages"])
    print(f"  {'stage':<{width}}  {'mean ms':>9}  {'std ms':>8}  bin   (cv2 1 thread, sequential)")
    for st, v in out["pipeline_stages"].items():
        print(f"  {st:<{width}}  {v['mean_ms']:9.2f}  {v['std_ms']:8.2f}  P{v['bin'] + 1}")
    for i, b in enumerate(out["bins"]):
        print(f"  P{i + 1}: {' + '.join(b['stages'])} = {b['ms']:.2f} ms")
    print(f"  sequential (cv2 1 thread)    {out['sequential_ms']:8.2f} ms/frame")
    print(f"  sequential (cv2 {out['threads_default']} threads)   {out['sequential_threaded_ms']:8.2f} ms/frame")
    print(f"  pipelined  ({k} bins, steady) {out['pipelined_ms']:8.2f} ms/frame = "
          f"{out['throughput_fps']:.1f} frames/s, latency {out['pipelined_latency_ms']:.2f} ms "
          f"(one {out['backend']} per bin)")
    if "pipelined_threads_ms" in out:
        print(f"  pipelined  (one thread per bin) {out['pipelined_threads_ms']:6.2f} ms/frame: speedup "
              f"{out['speedup_threads']:.2f} (the interpreter lock serialises the Python parts)")
    if "frame_parallel_ms" in out:
        print(f"  ceiling: {k} processes on alternate whole frames {out['frame_parallel_ms']:6.2f} ms/frame: "
              f"speedup {out['speedup_frame_parallel']:.2f} (what {k} cores give on this workload)")
        r = out["vs_ceiling_per_repeat"]
        print(f"  pipelined throughput / ceiling: {out['vs_ceiling']:.3f} (median; per repeat "
              f"{', '.join(f'{v:.3f}' for v in r)}; range {min(r):.3f}-{max(r):.3f})")
        print(f"  the bins' own limit: {out['bins_limit_vs_ceiling']:.3f} of the ceiling (the bins' work per "
              f"frame, over all frames: their sum / ({k} x the largest))")
    print(f"  speedup (median of {len(out['speedup_per_repeat'])} repeats) {out['speedup']:.2f} vs sequential, {out['speedup_vs_threaded']:.2f} vs threaded "
          f"sequential (ideal {out['ideal_speedup']:.2f} from the bins); results identical: "
          f"{out['results_identical']}")
    (seq, _), (packed, _) = SOURCE_TIMINGS_MS["frame_sequential"], SOURCE_TIMINGS_MS["frame_bin_packed"]
    print(f"  source: {seq:.2f} -> {packed:.2f} ms with 4 bins ({100 * (1 - packed / seq):.0f} % cut; "
          "'56 %' is the 4T -> 1.75T schema, errata E11)")


def _run_pipeline_bench(frames, args) -> dict:
    """Sequential vs bin-packed pipeline on ``frames``: :func:`needleloc.pipeline.benchmark`.

    The one benchmark function of the toolkit (the notebook 06 helper and the
    main job use it too): per repeat, interleaved (the machine may be shared),
    one sequential pass with OpenCV limited to one thread, one with OpenCV's
    default threading, one pipelined pass with a process per bin
    (:class:`~needleloc.pipeline.ProcessPipeline`, workers started by
    forkserver) and one with a thread per bin, and the frame-parallel ceiling;
    the speed-ups and the ratio to the ceiling are per repeat, their medians
    reported (robust against a noisy neighbour).
    """
    from needleloc.pipeline import LocalizerStages, benchmark

    backends = ("thread",) if args.backend == "thread" else ("process", "thread")
    res = benchmark([img for _, img in frames], stages=LocalizerStages(args.pixel_mm),
                    bins=args.bins, repeat=args.repeat, backends=backends,
                    ceiling=args.backend != "thread")
    if res.ceiling_error:
        print(f"needleloc bench: frame-parallel ceiling not measured: {res.ceiling_error}",
              file=sys.stderr)
    return res.to_dict()


def _run_bench(frames, source, args) -> dict:
    """Time ``_locate`` per stage and the reference budget on the same frames."""
    gabor_ref, median_ref = _budget_ops(args.pixel_mm)
    # the budget's inputs: the frame as float32 for the convolution, uint8 for the median
    # (conversions outside the timing: only the two operations are measured)
    from needleloc.io import as_gray_u8

    ref_in = []
    for _, img in frames:
        u8 = np.ascontiguousarray(as_gray_u8(img))
        ref_in.append((u8.astype(np.float32), u8))
    # warm-up: first calls pay for imports, kernel construction and caches
    _locate(frames[0][1], pixel_mm=args.pixel_mm)
    gabor_ref(ref_in[0][0])
    median_ref(ref_in[0][1])
    stages: dict[str, list[float]] = {}
    totals: list[float] = []
    bud = {"gabor_filter": [], "median_blur": [], "total": []}
    prog = _Progress(len(frames) * args.repeat, enabled=None if not args.quiet else False)
    k = 0
    # each repeat: one pass of locate over the frames, then one pass of the budget over the
    # same frames (same conditions, each in its own steady state)
    for _ in range(args.repeat):
        for name, img in frames:
            t0 = time.perf_counter()
            res = _locate(img, pixel_mm=args.pixel_mm)
            totals.append((time.perf_counter() - t0) * 1e3)
            for st, ms in (getattr(res, "timings_ms", None) or {}).items():
                if st != "total":  # locate's own total; the wall time above is reported instead
                    stages.setdefault(str(st), []).append(float(ms))
            k += 1
            prog.update(k, Path(name).name)
        for img32, img8 in ref_in:
            t1 = time.perf_counter()
            gabor_ref(img32)
            t2 = time.perf_counter()
            median_ref(img8)
            t3 = time.perf_counter()
            bud["gabor_filter"].append((t2 - t1) * 1e3)
            bud["median_blur"].append((t3 - t2) * 1e3)
            bud["total"].append((t3 - t1) * 1e3)
    prog.close()

    def stat(v):
        a = np.asarray(v, dtype=float)
        return {"mean_ms": float(a.mean()), "std_ms": float(a.std(ddof=1)) if a.size > 1 else 0.0,
                "median_ms": float(np.median(a)), "min_ms": float(a.min()), "n": int(a.size)}

    h, w = frames[0][1].shape[:2]
    total = stat(totals)
    budget = {k2: stat(v) for k2, v in bud.items()}
    bt, btm = budget["total"]["mean_ms"], budget["total"]["median_ms"]
    budget["ratio"] = float(total["mean_ms"] / bt) if bt > 0 else None
    budget["ratio_median"] = float(total["median_ms"] / btm) if btm > 0 else None
    return {
        "source": source,
        "frames": len(frames),
        "repeat": args.repeat,
        "image_shape": [int(h), int(w)],
        "stages": {st: stat(v) for st, v in stages.items()},
        "total": total,
        "budget": budget,
        "source_timings_ms": {k2: {"mean_ms": m, "std_ms": s_} for k2, (m, s_) in SOURCE_TIMINGS_MS.items()},
    }


# ------------------------------------------------------------------ parser
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="needleloc",
        description="Needle localization in 2D B-mode ultrasound images (Gabor filter, thesis chapter IV).",
    )
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    lp = sub.add_parser(
        "locate",
        help="localize the needle in images",
        description="Localize the needle in each image: one line (or one JSON object) per image. "
        "Exit code 1 if any image could not be read, 0 otherwise.",
    )
    lp.add_argument("images", nargs="+", metavar="IMAGE",
                    help="image files (PNG, JPEG, ...; converted to 8-bit grey), DICOM files (every "
                    "frame; the pixel size from the header) or folders of them (every such file in "
                    "it, in natural order of the names)")
    lp.add_argument("--pixel-mm", type=_positive_float, default=None, metavar="MM", help="pixel spacing in mm per px (gives tip_mm)")
    lp.add_argument("--entry", choices=["left", "right"], default=None,
                    help="hint: the needle enters at the left (going down-right) or the right (default: no hint)")
    lp.add_argument("--angle-range", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                    help="hint: the needle's angle lies in [LO, HI] deg (atan2(dy, dx) mod 180, y down), "
                    "e.g. a needle guide's")
    lp.add_argument("--roi", type=float, nargs=4, default=None, metavar=("X0", "Y0", "X1", "Y1"),
                    help="hint: the needle lies in this box (px)")
    lp.add_argument("--mask", default=None, metavar="MASK.png",
                    help="the imaging region as an image (white = image; default: detected)")
    lp.add_argument("--json", action="store_true", help="one JSON object per line")
    lp.add_argument("--save-overlay", metavar="DIR", default=None, help="write DIR/<stem>_overlay.png for each image")
    lp.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    lp.set_defaults(func=cmd_locate)

    ep = sub.add_parser(
        "evaluate",
        help="accuracy against a ground-truth file",
        description="Run the localizer on every image of TRUTH.json and print the detection rate, RMS/median "
        "angle error, RMS/median tip error (px and mm) and no-needle frames rejected. A sequence truth "
        "file (a 'frames' list, data/sequence/truth.json) is tracked instead (needleloc track) and "
        "scored: per-frame error, RMS and largest error from the first detection on, first detection.",
    )
    ep.add_argument("truth", metavar="TRUTH.json", help="ground-truth file (image paths relative to its folder), "
                    "or a set's folder holding one (truth.json)")
    ep.add_argument("--pixel-mm", type=_positive_float, default=None, metavar="MM", help="mm per px (default: the file's pixel_mm)")
    ep.add_argument("--json", action="store_true", help="one JSON object with the summary and the per-image rows")
    ep.add_argument("--measure", choices=["locate", "difference"], default="locate",
                    help="a sequence truth file is tracked (needleloc track): with the single-frame "
                    "localizer (default) or the difference to the first frame")
    ep.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    ep.set_defaults(func=cmd_evaluate)

    bp = sub.add_parser(
        "bench",
        help="time locate() per stage",
        description="Time locate() per stage (mean/std/median/min ms over frames and repeats, after one warm-up call), "
        "beside the reference budget measured on the same frames (one full-resolution gabor_filter + one "
        "cv2.medianBlur 7x7) and the ratio total/budget. "
        "Without IMAGES: data/sequence/*.png, else data/samples/*.png, else synthetic frames from needleloc.synth.",
    )
    bp.add_argument("images", nargs="*", metavar="IMAGE", help="image files or folders of them (default: data/sequence, data/samples or synthetic frames)")
    bp.add_argument("--repeat", type=_positive_int, default=3, metavar="N", help="passes over the frames (default 3)")
    bp.add_argument("--pixel-mm", type=_positive_float, default=None, metavar="MM", help="pixel spacing in mm per px")
    bp.add_argument("--json", action="store_true", help="one JSON object")
    bp.add_argument("--quiet", action="store_true", help="no progress bar on stderr")
    bp.add_argument("--threads", type=_nonnegative_int, default=None, metavar="N",
                    help="cv2.setNumThreads(N) for the run (default: OpenCV's setting; 0 or 1: single-threaded)")
    bp.add_argument("--bins", type=_nonnegative_int, default=2, metavar="K",
                    help="bins of the pipelined run (section 5.3; default 2 for a 2-core machine; "
                    "0: no pipelined run)")
    bp.add_argument("--backend", choices=["process", "thread"], default="process",
                    help="workers of the pipelined run: one process per bin (default, started by forkserver; the "
                    "thread variant is timed too) or one thread per bin only")
    bp.set_defaults(func=cmd_bench)

    from needleloc.track import add_parser as add_track_parser

    add_track_parser(sub)  # needleloc track FRAME... | VIDEO
    return p


def main(argv=None) -> int:
    """Entry point of the ``needleloc`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)  # usage errors exit with code 2
    try:
        return int(args.func(args))
    except BrokenPipeError:  # output piped into e.g. `head`: stop quietly
        sys.stdout = open(os.devnull, "w")
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
