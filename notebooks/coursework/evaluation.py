"""Notebook 7 (evaluation): accuracy and speed next to the source's figures, and failures.

What the notebook ``notebooks/07_evaluation.ipynb`` computes and plots lives
here, so that the tests can run it without a kernel:

* :func:`evaluate_samples` -- the localizer on the 33 PyMUST sample images
  (:func:`needleloc.evaluate.evaluate`), keeping every result for overlays;
* :func:`track_sequence` -- the Kalman tip tracker on ``data/sequence``
  (:func:`needleloc.track.track`), ``measure="difference"`` or ``"locate"``;
* :func:`time_locate` -- simple wall-clock timing of ``locate`` per frame;
* :func:`comparison_table` -- metric | this toolkit | source | note;
* :func:`stress_case`, :func:`stress_sweep` -- synthetic hard cases
  (:mod:`needleloc.synth`): low contrast in dense speckle, short shafts,
  shallow angles, a bright layer without a needle;
* :func:`filter_contrast` -- the Gabor line filter against the comparison
  filters of Fig. 8 (:mod:`needleloc.compare`) on one sample, as numbers;
* figures: :func:`error_figure`, :func:`overlay_figure`,
  :func:`tracking_figure`, :func:`stress_figure`, :func:`filter_figure`;
* the widget :func:`make_stress_explorer` (callback :func:`render_stress`);
* :func:`held_out_table` -- the needle score fitted on all its training sets
  next to the score fitted without each one (``data/fit_score.py --cv``);
* exercise checkers :func:`check_07_1`, :func:`check_07_2`, :func:`check_07_3`,
  :func:`check_07_4`.

The source's figures (thesis chapter VI) are in :data:`SOURCE`, read from the
one data file that holds them (``needleloc/data/thesis_reference.json``; what
they mean: docs/errata.md). They are typed in from the thesis there, never
computed, so the comparison does not check the package against itself.

Coordinates: conventions C1 (x = column, y = row down, px); mm = px x
:data:`PIXEL_MM` (0.06 mm/px for the bundled data).
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from needleloc.reference import source_figures

from coursework import DATA, Check, Explorer, as_number, check_choice, check_number, not_answered

__all__ = [
    "DATA", "TRUTH", "SEQUENCE", "PIXEL_MM", "SOURCE",
    "SampleRun", "evaluate_samples", "track_sequence", "time_locate", "comparison_table",
    "worst_images", "error_figure", "overlay_figure", "tracking_figure",
    "stress_case", "stress_sweep", "describe_sweeps", "stress_figure", "stress_overlays", "render_stress",
    "make_stress_explorer", "filter_contrast", "filter_figure", "held_out_table",
    "check_07_1", "check_07_2", "check_07_3", "check_07_4",
]

TRUTH = DATA / "samples" / "truth.json"
SEQUENCE = DATA / "sequence"
#: Pixel spacing of the bundled images (mm per px).
PIXEL_MM = 0.06

#: The source's figures (thesis chapter VI), one flat dict read from the library's data file
#: ``needleloc/data/thesis_reference.json`` (:func:`needleloc.reference.source_figures`). Accuracy is
#: against an OptiTrack optical tracker that is itself accurate to 1 mm / 1 deg.
SOURCE = source_figures()


def _figure(**kw):
    """A matplotlib Figure with an Agg canvas (so it can be drawn and hashed without pyplot)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(**kw)
    FigureCanvasAgg(fig)
    return fig


def _bgr_to_rgb(a):
    return a[..., ::-1] if a.ndim == 3 else a


# ----------------------------------------------------------------------------- accuracy
@dataclass(frozen=True)
class SampleRun:
    """The localizer on the sample images.

    Attributes
    ----------
    report : needleloc.evaluate.EvaluationReport
        Per-image rows and summary metrics.
    results : dict
        Image name -> :class:`needleloc.locate.Localization`.
    truth : needleloc.evaluate.TruthSet
    """

    report: object
    results: dict
    truth: object

    def frame(self):
        """The per-image rows as a DataFrame (see :meth:`EvaluationReport.to_frame`)."""
        return self.report.to_frame()


@functools.lru_cache(maxsize=4)
def evaluate_samples(truth_path: str | None = None) -> SampleRun:
    """Run :func:`needleloc.evaluate.evaluate` on the sample images (cached).

    Parameters
    ----------
    truth_path : str or None
        Ground-truth JSON; default ``data/samples/truth.json``.

    Returns
    -------
    SampleRun
        ``report.summary()`` gives the detection rate, the RMS angle and tip
        errors and the no-needle images rejected.
    """
    from needleloc.evaluate import evaluate, load_truth
    from needleloc.locate import locate

    truth = load_truth(TRUTH if truth_path is None else truth_path)
    names = [t.image for t in truth]
    results, k = {}, [0]

    def keep(image, **kw):          # evaluate() calls the localizer once per readable image, in order
        res = locate(image, **kw)
        results[names[k[0]]] = res
        k[0] += 1
        return res

    report = evaluate(truth, locate_fn=keep)
    return SampleRun(report=report, results=results, truth=truth)


@functools.lru_cache(maxsize=4)
def track_sequence(measure: str = "difference") -> dict:
    """Track the needle tip through ``data/sequence`` (60 frames, 30 fps; cached).

    Parameters
    ----------
    measure : {"difference", "locate"}
        What measures the tip in each frame (see :func:`needleloc.track.iter_track`).

    Returns
    -------
    dict
        ``records`` (list of TrackRecord), ``errors`` (:func:`needleloc.track.track_errors`,
        px and mm), ``seq`` (:func:`needleloc.track.load_sequence`), ``measure``.
        ``"difference"`` has an estimate from the first needle frame on;
        ``"locate"`` (the single-frame localizer) misses the first needle
        frames, where the shaft is only a few mm long.
    """
    if measure not in ("difference", "locate"):
        raise ValueError(f"measure must be 'difference' or 'locate', got {measure!r}")
    from needleloc.track import load_sequence, track, track_errors

    seq = load_sequence(SEQUENCE)
    px = seq["pixel_mm"] or PIXEL_MM
    recs = track(seq["paths"], fps=seq["fps"], pixel_mm=px, measure=measure)
    return dict(records=recs, errors=track_errors(recs, seq["tips"], px), seq=seq, measure=measure)


def time_locate(n_frames: int = 20, *, repeat: int = 1, source: str = "sequence") -> dict:
    """Wall-clock time of ``locate`` per frame (ms), after one warm-up call.

    Parameters
    ----------
    n_frames : int
        Frames to time (the first ``n_frames`` of the folder, >= 1).
    repeat : int
        Passes over them (>= 1).
    source : {"sequence", "samples"}
        ``data/sequence/*.png`` (what ``needleloc bench`` times) or ``data/samples/*.png``.

    Returns
    -------
    dict
        ``mean_ms``, ``median_ms``, ``std_ms``, ``min_ms``, ``n`` and ``source``.

    Notes
    -----
    Single-threaded Python timing on a shared machine: expect +-20 % from
    run to run. ``needleloc bench`` times every stage and the pipelined run.
    """
    if int(n_frames) < 1 or int(repeat) < 1:
        raise ValueError("n_frames and repeat must be >= 1")
    if source not in ("sequence", "samples"):
        raise ValueError(f"source must be 'sequence' or 'samples', got {source!r}")
    from needleloc.io import read_image
    from needleloc.locate import locate

    folder = SEQUENCE if source == "sequence" else DATA / "samples"
    imgs = [read_image(p) for p in sorted(folder.glob("*.png"))[: int(n_frames)]]
    locate(imgs[0], pixel_mm=PIXEL_MM)                    # warm-up: imports, kernels, caches
    ts = []
    for _ in range(int(repeat)):
        for im in imgs:
            t0 = time.perf_counter()
            locate(im, pixel_mm=PIXEL_MM)
            ts.append((time.perf_counter() - t0) * 1e3)
    a = np.asarray(ts)
    return dict(mean_ms=float(a.mean()), median_ms=float(np.median(a)),
                std_ms=float(a.std(ddof=1)) if a.size > 1 else 0.0, min_ms=float(a.min()),
                n=int(a.size), source=f"data/{source}")


def comparison_table(run: SampleRun | None = None, tracking: dict | None = None,
                     timing: dict | None = None, bench: dict | None = None):
    """Metric | this toolkit | source | note, as a DataFrame.

    Parameters
    ----------
    run : SampleRun or None
        From :func:`evaluate_samples` (default: computed).
    tracking : dict or None
        From :func:`track_sequence` (default: ``"difference"``).
    timing : dict or None
        From :func:`time_locate`; left out when None.
    bench : dict or None
        ``needleloc bench --json`` output; adds the pipelined rows when it has them.
    """
    import pandas as pd

    run = evaluate_samples() if run is None else run
    tracking = track_sequence("difference") if tracking is None else tracking
    m = run.report.metrics()
    s = SOURCE
    e = tracking["errors"]

    def f(v, nd=2):
        return "n/a" if v is None else f"{v:.{nd}f}"

    rows = [
        ("detection (needle images)", f"{m['n_detected']}/{m['n_needle']}",
         f"{s['detected']}/{s['n_images']}", "simulated PyMUST images vs real phantom images"),
        ("no-needle images rejected", f"{m['n_rejected']}/{m['n_no_needle']}", "not reported",
         "the source has no frames without a needle"),
        ("RMS angle error (deg)", f(m["angle_rms_deg"]), f"{s['angle_rms_deg']:.2f}",
         f"{m['n_detected']} images vs exact truth; source: {s['angle_n_images']} images vs a 1 deg tracker"),
        ("RMS tip error (mm)", f(m["tip_rms_mm"]), f"{s['tip_rms_mm']:.2f}",
         f"source: {s['tip_n_images']} images vs a 1 mm tracker"),
        ("tracking, filtered tip RMS (mm)", f(e["filtered_rms_mm"]),
         f"{s['tracking_rms_mm_best']:.2f}-{s['tracking_rms_mm_worst']:.2f}",
         f"{tracking['measure']} measure on data/sequence; source: simulation, best-worst Q/R"),
    ]
    if timing is not None:
        rows.append(("locate, ms per frame (sequential)", f(timing["mean_ms"], 1),
                     f"{s['frame_sequential_ms']:.2f}",
                     f"Python, {timing['n']} frames of {timing['source']}; source: C++, Xeon 2 GHz"))
    if bench and "pipelined_ms" in bench:
        rows.append(("pipelined, ms per frame", f(bench["pipelined_ms"], 1),
                     f"{s['frame_bin_packed_ms']:.2f}",
                     f"{len(bench['bins'])} bins on {bench['cores']} cores; source: 4 bins"))
        rows.append(("speed-up", f(bench["speedup"]),
                     f(s["frame_sequential_ms"] / s["frame_bin_packed_ms"]), ""))
    return pd.DataFrame(rows, columns=["metric", "this toolkit", "source", "note"])


def worst_images(run: SampleRun | None = None, k: int = 4, by: str = "tip_error_mm"):
    """The ``k`` detected needle images with the largest error ``by`` (DataFrame)."""
    run = evaluate_samples() if run is None else run
    if by not in ("tip_error_mm", "angle_error_deg"):
        raise ValueError("by must be 'tip_error_mm' or 'angle_error_deg'")
    df = run.frame()
    df = df[df["needle"] & (df["found"] == True)]   # noqa: E712 (pandas mask)
    cols = ["image", "medium", "angle_true_deg", "angle_error_deg", "tip_error_mm", "score"]
    return df.sort_values(by, ascending=False).head(int(k))[cols].reset_index(drop=True)


def error_figure(run: SampleRun | None = None):
    """Angle and tip error of every detected sample against its true angle, by medium."""
    run = evaluate_samples() if run is None else run
    df = run.frame()
    df = df[df["needle"] & (df["found"] == True)]   # noqa: E712
    fig = _figure(figsize=(10, 3.8), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    for med, g in df.groupby("medium"):
        ax1.plot(g["angle_true_deg"], g["angle_error_deg"], "o", label=med)
        ax2.plot(g["angle_true_deg"], g["tip_error_mm"], "o", label=med)
    ax1.axhline(SOURCE["angle_rms_deg"], color="k", ls="--", lw=1, label=f"source RMS {SOURCE['angle_rms_deg']:.2f} deg")
    ax2.axhline(SOURCE["tip_rms_mm"], color="k", ls="--", lw=1, label=f"source RMS {SOURCE['tip_rms_mm']:.2f} mm")
    ax1.set(xlabel="true angle (deg)", ylabel="angle error (deg)", title="Insertion angle error")
    ax2.set(xlabel="true angle (deg)", ylabel="tip error (mm)", title="Tip error")
    ax2.legend(fontsize=7, loc="upper right")
    return fig


def overlay_figure(names, run: SampleRun | None = None, *, title: str = ""):
    """Overlays (detected axis green, tip red, ROI amber, truth magenta) of sample images."""
    from needleloc.io import read_image
    from needleloc.overlay import draw_overlay

    run = evaluate_samples() if run is None else run
    names = list(names)
    if not names:
        raise ValueError("names must hold at least one image name")
    by = {t.image: t for t in run.truth}
    rows = {r.image: r for r in run.report.rows}
    n = len(names)
    ncol = min(n, 2)
    nrow = math.ceil(n / ncol)
    fig = _figure(figsize=(5.2 * ncol, 4.0 * nrow), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrow, ncol)).ravel()
    for ax, name in zip(axes, names):
        if name not in by:
            raise ValueError(f"unknown image {name!r}")
        t = by[name]
        img = read_image(t.path)
        # full resolution: the caption band below the frame stays readable
        ov = draw_overlay(img, run.results.get(name), truth=t, pixel_mm=run.report.pixel_mm)
        ax.imshow(_bgr_to_rgb(ov))
        r = rows[name]
        txt = name
        if r.tip_error_mm is not None:
            txt += f"\nangle err {r.angle_error_deg:.2f} deg, tip err {r.tip_error_mm:.2f} mm"
        ax.set_title(txt, fontsize=11)
        ax.set_axis_off()
    for ax in axes[n:]:
        ax.set_axis_off()
    if title:
        fig.suptitle(title)
    return fig


# ----------------------------------------------------------------------------- tracking
def tracking_figure(tracks):
    """Tip error per frame (mm) of one or more :func:`track_sequence` results.

    Measured tips as dots, the Kalman-filtered tip as a line; frames where the
    needle is out of the image plane (not visible) shaded.
    """
    tracks = [tracks] if isinstance(tracks, dict) else list(tracks)
    fig = _figure(figsize=(10, 3.6), layout="constrained")
    ax = fig.subplots()
    seq = tracks[0]["seq"]
    px = seq["pixel_mm"] or PIXEL_MM
    n = len(seq["paths"])
    for i in np.flatnonzero(seq["needle"] & ~seq["visible"]):
        ax.axvspan(i - 0.5, i + 0.5, color="0.85", lw=0)
    for tr, col in zip(tracks, ("C0", "C3", "C2", "C1")):
        filt = np.full(n, np.nan)
        meas = np.full(n, np.nan)
        for k, (r, tt) in enumerate(zip(tr["records"], seq["tips"])):
            if not np.all(np.isfinite(tt)):
                continue
            if r.tip is not None:
                filt[k] = np.hypot(*(np.asarray(r.tip) - tt)) * px
            if r.measured is not None:
                meas[k] = np.hypot(*(np.asarray(r.measured) - tt)) * px
        rms = tr["errors"]["filtered_rms_mm"]
        rms = "n/a" if rms is None else f"{rms:.2f} mm"
        ax.plot(filt, "-", color=col, label=f"{tr['measure']}: filtered (RMS {rms})")
        ax.plot(meas, ".", color=col, alpha=0.6, label=f"{tr['measure']}: measured")
    ax.set(xlabel="frame", ylabel="tip error (mm)", yscale="log",
           title="Tip tracking on data/sequence (grey: needle out of the image plane)")
    ax.legend(fontsize=7, ncol=2)
    return fig


# ----------------------------------------------------------------------------- stress tests
def _shaft_tip(angle_deg, shaft_mm, shape, y_entry_frac=0.12):
    h, w = shape
    a = math.radians(angle_deg)
    d = np.array([math.cos(a), math.sin(a)])
    entry = np.array([0.0 if angle_deg < 90 else w - 1.0, y_entry_frac * (h - 1)])
    tip = entry + (shaft_mm / PIXEL_MM) * d
    if not (0 <= tip[0] <= w - 1 and 0 <= tip[1] <= h - 1):
        raise ValueError(f"a {shaft_mm} mm shaft at {angle_deg} deg does not fit in the image")
    return tip


def stress_case(*, contrast: float = 3.0, angle_deg: float = 40.0, shaft_mm: float | None = None,
                speckle: str = "dense", needle: bool = True, layer=None, seed: int = 0,
                shape=(480, 640)):
    """One synthetic frame (:mod:`needleloc.synth`) and the localizer's answer.

    Parameters
    ----------
    contrast : float
        Shaft scatter amplitude relative to the dense background (x; 1 = same as speckle).
    angle_deg : float
        Shaft angle ``atan2(dy, dx) mod 180`` (deg), not 90.
    shaft_mm : float or None
        Visible shaft length from the image border (mm); None: the synth default tip.
    speckle : {"dense", "sparse", "none"}
    needle : bool
        False: a frame without a needle (``contrast``, ``angle_deg``, ``shaft_mm`` unused).
    layer : None, float or (y, thickness, brightness)
        Bright horizontal band (see :func:`needleloc.synth.needle_image`).
    seed : int
    shape : (H, W)

    Returns
    -------
    synth : needleloc.synth.SynthImage
    result : needleloc.locate.Localization
    errors : dict
        ``found``, ``correct`` (found == needle, and for a needle: angle error <
        5 deg and tip error < 2 mm), ``angle_error_deg``, ``tip_error_mm`` (None if not found).
    """
    from needleloc.evaluate import angle_error_deg
    from needleloc.locate import locate
    from needleloc.synth import needle_image, no_needle_image

    if needle:
        tip = None if shaft_mm is None else _shaft_tip(float(angle_deg), float(shaft_mm), shape)
        s = needle_image(shape, float(angle_deg), tip, speckle=speckle, needle_contrast=float(contrast),
                         layer=layer, rng=int(seed))
    else:
        s = no_needle_image(shape, speckle=speckle, layer=layer, rng=int(seed))
    r = locate(s.image, pixel_mm=PIXEL_MM)
    ae = te = None
    if needle and r.found:
        ae = angle_error_deg(r.angle_deg, s.truth.angle_deg)
        te = float(np.hypot(*(np.asarray(r.tip) - s.truth.tip))) * PIXEL_MM
    correct = (r.found and ae < 5.0 and te < 2.0) if needle else not r.found
    return s, r, dict(found=bool(r.found), correct=bool(correct), angle_error_deg=ae, tip_error_mm=te)


def stress_sweep(param: str, values, *, seeds=range(4), **fixed):
    """Run :func:`stress_case` over ``values`` of one parameter and several seeds.

    Parameters
    ----------
    param : {"contrast", "angle_deg", "shaft_mm"}
    values : sequence of float
    seeds : iterable of int
    **fixed
        Other :func:`stress_case` keywords.

    Returns
    -------
    DataFrame
        One row per value: ``param``, ``value``, ``n``, ``found`` (fraction),
        ``correct`` (fraction: found with angle < 5 deg and tip < 2 mm),
        ``median_tip_mm`` and ``worst_tip_mm`` (over the found ones, NaN if none).
    """
    import pandas as pd

    if param not in ("contrast", "angle_deg", "shaft_mm"):
        raise ValueError(f"param must be 'contrast', 'angle_deg' or 'shaft_mm', got {param!r}")
    seeds = list(seeds)
    if not seeds:
        raise ValueError("seeds must not be empty")
    rows = []
    for v in values:
        res = [stress_case(**{**fixed, param: float(v)}, seed=sd)[2] for sd in seeds]
        tips = [r["tip_error_mm"] for r in res if r["tip_error_mm"] is not None]
        rows.append(dict(param=param, value=float(v), n=len(res),
                         found=float(np.mean([r["found"] for r in res])),
                         correct=float(np.mean([r["correct"] for r in res])),
                         median_tip_mm=float(np.median(tips)) if tips else float("nan"),
                         worst_tip_mm=float(np.max(tips)) if tips else float("nan")))
    return pd.DataFrame(rows)


_LABELS = {"contrast": "shaft contrast (x dense speckle)", "angle_deg": "angle (deg)",
           "shaft_mm": "visible shaft length (mm)"}


_UNITS = {"contrast": "x speckle", "angle_deg": "deg", "shaft_mm": "mm"}


def describe_sweeps(sweeps) -> str:
    """What :func:`stress_sweep` results show, in words computed from them (one line per sweep).

    For each sweep: from which value on every frame is found and correct
    (values ascending), how many were found at the smallest value, and the
    largest tip error among the found frames (and where).
    """
    sweeps = [sweeps] if hasattr(sweeps, "columns") else list(sweeps)
    lines = []
    for df in sweeps:
        df = df.sort_values("value").reset_index(drop=True)
        p = df["param"].iloc[0]
        unit = _UNITS.get(p, "")
        ok = (df["correct"] >= 1.0).to_numpy()
        # smallest value from which every larger one is all correct too
        k = len(ok)
        while k > 0 and ok[k - 1]:
            k -= 1
        first = df.iloc[0]
        if k == len(ok):
            head = f"{p}: not every frame is right at any value tried (up to {df['value'].iloc[-1]:g} {unit})"
        elif k == 0:
            head = f"{p}: every frame found and right at every value tried ({first['value']:g} {unit} and up)"
        else:
            head = f"{p}: every frame found and right from {df['value'].iloc[k]:g} {unit} on"
        head += (f"; at {first['value']:g} {unit}: {first['found']:.0%} found, "
                 f"{first['correct']:.0%} right")
        if df["worst_tip_mm"].notna().any():
            j = int(df["worst_tip_mm"].idxmax())
            head += f"; worst tip error {df['worst_tip_mm'].iloc[j]:.1f} mm (at {df['value'].iloc[j]:g} {unit})"
        lines.append(head)
    return "\n".join(lines)


def stress_figure(sweeps):
    """Fraction found and fraction correct against the swept parameter, one panel per sweep."""
    sweeps = [sweeps] if hasattr(sweeps, "columns") else list(sweeps)
    fig = _figure(figsize=(3.6 * len(sweeps), 3.2), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, len(sweeps)))
    for ax, df in zip(axes, sweeps):
        p = df["param"].iloc[0]
        ax.plot(df["value"], df["found"], "o-", label="found")
        ax.plot(df["value"], df["correct"], "s--", label="correct (<5 deg, <2 mm)")
        ax.set(xlabel=_LABELS[p], ylabel="fraction of frames", ylim=(-0.05, 1.05),
               title=f"Stress test: {p}")
    axes[0].legend(fontsize=7, loc="lower right")
    return fig


def _overlay_rgb(s, r, scale=2):
    import cv2

    from needleloc.overlay import caption_band, draw_overlay

    t = s.truth
    truth = ({"entry": t.entry, "tip": t.tip, "angle_deg": t.angle_deg} if t.has_needle
             else {"needle": False})
    ov = draw_overlay(s.image, r, truth=truth, legend=False)
    if scale > 1:
        ov = cv2.resize(ov, (ov.shape[1] // scale, ov.shape[0] // scale), interpolation=cv2.INTER_AREA)
    # the caption is written at the size shown, so that it stays readable
    band = caption_band(r, truth, width=ov.shape[1])   # mm from the result's pixel_mm
    return _bgr_to_rgb(np.vstack([ov, band]))


def _case_title(s, err):
    if not s.truth.has_needle:
        return "no needle: " + ("false detection" if err["found"] else "rejected (right)")
    if not err["found"]:
        return "needle missed"
    return (("right" if err["correct"] else "WRONG") +
            f": angle err {err['angle_error_deg']:.1f} deg, tip err {err['tip_error_mm']:.1f} mm")


def stress_overlays(cases):
    """Overlays of synthetic hard cases: ``cases`` is a list of (label, stress_case kwargs)."""
    cases = list(cases)
    if not cases:
        raise ValueError("cases must not be empty")
    ncol = min(len(cases), 2)
    nrow = math.ceil(len(cases) / ncol)
    fig = _figure(figsize=(5.2 * ncol, 4.0 * nrow), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrow, ncol)).ravel()
    for ax, (label, kw) in zip(axes, cases):
        s, r, err = stress_case(**kw)
        ax.imshow(_overlay_rgb(s, r))
        ax.set_title(f"{label}\n{_case_title(s, err)}", fontsize=11)
        ax.set_axis_off()
    for ax in axes[len(cases):]:
        ax.set_axis_off()
    return fig


def render_stress(contrast: float = 3.0, angle_deg: float = 40.0, shaft_mm: float = 20.0,
                  seed: int = 0):
    """Widget callback: one synthetic dense-speckle frame with the localizer's overlay.

    Truth in magenta, detected axis green, tip red. The title says whether the
    answer is right (angle < 5 deg and tip < 2 mm off).
    """
    s, r, err = stress_case(contrast=contrast, angle_deg=angle_deg, shaft_mm=shaft_mm, seed=seed)
    # kept small (a ~100 KB PNG): a much larger image inside an ipywidgets Output
    # intermittently stalls a headless nbclient run until its timeout
    fig = _figure(figsize=(4.2, 3.5), dpi=72, layout="constrained")
    ax = fig.subplots()
    ax.imshow(_overlay_rgb(s, r))
    ax.set_title(f"contrast {contrast:.2f}x, {angle_deg:.0f} deg, shaft {shaft_mm:.0f} mm, seed {seed}\n"
                 + _case_title(s, err), fontsize=11)
    ax.set_axis_off()
    return fig


def make_stress_explorer(contrast: float = 3.0, angle_deg: float = 40.0, shaft_mm: float = 20.0,
                         seed: int = 0) -> Explorer:
    """Sliders for :func:`render_stress`: contrast, angle, visible shaft length, seed."""
    import ipywidgets as w

    controls = {
        "contrast": w.FloatSlider(value=contrast, min=1.0, max=3.0, step=0.1, description="contrast",
                                  continuous_update=False),
        "angle_deg": w.FloatSlider(value=angle_deg, min=3.0, max=60.0, step=1.0, description="angle (deg)",
                                   continuous_update=False),
        "shaft_mm": w.FloatSlider(value=shaft_mm, min=3.0, max=30.0, step=1.0, description="shaft (mm)",
                                  continuous_update=False),
        "seed": w.IntSlider(value=seed, min=0, max=9, description="seed", continuous_update=False),
    }
    return Explorer(render=render_stress, controls=controls)


# ----------------------------------------------------------------------------- comparison filters
def _segment_distance(shape, p0, p1):
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    d = np.asarray(p1, float) - np.asarray(p0, float)
    L2 = float(d @ d)
    t = np.clip(((xx - p0[0]) * d[0] + (yy - p0[1]) * d[1]) / L2, 0.0, 1.0)
    return np.hypot(xx - (p0[0] + t * d[0]), yy - (p0[1] + t * d[1]))


@functools.lru_cache(maxsize=8)
def _filter_outputs(image_name: str):
    from needleloc.compare import fixed_threshold, frangi, variance_map
    from needleloc.evaluate import load_truth
    from needleloc.gabor import default_gabor_params, gabor_filter, theta_from_angle
    from needleloc.io import read_image

    t = {x.image: x for x in load_truth(TRUTH)}
    if image_name not in t:
        raise ValueError(f"unknown sample image {image_name!r}")
    tr = t[image_name]
    if not tr.needle or tr.entry is None:
        raise ValueError(f"{image_name} has no needle with an entry point in the truth file")
    img = read_image(tr.path)
    sigma, lambd = default_gabor_params(PIXEL_MM)
    g = np.abs(gabor_filter(img, theta_from_angle(tr.angle_deg), sigma, lambd))
    out = {"raw image": img.astype(float), "Gabor (eq. 12, |response|)": g,
           "Frangi": frangi(img), "variance map": variance_map(img),
           "fixed threshold T=128": fixed_threshold(img, 128).astype(float),
           "fixed threshold T=180": fixed_threshold(img, 180).astype(float)}
    return img, tr, out


def _auc(on, off):
    """Probability that a random on-shaft value exceeds a random off-shaft one (ties count half)."""
    from scipy.stats import rankdata

    r = rankdata(np.concatenate([on, off]))
    n1, n0 = on.size, off.size
    return float((r[:n1].sum() - n1 * (n1 + 1) / 2.0) / (n1 * n0))


def filter_contrast(image_name: str = "agar_R130_01.png"):
    """How well each filter separates the true shaft from the rest of the image.

    For each output of Fig. 8 (raw image, |Gabor| at the true angle, Frangi,
    variance map, fixed thresholds 128 and 180), with "on" = within 8 px
    (0.48 mm: the 0.7 mm shaft and the odd Gabor lobe beside it) of the true
    entry-tip segment and "off" = farther than 40 px (2.4 mm):

    * ``auc``: probability that a random on-shaft pixel is brighter than a
      random off-shaft one (ties count half): 0.5 = no separation, 1 = perfect;
    * ``cnr``: (mean on - mean off) / std off (NaN when the off part is constant);
    * ``bright_off``: fraction of off-shaft pixels at least as bright as the
      median on-shaft pixel (how much else the filter lights up).

    Returns
    -------
    DataFrame
        ``filter``, ``auc``, ``cnr``, ``bright_off``, sorted by ``auc`` (best first).
    """
    import pandas as pd

    img, tr, outs = _filter_outputs(image_name)
    dist = _segment_distance(img.shape, tr.entry, tr.tip)
    on, off = dist <= 8.0, dist > 40.0
    rows = []
    for name, o in outs.items():
        a, b = o[on].astype(float), o[off].astype(float)
        so = float(b.std())
        cnr = (float(a.mean()) - float(b.mean())) / so if so > 0 else float("nan")
        rows.append(dict(filter=name, auc=_auc(a, b), cnr=cnr,
                         bright_off=float(np.mean(b >= np.median(a)))))
    return pd.DataFrame(rows).sort_values("auc", ascending=False).reset_index(drop=True)


def filter_figure(image_name: str = "agar_R130_01.png"):
    """The filter outputs of Fig. 8 (a)-(f) on one sample image, each titled with its AUC (:func:`filter_contrast`)."""
    img, tr, outs = _filter_outputs(image_name)
    tab = filter_contrast(image_name).set_index("filter")
    fig = _figure(figsize=(11, 5.6), layout="constrained")
    axes = fig.subplots(2, 3).ravel()
    for ax, (name, o), letter in zip(axes, outs.items(), "abcdef"):
        ax.imshow(o[::2, ::2], cmap="gray")
        ax.plot([tr.entry[0] / 2, tr.tip[0] / 2], [tr.entry[1] / 2, tr.tip[1] / 2], "m:", lw=1)
        ax.set_title(f"({letter}) {name}\nAUC {tab.loc[name, 'auc']:.2f}, "
                     f"rest as bright as the shaft {100 * tab.loc[name, 'bright_off']:.0f} %", fontsize=11)
        ax.set_axis_off()
    fig.suptitle(f"Reproduces Fig. 8 of the source on {image_name} (truth dotted), with a number per panel")
    return fig


# ----------------------------------------------------------------------------- held out
@functools.lru_cache(maxsize=1)
def _fit_script():
    """``data/fit_score.py``, the script that fits the needle score (a data script, not a module)."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location("fit_score", DATA / "fit_score.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("fit_score", mod)
    spec.loader.exec_module(mod)
    return mod


@functools.lru_cache(maxsize=1)
def _held_out():
    fs = _fit_script()
    return fs.fitted_and_held_out(fs.read_table())


def held_out_table():
    """The needle score on each of its training sets: fitted on all of them, and held out.

    ``data/fit_score.py`` fits the score on ``data/training/features.csv``
    (every line candidate of the training frames). Held out: refitted on the
    other sets and then scored on this one (:func:`fit_score.cross_validate`,
    what ``fit_score.py --cv`` prints). A few seconds.

    Returns
    -------
    pandas.DataFrame
        One row per training set: ``needles``, ``found (fitted)``, ``found (held out)``
        (on the needle), ``wrong line (fitted)``, ``wrong line (held out)``, ``no needle``,
        ``false (fitted)``, ``false (held out)`` (frames without a needle found all the same).
    """
    import pandas as pd

    full, held = _held_out()
    rows = []
    for s in sorted(held):
        a, h = full[s], held[s]
        rows.append({"set": s, "needles": a["needle"], "found (fitted)": a["found_right"],
                     "found (held out)": h["found_right"], "wrong line (fitted)": a["found_wrong"],
                     "wrong line (held out)": h["found_wrong"], "no needle": a["no_needle"],
                     "false (fitted)": a["false_found"], "false (held out)": h["false_found"]})
    return pd.DataFrame(rows).set_index("set")


# ----------------------------------------------------------------------------- exercises
def check_07_1(answer) -> Check:
    """Exercise 1: the localizer's own RMS tip error if the source's RMS tip error includes a 1 mm tracker.

    Independent errors add in quadrature: m^2 = e^2 + t^2 with m the source's RMS tip
    error and t the tracker's (:data:`SOURCE`), so e = sqrt(m^2 - t^2) (0.607 mm).
    """
    if not_answered(answer):
        return Check(False, "no answer yet: set answer_1 to the localizer's own RMS tip error in mm.")
    try:
        a = float(answer)
    except (TypeError, ValueError):
        return Check(False, f"the answer should be a number of mm, got {answer!r}.")
    m, t = SOURCE["tip_rms_mm"], SOURCE["tracker_mm"]
    expected = math.sqrt(m ** 2 - t ** 2)
    if abs(a - (m - t)) < 0.01:
        return Check(False, f"{m - t:.2f} mm is {m:g} - {t:g}: you subtracted the errors, but independent "
                            "errors add in quadrature (their variances add).")
    if abs(a - math.hypot(m, t)) < 0.01:
        return Check(False, f"{math.hypot(m, t):.2f} mm is sqrt({m:g}^2 + {t:g}^2): the measured {m:g} mm "
                            "already contains the tracker's error, so its variance must be taken away, "
                            "not added.")
    if abs(a - m) < 0.005:
        return Check(False, f"{m:g} mm is what the source measured against the tracker: it includes the "
                            f"tracker's own {t:g} mm error.")
    if abs(a - (m ** 2 - t ** 2)) < 0.005:
        return Check(False, f"{m ** 2 - t ** 2:.3g} is a variance (mm^2): take its square root.")
    return check_number(a, expected, abs_tol=0.01, what="the localizer's own RMS tip error", unit="mm",
                        hint=f"Use {m:g}^2 = e^2 + {t:g}^2 and solve for e.")


def check_07_2(answer) -> Check:
    """Exercise 2: the time cut (%) of the source's measured sequential -> bin-packed ms (errata E11: 62 %, not 56 %)."""
    if not_answered(answer):
        return Check(False, "no answer yet: set answer_2 to the cut in processing time, in percent.")
    try:
        a = float(answer)
    except (TypeError, ValueError):
        return Check(False, f"the answer should be a number (percent), got {answer!r}.")
    seq, pipe = SOURCE["frame_sequential_ms"], SOURCE["frame_bin_packed_ms"]
    expected = 100.0 * (seq - pipe) / seq
    if abs(a - 56.0) < 0.6 or abs(a - 56.25) < 0.1:
        return Check(False, "56 % is the source's figure, but it is the cut of the ideal schema "
                            "(4 frames in 1.75T instead of 4T), not of the measured times (errata E11).")
    if abs(a - expected / 100.0) < 0.005:
        return Check(False, f"{a:g} is a fraction: give it in percent.")
    if abs(a - seq / pipe) < 0.02:
        return Check(False, f"{a:g} is the speed-up ({seq:g} / {pipe:g}), not the cut in percent.")
    if abs(a - 100.0 * pipe / seq) < 0.5:
        return Check(False, f"{a:g} % is the time that is left ({pipe:g} / {seq:g}), not the time cut.")
    if abs(a - 100.0 * (seq - pipe) / pipe) < 0.5:
        return Check(False, f"{a:g} % divides by the pipelined time; a cut is relative to the original {seq:g} ms.")
    return check_number(a, expected, abs_tol=0.3, what="the measured time cut", unit="%",
                        hint="Cut = (t_sequential - t_pipelined) / t_sequential x 100.")


_EX3 = {
    "A": "the gate only rejects measurements that disagree with the prediction; before the first "
         "detection there is no prediction, so needle frames without any estimate mean that the "
         "localizer detected nothing there.",
    "B": "the single-frame localizer has to tell a line from speckle streaks with no prior, "
         "and a short shaft (early in the insertion, or the short shafts of the stress test) gives "
         "too little line to stand out; the difference to the first frame removes the still speckle, "
         "so even a few mm of shaft show up.",
    "C": "the angle sweep shows the localizer still finds shallow needles; the sequence's "
         "needle is at 35 deg anyway.",
    "D": "the thresholds are applied to the Gabor output along the best line candidate; a short "
         "shaft is rejected before that matters (no candidate scores as a needle: 'no needle-like "
         "line'), and long shafts in the same dense speckle are found.",
}


def check_07_3(answer) -> Check:
    """Exercise 3 (multiple choice A-D): why short shafts are missed and ``measure="locate"`` starts late."""
    why_not = {k: v for k, v in _EX3.items() if k != "B"}
    return check_choice(answer, "B", why_not, _EX3["B"], name="answer_3")


def check_07_4(answer) -> Check:
    """Exercise 4: percent of the real frames without a needle (``hybrid/dev``) taken for one, held out."""
    if not_answered(answer):
        return Check(False, "no answer yet: set answer_4 to a percentage.")
    a = as_number(answer)
    if a is None:
        return Check(False, f"the answer should be a number (percent), got {answer!r}.")
    full, held = _held_out()
    n = held["hybrid/dev"]["no_needle"]
    k_held, k_fit = held["hybrid/dev"]["false_found"], full["hybrid/dev"]["false_found"]
    expected = 100.0 * k_held / n
    if abs(a - expected / 100.0) < 0.005 and expected > 1:
        return Check(False, f"{a:g} is a fraction: give it in percent.")
    if abs(a - 100.0 * k_fit / n) < 0.5 and k_fit != k_held:
        return Check(False, f"{a:g} % is the rate of the score fitted on these very frames: that is what "
                            "it learnt, not what it does on frames it has not seen. Take the held-out column.")
    if abs(a - k_held) < 1e-9 and k_held != expected:
        return Check(False, f"{a:g} is the number of frames; divide by the {n} frames without a needle.")
    return check_number(a, expected, abs_tol=0.5, what="the held-out false-detection rate on real frames",
                        unit="%", hint="Rate = false (held out) / no needle x 100, in the hybrid/dev row.")
