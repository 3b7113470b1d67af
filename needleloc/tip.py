"""The needle tip: ROI along the axis, second Gabor, tip probability map (thesis section 4.4).

Steps of :func:`estimate_tip`:

1. **ROI** (eq. 20): a rectangle of thickness N around the axis, from two
   wavelengths before the visible shaft's first inlier to the imaging
   region's boundary (or ``extension_px`` beyond the last inlier), resampled
   so that the axis runs along the columns (:func:`needleloc.roi.crop_strip`).
2. **Second Gabor** at the refined angle on the ROI only: in the strip frame
   the needle is horizontal, theta = 90, where eqs. 8-12 are separable,
   ``Im{g} = G(x) [G(y) sin(2 pi y / lambda)]``; only the strip rows the later
   steps read are computed.
3. **Binarization**: median 7 x 7 and the mean of Otsu and tuned thresholds
   (section 4.4) -- the axis stage's whole-frame thresholds and 8-bit
   scale, since thresholds computed on the narrow ROI alone would be the
   shaft's own -- then a 3 x 3 erosion and dilation (a line element along
   the axis would shorten the shaft by half its length at the tip).
4. **Tip probability map** (eqs. 27-32) of the binary ROI, tip = its argmax
   (eq. 33) (:func:`needleloc.tipmap.tip_probability`).
5. **Refinements** (documented departures, both switchable): the argmax is
   moved to the end of its white run (``snap_to_run_end``), then to the
   half-level crossing of the shaft response along the axis
   (``refine_tip``): a fixed threshold cuts a blurred shaft end earlier or
   later depending on the shaft's contrast, the half level does not.
6. **Centring**: the RANSAC line lies on the positive lobe of the odd Gabor
   response, about lambda / 4 beside the shaft; before step 1 the axis is
   re-fitted to the shaft's brightness ridge along its whole visible run
   (:func:`centreline`: a degree off over a long shaft puts its far end off
   the ROI), and at the end moved onto the shaft's brightness maximum across
   the ROI (the profile smoothed by a Gaussian of lambda / 12, its peak found
   to a fraction of a pixel). The entry point is the proximal end of the visible shaft on the
   centred axis; the tip is centred on the maximum across the last
   ``TipSettings.tip_centre_wavelengths`` wavelengths of shaft before it
   (within lambda / 2 of the axis: a slightly bent or beaded shaft, or an
   axis a fraction of a degree off, puts the whole run's maximum beside the
   tip).
7. **Three estimates, their median** (a departure from the source, switched
   with ``refine_tip``): where the shaft ends is also the column of the one
   brightness step that best explains the profile along the centred axis
   (:func:`step_tip`, least squares), and the distal end of the candidate
   segment the axis came from, moved one ridge-filter scale on (the filter's
   blur shortens the segment, ``TipSettings.candidate_end_shift``); the tip is the median of the three along the
   axis, so that one estimate's outlier (a dim stretch of shaft, a bright
   structure beyond the tip) cannot move it.
8. **A run that stops short** (a departure, ``TipSettings.extend_run_wavelengths``):
   on long real shafts the RANSAC line is a degree or two off, its visible
   run and the candidate segment cover the proximal part only, and the
   half-level estimate fades along the off axis -- the tip came out 5-6 mm
   short of the bright tip echo (real linear-probe frames, data/real). When
   the brightness step lies more than ``extend_run_wavelengths`` beyond the
   run and the shaft goes on as a ridge there (brighter than the band above
   it in ``extend_ridge_share`` of the columns, :func:`_ridge_share`; a layer
   crossing the ROI beyond the tip is as bright above the axis), the run is
   extended to the step and steps 1-7 run once more on it; the axis angle is
   then that of the brightness-ridge refit over the whole shaft
   (``TipEstimate.extended``), not the RANSAC line's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from needleloc import roi as _roi
from needleloc import threshold as _thr
from needleloc import tipmap as _tipmap
from needleloc.axis import AxisFit
from needleloc.peaks import refine_peak
from needleloc.preprocess import Frame
from needleloc.region import distance_to_region_edge
from needleloc.settings import DEFAULT_SETTINGS, LocalizerSettings

__all__ = ["TipEstimate", "estimate_tip", "strip_gabor_rows", "half_level_tip"]


@dataclass(frozen=True, eq=False)
class TipEstimate:
    """The tip stage's answer.

    Attributes
    ----------
    tip : ndarray (2,)
        ``[x, y]`` px of the tip.
    entry : ndarray (2,)
        Proximal end of the visible shaft ``[x, y]`` px.
    roi : ndarray (4, 2)
        Corners of the eq. (20) rectangle (px).
    centre_shift_px : float
        How far the axis was moved across onto the shaft (px).
    tip_shift_px : float
        How far the tip was moved across onto the shaft's end (px, step 6).
    strip : Strip
        The ROI resampled along the axis (the preprocessed frame).
    response : ndarray
        Second Gabor on the strip (rows the tip stage reads; the others NaN).
    binary : ndarray
        The binarized ROI band (0/255).
    tip_map : TipMap
        Eqs. (27)-(33) on it.
    columns : (float, float, float, float, float)
        Strip column of the tip: eq. (33) argmax, after snapping to the end of
        its run, after the half-level refinement, the brightness step (NaN
        without one), and the tip (step 7).
    first_column, last_column : float
        Strip columns of the visible shaft's first and last RANSAC inliers.
    direction : ndarray (2,)
        Unit vector (pointing down) of the axis re-fitted to the shaft's
        brightness ridge (:func:`centreline`), the ROI's long side.
    extended : bool
        Step 8 extended the visible run: the RANSAC line covered only the
        proximal part of the shaft, and ``direction``, fitted on all of it,
        is the better axis (:func:`needleloc.locate.decide` reports it).
    """

    tip: np.ndarray
    entry: np.ndarray
    roi: np.ndarray
    centre_shift_px: float
    tip_shift_px: float
    strip: _roi.Strip
    response: np.ndarray
    binary: np.ndarray
    tip_map: _tipmap.TipMap
    columns: tuple
    first_column: float
    last_column: float
    direction: np.ndarray
    extended: bool = False

    @property
    def axis(self) -> np.ndarray:
        """``[[x_entry, y_entry], [x_tip, y_tip]]`` px."""
        return np.vstack([self.entry, self.tip])


def _tip_rows_used(h, half, lambd):
    """Rows of the strip response read by :func:`half_level_tip`: the positive and negative
    lobes and the background rows 2-5 lambda away."""
    band = max(int(round(lambd / 8)), 1)
    neg = half - int(round(lambd / 2))
    lo, hi = int(round(2 * lambd)), int(round(5 * lambd))
    rows = set(range(max(half - band, 0), min(half + band + 1, h)))
    rows |= set(range(max(neg - band, 0), max(min(neg + band + 1, h), 0)))
    rows |= {r for r in _background_rows(h, half, lambd)}
    return np.array(sorted(rows), dtype=np.intp)


def _background_rows(h, half, lambd):
    """Rows 2-5 lambda from the line, every lambda / 4 (the background's median needs no
    more: neighbouring rows of a Gabor response are strongly correlated)."""
    lo, hi = int(round(2 * lambd)), int(round(5 * lambd))
    step = max(int(round(lambd / 4)), 1)
    return [r for r in range(h) if lo <= abs(r - half) <= hi and (abs(r - half) - lo) % step == 0]


def _reflect_index(i, n):
    """``cv2.BORDER_REFLECT`` index map (``fedcba|abcdefgh|hgfedcb``) for any offsets."""
    i = np.asarray(i).copy()
    if n == 1:
        return np.zeros_like(i)
    while True:
        lo, hi = i < 0, i >= n
        if not (lo.any() or hi.any()):
            return i
        i[lo] = -i[lo] - 1
        i[hi] = 2 * n - i[hi] - 1


def strip_gabor_rows(img, gx, gy, rows):
    """Rows ``rows`` of ``cv2.sepFilter2D(img, CV_32F, gx, gy[::-1], BORDER_REFLECT)``; the
    other rows are NaN.

    The second Gabor at theta = 90 in the strip frame (separable, eqs. 8-12):
    the vertical (odd) pass is evaluated only at the requested rows, as one
    matrix product with the reflected taps folded in; the horizontal Gaussian
    pass then runs on those rows only. Equal to the full separable filter up
    to float32 rounding.
    """
    h, w = img.shape
    r = len(gy) // 2
    ky = np.asarray(gy, dtype=np.float64)[::-1]
    rows = np.asarray(rows, dtype=np.intp)
    src = _reflect_index(rows[:, None] + np.arange(-r, r + 1)[None, :], h)
    flat = (np.arange(len(rows))[:, None] * h + src).ravel()
    kmat = np.bincount(flat, weights=np.tile(ky, len(rows)),
                       minlength=len(rows) * h).reshape(len(rows), h)
    # column blocks of at most 2^18 multiply-adds: OpenBLAS runs such small products on the
    # calling thread (a multi-threaded call can stall when the other cores are busy)
    k32 = kmat.astype(np.float32)
    src32 = np.ascontiguousarray(img, dtype=np.float32)
    v = np.empty((len(rows), w), np.float32)
    step = max(1, (1 << 18) // max(len(rows) * h, 1))
    for c in range(0, w, step):
        np.matmul(k32, src32[:, c:c + step], out=v[:, c:c + step])
    sel = cv2.sepFilter2D(v, cv2.CV_32F, np.asarray(gx, dtype=np.float32),
                          np.ones(1, np.float32), borderType=cv2.BORDER_REFLECT)
    out = np.full((h, w), np.nan, np.float32)
    out[rows] = sel
    return out


def half_level_tip(resp, half, lambd, col, c_first, c_last):
    """Refine the tip column with the shaft's half-level crossing.

    ``resp``: Gabor response on the ROI strip (``half`` = fitted line),
    columns = ROI columns. The along-axis profile is the mean over the rows
    within lambda/8 of the line (the positive lobe) minus the same on the
    negative lobe lambda/2 away, smoothed by a lambda/4 box. Its shaft level
    is the median over the RANSAC run ``[c_first, c_last]``, the background
    level the median of the rows 2-5 lambda away (every lambda / 4). The profile is binarized at
    the half level, gaps of up to 2.5 lambda are bridged (a beaded shaft dips
    between its glints), and eqs. (27)-(31) are applied to that 1-D run; the
    tip is the argmax, interpolated linearly to the crossing. Without a usable level
    the candidate ``col`` is kept.
    """
    h, L = resp.shape
    band = max(int(round(lambd / 8)), 1)
    neg = half - int(round(lambd / 2))
    prof = resp[max(half - band, 0):half + band + 1].mean(axis=0)
    if neg - band >= 0:
        prof = prof - resp[neg - band:neg + band + 1].mean(axis=0)
    k = max(int(round(lambd / 4)), 1)
    prof = np.convolve(prof, np.ones(k) / k, mode="same")
    rows = _background_rows(h, half, lambd)
    if not rows:
        return col
    bg = float(np.nanmedian(resp[rows]))
    a, b = int(max(c_first, 0)), int(min(max(c_last, c_first + 1), L - 1))
    if b - a < 5:
        return col
    shaft = float(np.median(prof[a:b + 1]))
    if not shaft > bg:
        return col
    level = 0.5 * (shaft + bg)
    above = prof[a:] >= level
    if not above.any():
        return col
    # a beaded shaft dips below the level between its glints: gaps up to 2.5 lambda are
    # bridged before eqs. (27)-(31) look for the end of the run (1.5 lambda left a convex
    # probe's shaft, imaged as a row of wide glints, ending at its first long dip)
    gap = max(int(round(2.5 * lambd)), 1)
    idx = np.flatnonzero(above)
    dif = np.diff(idx)
    for i0, dgap in zip(idx[:-1], dif):
        if 1 < dgap <= gap + 1:
            above[i0 + 1:i0 + dgap] = True
    pnp = _tipmap.p_needle_given_plus(above)
    j = a + int(np.argmax(np.where(above, pnp, -np.inf)))
    if j >= L - 1:
        return float(j)
    y0, y1 = prof[j], prof[j + 1]
    frac = (y0 - level) / (y0 - y1) if y0 > y1 else 0.0
    return float(j + min(max(frac, 0.0), 1.0))


def step_tip(profile, c_first, min_seg, window=None):
    """Column of the single step that best explains an along-axis brightness profile.

    The shaft is brighter than what lies beyond its tip: the profile from the
    visible shaft's first column on is modelled as one level before the tip
    and another after it, and the tip is the change point that minimises the
    summed squared deviation from the two levels (computed for every column
    at once from cumulative sums), with at least ``min_seg`` columns on each
    side and a brighter left part. Returns the column, or None without such
    a step.
    """
    p = np.asarray(profile, dtype=np.float64)
    a = int(max(c_first, 0))
    x = p[a:]
    n = len(x)
    if n < 2 * min_seg + 1:
        return None
    c1 = np.cumsum(x)
    c2 = np.cumsum(x * x)
    k = np.arange(1, n)                                  # left part = x[:k]
    sl, sl2 = c1[:-1], c2[:-1]
    sr, sr2 = c1[-1] - sl, c2[-1] - sl2
    nl, nr = k.astype(np.float64), (n - k).astype(np.float64)
    sse = (sl2 - sl * sl / nl) + (sr2 - sr * sr / nr)
    ok = (k >= min_seg) & (n - k >= min_seg) & (sl / nl > sr / nr)
    if window is not None:
        ok &= (a + k >= window[0]) & (a + k <= window[1])
    if not ok.any():
        return None
    j = int(np.argmin(np.where(ok, sse, np.inf)))
    return float(a + k[j])


def _ridge_share(img, rc, lambd, kr, bright, c_first, c_last, c_stop):
    """Share of the columns ``(c_last, c_stop)`` where the shaft's brightness along the axis
    (``bright``) exceeds the band lambda / 2 - lambda above it by at least half of its median
    excess over the visible run ``[c_first, c_last]``: a shaft goes on as a ridge, a bright
    layer that crosses the ROI beyond the tip lights the band above it as much."""
    r0 = max(int(round(rc - lambd)), 0)
    r1 = max(int(round(rc - lambd / 2)), r0 + 1)
    up = img[r0:r1, kr:img.shape[1] - kr].mean(axis=0, dtype=np.float64)
    d = bright - up
    a0, a1, e1 = int(max(c_first, 0)), int(c_last), int(c_stop)
    if e1 <= a1 + 1 or a1 < a0:
        return 0.0
    run = float(np.median(d[a0:a1 + 1]))
    if not run > 0:
        return 0.0
    return float(np.mean(d[a1 + 1:e1] > 0.5 * run))


def _across_kernel(lambd):
    """Smoothing of a brightness profile across the shaft: a Gaussian of lambda / 12 (a
    quarter of the shaft's echo; a box as wide as the echo would make its peak a plateau,
    whose first sample is not its centre)."""
    gs = lambd / 12.0
    r = max(int(math.ceil(3 * gs)), 1)
    t = np.arange(-r, r + 1, dtype=np.float64)
    k = np.exp(-t * t / (2 * gs * gs))
    return k / k.sum()


def _peak_in(profile, lo, hi):
    """Position of the maximum of ``profile[lo:hi + 1]`` (an index into ``profile``),
    refined by a parabola unless it lies at either end of the range."""
    k = lo + int(np.argmax(profile[lo:hi + 1]))
    return refine_peak(profile, k) if lo < k < hi else float(k)


def _run_end(row, col, max_gap):
    """Last white position of the run through ``col`` (gaps up to ``max_gap`` bridged)."""
    w = np.nonzero(row)[0]
    w = w[w >= col]
    if len(w) == 0:
        return int(col)
    breaks = np.nonzero(np.diff(w) > max_gap + 1)[0]
    return int(w[breaks[0]] if len(breaks) else w[-1])


class _LineView:
    """A line (point, unit direction, normal) for the tip stage's geometry."""

    def __init__(self, point, direction):
        self.point = np.asarray(point, dtype=float)
        self.direction = np.asarray(direction, dtype=float)
        self.normal = np.array([-self.direction[1], self.direction[0]])


def centreline(frame: Frame, axis: AxisFit, *, max_tilt_deg: float = 4.0):
    """The axis re-fitted to the shaft's brightness ridge along its whole visible run.

    A RANSAC line a degree or two off the shaft leaves the far end of a long
    shaft off the line, where the tip stage would not see it. The frame is
    resampled along the axis (its visible run), and in blocks of ``lambda / 2``
    columns the brightness maximum across (within ``lambda / 2`` of where the
    shaft should be, ``lambda / 4`` to the side of the line, see the module
    docstring) is found, to a fraction of a pixel (parabolic peak); a weighted
    line through those maxima (weights: the maximum over the block's median;
    twice, the second time without blocks more than ``lambda / 4`` off) tilts
    and shifts the axis, by at most ``max_tilt_deg``. Returns ``(point,
    direction, s0, s1)``: the corrected line (still on the odd response's
    positive lobe, as the RANSAC line) and the visible run along it.
    """
    fit = axis.line
    u = fit.direction
    n = np.array([-u[1], u[0]])
    s0, s1 = float(axis.run[0]), float(axis.run[1])
    lambd = axis.gabor.lambd
    if s1 - s0 < 4 * lambd:
        return fit.point, u, s0, s1
    half = int(math.ceil(lambd))
    p0 = fit.point + s0 * u
    p1 = fit.point + s1 * u
    strip = _roi.crop_strip(frame.filled, p0, p1, half, border_value=frame.fill_value)
    img = cv2.blur(strip.image, (max(int(round(lambd / 4)), 1), max(int(round(lambd / 8)), 1)))
    exp_c = half - lambd / 4.0
    r_lo = max(int(math.floor(exp_c - lambd / 2)), 0)
    r_hi = min(int(math.ceil(exp_c + lambd / 2)), img.shape[0] - 1)
    blk = max(int(round(lambd / 2)), 2)
    cs, rs, ws = [], [], []
    for c in range(0, img.shape[1] - blk + 1, blk):
        prof = img[:, c:c + blk].mean(axis=1)
        seg = prof[r_lo:r_hi + 1]
        k = int(np.argmax(seg))
        wgt = float(seg[k] - np.median(prof))
        if wgt > 0:
            cs.append(c + 0.5 * blk)
            rs.append(r_lo + refine_peak(seg, k))
            ws.append(wgt)
    if len(cs) < 4:
        return fit.point, u, s0, s1
    cs, rs, ws = np.array(cs), np.array(rs, float), np.array(ws)
    keep = np.ones(len(cs), bool)
    for _ in range(2):
        if keep.sum() < 4:
            return fit.point, u, s0, s1
        A = np.stack([np.ones(keep.sum()), cs[keep]], axis=1) * np.sqrt(ws[keep])[:, None]
        a, b = np.linalg.lstsq(A, rs[keep] * np.sqrt(ws[keep]), rcond=None)[0]
        keep = np.abs(rs - (a + b * cs)) <= lambd / 4.0
    if abs(math.degrees(math.atan(b))) > max_tilt_deg:
        return fit.point, u, s0, s1
    # strip row r at column c is p0 + c u + (r - half) n; the shaft is at row a + b c and
    # the line we return runs lambda / 4 beside it, as RANSAC's did
    off = lambd / 4.0
    q0 = p0 + (a + off - half) * n
    q1 = p0 + (s1 - s0) * u + (a + b * (s1 - s0) + off - half) * n
    d = q1 - q0
    d = d / np.hypot(*d)
    if d[1] < 0 or (d[1] == 0 and d[0] < 0):
        d = -d
        q0, q1 = q1, q0
    return q0, d, 0.0, float(np.hypot(*(q1 - q0)))


def estimate_tip(frame: Frame, axis: AxisFit, *, candidate_end=None, candidate_sigma_px: float = 0.0,
                 settings: LocalizerSettings = DEFAULT_SETTINGS) -> TipEstimate | None:
    """Tip and visible entry of the needle on ``axis`` (steps in the module docstring).

    Parameters
    ----------
    frame : Frame
    axis : AxisFit
    candidate_end : (2,) or None
        The distal end of the candidate segment the axis came from (px): the
        third estimate of step 7.
    candidate_sigma_px : float
        Scale of the ridge filter that found ``candidate_end`` (full px,
        :attr:`needleloc.hypotheses.Hypotheses.line_end_sigma_px`): the end
        is moved ``settings.tip.candidate_end_shift`` times this along the
        axis, since the filter's blur shortens the segment.
    settings : LocalizerSettings

    Returns None when the axis is too short for a ROI.
    """
    return _estimate_tip(frame, axis, candidate_end, candidate_sigma_px, settings, extend=True)


def _estimate_tip(frame, axis, candidate_end, candidate_sigma_px, settings, *, extend):
    """:func:`estimate_tip`; ``extend``: step 8 may run steps 1-7 once more on a longer run."""
    img = frame.image
    h, w = img.shape
    gab = axis.gabor
    sigma, lambd = gab.sigma, gab.lambd
    kr = int(math.ceil(3 * sigma))
    point, u, s0, s1 = centreline(frame, axis)
    fit = _LineView(point, u)
    mask = frame.region.mask
    back = distance_to_region_edge(fit.point + s0 * u, -u, mask)
    ahead = distance_to_region_edge(fit.point + s1 * u, u, mask)
    ext = settings.tip.extension_px
    s_start = s0 - min(2 * lambd, back)
    s_stop = s1 + (ahead if ext is None else min(float(ext), ahead))
    p_start = fit.point + s_start * u
    p_end = fit.point + s_stop * u
    N = frame.scale.roi_thickness * (lambd / frame.scale.lambd)
    half_roi = int(math.ceil(N / 2))
    half = half_roi + kr
    if float(np.hypot(*(p_end - p_start))) < 2:
        return None
    strip = _roi.crop_strip(frame.filled, p_start, p_end, half, pad_px=kr, border_value=frame.fill_value)
    tk = np.arange(-kr, kr + 1, dtype=np.float64)
    gx = np.exp(-tk * tk / (2 * sigma * sigma))
    gy = gx * np.sin(2 * np.pi * tk / lambd)
    lo_r = max(kr - 3, 0)
    band_stop = kr + 2 * half_roi + 4            # ROI rows plus the median's 3 on each side
    sh = strip.image.shape[0]
    need = np.zeros(sh, bool)
    need[lo_r:band_stop] = True
    need[_tip_rows_used(sh, half, lambd)] = True
    sresp = strip_gabor_rows(strip.image, gx, gy, np.flatnonzero(need))
    c_first = s0 - s_start
    c_last = s1 - s_start
    # centre the axis on the shaft: brightness profile across the strip
    prof = strip.image[:, kr + int(c_first):kr + max(int(c_last), int(c_first) + 1)].mean(axis=1)
    kern = _across_kernel(lambd)
    psm = np.convolve(prof, kern, mode="same")
    exp_c = half - lambd / 4.0
    r_lo, r_hi = int(math.floor(exp_c - lambd / 4.0)), int(math.ceil(exp_c + lambd / 4.0))
    r_lo, r_hi = max(r_lo, 0), min(r_hi, len(psm) - 1)
    rc = _peak_in(psm, r_lo, r_hi) if r_hi >= r_lo else float(half)
    shift = rc - half
    rc = int(round(rc))
    # binarization with the axis stage's scale and thresholds (rank identity for the median)
    cs = slice(kr, strip.image.shape[1] - kr)
    band_u8 = cv2.convertScaleAbs(np.maximum(np.nan_to_num(sresp[lo_r:band_stop]), 0.0), alpha=gab.u8_scale)
    roi_rows = slice(kr - lo_r, kr - lo_r + 2 * half_roi + 1)
    t_tip = gab.thresholds.get(settings.threshold.tip_kind)
    tbin = _thr.morphology(np.ascontiguousarray(_thr.median7_binary(band_u8, t_tip)[roi_rows, cs]),
                           angle_deg=None)
    strip_w = strip.image.shape[1]
    g_roi = sresp[kr:kr + 2 * half_roi + 1, kr:strip_w - kr]
    tm = _tipmap.tip_probability(tbin, np.abs(np.nan_to_num(g_roi)))
    col = tm.col if tm.value > 0 else int(round(c_last))
    col_map = col
    if tm.value > 0 and settings.tip.snap_to_run_end:
        col = _run_end(tbin[tm.row] > 0, col, max(int(round(lambd / 2)), 1))
    col_run = col
    if settings.tip.refine_tip:
        col = half_level_tip(sresp[:, kr:strip_w - kr], half, lambd, col, c_first, c_last)
    # the shaft's own brightness along the centred axis: one step at the tip
    rc_i = int(round(rc))
    band_rows = slice(max(rc_i - max(int(round(lambd / 8)), 1), 0), rc_i + max(int(round(lambd / 8)), 1) + 1)
    bright = strip.image[band_rows, kr:strip_w - kr].mean(axis=0)
    col_step = step_tip(bright, c_first, max(int(round(lambd)), 3))
    ext_w = settings.tip.extend_run_wavelengths
    if (extend and ext_w > 0 and col_step is not None and col_step - c_last > ext_w * lambd):
        # step 8: the shaft goes on well beyond the axis's visible run (an axis a degree or
        # two off a long shaft loses its far end): extend the run to the step, start again
        s_far = float((p_start + col_step * u - axis.line.point) @ axis.line.direction)
        if (s_far > axis.run[1] and _ridge_share(strip.image, rc, lambd, kr, bright, c_first, c_last, col_step)
                >= settings.tip.extend_ridge_share):
            longer = replace(axis, run=(axis.run[0], s_far) + tuple(axis.run[2:]))
            again = _estimate_tip(frame, longer, candidate_end, candidate_sigma_px, settings, extend=False)
            if again is not None:
                return replace(again, extended=True)
    col_thesis = col
    if settings.tip.refine_tip:
        # step 7: the median of three estimates of where the shaft ends
        est = [col]
        if col_step is not None:
            est.append(col_step)
        if candidate_end is not None:
            est.append(float((np.asarray(candidate_end, dtype=float) - p_start) @ u)
                       + settings.tip.candidate_end_shift * float(candidate_sigma_px))
        col = float(np.median(est)) if len(est) == 3 else col
    # the tip itself is centred on the shaft's last 2 lambda: a slightly bent or beaded shaft,
    # or an axis a fraction of a degree off, puts the whole run's maximum beside the tip
    tip_shift = shift
    wl = settings.tip.tip_centre_wavelengths
    c1 = int(round(col)) + kr
    c0 = max(int(round(col - wl * lambd)) + kr, kr)
    if wl > 0 and c1 - c0 >= 3:
        lp = np.convolve(strip.image[:, c0:c1].mean(axis=1), kern, mode="same")
        q_lo = max(int(math.floor(rc - lambd / 2.0)), 0)
        q_hi = min(int(math.ceil(rc + lambd / 2.0)), len(lp) - 1)
        tip_shift = _peak_in(lp, q_lo, q_hi) - half
    tip = p_start + col * u + tip_shift * fit.normal
    tip = np.clip(tip, [0.0, 0.0], [w - 1.0, h - 1.0])
    entry = fit.point + s0 * u + shift * fit.normal
    entry = np.clip(entry, [0.0, 0.0], [w - 1.0, h - 1.0])
    return TipEstimate(tip=tip, entry=entry, roi=_roi.roi_corners(p_start, p_end, N),
                       centre_shift_px=shift, tip_shift_px=tip_shift, strip=strip, response=sresp, binary=tbin, tip_map=tm,
                       columns=(float(col_map), float(col_run), float(col_thesis),
                                float("nan") if col_step is None else col_step, float(col)),
                       first_column=float(c_first),
                       last_column=float(c_last), direction=np.asarray(u, dtype=float))
