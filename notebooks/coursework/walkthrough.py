"""Thin plotting helpers for the step-by-step cells of notebooks 3 and 4.

The notebooks run the algorithm themselves, one public stage function per
cell (:func:`needleloc.preprocess.prepare`,
:func:`needleloc.hypotheses.find_hypotheses`, :func:`needleloc.axis.gabor_stage`,
:func:`needleloc.axis.fit_axis`, :func:`needleloc.axis.refine_axis`,
:func:`needleloc.tip.estimate_tip`, :func:`needleloc.locate.decide`, and the
source's building blocks in :mod:`needleloc.gabor`, :mod:`needleloc.threshold`,
:mod:`needleloc.ransac`, :mod:`needleloc.roi`, :mod:`needleloc.tipmap`). The
functions here only *draw* what a cell computed; none of them computes a step.

Conventions (C1 of docs/errata.md): images are indexed ``[y, x]``, points are
``[x, y]`` px with ``y`` down. Every function returns a
:class:`matplotlib.figure.Figure` (shown when it is a cell's value).
"""

from __future__ import annotations

import numpy as np

from coursework.gabor import new_figure

__all__ = ["show", "show_kernel", "show_candidates", "show_histogram", "show_fit", "show_roi",
           "show_tip_map", "show_result", "result_errors"]


def _panels(n, width=4.2, height=3.4):
    fig = new_figure(figsize=(width * n, height), layout="constrained")
    axs = fig.subplots(1, n, squeeze=False)[0]
    return fig, axs


def _rgb(bgr):
    return np.asarray(bgr)[..., ::-1]


def show(*images, titles=(), cmap: str = "gray", suptitle: str = ""):
    """One panel per image (2-D arrays in ``cmap``; 3-channel arrays as BGR colour).

    Parameters
    ----------
    *images : 2-D or (H, W, 3) arrays
    titles : sequence of str
        One per image (missing ones are left empty).
    cmap : str
        Colour map of the 2-D images (uint8 images are shown on 0..255).
    suptitle : str
    """
    if not images:
        raise ValueError("give at least one image")
    fig, axs = _panels(len(images))
    for i, (ax, im) in enumerate(zip(axs, images)):
        a = np.asarray(im)
        if a.ndim == 3:
            ax.imshow(_rgb(a))
        else:
            kw = dict(vmin=0, vmax=255) if a.dtype == np.uint8 else {}
            ax.imshow(a, cmap=cmap, **kw)
        ax.set_title(titles[i] if i < len(titles) else "", fontsize=11)
        ax.set_axis_off()
    if suptitle:
        fig.suptitle(suptitle, fontsize=12)
    return fig


def show_kernel(kernel, *, title: str = "Im{g}"):
    """A kernel as an image (diverging colours, 0 in white) and its centre row and column."""
    k = np.asarray(kernel, dtype=float)
    fig, (a0, a1) = _panels(2)
    m = float(np.abs(k).max()) or 1.0
    im = a0.imshow(k, cmap="RdBu_r", vmin=-m, vmax=m)
    fig.colorbar(im, ax=a0, shrink=0.8)
    a0.set_title(f"{title}, {k.shape[1]} x {k.shape[0]} px", fontsize=11)
    r = k.shape[0] // 2
    t = np.arange(k.shape[1]) - r
    a1.plot(t, k[r], label="centre row (along x)")
    a1.plot(t, k[:, k.shape[1] // 2], label="centre column (along y)")
    a1.axhline(0, color="0.6", lw=0.8)
    a1.set_xlabel("offset (px)")
    a1.legend(fontsize=9)
    a1.set_title("profiles through the centre", fontsize=11)
    return fig


def show_candidates(frame, hyp, k: int = 5):
    """The prepared frame with the ``k`` most probable line candidates, numbered by rank."""
    fig, (ax,) = _panels(1, width=6.4, height=4.8)
    ax.imshow(frame.filled, cmap="gray", vmin=0, vmax=255)
    for rank, i in enumerate(hyp.ranked()[:k], 1):
        c = hyp.candidates[i]
        p = float(hyp.probabilities[i])
        ax.plot([c.start[0], c.end[0]], [c.start[1], c.end[1]], lw=2.5 if rank == 1 else 1.2,
                color="lime" if rank == 1 else "orange")
        ax.annotate(f"{rank}: p = {p:.2f}", c.end, color="yellow", fontsize=9,
                    textcoords="offset points", xytext=(4, 4))
    ax.set_title(f"{len(hyp.candidates)} line candidates; the best one in green", fontsize=11)
    ax.set_axis_off()
    return fig


def show_histogram(img, marks: dict, *, title: str = "grey-level histogram"):
    """Histogram of a uint8 image with vertical lines at the thresholds in ``marks`` (name -> level)."""
    a = np.asarray(img)
    fig, (ax,) = _panels(1, width=6.4, height=3.2)
    h = np.bincount(a.ravel(), minlength=256)
    ax.bar(np.arange(256), h, width=1.0, color="0.4")
    ax.set_yscale("log")
    for (name, t), color in zip(marks.items(), ("tab:blue", "tab:red", "tab:green", "tab:purple")):
        ax.axvline(t, color=color, lw=1.5, label=f"{name} = {t:.1f}")
    ax.set_xlim(0, 256)
    ax.set_xlabel("grey level")
    ax.set_ylabel("pixels (log)")
    ax.legend(fontsize=9)
    ax.set_title(title, fontsize=11)
    return fig


def show_fit(image, points, fit, *, title: str = ""):
    """White pixels (grey), RANSAC inliers (yellow) and the fitted line (green) over ``image``."""
    fig, (ax,) = _panels(1, width=6.4, height=4.8)
    ax.imshow(image, cmap="gray", vmin=0, vmax=255)
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(pts):
        step = max(1, len(pts) // 4000)
        ax.plot(pts[::step, 0], pts[::step, 1], ",", color="0.75")
        if fit is not None and len(fit.inliers) == len(pts):
            q = pts[fit.inliers]
            ax.plot(q[::step, 0], q[::step, 1], ",", color="yellow")
    if fit is not None:
        a, b = fit.extent
        ends = np.array([fit.point + a * fit.direction, fit.point + b * fit.direction])
        ax.plot(ends[:, 0], ends[:, 1], color="lime", lw=1.5)
    h, w = np.asarray(image).shape[:2]
    ax.set_xlim(0, w - 1)
    ax.set_ylim(h - 1, 0)
    ax.set_title(title, fontsize=11)
    ax.set_axis_off()
    return fig


def show_roi(image, corners, p1=None, p2=None, *, title: str = "ROI of eq. (20)"):
    """A quadrilateral (``corners`` (4, 2) px) and optionally the segment ``p1``-``p2`` over ``image``."""
    fig, (ax,) = _panels(1, width=6.4, height=4.8)
    ax.imshow(image, cmap="gray", vmin=0, vmax=255)
    c = np.vstack([np.asarray(corners, float), np.asarray(corners, float)[:1]])
    ax.plot(c[:, 0], c[:, 1], color="orange", lw=1.5)
    if p1 is not None and p2 is not None:
        ax.plot([p1[0], p2[0]], [p1[1], p2[1]], color="lime", lw=1.5)
    ax.set_title(title, fontsize=11)
    ax.set_axis_off()
    return fig


def show_tip_map(binary, tip_map, *, title: str = ""):
    """The binarized ROI strip and the tip probability ``P(T|+)`` (eq. 32) with its argmax (eq. 33)."""
    fig = new_figure(figsize=(9.0, 4.0), layout="constrained")
    a0, a1 = fig.subplots(2, 1)
    a0.imshow(binary, cmap="gray", aspect="auto")
    a0.set_title("binarized ROI, columns along the axis from the entry", fontsize=11)
    im = a1.imshow(tip_map.prob, cmap="magma", aspect="auto")
    a1.plot(tip_map.col, tip_map.row, "c+", ms=14, mew=2)
    fig.colorbar(im, ax=a1, shrink=0.8)
    a1.set_title(title or f"P(T|+) (eq. 32); argmax (eq. 33) at column {tip_map.col}", fontsize=11)
    for a in (a0, a1):
        a.set_yticks([])
    return fig


def result_errors(result, truth, pixel_mm: float | None = None) -> dict:
    """Angle error (deg, modulo 180) and tip error (px, and mm with a pixel size) of a result.

    Returns a dict with ``found``, ``angle_error_deg``, ``tip_error_px`` and
    ``tip_error_mm`` (None where not defined).
    """
    from needleloc.evaluate import angle_error_deg

    out = dict(found=bool(result.found), angle_error_deg=None, tip_error_px=None, tip_error_mm=None)
    if result.found and truth is not None and getattr(truth, "tip", None) is not None:
        out["angle_error_deg"] = float(angle_error_deg(result.angle_deg, truth.angle_deg))
        e = float(np.hypot(*(np.asarray(result.tip, float) - np.asarray(truth.tip, float))))
        out["tip_error_px"] = e
        px = pixel_mm if pixel_mm is not None else result.pixel_mm
        out["tip_error_mm"] = None if px is None else e * float(px)
    return out


def show_result(image, result, truth=None, *, pixel_mm: float | None = None):
    """The localizer's overlay (:func:`needleloc.overlay.draw_overlay`) with its caption below."""
    from needleloc.overlay import draw_overlay

    ov = draw_overlay(image, result, truth=truth, pixel_mm=pixel_mm)
    fig, (ax,) = _panels(1, width=6.4, height=5.4)
    ax.imshow(_rgb(ov))
    ax.set_title("result (caption below the frame)", fontsize=11)
    ax.set_axis_off()
    return fig
