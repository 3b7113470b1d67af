"""Teaching helpers for notebook 4, *Needle localization step by step* (thesis sections 4.2-4.4).

The localizer (:func:`needleloc.locate.locate`) runs six stages, each with a
typed result (``return_intermediates=True`` keeps them all in a
:class:`needleloc.locate.Stages`): ``prepare`` (grey frame, imaging region),
``candidates`` (line candidates scored as needles), ``gabor`` (Gabor filter,
median and thresholds on a strip along the best candidate), ``ransac``
(binarization and the RANSAC axis), ``tip`` (the tip probability map) and
``score`` (the decision).

Figures (each reproduces one of the source where it says so):

* angle estimation: :func:`candidates_figure` and :func:`candidates_table`
  (the toolkit's line candidates and their probabilities, not in the
  source), :func:`quadrant_figure` (Fig. 12, the source's quadrant method),
  :func:`eq13_table` (eq. 13 as printed vs corrected, errata E8);
* binarization: :func:`binarization_figure` (Fig. 14), :func:`entropy_table`
  and :func:`entropy_figure` (eqs. 21-26, Fig. 16);
* ROI and tip: :func:`roi_figure` (eq. 20, Fig. 15), :func:`tip_steps_figure`
  (Fig. 19), :func:`tip_map_3d_figure` (Figs. 17, 18, 20);
* the result on every sample against the truth: :func:`evaluation`,
  :func:`overlay_grid`;
* the stage explorer (:func:`render_stage`, :func:`make_stage_explorer`);
* exercise checkers :func:`check_4_1` (write the entropy-tuned threshold of
  eqs. 21-26), :func:`check_4_2` (angle of a line in image coordinates),
  :func:`check_4_3` (measure the threshold's effect with
  :func:`needleloc.evaluate.evaluate`).

The localizer filters and thresholds a *strip* along its chosen candidate,
not the whole frame. Where a figure shows a whole-frame image as the source
does (the Gabor response, its 7 x 7 median, a threshold over the frame), it is
computed here with the library's public functions
(:func:`needleloc.gabor.gabor_filter`, :func:`needleloc.threshold.median7`) on
the prepared frame, at the angle, width and wavelength the localizer used,
and scaled to the axis stage's grey levels, so that the localizer's
thresholds apply to it (:func:`whole_frame`); the strip's own results are
mapped back onto the frame (:func:`strip_to_image`).

Conventions (C1 of docs/errata.md): ``x`` = column, ``y`` = row (downward); points
``(x, y)`` px; ``angle_deg = atan2(dy, dx) mod 180``; Gabor ``theta = angle_deg + 90``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from needleloc import angle as _angle
from needleloc import evaluate as _evaluate
from needleloc import gabor as _gabor
from needleloc import roi as _roi
from needleloc import threshold as _thr
from needleloc.evidence import CandidateEvidence
from needleloc.locate import locate
from needleloc.overlay import draw_overlay
from needleloc.settings import DEFAULT_SETTINGS, LocalizerSettings
from coursework.gabor import (PIXEL_MM, SAMPLES, TRUTH, _display, load_sample,
                                      new_figure, sample_names)
from coursework import Check, Explorer, not_answered

__all__ = [
    "localize", "settings_for", "quadrant", "WholeFrame", "whole_frame", "band_medians",
    "strip_to_image", "candidates_figure", "candidates_table", "quadrant_figure", "eq13_table",
    "binarization_figure", "entropy_table", "entropy_figure", "roi_figure", "tip_geometry",
    "tip_point", "tip_binary_at", "tip_steps_figure", "tip_error_table", "tip_map_image", "tip_map_3d",
    "tip_map_3d_figure", "evaluation", "overlay_grid",
    "failure_figure", "STAGES", "render_stage", "make_stage_explorer", "ex1_images",
    "EX1_IMAGES", "EX2_ENTRY", "EX2_TIP", "EX3_KINDS", "check_4_1", "check_4_2", "check_4_3",
]

THRESHOLD_KINDS = ("tuned", "otsu", "mean")


# --------------------------------------------------------------------------- cached runs

def settings_for(threshold_kind: str = "tuned") -> LocalizerSettings:
    """The default settings with the axis stage's threshold ``threshold_kind`` tried first."""
    if threshold_kind not in THRESHOLD_KINDS:
        raise ValueError(f"threshold_kind must be one of {THRESHOLD_KINDS}, got {threshold_kind!r}")
    return replace(DEFAULT_SETTINGS, threshold=replace(DEFAULT_SETTINGS.threshold, kind=threshold_kind))


@functools.lru_cache(maxsize=96)
def localize(name: str, threshold_kind: str = "tuned", entry: str | None = None):
    """:func:`needleloc.locate.locate` on one sample, with intermediates (cached).

    Parameters
    ----------
    name : str
        Sample image (``data/samples``).
    threshold_kind : {"tuned", "otsu", "mean"}
        Axis-stage threshold tried first (eq. 26, Otsu, or their mean); when it
        keeps too little of the shaft the localizer tries the others
        (:class:`needleloc.settings.ThresholdSettings`).
    entry : {None, "left", "right"}
        None: no hint; "left"/"right": the entry-side hint (the candidates'
        angles are limited to (0, 90) or (90, 180) deg).

    Returns
    -------
    Localization
        With ``intermediates`` (a :class:`needleloc.locate.Stages`; ``rng=0``,
        deterministic).
    """
    settings = settings_for(threshold_kind)
    img, _ = load_sample(name)
    return locate(img, pixel_mm=PIXEL_MM, entry=entry, settings=settings, return_intermediates=True)


@functools.lru_cache(maxsize=32)
def quadrant(name: str, entry: str, refine_iterations: int = 1):
    """:func:`needleloc.angle.quadrant_angle` on one sample (cached)."""
    img, _ = load_sample(name)
    return _angle.quadrant_angle(img, entry, pixel_mm=PIXEL_MM, refine_iterations=refine_iterations)


@functools.lru_cache(maxsize=8)
def _quadrant_pre(name: str):
    """The quadrant method's preprocessed frame (:func:`needleloc.angle.suppress_horizontal`)."""
    img, _ = load_sample(name)
    return _angle.suppress_horizontal(img, _angle.estimate_support(img))


def _entry_of(t) -> str:
    return "left" if t.angle_deg < 90 else "right"


def _off(ax):
    ax.set_xticks([])
    ax.set_yticks([])


def _line(ax, pts, **kw):
    pts = np.asarray(pts, float)
    ax.plot(pts[:, 0], pts[:, 1], **kw)


def _closed(ax, poly, **kw):
    poly = np.asarray(poly, float)
    _line(ax, np.vstack([poly, poly[:1]]), **kw)


def _rgb(bgr):
    return np.ascontiguousarray(np.asarray(bgr)[..., ::-1])


# --------------------------------------------------------------------------- the stages on the frame

def strip_to_image(strip, arr, shape, *, row0: int = 0, col0: int = 0, fill: float = 0.0) -> np.ndarray:
    """An array on a strip's grid (:class:`needleloc.roi.Strip`) drawn onto the image grid.

    ``arr[r, c]`` is the strip position ``(row0 + r, col0 + c)``; every image
    pixel takes the value of the nearest strip position (``cv2.warpAffine``
    with the strip -> image matrix), ``fill`` outside the strip.

    Returns
    -------
    ndarray, shape ``shape`` (``arr``'s dtype; bool as uint8 0/1)
    """
    a = np.asarray(arr)
    if a.dtype == bool:
        a = a.astype(np.uint8)
    if a.dtype not in (np.uint8, np.float32):
        a = a.astype(np.float32)
    m = np.array(strip.matrix, dtype=np.float64)
    m[:, 2] += m[:, 0] * col0 + m[:, 1] * row0
    h, w = int(shape[0]), int(shape[1])
    return cv2.warpAffine(np.ascontiguousarray(a), m, (w, h), flags=cv2.INTER_NEAREST,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=float(fill))


def _band_slices(gab):
    """Rows and columns of the axis stage's strip whose 7 x 7 medians give the thresholds."""
    kr = int(math.ceil(3 * gab.sigma))
    h, w = gab.u8.shape
    return slice(kr, h - kr), slice(gab.strip.pad, w - gab.strip.pad)


def band_medians(gab, settings: LocalizerSettings = DEFAULT_SETTINGS) -> np.ndarray:
    """The 7 x 7 medians of the band around the candidate whose histogram gives the thresholds.

    As in :func:`needleloc.axis.gabor_stage`: the exact medians of the
    strip's band rows on a ``settings.threshold.median_grid_step`` pixel grid
    (:func:`needleloc.threshold.median7_grid`);
    ``needleloc.threshold.thresholds(band_medians(gab))`` is ``gab.thresholds``.
    """
    rows, cols = _band_slices(gab)
    return _thr.median7_grid(np.ascontiguousarray(gab.u8[rows, cols]),
                             int(settings.threshold.median_grid_step))


def _band_polygon(gab) -> np.ndarray:
    """Corners ``[x, y]`` px of the band (the strip rows and columns of :func:`band_medians`)."""
    rows, cols = _band_slices(gab)
    r = [rows.start, rows.start, rows.stop - 1, rows.stop - 1]
    c = [cols.start, cols.stop - 1, cols.stop - 1, cols.start]
    return gab.strip.to_image(r, c)


@dataclass(frozen=True, eq=False)
class WholeFrame:
    """The axis stage's Gabor filter and median over the whole prepared frame (for figures).

    Attributes
    ----------
    theta_deg, sigma, lambd : float
        Orientation, width and wavelength of the localizer's Gabor stage.
    response : ndarray float32
        Eq. (12) on the prepared (filled) frame.
    u8 : ndarray uint8
        Its positive part on the axis stage's grey scale
        (``clip(response x u8_scale)``, saturated at 255 where the frame
        responds more than the strip's maximum).
    median : ndarray uint8
        7 x 7 median of ``u8`` (:func:`needleloc.threshold.median7`).
    thresholds : Thresholds
        The localizer's thresholds (from the band's medians, :func:`band_medians`).
    band : ndarray (4, 2)
        Corners of that band on the frame (px).
    band_medians : ndarray uint8
        The band's medians themselves.
    """

    theta_deg: float
    sigma: float
    lambd: float
    response: np.ndarray
    u8: np.ndarray
    median: np.ndarray
    thresholds: object
    band: np.ndarray
    band_medians: np.ndarray


@functools.lru_cache(maxsize=16)
def whole_frame(name: str, threshold_kind: str = "tuned") -> WholeFrame | None:
    """:class:`WholeFrame` of :func:`localize` ``(name, threshold_kind)`` (cached).

    None when the frame ended before the Gabor stage (no line candidate).
    """
    res = localize(name, threshold_kind)
    S = res.intermediates
    gab = S.gabor
    if gab is None:
        return None
    resp = _gabor.gabor_filter(S.frame.filled, gab.theta_deg, gab.sigma, gab.lambd, method="fft")
    u8 = cv2.convertScaleAbs(np.maximum(resp, 0.0), alpha=gab.u8_scale)
    return WholeFrame(theta_deg=gab.theta_deg, sigma=gab.sigma, lambd=gab.lambd, response=resp, u8=u8,
                      median=_thr.median7(u8), thresholds=gab.thresholds, band=_band_polygon(gab),
                      band_medians=band_medians(gab, settings_for(threshold_kind)))


def _white(med, T) -> float:
    return float((np.asarray(med) > T).mean()) if np.size(med) else 0.0


# --------------------------------------------------------------------------- angle

def _region_outline(ax, frame, **kw):
    """The imaging region's outline (nothing when it is the whole frame)."""
    poly = frame.region.polygon
    if poly is not None:
        _closed(ax, poly, **kw)
    return frame.region.kind


def candidates_table(name: str = "water_L45_01.png"):
    """The line candidates of one sample (:func:`needleloc.hypotheses.find_hypotheses`), best first.

    Returns
    -------
    pandas.DataFrame
        One row per candidate, by decreasing probability: ``rank``,
        ``angle_deg``, ``length_mm``, ``probability`` (of being the needle;
        the rest, ``1 - sum``, is "no needle"), ``not_scored`` (why a candidate
        is not scored: ``too short``, ``too steep``, ``crosses the region``, ``no ridge``;
        empty when it is), ``start``/``end`` (px) and its
        evidence, one column per feature of
        :class:`needleloc.evidence.CandidateEvidence` (dimensionless, NaN for a
        candidate not measured; e.g.
        ``contrast_min`` ridge not step, ``tip_drop`` the line stops inside
        the image, ``straightness``, ``clutter_above`` parallel lines).
    """
    import dataclasses

    import pandas as pd

    hyp = localize(name).intermediates.hypotheses
    rows = []
    if hyp is not None:
        for rank, i in enumerate(hyp.ranked(), start=1):
            c, e = hyp.candidates[i], hyp.evidence[i]
            row = dict(rank=rank, angle_deg=round(float(c.angle_deg), 2),
                       length_mm=round(c.length_px * PIXEL_MM, 1),
                       probability=round(float(hyp.probabilities[i]), 3),
                       not_scored=hyp.eligible[i] if hyp.eligible else "",
                       start=tuple(np.round(c.start, 1).tolist()), end=tuple(np.round(c.end, 1).tolist()))
            row.update({f.name: (float("nan") if e is None else round(float(getattr(e, f.name)), 3))
                        for f in dataclasses.fields(CandidateEvidence)})
            rows.append(row)
    return pd.DataFrame(rows, columns=None if rows else ["rank", "angle_deg", "length_mm", "probability",
                                                          "start", "end"])


def candidates_figure(name: str = "water_L45_01.png"):
    """The line candidates of the localizer on one frame and their probabilities.

    Left: the frame with the imaging region's outline (cyan, when it is not
    the whole frame) and every candidate segment of
    :func:`needleloc.hypotheses.find_hypotheses`, numbered by rank and
    coloured by its probability of being the needle (the best one thick);
    truth dashed magenta. Right: the probabilities by rank, the remaining
    "no needle" probability (grey) and the decision threshold. Not in the
    source (which needs the entry side, Fig. 12): this is what the toolkit
    does instead of one angle estimate.
    """
    from matplotlib import colormaps

    img, t = load_sample(name)
    res = localize(name)
    S = res.intermediates
    hyp = S.hypotheses
    fig = new_figure(figsize=(12, 4), layout="constrained")
    a0, a1 = fig.subplots(1, 2, width_ratios=[1.25, 1])
    a0.imshow(img, cmap="gray", vmin=0, vmax=255)
    kind = _region_outline(a0, S.frame, color="c", lw=1)
    if t.needle:
        _line(a0, [t.entry, t.tip], color="m", lw=0.8, ls="--")
    cmap = colormaps["plasma"]
    n = 0 if hyp is None else len(hyp.candidates)
    order = [] if hyp is None else hyp.ranked()
    best = None if hyp is None else hyp.best_index
    for rank, i in enumerate(order, start=1):
        c, p = hyp.candidates[i], float(hyp.probabilities[i])
        _line(a0, [c.start, c.end], color=cmap(0.15 + 0.8 * p), lw=3.0 if i == best else 1.2)
        a0.annotate(str(rank), c.end, color=cmap(0.15 + 0.8 * p), fontsize=8,
                    textcoords="offset points", xytext=(3, 3))
    h, w = img.shape
    a0.set_xlim(0, w - 1)
    a0.set_ylim(h - 1, 0)
    where = "imaging region: the whole frame" if kind == "full" else f"imaging region ({kind}) in cyan"
    a0.set_title(f"{name}: {n} line candidate(s), numbered by rank; {where}", fontsize=11)
    _off(a0)
    probs = [float(hyp.probabilities[i]) for i in order]
    none = max(0.0, 1.0 - sum(probs))
    x = np.arange(1, n + 2)
    a1.bar(x[:n], probs, color=[cmap(0.15 + 0.8 * p) for p in probs])
    a1.bar([n + 1], [none], color="0.6")
    thr = DEFAULT_SETTINGS.score.threshold
    a1.axhline(thr, color="k", ls="--", lw=1, label=f"found if the best p >= {thr:g}")
    labels = [f"{r}\n{hyp.candidates[i].angle_deg:.0f}" for r, i in enumerate(order, start=1)] + ["none"]
    a1.set_xticks(x, labels, fontsize=7)
    a1.set_ylim(0, 1.05)
    a1.set_xlabel("candidate rank / angle (deg)" + (f"; truth {t.angle_deg:.0f} deg" if t.needle
                                                   else "; no needle in this image"))
    a1.set_ylabel("probability of being the needle")
    a1.legend(fontsize=8, loc="upper right")
    state = (f"found at {res.angle_deg:.1f} deg, score {res.score:.2f}" if res.found
             else f"not found: {res.reason}")
    a1.set_title(f"Candidate scores (evidence -> probability): {state}", fontsize=11)
    return fig


def quadrant_figure(names=("agar_gelatin_R138_01.png", "agar_L35_01.png")):
    """Reproduces Fig. 12: the quadrant method, one row per image.

    Columns: (a) raw image; (b) Gabor at the initial orientation alpha (135 for
    a left entry, 225 for a right one) on the quadrant method's preprocessed
    frame; (c) the binarized response and the first RANSAC line (slope m);
    (d) Gabor at the quadrant method's final theta (corrected eq. 13, then one
    more Gabor + RANSAC pass); (e) its final line (cyan, dashed) and the
    localizer's axis, ROI and tip with the same entry-side hint.
    """
    fig = new_figure(figsize=(14, 2.9 * len(names)), layout="constrained")
    axs = np.atleast_2d(fig.subplots(len(names), 5))
    s, lam = _gabor.resolve_params(pixel_mm=PIXEL_MM)
    for row, nm in zip(axs, names):
        img, t = load_sample(nm)
        ent = _entry_of(t)
        q0 = quadrant(nm, ent, 0)
        q1 = quadrant(nm, ent, 1)
        res = localize(nm, "tuned", ent)
        pre = _quadrant_pre(nm)
        g_alpha = np.maximum(_gabor.gabor_filter(pre, q0.alpha_deg, s, lam, method="fft"), 0)
        row[0].imshow(_display(img, 2), cmap="gray")
        row[0].set_title(f"raw: {nm}", fontsize=11)
        row[1].imshow(_display(g_alpha, 2), cmap="gray")
        row[1].set_title(f"Gabor at alpha = {q0.alpha_deg:.0f} deg ({ent} entry)", fontsize=11)
        row[2].imshow(q0.binary, cmap="gray")
        if q0.fit is not None:
            _line(row[2], q0.fit.endpoints(), color="lime", lw=1.5)
        row[2].set_title(f"RANSAC at alpha: m = {q0.slope:.3f}", fontsize=11)
        if q1.theta_deg is not None:
            g_theta = np.maximum(_gabor.gabor_filter(pre, q1.theta_deg, s, lam, method="fft"), 0)
            row[3].imshow(_display(g_theta, 2), cmap="gray")
            row[3].set_title(f"Gabor at theta = {q1.theta_deg:.2f} deg\n(eq. 13 corrected, refined)",
                             fontsize=11)
        else:
            row[3].imshow(_display(img, 2), cmap="gray")
            row[3].set_title("the quadrant method found no line", fontsize=11)
        row[4].imshow(_rgb(draw_overlay(img, res, truth=t, legend=False)))
        if q1.fit is not None:
            _line(row[4], q1.fit.endpoints(), color="c", lw=1, ls="--")
        quad = "none" if q1.angle_deg is None else f"{q1.angle_deg:.2f}"
        loc = f"{res.angle_deg:.2f}" if res.found else "not found"
        row[4].set_title(f"quadrant {quad} deg (cyan dashed),\nlocalizer {loc} deg (truth {t.angle_deg:.0f})",
                         fontsize=11)
        h, w = img.shape
        row[4].set_xlim(0, w - 1)
        row[4].set_ylim(h - 1, 0)
        for ax in row:
            _off(ax)
    fig.suptitle("Reproduces Fig. 12 of the source: needle angle by the quadrant method "
                 "(Gabor at alpha, RANSAC, eq. 13 corrected, Gabor at theta, RANSAC)")
    return fig


def eq13_table(names=None):
    """Eq. (13) as printed vs corrected on the sample needles (errata E8).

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

def _frame_limits(ax, shape):
    h, w = shape
    ax.set_xlim(0, w - 1)
    ax.set_ylim(h - 1, 0)


def binarization_figure(name: str = "agar_L35_01.png"):
    """Reproduces Fig. 14: raw -> Gabor -> median -> Otsu -> tuned + morphology -> RANSAC -> ROI.

    Panels (a) raw, (b) Gabor at the localizer's theta (positive part, whole
    frame, :func:`whole_frame`) with the band around the chosen candidate
    (orange) whose histogram gives the thresholds, (c) its 7 x 7 median,
    (d) Otsu's threshold over the frame, (e) what the localizer binarizes: the
    band at its threshold (the tuned one, or the mean or Otsu when the tuned
    one keeps too little) with the line erosion and 3 x 3 dilation, (f) RANSAC
    points and axis, (g) the ROI of eq. (20) (N = 2 needle thicknesses; the
    source's Fig. 14 used N = 6), (h) the binarized ROI of the tip stage.
    """
    img, t = load_sample(name)
    res = localize(name)
    S = res.intermediates
    wf = whole_frame(name)
    fig = new_figure(figsize=(13, 5.8), layout="constrained")
    axs = fig.subplots(2, 4).ravel()
    axs[0].imshow(img, cmap="gray")
    axs[0].set_title(f"(a) raw {name}", fontsize=11)
    if wf is not None:
        thr = wf.thresholds
        axs[1].imshow(wf.u8, cmap="gray")
        _closed(axs[1], wf.band, color="orange", lw=0.8)
        axs[1].set_title(f"(b) Gabor, theta = {wf.theta_deg:.1f} deg; band (orange)", fontsize=11)
        axs[2].imshow(wf.median, cmap="gray")
        axs[2].set_title("(c) median 7 x 7 (uint8)", fontsize=11)
        axs[3].imshow(wf.median > thr.otsu, cmap="gray")
        axs[3].set_title(f"(d) Otsu, T = {thr.otsu:.0f} ({_white(wf.band_medians, thr.otsu):.1%} of "
                         "the band white)", fontsize=11)
    ax_fit, tip = S.axis, S.tip
    if ax_fit is not None:
        b_img = strip_to_image(ax_fit.gabor.strip, ax_fit.binary, img.shape)
        axs[4].imshow(b_img, cmap="gray")
        kind = ax_fit.threshold_kind
        axs[4].set_title(f"(e) in the band: {kind} T = {ax_fit.threshold:.0f} + erosion/dilation", fontsize=11)
        axs[5].imshow(b_img, cmap="gray")
        pts = ax_fit.points
        inl = pts[ax_fit.line.inliers] if len(pts) else pts
        if len(pts):
            axs[5].plot(pts[:, 0], pts[:, 1], ",", color="r")
            axs[5].plot(inl[:, 0], inl[:, 1], ",", color="c")
        _line(axs[5], [ax_fit.start, ax_fit.end], color="lime", lw=1.5)
        axs[5].set_title(f"(f) RANSAC: {len(inl)} of {len(pts)} points inliers", fontsize=11)
    axs[6].imshow(img, cmap="gray")
    if res.roi is not None:
        _closed(axs[6], res.roi, color="orange", lw=1)
    axs[6].set_title("(g) ROI of eq. (20)", fontsize=11)
    if tip is not None:
        st = tip.strip
        axs[7].imshow(strip_to_image(st, tip.binary, img.shape, row0=st.half - (tip.binary.shape[0] - 1) // 2,
                                     col0=st.pad), cmap="gray")
    axs[7].set_title("(h) binarized ROI (tip stage)", fontsize=11)
    for ax in axs:
        _frame_limits(ax, img.shape)
        _off(ax)
    fig.suptitle("Reproduces Fig. 14 of the source: binarization and axis localization")
    return fig


def entropy_table(names=("agar_L35_01.png", "gelatin_L40_01.png", "water_ethanol_L30_01.png",
                         "agar_gelatin_L28_01.png", "water_L45_01.png", "agar_L20_01.png")):
    """Eqs. (21)-(26) on the median-filtered Gabor response of several samples.

    The histogram is the localizer's: the 7 x 7 medians of the band around
    its chosen candidate (:func:`band_medians`).

    Returns
    -------
    pandas.DataFrame
        ``T_otsu``, ``H`` (eq. 21, bits), ``Hb``, ``Hf`` (eqs. 22-23, nats),
        ``W_ratio`` (eq. 24), ``alpha`` (eq. 25), ``T_tuned`` (eq. 26),
        ``T_mean`` (section 4.4), ``clipped`` (``alpha T_otsu > 255``), the
        white fractions of the band at Otsu and tuned, and ``used``: the
        threshold the axis stage binarized with.
    """
    import pandas as pd

    rows = []
    for nm in names:
        wf = whole_frame(nm)
        if wf is None:
            continue
        th, med = wf.thresholds, wf.band_medians
        ax_fit = localize(nm).intermediates.axis
        rows.append(dict(image=nm, T_otsu=th.otsu, H=round(th.H, 3), Hb=round(th.Hb, 3), Hf=round(th.Hf, 3),
                         Hb_over_Hf=round(th.Hb / th.Hf, 3) if th.Hf else float("nan"),
                         W_ratio=round(th.w_ratio, 4), alpha=round(th.alpha, 3),
                         T_tuned=round(th.tuned, 1), T_mean=round(th.mean, 1), clipped=bool(th.clipped),
                         white_otsu=round(_white(med, th.otsu), 4),
                         white_tuned=round(_white(med, th.tuned), 4),
                         used=None if ax_fit is None else ax_fit.threshold_kind))
    return pd.DataFrame(rows)


def entropy_figure(names=("agar_L35_01.png", "gelatin_L40_01.png", "water_ethanol_L30_01.png",
                          "agar_gelatin_L28_01.png")):
    """Reproduces Fig. 16: entropy-based tuning on different phantoms (one row each).

    Columns: the median-filtered Gabor response (whole frame, the band in
    orange), Otsu's threshold, the tuned threshold (eq. 26) and the mean of
    both (the tip stage's, section 4.4), each applied to the whole frame; the
    titles give the share of the band (the localizer's histogram) that is white.
    """
    fig = new_figure(figsize=(12, 2.5 * len(names)), layout="constrained")
    axs = np.atleast_2d(fig.subplots(len(names), 4))
    for row, nm in zip(axs, names):
        wf = whole_frame(nm)
        for ax in row:
            _off(ax)
        if wf is None:
            row[0].set_title(f"{nm}: no line candidate", fontsize=11)
            continue
        th, med = wf.thresholds, wf.median
        row[0].imshow(_display(med, 2), cmap="gray")
        _closed(row[0], wf.band / 2, color="orange", lw=0.8)
        _frame_limits(row[0], _display(med, 2).shape)
        row[0].set_title(f"{nm}: median of Gabor", fontsize=11)
        for ax, kind in zip(row[1:], ("otsu", "tuned", "mean")):
            T = th.get(kind)
            ax.imshow(_display(med > T, 2), cmap="gray")
            extra = f", alpha = {th.alpha:.2f}" + (" (clipped)" if th.clipped else "") if kind == "tuned" else ""
            ax.set_title(f"{kind}: T = {T:.0f}{extra}, {_white(wf.band_medians, T):.1%} of the band",
                         fontsize=11)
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
    a0.set_title(f"eq. (20) with N = {thickness_px:.0f} px", fontsize=11)
    img, _ = load_sample(name)
    res = localize(name)
    a1.imshow(img, cmap="gray")
    _line(a1, np.vstack([res.roi, res.roi[:1]]), color="orange", lw=1)
    _line(a1, res.axis, color="lime", lw=1)
    a1.set_xlim(0, img.shape[1] - 1)
    a1.set_ylim(img.shape[0] - 1, 0)
    a1.set_title(f"the localizer's ROI on {name} (N = 2 needle thicknesses)", fontsize=11)
    _off(a1)
    fig.suptitle("Reproduces Fig. 15 of the source: needle region of interest coordinates")
    return fig


def _tip_stage(res):
    tip = None if res.intermediates is None else res.intermediates.tip
    if tip is None:
        raise ValueError("this result has no tip stage (the frame ended earlier: "
                         f"{res.reason or 'no intermediates'})")
    return tip


def tip_geometry(res):
    """Image coordinates of the tip map's grid.

    The tip stage resamples the ROI into a strip (``intermediates.tip.strip``)
    whose columns run along the (centred) axis from the ROI's entry side, one
    px per column, and whose rows are offset across it by ``n = (-u_y, u_x)``;
    the tip map ``tip_map.prob`` covers the ROI's rows and columns of it
    (:meth:`needleloc.roi.Strip.to_image`).

    Parameters
    ----------
    res : Localization
        With intermediates and a tip stage.

    Returns
    -------
    (X, Y) : float arrays shaped like ``intermediates.tip.tip_map.prob`` (px).
    """
    tip = _tip_stage(res)
    st = tip.strip
    rows, cols = tip.tip_map.prob.shape
    r, c = np.meshgrid(np.arange(rows) + st.half - (rows - 1) // 2, np.arange(cols) + st.pad, indexing="ij")
    p = st.to_image(r, c)
    return p[..., 0], p[..., 1]


def tip_point(res, col: float, across_px: float | None = None) -> np.ndarray:
    """Image ``[x, y]`` px of a tip-map column (fractional), on the centred axis.

    The localizer places its entry at ``tip.first_column`` this way: along the
    ROI strip's centre row, moved across by ``centre_shift_px`` onto the shaft
    (``across_px=None``); its tip at ``tip.columns[4]`` moved across by
    ``tip_shift_px``, the centring on the shaft just before the tip.
    """
    tip = _tip_stage(res)
    st = tip.strip
    across = tip.centre_shift_px if across_px is None else float(across_px)
    return st.to_image(st.half + across, float(col) + st.pad)


def tip_binary_at(res, kind: str | None = None) -> np.ndarray:
    """The tip stage's binarized ROI strip at the threshold ``kind`` (0/255 uint8).

    As in :func:`needleloc.tip.estimate_tip`: the second Gabor response on the
    ROI strip (positive part on the axis stage's scale), its 7 x 7 median
    thresholded at ``kind`` of the axis stage's thresholds (None: the tip
    stage's own, ``settings.threshold.tip_kind``), a 3 x 3 erosion and
    dilation; ``tip_binary_at(res)`` is ``intermediates.tip.binary``.
    """
    tip = _tip_stage(res)
    gab = res.intermediates.gabor
    kind = DEFAULT_SETTINGS.threshold.tip_kind if kind is None else kind
    T = gab.thresholds.get(kind)
    st = tip.strip
    hb = tip.binary.shape[0]
    r0 = st.half - (hb - 1) // 2
    lo, hi = max(r0 - 3, 0), r0 + hb + 3
    band = cv2.convertScaleAbs(np.maximum(np.nan_to_num(tip.response[lo:hi]), 0.0), alpha=gab.u8_scale)
    b = _thr.median7_binary(band, T)[r0 - lo:r0 - lo + hb, st.pad:st.image.shape[1] - st.pad]
    return _thr.morphology(np.ascontiguousarray(b), angle_deg=None)


def tip_steps_figure(name: str = "agar_L50_01.png"):
    """Reproduces Fig. 19: the tip-estimation steps.

    (a) raw image; (b-c) ROI and insertion angle; (d) Otsu's threshold over
    the whole frame (the median-filtered Gabor response of :func:`whole_frame`);
    (e) the ROI strip binarized at Otsu; (f) the mean of Otsu and tuned over
    the frame; (g) the ROI strip binarized at the mean (what eqs. 27-31 use);
    (h) the tip map P(T|+) (eq. 32) on the strip; (i) the estimated tip
    (eq. 33, then refined to the shaft's half-level crossing) and the truth,
    zoomed. The thresholds are the axis stage's (from the band around the
    candidate). Strips: columns run along the axis from the entry side, rows across it.
    """
    img, t = load_sample(name)
    res = localize(name)
    tip = _tip_stage(res)
    wf = whole_frame(name)
    thr = wf.thresholds
    tip_kind = DEFAULT_SETTINGS.threshold.tip_kind
    fig = new_figure(figsize=(13, 9.5), layout="constrained")
    gs = fig.add_gridspec(4, 3)
    a = fig.add_subplot(gs[0, 0])
    a.imshow(img, cmap="gray")
    a.set_title(f"(a) raw {name}", fontsize=11)
    b = fig.add_subplot(gs[0, 1])
    b.imshow(img, cmap="gray")
    _closed(b, tip.roi, color="orange", lw=1)
    b.set_title(f"(b-c) ROI, angle {res.angle_deg:.2f} deg (theta = {res.theta_deg:.2f})", fontsize=11)
    d = fig.add_subplot(gs[0, 2])
    d.imshow(wf.median > thr.otsu, cmap="gray")
    d.set_title(f"(d) Otsu T = {thr.otsu:.0f} over the frame: {_white(wf.median, thr.otsu):.1%} white",
                fontsize=11)
    f = fig.add_subplot(gs[1, 2])
    f.imshow(wf.median > thr.get(tip_kind), cmap="gray")
    f.set_title(f"(f) {tip_kind} T = {thr.get(tip_kind):.0f} over the frame: "
                f"{_white(wf.median, thr.get(tip_kind)):.1%} white", fontsize=11)
    tm = tip.tip_map
    panels = [(gs[1, 0:2], tip_binary_at(res, "otsu"), "gray", "(e) ROI strip binarized at Otsu"),
              (gs[2, 0:2], tip.binary, "gray", f"(g) ROI strip binarized at {tip_kind} T = {thr.get(tip_kind):.0f}"),
              (gs[3, 0:2], tm.prob, "magma", f"(h) possible tip locations: P(T|+) (eq. 32), argmax at column "
                                             f"{tm.col} (cyan), final tip at {tip.columns[2]:.0f} (lime)")]
    strips = []
    for spec, im, cmap, title in panels:
        ax = fig.add_subplot(spec)
        ax.imshow(im, cmap=cmap, aspect="auto", interpolation="nearest")
        ax.set_title(title + "; columns along the axis from the entry side", fontsize=11)
        strips.append(ax)
    strips[-1].axvline(tm.col, color="c", lw=0.8)
    strips[-1].axvline(tip.columns[2], color="lime", lw=0.8)
    ax_i = fig.add_subplot(gs[2:, 2])
    ax_i.imshow(_rgb(draw_overlay(img, res, truth=t if t.needle else None, legend=False)))
    x0, y0 = tip.tip
    ax_i.set_xlim(x0 - 80, x0 + 80)
    ax_i.set_ylim(y0 + 80, y0 - 80)
    err = (f", {np.hypot(*(tip.tip - t.tip)) * PIXEL_MM:.2f} mm from the truth (magenta)"
           if t.needle else "")
    ax_i.set_title(f"(i) estimated tip (red){err}", fontsize=11)
    for ax in (a, b, d, f, ax_i, *strips):
        _off(ax)
    fig.suptitle("Reproduces Fig. 19 of the source: needle tip estimation steps")
    return fig


def tip_error_table(names=None):
    """Tip error of eq. (33) alone vs the localizer's refined tip, on the sample needles.

    For each image: the eq. (33) argmax column of the tip map and the end of
    its white run (``snap_to_run_end``) -- ``intermediates.tip.columns`` --,
    each placed on the centred axis (:func:`tip_point`), and the localizer's
    own tip (after the half-level crossing and the median of three estimates,
    ``refine_tip``), and their distances to the true tip (mm). Images without
    a tip stage are left out.

    Returns
    -------
    pandas.DataFrame
        ``image``, ``found``, ``eq33_mm``, ``run_end_mm``, ``final_mm``.
    """
    import pandas as pd

    from coursework.gabor import needle_samples

    names = needle_samples() if names is None else list(names)
    rows = []
    for nm in names:
        _, t = load_sample(nm)
        res = localize(nm)
        if res.intermediates.tip is None:
            continue
        cols = res.intermediates.tip.columns

        def err(col):
            return float(np.hypot(*(tip_point(res, col) - t.tip))) * PIXEL_MM

        rows.append(dict(image=nm, found=bool(res.found), eq33_mm=round(err(cols[0]), 2),
                         run_end_mm=round(err(cols[1]), 2),
                         final_mm=round(float(np.hypot(*(res.tip - t.tip))) * PIXEL_MM, 2)))
    return pd.DataFrame(rows, columns=["image", "found", "eq33_mm", "run_end_mm", "final_mm"])


def tip_map_image(res, step: int = 4):
    """The tip map P(T|+) (eq. 32) resampled onto the image grid, max-pooled in ``step`` blocks.

    Returns
    -------
    ndarray (ceil(H / step), ceil(W / step)) float
        Zero outside the ROI; not normalised.
    """
    h, w = res.intermediates.frame.shape
    X, Y = tip_geometry(res)
    P = np.asarray(_tip_stage(res).tip_map.prob, float)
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
    tm = res.intermediates.tip.tip_map
    ax.scatter([X[tm.row, tm.col]], [Y[tm.row, tm.col]], [1.08], color="c", s=30, depthshade=False,
               label="argmax (eq. 33)")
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
    ax.set_title(name if res.found else f"{name} (not found: {res.reason})", fontsize=11)
    ax.legend(fontsize=7, loc="upper left")
    return ax


def tip_map_3d_figure(names=("agar_L35_01.png", "agar_gelatin_L60_01.png"), *, title: str = ""):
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
        ax.set_title(f"{row.image[:-7]}\n{sub}", fontsize=11)
        _off(ax)
    for ax in axs[len(rows):]:
        ax.set_visible(False)
    fig.suptitle(f"All {len(rows)} sample images: localizer (green axis, red tip) vs truth (magenta); "
                 "titles: angle and tip errors")
    return fig


def failure_figure(name: str = "agar_L08_01.png"):
    """The quadrant method vs the localizer's candidate search on one image (exercise 3).

    Left: Gabor response at the quadrant method's initial alpha with its first
    RANSAC line; middle: the quadrant method's final line (after eq. 13 and
    one more Gabor + RANSAC pass) and its angle error; right: the localizer's
    answer (no hint: line candidates over every orientation, scored by their
    evidence). Truth in magenta.
    """
    img, t = load_sample(name)
    ent = _entry_of(t)
    q0 = quadrant(name, ent, 0)
    q1 = quadrant(name, ent, 1)
    ra = localize(name)
    s, lam = _gabor.resolve_params(pixel_mm=PIXEL_MM)
    g = np.maximum(_gabor.gabor_filter(_quadrant_pre(name), q0.alpha_deg, s, lam, method="fft"), 0)
    fig = new_figure(figsize=(13, 3.6), layout="constrained")
    axs = fig.subplots(1, 3)
    axs[0].imshow(g, cmap="gray")
    if q0.fit is not None:
        _line(axs[0], q0.fit.endpoints(), color="lime", lw=1.5)
    _line(axs[0], [t.entry, t.tip], color="m", lw=0.8, ls="--")
    axs[0].set_title(f"Gabor at alpha = {q0.alpha_deg:.0f} deg;\nfirst RANSAC line at "
                     f"{'none' if q0.fit is None else format(q0.fit.angle_deg, '.1f')} deg", fontsize=11)
    axs[1].imshow(img, cmap="gray")
    _line(axs[1], [t.entry, t.tip], color="m", lw=0.8, ls="--")
    if q1.fit is None:
        axs[1].set_title(f"quadrant method (entry={ent}): no line", fontsize=11)
    else:
        _line(axs[1], q1.fit.endpoints(), color="lime", lw=1.5)
        e = float(_evaluate.angle_error_deg(q1.angle_deg, t.angle_deg))
        axs[1].set_title(f"quadrant method (entry={ent}): {q1.angle_deg:.1f} deg,\n"
                         f"error {e:.1f} deg", fontsize=11)
    axs[2].imshow(_rgb(draw_overlay(img, ra, truth=t, legend=False)))
    state = "found" if ra.found else f"not found:\n{ra.reason}"
    ang = "" if ra.angle_deg is None else f"{ra.angle_deg:.1f} deg, "
    axs[2].set_title(f"localizer (line candidates, no hint): {ang}{state}", fontsize=11)
    for ax in axs:
        _frame_limits(ax, img.shape)
        _off(ax)
    fig.suptitle(f"{name}: needle at {t.angle_deg:.0f} deg (truth dashed magenta)")
    return fig


# --------------------------------------------------------------------------- explorer

STAGES = ("1 raw image", "2 prepared frame (imaging region)", "3 line candidates (probabilities)",
          "4 Gabor response (eq. 12)", "5 median 7x7", "6 binary (band)", "7 RANSAC axis",
          "8 ROI (eq. 20)", "9 tip map (eq. 32)", "10 result vs truth")


def render_stage(image: str = "agar_L35_01.png", stage: str = STAGES[0], threshold_kind: str = "tuned"):
    """Explorer callback: one stage of :func:`needleloc.locate.locate` on one sample.

    Stages 4 and 5 are the axis stage's Gabor filter and median over the whole
    frame (:func:`whole_frame`) with the band it thresholds; 6 and 7 the band's
    binary image and the RANSAC fit, mapped onto the frame; 9 the tip map on
    its grid. A stage the frame did not reach (it ended with "no needle") shows
    the raw image and says so.

    Parameters
    ----------
    image : str
        Sample image name.
    stage : str
        One of :data:`STAGES`.
    threshold_kind : {"tuned", "otsu", "mean"}
        Axis-stage threshold tried first; the answer (found, angle, tip error)
        is in the title.

    Returns
    -------
    matplotlib.figure.Figure
        One image axis titled with the stage and the run's outcome.
    """
    if stage not in STAGES:
        raise ValueError(f"stage must be one of {STAGES}, got {stage!r}")
    img, t = load_sample(image)
    res = localize(image, threshold_kind)
    S = res.intermediates
    k = STAGES.index(stage)
    fig = new_figure(figsize=(7.5, 5.6), layout="constrained")
    ax = fig.subplots()
    note = ""
    reached = {2: S.hypotheses is not None, 3: S.gabor is not None, 4: S.gabor is not None,
               5: S.axis is not None, 6: S.axis is not None, 7: S.tip is not None, 8: S.tip is not None}
    if not reached.get(k, True):
        ax.imshow(img, cmap="gray", vmin=0, vmax=255)
        note = f"(not reached: the frame ended earlier, {res.reason})"
    elif k == 0:
        ax.imshow(img, cmap="gray", vmin=0, vmax=255)
    elif k == 1:
        ax.imshow(S.frame.filled, cmap="gray", vmin=0, vmax=255)
        kind = _region_outline(ax, S.frame, color="c", lw=1)
        note = ("imaging region: the whole frame" if kind == "full"
                else f"imaging region ({kind}, cyan); outside it filled with its median grey")
    elif k == 2:
        ax.imshow(img, cmap="gray", vmin=0, vmax=255)
        hyp = S.hypotheses
        for rank, i in enumerate(hyp.ranked(), start=1):
            c = hyp.candidates[i]
            best = i == hyp.best_index
            _line(ax, [c.start, c.end], color="lime" if best else "orange", lw=2.5 if best else 1)
            ax.annotate(f"{rank}: p = {hyp.probabilities[i]:.2f}", c.end, color="lime" if best else "orange",
                        fontsize=7, textcoords="offset points", xytext=(3, 3))
        note = f"{len(hyp.candidates)} candidate(s), best p = {hyp.best_probability:.2f}"
    elif k in (3, 4):
        wf = whole_frame(image, threshold_kind)
        ax.imshow(wf.u8 if k == 3 else wf.median, cmap="gray")
        _closed(ax, wf.band, color="orange", lw=0.8)
        note = (f"theta = {wf.theta_deg:.1f} deg at the best candidate; band (orange)" if k == 3
                else "7 x 7 median; the thresholds come from the band's medians")
    elif k in (5, 6):
        a = S.axis
        ax.imshow(strip_to_image(a.gabor.strip, a.binary, img.shape), cmap="gray")
        th = a.gabor.thresholds
        if k == 5:
            note = (f"{a.threshold_kind} T = {a.threshold:.0f} (Otsu {th.otsu:.0f}, tuned {th.tuned:.0f}, "
                    f"mean {th.mean:.0f}), {(a.binary > 0).mean():.1%} of the strip white")
        else:
            pts = a.points
            inl = pts[a.line.inliers] if len(pts) else pts
            if len(pts):
                ax.plot(pts[:, 0], pts[:, 1], ",", color="r")
                ax.plot(inl[:, 0], inl[:, 1], ",", color="c")
            _line(ax, [a.start, a.end], color="lime", lw=1.5)
            note = (f"{len(inl)} inliers of {len(pts)} points" if not a.from_candidate
                    else "no RANSAC line agreed: the candidate's line is the axis")
    elif k == 7:
        ax.imshow(img, cmap="gray")
        _closed(ax, S.tip.roi, color="orange", lw=1)
    elif k == 8:
        ax.imshow(img, cmap="gray")
        X, Y = tip_geometry(res)
        P = S.tip.tip_map.prob
        ax.scatter(X[P > 0][::3], Y[P > 0][::3], c=P[P > 0][::3], s=1, cmap="inferno")
    else:
        ax.imshow(_rgb(draw_overlay(img, res, truth=t if t.needle else None, legend=True)))
    _frame_limits(ax, img.shape)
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
                 + f"\n{outcome}", fontsize=11)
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

#: Exercise 1: the sample images whose band medians (the axis stage's histogram) test the student's threshold.
EX1_IMAGES = ("agar_L35_01.png", "gelatin_L40_01.png", "water_ethanol_L30_01.png", "agar_gelatin_L28_01.png")
#: Exercise 2: a needle's entry and tip, (x, y) px, y down.
EX2_ENTRY = (600.0, 40.0)
EX2_TIP = (300.0, 292.0)
#: Exercise 3: the axis stage's threshold kinds compared with needleloc.evaluate on the sample set.
EX3_KINDS = ("tuned", "otsu")


@functools.lru_cache(maxsize=1)
def ex1_images() -> tuple:
    """The uint8 test images of exercise 1: band medians of :data:`EX1_IMAGES` and two dim images.

    The band medians are what the axis stage computes eqs. (21)-(26) from
    (:func:`band_medians`); on most of them ``alpha T_otsu`` exceeds 255 and the
    tuned threshold is clipped (errata E12). The two dim images (a seeded
    gamma-distributed texture with a bright stripe, grey levels below 100)
    have a tuned threshold below 255.
    """
    out = []
    for nm in EX1_IMAGES:
        gab = localize(nm).intermediates.gabor
        out.append(np.ascontiguousarray(band_medians(gab)))
    rng = np.random.default_rng(12)
    for scale in (6.0, 9.0):
        a = np.clip(rng.gamma(2.0, scale, size=(60, 200)), 0, 90)
        a[28:32] += 60
        out.append(np.clip(a, 0, 255).astype(np.uint8))
    return tuple(out)


def _tuned_slips(img) -> dict:
    """What the usual slips of eqs. (21)-(26) give on ``img``, name -> (T, why)."""
    h = _thr.histogram(img)
    t = _thr.otsu_threshold(img)
    H, Hb, Hf = _thr.entropies(h, t)
    w = _thr.w_ratio(h, t)
    w_gt = float(h[int(np.floor(t)) + 1:].sum() / h.sum())
    p = h[h > 0] / h.sum()
    H_nats = float(-(p * np.log(p)).sum())
    r = Hb / Hf if Hf > 0 else 0.0
    r_inv = Hf / Hb if Hb > 0 else 0.0
    return {
        "no_clip": ((H + r - w) * t, "alpha T_otsu is above the largest grey level here: clip it at 255 "
                                      "(errata E12; then nothing is white)"),
        "H_nats": (min((H_nats + r - w) * t, 255.0), "H of eq. (21) is in bits (log2); Hb and Hf of "
                                                     "eqs. (22)-(23) in nats (ln), as printed"),
        "inverted": (min((H + r_inv - w) * t, 255.0), "eq. (25) has Hb / Hf (background over foreground), "
                                                      "not Hf / Hb"),
        "w_strict": (min((H + r - w_gt) * t, 255.0), "W_ratio of eq. (24) counts the pixels with "
                                                     "I >= T_otsu (not I > T_otsu)"),
        "no_w": (min((H + r) * t, 255.0), "eq. (25) subtracts W_ratio: alpha = H + Hb/Hf - W_ratio"),
        "otsu": (t, "that is T_otsu itself: eq. (26) multiplies it by alpha"),
        "mean": (0.5 * (t + min((H + r - w) * t, 255.0)), "that is the mean of Otsu's and the tuned "
                                                            "threshold (the tip stage's), not eq. (26)"),
    }


def check_4_1(my_tuned_threshold) -> Check:
    """Exercise 1: the student's ``my_tuned_threshold(img)`` (eqs. 21-26) against the library.

    Compared with :func:`needleloc.threshold.tuned_threshold` on the images
    of :func:`ex1_images` (within 0.5 grey level); the usual slips are named.
    """
    if not_answered(my_tuned_threshold):
        return Check(False, "no answer yet: write my_tuned_threshold(img) and set "
                            "answer_1 = my_tuned_threshold.")
    if not callable(my_tuned_threshold):
        return Check(False, "answer_1 should be your function (my_tuned_threshold, without brackets), "
                            f"got {type(my_tuned_threshold).__name__}.")
    imgs = ex1_images()
    names = list(EX1_IMAGES) + [f"dim test image {k + 1}" for k in range(len(imgs) - len(EX1_IMAGES))]
    got_all = []
    for name, img in zip(names, imgs):
        try:
            got = float(my_tuned_threshold(img.copy()))
        except Exception as e:   # the student's code: say what broke
            return Check(False, f"my_tuned_threshold on {name} raised {type(e).__name__}: {e}")
        ref = _thr.tuned_threshold(img)
        if abs(got - ref) <= 0.5:
            got_all.append(f"{got:.1f}")
            continue
        for value, why in _tuned_slips(img).values():
            if abs(got - value) <= 0.5 and abs(value - ref) > 0.5:
                return Check(False, f"on {name}: T = {got:.2f}; {why}. Expected {ref:.2f}.")
        return Check(False, f"on {name}: T = {got:.2f}, the library's tuned threshold is {ref:.2f} "
                            f"(T_otsu = {_thr.otsu_threshold(img):.0f}); compute H, Hb, Hf and W_ratio "
                            "separately and compare them with threshold.entropies and threshold.w_ratio.")
    return Check(True, f"your threshold equals eq. (26) on all {len(imgs)} images ({', '.join(got_all)}): "
                       "255 on the band medians (alpha T_otsu is clipped there, errata E12, so the axis "
                       "stage falls back to the mean threshold), below 255 on the dim ones.")


def check_4_2(answer) -> Check:
    """Exercise 2: needle angle (deg) of the line from EX2_ENTRY to EX2_TIP, conventions C3.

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
    if not 0.0 <= a < 180.0:
        red = a % 180.0
        if abs(red - ref) <= tol:
            return Check(False, f"{a:g} deg is the right line, but not reduced: a line's angle is taken "
                                f"modulo 180 (lines have no direction), {a:g} mod 180 = {ref:.2f} deg.")
        for value, why in cand.values():
            if abs(red - value % 180.0) <= tol:
                return Check(False, f"{a:g} deg is not in [0, 180) (take it modulo 180), and then "
                                    f"{why}; the angle is {ref:.2f} deg.")
        return Check(False, f"{a:g} deg is not in [0, 180): the angle of a line is atan2(dy, dx) "
                            "modulo 180.")
    return Check(False, f"{a:g} deg is not the angle of this line ({abs(a - ref):.1f} deg off). "
                        "dx = x_tip - x_entry, dy = y_tip - y_entry (y down), angle = atan2(dy, dx) mod 180.")


@functools.lru_cache(maxsize=4)
def _angle_rms_deg(kind: str) -> float:
    settings = settings_for(kind)
    truth = _evaluate.load_truth(TRUTH)
    rep = _evaluate.evaluate(truth, locate_fn=lambda im, **kw: locate(im, settings=settings, **kw))
    return float(rep.metrics()["angle_rms_deg"])


def check_4_3(answer) -> Check:
    """Exercise 3: RMS angle error (deg) on the sample set with the axis threshold ``(tuned, otsu)``.

    The reference is measured here the same way: :func:`needleloc.evaluate.evaluate`
    on ``data/samples/truth.json`` with ``settings_for(kind)`` (the default
    settings with the axis stage's threshold ``kind`` tried first).
    """
    if not_answered(answer):
        return Check(False, "no answer yet: set answer_3 = (angle_rms_tuned, angle_rms_otsu) in deg.")
    try:
        a, b = (float(v) for v in answer)
    except (TypeError, ValueError):
        return Check(False, f"give two numbers, (angle_rms_tuned, angle_rms_otsu) in deg, got {answer!r}.")
    rt, ro = (_angle_rms_deg(k) for k in EX3_KINDS)

    def near(x, y):
        return abs(x - y) <= max(0.01, 0.02 * abs(y))

    if near(a, rt) and near(b, ro):
        better = "tuned" if rt < ro else "otsu"
        return Check(True, f"tuned {rt:.2f} deg, Otsu {ro:.2f} deg: the {better} threshold gives the better "
                           "angles. Otsu keeps much of the speckle texture beside the shaft; the fallback of "
                           "the (clipped) tuned threshold, the mean of both, keeps less of it, so RANSAC fits "
                           "the shaft's own pixels.")
    if near(a, ro) and near(b, rt):
        return Check(False, "the two are swapped: the first number is the tuned threshold (the default).")
    if near(a, math.radians(rt)) or near(b, math.radians(ro)):
        return Check(False, "those look like radians: the report's angle_rms_deg is in degrees.")
    return Check(False, f"({a:.3g}, {b:.3g}) deg is not what evaluate reports: run "
                        "evaluate(truth, locate_fn=...) once per threshold kind and read "
                        "report.metrics()['angle_rms_deg'].")
