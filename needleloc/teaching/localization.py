"""Teaching helpers for notebook 4, *Needle localization step by step* (thesis sections 4.2-4.4).

Figures (each reproduces one of the source where it says so):

* angle estimation: :func:`angle_search_figure` (the toolkit's automatic
  search, not in the source), :func:`quadrant_figure` (Fig. 12, the source's
  quadrant method), :func:`eq13_table` (eq. 13 as printed vs corrected, SPEC
  erratum 8);
* binarization: :func:`binarization_figure` (Fig. 14), :func:`entropy_table`
  and :func:`entropy_figure` (eqs. 21-26, Fig. 16);
* ROI and tip: :func:`roi_figure` (eq. 20, Fig. 15), :func:`tip_steps_figure`
  (Fig. 19), :func:`tip_map_3d_figure` (Figs. 17, 18, 20);
* the result on every sample against the truth: :func:`evaluation`,
  :func:`overlay_grid`;
* the stage explorer (:func:`render_stage`, :func:`make_stage_explorer`);
* exercise checkers :func:`check_4_1` (Otsu by hand), :func:`check_4_2` (angle
  of a line in image coordinates), :func:`check_4_3` (a failure case).

Conventions (SPEC section 1): ``x`` = column, ``y`` = row (downward); points
``(x, y)`` px; ``angle_deg = atan2(dy, dx) mod 180``; Gabor ``theta = angle_deg + 90``.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from needleloc import angle as _angle
from needleloc import evaluate as _evaluate
from needleloc import gabor as _gabor
from needleloc import roi as _roi
from needleloc import threshold as _thr
from needleloc.locate import locate
from needleloc.overlay import draw_overlay
from needleloc.teaching.gabor import (PIXEL_MM, SAMPLES, TRUTH, _display, load_sample,
                                      new_figure, sample_names)
from phantomkit.teaching import Check, Explorer, check_choice, check_number, not_answered

__all__ = [
    "localize", "quadrant", "angle_search_figure", "quadrant_figure", "eq13_table",
    "binarization_figure", "entropy_table", "entropy_figure", "roi_figure", "tip_geometry",
    "tip_steps_figure", "tip_error_table", "tip_map_image", "tip_map_3d", "tip_map_3d_figure", "evaluation", "overlay_grid",
    "failure_figure", "STAGES", "render_stage", "make_stage_explorer", "otsu_by_hand",
    "EX1_HIST", "EX2_ENTRY", "EX2_TIP", "EX3_CHOICES", "check_4_1", "check_4_2", "check_4_3",
]

THRESHOLD_KINDS = ("tuned", "otsu", "mean")


# --------------------------------------------------------------------------- cached runs

@functools.lru_cache(maxsize=96)
def localize(name: str, threshold_kind: str = "tuned", entry: str | None = None):
    """:func:`needleloc.locate.locate` on one sample, with intermediates (cached).

    Parameters
    ----------
    name : str
        Sample image (``data/samples``).
    threshold_kind : {"tuned", "otsu", "mean"}
        Axis-stage threshold (eq. 26, Otsu, or their mean).
    entry : {None, "left", "right"}
        None: automatic angle search; "left"/"right": the source's quadrant method.

    Returns
    -------
    Localization
        With ``intermediates`` (``rng=0``, deterministic).
    """
    if threshold_kind not in THRESHOLD_KINDS:
        raise ValueError(f"threshold_kind must be one of {THRESHOLD_KINDS}, got {threshold_kind!r}")
    img, _ = load_sample(name)
    return locate(img, pixel_mm=PIXEL_MM, entry=entry, threshold_kind=threshold_kind,
                  return_intermediates=True)


@functools.lru_cache(maxsize=32)
def quadrant(name: str, entry: str, refine_iterations: int = 1):
    """:func:`needleloc.angle.quadrant_angle` on one sample (cached)."""
    img, _ = load_sample(name)
    return _angle.quadrant_angle(img, entry, pixel_mm=PIXEL_MM, refine_iterations=refine_iterations)


def _entry_of(t) -> str:
    return "left" if t.angle_deg < 90 else "right"


def _off(ax):
    ax.set_xticks([])
    ax.set_yticks([])


def _line(ax, pts, **kw):
    pts = np.asarray(pts, float)
    ax.plot(pts[:, 0], pts[:, 1], **kw)


def _rgb(bgr):
    return np.ascontiguousarray(np.asarray(bgr)[..., ::-1])


# --------------------------------------------------------------------------- angle

def angle_search_figure(name: str = "agar_L35_01.png"):
    """The automatic angle search (:func:`needleloc.angle.search_angle`): line evidence vs angle.

    Left: the preprocessed image (per-row level removed) with the line found;
    right: the coarse bank's best z-score per angle, with the true and the found
    angle marked. Not in the source (which needs the entry side, Fig. 12).
    """
    res = localize(name)
    _, t = load_sample(name)
    s = res.intermediates["search"]
    fig = new_figure(figsize=(11, 3.6), layout="constrained")
    a0, a1 = fig.subplots(1, 2, width_ratios=[1.1, 1.4])
    a0.imshow(res.intermediates["pre"], cmap="gray")
    p, d = np.asarray(s.point), np.asarray(s.direction)
    _line(a0, [p - 800 * d, p + 800 * d], color="lime", lw=1)
    h, w = res.intermediates["pre"].shape
    a0.set_xlim(0, w - 1)
    a0.set_ylim(h - 1, 0)
    a0.set_title(f"preprocessed {name}, searched line at {s.angle_deg:.1f} deg", fontsize=9)
    _off(a0)
    a1.plot(s.angles_deg, s.scores, ".-")
    if t.needle:
        a1.axvline(t.angle_deg, color="m", ls="--", label=f"truth {t.angle_deg:.1f} deg")
    a1.axvline(s.angle_deg, color="g", ls=":", label=f"search {s.angle_deg:.1f} deg (z = {s.z:.1f})")
    a1.set_xlabel("needle angle (deg, atan2(dy, dx) mod 180, y down)")
    a1.set_ylabel("best line z-score (1/8 resolution)")
    a1.legend(fontsize=8)
    a1.set_title("Automatic search: one Gabor orientation per angle, 3 deg steps", fontsize=9)
    return fig


def quadrant_figure(names=("agar_gelatin_R138_01.png", "agar_L35_01.png")):
    """Reproduces Fig. 12: the quadrant method, one row per image.

    Columns: (a) raw image; (b) Gabor at the initial orientation alpha (135 for
    a left entry, 225 for a right one); (c) the binarized response and the
    first RANSAC line (slope m); (d) Gabor at the exact theta (corrected eq. 13,
    refined); (e) the final axis, ROI and tip over the image.
    """
    fig = new_figure(figsize=(14, 2.9 * len(names)), layout="constrained")
    axs = np.atleast_2d(fig.subplots(len(names), 5))
    for row, nm in zip(axs, names):
        img, t = load_sample(nm)
        ent = _entry_of(t)
        q0 = quadrant(nm, ent, 0)
        res = localize(nm, "tuned", ent)
        pre = res.intermediates["pre"]
        s, lam = _gabor.resolve_params(pixel_mm=PIXEL_MM)
        g_alpha = np.maximum(_gabor.gabor_filter(pre, q0.alpha_deg, s, lam, method="fft"), 0)
        row[0].imshow(_display(img, 2), cmap="gray")
        row[0].set_title(f"raw: {nm}", fontsize=8)
        row[1].imshow(_display(g_alpha, 2), cmap="gray")
        row[1].set_title(f"Gabor at alpha = {q0.alpha_deg:.0f} deg ({ent} entry)", fontsize=8)
        row[2].imshow(q0.binary, cmap="gray")
        if q0.fit is not None:
            _line(row[2], q0.fit.endpoints(), color="lime", lw=1.5)
        row[2].set_title(f"RANSAC at alpha: m = {q0.slope:.3f}", fontsize=8)
        row[3].imshow(_display(np.maximum(res.intermediates["gabor"], 0), 2), cmap="gray")
        row[3].set_title(f"Gabor at exact theta = {res.theta_deg:.2f} deg", fontsize=8)
        row[4].imshow(_rgb(draw_overlay(img, res, truth=t, legend=False)))
        row[4].set_title(f"axis {res.angle_deg:.2f} deg (truth {t.angle_deg:.0f}), tip", fontsize=8)
        for ax in row:
            _off(ax)
    fig.suptitle("Reproduces Fig. 12 of the source: needle angle by the quadrant method "
                 "(Gabor at alpha, RANSAC, eq. 13 corrected, Gabor at theta, RANSAC)")
    return fig


def eq13_table(names=None):
    """Eq. (13) as printed vs corrected on the sample needles (SPEC erratum 8).

    For each image: the first RANSAC slope ``m`` (image coordinates, y down)
    at ``alpha``, eq. (13) as printed (:func:`needleloc.angle.eq13_literal`),
    corrected (:func:`needleloc.angle.eq13_corrected`), the needle angles they
    imply (``theta - 90``) and their errors against the truth.

    Returns
    -------
    pandas.DataFrame
    """
    import pandas as pd

    names = ["agar_L35_01.png", "water_L45_01.png", "agar_gelatin_R138_01.png",
             "water_R160_01.png", "gelatin_R152_01.png"] if names is None else list(names)
    rows = []
    for nm in names:
        _, t = load_sample(nm)
        q0 = quadrant(nm, _entry_of(t), 0)
        lit = _angle.eq13_literal(q0.alpha_deg, q0.slope)
        cor = _angle.eq13_corrected(q0.alpha_deg, q0.slope)
        rows.append(dict(image=nm, truth_deg=t.angle_deg, alpha_deg=q0.alpha_deg, m=round(q0.slope, 3),
                         theta_printed=round(lit, 2), theta_corrected=round(cor, 2),
                         angle_printed=round((lit - 90) % 180, 2), angle_corrected=round((cor - 90) % 180, 2),
                         error_printed=round(float(_evaluate.angle_error_deg(lit - 90, t.angle_deg)), 2),
                         error_corrected=round(float(_evaluate.angle_error_deg(cor - 90, t.angle_deg)), 2)))
    return pd.DataFrame(rows)


# --------------------------------------------------------------------------- binarization

def binarization_figure(name: str = "agar_L35_01.png"):
    """Reproduces Fig. 14: raw -> Gabor -> median -> Otsu -> tuned + morphology -> RANSAC -> ROI.

    Panels (a) raw, (b) Gabor at theta (positive part), (c) 7 x 7 median,
    (d) Otsu's threshold, (e) the entropy-tuned threshold with the line erosion
    and 3 x 3 dilation (what the localizer fits), (f) RANSAC points and axis,
    (g) the ROI of eq. (20) (N = 2 needle thicknesses, 23 px; the source's
    Fig. 14 used N = 6), (h) the binarized ROI.
    """
    img, t = load_sample(name)
    res = localize(name)
    I = res.intermediates
    thr = I["thresholds"]
    b_otsu = (I["median"] > thr.otsu).astype(np.uint8) * 255
    fig = new_figure(figsize=(13, 5.8), layout="constrained")
    axs = fig.subplots(2, 4).ravel()
    axs[0].imshow(img, cmap="gray")
    axs[0].set_title(f"(a) raw {name}", fontsize=8)
    axs[1].imshow(np.maximum(I["gabor"], 0), cmap="gray")
    axs[1].set_title(f"(b) Gabor, theta = {res.theta_deg:.1f} deg", fontsize=8)
    axs[2].imshow(I["median"], cmap="gray")
    axs[2].set_title("(c) median 7 x 7 (uint8)", fontsize=8)
    axs[3].imshow(b_otsu, cmap="gray")
    axs[3].set_title(f"(d) Otsu, T = {thr.otsu:.0f} ({(b_otsu > 0).mean():.1%} white)", fontsize=8)
    axs[4].imshow(I["binary"], cmap="gray")
    axs[4].set_title(f"(e) tuned T = {I['threshold']:.0f} + erosion/dilation", fontsize=8)
    axs[5].imshow(I["binary"], cmap="gray")
    pts, inl = I["points"], I["inliers"]
    axs[5].plot(pts[:, 0], pts[:, 1], ",", color="r")
    axs[5].plot(inl[:, 0], inl[:, 1], ",", color="c")
    _line(axs[5], I["fit"].endpoints(), color="lime", lw=1.5)
    axs[5].set_title(f"(f) RANSAC: {len(inl)} of {len(pts)} points inliers", fontsize=8)
    axs[6].imshow(img, cmap="gray")
    _line(axs[6], np.vstack([res.roi, res.roi[:1]]), color="orange", lw=1)
    axs[6].set_title("(g) ROI of eq. (20)", fontsize=8)
    mask = _roi.roi_mask(img.shape, res.roi)
    axs[7].imshow(np.where(mask, I["binary"], 0), cmap="gray")
    axs[7].set_title("(h) binarized ROI", fontsize=8)
    h, w = img.shape
    for ax in axs:
        ax.set_xlim(0, w - 1)
        ax.set_ylim(h - 1, 0)
        _off(ax)
    fig.suptitle("Reproduces Fig. 14 of the source: binarization and axis localization")
    return fig


def entropy_table(names=("agar_L35_01.png", "gelatin_L40_01.png", "water_ethanol_L30_01.png",
                         "agar_gelatin_L28_01.png", "water_L45_01.png", "agar_L20_01.png")):
    """Eqs. (21)-(26) on the median-filtered Gabor response of several samples.

    Returns
    -------
    pandas.DataFrame
        ``T_otsu``, ``H`` (eq. 21, bits), ``Hb``, ``Hf`` (eqs. 22-23, nats),
        ``W_ratio`` (eq. 24), ``alpha`` (eq. 25), ``T_tuned`` (eq. 26),
        ``T_mean`` (section 4.4) and the white fractions at Otsu and tuned.
    """
    import pandas as pd

    rows = []
    for nm in names:
        I = localize(nm).intermediates
        th, med = I["thresholds"], I["median"]
        rows.append(dict(image=nm, T_otsu=th.otsu, H=round(th.H, 3), Hb=round(th.Hb, 3), Hf=round(th.Hf, 3),
                         Hb_over_Hf=round(th.Hb / th.Hf, 3) if th.Hf else float("nan"),
                         W_ratio=round(th.w_ratio, 4), alpha=round(th.alpha, 3),
                         T_tuned=round(th.tuned, 1), T_mean=round(th.mean, 1),
                         white_otsu=round(float((med > th.otsu).mean()), 4),
                         white_tuned=round(float((med > th.tuned).mean()), 4)))
    return pd.DataFrame(rows)


def entropy_figure(names=("agar_L35_01.png", "gelatin_L40_01.png", "water_ethanol_L30_01.png",
                          "agar_gelatin_L28_01.png")):
    """Reproduces Fig. 16: entropy-based tuning on different phantoms (one row each).

    Columns: median-filtered Gabor response, Otsu's threshold, the tuned
    threshold (eq. 26), the mean of both (the tip stage's, section 4.4).
    """
    fig = new_figure(figsize=(12, 2.5 * len(names)), layout="constrained")
    axs = np.atleast_2d(fig.subplots(len(names), 4))
    for row, nm in zip(axs, names):
        I = localize(nm).intermediates
        th, med = I["thresholds"], I["median"]
        row[0].imshow(_display(med, 2), cmap="gray")
        row[0].set_title(f"{nm}: median of Gabor", fontsize=8)
        for ax, kind in zip(row[1:], ("otsu", "tuned", "mean")):
            T = th.get(kind)
            b = med > T
            ax.imshow(_display(b, 2), cmap="gray")
            extra = f", alpha = {th.alpha:.2f}" if kind == "tuned" else ""
            ax.set_title(f"{kind}: T = {T:.0f}{extra}, {b.mean():.1%} white", fontsize=8)
        for ax in row:
            _off(ax)
    fig.suptitle("Reproduces Fig. 16 of the source: entropy-based tuning of Otsu's threshold "
                 "(eqs. 21-26) on different phantoms")
    return fig


# --------------------------------------------------------------------------- ROI and tip

def roi_figure(name: str = "agar_L35_01.png", *, thickness_px: float = 60.0):
    """Reproduces Fig. 15: the ROI corners of eq. (20) around a segment (x1, y1)-(x2, y2).

    Left: a schematic segment with the four corners ``f, sec, th, ft`` and
    the translation ``(xs, ys)`` labelled (thickness N = ``thickness_px``);
    right: the localizer's ROI on a sample image.
    """
    fig = new_figure(figsize=(11, 4), layout="constrained")
    a0, a1 = fig.subplots(1, 2)
    p1, p2 = np.array([40.0, 30.0]), np.array([260.0, 170.0])
    c = _roi.roi_corners(p1, p2, thickness_px)
    _line(a0, [p1, p2], color="k", lw=2)
    _line(a0, np.vstack([c, c[:1]]), color="orange", lw=1.5)
    for (x, y), lab in zip(c, ("f", "sec", "th", "ft")):
        a0.plot(x, y, "o", color="orange")
        a0.annotate(f"({lab}) ({x:.0f}, {y:.0f})", (x, y), textcoords="offset points", xytext=(4, 4),
                    fontsize=8)
    for p, lab in ((p1, "(x1, y1)"), (p2, "(x2, y2)")):
        a0.plot(*p, "ks")
        a0.annotate(lab, p, textcoords="offset points", xytext=(8, -2), fontsize=8)
    a0.set_xlim(-10, 320)
    a0.set_ylim(230, -20)
    a0.set_aspect("equal")
    a0.set_xlabel("x (px)")
    a0.set_ylabel("y (px, down)")
    a0.set_title(f"eq. (20) with N = {thickness_px:.0f} px", fontsize=9)
    img, _ = load_sample(name)
    res = localize(name)
    a1.imshow(img, cmap="gray")
    _line(a1, np.vstack([res.roi, res.roi[:1]]), color="orange", lw=1)
    _line(a1, res.axis, color="lime", lw=1)
    a1.set_xlim(0, img.shape[1] - 1)
    a1.set_ylim(img.shape[0] - 1, 0)
    a1.set_title(f"the localizer's ROI on {name} (N = 2 needle thicknesses)", fontsize=9)
    _off(a1)
    fig.suptitle("Reproduces Fig. 15 of the source: needle region of interest coordinates")
    return fig


def tip_geometry(res):
    """Image coordinates of the tip map's grid.

    The tip stage resamples the ROI into a strip whose columns run from the
    ROI's entry side ``p_start`` (the middle of corners ``f`` and ``sec``) to
    ``p_end`` (middle of ``th`` and ``ft``) along the axis direction ``u``, one
    px per column, and whose rows are offset by ``(row - half) n`` px with
    ``n = (-u_y, u_x)``.

    Parameters
    ----------
    res : Localization
        With intermediates (``tip_map``) and ``roi``.

    Returns
    -------
    (X, Y) : float arrays shaped like ``intermediates["tip_map"]`` (px).
    """
    tm = res.intermediates["tip_map"]
    c = np.asarray(res.roi, float)
    p0, p1 = (c[0] + c[1]) / 2, (c[2] + c[3]) / 2
    u = (p1 - p0) / np.hypot(*(p1 - p0))
    n = np.array([-u[1], u[0]])
    rows, cols = tm.shape
    half = (rows - 1) / 2
    r, k = np.meshgrid(np.arange(rows) - half, np.arange(cols), indexing="ij")
    X = p0[0] + k * u[0] + r * n[0]
    Y = p0[1] + k * u[1] + r * n[1]
    return X, Y


def tip_steps_figure(name: str = "agar_L50_01.png"):
    """Reproduces Fig. 19: the tip-estimation steps.

    (a) raw image; (b-c) ROI and insertion angle; (d) whole-image Otsu
    threshold; (e) the ROI strip binarized at Otsu; (f) the mean of Otsu and
    tuned; (g) the ROI strip binarized at the mean (what eqs. 27-31 use);
    (h) the tip map P(T|+) (eq. 32) on the strip; (i) the estimated tip
    (eq. 33, then refined to the shaft's half-level crossing) and the truth,
    zoomed.
    Strips: columns run along the axis from the entry side, rows across it.
    """
    img, t = load_sample(name)
    res = localize(name)
    I = res.intermediates
    thr = I["tip_thresholds"]
    strip_otsu = _thr.morphology(((I["tip_median"] > thr.otsu) * 255).astype(np.uint8))
    fig = new_figure(figsize=(13, 9.5), layout="constrained")
    gs = fig.add_gridspec(4, 3)
    a = fig.add_subplot(gs[0, 0])
    a.imshow(img, cmap="gray")
    a.set_title(f"(a) raw {name}", fontsize=8)
    b = fig.add_subplot(gs[0, 1])
    b.imshow(img, cmap="gray")
    _line(b, np.vstack([res.roi, res.roi[:1]]), color="orange", lw=1)
    b.set_title(f"(b-c) ROI, angle {res.angle_deg:.2f} deg (theta = {res.theta_deg:.2f})", fontsize=8)
    d = fig.add_subplot(gs[0, 2])
    d.imshow(I["median"] > thr.otsu, cmap="gray")
    d.set_title(f"(d) Otsu T = {thr.otsu:.0f}: {(I['median'] > thr.otsu).mean():.1%} white", fontsize=8)
    f = fig.add_subplot(gs[1, 2])
    f.imshow(I["median"] > thr.mean, cmap="gray")
    f.set_title(f"(f) mean(Otsu, tuned) T = {thr.mean:.0f}: {(I['median'] > thr.mean).mean():.1%} white",
                fontsize=8)
    tm = I["tip_map"]
    panels = [(gs[1, 0:2], strip_otsu, "gray", "(e) ROI strip binarized at Otsu"),
              (gs[2, 0:2], I["tip_binary"], "gray", f"(g) ROI strip binarized at mean T = {thr.mean:.0f}"),
              (gs[3, 0:2], tm, "magma", f"(h) possible tip locations: P(T|+) (eq. 32), argmax at column "
                                        f"{I['tip_map_col']} (cyan)")]
    strips = []
    for spec, im, cmap, title in panels:
        ax = fig.add_subplot(spec)
        ax.imshow(im, cmap=cmap, aspect="auto", interpolation="nearest")
        ax.set_title(title + "; columns along the axis from the entry side", fontsize=8)
        strips.append(ax)
    strips[-1].axvline(I["tip_map_col"], color="c", lw=0.8)
    ax_i = fig.add_subplot(gs[2:, 2])
    ax_i.imshow(_rgb(draw_overlay(img, res, truth=t if t.needle else None, legend=False)))
    if res.tip is not None:
        x0, y0 = res.tip
        ax_i.set_xlim(x0 - 80, x0 + 80)
        ax_i.set_ylim(y0 + 80, y0 - 80)
    err = (f", {np.hypot(*(res.tip - t.tip)) * PIXEL_MM:.2f} mm from the truth (magenta)"
           if t.needle and res.tip is not None else "")
    ax_i.set_title(f"(i) estimated tip (red){err}", fontsize=8)
    for ax in (a, b, d, f, ax_i, *strips):
        _off(ax)
    fig.suptitle("Reproduces Fig. 19 of the source: needle tip estimation steps")
    return fig


def tip_error_table(names=None):
    """Tip error of eq. (33) alone vs the localizer's refined tip, on the sample needles.

    For each image: the eq. (33) argmax column of the tip map, the end of its
    white run (``snap_to_run_end``) and the final column (half-level crossing,
    ``refine_tip``), each placed on the centred axis as :func:`needleloc.locate.locate`
    does, and their distances to the true tip (mm).

    Returns
    -------
    pandas.DataFrame
        ``image``, ``eq33_mm``, ``run_end_mm``, ``final_mm``.
    """
    import pandas as pd

    from needleloc.teaching.gabor import needle_samples

    names = needle_samples() if names is None else list(names)
    rows = []
    for nm in names:
        _, t = load_sample(nm)
        res = localize(nm)
        I = res.intermediates
        c = np.asarray(res.roi, float)
        p0, p1 = (c[0] + c[1]) / 2, (c[2] + c[3]) / 2
        u = (p1 - p0) / np.hypot(*(p1 - p0))
        n = np.array([-u[1], u[0]])

        def err(col):
            return float(np.hypot(*(p0 + col * u + I["centre_shift_px"] * n - t.tip))) * PIXEL_MM

        rows.append(dict(image=nm, eq33_mm=round(err(I["tip_map_col"]), 2),
                         run_end_mm=round(err(I["tip_run_col"]), 2), final_mm=round(err(I["tip_col"]), 2)))
    return pd.DataFrame(rows)


def tip_map_image(res, step: int = 4):
    """The tip map P(T|+) (eq. 32) resampled onto the image grid, max-pooled in ``step`` blocks.

    Returns
    -------
    ndarray (ceil(H / step), ceil(W / step)) float
        Zero outside the ROI; not normalised.
    """
    img_shape = res.intermediates["pre"].shape
    h, w = img_shape
    X, Y = tip_geometry(res)
    P = np.asarray(res.intermediates["tip_map"], float)
    full = np.zeros(((h + step - 1) // step, (w + step - 1) // step))
    xi = np.clip(np.round(X).astype(int), 0, w - 1) // step
    yi = np.clip(np.round(Y).astype(int), 0, h - 1) // step
    inside = (X > -0.5) & (X < w - 0.5) & (Y > -0.5) & (Y < h - 0.5)
    np.maximum.at(full, (yi[inside], xi[inside]), P[inside])
    return full


def tip_map_3d(name: str, ax=None, *, step: int = 5):
    """3-D tip probability map overlaid on the B-mode image (Figs. 17, 18, 20).

    One surface over the image plane (every ``step``-th px): its height is
    P(T|+) of eq. (32) normalised to its maximum (zero outside the ROI), its
    colour the image grey where the map is ~0 and the map's colour elsewhere.
    The true tip is a magenta marker, the eq. (33) argmax a cyan one.

    Parameters
    ----------
    name : str
        Sample image.
    ax : mpl_toolkits.mplot3d.Axes3D or None
        Where to draw; None makes a new figure.
    step : int
        Grid step (px) of the surface, for speed.

    Returns
    -------
    Axes3D
    """
    from matplotlib import colormaps
    from mpl_toolkits.mplot3d import Axes3D  # noqa: F401  (registers the projection)

    img, t = load_sample(name)
    res = localize(name)
    if ax is None:
        ax = new_figure(figsize=(6, 5)).add_subplot(projection="3d")
    Z = tip_map_image(res, step)
    Z = Z / Z.max() if Z.max() > 0 else Z
    grey = img[::step, ::step][:Z.shape[0], :Z.shape[1]] / 255.0
    colors = np.dstack([grey, grey, grey, np.ones_like(grey)])
    # a face takes the colour of its first vertex: colour by the max over the face's 4 corners
    Zc = Z.copy()
    Zc[:-1, :-1] = np.maximum.reduce([Z[:-1, :-1], Z[1:, :-1], Z[:-1, 1:], Z[1:, 1:]])
    hot = Zc > 0.02
    colors[hot] = colormaps["plasma"](0.25 + 0.75 * Zc[hot])
    yy, xx = np.mgrid[0:Z.shape[0], 0:Z.shape[1]] * step
    ax.plot_surface(xx, yy, Z, facecolors=colors, rstride=1, cstride=1, shade=False, linewidth=0,
                    antialiased=False)
    X, Y = tip_geometry(res)
    P = res.intermediates["tip_map"]
    r, c = np.unravel_index(int(np.argmax(P)), P.shape)
    ax.scatter([X[r, c]], [Y[r, c]], [1.08], color="c", s=30, depthshade=False, label="argmax (eq. 33)")
    if t.needle:
        ax.plot([t.tip[0]] * 2, [t.tip[1]] * 2, [0, 1.1], color="m", lw=1.5, label="true tip")
    ax.set_xlim(0, img.shape[1])
    ax.set_ylim(img.shape[0], 0)
    ax.set_zlim(0, 1.15)
    ax.set_xlabel("x (px)", fontsize=8)
    ax.set_ylabel("y (px, down)", fontsize=8)
    ax.set_zlabel("P(T|+) / max", fontsize=8)
    ax.view_init(elev=40, azim=-75)
    ax.tick_params(labelsize=7)
    ax.set_title(name, fontsize=9)
    ax.legend(fontsize=7, loc="upper left")
    return ax


def tip_map_3d_figure(names=("agar_L35_01.png", "agar_gelatin_L42_01.png"), *, title: str = ""):
    """One 3-D tip map (:func:`tip_map_3d`) per image, side by side, under ``title``."""
    fig = new_figure(figsize=(6 * len(names), 5), layout="constrained")
    for i, nm in enumerate(names):
        tip_map_3d(nm, fig.add_subplot(1, len(names), i + 1, projection="3d"))
    if title:
        fig.suptitle(title)
    return fig


# --------------------------------------------------------------------------- evaluation

@functools.lru_cache(maxsize=1)
def _evaluation_run():
    results = []

    def recording_locate(image, pixel_mm=None):
        r = locate(image, pixel_mm=pixel_mm)
        results.append(r)
        return r

    rep = _evaluate.evaluate(TRUTH, locate_fn=recording_locate)
    return rep, tuple(results)


def evaluation():
    """:func:`needleloc.evaluate.evaluate` on ``data/samples/truth.json`` (default locate, cached; ~1 s).

    Returns
    -------
    EvaluationReport
        ``summary()``, ``to_frame()``, ``metrics()``.
    """
    return _evaluation_run()[0]


def overlay_grid(ncols: int = 6, step: int = 2):
    """The localizer's result on every sample image against the ground truth.

    One thumbnail per image (:func:`needleloc.overlay.draw_overlay`: axis
    green, ROI amber, tip red, truth magenta), titled with the angle and tip
    errors of :func:`evaluation`.
    """
    rep, results = _evaluation_run()
    rows = list(rep.rows)
    nrows = math.ceil(len(rows) / ncols)
    fig = new_figure(figsize=(2.6 * ncols, 2.2 * nrows), layout="constrained")
    axs = np.atleast_1d(fig.subplots(nrows, ncols)).ravel()
    for ax, row, res in zip(axs, rows, results):
        img, t = load_sample(row.image)
        ax.imshow(_rgb(draw_overlay(img, res, truth=t if t.needle else None, legend=False))[::step, ::step])
        if row.needle:
            sub = (f"{row.angle_error_deg:.2f} deg, {row.tip_error_mm:.2f} mm" if row.found
                   else "MISSED")
        else:
            sub = "no needle: " + ("rejected" if not row.found else "FALSE DETECTION")
        ax.set_title(f"{row.image[:-7]}\n{sub}", fontsize=7)
        _off(ax)
    for ax in axs[len(rows):]:
        ax.set_visible(False)
    fig.suptitle(f"All {len(rows)} sample images: localizer (green axis, red tip) vs truth (magenta); "
                 "titles: angle and tip errors")
    return fig


def failure_figure(name: str = "agar_L08_01.png"):
    """The quadrant method vs the automatic search on one image (exercise 3).

    Left: Gabor response at the quadrant method's initial alpha with its first
    RANSAC line; middle: the quadrant method's final answer; right: the
    automatic search's answer. Truth in magenta.
    """
    img, t = load_sample(name)
    ent = _entry_of(t)
    q0 = quadrant(name, ent, 0)
    rq = localize(name, "tuned", ent)
    ra = localize(name)
    s, lam = _gabor.resolve_params(pixel_mm=PIXEL_MM)
    pre = ra.intermediates["pre"]
    g = np.maximum(_gabor.gabor_filter(pre, q0.alpha_deg, s, lam, method="fft"), 0)
    fig = new_figure(figsize=(13, 3.6), layout="constrained")
    axs = fig.subplots(1, 3)
    axs[0].imshow(g, cmap="gray")
    if q0.fit is not None:
        _line(axs[0], q0.fit.endpoints(), color="lime", lw=1.5)
    _line(axs[0], [t.entry, t.tip], color="m", lw=0.8, ls="--")
    axs[0].set_title(f"Gabor at alpha = {q0.alpha_deg:.0f} deg;\nfirst RANSAC line at "
                     f"{q0.angle_deg if q0.fit is None else q0.fit.angle_deg:.1f} deg", fontsize=8)
    for ax, r, lab in ((axs[1], rq, f"quadrant method (entry={ent})"), (axs[2], ra, "automatic search")):
        ax.imshow(_rgb(draw_overlay(img, r, truth=t, legend=False)))
        state = "found" if r.found else f"not found:\n{r.reason}"
        ax.set_title(f"{lab}: {r.angle_deg:.1f} deg, {state}", fontsize=8)
    h, w = img.shape
    for ax in axs:
        ax.set_xlim(0, w - 1)
        ax.set_ylim(h - 1, 0)
        _off(ax)
    fig.suptitle(f"{name}: needle at {t.angle_deg:.0f} deg (truth dashed magenta)")
    return fig


# --------------------------------------------------------------------------- explorer

STAGES = ("1 raw image", "2 preprocessed (row levels removed)", "3 Gabor response (eq. 12)",
          "4 median 7x7", "5 binary", "6 RANSAC axis", "7 ROI (eq. 20)", "8 tip map (eq. 32)",
          "9 result vs truth")


def render_stage(image: str = "agar_L35_01.png", stage: str = STAGES[0], threshold_kind: str = "tuned"):
    """Explorer callback: one stage of :func:`needleloc.locate.locate` on one sample.

    Parameters
    ----------
    image : str
        Sample image name.
    stage : str
        One of :data:`STAGES`.
    threshold_kind : {"tuned", "otsu", "mean"}
        Axis-stage threshold; the answer (found, angle, tip error) is in the title.

    Returns
    -------
    matplotlib.figure.Figure
        One image axis titled with the stage and the run's outcome.
    """
    if stage not in STAGES:
        raise ValueError(f"stage must be one of {STAGES}, got {stage!r}")
    img, t = load_sample(image)
    res = localize(image, threshold_kind)
    I = res.intermediates
    k = STAGES.index(stage)
    fig = new_figure(figsize=(7.5, 5.6), layout="constrained")
    ax = fig.subplots()
    h, w = img.shape
    note = ""
    if k == 0:
        ax.imshow(img, cmap="gray", vmin=0, vmax=255)
    elif k == 1:
        ax.imshow(I["pre"], cmap="gray")
    elif k == 2:
        ax.imshow(np.maximum(I["gabor"], 0), cmap="gray")
        note = f"theta = {res.theta_deg:.1f} deg" if res.theta_deg is not None else ""
    elif k == 3:
        ax.imshow(I["median"], cmap="gray")
    elif k == 4:
        ax.imshow(I["binary"], cmap="gray")
        th = I["thresholds"]
        note = (f"{I['threshold_kind']} T = {I['threshold']:.0f} (Otsu {th.otsu:.0f}, tuned {th.tuned:.0f}, "
                f"mean {th.mean:.0f}), {(I['binary'] > 0).mean():.1%} white")
    elif k == 5:
        ax.imshow(I["binary"], cmap="gray")
        pts, inl = I["points"], I["inliers"]
        ax.plot(pts[:, 0], pts[:, 1], ",", color="r")
        ax.plot(inl[:, 0], inl[:, 1], ",", color="c")
        if I.get("fit") is not None:
            _line(ax, I["fit"].endpoints(), color="lime", lw=1.5)
        note = f"{len(inl)} inliers of {len(pts)} points"
    elif k == 6:
        ax.imshow(img, cmap="gray")
        if res.roi is not None:
            _line(ax, np.vstack([res.roi, res.roi[:1]]), color="orange", lw=1)
    elif k == 7:
        ax.imshow(img, cmap="gray")
        if I.get("tip_map") is not None and res.roi is not None:
            X, Y = tip_geometry(res)
            P = I["tip_map"]
            ax.scatter(X[P > 0][::3], Y[P > 0][::3], c=P[P > 0][::3], s=1, cmap="inferno")
    else:
        ax.imshow(_rgb(draw_overlay(img, res, truth=t if t.needle else None, legend=True)))
    ax.set_xlim(0, w - 1)
    ax.set_ylim(h - 1, 0)
    _off(ax)
    if res.found and t.needle:
        err = float(np.hypot(*(np.asarray(res.tip) - t.tip))) * PIXEL_MM
        outcome = (f"found: {res.angle_deg:.2f} deg (truth {t.angle_deg:.0f}), tip error {err:.2f} mm, "
                   f"score {res.score:.2f}")
    elif res.found:
        outcome = f"FALSE DETECTION at {res.angle_deg:.1f} deg (no needle in this image)"
    else:
        outcome = f"not found: {res.reason}" + (" (right: no needle here)" if not t.needle else "")
    ax.set_title(f"{image}, threshold {threshold_kind}: {stage}" + (f"\n{note}" if note else "")
                 + f"\n{outcome}", fontsize=9)
    return fig


def make_stage_explorer(image: str = "agar_L35_01.png") -> Explorer:
    """Image dropdown, stage slider and threshold-kind buttons bound to :func:`render_stage`."""
    import ipywidgets as w

    style = {"description_width": "110px"}
    controls = {
        "image": w.Dropdown(options=sample_names(), value=image, description="image", style=style),
        "stage": w.SelectionSlider(options=list(STAGES), value=STAGES[0], description="stage",
                                   style=style, continuous_update=False,
                                   layout=w.Layout(width="600px")),
        "threshold_kind": w.ToggleButtons(options=list(THRESHOLD_KINDS), value="tuned",
                                          description="threshold", style=style),
    }
    return Explorer(render=render_stage, controls=controls)


# --------------------------------------------------------------------------- exercises

#: Exercise 1: a histogram h(i) of grey levels i = 0..9 (50 pixels).
EX1_HIST = (6, 14, 9, 4, 2, 1, 1, 3, 6, 4)
#: Exercise 2: a needle's entry and tip, (x, y) px, y down.
EX2_ENTRY = (600.0, 40.0)
EX2_TIP = (300.0, 292.0)


def otsu_by_hand(hist):
    """Otsu's threshold of a histogram, straight from the definition (no OpenCV).

    For every T the classes are ``i <= T`` (background) and ``i > T``
    (foreground, the toolkit's convention); the between-class variance
    ``sigma_B^2(T) = w0 w1 (mu0 - mu1)^2`` is computed with the class weights
    ``w`` and means ``mu``; T is its first maximiser.

    Parameters
    ----------
    hist : sequence of non-negative numbers
        ``h(i)`` for ``i = 0 .. L-1``.

    Returns
    -------
    (T, sigma_b2) : int and the list of ``sigma_B^2`` for ``T = 0 .. L-2``.
    """
    h = [float(v) for v in hist]
    if len(h) < 2 or any(v < 0 or not math.isfinite(v) for v in h) or sum(h) <= 0:
        raise ValueError("hist must have at least 2 non-negative finite counts with a positive sum")
    n = sum(h)
    p = [v / n for v in h]
    out = []
    for T in range(len(h) - 1):
        w0 = sum(p[:T + 1])
        w1 = 1.0 - w0
        if w0 <= 0 or w1 <= 1e-15:
            out.append(0.0)
            continue
        m0 = sum(i * p[i] for i in range(T + 1)) / w0
        m1 = sum(i * p[i] for i in range(T + 1, len(h))) / w1
        out.append(w0 * w1 * (m0 - m1) ** 2)
    best = max(out)
    return out.index(best), out


def check_4_1(answer) -> Check:
    """Exercise 1: Otsu's threshold T of :data:`EX1_HIST` (foreground ``i > T``).

    Reference: :func:`otsu_by_hand` (the definition, no OpenCV): T = 4.
    """
    if not_answered(answer):
        return Check(False, "no answer yet: set answer_1 to Otsu's threshold T (a grey level, "
                            "foreground is i > T).")
    try:
        a = float(answer)
    except (TypeError, ValueError):
        return Check(False, f"T should be a grey level (a number), got {answer!r}.")
    T, sb = otsu_by_hand(EX1_HIST)
    levels = range(len(EX1_HIST))
    mean = sum(i * h for i, h in zip(levels, EX1_HIST)) / sum(EX1_HIST)
    if a == T:
        return Check(True, f"T = {T}: sigma_B^2 = {sb[T]:.3f} is the largest (next: {sb[T + 1]:.3f} at "
                           f"T = {T + 1}, {sb[T - 1]:.3f} at T = {T - 1}).")
    if not float(a).is_integer():
        return Check(False, f"T is a grey level, an integer 0..{len(EX1_HIST) - 2} (the last background "
                            f"level); got {a:g}.")
    a = int(a)
    if a == T + 1:
        return Check(False, f"{a} is the first *foreground* level; the toolkit's T is the last background "
                            f"level (foreground i > T), so T = {T}. (sigma_B^2 at {a} is {sb[a]:.3f}, "
                            f"just below {sb[T]:.3f}: check your arithmetic there too.)")
    if a == round(mean) or a == math.floor(mean):
        return Check(False, f"{a} is the mean grey level ({mean:.2f}) rounded: Otsu maximises the "
                            "between-class variance w0 w1 (mu0 - mu1)^2, it is not the mean.")
    if 0 <= a < len(sb):
        return Check(False, f"at T = {a}, sigma_B^2 = w0 w1 (mu0 - mu1)^2 = {sb[a]:.3f}, but another T "
                            "gives more; compute it for every T from 0 to 8.")
    return Check(False, f"T must lie in 0..{len(sb) - 1} (foreground i > T must not be empty).")


def check_4_2(answer) -> Check:
    """Exercise 2: needle angle (deg) of the line from EX2_ENTRY to EX2_TIP, SPEC convention.

    Reference by hand: ``atan2(252, -300) = 139.97`` deg (already in [0, 180)).
    """
    if not_answered(answer):
        return Check(False, "no answer yet: set answer_2 to the needle angle in degrees, "
                            "atan2(dy, dx) mod 180 with y down.")
    try:
        a = float(answer)
    except (TypeError, ValueError):
        return Check(False, f"the angle should be a number of degrees, got {answer!r}.")
    if not math.isfinite(a):
        return Check(False, f"{a} is not a finite number.")
    dx, dy = EX2_TIP[0] - EX2_ENTRY[0], EX2_TIP[1] - EX2_ENTRY[1]
    ref = math.degrees(math.atan2(dy, dx)) % 180.0
    tol = 0.05
    if abs(a - ref) <= tol:
        return Check(True, f"angle = atan2({dy:g}, {dx:g}) = {ref:.2f} deg: a needle entering on the "
                           "right and going down to the left, between 90 and 180 deg.")
    cand = {
        "y_up": (math.degrees(math.atan2(-dy, dx)) % 180.0,
                 "you flipped y (rows grow downward in an image: dy = y_tip - y_entry = +252)"),
        "no_mod": (math.degrees(math.atan2(-dy, -dx)),
                   "you took the direction tip -> entry and did not reduce it modulo 180"),
        "swapped": (math.degrees(math.atan2(dx, dy)) % 180.0, "you swapped dx and dy: atan2 takes (dy, dx)"),
        "atan": (math.degrees(math.atan(dy / dx)),
                 "atan(dy/dx) loses the quadrant: add 180 to bring it into [0, 180)"),
        "rad": (math.atan2(dy, dx), "that is radians: give degrees"),
    }
    for value, why in cand.values():
        if abs(a - value) <= tol:
            return Check(False, f"{a:g}: {why}; the angle is {ref:.2f} deg.")
    return check_number(a, ref, abs_tol=tol, what="the needle angle", unit="deg",
                        hint="dx = x_tip - x_entry, dy = y_tip - y_entry (y down), angle = atan2(dy, dx) mod 180.")


EX3_CHOICES = {
    "a": "The entropy-tuned threshold was clipped at 255, so the binary image was empty.",
    "b": "The initial orientation alpha = 135 deg enhances lines at 45 deg; the needle at 8 deg is "
         "37 deg away, outside the filter's orientation tuning, so at alpha it hardly responds and "
         "the first RANSAC line follows speckle; eq. (13) then starts from a wrong slope.",
    "c": "Eq. (13) as printed is wrong for needles entering on the left.",
    "d": "RANSAC is random and the seed was unlucky; another seed would find the needle.",
}


def check_4_3(answer) -> Check:
    """Exercise 3 (multiple choice, one letter): why the quadrant method fails on agar_L08_01.png."""
    why = {
        "a": "the tuned threshold is clipped only when alpha x T_otsu > 255; at alpha = 135 it is about "
             "221 here, and the binary image at alpha is not empty: RANSAC fitted a line in it (left panel).",
        "c": "for alpha = 135 (left entry) the printed eq. (13) is right, theta = 90 + atan m; it is "
             "wrong for alpha = 225 (SPEC erratum 8).",
        "d": "the localizer seeds RANSAC (rng=0) and draws hundreds of hypotheses; the line it fits "
             "is the dominant structure of the binary image at alpha, and the needle is not in it.",
    }
    right = ("the quadrant method assumes the needle within ~20 deg of 45 or 135 deg. The "
             "automatic search scans every orientation and finds the 8 deg needle.")
    return check_choice(answer, "b", why, right, name="answer_3")