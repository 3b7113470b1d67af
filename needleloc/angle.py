"""Needle insertion angle by the source's quadrant method (thesis section 4.2.1, eq. 13).

* :func:`quadrant_angle` -- the source's method. An initial orientation
  ``alpha = 135`` deg (needle entering at the left, quadrants I/III) or
  ``225`` deg (entering at the right, II/IV); Gabor filter at alpha, binarize,
  RANSAC line of slope ``m = dy/dx``, then eq. (13)
  ``theta = alpha + |atan m| - 45``. Errata E8: with image rows growing
  downward, eq. (13) as printed is right only for alpha = 135 (a left-entry
  needle has m > 0 and theta = 90 + atan m); for alpha = 225 the needle has
  m < 0 and the right form is ``theta = alpha + 45 - |atan m|``. Both cases
  are ``theta = (atan(m) mod 180) + 90 = angle_deg + 90``
  (:func:`eq13_corrected`); the literal form is kept as :func:`eq13_literal`.

The localizer itself does not search one best angle: it keeps several line
candidates and chooses between them by their evidence
(:mod:`needleloc.candidates`, :mod:`needleloc.evidence`,
:mod:`needleloc.score`); the quadrant method is kept as the source's step,
for teaching and comparison.

Preprocessing of the quadrant method for the hard cases:

* bright horizontal structures (layers, probe surface, container bottom)
  brighter than the needle: a per-row robust level (the 30 % quantile of the
  row, within the imaged support) is subtracted before any filtering. A
  structure covering more than 70 % of the row width is removed; a needle at
  5 deg still covers only ``thickness / sin(5 deg)`` ~ 140 px of a 640 px
  row and survives.
* convex-probe sectors: the support (non-black, row-convex) is estimated
  (:func:`estimate_support`); outside it the image is filled with the inside
  mean so that the fan's straight borders are no edges, and responses within
  a kernel radius of the border are ignored.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from needleloc import gabor as _gabor
from needleloc._scratch import buffer as _buffer
from needleloc import ransac as _ransac
from needleloc import threshold as _thr

__all__ = ["eq13_literal", "eq13_corrected", "suppress_horizontal", "estimate_support",
           "quadrant_angle", "QuadrantAngle", "gabor_positive_u8", "ALPHA_LEFT", "ALPHA_RIGHT"]

#: Initial orientation for a needle entering at the left (quadrants I and III).
ALPHA_LEFT = 135.0
#: Initial orientation for a needle entering at the right (quadrants II and IV).
ALPHA_RIGHT = 225.0


# ----------------------------------------------------------------------------- eq. 13
def eq13_literal(alpha_deg: float, m: float) -> float:
    """Eq. (13) exactly as printed: ``theta = alpha + |atan m| - 45`` (deg).

    Right for ``alpha = 135`` (slope m > 0 in image coordinates, y down);
    wrong for ``alpha = 225`` (it gives ``270 - angle_deg`` instead of
    ``angle_deg + 90``). Kept for teaching; see :func:`eq13_corrected`.
    """
    return float(alpha_deg + abs(np.degrees(np.arctan(m))) - 45.0)


def eq13_corrected(alpha_deg: float, m: float) -> float:
    """Eq. (13) for image rows growing downward (errata E8).

    ``theta = alpha - 45 + |atan m|`` for alpha = 135 and
    ``theta = alpha + 45 - |atan m|`` for alpha = 225; both equal
    ``(atan(m) mod 180) + 90``, i.e. ``angle_deg + 90`` with ``angle_deg`` the
    fitted line's angle. ``alpha`` only selects the branch (and must be 135
    or 225).
    """
    a = float(np.degrees(np.arctan(m)))
    if np.isclose(alpha_deg % 360.0, ALPHA_LEFT):
        return alpha_deg - 45.0 + abs(a)
    if np.isclose(alpha_deg % 360.0, ALPHA_RIGHT):
        return alpha_deg + 45.0 - abs(a)
    raise ValueError("alpha_deg must be 135 or 225")


# ----------------------------------------------------------------------------- preprocessing
def estimate_support(img_u8, *, black_level: float = 0.5, scale: float = 0.25,
                     min_fraction_missing: float = 0.02,
                     min_fraction_imaged: float = 0.3) -> np.ndarray | None:
    """Imaged support of a frame (e.g. a convex-probe sector with black outside).

    At 1/4 resolution, pixels whose 3x3-blurred block mean exceeds
    ``black_level`` are imaged; a 5x5 closing joins them, and every black
    region not connected to the frame's border (a dark patch inside the
    field) is filled. The concave top arc of a sector stays outside, since it
    touches the border. Returns None (no mask) when less than
    ``min_fraction_missing`` of the frame is outside, or when the estimate
    covers less than ``min_fraction_imaged`` (a nearly black frame, e.g. water,
    where the border is no edge anyway).
    """
    img = np.asarray(img_u8)
    h, w = img.shape
    sw, sh = max(int(round(w * scale)), 8), max(int(round(h * scale)), 8)
    small = cv2.resize(img, (sw, sh), interpolation=cv2.INTER_AREA).astype(np.float32)
    small = cv2.blur(small, (3, 3))
    on = (small > black_level).astype(np.uint8)
    on = cv2.morphologyEx(on, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    # flood the black regions connected to the border; the rest is inside
    padded = np.pad(1 - on, 1, constant_values=1)
    ff = padded.copy()
    mask = np.zeros((sh + 4, sw + 4), np.uint8)
    cv2.floodFill(ff, mask, (0, 0), 2)
    outside = ff[1:-1, 1:-1] == 2
    filled = ~outside
    frac = filled.mean()
    if frac > 1.0 - min_fraction_missing or frac < min_fraction_imaged:
        return None
    full = cv2.resize(filled.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
    # the block resolution leaves a ragged edge: keep only really non-black pixels there
    k = np.ones((9, 9), np.uint8)
    edge = (cv2.dilate(full.astype(np.uint8), k) > 0) & ~(cv2.erode(full.astype(np.uint8), k) > 0)
    return np.where(edge, img > 0, full)


def _row_quantiles(img_u8, support, qs, col_step=2):
    """Per-row quantiles of a uint8 image over the support (vectorised histograms).

    Every ``col_step``-th column is used (a robust level needs no more).
    Returns ``(levels (len(qs), H) float32 with NaN on empty rows, counts (H,))``.
    """
    img_u8 = img_u8[:, ::col_step]
    if support is not None:
        support = support[:, ::col_step]
    h, w = img_u8.shape
    # the q-quantile of a row is its ceil(q n)-th smallest supported value: sort the rows
    # (radix sort of 8/16-bit integers, kind="stable"), unsupported pixels as 256 (last)
    if support is None:
        srt = np.sort(img_u8, axis=1, kind="stable")
        n = np.full(h, w, dtype=np.int64)
    else:
        vals = np.where(support, img_u8, np.uint16(256)).astype(np.uint16, copy=False)
        srt = np.sort(vals, axis=1, kind="stable")
        n = np.count_nonzero(support, axis=1).astype(np.int64)
    rows = np.arange(h)
    out = []
    for q in qs:
        target = np.maximum(np.ceil(q * n), 1).astype(np.int64)
        lev = srt[rows, np.minimum(target, w) - 1].astype(np.float32)
        lev[n == 0] = np.nan
        out.append(lev)
    return np.array(out), n


def suppress_horizontal(img_u8, support=None, *, quantiles=(0.3, 0.6),
                        min_row_fraction: float = 0.25, standardize: bool = False,
                        clip: float | None = None, return_levels: bool = False, out=None):
    """Remove horizontal structures: per-row robust level (and spread), outside blanked.

    Each row is transformed as ``(I - q_lo) / max(q_hi - q_lo, floor)`` where
    ``q_lo, q_hi`` are the row's ``quantiles`` over the imaged support and
    ``floor`` is a quarter of the median spread over rows (at least 1 grey
    level). A horizontal structure covering more than ``1 - q_hi`` of a row
    (a layer, the probe surface, a shadow, a brighter or more textured band)
    disappears: its level and its texture contrast are equalised with the
    other rows. An oblique needle covers less than that (a 12 px needle at
    5 deg covers ~140 of 640 px) and leaves the quantiles almost unchanged.

    Parameters
    ----------
    img_u8 : uint8 2-D
    support : bool 2-D or None
        Imaged pixels (None: all).
    quantiles : (float, float)
        ``(q_lo, q_hi)``.
    min_row_fraction : float
        Rows with fewer supported pixels than this fraction of the width take
        the level and spread of the nearest well-supported rows.
    standardize : bool
        Divide by the row spread (True) or only subtract the row level.
    clip : float or None
        With ``standardize``, clip the result to ``[-clip, clip]`` row spreads:
        in a sparse medium (gelatin: isolated bright points on black) a few
        very bright points would otherwise dominate every line integral, while
        a needle, bright all along its length, keeps its advantage.

    return_levels : bool
        Also return the per-row levels ``q_lo`` (grey levels, float32 (H,)).
    out : float32 array (H, W) or None
        Write the result there (e.g. a reused buffer) instead of a new array.

    Returns
    -------
    float32 2-D (and the row levels with ``return_levels``)
        Zero mean over the support, exactly 0 outside it. Units: grey levels
        (row spreads with ``standardize=True``).
    """
    img = np.asarray(img_u8)
    h, w = img.shape
    (lo, hi), n = _row_quantiles(img, support, quantiles)
    good = (n >= min_row_fraction * n.max()) & np.isfinite(lo) if n.max() > 0 else n > 0
    rows = np.arange(h)
    if good.any() and not good.all():
        lo = np.interp(rows, rows[good], lo[good]).astype(np.float32)
        hi = np.interp(rows, rows[good], hi[good]).astype(np.float32)
    elif not good.any():
        lo = np.zeros(h, np.float32)
        hi = np.ones(h, np.float32)
    if out is None:
        out = np.empty((h, w), np.float32)
    np.subtract(img, lo[:, None], out=out, dtype=np.float32)
    if standardize:
        spread = hi - lo
        floor = max(0.25 * float(np.median(spread)), 1.0)
        out *= (1.0 / np.maximum(spread, floor)).astype(np.float32)[:, None]
        if clip is not None:
            np.clip(out, -clip, clip, out=out)
    if support is None:
        out -= np.float32(out.mean())
    else:
        m = float(out[support].mean()) if support.any() else 0.0
        out -= np.float32(m)
        out[~support] = 0.0
    return (out, lo) if return_levels else out


def gabor_positive_u8(pre, theta_deg, sigma, lambd, *, valid=None, ksize=None,
                      return_scale=False, method: str = "direct", scratch: bool = False):
    """Gabor response (eq. 12) of a preprocessed image, positive part scaled to uint8.

    Returns ``(u8, response)`` (and the scale factor with ``return_scale``);
    the scale maps the maximum over ``valid`` (or the whole image) to 255.

    ``valid`` is a bool mask, or ``("margin", m)`` for the frame minus an
    ``m``-px border (the rectangle of :func:`_valid_region` without support,
    zeroed by slicing). ``method`` is passed to
    :func:`needleloc.gabor.gabor_filter` (``"fft"``: the same convolution through
    the DFT). With ``scratch=True`` (internal use) the response and the uint8
    image live in per-thread scratch buffers, overwritten by the next call.
    """
    if scratch:
        r = _gabor.gabor_filter_ws(pre, theta_deg, sigma, lambd, ksize=ksize, method=method)
        u8 = _buffer("gabor_u8", r.shape, np.uint8)
    else:
        r = _gabor.gabor_filter(pre, theta_deg, sigma, lambd, ksize=ksize, method=method)
        u8 = np.empty(r.shape, np.uint8)
    h, w = r.shape
    # max of the positive part over the valid region (0 if the response is <= 0 there)
    m = int(valid[1]) if isinstance(valid, tuple) else 0
    vmask = None if (valid is None or isinstance(valid, tuple)) else \
        np.asarray(valid, dtype=bool)
    inner = r[m:h - m, m:w - m] if m > 0 else r
    if vmask is not None:
        mx = float(cv2.minMaxLoc(r, mask=vmask.view(np.uint8))[1]) if vmask.any() else 0.0
    else:
        mx = float(cv2.minMaxLoc(inner)[1]) if inner.size else 0.0
    mx = max(mx, 0.0)
    scale = 255.0 / mx if mx > 0 else 0.0
    if mx > 0:
        # saturate_cast<uchar>(r * scale): negative responses -> 0 (the positive part)
        u8 = cv2.multiply(r, scale, dst=u8, dtype=cv2.CV_8U)
    else:
        u8[...] = 0
    if m > 0:
        u8[:m] = 0
        u8[h - m:] = 0
        u8[:, :m] = 0
        u8[:, w - m:] = 0
    elif vmask is not None:
        np.copyto(u8, 0, where=~vmask)
    return (u8, r, scale) if return_scale else (u8, r)


def _valid_region(shape, support, margin, out=None):
    """Pixels at least ``margin`` px inside the frame and the support (bool (H, W)).

    ``out``: a uint8 (H, W) array to fill (0/1); a bool view of it is returned.
    """
    h, w = shape
    v = np.zeros((h, w), np.uint8) if out is None else out
    v[...] = 0
    v[margin:h - margin, margin:w - margin] = 1
    if support is not None:
        k = 2 * margin + 1
        v &= cv2.erode(support.astype(np.uint8), np.ones((k, k), np.uint8),
                       borderType=cv2.BORDER_CONSTANT, borderValue=1)
    return v > 0 if out is None else v.view(bool)


@dataclass(frozen=True)
class QuadrantAngle:
    """Result of :func:`quadrant_angle`.

    Attributes
    ----------
    angle_deg : float or None
        Needle angle from the fitted line (deg), None if no line was found.
    theta_deg : float or None
        Corrected eq. (13), ``angle_deg + 90``.
    theta_literal_deg : float or None
        Eq. (13) as printed (wrong for ``entry="right"``).
    alpha_deg : float
        Initial orientation (135 or 225).
    slope : float or None
        Slope ``m = dy/dx`` (image coordinates, y down) of the first RANSAC line
        (the one fitted to the Gabor response at alpha).
    fit : LineFit or None
        The final line (after ``refine_iterations`` repetitions at the new theta).
    binary : ndarray
        Binarized image the final line was fitted to.
    theta_eq13_deg : float or None
        Corrected eq. (13) applied to ``slope`` (the source's one-step estimate);
        ``theta_deg`` is the refined one.
    """

    angle_deg: float | None
    theta_deg: float | None
    theta_literal_deg: float | None
    alpha_deg: float
    slope: float | None
    fit: object
    binary: np.ndarray = field(repr=False)
    theta_eq13_deg: float | None = None


def quadrant_angle(image, entry: str = "left", *, support=None, pre=None,
                   sigma: float | None = None, lambd: float | None = None,
                   pixel_mm: float | None = None, suppress: bool = True,
                   threshold_kind: str = "tuned", ransac_threshold_px: float | None = None,
                   max_trials: int = 300, rng=0, refine_iterations: int = 1,
                   gabor_method: str = "direct", median_grid_step: int = 1) -> QuadrantAngle:
    """The source's angle estimate from the entry side (section 4.2.1, eq. 13).

    Gabor at alpha = 135 (``entry="left"``) or 225 (``"right"``) -> positive
    part -> median 7x7 -> entropy-tuned Otsu -> morphology (line erosion along
    the alpha direction, 3x3 dilation) -> RANSAC (hypotheses restricted to the
    entry side's quadrant: 0-90 deg for left, 90-180 for right) -> slope m ->
    corrected eq. (13); then, as in the source ("the Gabor and the RANSAC are
    repeated"), ``refine_iterations`` more Gabor + RANSAC passes at the new
    theta. When the tuned threshold leaves no usable line, the mean of Otsu and
    tuned and then Otsu's are tried.

    Parameters
    ----------
    image : uint8 2-D
    entry : {"left", "right"}
    support, pre, sigma, lambd, pixel_mm
        Gabor width and wavelength (px); default from ``pixel_mm``.
    suppress : bool
        Apply :func:`suppress_horizontal` first (not in the source; default on,
        since bright horizontal layers otherwise win the RANSAC).
    threshold_kind : {"tuned", "otsu", "mean"}
    ransac_threshold_px : float or None
        Inlier distance; default ``lambda / 4``.
    max_trials : int
    rng : seed for RANSAC.
    gabor_method : {"direct", "fft"}
        Evaluation of eq. (12) (:func:`needleloc.gabor.gabor_filter`).
    median_grid_step : int
        1: thresholds from the full 7x7 median image; > 1: from the exact
        medians on that pixel grid (:func:`needleloc.threshold.median7_grid`).
        The binarization thresholds the median exactly either way
        (:func:`needleloc.threshold.median7_binary`).

    Returns
    -------
    QuadrantAngle
    """
    if entry not in ("left", "right"):
        raise ValueError("entry must be 'left' or 'right'")
    img = np.asarray(image)
    sigma, lambd = _gabor.resolve_params(sigma, lambd, pixel_mm=pixel_mm)
    if pre is None:
        if support is None:
            support = estimate_support(img)
        pre = suppress_horizontal(img, support) if suppress else \
            (img.astype(np.float32) - np.float32(img.mean()))
    alpha = ALPHA_LEFT if entry == "left" else ALPHA_RIGHT
    a0 = _gabor.angle_from_theta(alpha)
    valid = _valid_region(pre.shape, support, int(round(sigma)))
    thr_px = lambd / 4.0 if ransac_threshold_px is None else ransac_threshold_px
    kinds = [threshold_kind] + [k for k in ("mean", "otsu") if k != threshold_kind]

    def fit_at(theta, prior, tol):
        """Gabor at theta -> median -> threshold (with fallback) -> RANSAC."""
        u8, _ = gabor_positive_u8(pre, theta, sigma, lambd, valid=valid, method=gabor_method)
        thr = _thr.thresholds(_thr.median7_grid(u8, int(median_grid_step)))
        out = (None, np.zeros_like(u8))
        for kind in kinds:
            b, _ = _thr.binarize(u8, kind, angle_deg=prior, thr=thr, median=True,
                                 line_length_px=max(int(round(lambd / 2)), 3))
            pts = cv2.findNonZero(b)
            if pts is None:
                out = (None, b)
                continue
            f = _ransac.ransac_line(pts.reshape(-1, 2).astype(float), threshold_px=thr_px,
                                    max_trials=max_trials, min_inliers=20, rng=rng,
                                    angle_prior_deg=prior, angle_tol_deg=tol)
            out = (f, b)
            if f is not None and f.extent[1] - f.extent[0] >= 4 * lambd:
                break
        return out

    # the source's step: Gabor at alpha, RANSAC restricted to the entry side's quadrant
    fit, b = fit_at(alpha, a0, 44.0)
    first = fit
    # "the Gabor and the RANSAC are repeated" at the new orientation
    for _ in range(int(refine_iterations)):
        if fit is None:
            break
        f2, b2 = fit_at(_gabor.theta_from_angle(fit.angle_deg), fit.angle_deg, 10.0)
        if f2 is None:
            break
        fit, b = f2, b2
    if fit is None:
        return QuadrantAngle(None, None, None, alpha, None, None, b)
    dx, dy = first.direction
    m = float(dy / dx) if abs(dx) > 1e-12 else float(np.sign(dy) * 1e12)
    theta = float(_gabor.theta_from_angle(fit.angle_deg))
    return QuadrantAngle(angle_deg=fit.angle_deg, theta_deg=theta,
                         theta_literal_deg=eq13_literal(alpha, m), alpha_deg=alpha,
                         slope=m, fit=fit, binary=b, theta_eq13_deg=eq13_corrected(alpha, m))
