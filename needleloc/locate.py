"""Needle localization in one 2-D B-mode frame (thesis chapter IV, Fig. 9).

Pipeline of :func:`locate` (stage names as in ``timings_ms``):

``io``          :func:`needleloc.io.as_gray_u8`; a constant frame is rejected.
``preprocess``  imaged support (sector) estimate and per-row level subtraction
                (:func:`needleloc.angle.suppress_horizontal`): bright horizontal
                layers vanish, the outside of a sector is blanked.
``angle``       :func:`needleloc.angle.search_angle` (no prior; a 1/8-resolution
                bank nominates, 1/4 resolution decides and refines), or the
                source's :func:`needleloc.angle.quadrant_angle` when ``entry``
                is given; skipped when the insertion angle is known
                (``angle_deg``, see below).
``gabor``       full-resolution Gabor filter (eq. 12) at ``theta = angle + 90``,
                evaluated through the DFT (``gabor_method="fft"``: the same
                convolution as ``cv2.filter2D``, see :mod:`needleloc.gabor`);
                positive part scaled to uint8.
``median``      median 7 x 7 (section 4.3.1.1) and the thresholds of eqs. 21-26:
                the histogram of the median image is taken from the exact 7 x 7
                medians on a 4-px grid (``median_grid_step``,
                :func:`needleloc.threshold.median7_grid`; 1 = the whole median
                image).
``threshold``   entropy-tuned Otsu (eq. 26) applied to the median exactly through
                the rank identity ``median > T  <=>  #(window > T) >= 25``
                (:func:`needleloc.threshold.median7_binary`, no median image is
                formed), erosion with a line element along the needle, 3 x 3
                dilation (sections 4.3.1.3, 4.3.3).
``ransac``      RANSAC line + TLS refit on the white pixels near the searched line
                (section 4.3.2) -> refined angle and axis.
``tip``         ROI of eq. (20) (thickness N) resampled along the axis, second
                Gabor at the refined angle on the ROI only (theta = 90 in the
                strip frame, where eqs. 8-12 are separable; only the strip rows
                the stage reads are computed), median 7 x 7 and mean(Otsu, tuned)
                threshold (section 4.4, rank identity again), tip probability map
                (eqs. 27-32), tip = argmax (eq. 33).
``score``       confidence.

:func:`locate` runs these steps as the stage functions of :data:`STAGE_TABLE`
(``read, preprocess, angle, gabor, median, threshold, ransac, gabor 2,
threshold 2, tip, score``; Table 3's rows each covers are listed there) on a
per-frame context dict; :func:`localizer_stages` returns them as
:class:`needleloc.pipeline.Stage` s, so that a sequence of frames can run
through the bin-packed pipeline of section 5.3 with the same answers. The
``timings_ms`` names stay those above (``read`` -> ``io``; ``gabor 2``,
``threshold 2`` and ``tip`` add up to ``tip``).

Speed (``needleloc bench``): about one full-resolution Gabor convolution plus
one full-frame 7 x 7 median per frame. Large temporaries live in per-thread
scratch buffers (:mod:`needleloc._scratch`), and matrix products are either
elementwise or split below OpenBLAS's multi-threading size (a threaded BLAS
call stalls for milliseconds when the other cores are busy). The
exact thesis-form pipeline is ``gabor_method="direct", median_grid_step=1``
(the tests compare both).

Geometry of the answer: the RANSAC line lies on the positive lobe of the odd
Gabor response, which sits about ``lambda / 4`` beside the shaft (on the
``(cos theta, sin theta)`` side); the axis is re-centred on the shaft from the
brightness profile across the ROI. The tip is the eq. (33) argmax projected on
the centred axis; the entry point is where the centred axis, followed from the
tip backwards, meets the image border.

Tip refinements (documented departures, both switchable): the eq. (33)
argmax is moved to the end of its white run (``snap_to_run_end``), then to the
half-level crossing of the shaft response along the axis (``refine_tip``,
:func:`_half_level_tip`): a fixed threshold cuts a blurred shaft end earlier or
later depending on the shaft's contrast, the half level does not. The tip-stage
binarization uses the axis stage's whole-image thresholds and scale (the thesis
binarizes the whole second-Gabor image; thresholds computed on the narrow ROI
alone would be those of the shaft), and 3 x 3 erosion (a line element along
the axis would shorten the shaft by half its length).

Score (``score`` in [0, 1], found when >= 0.5): the product of three logistic
terms,
``sigmoid((z - Z0)/Z_SCALE) * sigmoid((c - C0)/C_SCALE) * sigmoid((L - L0)/L_SCALE)``:
``z`` the line-evidence z-score of the final axis (the angle search's
statistic, :func:`needleloc.angle.line_z`), ``c`` the shaft's line contrast --
the median along the detected segment of the Gabor response on the shaft,
divided by the robust spread (1.4826 MAD) of the response on parallel lines
2-5 lambda away on both sides -- and ``L`` the segment length (px). The
constants below were calibrated on synthetic frames with and without needles
(all media, layers, sectors) and checked on the PyMUST samples: needles had
z >= 7.6, c >= 3.6, L >= 129 px; no-needle frames that passed the other tests
had z <= 7.3 or c <= 3.7. ``found=False`` also when fewer than ``min_inliers``
RANSAC inliers remain, the axis is shorter than ``min_length_px``, the frame is
constant, or a near-horizontal axis (within ``layer_guard_deg``) lies mostly in
bright rows (a layer's texture, not a needle).

Known insertion angle (``angle_deg``, thesis 4.2.2: "the needle insertion
angle can be determined at the beginning of the needle penetration and can be
assumed constant afterwards"; :func:`needleloc.track.track` passes it once
fixed): the angle stage is skipped, the Gabor filter, the line erosion and the
RANSAC prior use that angle, and RANSAC hypotheses must lie within
``known_angle_tol_deg`` (default 3 deg) of it (instead of ``angle_tol_deg``
around the searched angle). The band of white pixels given to RANSAC is centred
on the best line of the search's own statistic among the orientations within
that tolerance only (:func:`_known_angle_line`: no 180-deg bank; its reduced
image is reused by the score). The final angle is still the TLS
refit of the inliers; an answer whose refitted angle is more than
``known_angle_tol_deg`` off the known one is rejected ("axis off the known
angle"). The score is unchanged (same z, contrast and length terms and
calibration). With ``angle_deg=None`` (default) nothing changes. ``angle_deg``
takes precedence over ``entry``.

Determinism: RANSAC is seeded with ``rng`` (default 0), so the same image
always gives the same answer; pass ``rng=None`` for fresh randomness.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cv2
import numpy as np

from needleloc import angle as _angle
from needleloc import gabor as _gabor
from needleloc import ransac as _ransac
from needleloc import roi as _roi
from needleloc import threshold as _thr
from needleloc import tipmap as _tipmap
from needleloc._scratch import buffer as _buffer

__all__ = ["Localization", "locate", "localizer_stages", "STAGE_TABLE", "border_point", "DEFAULTS"]

#: Score calibration (see the module docstring).
Z0, Z_SCALE = 6.5, 0.4
C0, C_SCALE = 3.5, 0.3
L0, L_SCALE = 60.0, 10.0

#: Default parameters of :func:`locate` (all overridable as keyword arguments).
DEFAULTS = dict(
    sigma=None,                 # Gabor sigma (px); None: from pixel_mm (22G needle)
    lambd=None,                 # Gabor wavelength (px)
    support=None,               # bool mask of the imaged field; None: estimated
    threshold_kind="tuned",     # axis-stage threshold (eq. 26)
    tip_threshold_kind="mean",  # tip-stage threshold (section 4.4)
    band_px=None,               # half-width of the band around the searched line (px)
    ransac_threshold_px=None,   # inlier distance (px); default lambda / 4
    ransac_trials=200,
    angle_tol_deg=5.0,          # RANSAC hypotheses within this of the searched angle
    min_inliers=40,
    min_length_px=None,         # default 1 mm
    roi_thickness_px=None,      # N of eq. (20); default 2 x needle thickness
    tip_extension_px=None,      # ROI length beyond the last inlier; default: to the border
    max_gap_px=None,            # largest gap inside the shaft; default 4 lambda
    min_run_px=None,            # shortest acceptable RANSAC run before trying a lower
                                # threshold; default 4 lambda
    score_threshold=0.5,
    snap_to_run_end=True,       # move the eq. (33) argmax to the end of its white run
    refine_tip=True,            # then to the half-level crossing of the shaft response
    layer_guard_deg=12.0,       # lines closer than this to horizontal must not lie
                                # mostly inside bright rows (a layer)
    gabor_method="fft",         # "fft": eq. (12) through the DFT (same convolution, ~2x
                                # faster); "direct": cv2.filter2D
    median_grid_step=4,         # thresholds from the exact 7x7 medians on this pixel grid
                                # (threshold.median7_grid); 1: the full median image
    angle_deg=None,             # known insertion angle (deg, atan2(dy, dx) mod 180): skips
                                # the angle search (see the module docstring)
    known_angle_tol_deg=3.0,    # RANSAC hypotheses and the final axis within this of a
                                # known angle_deg (deg)
)


@dataclass(frozen=True)
class Localization:
    """Answer of :func:`locate` (coordinates in px, x = column, y = row down).

    Attributes
    ----------
    found : bool
    angle_deg : float or None
        Needle angle ``atan2(dy, dx) mod 180`` in [0, 180) (deg).
    axis : ndarray (2, 2) or None
        ``[[x_entry, y_entry], [x_tip, y_tip]]`` px.
    tip : ndarray (2,) or None
        ``[x_tip, y_tip]`` px.
    tip_mm : ndarray (2,) or None
        ``tip * pixel_mm`` (mm), only when ``pixel_mm`` was given.
    score : float
        Confidence in [0, 1]; >= 0.5 means found.
    reason : str
        '' when found, else why not.
    theta_deg : float or None
        Gabor orientation used for the tip stage (``angle_deg + 90``).
    roi : ndarray (4, 2) or None
        Corners of the eq. (20) rectangle (px).
    pixel_mm : float or None
    timings_ms : dict
        Stage name -> ms (``time.perf_counter``), plus ``total``.
    intermediates : dict or None
        With ``return_intermediates=True``: ``pre``, ``gabor``, ``median``,
        ``binary``, ``points``, ``inliers``, ``search``, ``thresholds``,
        ``roi_strip``, ``tip_gabor``, ``tip_median``, ``tip_binary``,
        ``tip_map``, ``contrast``, ``length_px``.
    """

    found: bool
    angle_deg: float | None
    axis: np.ndarray | None
    tip: np.ndarray | None
    tip_mm: np.ndarray | None
    score: float
    reason: str
    theta_deg: float | None
    roi: np.ndarray | None
    pixel_mm: float | None
    timings_ms: dict
    intermediates: dict | None = None

    def to_dict(self) -> dict:
        """JSON-ready dict: found, angle_deg, axis, tip, tip_mm, score, reason."""
        def lst(a):
            return None if a is None else np.asarray(a, dtype=float).round(3).tolist()
        return dict(found=bool(self.found),
                    angle_deg=None if self.angle_deg is None else round(float(self.angle_deg), 3),
                    axis=lst(self.axis), tip=lst(self.tip), tip_mm=lst(self.tip_mm),
                    score=round(float(self.score), 4), reason=self.reason)


def border_point(point, direction, shape) -> np.ndarray:
    """First point of the image rectangle ``[0, W-1] x [0, H-1]`` reached from
    ``point`` going along ``direction`` (px)."""
    h, w = shape[:2]
    p = np.asarray(point, dtype=float)
    d = np.asarray(direction, dtype=float)
    best = None
    for k, lim in ((0, w - 1.0), (1, h - 1.0)):
        if abs(d[k]) > 1e-12:
            for b in (0.0, lim):
                t = (b - p[k]) / d[k]
                if t >= -1e-9:
                    q = p + t * d
                    if -1e-6 <= q[0] <= w - 1 + 1e-6 and -1e-6 <= q[1] <= h - 1 + 1e-6:
                        if best is None or t < best[0]:
                            best = (t, q)
    if best is None:
        return p.copy()
    return np.clip(best[1], [0.0, 0.0], [w - 1.0, h - 1.0])


def _sigmoid(x):
    return 1.0 / (1.0 + math.exp(-max(min(x, 50.0), -50.0)))


def _as_gray(image):
    from needleloc.io import as_gray_u8
    return as_gray_u8(image)


def _constant_reason(img):
    try:
        from needleloc.io import constant_image_reason
        return constant_image_reason(img)
    except ImportError:  # pragma: no cover - io is part of the package
        return "constant image" if img.min() == img.max() else None


def _longest_run(s, max_gap):
    """Longest run of sorted positions without a gap above ``max_gap`` -> (start, end, count)."""
    s = np.sort(s)
    if len(s) == 0:
        return 0.0, 0.0, 0
    gaps = np.nonzero(np.diff(s) > max_gap)[0]
    starts = np.concatenate([[0], gaps + 1])
    ends = np.concatenate([gaps, [len(s) - 1]])
    counts = ends - starts + 1
    k = int(np.argmax(counts))
    return float(s[starts[k]]), float(s[ends[k]]), int(counts[k])


def _run_end(row, col, max_gap):
    """Last white position of the run through ``col`` (gaps up to ``max_gap`` bridged)."""
    w = np.nonzero(row)[0]
    w = w[w >= col]
    if len(w) == 0:
        return int(col)
    breaks = np.nonzero(np.diff(w) > max_gap + 1)[0]
    return int(w[breaks[0]] if len(breaks) else w[-1])


def _tip_rows_used(h, half, lambd):
    """Rows of the tip-stage strip response read by :func:`_half_level_tip` and
    :func:`_line_contrast` (besides the ROI band): the positive and negative lobes
    and the background rows 2-5 lambda away."""
    band = max(int(round(lambd / 8)), 1)
    neg = half - int(round(lambd / 2))
    lo, hi = int(round(2 * lambd)), int(round(5 * lambd))
    rows = set(range(max(half - band, 0), min(half + band + 1, h)))
    rows |= set(range(max(neg - band, 0), max(min(neg + band + 1, h), 0)))
    rows |= {r for r in range(h) if lo <= abs(r - half) <= hi}
    return np.array(sorted(rows), dtype=np.intp)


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


def _strip_gabor_rows(img, gx, gy, rows):
    """Rows ``rows`` of ``cv2.sepFilter2D(img, CV_32F, gx, gy[::-1], BORDER_REFLECT)``.

    The tip-stage Gabor at theta = 90 in the strip frame: Im{g}(x, y) = G(x)
    [G(y) sin(2 pi y / lambda)] (eqs. 8-12 with theta = 90, separable). The
    vertical (odd) pass is evaluated only at the requested rows, as one matrix
    product with the reflected taps folded in; the horizontal Gaussian pass then
    runs on those rows only. Other rows are NaN. Equal to the full separable
    filter up to float32 rounding.
    """
    h, w = img.shape
    r = len(gy) // 2
    ky = np.asarray(gy, dtype=np.float64)[::-1]           # correlation taps (convolution flip)
    rows = np.asarray(rows, dtype=np.intp)
    src = _reflect_index(rows[:, None] + np.arange(-r, r + 1)[None, :], h)
    # kmat[i, src[i, j]] += ky[j] (reflected taps can hit the same source row twice)
    flat = (np.arange(len(rows))[:, None] * h + src).ravel()
    kmat = np.bincount(flat, weights=np.tile(ky, len(rows)),
                       minlength=len(rows) * h).reshape(len(rows), h)
    # the product in column blocks of at most 2^18 multiply-adds each: OpenBLAS runs such
    # small products on the calling thread (a multi-threaded BLAS call can stall for
    # milliseconds when the other cores are busy)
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


def _half_level_tip(resp, half, lambd, sigma, col, c_first, c_last):
    """Refine the tip column with the shaft's half-level crossing.

    ``resp``: Gabor response on the ROI strip with all rows (``half`` = fitted
    line), columns = ROI columns. The along-axis profile is the mean over the
    rows within lambda/8 of the line (the positive lobe) minus the same on the
    negative lobe lambda/2 away, smoothed by a lambda/4 box. Its shaft
    level is the median over the RANSAC run ``[c_first, c_last]``, the
    background level the median of the rows 2-5 lambda away. A uniformly
    bright shaft blurred by the symmetric Gaussian envelope crosses the half
    level exactly at its end, whereas a fixed threshold crosses it earlier or
    later depending on the shaft's contrast. The profile is binarized at the
    half level and eqs. (27)-(31) are applied to that 1-D run (so gaps in a
    shaft of uneven brightness are bridged the thesis's way); the tip is the
    argmax, interpolated linearly to the crossing. Without a usable level the
    candidate ``col`` is kept.
    """
    h, L = resp.shape
    band = max(int(round(lambd / 8)), 1)
    # positive lobe (on the fitted line) minus negative lobe (lambda/2 to the other
    # side of the shaft): twice the signal, sqrt(2) the noise
    neg = half - int(round(lambd / 2))
    prof = resp[max(half - band, 0):half + band + 1].mean(axis=0)
    if neg - band >= 0:
        prof = prof - resp[neg - band:neg + band + 1].mean(axis=0)
    k = max(int(round(lambd / 4)), 1)
    prof = np.convolve(prof, np.ones(k) / k, mode="same")
    lo, hi = int(round(2 * lambd)), int(round(5 * lambd))
    rows = [r for r in range(h) if lo <= abs(r - half) <= hi]
    if not rows:
        return col
    bg = float(np.median(resp[rows]))
    a, b = int(max(c_first, 0)), int(min(max(c_last, c_first + 1), L - 1))
    if b - a < 5:
        return col
    shaft = float(np.median(prof[a:b + 1]))
    if shaft <= bg:
        return col
    level = 0.5 * (shaft + bg)
    above = prof[a:] >= level
    if not above.any():
        return col
    pnp = _tipmap.tip_terms(above)["P_N_given_plus"]
    j = a + int(np.argmax(np.where(above, pnp, -np.inf)))
    if j >= L - 1:
        return float(j)
    y0, y1 = prof[j], prof[j + 1]
    frac = (y0 - level) / (y0 - y1) if y0 > y1 else 0.0
    return float(j + min(max(frac, 0.0), 1.0))


def _line_contrast(strip_resp, half, lambd, c0, c1, strip_valid=None):
    """Shaft contrast on a Gabor-response strip (rows across, columns along).

    Median over columns [c0, c1] of the response on the rows around ``half``
    (the fitted line, +-lambda/8), divided by 1.4826 MAD of the response on
    rows 2-5 lambda away on both sides.
    """
    h = strip_resp.shape[0]
    c0, c1 = max(int(c0), 0), min(int(c1), strip_resp.shape[1] - 1)
    if c1 <= c0:
        return 0.0
    band = max(int(round(lambd / 8)), 1)
    on = strip_resp[max(half - band, 0):half + band + 1, c0:c1 + 1].mean(axis=0)
    lo, hi = int(round(2 * lambd)), int(round(5 * lambd))
    rows = [r for r in range(h) if lo <= abs(r - half) <= hi]
    if len(rows) < 4:
        return 0.0
    bg = strip_resp[rows, c0:c1 + 1]
    if strip_valid is not None:
        bg = bg[strip_valid[rows, c0:c1 + 1] > 0.99]
        if bg.size < 20:
            return 0.0
    med = float(np.median(bg))
    mad = float(np.median(np.abs(bg - med))) * 1.4826
    if mad <= 0:
        mad = float(bg.std()) or 1.0
    return float((np.median(on) - med) / mad)


def _check_args(pixel_mm, entry, params):
    unknown = set(params) - set(DEFAULTS)
    if unknown:
        raise TypeError(f"unknown parameter(s): {sorted(unknown)}")
    if entry not in (None, "left", "right"):
        raise ValueError("entry must be None, 'left' or 'right'")
    if pixel_mm is not None:
        pixel_mm = float(pixel_mm)
        if not (pixel_mm > 0 and math.isfinite(pixel_mm)):
            raise ValueError("pixel_mm must be a positive number")
    P = dict(DEFAULTS)
    P.update(params)
    P["angle_deg"] = _check_known_angle(P["angle_deg"])
    tol = P["known_angle_tol_deg"]
    if isinstance(tol, (bool, np.bool_)) or not isinstance(tol, (int, float, np.integer,
                                                                  np.floating)):
        raise TypeError(f"known_angle_tol_deg must be a number, got {type(tol).__name__}")
    if not (math.isfinite(float(tol)) and 0.0 < float(tol) <= 90.0):
        raise ValueError(f"known_angle_tol_deg must be in (0, 90] deg, got {tol!r}")
    P["known_angle_tol_deg"] = float(tol)
    return pixel_mm, P


def _check_known_angle(a):
    """Validate a known insertion angle -> float in [0, 180) or None."""
    if a is None:
        return None
    if isinstance(a, (bool, np.bool_)) or not isinstance(a, (int, float, np.integer, np.floating)):
        if isinstance(a, np.ndarray) and a.ndim == 0 and np.issubdtype(a.dtype, np.number) \
                and not np.issubdtype(a.dtype, np.bool_):
            a = a.item()
        else:
            raise TypeError(f"angle_deg must be a real number (deg) or None, got {type(a).__name__}")
    a = float(a)
    if not math.isfinite(a):
        raise ValueError(f"angle_deg must be finite, got {a!r}")
    return a % 180.0


# ---------------------------------------------------------------------------- stages
# Each stage mutates the frame context ``c`` (see needleloc.pipeline); a frame that ends
# early gets c["result"] and c["done"] = True. Keys holding per-thread scratch buffers are
# listed in c["_thread_local"] (copied by the pipeline when the frame changes thread).

def _lap(c, name):
    t1 = time.perf_counter()
    T = c["T"]
    T[name] = T.get(name, 0.0) + (t1 - c["t0"]) * 1e3
    c["t0"] = t1


def _fail(c, reason, score=0.0, angle_deg=None, theta=None, axis=None, tip=None, roi=None):
    T, pixel_mm = c["T"], c["pixel_mm"]
    T["total"] = (time.perf_counter() - c["t_all"]) * 1e3
    c["result"] = Localization(found=False, angle_deg=angle_deg, axis=axis, tip=tip,
                               tip_mm=None if (tip is None or pixel_mm is None) else tip * pixel_mm,
                               score=float(score), reason=reason, theta_deg=theta, roi=roi,
                               pixel_mm=pixel_mm, timings_ms=T, intermediates=c["inter"])
    c["done"] = True


def _st_read(c):
    """io: the frame to 8-bit grey; a constant frame ends here."""
    img = _as_gray(c["frame"])
    _lap(c, "io")
    why = _constant_reason(img)
    if why:
        return _fail(c, why)
    c["img"] = img


def _st_preprocess(c):
    """Parameters in px; imaged support, per-row level subtraction."""
    P, img, pixel_mm = c["P"], c["img"], c["pixel_mm"]
    h, w = img.shape
    px = _gabor.DEFAULT_PIXEL_MM if pixel_mm is None else pixel_mm
    sigma, lambd = P["sigma"], P["lambd"]
    if sigma is None and lambd is None:
        sigma, lambd = _gabor.default_gabor_params(px)
    elif lambd is None:
        lambd = _gabor.lambda_from_sigma(sigma)
    elif sigma is None:
        sigma = _gabor.OCTAVE_FACTOR * lambd
    sigma, lambd = float(sigma), float(lambd)
    needle_px = lambd / 2.0
    c.update(
        sigma=sigma, lambd=lambd, px=px, needle_px=needle_px,
        band=P["band_px"] if P["band_px"] is not None else max(1.5 * lambd, 20.0),
        r_thr=P["ransac_threshold_px"] if P["ransac_threshold_px"] is not None else lambd / 4.0,
        min_len=P["min_length_px"] if P["min_length_px"] is not None else 1.0 / px,
        N=P["roi_thickness_px"] if P["roi_thickness_px"] is not None else 2.0 * needle_px,
        ext=P["tip_extension_px"] if P["tip_extension_px"] is not None else float(h + w),
        max_gap=P["max_gap_px"] if P["max_gap_px"] is not None else 4.0 * lambd,
        min_run=P["min_run_px"] if P["min_run_px"] is not None else 4.0 * lambd,
        kr=int(math.ceil(3 * sigma)))
    support = P["support"]
    if support is None:
        support = _angle.estimate_support(img)
    else:
        support = np.asarray(support, dtype=bool)
        if support.shape != img.shape:
            raise ValueError("support must have the image's shape")
    # pre lives in a reused scratch buffer (valid until the next call in this thread)
    pre, row_level = _angle.suppress_horizontal(
        img, support, return_levels=True, out=_buffer("locate_pre", img.shape, np.float32))
    valid = _angle._valid_region(img.shape, support, int(round(sigma)),
                                 out=_buffer("locate_valid", img.shape, np.uint8))
    c.update(support=support, pre=pre, row_level=row_level, valid=valid)
    c["_thread_local"].update(("pre", "valid"))
    _lap(c, "preprocess")


def _known_angle_line(pre, valid, a0, tol, sigma, lambd, scale=0.25, step=0.5):
    """The line of the angle search's statistic, restricted to ``a0 +- tol`` (deg).

    Same reduced image, Radon z-profiles and sub-offset peak fit as
    :func:`needleloc.angle.search_angle`, but only over the orientations within
    ``tol`` of the known angle (``step`` apart): no bank, no horizontal guard.
    Gives the band's line (point, direction) for the RANSAC stage and the
    reduced image for the score's :func:`needleloc.angle.line_z`.
    """
    small, vs, (fx, fy) = _angle._small(pre, valid, scale)
    rad = _angle._Radon(small, vs, sigma * scale, lambd * scale)
    rad.scale = scale
    fine = a0 + np.arange(-tol, tol + 1e-9, step)
    prof = rad.profiles(fine)
    best = np.where(np.isfinite(prof), prof, -np.inf).max(axis=1)
    j = int(np.argmax(best))
    a_best = float(fine[j]) % 180.0
    pj = prof[j]
    if not np.isfinite(pj).any():
        offf, z = float(rad.c_out), float("-inf")
    else:
        off = int(np.nanargmax(pj))
        z, offf = float(pj[off]), float(off)
        if 0 < off < len(pj) - 1 and np.all(np.isfinite(pj[off - 1:off + 2])):
            y0, y1, y2 = pj[off - 1:off + 2]
            den = y0 - 2 * y1 + y2
            if den < 0:
                offf = off + 0.5 * (y0 - y2) / den
    p_s, _ = rad.line(a_best, offf)
    point = np.array([(p_s[0] + 0.5) * fx - 0.5, (p_s[1] + 0.5) * fy - 0.5])
    ar = np.deg2rad(a_best)
    return _angle.AngleSearch(angle_deg=a_best, theta_deg=float(_gabor.theta_from_angle(a_best)),
                              z=z, point=point, direction=np.array([np.cos(ar), np.sin(ar)]),
                              angles_deg=fine, scores=best, horizontal_guarded=False,
                              _radon=(rad, (fx, fy)))


def _st_angle(c):
    """Angle search (or the quadrant method with ``entry``; nothing with a known ``angle_deg``)."""
    P, img, inter = c["P"], c["img"], c["inter"]
    search = None
    if P["angle_deg"] is not None:
        a0 = P["angle_deg"]                    # known insertion angle: no search
        search = _known_angle_line(c["pre"], c["valid"], a0, P["known_angle_tol_deg"],
                                   c["sigma"], c["lambd"])
    elif c["entry"] is None:
        search = _angle.search_angle(img, support=c["support"], pre=c["pre"], sigma=c["sigma"],
                                     lambd=c["lambd"], valid=c["valid"])
        a0 = search.angle_deg
    else:
        q = _angle.quadrant_angle(img, c["entry"], support=c["support"], pre=c["pre"],
                                  sigma=c["sigma"], lambd=c["lambd"], rng=c["rng"],
                                  gabor_method=P["gabor_method"],
                                  median_grid_step=P["median_grid_step"])
        if q.angle_deg is None:
            _lap(c, "angle")
            return _fail(c, "no line-like structure (quadrant method found no line)")
        a0 = q.angle_deg
    c.update(search=search, a0=a0, theta0=float(_gabor.theta_from_angle(a0)))
    _lap(c, "angle")
    if inter is not None:
        inter["pre"] = c["pre"].copy()
        inter["search"] = search


def _st_gabor(c):
    """Full-resolution Gabor (eq. 12) at theta0, positive part scaled to uint8."""
    sigma = c["sigma"]
    # u8 and resp live in scratch buffers (valid until the next call in this thread)
    u8, resp, u8_scale = _angle.gabor_positive_u8(
        c["pre"], c["theta0"], sigma, c["lambd"],
        valid=("margin", int(round(sigma))) if c["P"]["support"] is None else c["valid"],
        return_scale=True, method=c["P"]["gabor_method"], scratch=True)
    c.update(u8=u8, u8_scale=u8_scale)
    c["_thread_local"].add("u8")
    if c["inter"] is not None:      # the response itself is only shown, not used further
        c["inter"]["gabor"] = resp.copy()
    _lap(c, "gabor")


def _st_median(c):
    """7x7 median (section 4.3.1.1), on a pixel grid for the threshold histogram."""
    # the binarization thresholds the median exactly through the rank identity
    # (threshold.median7_binary), so no median image is formed
    c["grid"] = _thr.median7_grid(c["u8"], int(c["P"]["median_grid_step"]))
    _lap(c, "median")


def _st_threshold(c):
    """Otsu and the entropy-tuned threshold (eqs. 21-26) of the median's histogram."""
    c["thr"] = thr = _thr.thresholds(c.pop("grid"))
    inter = c["inter"]
    if inter is not None:
        inter["median"] = _thr.median7(c["u8"])
        inter["thresholds"] = thr
    _lap(c, "threshold")


def _st_ransac(c):
    """Binarization + morphology (section 4.3.1.3) and RANSAC line fit (section 4.3.2)."""
    P, u8, inter, search = c["P"], c["u8"], c["inter"], c["search"]
    a0, lambd, band, thr, rng = c["a0"], c["lambd"], c["band"], c["thr"], c["rng"]
    h, w = c["img"].shape
    erode_len = max(int(round(lambd / 2)), 3)
    nrm = None if search is None else np.array([-search.direction[1], search.direction[0]])
    # Axis stage. The tuned threshold (eq. 26) can keep too little of the shaft (it is
    # alpha ~ 2-5 times Otsu's and is clipped at 255); then the mean of Otsu and tuned
    # (the tip-stage threshold) and finally Otsu's own are tried, and the first that
    # yields a RANSAC run of at least min_run_px is used (else the longest run).
    kinds = [P["threshold_kind"]] + [k for k in ("mean", "otsu") if k != P["threshold_kind"]]
    known = P["angle_deg"] is not None
    tol = P["known_angle_tol_deg"] if known else P["angle_tol_deg"]
    best = None
    band_mask = None
    if search is not None:
        # white pixels are only taken near the searched line: a raster mask of the band
        # (2 px wider) keeps findNonZero's output small; the exact test follows
        band_mask = _buffer("locate_band", (h, w), np.uint8)
        band_mask[...] = 0
        far, bw = float(h + w), band + 2.0
        c_, d_ = search.point, search.direction
        poly = np.array([c_ - far * d_ - bw * nrm, c_ + far * d_ - bw * nrm,
                         c_ + far * d_ + bw * nrm, c_ - far * d_ + bw * nrm])
        cv2.fillConvexPoly(band_mask, np.round(poly * 16).astype(np.int32), 255,
                           lineType=cv2.LINE_8, shift=4)
    t_thr = t_rs = 0.0
    for kind in kinds:
        ta = time.perf_counter()
        b, t_used = _thr.binarize(u8, kind, angle_deg=a0, line_length_px=erode_len, thr=thr,
                                  median=True)
        pts = cv2.findNonZero(b if band_mask is None else
                              cv2.bitwise_and(b, band_mask, dst=_buffer("locate_bb", b.shape,
                                                                        np.uint8)))
        pts = np.zeros((0, 2)) if pts is None else pts.reshape(-1, 2).astype(np.float64)
        if search is not None and len(pts):
            off_ = (pts[:, 0] - search.point[0]) * nrm[0] + (pts[:, 1] - search.point[1]) * nrm[1]
            pts = pts[np.abs(off_) <= band]
        tb_ = time.perf_counter()
        f = _ransac.ransac_line(pts, threshold_px=c["r_thr"], max_trials=P["ransac_trials"],
                                min_inliers=P["min_inliers"], rng=rng, angle_prior_deg=a0,
                                angle_tol_deg=tol)
        cand = None
        if f is not None:
            pin = pts[f.inliers]
            s_in = (pin[:, 0] - f.point[0]) * f.direction[0] + (pin[:, 1] - f.point[1]) * f.direction[1]
            r0, r1, nr = _longest_run(s_in, c["max_gap"])
            cand = dict(kind=kind, binary=b, t=t_used, pts=pts, fit=f, run=(r0, r1, nr))
        t_thr += tb_ - ta
        t_rs += time.perf_counter() - tb_
        if cand is not None and (best is None or cand["run"][1] - cand["run"][0]
                                 > best["run"][1] - best["run"][0]):
            best = cand
        if cand is not None and cand["run"][2] >= P["min_inliers"] and \
                cand["run"][1] - cand["run"][0] >= c["min_run"]:
            best = cand
            break
    T = c["T"]
    T["threshold"] = T.get("threshold", 0.0) + t_thr * 1e3
    T["ransac"] = T.get("ransac", 0.0) + t_rs * 1e3
    c["t0"] = time.perf_counter()
    if best is None:
        return _fail(c, "no line-like structure (too few inliers)", angle_deg=None)
    fit, pts = best["fit"], best["pts"]
    s0, s1, n_run = best["run"]
    if inter is not None:
        inter["binary"] = best["binary"]
        inter["points"] = pts
        inter["threshold_kind"] = best["kind"]
        inter["threshold"] = best["t"]
        inter["inliers"] = pts[fit.inliers]
    angle_deg = fit.angle_deg
    theta = float(_gabor.theta_from_angle(angle_deg))
    c.update(fit=fit, s0=s0, s1=s1, angle_deg=angle_deg, theta=theta)
    if n_run < P["min_inliers"]:
        return _fail(c, "no line-like structure (too few inliers in one run)",
                     angle_deg=angle_deg, theta=theta)
    if known:
        off = abs((angle_deg - a0 + 90.0) % 180.0 - 90.0)
        if off > tol:
            return _fail(c, f"axis off the known angle ({off:.1f} deg > {tol:g} deg)",
                         angle_deg=angle_deg, theta=theta)


def _st_gabor2(c):
    """Tip stage: ROI strip along the axis (eq. 20), second Gabor on the ROI rows only."""
    img, pre, fit, lambd, sigma, kr = c["img"], c["pre"], c["fit"], c["lambd"], c["sigma"], c["kr"]
    u = fit.direction
    s0, s1 = c["s0"], c["s1"]
    s_start = max(s0 - 2 * lambd, -_s_to_border(fit.point, -u, img.shape))
    s_stop = min(s1 + c["ext"], _s_to_border(fit.point, u, img.shape))
    p_start = fit.point + s_start * u
    p_end = fit.point + s_stop * u
    half_roi = int(math.ceil(c["N"] / 2))
    half = half_roi + kr
    length = float(np.hypot(*(p_end - p_start)))
    if length < 2:
        _lap(c, "tip")
        return _fail(c, "axis too short", angle_deg=c["angle_deg"], theta=c["theta"])
    strip = _roi.crop_strip(pre, p_start, p_end, half, pad_px=kr)
    # theta = 90 in the strip (the axis runs along x): Im{g} = G(x) [G(y) sin(2 pi y / lambda)]
    # is separable; the flip of the convolution negates the odd factor
    tk = np.arange(-kr, kr + 1, dtype=np.float64)
    gx = np.exp(-tk * tk / (2 * sigma * sigma))
    gy = gx * np.sin(2 * np.pi * tk / lambd)
    lo_r = max(kr - 3, 0)
    band_stop = kr + 2 * half_roi + 4          # ROI rows plus the median's 3 on each side
    # only the rows the tip stage reads: the ROI band, and the lobe and background rows of
    # _half_level_tip / _line_contrast (the others stay NaN)
    sh = strip.image.shape[0]
    need = np.zeros(sh, bool)
    need[lo_r:band_stop] = True
    need[_tip_rows_used(sh, half, lambd)] = True
    sresp = _strip_gabor_rows(strip.image, gx, gy, np.flatnonzero(need))
    sresp_full = None
    if c["inter"] is not None:                 # the whole strip, for the notebooks
        sresp_full = cv2.sepFilter2D(strip.image, cv2.CV_32F, gx.astype(np.float32),
                                     np.ascontiguousarray(gy[::-1], dtype=np.float32),
                                     borderType=cv2.BORDER_REFLECT)
        sresp_full[need] = sresp[need]
    # centre the axis on the shaft: brightness profile across the strip
    c_first = s0 - s_start                     # first inlier of the run, ROI column
    c_last = s1 - s_start                      # last inlier of the run
    prof = strip.image[:, kr + int(c_first):kr + max(int(c_last), int(c_first) + 1)].mean(axis=1)
    box = max(int(round(c["needle_px"])), 1)
    pbox = np.convolve(prof, np.ones(box) / box, mode="same")
    exp_c = half - lambd / 4.0
    r_lo, r_hi = int(math.floor(exp_c - lambd / 4.0)), int(math.ceil(exp_c + lambd / 4.0))
    r_lo, r_hi = max(r_lo, 0), min(r_hi, len(pbox) - 1)
    rc = r_lo + int(np.argmax(pbox[r_lo:r_hi + 1])) if r_hi >= r_lo else half
    c.update(p_start=p_start, p_end=p_end, half_roi=half_roi, half=half, strip=strip,
             lo_r=lo_r, band_stop=band_stop, sresp=sresp, sresp_full=sresp_full,
             c_first=c_first, c_last=c_last, shift=float(rc - half))
    _lap(c, "tip")


def _st_threshold2(c):
    """Tip stage: median 7x7 + mean(Otsu, tuned) threshold (section 4.4), 3x3 morphology."""
    P, kr, half_roi, lo_r, sresp = c["P"], c["kr"], c["half_roi"], c["lo_r"], c["sresp"]
    cs = slice(kr, c["strip"].image.shape[1] - kr)
    # same scaling and whole-image thresholds as the axis stage: the thesis binarizes the
    # whole second-Gabor image; restricted to the ROI its statistics would be those of
    # the shaft, not of the image
    # median 7x7 on the ROI rows plus the 3 rows its window needs on each side, thresholded
    # exactly through the rank identity (threshold.median7_binary)
    band_u8 = cv2.convertScaleAbs(np.maximum(sresp[lo_r:c["band_stop"]], 0.0), alpha=c["u8_scale"])
    roi_rows = slice(kr - lo_r, kr - lo_r + 2 * half_roi + 1)
    t_tip = c["thr"].get(P["tip_threshold_kind"])
    # 3x3 square erosion/dilation here (section 4.3.1.3): a line element along the
    # axis would shorten the shaft by half its length at the tip
    c["tbin"] = _thr.morphology(
        np.ascontiguousarray(_thr.median7_binary(band_u8, t_tip)[roi_rows, cs]), angle_deg=None)
    c["tmed"] = None
    if c["inter"] is not None:
        c["tmed"] = np.ascontiguousarray(_thr.median7(band_u8)[roi_rows, cs])
    _lap(c, "tip")


def _st_tip(c):
    """Tip probability map (eqs. 27-32), tip = argmax (eq. 33), refinements, axis."""
    P, kr, lambd, tbin, sresp, fit = c["P"], c["kr"], c["lambd"], c["tbin"], c["sresp"], c["fit"]
    img = c["img"]
    h, w = img.shape
    strip_w = c["strip"].image.shape[1]
    g_roi = sresp[kr:kr + 2 * c["half_roi"] + 1, kr:strip_w - kr]
    tm = _tipmap.tip_probability(tbin, np.abs(g_roi))
    col = tm.col if tm.value > 0 else int(round(c["c_last"]))
    col_map = col
    if tm.value > 0 and P["snap_to_run_end"]:
        col = _run_end(tbin[tm.row] > 0, col, max(int(round(lambd / 2)), 1))
    col_run = col
    if P["refine_tip"]:
        col = _half_level_tip(sresp[:, kr:strip_w - kr], c["half"], lambd, c["sigma"],
                              col, c["c_first"], c["c_last"])
    u = fit.direction
    p_tip_line = c["p_start"] + col * u
    tip = p_tip_line + c["shift"] * fit.normal
    tip = np.clip(tip, [0.0, 0.0], [w - 1.0, h - 1.0])
    entry_pt = border_point(tip, -u, img.shape)
    c.update(tm=tm, col=col, col_map=col_map, col_run=col_run, tip=tip,
             axis=np.vstack([entry_pt, tip]), roi_c=_roi.roi_corners(c["p_start"], c["p_end"], c["N"]))
    _lap(c, "tip")


def _st_score(c):
    """Confidence (module docstring) and the final answer."""
    P, img, lambd, kr, tbin, sresp = c["P"], c["img"], c["lambd"], c["kr"], c["tbin"], c["sresp"]
    h, w = img.shape
    col, c_first, p_start, p_end, half = c["col"], c["c_first"], c["p_start"], c["p_end"], c["half"]
    angle_deg, theta, tip, axis, roi_c = c["angle_deg"], c["theta"], c["tip"], c["axis"], c["roi_c"]
    u = c["fit"].direction
    s_tip = float(col)                          # ROI column of the tip
    seg_len = max(s_tip - c_first, 0.0)         # shaft from its first inlier to the tip
    # background statistics only from responses at least a kernel radius inside the frame
    # or sector
    valid_bg = _angle._valid_region(img.shape, c["support"], kr,
                                    out=_buffer("locate_valid_bg", img.shape, np.uint8)).view(np.uint8)
    svalid = _roi.crop_strip(valid_bg, p_start, p_end, half, pad_px=kr,
                             interpolation=cv2.INTER_NEAREST).image
    contrast = _line_contrast(sresp, half, lambd, kr + c_first, kr + s_tip, svalid)
    z_line = _angle.line_z(c["pre"], c["valid"], angle_deg, tip, c["sigma"], lambd, search=c["search"])
    # a line lying along a bright horizontal band (a layer) rather than crossing it
    dist_h = min(angle_deg, 180.0 - angle_deg)
    layer_frac = 0.0
    row_level = c["row_level"]
    if dist_h < P["layer_guard_deg"]:
        ok_lv = np.isfinite(row_level)
        if ok_lv.any():
            lv = row_level[ok_lv]
            med_lv = float(np.median(lv))
            mad_lv = float(np.median(np.abs(lv - med_lv))) * 1.4826
            bright = row_level > med_lv + max(10.0, 3.0 * mad_lv)
            cs_ = np.linspace(c_first, max(s_tip, c_first + 1), 64)
            ys = np.clip(np.round((p_start + cs_[:, None] * u)[:, 1]).astype(int), 0, h - 1)
            layer_frac = float(bright[ys].mean())
    c0i, c1i = int(max(c_first, 0)), int(max(s_tip, c_first + 1))
    occupancy = float((tbin[:, c0i:c1i + 1] > 0).any(axis=0).mean()) if c1i > c0i else 0.0
    score = (_sigmoid((z_line - Z0) / Z_SCALE) * _sigmoid((contrast - C0) / C_SCALE)
             * _sigmoid((seg_len - L0) / L_SCALE))
    _lap(c, "score")
    inter = c["inter"]
    if inter is not None:
        inter.update(roi_strip=c["strip"].image, tip_gabor=c["sresp_full"], tip_median=c["tmed"],
                     tip_binary=tbin, tip_map=c["tm"].prob, contrast=contrast, occupancy=occupancy,
                     z=z_line, layer_fraction=layer_frac, length_px=seg_len,
                     centre_shift_px=c["shift"], tip_thresholds=c["thr"], fit=c["fit"],
                     tip_map_col=c["col_map"], tip_run_col=c["col_run"], tip_col=col)
    if seg_len < c["min_len"]:
        return _fail(c, "axis too short", score=min(score, 0.49), angle_deg=angle_deg, theta=theta,
                     axis=axis, tip=tip, roi=roi_c)
    if layer_frac > 0.5:
        return _fail(c, "line lies along a bright horizontal layer", score=min(score, 0.49),
                     angle_deg=angle_deg, theta=theta, axis=axis, tip=tip, roi=roi_c)
    if score < P["score_threshold"]:
        return _fail(c, "no line-like structure (low line contrast)", score=score,
                     angle_deg=angle_deg, theta=theta, axis=axis, tip=tip, roi=roi_c)
    T, pixel_mm = c["T"], c["pixel_mm"]
    T["total"] = (time.perf_counter() - c["t_all"]) * 1e3
    c["result"] = Localization(found=True, angle_deg=float(angle_deg), axis=axis, tip=tip,
                               tip_mm=None if pixel_mm is None else tip * pixel_mm,
                               score=float(score), reason="", theta_deg=theta, roi=roi_c,
                               pixel_mm=pixel_mm, timings_ms=T, intermediates=inter)
    c["done"] = True


#: The localizer's processing steps in order: (stage name, function, Table 3 rows covered).
STAGE_TABLE = (
    ("read", _st_read, "image read"),
    ("preprocess", _st_preprocess, "(ours: support, row-level subtraction)"),
    ("angle", _st_angle, "(ours: angle search; the source uses the quadrant method)"),
    ("gabor", _st_gabor, "Gabor filter"),
    ("median", _st_median, "median filter"),
    ("threshold", _st_threshold, "Otsu thresholding + parameter tuning"),
    ("ransac", _st_ransac, "morphological opr. + RANSAC line fitting"),
    ("gabor 2", _st_gabor2, "Gabor filter (2nd)"),
    ("threshold 2", _st_threshold2, "median filter + Otsu + parameter tuning (2nd)"),
    ("tip", _st_tip, "needle tip estimation"),
    ("score", _st_score, "(ours: confidence)"),
)


def localizer_stages(pixel_mm: float | None = None, entry: str | None = None, *, rng=0,
                     return_intermediates: bool = False, **params) -> list:
    """The steps of :func:`locate` as :class:`needleloc.pipeline.Stage` s.

    Running them in order on ``ctx = {"frame": image}`` leaves
    ``ctx["result"]`` equal to ``locate(image, pixel_mm, entry, rng=rng, ...)``
    (:func:`locate` itself runs them). Arguments as for :func:`locate`; an int
    ``rng`` seeds every frame alike, a Generator is shared by the frames in
    their order. Stage names: see :data:`STAGE_TABLE` (the Table 3 rows each
    covers). A frame that ends early ("no needle") sets ``ctx["done"]``.
    """
    from needleloc.pipeline import Stage

    pixel_mm, P = _check_args(pixel_mm, entry, params)

    def init(c):
        t = time.perf_counter()
        c.update(P=P, pixel_mm=pixel_mm, entry=entry, rng=rng, T={}, t_all=t, t0=t,
                 inter={} if return_intermediates else None)
        c.setdefault("_thread_local", set())

    def first(c, fn=STAGE_TABLE[0][1]):
        init(c)
        fn(c)

    def timed(fn):
        def run(c):
            c["t0"] = time.perf_counter()     # waits between stages (pipeline queues) not counted
            fn(c)
        return run

    stages = [Stage(STAGE_TABLE[0][0], first)]
    stages += [Stage(name, timed(fn)) for name, fn, _ in STAGE_TABLE[1:]]
    return stages


def locate(image, pixel_mm: float | None = None, entry: str | None = None, *, rng=0,
           return_intermediates: bool = False, **params) -> Localization:
    """Locate the needle axis and tip in one frame.

    Parameters
    ----------
    image : array_like
        Greyscale frame (converted by :func:`needleloc.io.as_gray_u8`).
    pixel_mm : float or None
        Pixel spacing (mm per px). Sets the Gabor scale for a 22G needle and
        gives ``tip_mm``; None assumes 0.06 mm/px for the scale and returns no mm.
    entry : {None, "left", "right"}
        None: automatic angle search. "left"/"right": the source's quadrant
        method (initial theta 135 / 225, eq. 13). Ignored when ``angle_deg``
        is given.
    rng : None, int or Generator
        RANSAC seed; the default 0 makes the answer deterministic.
    return_intermediates : bool
        Keep the stage images in ``intermediates``.
    **params
        Overrides of :data:`DEFAULTS`. Among them ``angle_deg`` (float or
        None, deg, ``atan2(dy, dx)`` taken mod 180): the known insertion angle
        (thesis 4.2.2). The angle search is skipped, the Gabor orientation is
        ``theta = angle_deg + 90`` and RANSAC keeps hypotheses within
        ``known_angle_tol_deg`` (default 3 deg) of it; the returned angle is
        the refit's. Non-finite values raise ``ValueError``, non-numbers
        ``TypeError``. None (default): the search, results unchanged.

    Returns
    -------
    Localization
        A frame without a needle gives ``found=False`` and a reason; bad
        input (wrong type or shape) raises ``TypeError`` / ``ValueError``.
    """
    stages = localizer_stages(pixel_mm, entry, rng=rng,
                              return_intermediates=return_intermediates, **params)
    c = {"frame": image}
    for st in stages:
        st.fn(c)
        if c.get("done"):
            break
    return c["result"]


def _s_to_border(p, d, shape):
    """Distance (px) from ``p`` along unit ``d`` to the image border (>= 0)."""
    q = border_point(p, d, shape)
    return float(max((q - p) @ d, 0.0))
