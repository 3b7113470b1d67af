"""Notebook 5 (sequences and tracking): figures, widget callbacks and exercise checkers.

What the notebook ``notebooks/05_sequences_tracking.ipynb`` shows, as plain
functions the tests call without a kernel:

* the sample sequence: :func:`sample_sequence`, :func:`fig_sequence_frames`;
* insertion angle from frame differences (thesis 4.2.2, eqs. 14-19):
  :func:`fig13_sequence_angle` (Fig. 13), :func:`render_difference` and
  :func:`make_difference_explorer` (frame step ``k`` and the part of the
  difference), :func:`eq18_19_table` (the printed eqs. 18-19 against the
  corrected mapping, errata E8);
* the constant-velocity Kalman tracker (section 5.1, eq. 34) on the sample
  sequence ``data/sequence``: :func:`track_sample`, :func:`tracking_table`,
  :func:`fig22_tracking` (Fig. 22, dt = 0.2 s), :func:`render_kalman` and
  :func:`make_kalman_explorer` (process and measurement noise);
* the tissue-deformation simulation (section 5.2, eqs. 35-37):
  :func:`run_simulation`, :func:`fig23_snapshots` (Fig. 23),
  :func:`fig24_error` (Fig. 24), :func:`fig25_mesh` (Fig. 25),
  :func:`mesh_animation` (an animated Fig. 23), :func:`render_mesh_frame` and
  :func:`make_mesh_explorer`;
* the Q/R study (section 6.2.1): :func:`small_qr_study` (scaled down),
  :data:`FULL_QR_TABLE` (the full 50-run result), :func:`qr_pivot`,
  :func:`fig_qr_study`;
* the thin plotting helpers of the step-by-step cells of section 3.1 (the
  notebook runs the tracker itself): :func:`show_measurements`,
  :func:`show_track`, :func:`show_innovations`, and :func:`track_error_mm`;
* the exercises' checkers :func:`check_5_1` (write the Kalman predict,
  checked against :meth:`needleloc.kalman.KalmanTip.predict` on several
  inputs), :func:`check_5_2` (measure what Q does with the library's tracker)
  and :func:`check_5_3` (angle from a principal eigenvector).

Coordinates as everywhere in needleloc: ``x`` = column (right), ``y`` = row
(down), ``angle_deg = atan2(dy, dx) mod 180``. Simulation positions are in mm
(``x`` lateral, ``y`` depth, down).
"""

from __future__ import annotations

import math
from functools import lru_cache
from pathlib import Path

import numpy as np

from needleloc.reference import source_figures

from coursework import DATA, Check, Explorer, check_choice, not_answered

__all__ = [
    "Explorer", "DATA", "SEQUENCE_DIR", "sample_sequence", "fig_sequence_frames", "fig13_sequence_angle",
    "render_difference", "make_difference_explorer", "eq18_19_table", "kalman_matrices",
    "track_sample", "tracking_table", "fig22_tracking", "refilter", "render_kalman", "make_kalman_explorer",
    "run_simulation", "simulation_errors", "FIG23_FRAMES", "fig23_snapshots", "fig24_error", "fig25_mesh", "draw_mesh_frame",
    "mesh_animation", "render_mesh_frame", "make_mesh_explorer", "small_qr_study",
    "FULL_QR_TABLE", "full_qr_frame", "qr_pivot", "fig_qr_study",
    "show_measurements", "show_track", "show_innovations", "track_error_mm",
    "EX5_1", "ex5_1_inputs", "check_5_1", "EX5_2_Q", "ex5_2_reference", "check_5_2",
    "EX5_3_COV", "check_5_3",
]

#: The 60-frame insertion sequence with its ground truth (``truth.json``).
SEQUENCE_DIR = DATA / "sequence"


def _figure(w=10.0, h=4.0):
    """A bare Figure with an Agg canvas (no pyplot: nothing is shown twice or left open)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


# ============================================================================ the sample sequence
@lru_cache(maxsize=1)
def _sequence_cached():
    from needleloc.io import read_image
    from needleloc.track import load_sequence

    seq = load_sequence(SEQUENCE_DIR)
    seq["images"] = [read_image(p) for p in seq["paths"]]
    return seq


def sample_sequence() -> dict:
    """The sample sequence ``data/sequence`` (read once, then cached).

    Returns
    -------
    dict
        :func:`needleloc.track.load_sequence` (``paths``, ``fps`` = 30 frames/s,
        ``pixel_mm`` = 0.06 mm/px, ``tips`` (n, 2) px with NaN rows before the
        needle enters, ``needle``, ``visible``, ``angle_deg`` = 35 deg,
        ``frames``) plus ``images``: the 60 frames as uint8 arrays. Treat it
        as read-only (it is shared).
    """
    return _sequence_cached()


def _line_through(ax, point, direction, shape, **kw):
    """Draw the line through ``point`` along ``direction`` clipped to an image of ``shape``."""
    p = np.asarray(point, float)
    d = np.asarray(direction, float)
    d = d / np.hypot(*d)
    h, w = shape
    t = np.linspace(-2 * (h + w), 2 * (h + w), 2)
    xs, ys = p[0] + t * d[0], p[1] + t * d[1]
    ax.plot(xs, ys, **kw)
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)


def _true_axis(seq):
    a = math.radians(seq["angle_deg"])
    tips = seq["tips"][np.all(np.isfinite(seq["tips"]), axis=1)]
    return tips[0], np.array([math.cos(a), math.sin(a)])


def fig_sequence_frames(frames=(0, 15, 24, 39, 47, 59)):
    """Some frames of the sample sequence with their true tip ('+') and phase.

    Returns
    -------
    matplotlib.figure.Figure
        One panel per frame (up to 8), titled with the frame number, time and
        phase (pre-insert, insert, out-of-plane, hold, retract).
    """
    seq = sample_sequence()
    frames = [int(k) for k in frames]
    if not 1 <= len(frames) <= 8 or any(not 0 <= k < len(seq["images"]) for k in frames):
        raise ValueError(f"give 1 to 8 frame numbers in 0..{len(seq['images']) - 1}")
    fig = _figure(2.6 * len(frames), 2.6)
    axs = np.atleast_1d(fig.subplots(1, len(frames)))
    for ax, k in zip(axs, frames):
        ax.imshow(seq["images"][k], cmap="gray", vmin=0, vmax=255)
        tip = seq["tips"][k]
        if np.all(np.isfinite(tip)):
            ax.plot(*tip, "+", color="lime", ms=10, mew=1.5)
        ax.set_title(f"#{k}, {k / seq['fps']:.2f} s\n{seq['frames'][k]['phase']}", fontsize=11)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("The sample sequence data/sequence (PyMUST, 30 fps, 0.06 mm/px); true tip '+'",
                 fontsize=11)
    return fig


# ============================================================================ Fig. 13
def fig13_sequence_angle(k: int = 30, first: int = 0, *, part: str = "positive"):
    """Reproduce Fig. 13: insertion angle from two frames ``k`` apart (eqs. 14-19).

    Parameters
    ----------
    k : int
        Frame step of eq. (14) (the source: 30 frames = 1 s at 30 fps).
    first : int
        Index of the earlier frame (the sample sequence's needle enters at frame 3).
    part : {"positive", "abs", "negative"}
        Part of the signed difference that is binarized
        (:func:`needleloc.sequence.binarize_difference`).

    Returns
    -------
    matplotlib.figure.Figure
        Five panels: (a) frame ``first``, (b) frame ``first + k``, (c) the
        binarized difference with its principal axis, (d) the Gabor response
        at ``theta = angle + 90`` on the difference, (e) the RANSAC line on
        frame (b) with the true axis.
    """
    from needleloc import gabor
    from needleloc.sequence import sequence_angle

    seq = sample_sequence()
    imgs = seq["images"]
    k, first = int(k), int(first)
    if k < 1 or first < 0 or first + k >= len(imgs):
        raise ValueError(f"need 1 <= k and 0 <= first, first + k < {len(imgs)}; got k={k}, "
                         f"first={first}")
    pair = [imgs[first], imgs[first + k]]
    res = sequence_angle(pair, k=1, part=part, pixel_mm=seq["pixel_mm"])
    fig = _figure(15, 3.6)
    axs = fig.subplots(1, 5)
    axs[0].imshow(pair[0], cmap="gray", vmin=0, vmax=255)
    axs[0].set_title(f"(a) frame #{first}")
    axs[1].imshow(pair[1], cmap="gray", vmin=0, vmax=255)
    axs[1].set_title(f"(b) frame #{first + k}")
    axs[2].imshow(res.accumulated, cmap="gray")
    axs[2].set_title("(c) binarized difference")
    p0, d_true = _true_axis(seq)
    if res.found:
        sigma, lambd = gabor.resolve_params(pixel_mm=seq["pixel_mm"])
        g = gabor.gabor_filter(res.difference, res.theta_deg, sigma, lambd)
        axs[3].imshow(np.maximum(g, 0), cmap="gray")
        axs[3].set_title(f"(d) Gabor, theta = {res.theta_deg:.2f} deg")
        ys, xs = np.nonzero(res.accumulated)
        c = np.array([xs.mean(), ys.mean()])
        a = math.radians(res.pca_angle_deg)
        _line_through(axs[2], c, (math.cos(a), math.sin(a)), pair[0].shape, color="tab:orange",
                      lw=1, label=f"PCA {res.pca_angle_deg:.2f} deg")
        axs[2].legend(loc="lower left", fontsize=7)
        axs[4].imshow(pair[1], cmap="gray", vmin=0, vmax=255)
        if res.line is not None:
            e = res.line.endpoints()
            axs[4].plot(e[:, 0], e[:, 1], color="tab:red", lw=2,
                        label=f"RANSAC {res.line.angle_deg:.2f} deg")
        _line_through(axs[4], p0, d_true, pair[0].shape, color="tab:green", lw=0.8, ls="--",
                      label=f"truth {seq['angle_deg']:.0f} deg")
        axs[4].legend(loc="lower left", fontsize=7)
        axs[4].set_title(f"(e) RANSAC: angle {res.angle_deg:.2f} deg")
    else:
        for ax in axs[3:]:
            ax.text(0.5, 0.5, f"no angle:\n{res.reason}", ha="center", va="center",
                    transform=ax.transAxes)
    for ax in axs:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("Reproduces Fig. 13 of the source: insertion angle from a frame difference "
                 f"(eq. 14, k = {k}), PCA (eqs. 15-19) and Gabor + RANSAC refinement")
    return fig


def render_difference(k: int = 30, part: str = "positive"):
    """Widget callback: the difference of frames ``0`` and ``k`` and the PCA angle of the
    accumulated binaries of all pairs ``(k(n-1), kn)`` (eqs. 14-18, no refinement).

    Parameters
    ----------
    k : int
        Frame step (1-59).
    part : {"positive", "abs", "negative"}

    Returns
    -------
    matplotlib.figure.Figure
        Two panels: the signed difference of the first pair (grey levels) and
        the accumulated binary with the principal axis; the title gives the
        PCA angle against the true 35 deg.
    """
    from needleloc.sequence import frame_difference, sequence_angle

    seq = sample_sequence()
    imgs = seq["images"]
    k = int(k)
    if not 1 <= k < len(imgs):
        raise ValueError(f"k must be in 1..{len(imgs) - 1}, got {k}")
    res = sequence_angle(imgs, k=k, part=part, refine=False, pixel_mm=seq["pixel_mm"])
    d = frame_difference(imgs[0][::2, ::2], imgs[k][::2, ::2])
    fig = _figure(10, 3.8)
    a0, a1 = fig.subplots(1, 2)
    lim = max(float(np.abs(d).max()), 1.0)
    im = a0.imshow(d, cmap="RdBu_r", vmin=-lim, vmax=lim)
    fig.colorbar(im, ax=a0, shrink=0.8, label="grey levels")
    a0.set_title(f"eq. (14): I[{k}] - I[0] (half resolution)")
    a1.imshow(res.accumulated, cmap="gray")
    if res.found:
        ys, xs = np.nonzero(res.accumulated)
        a = math.radians(res.angle_deg)
        _line_through(a1, (xs.mean(), ys.mean()), (math.cos(a), math.sin(a)),
                      res.accumulated.shape, color="tab:orange", lw=1)
        err = (res.angle_deg - seq["angle_deg"] + 90) % 180 - 90
        t = (f"PCA angle {res.angle_deg:.2f} deg (truth 35, error {err:+.2f}); "
             f"{len(res.pairs)} pair(s) used")
    else:
        t = f"no angle: {res.reason}"
    a1.set_title(f"accumulated binary ({part} part)", fontsize=11)
    for ax in (a0, a1):
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(t)
    return fig


def make_difference_explorer(k: int = 30, part: str = "positive") -> Explorer:
    """Explorer of :func:`render_difference`: frame step ``k`` and part of the difference."""
    import ipywidgets as w

    return Explorer(render=render_difference, controls={
        "k": w.IntSlider(value=int(k), min=1, max=59, step=1, description="k (frames)",
                         continuous_update=False),
        "part": w.Dropdown(options=["positive", "abs", "negative"], value=part,
                           description="part"),
    })


def eq18_19_table(angles_deg=(15, 30, 45, 60, 120, 135, 150, 165)):
    """Eqs. (18)-(19) as printed against the corrected mapping (errata E8).

    For a needle at ``a = angle_deg`` the principal eigenvector in image
    coordinates is ``(cos a, sin a)``; the printed formula is evaluated on it
    in a y-up frame (``v21 = -sin a``), as the source's text implies.

    Returns
    -------
    pandas.DataFrame
        ``angle_deg``, ``printed_theta_deg`` (:func:`needleloc.sequence.eq18_19_literal`),
        ``gabor_theta_deg`` (``a + 90``, what enhances the needle) and
        ``printed_error_deg`` (the printed minus the right one, mod 180, deg).
    """
    import pandas as pd

    from needleloc.sequence import eq18_19_literal

    rows = []
    for a in angles_deg:
        r = math.radians(a)
        _, th = eq18_19_literal(math.cos(r), -math.sin(r))
        good = a + 90.0
        rows.append(dict(angle_deg=float(a), printed_theta_deg=round(th, 2),
                         gabor_theta_deg=good,
                         printed_error_deg=round((th - good + 90) % 180 - 90, 2)))
    return pd.DataFrame(rows)


# ============================================================================ Kalman (eq. 34)
def kalman_matrices(dt: float = 0.2):
    """``F`` (the source's A) and ``H`` of eq. (34) for a frame interval ``dt`` (s), as DataFrames.

    ``H`` is the 2 x 4 matrix of errata E9 (the source prints a column).
    """
    import pandas as pd

    from needleloc.kalman import KalmanTip

    kf = KalmanTip(dt, np.zeros((4, 4)), 1.0)
    names = ["x", "y", "vx", "vy"]
    return (pd.DataFrame(kf.F, index=names, columns=names),
            pd.DataFrame(kf.H, index=["z_x", "z_y"], columns=names))


@lru_cache(maxsize=8)
def _track_cached(step: int, measure: str):
    from needleloc.track import track, track_errors

    seq = sample_sequence()
    idx = list(range(0, len(seq["images"]), step))
    fps = seq["fps"] / step
    recs = track([seq["images"][i] for i in idx], fps=fps, pixel_mm=seq["pixel_mm"],
                 measure=measure)
    tips = seq["tips"][idx]
    return dict(records=recs, index=np.array(idx), fps=fps, tips=tips,
                visible=seq["visible"][idx], needle=seq["needle"][idx],
                errors=track_errors(recs, tips, seq["pixel_mm"]))


def track_sample(step: int = 1, measure: str = "difference") -> dict:
    """Track the sample sequence (every ``step``-th frame) with :func:`needleloc.track.track`.

    Parameters
    ----------
    step : int
        Use frames ``0, step, 2 step, ...``; the frame interval is
        ``step / 30`` s (``step = 6``: dt = 0.2 s as in Fig. 22).
    measure : {"difference", "locate"}
        The tip measurement: the difference to the first frame
        (:class:`needleloc.sequence.DifferenceLocator`) or the single-frame
        localizer.

    Returns
    -------
    dict
        ``records`` (TrackRecord list), ``index`` (frame numbers), ``fps``,
        ``tips`` (true, px), ``visible``, ``needle`` and ``errors``
        (:func:`needleloc.track.track_errors`, px and mm). Cached.
    """
    step = int(step)
    if step < 1:
        raise ValueError("step must be >= 1")
    if measure not in ("difference", "locate"):
        raise ValueError("measure must be 'difference' or 'locate'")
    return _track_cached(step, measure)


def tracking_table(cases=((1, "difference"), (6, "difference"), (1, "locate"))):
    """RMS tip errors of the tracker on the sample sequence for several (step, measure) cases.

    Returns
    -------
    pandas.DataFrame
        One row per case: ``dt_s``, ``measure``, ``raw_rms_mm`` (the
        measurements, over the frames that have one), ``filtered_rms_mm``
        (the Kalman output over all needle frames, the out-of-plane ones
        included), frame counts.
    """
    import pandas as pd

    rows = []
    for step, measure in cases:
        t = track_sample(step, measure)
        e = t["errors"]
        rows.append(dict(dt_s=round(1.0 / t["fps"], 4), measure=measure,
                         frames=len(t["records"]), measured_frames=e["n_raw"],
                         needle_frames=e["n_needle"],
                         raw_rms_mm=e["raw_rms_mm"], filtered_rms_mm=e["filtered_rms_mm"]))
    return pd.DataFrame(rows)


def _along_mm(points_px, seq):
    """Distance along the true shaft line from the first true tip (mm) of px points."""
    p0, d = _true_axis(seq)
    p = np.asarray(points_px, float)
    return ((p - p0) @ d) * seq["pixel_mm"]


def fig22_tracking(step: int = 6, measure: str = "difference"):
    """Reproduce Fig. 22: the tracked tip on the sample sequence, dt = ``step`` / 30 s.

    Returns
    -------
    matplotlib.figure.Figure
        Left: the last frame with the true tips ('+'), the measured tips
        ('*') and the Kalman estimates ('o') of every tracked frame. Right: the
        tip error (mm) against time, measured and filtered, the out-of-plane
        frames shaded.
    """
    seq = sample_sequence()
    t = track_sample(step, measure)
    recs, tips, idx = t["records"], t["tips"], t["index"]
    fig = _figure(12, 4.4)
    a0, a1 = fig.subplots(1, 2, width_ratios=[1.3, 1])
    a0.imshow(seq["images"][idx[-1]], cmap="gray", vmin=0, vmax=255)
    m = np.array([r.measured if (r.measured is not None and r.found) else [np.nan] * 2 for r in recs],
                 float)                                  # the accepted measurements
    f = np.array([r.tip if r.tip is not None else [np.nan] * 2 for r in recs], float)
    a0.plot(tips[:, 0], tips[:, 1], "+", color="lime", ms=9, label="true tip")
    a0.plot(m[:, 0], m[:, 1], "*", color="yellow", ms=6, ls="none", label="measured")
    a0.plot(f[:, 0], f[:, 1], "o", mfc="none", color="tab:red", ms=7, label="Kalman")
    a0.legend(loc="lower left", fontsize=8)
    a0.set_title(f"frames {idx[0]}..{idx[-1]} every {step} (dt = {1 / t['fps']:.3g} s), "
                 f"shown on frame {idx[-1]}", fontsize=11)
    a0.set_xlim(0, 400)
    a0.set_ylim(330, 0)
    ts = idx / seq["fps"]
    em = np.hypot(*(m - tips).T) * seq["pixel_mm"]
    ef = np.hypot(*(f - tips).T) * seq["pixel_mm"]
    a1.plot(ts, em, "*", color="tab:olive",
            label=f"measured (RMS {t['errors']['raw_rms_mm']:.2f} mm)")
    a1.plot(ts, ef, "o-", mfc="none", color="tab:red",
            label=f"Kalman (RMS {t['errors']['filtered_rms_mm']:.2f} mm)")
    for i, (tt, v, n) in enumerate(zip(ts, t["visible"], t["needle"])):
        if n and not v:
            a1.axvspan(tt - 0.5 / t["fps"], tt + 0.5 / t["fps"], color="0.85", lw=0)
    a1.set_xlabel("time (s)")
    a1.set_ylabel("tip error (mm)")
    a1.set_title("grey: needle out of the image plane (no measurement)", fontsize=11)
    a1.legend(fontsize=8)
    fig.suptitle(f"Reproduces Fig. 22 of the source: needle tip tracking with dt = "
                 f"{1 / t['fps']:.3g} s (estimated tip 'o')")
    return fig


def refilter(measured_px, fps: float, *, accel_std_mm_s2: float = 100.0,
             measurement_noise_mm: float = 0.3, pixel_mm: float = 0.06,
             gate: bool = True) -> np.ndarray:
    """Re-run the tracker's Kalman filter on stored measurements.

    Parameters
    ----------
    measured_px : sequence of (2,) arrays or None
        Measured tip per frame (px), None for a missed frame.
    fps : float
        Frame rate (frames/s).
    accel_std_mm_s2 : float
        Process noise: white-noise acceleration std (mm/s^2), the Q of
        :func:`needleloc.track.make_kalman` (isotropic here: the plain
        constant-velocity model of eq. 34, as in Fig. 22).
    measurement_noise_mm : float
        Measurement noise std (mm), R = sigma^2 I.
    pixel_mm : float
    gate : bool
        Keep the tracker's innovation gate (99 % chi-square, bounded in mm).

    Returns
    -------
    ndarray (n, 2)
        Filtered tip (px) after each frame; NaN before the first measurement.
    """
    from dataclasses import replace

    from needleloc.track import DEFAULT_TRACKER, make_kalman

    s = replace(DEFAULT_TRACKER, accel_std_mm_s2=float(accel_std_mm_s2),
                measurement_noise_mm=float(measurement_noise_mm),
                measurement_across_mm=float(measurement_noise_mm))
    kf = make_kalman(fps, s)
    if not gate:
        kf.gate_chi2 = kf.gate_min = kf.gate_max = None
    out = np.full((len(measured_px), 2), np.nan)
    for i, z in enumerate(measured_px):
        kf.predict()
        kf.update(None if z is None else np.asarray(z, float) * pixel_mm)
        if kf.initialized:
            out[i] = kf.position / pixel_mm
    return out


def render_kalman(accel_std_mm_s2: float = 100.0, measurement_noise_mm: float = 0.3):
    """Widget callback: the tracker's Kalman filter on the sample sequence's measurements.

    The measurements (difference to the first frame, all 60 frames, 30 fps)
    are computed once; the filter is re-run with the given process noise
    ``Q`` (acceleration std, mm/s^2) and measurement noise ``R`` (std, mm).

    Returns
    -------
    matplotlib.figure.Figure
        Top: the tip position along the shaft (mm) against time, true,
        measured and filtered (insert, hold, retract). Bottom: the filtered
        error (mm). The title gives the RMS.
    """
    a, r = float(accel_std_mm_s2), float(measurement_noise_mm)
    if not (a > 0 and r > 0):
        raise ValueError("accel_std_mm_s2 and measurement_noise_mm must be > 0")
    seq = sample_sequence()
    t = track_sample(1, "difference")
    meas = [rec.measured if rec.found else None for rec in t["records"]]   # the accepted ones
    f = refilter(meas, t["fps"], accel_std_mm_s2=a, measurement_noise_mm=r,
                 pixel_mm=seq["pixel_mm"])
    tips = t["tips"]
    has = np.all(np.isfinite(tips), axis=1) & np.all(np.isfinite(f), axis=1)
    err = np.hypot(*(f - tips).T) * seq["pixel_mm"]
    rms = float(np.sqrt(np.mean(err[has] ** 2)))
    m = np.array([z if z is not None else [np.nan] * 2 for z in meas], float)
    ts = t["index"] / t["fps"]
    fig = _figure(9, 5)
    a0, a1 = fig.subplots(2, 1, sharex=True, height_ratios=[2, 1])
    a0.plot(ts, _along_mm(tips, seq), "-", color="tab:green", lw=2, label="true")
    a0.plot(ts, _along_mm(m, seq), "*", color="tab:olive", ms=5, label="measured")
    a0.plot(ts, _along_mm(f, seq), "o-", mfc="none", ms=4, color="tab:red", label="Kalman")
    a0.set_ylabel("tip along the shaft (mm)")
    a0.legend(fontsize=8, loc="upper left")
    a1.plot(ts, err, "o-", ms=3, color="tab:red")
    a1.set_ylabel("error (mm)")
    a1.set_xlabel("time (s)")
    a0.set_title(f"Q: sigma_a = {a:.3g} mm/s^2, R: sigma = {r:.3g} mm (q/r = {a / r:.3g} s^-2): "
                 f"filtered RMS {rms:.3f} mm", fontsize=11)
    return fig


def make_kalman_explorer(accel_std_mm_s2: float = 100.0,
                         measurement_noise_mm: float = 0.3) -> Explorer:
    """Explorer of :func:`render_kalman`: log sliders for Q (mm/s^2) and R (mm)."""
    import ipywidgets as w

    return Explorer(render=render_kalman, controls={
        "accel_std_mm_s2": w.FloatLogSlider(value=float(accel_std_mm_s2), base=10, min=0, max=4,
                                            step=0.25, description="sigma_a (Q)",
                                            continuous_update=False),
        "measurement_noise_mm": w.FloatLogSlider(value=float(measurement_noise_mm), base=10,
                                                 min=-1.5, max=0.75, step=0.25,
                                                 description="sigma (R)",
                                                 continuous_update=False),
    })


# ============================================================================ tissue simulation
@lru_cache(maxsize=6)
def _sim_cached(params, rng, q, r):
    from needleloc.tissue_sim import simulate

    return simulate(params, rng=rng, kalman_q=q, kalman_r=r)


def run_simulation(mesh_nodes=(11, 24), *, rng: int = 0, kalman_q: float | None = None,
                   kalman_r: float | None = None, **params):
    """One run of :func:`needleloc.tissue_sim.simulate` (cached by its arguments).

    Parameters
    ----------
    mesh_nodes : (int, int)
        ``(n_across, n_along)``: (11, 24) as Fig. 23, (7, 7) as Fig. 25.
    rng : int
        Seed of the measurement noise.
    kalman_q, kalman_r : float or None
        Kalman process noise (acceleration std, mm/s^2) and measurement
        noise (std, mm); None: the package defaults (15 mm/s^2, 0.25 mm).
    **params
        Other :class:`needleloc.tissue_sim.SimParams` fields.

    Returns
    -------
    needleloc.tissue_sim.SimResult
    """
    from needleloc.tissue_sim import DEFAULT_KALMAN_Q, DEFAULT_KALMAN_R, SimParams

    p = SimParams(mesh_nodes=tuple(int(v) for v in mesh_nodes), **params)
    q = DEFAULT_KALMAN_Q if kalman_q is None else float(kalman_q)
    r = DEFAULT_KALMAN_R if kalman_r is None else float(kalman_r)
    return _sim_cached(p, int(rng), q, r)


def simulation_errors(res):
    """Raw against Kalman RMS tip error of one simulation run, on the same frames.

    ``res.raw_rms_error_mm`` is taken over the frames that have a measurement,
    ``res.rms_error_mm`` over every frame with an estimate: the misaligned
    frames included, where no measurement arrives and the filter only predicts
    (its constant-velocity model carries the last velocity estimate forward
    while the needle speeds up or slows down). Those two numbers are over
    different frames; this table sets them side by side on the same ones.

    Returns
    -------
    pandas.DataFrame
        Index ``estimate``; columns ``frames`` (which), ``n`` and ``rms_mm``.
        Rows: the raw measurement and the Kalman output on the frames with a
        measurement, the Kalman prediction on the misaligned frames, the
        Kalman output on every frame with an estimate.
    """
    import pandas as pd

    meas = np.isfinite(res.raw_error_mm)
    est = np.isfinite(res.error_mm)

    def rms(e):
        return float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan")

    rows = [("raw measurement", "frames with a measurement", meas, res.raw_error_mm),
            ("Kalman", "the same frames", meas & est, res.error_mm),
            ("Kalman, prediction only", "misaligned frames (no measurement)", est & ~meas, res.error_mm),
            ("Kalman, all", "every frame with an estimate", est, res.error_mm)]
    return pd.DataFrame([dict(estimate=name, frames=which, n=int(sel.sum()), rms_mm=rms(err[sel]))
                         for name, which, sel, err in rows]).set_index("estimate")


def draw_mesh_frame(ax, res, frame: int, *, magnify: float = 1.0, markers: bool = True,
                    nodes: bool = False, roi: bool = True):
    """Draw the deformed mesh, ROI, suspicious region, target, needle and tips of one frame.

    Parameters
    ----------
    ax : matplotlib Axes
    res : SimResult (with ``record_mesh``)
    frame : int
    magnify : float
        Displacements drawn ``magnify`` times larger (1 = true scale); the
        needle, tips and target are drawn where they are.
    markers : bool
        Measured tip '*' and Kalman output 'o'.
    nodes : bool
        Nodes as circles (Fig. 25).
    roi : bool
        The needle ROI as a dashed rectangle.
    """
    from matplotlib.patches import Circle

    k = int(frame)
    if not 0 <= k < res.n_frames:
        raise ValueError(f"frame must be in 0..{res.n_frames - 1}, got {frame}")
    p = res.params
    ref = res.mesh.nodes_mm
    xy = ref + float(magnify) * (res.nodes_at(k) - ref)
    ax.triplot(xy[:, 0], xy[:, 1], res.triangles, color="0.6", lw=0.5)
    if nodes:
        ax.plot(xy[:, 0], xy[:, 1], "o", mfc="none", color="tab:blue", ms=5)
    if roi:
        c = res.roi_corners_mm()
        c = np.vstack([c, c[:1]])
        ax.plot(c[:, 0], c[:, 1], "--", color="k", lw=0.8)
    tgt = res.target_mm[k]
    ax.add_patch(Circle(tgt, p.suspicious_radius_mm, fill=False, color="tab:purple", lw=1))
    ax.plot(*tgt, "+", color="tab:purple", ms=10, mew=1.5)
    axis = res.needle_axis_mm(k)
    if not res.misaligned[k]:
        ax.plot(axis[:, 0], axis[:, 1], "-", color="k", lw=1.5)
    ax.plot(*res.tip_true_mm[k], "+", color="k", ms=10, mew=1.5)
    if markers:
        m = res.measured_mm[k]
        if np.all(np.isfinite(m)):
            ax.plot(*m, "*", color="tab:orange", ms=8)
        f = res.filtered_mm[k]
        if np.all(np.isfinite(f)):
            ax.plot(*f, "o", mfc="none", color="tab:red", ms=8)
    label = f"t = {res.time_s[k]:.2f} s (#{k}), {res.phase[k]}"
    if res.misaligned[k]:
        label += "\nMISALIGNED"
    ax.set_title(label, fontsize=11)
    ax.set_aspect("equal")
    lo = ref.min(axis=0) - 3
    hi = ref.max(axis=0) + 3
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(hi[1], lo[1])          # depth downward
    ax.tick_params(labelsize=7)


#: Frames of the default 11 x 24 run shown in Fig. 23: before contact, entering, misaligned,
#: at the target, retracting, misaligned again.
FIG23_FRAMES = (10, 25, 36, 100, 135, 158)


def fig23_snapshots(res=None, frames=FIG23_FRAMES, *, magnify: float = 1.0):
    """Reproduce Fig. 23: snapshots of the tracking simulation (11 x 24 nodes).

    Parameters
    ----------
    res : SimResult or None
        Default :func:`run_simulation` ``()``.
    frames : sequence of int
        Frames to show (up to 8).
    magnify : float
        Displacement magnification of the mesh drawing.

    Returns
    -------
    matplotlib.figure.Figure
    """
    res = run_simulation() if res is None else res
    frames = list(frames)
    if not 1 <= len(frames) <= 8:
        raise ValueError("give 1 to 8 frames")
    ncol = min(len(frames), 3 if len(frames) > 4 else 4)
    nrow = math.ceil(len(frames) / ncol)
    fig = _figure(4.2 * ncol, 3.6 * nrow)
    axs = np.atleast_1d(fig.subplots(nrow, ncol)).ravel()
    for ax, k in zip(axs, frames):
        draw_mesh_frame(ax, res, k, magnify=magnify)
    for ax in axs[len(frames):]:
        ax.set_visible(False)
    mag = "" if magnify == 1 else f", displacements x{magnify:g}"
    fig.suptitle("Reproduces Fig. 23 of the source: tracking simulation with tissue deformation "
                 f"({res.mesh.shape[0]} x {res.mesh.shape[1]} nodes{mag}); ROI dashed, target '+', "
                 "true tip '+', measured '*', Kalman 'o'", fontsize=11)
    return fig


def fig24_error(res=None, frames=FIG23_FRAMES):
    """Reproduce Fig. 24: the Kalman tip error against time, the snapshot frames marked '+'.

    Returns
    -------
    matplotlib.figure.Figure
        Filtered and raw errors (mm) against time; misalignment intervals
        shaded; the frames of Fig. 23 marked with their numbers.
    """
    res = run_simulation() if res is None else res
    fig = _figure(10, 3.6)
    ax = fig.subplots()
    t = res.time_s
    ax.plot(t, res.raw_error_mm, ".", color="tab:orange", ms=3,
            label=f"measured (RMS {res.raw_rms_error_mm:.3f} mm)")
    ax.plot(t, res.error_mm, "-", color="tab:red", lw=1,
            label=f"Kalman (RMS {res.rms_error_mm:.3f} mm)")
    for t0, t1 in res.params.misalignment_s:
        ax.axvspan(t0, t1, color="0.85", lw=0)
    for k in frames:
        ax.plot(t[k], res.error_mm[k], "+", color="k", ms=10, mew=1.5)
        ax.annotate(f"#{k}", (t[k], res.error_mm[k]), textcoords="offset points", xytext=(3, 6),
                    fontsize=8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("tip error (mm)")
    ax.legend(fontsize=8)
    fig.suptitle("Reproduces Fig. 24 of the source: needle tip estimation error vs time "
                 "(grey: misaligned, no measurement)", fontsize=11)
    return fig


def fig25_mesh(res=None, frames=(20, 40, 60, 100), *, magnify: float = 1.0):
    """Reproduce Fig. 25: tissue deformation of a 7 x 7 mesh while the needle is inserted.

    Returns
    -------
    matplotlib.figure.Figure
        One panel per frame: nodes as circles, the needle axis, its tip '+'.
    """
    res = run_simulation((7, 7)) if res is None else res
    frames = list(frames)
    fig = _figure(3.6 * len(frames), 3.6)
    axs = np.atleast_1d(fig.subplots(1, len(frames)))
    for ax, k in zip(axs, frames):
        draw_mesh_frame(ax, res, k, magnify=magnify, markers=False, nodes=True, roi=False)
    mag = "" if magnify == 1 else f", displacements x{magnify:g}"
    fig.suptitle(f"Reproduces Fig. 25 of the source: deformation of a {res.mesh.shape[0]} x "
                 f"{res.mesh.shape[1]} node mesh during the insertion{mag}", fontsize=11)
    return fig


def mesh_animation(res=None, frames=None, *, magnify: float = 1.0, interval_ms: int = 200):
    """An animated Fig. 23 (``matplotlib.animation.FuncAnimation``).

    Parameters
    ----------
    res : SimResult or None
        Default :func:`run_simulation` ``()``.
    frames : sequence of int or None
        Frames to animate; default every 16th (14 frames, about 0.6 MB of
        ``to_jshtml``).
    magnify : float
    interval_ms : int
        Delay between frames when played.

    Returns
    -------
    matplotlib.animation.FuncAnimation
        Show it with ``IPython.display.HTML(anim.to_jshtml())``. Its figure
        is a bare :class:`matplotlib.figure.Figure` (not shown twice).
    """
    from matplotlib.animation import FuncAnimation

    res = run_simulation() if res is None else res
    frames = list(range(0, res.n_frames, 16)) if frames is None else [int(k) for k in frames]
    if not frames:
        raise ValueError("no frames to animate")
    fig = _figure(5, 3.8)
    fig.set_dpi(72)
    ax = fig.subplots()

    def draw(k):
        ax.clear()
        draw_mesh_frame(ax, res, k, magnify=magnify)
        return []

    anim = FuncAnimation(fig, draw, frames=frames, interval=int(interval_ms), blit=False,
                         init_func=lambda: draw(frames[0]))
    return anim


def render_mesh_frame(frame: int = 100, magnify: float = 1.0):
    """Widget callback: one frame of the default simulation (a frame slider instead of a movie)."""
    res = run_simulation()
    fig = _figure(6.5, 4.6)
    ax = fig.subplots()
    draw_mesh_frame(ax, res, frame, magnify=magnify)
    ax.set_title(ax.get_title() + f"   error {res.error_mm[int(frame)]:.3f} mm", fontsize=11)
    return fig


def make_mesh_explorer(frame: int = 100, magnify: float = 1.0) -> Explorer:
    """Explorer of :func:`render_mesh_frame`: frame slider and displacement magnification."""
    import ipywidgets as w

    n = run_simulation().n_frames
    return Explorer(render=render_mesh_frame, controls={
        "frame": w.IntSlider(value=int(frame), min=0, max=n - 1, step=1, description="frame",
                             continuous_update=False),
        "magnify": w.FloatSlider(value=float(magnify), min=1.0, max=5.0, step=0.5,
                                 description="magnify", continuous_update=False),
    })


# ============================================================================ Q/R study
#: The full Q/R study (module docstring of :mod:`needleloc.tissue_sim`): 50 runs x 222 frames
#: = 11 100 frames, dt 50 ms, noise 0.25 mm per coordinate, seed 2024. RMS Kalman tip error
#: (mm) by (q = acceleration std mm/s^2, r = measurement std mm).
FULL_QR_TABLE = {
    3.0: {0.10: 0.298, 0.25: 0.629, 0.50: 1.210, 1.00: 2.188},
    10.0: {0.10: 0.242, 0.25: 0.260, 0.50: 0.397, 1.00: 0.748},
    30.0: {0.10: 0.280, 0.25: 0.247, 0.50: 0.239, 1.00: 0.298},
    100.0: {0.10: 0.322, 0.25: 0.291, 0.50: 0.265, 1.00: 0.242},
}


def full_qr_frame():
    """:data:`FULL_QR_TABLE` as a DataFrame (rows q in mm/s^2, columns r in mm, RMS mm)."""
    import pandas as pd

    df = pd.DataFrame(FULL_QR_TABLE).T
    df.index.name, df.columns.name = "q (mm/s^2)", "r (mm)"
    return df


def small_qr_study(runs: int = 4, q_values=(3.0, 10.0, 30.0, 100.0),
                   r_values=(0.1, 0.25, 0.5, 1.0), *, rng: int = 2024):
    """A scaled-down :func:`needleloc.tissue_sim.qr_study` (default 4 runs instead of 50).

    Same grid, noise (0.25 mm) and seed as :data:`FULL_QR_TABLE`; about 0.5 s
    per run on a 2-core machine. The full study is
    ``qr_study(q_values, r_values, runs=50, rng=2024)`` (about a minute).

    Returns
    -------
    pandas.DataFrame
        One row per (q, r), as :func:`needleloc.tissue_sim.qr_study`.
    """
    from needleloc.tissue_sim import qr_study

    runs = int(runs)
    if runs < 1:
        raise ValueError("runs must be >= 1")
    return qr_study(list(q_values), list(r_values), runs=runs, rng=rng, progress=False)


def qr_pivot(df):
    """RMS (mm) of a Q/R study as a table: rows q (mm/s^2), columns r (mm)."""
    t = df.pivot(index="q", columns="r", values="rms_mm")
    t.index.name, t.columns.name = "q (mm/s^2)", "r (mm)"
    return t


def fig_qr_study(df):
    """The Q/R study: RMS error map and RMS against q / r (the curves collapse: only q / r matters).

    Returns
    -------
    matplotlib.figure.Figure
        Left: RMS (mm) for every (q, r). Right: RMS against q / r (log axis),
        one colour per r, with the raw measurement RMS and the source's best
        and worst (:func:`needleloc.reference.source_figures`).
    """
    t = qr_pivot(df)
    fig = _figure(11, 4)
    a0, a1 = fig.subplots(1, 2)
    im = a0.imshow(t.values, cmap="viridis_r", origin="lower")
    a0.set_xticks(range(t.shape[1]), [f"{v:g}" for v in t.columns])
    a0.set_yticks(range(t.shape[0]), [f"{v:g}" for v in t.index])
    a0.set_xlabel("r: measurement std (mm)")
    a0.set_ylabel("q: acceleration std (mm/s^2)")
    mid = 0.5 * (np.nanmin(t.values) + np.nanmax(t.values))
    for i in range(t.shape[0]):
        for j in range(t.shape[1]):
            a0.text(j, i, f"{t.values[i, j]:.3f}", ha="center", va="center", fontsize=8,
                    color="w" if t.values[i, j] > mid else "k")
    fig.colorbar(im, ax=a0, label="RMS tip error (mm)")
    runs = int(df["runs"].iloc[0]) if "runs" in df else None
    a0.set_title(f"Kalman RMS, {runs} runs" if runs else "Kalman RMS", fontsize=11)
    for r, g in df.groupby("r"):
        g = g.sort_values("q")
        a1.plot(g["q"] / r, g["rms_mm"], "o-", label=f"r = {r:g} mm")
    a1.axhline(float(df["raw_rms_mm"].iloc[0]), color="0.5", ls=":", label="raw measurements")
    best, worst = source_figures()["tracking_rms_mm_best"], source_figures()["tracking_rms_mm_worst"]
    a1.axhline(best, color="tab:green", ls="--", lw=0.8, label=f"source best {best:.2f} mm")
    a1.axhline(worst, color="tab:red", ls="--", lw=0.8, label=f"source worst {worst:.2f} mm")
    a1.set_xscale("log")
    a1.set_xlabel("q / r (s^-2)")
    a1.set_ylabel("RMS tip error (mm)")
    a1.set_title("one curve: the filter depends on q / r only", fontsize=11)
    a1.legend(fontsize=7)
    fig.suptitle("Q/R study of the tracking simulation (thesis 6.2.1), noise "
                 f"{float(df['noise_sigma_mm'].iloc[0]):g} mm per coordinate", fontsize=11)
    return fig


# ============================================================================ the walkthrough's thin helpers
# The step-by-step cells of section 3 run the tracker themselves (needleloc.locate.locate with the
# previous axis as prior, the Kalman predict / update written out, the gate's decision); the
# functions below only draw or score what a cell computed.
_DECISION_STYLE = {"initialised": ("tab:green", "s"), "accepted": ("tab:blue", "o"),
                   "rejected": ("tab:red", "x"), "coasting": ("tab:orange", "^"),
                   "no estimate": ("0.6", ".")}


def show_measurements(image, tips_px, found, *, title: str = ""):
    """The last frame with every measured tip (px) over it: accepted (blue), not a measurement (grey)."""
    fig = _figure(6.4, 4.8)
    ax = fig.add_subplot()
    ax.imshow(np.asarray(image), cmap="gray", vmin=0, vmax=255)
    for tip, ok in zip(tips_px, found):
        if tip is not None:
            ax.plot(tip[0], tip[1], "o" if ok else ".", ms=4 if ok else 5,
                    color="tab:blue" if ok else "0.7", mfc="none" if ok else None)
    ax.set_title(title or "measured tips (blue: a measurement; grey: below the score)", fontsize=11)
    ax.set_axis_off()
    return fig


def show_track(t_s, measured_mm, estimate_mm, truth_mm, decisions, *, title: str = ""):
    """x and y of the tip (mm) against time: truth, measurements, the filter's estimate, decisions."""
    fig = _figure(11.0, 4.0)
    axs = fig.subplots(1, 2)
    t = np.asarray(t_s, dtype=float)
    for k, ax in enumerate(axs):
        ax.plot(t, [p[k] if p is not None else np.nan for p in truth_mm], "-", color="m", lw=1.2,
                label="truth")
        for dec, (col, mk) in _DECISION_STYLE.items():
            idx = [i for i, d in enumerate(decisions) if d == dec and measured_mm[i] is not None]
            if idx:
                ax.plot(t[idx], [measured_mm[i][k] for i in idx], mk, color=col, ms=4, label=dec)
        ax.plot(t, [p[k] if p is not None else np.nan for p in estimate_mm], "-", color="k", lw=1,
                label="Kalman estimate")
        ax.set_xlabel("t (s)")
        ax.set_ylabel(("x", "y")[k] + " (mm)")
        ax.grid(alpha=0.3)
    axs[0].legend(fontsize=7, loc="best")
    fig.suptitle(title, fontsize=11)
    return fig


def show_innovations(t_s, innovation_mm, gate_mm, decisions, *, title: str = ""):
    """|y| (mm) of every measurement against the gate radius of its frame (mm), log scale."""
    fig = _figure(9.0, 3.2)
    ax = fig.add_subplot()
    t = np.asarray(t_s, dtype=float)
    ax.plot(t, [g if g is not None else np.nan for g in gate_mm], "-", color="0.4", lw=1, label="gate radius")
    for dec, (col, mk) in _DECISION_STYLE.items():
        idx = [i for i, d in enumerate(decisions) if d == dec and innovation_mm[i] is not None]
        if idx:
            ax.plot(t[idx], [max(innovation_mm[i], 1e-3) for i in idx], mk, color=col, ms=5, label=dec)
    ax.set_yscale("log")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|innovation| (mm)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="best")
    ax.set_title(title or "innovation of each measurement and the gate", fontsize=11)
    return fig


def track_error_mm(estimate_mm, truth_mm) -> dict:
    """RMS distance (mm) of the estimates from the truth over the frames that have both.

    ``estimate_mm`` and ``truth_mm``: one ``[x, y]`` (mm) or None per frame.
    Returns ``rms_mm``, ``max_mm`` and ``n`` (frames counted).
    """
    d = [float(np.hypot(*(np.asarray(e) - np.asarray(t)))) for e, t in zip(estimate_mm, truth_mm)
         if e is not None and t is not None]
    if not d:
        return dict(rms_mm=None, max_mm=None, n=0)
    return dict(rms_mm=float(np.sqrt(np.mean(np.square(d)))), max_mm=max(d), n=len(d))


# ============================================================================ exercises
#: Exercise 1: one predict step of the constant-velocity filter (px, px/s, s).
EX5_1 = dict(dt=0.1, x=[100.0, 50.0, 20.0, -10.0],
             P=np.diag([4.0, 4.0, 100.0, 100.0]).tolist(),
             Q=np.diag([1.0, 1.0, 2.0, 2.0]).tolist())


def _ex5_1_reference():
    """Hand formulas for ``x' = F x`` and ``P' = F P F' + Q`` with a diagonal P and Q."""
    dt = EX5_1["dt"]
    x, y, vx, vy = EX5_1["x"]
    p = [EX5_1["P"][i][i] for i in range(4)]
    q = [EX5_1["Q"][i][i] for i in range(4)]
    xp = np.array([x + dt * vx, y + dt * vy, vx, vy])
    P = np.zeros((4, 4))
    for i in (0, 1):          # position i, velocity i + 2
        P[i, i] = p[i] + dt * dt * p[i + 2] + q[i]
        P[i, i + 2] = P[i + 2, i] = dt * p[i + 2]
        P[i + 2, i + 2] = p[i + 2] + q[i + 2]
    return xp, P


def _as_array(v, shape):
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        return None
    return a if a.shape == shape and np.all(np.isfinite(a)) else None


def _check_pair(answer) -> Check:
    """A predicted pair ``(x_pred, P_pred)`` for :data:`EX5_1` (the hand formulas, not the package)."""
    if not_answered(answer):
        return Check(False, "no answer yet: set answer_1 = (x_pred, P_pred), a 4-vector and a "
                     "4 x 4 matrix.")
    if isinstance(answer, dict):
        answer = (answer.get("x"), answer.get("P"))
    if not isinstance(answer, (tuple, list)) or len(answer) != 2:
        return Check(False, "answer_1 must be a pair (x_pred, P_pred).")
    x = _as_array(answer[0], (4,))
    P = _as_array(answer[1], (4, 4))
    if x is None:
        return Check(False, "x_pred must be 4 finite numbers [x, y, vx, vy].")
    if P is None:
        return Check(False, "P_pred must be a finite 4 x 4 matrix.")
    xr, Pr = _ex5_1_reference()
    x0 = np.asarray(EX5_1["x"])
    P0, Q = np.asarray(EX5_1["P"]), np.asarray(EX5_1["Q"])
    dt = EX5_1["dt"]
    msgs = []
    if not np.allclose(x, xr, atol=1e-6):
        if np.allclose(x, x0):
            msgs.append("x_pred equals x: the prediction moves the position by dt times the "
                        "velocity (x' = F x).")
        elif np.allclose(x[:2], x0[:2] + x0[2:]):
            msgs.append("the position moved by the whole velocity: multiply it by dt = "
                        f"{dt} s.")
        elif np.allclose(x[:2], x0[:2] - dt * x0[2:]):
            msgs.append("the position moved backwards: x' = x + dt vx.")
        else:
            msgs.append(f"x_pred should be F x = {xr.tolist()}.")
    if not np.allclose(P, Pr, atol=1e-6):
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        if np.allclose(P, F @ P0 @ F.T):
            msgs.append("P_pred lacks Q: P' = F P F' + Q (the process noise grows the "
                        "uncertainty at every step).")
        elif np.allclose(P, P0 + Q):
            msgs.append("P_pred = P + Q ignores F: the velocity uncertainty spreads into the "
                        "position (P'[0,0] = P[0,0] + dt^2 P[2,2] + Q[0,0], and P' gets the "
                        "off-diagonal dt P[2,2]).")
        elif np.allclose(np.diag(P), np.diag(Pr)) and np.allclose(P, np.diag(np.diag(P))):
            msgs.append("the diagonal is right but F P F' is not diagonal: P'[0,2] = P'[2,0] = "
                        f"dt P[2,2] = {Pr[0, 2]:g}.")
        elif np.allclose(P, F.T @ P0 @ F + Q) or np.allclose(P, F @ P0 @ F + Q):
            msgs.append("transpose in the wrong place: P' = F P F^T + Q.")
        elif np.isclose(P[0, 0], P0[0, 0] + dt * P0[2, 2] + Q[0, 0]):
            msgs.append("P'[0,0] uses dt instead of dt^2 times P[2,2].")
        else:
            msgs.append(f"P_pred[0,0] should be P[0,0] + dt^2 P[2,2] + Q[0,0] = {Pr[0, 0]:g}.")
    if msgs:
        return Check(False, " ".join(msgs))
    return Check(True, f"x_pred = {xr.tolist()}, P_pred[0,0] = {Pr[0, 0]:g} px^2, "
                 f"P_pred[0,2] = {Pr[0, 2]:g}: the position uncertainty grew from "
                 f"{P0[0, 0]:g} to {Pr[0, 0]:g} px^2.")


#: Exercise 2: multiple choice, why a larger q / r follows faster but noisier.

def ex5_1_inputs():
    """The inputs ``(x, P, F, Q)`` a predict function is checked on: :data:`EX5_1`, then four more.

    The extra ones have other frame intervals (1/30 s, 0.2 s, 0.05 s), a full
    (not diagonal) P and the white-noise-acceleration Q of
    :func:`needleloc.kalman.white_noise_accel_q` (mm and mm/s, as the tracker's).
    """
    from needleloc.kalman import white_noise_accel_q

    def F_of(dt):
        F = np.eye(4)
        F[0, 2] = F[1, 3] = dt
        return F

    out = [(np.array(EX5_1["x"]), np.array(EX5_1["P"]), F_of(EX5_1["dt"]), np.array(EX5_1["Q"]))]
    rng = np.random.default_rng(5)
    for dt, accel in ((1 / 30, 100.0), (0.2, 15.0), (0.05, 300.0), (1 / 30, 20.0)):
        A = rng.normal(size=(4, 4))
        P = A @ A.T + np.diag([0.1, 0.1, 25.0, 25.0])          # symmetric positive definite
        x = np.concatenate([rng.uniform(5, 30, 2), rng.normal(0, 15, 2)])
        out.append((x, P, F_of(dt), white_noise_accel_q(dt, accel)))
    return out


def _library_predict(x, P, F, Q):
    from needleloc.kalman import KalmanTip

    kf = KalmanTip(float(F[0, 2]), Q, 1.0, x0=x, P0=P)
    kf.predict()
    return kf.x.copy(), kf.P.copy()


def check_5_1(answer) -> Check:
    """Exercise 1: write the Kalman predict step.

    ``answer``: a function ``my_predict(x, P, F, Q) -> (x_pred, P_pred)``,
    checked against :meth:`needleloc.kalman.KalmanTip.predict` on the inputs of
    :func:`ex5_1_inputs` (:data:`EX5_1` first, whose usual slips are named);
    or, as before, the pair ``(x_pred, P_pred)`` for :data:`EX5_1` alone.
    """
    if not_answered(answer):
        return Check(False, "no answer yet: set answer_1 = my_predict, your function "
                     "my_predict(x, P, F, Q) -> (x_pred, P_pred).")
    if not callable(answer):
        return _check_pair(answer)
    inputs = ex5_1_inputs()
    for k, (x, P, F, Q) in enumerate(inputs):
        try:
            got = answer(x.copy(), P.copy(), F.copy(), Q.copy())
        except Exception as e:          # the student's code: report, do not raise
            return Check(False, f"my_predict raised {type(e).__name__}: {e} (on input {k}, "
                         f"dt = {F[0, 2]:.4g} s).")
        if not isinstance(got, (tuple, list)) or len(got) != 2:
            return Check(False, "my_predict must return a pair (x_pred, P_pred), got "
                         f"{type(got).__name__}.")
        if k == 0:
            c = _check_pair(got)
            if not c.ok:
                return Check(False, f"on tr.EX5_1 (dt = {EX5_1['dt']} s): {c.message}")
            continue
        xg, Pg = _as_array(got[0], (4,)), _as_array(got[1], (4, 4))
        if xg is None or Pg is None:
            return Check(False, f"on input {k} my_predict returned no 4-vector and 4 x 4 matrix.")
        xr, Pr = _library_predict(x, P, F, Q)
        if not np.allclose(xg, xr, rtol=1e-9, atol=1e-9):
            return Check(False, f"right on tr.EX5_1 but not on input {k} (dt = {F[0, 2]:.4g} s): "
                         f"x_pred should be F x = {np.round(xr, 4).tolist()}. Use the F you are given.")
        if not np.allclose(Pg, Pr, rtol=1e-9, atol=1e-9):
            if np.allclose(np.diag(Pg), np.diag(F @ np.diag(np.diag(P)) @ F.T + Q)):
                why = ("the formulas of a diagonal P: here P is full, so compute F @ P @ F.T + Q "
                       "with the matrices.")
            elif np.allclose(Pg, F @ P @ F.T):
                why = "P_pred lacks Q."
            else:
                why = f"P_pred[0, 0] should be {Pr[0, 0]:.6g}, got {Pg[0, 0]:.6g}."
            return Check(False, f"right on tr.EX5_1 but not on input {k} (dt = {F[0, 2]:.4g} s, "
                         f"a full P): {why}")
    return Check(True, f"my_predict gives KalmanTip.predict's x and P on all {len(inputs)} inputs "
                 "(dt from 1/30 to 0.2 s, diagonal and full P). Put it in the filter cell of 3.3 "
                 "in place of the two predict lines and run the cells below: the track is the same.")


# ---------------------------------------------------------------------------- exercise 2
#: Exercise 2: the tracker's acceleration std Q (mm/s^2): the default, then a small one.
EX5_2_Q = (100.0, 3.0)


@lru_cache(maxsize=4)
def _ex5_2_run(q: float) -> dict:
    from needleloc.io import read_image
    from needleloc.track import TrackerSettings, load_sequence, track, track_errors

    seq = load_sequence(SEQUENCE_DIR)
    frames = [read_image(p) for p in seq["paths"]]
    recs = track(frames, fps=seq["fps"], pixel_mm=seq["pixel_mm"], measure="difference",
                 settings=TrackerSettings(accel_std_mm_s2=float(q)))
    return track_errors(recs, seq["tips"], seq["pixel_mm"])


def ex5_2_reference() -> tuple[float, float]:
    """``filtered_rms_mm`` of ``track(..., measure="difference")`` on data/sequence for :data:`EX5_2_Q`."""
    return tuple(_ex5_2_run(q)["filtered_rms_mm"] for q in EX5_2_Q)


def check_5_2(answer) -> Check:
    """Exercise 2: measure the effect of Q on the library's tracker (a pair of RMS errors, mm)."""
    if not_answered(answer):
        return Check(False, "no answer yet: set answer_2 = (rms_default, rms_small_q), the "
                     "filtered RMS tip errors in mm.")
    try:
        a = np.asarray(answer, dtype=float)
    except (TypeError, ValueError):
        return Check(False, f"answer_2 must be two numbers (mm), got {answer!r}.")
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        return Check(False, "answer_2 must be a pair of finite numbers (rms_default, rms_small_q), mm.")
    ref = np.array(ex5_2_reference())
    raw = np.array([_ex5_2_run(q)["raw_rms_mm"] for q in EX5_2_Q])
    if np.allclose(a, ref, rtol=0.01, atol=1e-3):
        return Check(True, f"{ref[0]:.3f} mm with q = {EX5_2_Q[0]:g} mm/s^2, {ref[1]:.3f} mm with "
                     f"q = {EX5_2_Q[1]:g}: with a small Q the filter trusts the constant-velocity "
                     "model and lags at the stop and the withdrawal (frames 40 and 48), and it "
                     "coasts through the out-of-plane frames on a velocity it is slow to learn.")
    if np.allclose(a, ref[::-1], rtol=0.01, atol=1e-3):
        return Check(False, "the pair is swapped: (rms_default, rms_small_q), the default "
                     f"q = {EX5_2_Q[0]:g} first.")
    if np.allclose(a, ref / 0.06, rtol=0.01):
        return Check(False, "these are px: take filtered_rms_mm (or multiply by 0.06 mm/px).")
    if np.allclose(a, raw, rtol=0.01, atol=1e-3):
        return Check(False, "these are the raw measurements' RMS (raw_rms_mm), the same for "
                     "both: Q only changes the filter. Take filtered_rms_mm.")
    return Check(False, f"expected about ({ref[0]:.3f}, {ref[1]:.3f}) mm: run track(frames, "
                 "fps=..., pixel_mm=..., measure='difference', settings=TrackerSettings("
                 "accel_std_mm_s2=q)) and track_errors(records, seq['tips'], seq['pixel_mm'])"
                 "['filtered_rms_mm'] for each q.")


#: Exercise 3: covariance (px^2) of the white pixels of a frame difference, image coordinates
#: (x = column, y = row DOWN): [[s_xx, s_xy], [s_xy, s_yy]].
EX5_3_COV = [[300.0, 150.0], [150.0, 120.0]]


def check_5_3(answer) -> Check:
    """Exercise 3: the needle angle (deg) from the principal eigenvector of :data:`EX5_3_COV`.

    Reference: the closed form ``0.5 atan2(2 s_xy, s_xx - s_yy) mod 180`` of a
    2 x 2 symmetric matrix's major axis (not the package).
    """
    (sxx, sxy), (_, syy) = EX5_3_COV
    ref = math.degrees(0.5 * math.atan2(2 * sxy, sxx - syy)) % 180.0
    if not_answered(answer):
        return Check(False, "no answer yet: set answer_3 to the needle angle in degrees, "
                     "atan2(dy, dx) mod 180 in image coordinates.")
    try:
        a = float(answer)
    except (TypeError, ValueError):
        return Check(False, f"the angle should be a number (deg), got {answer!r}.")
    if not math.isfinite(a):
        return Check(False, "the angle must be a finite number (deg).")

    def near(v, tol=0.3):
        return abs((a - v + 90.0) % 180.0 - 90.0) <= tol if abs(a) < 1e6 else False

    if abs(a - ref) <= 0.3:
        return Check(True, f"angle_deg = {ref:.2f} deg: the major eigenvector points down to the "
                     "right (v_y > 0 with rows growing downward), a needle entering at the top "
                     "left.")
    if near(ref):
        if abs(a - (ref + 180.0)) <= 0.3:
            return Check(False, f"{a:.2f} deg is eq. (19)'s theta_m + pi: the same line, but "
                         "angle_deg is taken mod 180, in [0, 180) (and the Gabor orientation "
                         "would be angle_deg + 90, not + 180).")
        return Check(False, f"{a:.2f} deg is the right line but outside [0, 180): take it "
                     "mod 180.")
    if abs(a - math.radians(ref)) <= 0.01:
        return Check(False, f"{a:.4f} looks like radians: give degrees.")
    if near(180.0 - ref):
        return Check(False, f"{a:.2f} deg = 180 - the answer: you flipped the sign of y (a y-up "
                     "frame, as eq. 18's -v21 implies). In image coordinates rows grow "
                     "downward (errata E8): angle_deg = atan2(v_y, v_x) mod 180.")
    if near(ref + 90.0):
        return Check(False, f"{a:.2f} deg is 90 deg off: either the minor eigenvector (the "
                     "smaller eigenvalue, across the needle) or the Gabor orientation theta = "
                     "angle_deg + 90. The needle lies along the MAJOR eigenvector.")
    if near(math.degrees(math.atan2(2 * sxy, sxx - syy)) % 180.0):
        return Check(False, f"{a:.2f} deg: you forgot the factor 1/2 of the double-angle "
                     "formula, angle = 0.5 atan2(2 s_xy, s_xx - s_yy).")
    return Check(False, f"{a:.2f} deg is not the major axis. Find the eigenvector of the "
                 "larger eigenvalue (e.g. numpy.linalg.eigh) and take atan2(v_y, v_x) mod 180.")
