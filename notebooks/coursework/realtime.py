"""Notebook 6 (real time): stage timings, bin packing, Gantt charts, timing runs and checkers.

What ``notebooks/06_real_time.ipynb`` shows (thesis sections 5.3 and 6.1.4),
as plain functions the tests can call without a kernel:

* Table 3 of the source and its bins: :func:`table3_frame`,
  :data:`SOURCE_BINS` (the four bins P1-P4 as we read the table);
* the localizer's stages timed on this machine: :func:`sample_frames`,
  :func:`measure_stages`;
* schedules of sequential and bin-packed (pipelined) processing and their
  Gantt chart (Fig. 26): :func:`sequential_schedule`,
  :func:`pipeline_schedule` (with a limited number of cores),
  :func:`fig26_gantt`, :func:`render_gantt`, :func:`make_gantt_explorer`,
  :func:`ideal_speedups`;
* sequential against pipelined runs on this machine (Fig. 28):
  :func:`time_runs`, :func:`runs_table`, :func:`fig28_histogram`;
* the thin helpers of the step-by-step cells (the notebook times the stages
  and runs the bench itself): :func:`show_stage_times` and
  :func:`timing_from_bench`;
* the exercises' checkers :func:`check_6_1` (write the best 2-bin split,
  checked against :func:`needleloc.pipeline.pack_bins` on several inputs),
  :func:`check_6_2` (measure threads against processes with the bench) and
  :func:`check_6_3` (why threads do not help: the GIL).

Nothing here asserts a timing: the tests check the schedules, the packing and
the checkers; the timing runs only measure.
"""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

import numpy as np

from needleloc.reference import source_figures

from coursework import DATA, Check, Explorer, check_choice, not_answered

__all__ = [
    "DATA", "SOURCE", "STAGE_TABLE3_ROWS", "SOURCE_BINS", "table3_frame", "sample_frames", "measure_stages",
    "sequential_schedule", "pipeline_schedule", "makespan_ms", "fig26_gantt", "render_gantt",
    "make_gantt_explorer", "ideal_speedups", "time_runs", "runs_table", "fig28_histogram",
    "show_stage_times", "timing_from_bench",
    "EX6_1_TIMES", "ex6_1_inputs", "check_6_1", "EX6_2_BINS", "check_6_2", "EX6_3_CHOICES", "check_6_3",
]


#: The source's reference figures (one flat dict, from ``needleloc/data/thesis_reference.json``).
SOURCE = source_figures()

#: What of Table 3 each stage of the toolkit's localizer covers (stage names:
#: :data:`needleloc.locate.STAGE_NAMES`); "ours" marks what the source does not have.
STAGE_TABLE3_ROWS = {
    "prepare": "image read + (ours: imaging region)",
    "candidates": "(ours: line candidate search; the source uses the quadrant method)",
    "gabor": "Gabor filter + median filter + Otsu + parameter tuning",
    "ransac": "binarization + morphological opr. + RANSAC line fitting",
    "tip": "Gabor filter (2nd) + median filter + Otsu (2nd) + needle tip estimation",
    "score": "(ours: needle / no-needle score)",
}

#: The source's four bins (Table 3, "P1".."P4"), as we read the table's layout: the bin label
#: stands beside the middle row of each group. Stage names as in
#: :data:`needleloc.pipeline.TABLE3_STAGES_MS`.
SOURCE_BINS = {
    "P1": ("image read", "gabor", "median"),
    "P2": ("otsu", "tuning", "morphology", "ransac"),
    "P3": ("gabor 2", "median 2"),
    "P4": ("otsu 2", "tuning 2", "tip"),
}


def _figure(w=10.0, h=4.0):
    """A bare Figure with an Agg canvas (no pyplot: nothing is shown twice or left open)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _times_list(stage_ms):
    """(names, times) from a dict name -> ms or name -> (mean, std), or a sequence of ms."""
    if isinstance(stage_ms, dict):
        names = list(stage_ms)
        vals = [v[0] if isinstance(v, (tuple, list)) else v for v in stage_ms.values()]
    else:
        vals = list(stage_ms)
        names = [f"S{i + 1}" for i in range(len(vals))]
    t = np.asarray(vals, dtype=float)
    if t.ndim != 1 or t.size == 0 or not np.all(np.isfinite(t)) or np.any(t < 0):
        raise ValueError("stage times must be a non-empty sequence of finite times >= 0 (ms)")
    return names, t


# ============================================================================ Table 3
def table3_frame(k: int = 4):
    """Table 3 of the source with its bins and the optimal packing into ``k`` bins.

    Returns
    -------
    pandas.DataFrame
        One row per stage: ``stage``, ``mean_ms``, ``std_ms`` (C++/OpenCV,
        Xeon E5-2620 2 GHz), ``source_bin`` (:data:`SOURCE_BINS`) and
        ``packed_bin`` (:func:`needleloc.pipeline.pack_bins` into ``k`` bins).
        ``df.attrs``: ``total_ms`` (30.23; the table's "overall" row,
        :data:`SOURCE` ``frame_sequential_ms``, is larger: the rest is not
        itemised), ``overall_ms`` (that row), ``source_bin_ms`` and
        ``packed_bin_ms`` (bin sums).
    """
    import pandas as pd

    from needleloc.pipeline import TABLE3_STAGES_MS, bin_times, pack_bins

    names = list(TABLE3_STAGES_MS)
    mean = [TABLE3_STAGES_MS[n][0] for n in names]
    src = {s: b for b, ss in SOURCE_BINS.items() for s in ss}
    bins = pack_bins(mean, k)
    packed = {i: f"B{j + 1}" for j, b in enumerate(bins) for i in b}
    df = pd.DataFrame(dict(stage=names, mean_ms=mean,
                           std_ms=[TABLE3_STAGES_MS[n][1] for n in names],
                           source_bin=[src[n] for n in names],
                           packed_bin=[packed[i] for i in range(len(names))]))
    df.attrs["total_ms"] = float(np.sum(mean))
    df.attrs["overall_ms"] = SOURCE["frame_sequential_ms"]
    df.attrs["overall_std_ms"] = SOURCE["frame_sequential_std_ms"]
    df.attrs["source_bin_ms"] = {b: round(float(df.loc[df.source_bin == b, "mean_ms"].sum()), 2)
                                 for b in SOURCE_BINS}
    df.attrs["packed_bin_ms"] = {f"B{j + 1}": round(v, 2)
                                 for j, v in enumerate(bin_times(mean, bins))}
    return df


# ============================================================================ measuring the stages
@lru_cache(maxsize=4)
def _frames_cached(n, start):
    from needleloc.io import read_image

    paths = sorted((DATA / "sequence").glob("frame_*.png"))
    sel = paths[start:start + n]
    if len(sel) < n:
        raise ValueError(f"only {len(sel)} frames from frame {start}; the sequence has "
                         f"{len(paths)}")
    return tuple(read_image(p) for p in sel)


def sample_frames(n: int = 30, start: int = 26) -> list:
    """``n`` consecutive frames of ``data/sequence`` from ``start`` (uint8, 640 x 480).

    The default 26..55 are frames with the needle in the image plane
    (insertion, hold, retraction): every stage runs on them.
    """
    n, start = int(n), int(start)
    if n < 1 or start < 0:
        raise ValueError("n must be >= 1 and start >= 0")
    return list(_frames_cached(n, start))


def measure_stages(frames, *, pixel_mm: float = 0.06, warmup: int = 2):
    """Time every stage of the localizer on ``frames`` (one thread, OpenCV limited to 1 thread).

    Parameters
    ----------
    frames : list of 2-D arrays
    pixel_mm : float
    warmup : int
        Frames run first and not counted (caches, kernels).

    Returns
    -------
    pandas.DataFrame
        One row per stage of :func:`needleloc.locate.localizer_stages`
        (:data:`needleloc.locate.STAGE_NAMES`, in order): ``stage``,
        ``table3_rows`` (what of Table 3 it covers, :data:`STAGE_TABLE3_ROWS`),
        ``mean_ms``, ``std_ms``, ``n`` (frames that ran it: a frame that ends
        early, with no needle, skips the later stages). ``df.attrs["results"]``: the
        :class:`needleloc.pipeline.FrameResult` list, ``df.attrs["total_ms"]``.
    """
    import cv2
    import pandas as pd

    from needleloc.locate import localizer_stages
    from needleloc.pipeline import run_sequential

    frames = list(frames)
    if not frames:
        raise ValueError("frames is empty")
    stages = localizer_stages(pixel_mm)
    nt = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        for _ in run_sequential(frames[:max(int(warmup), 0)], stages):
            pass
        res = list(run_sequential(frames, stages))
    finally:
        cv2.setNumThreads(nt)
    rows = []
    for st in stages:
        v = np.array([r.stage_ms[st.name] for r in res if st.name in r.stage_ms])
        rows.append(dict(stage=st.name, table3_rows=STAGE_TABLE3_ROWS.get(st.name, ""),
                         mean_ms=float(v.mean()) if v.size else 0.0,
                         std_ms=float(v.std(ddof=1)) if v.size > 1 else 0.0, n=int(v.size)))
    df = pd.DataFrame(rows)
    df.attrs["results"] = res
    df.attrs["total_ms"] = float(df["mean_ms"].sum())
    return df


# ============================================================================ schedules (Fig. 26)
def _bin_ms(bin_ms):
    t = np.asarray(list(bin_ms), dtype=float)
    if t.ndim != 1 or t.size == 0 or not np.all(np.isfinite(t)) or np.any(t < 0):
        raise ValueError("bin_ms must be a non-empty sequence of finite bin times >= 0 (ms)")
    return t


def sequential_schedule(bin_ms, n_frames: int = 4):
    """Schedule of sequential processing: each frame runs all bins, then the next frame starts.

    Parameters
    ----------
    bin_ms : sequence of float
        Time of each bin (ms), in processing order.
    n_frames : int

    Returns
    -------
    pandas.DataFrame
        Columns ``frame``, ``bin`` (0-based), ``core`` (always 0),
        ``start_ms``, ``end_ms``.
    """
    import pandas as pd

    t = _bin_ms(bin_ms)
    n = int(n_frames)
    if n < 1:
        raise ValueError("n_frames must be >= 1")
    rows, now = [], 0.0
    for f in range(n):
        for b, d in enumerate(t):
            rows.append(dict(frame=f, bin=b, core=0, start_ms=now, end_ms=now + float(d)))
            now += float(d)
    return pd.DataFrame(rows)


def pipeline_schedule(bin_ms, n_frames: int = 4, cores: int | None = None):
    """Schedule of the bin-packed pipeline (section 5.3): bin ``b`` of frame ``n`` starts when
    bin ``b - 1`` of frame ``n`` and bin ``b`` of frame ``n - 1`` are done and a core is free.

    Parameters
    ----------
    bin_ms : sequence of float
        Time of each bin (ms).
    n_frames : int
    cores : int or None
        Cores available (None: one per bin). With fewer cores than bins the
        ready bins wait for a core (greedy list scheduling, oldest frame
        first).

    Returns
    -------
    pandas.DataFrame
        Columns ``frame``, ``bin``, ``core``, ``start_ms``, ``end_ms``.
        With one core per bin and equal bins ``T/k``, ``n`` frames take
        ``(k + n - 1) T / k`` (4 frames, 4 bins: 1.75 T).
    """
    import pandas as pd

    t = _bin_ms(bin_ms)
    n = int(n_frames)
    if n < 1:
        raise ValueError("n_frames must be >= 1")
    k = t.size
    c = k if cores is None else int(cores)
    if c < 1:
        raise ValueError("cores must be >= 1")
    end = np.full((n, k), np.nan)
    free = [0.0] * c
    nxt = [0] * k                    # next frame to schedule in each bin
    rows = []
    for _ in range(n * k):
        best = None
        for b in range(k):
            f = nxt[b]
            if f >= n or (b > 0 and nxt[b - 1] <= f):
                continue             # done, or the frame has not finished the previous bin
            ready = max(end[f, b - 1] if b > 0 else 0.0, end[f - 1, b] if f > 0 else 0.0)
            core = int(np.argmin(free))
            start = max(ready, free[core])
            key = (start, f, b)
            if best is None or key < best[0]:
                best = (key, f, b, core)
        (start, f, b), _, _, core = best
        end[f, b] = start + float(t[b])
        free[core] = end[f, b]
        nxt[b] += 1
        rows.append(dict(frame=f, bin=b, core=core, start_ms=start, end_ms=end[f, b]))
    return pd.DataFrame(rows).sort_values(["frame", "bin"]).reset_index(drop=True)


def makespan_ms(schedule) -> float:
    """Time (ms) from the first start to the last end of a schedule."""
    return float(schedule["end_ms"].max() - schedule["start_ms"].min())


def _gantt(ax, sched, *, by="bin", unit=1.0, unit_name="ms", n_rows=None, labels=None):
    import matplotlib as mpl

    cmap = mpl.colormaps["tab10"]
    rows = int(sched[by].max()) + 1 if n_rows is None else n_rows
    for r in sched.itertuples():
        y = getattr(r, by)
        ax.barh(y, (r.end_ms - r.start_ms) / unit, left=r.start_ms / unit, height=0.7,
                color=cmap(r.frame % 10), edgecolor="k", lw=0.5)
        w = (r.end_ms - r.start_ms) / unit
        lab = f"F{r.frame + 1}" if labels is None else labels[r.bin]
        if w > 0:
            ax.text((r.start_ms + r.end_ms) / 2 / unit, y, lab, ha="center", va="center",
                    fontsize=7)
    ax.set_yticks(range(rows))
    ax.set_ylim(rows - 0.5, -0.5)
    ax.set_xlabel(f"time ({unit_name})")


def fig26_gantt(bin_ms=(0.25, 0.25, 0.25, 0.25), n_frames: int = 4, *, unit: str = "T",
                cores: int | None = None):
    """Reproduce Fig. 26: sequential against bin-packed processing of ``n_frames`` frames.

    Parameters
    ----------
    bin_ms : sequence of float
        Bin times; the default four equal bins of ``T/4`` (``T = 1``) are
        the source's best case.
    n_frames : int
    unit : {"T", "ms"}
        Time axis in units of the whole-frame time ``T = sum(bin_ms)``, or ms.
    cores : int or None
        Cores for the pipeline (None: one per bin).

    Returns
    -------
    matplotlib.figure.Figure
        (a) sequential: one row, the frames one after the other (bars
        coloured by frame, labelled by bin); (b) bin packing: one row per bin
        (P1..Pk), bars labelled by frame. The titles give the total times.
    """
    t = _bin_ms(bin_ms)
    T = float(t.sum())
    u, uname = (T, "T") if unit == "T" else (1.0, "ms")
    if unit not in ("T", "ms"):
        raise ValueError("unit must be 'T' or 'ms'")
    seq = sequential_schedule(t, n_frames)
    pipe = pipeline_schedule(t, n_frames, cores)
    fig = _figure(10, 2.2 + 0.35 * (t.size + 1))
    a0, a1 = fig.subplots(2, 1, sharex=True, height_ratios=[1, max(t.size, 1)])
    labels = [f"P{b + 1}" for b in range(t.size)]
    _gantt(a0, seq.assign(row=0), by="row", unit=u, unit_name=uname, n_rows=1, labels=labels)
    a0.set_yticks([0], ["thread 1"])
    a0.set_title(f"(a) sequential: {n_frames} frames in {makespan_ms(seq) / u:.3g} {uname}",
                 fontsize=11)
    _gantt(a1, pipe, by="bin", unit=u, unit_name=uname)
    a1.set_yticks(range(t.size), labels)
    cut = 100 * (1 - makespan_ms(pipe) / makespan_ms(seq))
    core_txt = "" if cores is None else f", {cores} core(s)"
    a1.set_title(f"(b) bin packing ({t.size} bins{core_txt}): {n_frames} frames in "
                 f"{makespan_ms(pipe) / u:.3g} {uname} ({cut:.1f} % less)", fontsize=11)
    fig.suptitle("Reproduces Fig. 26 of the source: sequential and bin-packing schedules",
                 fontsize=11)
    return fig


def render_gantt(k: int = 4, n_frames: int = 4, cores: int = 4, stage_ms=None):
    """Widget callback: pack ``stage_ms`` into ``k`` bins and draw both schedules (in ms).

    Parameters
    ----------
    k : int
        Number of bins (:func:`needleloc.pipeline.pack_bins`).
    n_frames : int
    cores : int
        Cores available to the pipeline.
    stage_ms : dict or sequence or None
        Stage times (ms); None: Table 3 (:data:`needleloc.pipeline.TABLE3_STAGES_MS`).

    Returns
    -------
    matplotlib.figure.Figure
        :func:`fig26_gantt` of the packed bins, with the steady-state
        speed-up ``T / max(bin)`` (bounded by the cores) in the title.
    """
    from needleloc.pipeline import TABLE3_STAGES_MS, bin_times, pack_bins

    names, t = _times_list(TABLE3_STAGES_MS if stage_ms is None else stage_ms)
    bins = pack_bins(t, int(k))
    bt = bin_times(t, bins)
    fig = fig26_gantt(bt, int(n_frames), unit="ms", cores=int(cores))
    steady = max(max(bt), float(t.sum()) / min(len(bt), int(cores)))
    groups = ["+".join(names[i] for i in b) for b in bins]
    fig.suptitle(f"{len(bt)} bins of {', '.join(f'{v:.2f}' for v in bt)} ms; steady state one "
                 f"frame every {steady:.2f} ms: speed-up {t.sum() / steady:.2f} "
                 f"(ideal T/max bin = {t.sum() / max(bt):.2f})", fontsize=11)
    fig.axes[1].set_yticks(range(len(bt)), [g if len(g) < 28 else g[:25] + "..." for g in groups],
                           fontsize=7)
    return fig


def make_gantt_explorer(stage_ms=None, k: int = 4, n_frames: int = 4, cores: int = 4) -> Explorer:
    """Explorer of :func:`render_gantt`: number of bins, frames and cores.

    ``stage_ms`` (dict name -> ms) fixes the stage times, e.g. those measured
    by :func:`measure_stages`; None: Table 3.
    """
    import ipywidgets as w

    def render(k, n_frames, cores):
        return render_gantt(k, n_frames, cores, stage_ms)

    from needleloc.pipeline import TABLE3_STAGES_MS

    n = len(_times_list(TABLE3_STAGES_MS if stage_ms is None else stage_ms)[1])
    return Explorer(render=render, controls={
        "k": w.IntSlider(value=int(k), min=1, max=n, description="bins k",
                         continuous_update=False),
        "n_frames": w.IntSlider(value=int(n_frames), min=1, max=12, description="frames",
                                continuous_update=False),
        "cores": w.IntSlider(value=int(cores), min=1, max=8, description="cores",
                             continuous_update=False),
    })


def ideal_speedups(stage_ms=None, ks=(1, 2, 3, 4, 6), cores=None):
    """Steady-state speed-up of ``k`` packed bins: ``T / max(bin)``, or bounded by ``cores``.

    Returns
    -------
    pandas.DataFrame
        ``k``, ``max_bin_ms``, ``speedup`` (unlimited cores), and with
        ``cores`` also ``speedup_on_cores = T / max(max bin, T / min(k, cores))``.
    """
    import pandas as pd

    from needleloc.pipeline import TABLE3_STAGES_MS, bin_times, pack_bins

    _, t = _times_list(TABLE3_STAGES_MS if stage_ms is None else stage_ms)
    rows = []
    for k in ks:
        bt = bin_times(t, pack_bins(t, int(k)))
        row = dict(k=len(bt), max_bin_ms=max(bt), speedup=float(t.sum()) / max(bt))
        if cores is not None:
            row["speedup_on_cores"] = float(t.sum()) / max(max(bt), float(t.sum()) /
                                                           min(len(bt), int(cores)))
        rows.append(row)
    return pd.DataFrame(rows)


# ============================================================================ timing runs (Fig. 28)
def time_runs(frames, *, k: int = 2, repeats: int = 3, pixel_mm: float = 0.06,
              backends=("thread", "process"), ceiling: bool = False):
    """Sequential against pipelined processing of ``frames`` on this machine.

    The toolkit's one benchmark, :func:`needleloc.pipeline.benchmark` (the one
    ``needleloc bench`` runs), in the notebook's form. Per repeat, interleaved:
    one sequential pass (OpenCV 1 thread), then one pipelined pass per
    backend (:class:`needleloc.pipeline.Pipeline` threads,
    :class:`needleloc.pipeline.ProcessPipeline` processes started by
    forkserver), bins packed from the stage means of the first sequential
    pass; with ``ceiling`` also two processes on alternate whole frames (the
    machine's ceiling). Timings on a shared machine are noisy: compare within
    a repeat.

    Parameters
    ----------
    frames : list of 2-D arrays
    k : int
        Number of bins.
    repeats : int
    pixel_mm : float
    backends : tuple of {"thread", "process"}
    ceiling : bool
        Measure the frame-parallel ceiling too (``ceiling_ms``).

    Returns
    -------
    dict
        ``bins`` (stage names per bin), ``bin_ms``, ``ideal_speedup``
        (T / max bin), ``runs``: name -> list of
        :class:`needleloc.pipeline.RunStats` (one per repeat; names
        ``"sequential"``, ``"pipeline (threads)"``, ``"pipeline (processes)"``),
        ``identical`` (the pipelines gave the sequential answers),
        ``ceiling_ms`` (list, empty without ``ceiling``) and ``result`` (the
        :class:`needleloc.pipeline.BenchResult`).
    """
    from needleloc.pipeline import LocalizerStages, benchmark

    frames = list(frames)
    if not frames:
        raise ValueError("frames is empty")
    for b in backends:
        if b not in ("thread", "process"):
            raise ValueError("backends must be 'thread' and/or 'process'")
    res = benchmark(frames, stages=LocalizerStages(pixel_mm), bins=int(k), repeat=int(repeats),
                    backends=tuple(backends), ceiling=bool(ceiling) and "process" in backends)
    return timing_from_bench(res)


def runs_table(timing: dict):
    """Summary of :func:`time_runs`: ms per frame (median over repeats) and speed-up.

    Returns
    -------
    pandas.DataFrame
        One row per run: ``ms_per_frame`` (steady state; sequential: wall
        time / frames), ``speedup`` (median over repeats of sequential /
        run, within each repeat), ``latency_ms`` (mean per-frame latency).
    """
    import pandas as pd

    seq = np.array([s.ms_per_frame for s in timing["runs"]["sequential"]])
    rows = []
    for name, stats in timing["runs"].items():
        ms = np.array([s.ms_per_frame if name.startswith("sequential") else s.steady_ms for s in stats])
        rows.append(dict(run=name, ms_per_frame=float(np.median(ms)),
                         speedup=float(np.median(seq / ms)),
                         latency_ms=float(np.mean([np.mean(s.latency_ms) for s in stats]))))
    if timing.get("ceiling_ms"):
        c = np.asarray(timing["ceiling_ms"], float)
        rows.append(dict(run="ceiling: processes on alternate whole frames", ms_per_frame=float(np.median(c)),
                         speedup=float(np.median(seq[:len(c)] / c)), latency_ms=float("nan")))
    s_seq, s_packed = SOURCE["frame_sequential_ms"], SOURCE["frame_bin_packed_ms"]
    rows.append(dict(run=f"source, C++, 4 bins (sequential {s_seq:.2f} ms)", ms_per_frame=s_packed,
                     speedup=s_seq / s_packed, latency_ms=float("nan")))
    return pd.DataFrame(rows).set_index("run")


def fig28_histogram(timing: dict):
    """Reproduce Fig. 28 on this machine: histogram of the per-frame processing time.

    Sequential: each frame's time (start to end of its stages); pipelined:
    the interval between consecutive results once the pipeline is full (the
    first ``k`` results of each repeat left out).

    Returns
    -------
    matplotlib.figure.Figure
    """
    k = len(timing["bins"])
    data = {}
    for name, stats in timing["runs"].items():
        if name == "sequential":
            v = [x for s in stats for x in s.latency_ms]
        else:
            v = [x for s in stats for x in s.intervals_ms[k:]]
        data[name] = np.asarray(v, float)
    fig = _figure(9, 3.8)
    ax = fig.subplots()
    allv = np.concatenate([v for v in data.values() if v.size])
    hi = float(np.percentile(allv, 99)) * 1.1 if allv.size else 1.0
    edges = np.linspace(0, hi, 40)
    for name, v in data.items():
        ax.hist(np.clip(v, 0, hi), bins=edges, alpha=0.55,
                label=f"{name}: {v.mean():.2f} +- {v.std(ddof=1) if v.size > 1 else 0:.2f} ms")
    ax.set_xlabel("processing time per frame (ms)")
    ax.set_ylabel("frames")
    ax.legend(fontsize=8, loc="best", title=f"this machine, {k} bins "
              f"(source, C++: {SOURCE['frame_sequential_ms']:.2f} +- {SOURCE['frame_sequential_std_ms']:.2f} -> "
              f"{SOURCE['frame_bin_packed_ms']:.2f} +- {SOURCE['frame_bin_packed_std_ms']:.2f} ms, 4 bins)",
              title_fontsize=8)
    fig.suptitle("Reproduces Fig. 28 of the source (on this machine): processing time of the "
                 "sequential and the bin-packing methods", fontsize=11)
    return fig


# ============================================================================ the walkthrough's thin helpers
def show_stage_times(stage_ms: dict, *, title: str = ""):
    """Bar chart of the stage means measured in a cell (ms), beside the source's Table 3 total."""
    fig = _figure(9, 3.4)
    ax = fig.subplots()
    names, ms = list(stage_ms), [float(stage_ms[n]) for n in stage_ms]
    ax.bar(names, ms, color="tab:blue")
    for i, v in enumerate(ms):
        ax.text(i, v, f"{v:.2f}", ha="center", va="bottom", fontsize=9)
    ax.set_ylabel("mean time per frame (ms)")
    ax.set_title(title or f"this machine: {sum(ms):.2f} ms per frame in all "
                 f"(the source's Table 3: {SOURCE['frame_sequential_ms']:.2f} ms)", fontsize=11)
    ax.grid(alpha=0.3, axis="y")
    return fig


def timing_from_bench(res) -> dict:
    """The dict of :func:`time_runs` (for :func:`runs_table`, :func:`fig28_histogram`) from a
    :class:`needleloc.pipeline.BenchResult` a cell measured."""
    names = list(res.stage_names)
    runs = {"sequential": res.runs["sequential"]}
    for lab in ("pipeline (threads)", "pipeline (processes)"):
        if res.runs.get(lab):
            runs[lab] = res.runs[lab]
    bt = list(res.bin_ms)
    return dict(bins=[[names[i] for i in b] for b in res.bins], bin_ms=bt,
                ideal_speedup=float(sum(bt) / max(bt)), runs=runs, identical=bool(res.identical),
                ceiling_ms=list(res.ceiling_ms), result=res)


# ============================================================================ exercises
#: Exercise 1: stage times (ms), in processing order.
EX6_1_TIMES = (2.0, 9.0, 1.0, 8.0, 3.0, 5.0)


def _ex6_1_cuts():
    """Largest bin (ms) for every cut into two contiguous bins, by brute force."""
    t = list(EX6_1_TIMES)
    return {c: max(sum(t[:c]), sum(t[c:])) for c in range(1, len(t))}


def ex6_1_inputs():
    """The stage-time lists a 2-bin split function is checked on: :data:`EX6_1_TIMES`, then four more
    (the source's Table 3 stages, a dominant last stage, two stages, equal stages)."""
    from needleloc.reference import table3_stages_ms

    return [tuple(EX6_1_TIMES), tuple(m for m, _ in table3_stages_ms().values()),
            (1.0, 2.0, 3.0, 20.0), (4.0, 7.0), (3.0,) * 7]


def _check_split_function(fn) -> Check:
    from needleloc.pipeline import bin_times, pack_bins

    inputs = ex6_1_inputs()
    for k, t in enumerate(inputs):
        try:
            got = fn(list(t))
        except Exception as e:          # the student's code: report, do not raise
            return Check(False, f"my_split_2 raised {type(e).__name__}: {e} (on input {k}, {list(t)}).")
        if k == 0:
            c = check_6_1(got)
            if not c.ok:
                return Check(False, f"on EX6_1_TIMES: {c.message}")
            continue
        ref = max(bin_times(t, pack_bins(t, 2)))
        try:
            a = float(got)
        except (TypeError, ValueError):
            return Check(False, f"my_split_2 must return a number (ms), got {got!r} on input {k}.")
        if abs(a - ref) > 1e-9 + 1e-9 * ref:
            return Check(False, f"right on EX6_1_TIMES but not on input {k}, {[round(v, 2) for v in t]}: "
                         f"the best split's slower bin is {ref:.6g} ms, got {a:.6g}. Try every cut "
                         "point 1..n-1 (both bins non-empty) and keep the smallest maximum.")
    return Check(True, f"my_split_2 gives pack_bins's slower bin on all {len(inputs)} inputs, the "
                 "source's Table 3 among them. pack_bins does the same for any k by dynamic "
                 "programming instead of trying every combination of cuts.")


def check_6_1(answer) -> Check:
    """Exercise 1: the best split of ordered stage times into 2 contiguous bins.

    ``answer``: a function ``my_split_2(times) -> slower bin (ms)``, checked
    against :func:`needleloc.pipeline.pack_bins` on :func:`ex6_1_inputs`; or a
    number, the slower bin (ms) for :data:`EX6_1_TIMES` (reference: brute
    force over the 5 cut points, not :func:`pack_bins`).
    """
    if callable(answer):
        return _check_split_function(answer)
    cuts = _ex6_1_cuts()
    best = min(cuts.values())
    total = float(sum(EX6_1_TIMES))
    if not_answered(answer):
        return Check(False, "no answer yet: set answer_1 to the time of the slower bin (ms) of "
                     "the best 2-bin split.")
    if isinstance(answer, (list, tuple)) and answer and isinstance(answer[0], (list, tuple)):
        return Check(False, "give the slower bin's time in ms (a number), not the bins "
                     "themselves.")
    try:
        a = float(answer)
    except (TypeError, ValueError):
        return Check(False, f"answer_1 should be a number of ms, got {answer!r}.")
    if abs(a - best) <= 1e-6 + 0.005 * best:
        c = min(cuts, key=cuts.get)
        return Check(True, f"cut after stage {c}: bins of {sum(EX6_1_TIMES[:c]):g} and "
                     f"{sum(EX6_1_TIMES[c:]):g} ms, one frame every {best:g} ms in the steady "
                     f"state: speed-up {total / best:.2f}, not 2 (stages are indivisible).")
    if abs(a - total / 2) <= 0.01:
        return Check(False, f"{a:g} ms = T/2 would need the two bins exactly equal: the stages "
                     "cannot be split, and each bin is a contiguous run of stages in their "
                     "order (9 + 5 | 2 + 1 + 8 + 3 would reorder them).")
    if abs(a - total) <= 0.01:
        return Check(False, f"{a:g} ms is the whole frame (one bin, sequential).")
    for c, v in cuts.items():
        if abs(a - v) <= 0.01:
            return Check(False, f"{a:g} ms is the slower bin of the cut after stage {c} "
                         f"({sum(EX6_1_TIMES[:c]):g} | {sum(EX6_1_TIMES[c:]):g} ms); another cut "
                         "gives a smaller maximum.")
    if a < best:
        return Check(False, f"{a:g} ms is impossible: try every cut point and take the larger "
                     "bin of each.")
    return Check(False, f"{a:g} ms is not the slower bin of any cut: bins are sums of "
                 "consecutive stages.")


#: Exercise 2: the number of bins of the bench the student runs.
EX6_2_BINS = 3


def check_6_2(answer) -> Check:
    """Exercise 2: measure threads against processes with :func:`needleloc.pipeline.benchmark`.

    ``answer = (bench, speedup_processes, speedup_threads)``: the
    :class:`~needleloc.pipeline.BenchResult` of a run with both backends and
    the two speed-ups read from ``bench.to_dict()`` (``"speedup"`` and
    ``"speedup_threads"``). Timings vary from run to run: the checker checks
    the reading, and comments on what was measured.
    """
    from needleloc.pipeline import BenchResult

    if not_answered(answer):
        return Check(False, "no answer yet: set answer_2 = (bench, speedup_processes, "
                     "speedup_threads).")
    if not isinstance(answer, (tuple, list)) or len(answer) != 3 or not isinstance(answer[0], BenchResult):
        return Check(False, "answer_2 must be (bench, speedup_processes, speedup_threads), bench the "
                     "result of benchmark(...).")
    bench = answer[0]
    if len(bench.bins) != EX6_2_BINS:
        return Check(False, f"this bench ran {len(bench.bins)} bins: the exercise asks for bins={EX6_2_BINS}.")
    d = bench.to_dict()
    if "speedup_threads" not in d:
        return Check(False, "the bench must run both pipelines: backends=(\"process\", \"thread\") "
                     "(the process one first).")
    try:
        sp, st = float(answer[1]), float(answer[2])
    except (TypeError, ValueError):
        return Check(False, "the two speed-ups must be numbers.")
    if not (math.isfinite(sp) and math.isfinite(st)):
        return Check(False, "the two speed-ups must be finite numbers.")
    rp, rt_ = d["speedup"], d["speedup_threads"]

    def same(a, b):
        return abs(a - b) <= 1e-6 * max(1.0, abs(b))

    if same(sp, rt_) and same(st, rp) and not same(rp, rt_):
        return Check(False, "the pair is swapped: the processes' speed-up (\"speedup\") first, "
                     "then the threads' (\"speedup_threads\").")
    if same(sp, d["ideal_speedup"]) or same(st, d["ideal_speedup"]):
        return Check(False, "ideal_speedup is T / max bin, what perfect workers would give; the "
                     "measured ones are \"speedup\" (processes) and \"speedup_threads\".")
    if same(sp, d["pipelined_ms"]) or same(st, d.get("pipelined_threads_ms", math.nan)):
        return Check(False, "those are ms per frame: the speed-ups are sequential / pipelined "
                     "(\"speedup\", \"speedup_threads\").")
    if not (same(sp, rp) and same(st, rt_)):
        return Check(False, f"this bench measured {rp:.3f} (processes) and {rt_:.3f} (threads): "
                     "read them from bench.to_dict()[\"speedup\"] and [\"speedup_threads\"].")
    if not d["results_identical"]:
        return Check(False, "the pipelines did not give the sequential answers: run it again.")
    note = ("processes gained more than threads, as expected: the threads share the interpreter "
            "lock (exercise 3)." if rp > rt_ else
            "this time threads did as well as processes: on a busy shared machine the difference "
            "can vanish; run it again with repeat=3 and compare within a repeat.")
    return Check(True, f"{len(bench.bins)} bins of {', '.join(f'{v:.1f}' for v in bench.bin_ms)} ms "
                 f"(ideal speed-up {d['ideal_speedup']:.2f}): processes {rp:.2f} x, threads "
                 f"{rt_:.2f} x the sequential run; {note}")


EX6_3_CHOICES = {
    "a": "Linux runs all the threads of one process on a single core, one after the other.",
    "b": "The threads share the interpreter lock: only OpenCV and large numpy calls overlap.",
    "c": "Handing a frame from one thread's queue to the next costs more than the stages do.",
    "d": "The two bins are badly balanced, so one of the two threads is idle most of the time.",
}
_EX6_3_WHY = {
    "a": "threads of one process do run on several cores (OpenCV's own worker threads do); "
         "what stops Python threads is the interpreter lock, not the scheduler.",
    "c": "a queue hand-off between threads moves a reference (microseconds); even the process "
         "pipeline's shared-memory hand-off takes well under a millisecond, against bins of "
         "several ms.",
    "d": "both pipelines run the SAME bins, so their balance cannot make threads lose where "
         "processes gain (time_runs prints the bins and the ideal speed-up T / max bin); a "
         "badly balanced packing only lowers the ceiling of both.",
}


def check_6_3(answer) -> Check:
    """Exercise 3: multiple choice (:data:`EX6_3_CHOICES`), answer a letter."""
    right = ("the GIL lets one thread run Python at a time. The Python part of a "
             "frame (the candidate search's loops, RANSAC, the tip stage and the score) cannot "
             "overlap, so one thread per bin gains little whatever the core count; one process "
             "per bin (ProcessPipeline) has its own interpreter and can reach the machine's "
             "ceiling.")
    return check_choice(answer, "b", _EX6_3_WHY, right, name="answer_3")
