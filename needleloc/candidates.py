"""Needle axis candidates: several straight bright ridges, not one best angle.

A needle in a B-mode image is a bright *ridge* (darker on both sides) along a
straight *segment*. Real frames hold other straight bright structures --
the edge of a fan, the container bottom, fascia, the probe surface -- and the
single strongest line is often one of them. This stage therefore keeps
several hypotheses, each a finite segment with an angle and an offset, and
leaves the choice to the evidence (:mod:`needleloc.evidence`) and the score
(:mod:`needleloc.score`).

Method, on a reduced copy of the frame at each of the bank's scales
(:class:`CandidateSettings`):

1. **Ridge bank.** The frame, with everything outside the imaging region set
   to the region's median grey level, is reduced by ``factor`` (block means)
   and smoothed by Gaussian derivatives of ``sigma`` px (the even, second
   order and the odd, first order filters of the Hessian / gradient pair;
   the even-odd pair is the local phase of the same scale-space that the
   Gabor bank samples, eqs. 8-12). At each pixel the eigenvalues
   ``l1 <= l2`` of the Hessian give the curvature across (``l1``) and along
   (``l2``) the local structure, the eigenvectors its direction. The ridge
   strength is

       R = max(0, sigma^2 (-l1) - sigma^2 |l2| - k_edge sigma |grad|)

   -- large on a bright line (strong negative curvature across, none along,
   no gradient at its centre), zero on a step edge (where
   ``sigma |grad| >= sigma^2 |l1|``, the odd response dominates the even one),
   on a blob (``l2`` as negative as ``l1``) and on flat speckle. R is
   expressed in units of the speckle's own curvature spread (1.4826 MAD of
   ``sigma^2 l1`` over the region, at least ``NOISE_FLOOR``: a frame without
   speckle has none), so one threshold serves every gain.
2. **Voting.** Every pixel with ``R >= vote_level`` votes, with weight R,
   for the line through it along its own ridge direction, in a Hough
   accumulator of angle (1 deg) and offset (1 px), spread over
   ``+-angle_spread_deg`` with Gaussian weights; the accumulator is smoothed
   and its local maxima, kept ``nms_angle_deg`` and ``nms_offset`` (in
   ``sigma``) apart, are the candidate lines. Orientation-consistent votes make
   straight ridges stand out of speckle, whose ridges point every way.
3. **Segment.** Along each candidate line R is sampled (1 px steps), weighed
   by how well the local ridge direction agrees with the line's
   (``max(0, cos 2 d)`` for a direction difference ``d``: a layer the line
   crosses adds nothing), and the best segment is the maximum-sum run of
   ``R - segment_bias`` (Kadane's algorithm, as one cumulative sum): a finite
   straight piece whose ends need not touch the frame's border. Its proximal
   end is the upper one (nearer the probe), its distal end (the tip side) the
   deeper one.

Segments on one line (found at two scales, or twice at one) are merged:
one that overlaps a stronger one is the same structure and is dropped; one
that continues it across a gap of at most ``join_gap`` expected shaft widths
(a shaft crossing a bright layer, where the ridge turns with the layer, or
an anechoic gap) joins it into one longer segment. The strongest
``max_candidates`` segments over all scales, and the strongest of every 30-deg
sector of angle, are returned, in full-resolution pixel coordinates. Hints restrict the search: an angle range (a needle guide, the
entry side, the previous frame's axis) removes accumulator bins; a region of
interest removes votes and the segments that lie mostly outside it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from needleloc.peaks import refine_peak

__all__ = ["CandidateSettings", "RidgeMaps", "LineCandidate", "ridge_maps", "ridge_bank",
           "line_candidates", "angle_in_range", "angle_diff_deg"]


@dataclass(frozen=True)
class CandidateSettings:
    """Parameters of the candidate stage (see the module docstring).

    Attributes
    ----------
    sigma_work : float
        Gaussian scale of the ridge filter in reduced pixels.
    scales : tuple of float
        Multiples of the base reduction factor: the needle's expected echo
        width, twice and four times it (thick biopsy needles, and the shaft as
        a low-frequency probe images it: its echo is as wide as the point
        spread function, several times the needle's diameter at 3-5 MHz).
    work_min_px : int
        The reduced copy is never smaller than this on its long side (px).
    k_edge : float
        Weight of the gradient (odd) term that cancels step edges.
    k_along : float
        Weight of the along-line curvature term that cancels blobs.
    vote_level : float
        Smallest ridge strength that votes (speckle curvature units).
    angle_spread_deg : int
        Votes spread over this many 1-deg bins on each side.
    nms_angle_deg : float
        Peaks of the accumulator closer than this in angle ...
    nms_offset : float
        ... and than this many ``sigma_work`` in offset are one peak.
    peaks_per_scale : int
        Accumulator peaks examined per scale.
    segment_bias : float
        Subtracted from R before the maximum-sum segment (speckle units).
    min_length : float
        Shortest segment kept, in ``sigma_work`` units of its scale.
    max_candidates : int
        Candidates returned (strongest first), plus the strongest of every
        ``sector_deg`` of angle that is not among them.
    edge_margin : float
        Responses closer than this many ``sigma_work`` to the imaging region's
        boundary are ignored (the outside is filled with the region's median,
        so the boundary itself is no edge; a needle can run along it).
    sector_deg : float
        Width of the angle sectors each of which contributes its strongest line
        (so that long tissue layers at one angle cannot crowd out a short
        shaft at another).
    join_gap : float
        Collinear segments at most this many expected shaft widths apart are
        one segment (see the module docstring).
    """

    sigma_work: float = 1.5
    scales: tuple = (1.0, 2.0, 4.0)
    work_min_px: int = 120
    k_edge: float = 1.0
    k_along: float = 0.5
    vote_level: float = 1.5
    angle_spread_deg: int = 2
    nms_angle_deg: float = 5.0
    nms_offset: float = 2.0
    peaks_per_scale: int = 6
    segment_bias: float = 1.0
    min_length: float = 6.0
    max_candidates: int = 10
    sector_deg: float = 30.0
    edge_margin: float = 0.7
    join_gap: float = 15.0

    def __post_init__(self):
        if not self.sigma_work > 0:
            raise ValueError(f"CandidateSettings.sigma_work must be > 0, got {self.sigma_work!r}")
        if not self.scales or any(not s > 0 for s in self.scales):
            raise ValueError(f"CandidateSettings.scales must be positive numbers, got {self.scales!r}")
        if self.max_candidates < 1 or self.peaks_per_scale < 1:
            raise ValueError("CandidateSettings.max_candidates and peaks_per_scale must be >= 1")


@dataclass(frozen=True, eq=False)
class RidgeMaps:
    """The ridge filter of one scale on the reduced frame.

    Attributes
    ----------
    factor : (float, float)
        Full-resolution px per reduced px in x and y.
    sigma : float
        Filter scale (reduced px).
    image : ndarray (h, w) float32
        Reduced frame (outside the region set to the region's median).
    valid : ndarray (h, w) bool
        Inside the region, at least a filter radius from its boundary.
    region : ndarray (h, w) bool
        The imaging region at this scale.
    strength : ndarray (h, w) float32
        Ridge strength R (speckle units, >= 0).
    even : ndarray (h, w) float32
        ``sigma^2 (-l1)``, the even (ridge) response (speckle units).
    odd : ndarray (h, w) float32
        ``sigma |grad|``, the odd (edge) response (speckle units).
    direction_deg : ndarray (h, w) float32
        Local line direction ``atan2(dy, dx) mod 180`` (deg).
    noise : float
        The speckle unit (grey levels per reduced px^2 x sigma^2).
    """

    factor: tuple
    sigma: float
    image: np.ndarray
    valid: np.ndarray
    region: np.ndarray
    strength: np.ndarray
    even: np.ndarray
    odd: np.ndarray
    direction_deg: np.ndarray
    noise: float

    def to_full(self, xy) -> np.ndarray:
        """Reduced ``[x, y]`` -> full-resolution px (pixel centres)."""
        p = np.asarray(xy, dtype=float)
        return np.stack([(p[..., 0] + 0.5) * self.factor[0] - 0.5,
                         (p[..., 1] + 0.5) * self.factor[1] - 0.5], axis=-1)

    def to_work(self, xy) -> np.ndarray:
        """Full-resolution ``[x, y]`` -> reduced px."""
        p = np.asarray(xy, dtype=float)
        return np.stack([(p[..., 0] + 0.5) / self.factor[0] - 0.5,
                         (p[..., 1] + 0.5) / self.factor[1] - 0.5], axis=-1)


@dataclass(frozen=True, eq=False)
class LineCandidate:
    """One straight bright segment: a needle hypothesis.

    Attributes
    ----------
    start, end : ndarray (2,)
        Segment ends ``[x, y]`` (full-resolution px); ``start`` is the upper
        (proximal) end, ``end`` the deeper (distal, tip-side) one.
    angle_deg : float
        ``atan2(dy, dx) mod 180`` of start -> end (deg).
    votes : float
        Hough accumulator value of the line (speckle units x px).
    gain : float
        Maximum-sum value of the segment (speckle units x px).
    scale : int
        Index of the bank scale that found it.
    """

    start: np.ndarray
    end: np.ndarray
    angle_deg: float
    votes: float
    gain: float
    scale: int

    @property
    def direction(self) -> np.ndarray:
        d = self.end - self.start
        n = float(np.hypot(*d))
        return d / n if n > 0 else np.array([1.0, 0.0])

    @property
    def normal(self) -> np.ndarray:
        d = self.direction
        return np.array([-d[1], d[0]])

    @property
    def length_px(self) -> float:
        return float(np.hypot(*(self.end - self.start)))


def angle_diff_deg(a, b):
    """Smallest difference between line angles ``a`` and ``b`` (deg, modulo 180)."""
    d = np.mod(np.asarray(a, dtype=float) - np.asarray(b, dtype=float) + 90.0, 180.0) - 90.0
    return np.abs(d)


def angle_in_range(a, lo: float, hi: float):
    """Whether line angle(s) ``a`` (deg, mod 180) lie in ``[lo, hi]`` taken mod 180
    (``lo > hi`` wraps through 0, e.g. ``(170, 10)``)."""
    a = np.mod(np.asarray(a, dtype=float), 180.0)
    lo, hi = lo % 180.0, hi % 180.0
    if lo <= hi:
        return (a >= lo) & (a <= hi)
    return (a >= lo) | (a <= hi)


#: smallest speckle unit of :func:`ridge_maps` (grey levels per px^2 x sigma^2)
NOISE_FLOOR = 0.5


def _gauss_kernels(sigma: float):
    r = max(int(math.ceil(3.5 * sigma)), 1)
    t = np.arange(-r, r + 1, dtype=np.float64)
    g = np.exp(-t * t / (2 * sigma * sigma))
    g /= g.sum()
    g1 = -t / sigma ** 2 * g                      # d/dt of the Gaussian
    g2 = (t * t / sigma ** 4 - 1.0 / sigma ** 2) * g
    g2 -= g2.mean()                               # exactly zero response to a constant
    # sepFilter2D correlates: flip the odd kernel to convolve
    return g.astype(np.float32), g1[::-1].astype(np.float32).copy(), g2.astype(np.float32)


def _mod180(a):
    """``a`` (float32, in [0, 540)) modulo 180 in place: the bits of ``np.fmod(a, 180)``.

    Subtracting 180 from a float32 of at least 180 is exact (both are multiples of
    the larger one's unit in the last place), as ``fmod`` is, so the results are
    equal; on a 154 x 206 map it takes 0.02 ms where ``np.fmod`` takes 0.57 (C's
    ``fmodf``, element by element).
    """
    for _ in range(2):
        cv2.subtract(a, 180.0, dst=a, mask=cv2.compare(a, 180.0, cv2.CMP_GE))
    return a


def _hypot(x, y):
    """``sqrt(x^2 + y^2)`` element-wise (float32), the same bits wherever the arrays lie in memory."""
    out = np.multiply(x, x)
    out += y * y
    return np.sqrt(out, out=out)


def ridge_maps(image, valid, sigma: float, factor=(1.0, 1.0), *, k_edge: float = 1.0,
               k_along: float = 0.5, region=None) -> RidgeMaps:
    """Ridge strength and direction of a (reduced) image at one scale.

    Parameters
    ----------
    image : ndarray (h, w) float32
        The reduced frame, outside the region already filled.
    valid : ndarray (h, w) bool
        Where responses count (inside the region, away from its boundary).
    sigma : float
        Gaussian scale (px of ``image``).
    factor : (float, float)
        Full-resolution px per px of ``image`` (kept in the result).
    k_edge, k_along : float
        See :class:`CandidateSettings`.
    region : ndarray (h, w) bool or None
        The imaging region at this scale (default: ``valid``).

    Returns
    -------
    RidgeMaps
    """
    S = np.ascontiguousarray(image, dtype=np.float32)
    g, g1, g2 = _gauss_kernels(sigma)
    b = cv2.BORDER_REFLECT
    ixx = cv2.sepFilter2D(S, cv2.CV_32F, g2, g, borderType=b)
    iyy = cv2.sepFilter2D(S, cv2.CV_32F, g, g2, borderType=b)
    ixy = cv2.sepFilter2D(S, cv2.CV_32F, g1, g1, borderType=b)
    ix = cv2.sepFilter2D(S, cv2.CV_32F, g1, g, borderType=b)
    iy = cv2.sepFilter2D(S, cv2.CV_32F, g, g1, borderType=b)
    half_tr = cv2.add(ixx, iyy)
    half_tr *= np.float32(0.5)
    dif = cv2.subtract(ixx, iyy)
    dif *= np.float32(0.5)
    # numpy, not cv2.magnitude: OpenCV's vector and scalar paths round the last bit
    # differently, and which elements take which path depends on where its arrays lie in
    # memory, so the same frame gave maps 1e-6 apart from call to call (and, through the
    # direction bins and the Hough votes, scores up to 0.09 apart); numpy's element-wise
    # multiply, add and sqrt give the same bits for the same input
    disc = _hypot(dif, ixy)
    l1 = cv2.subtract(half_tr, disc)              # most negative curvature (across a bright line)
    l2 = cv2.add(half_tr, disc)
    s2 = np.float32(sigma * sigma)
    # eigenvector of l1: (l1 - iyy, ixy) or (ixy, l1 - ixx), whichever is better conditioned;
    # the line runs perpendicular to it
    big = ixx >= iyy
    vx = np.where(big, cv2.subtract(l1, iyy), ixy)
    vy = np.where(big, ixy, cv2.subtract(l1, ixx))
    line_dir = cv2.phase(vx, vy, angleInDegrees=True)
    line_dir += np.float32(90.0)
    _mod180(line_dir)
    grad = _hypot(ix, iy)
    v = np.asarray(valid, dtype=bool)
    # the speckle unit from every other pixel of the valid part (a robust spread: 1.4826 MAD)
    c = l1[::2, ::2][v[::2, ::2]]
    if c.size:
        c = c * s2
        med = float(np.median(c))
        noise = float(np.median(np.abs(c - med))) * 1.4826
    else:
        noise = 0.0
    if not noise > 0:
        noise = 1.0
    # a frame without speckle (water, a black screen around a few echoes) would make its 8-bit
    # rounding the unit, and every grey level of a shaft's halo a strong ridge: the unit is at
    # least NOISE_FLOOR (frames with speckle: 0.6-5 on every set of data/)
    noise = max(noise, NOISE_FLOOR)
    inv = np.float32(1.0 / noise)
    even = cv2.max(-l1, 0.0)
    even *= s2 * inv
    odd = grad
    odd *= np.float32(sigma) * inv
    along = cv2.absdiff(l2, 0.0)
    along *= s2 * inv
    strength = cv2.subtract(even, along * np.float32(k_along))
    strength -= odd * np.float32(k_edge)
    cv2.max(strength, 0.0, dst=strength)
    strength[~v] = 0.0
    return RidgeMaps(factor=(float(factor[0]), float(factor[1])), sigma=float(sigma), image=S,
                     valid=v, region=v if region is None else np.asarray(region, dtype=bool),
                     strength=strength, even=even, odd=odd, direction_deg=line_dir, noise=noise)


def ridge_bank(filled, region_mask, base_factor: float,
               settings: CandidateSettings = CandidateSettings()) -> tuple[RidgeMaps, ...]:
    """The ridge filter at every scale of ``settings.scales``.

    Parameters
    ----------
    filled : ndarray (H, W)
        The frame with the outside of the region set to the region's median
        (:attr:`needleloc.preprocess.Frame.filled`).
    region_mask : ndarray (H, W) bool
        The imaging region.
    base_factor : float
        Reduction for the first scale (full px per reduced px), chosen so that
        the expected needle echo is about ``2.5 sigma_work`` wide.
    settings : CandidateSettings

    Returns
    -------
    tuple of RidgeMaps, one per scale
        A scale that the ``work_min_px`` floor makes equal to the previous one
        is the same object (its candidates would be the previous scale's).
    """
    filled = np.asarray(filled)
    h, w = filled.shape
    mask = np.asarray(region_mask, dtype=bool)
    full = bool(mask.all())
    out = []
    prev = None                                   # (factor, small image, small mask) of the last scale
    for s in settings.scales:
        f = max(base_factor * float(s), 1.0)
        f = min(f, max(h, w) / float(settings.work_min_px)) if max(h, w) / f < settings.work_min_px else f
        f = max(f, 1.0)
        sw, sh = max(int(round(w / f)), 8), max(int(round(h / f)), 8)
        if out and out[-1].strength.shape == (sh, sw):
            # the size floor (work_min_px) made this scale the previous one: the same maps
            out.append(out[-1])
            continue
        # a coarser scale is reduced from the previous one (a small image, not the frame)
        src, msrc = (filled, mask) if prev is None or sw > prev[1].shape[1] else (prev[1], prev[2])
        small = cv2.resize(src, (sw, sh), interpolation=cv2.INTER_AREA).astype(np.float32)
        if full:
            msmall = np.ones((sh, sw), bool)
        else:
            msmall = cv2.resize(msrc.view(np.uint8) * np.uint8(255), (sw, sh), interpolation=cv2.INTER_AREA) > 250
        prev = (f, small, msmall)
        r = int(math.ceil(settings.edge_margin * settings.sigma_work))
        k = 2 * r + 1
        valid = cv2.erode(msmall.astype(np.uint8), np.ones((k, k), np.uint8),
                          borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
        out.append(ridge_maps(small, valid, settings.sigma_work, (w / sw, h / sh),
                              k_edge=settings.k_edge, k_along=settings.k_along, region=msmall))
    return tuple(out)


class _Votes:
    """Hough votes of the ridge pixels (angle 1 deg x offset 1 px), removable per segment.

    Every voting pixel's bins and weights (its direction +- ``angle_spread_deg``
    with Gaussian weights, its offset shared linearly between the two nearest
    offset bins) are computed once; withdrawing a segment's pixels subtracts
    exactly their share.
    """

    def __init__(self, rm: RidgeMaps, settings: CandidateSettings, angle_ok, roi_mask):
        h, w = rm.strength.shape
        sel = rm.strength >= settings.vote_level
        if roi_mask is not None:
            sel &= roi_mask
        ys, xs = np.nonzero(sel)
        # voter index of every pixel (-1: none), to find the voters near a segment by slicing
        self.where = np.full((h, w), -1, np.int64)
        self.where[ys, xs] = np.arange(len(xs))
        self.D = int(math.ceil(math.hypot(w, h) / 2.0)) + 2
        self.shape = (180, 2 * self.D + 1)
        self.xs, self.ys = xs.astype(np.float64), ys.astype(np.float64)
        self.angle_ok = angle_ok
        self.alive = np.ones(len(xs), bool)
        n = len(xs)
        sp = int(settings.angle_spread_deg)
        ncol = self.shape[1]
        if n == 0:
            self.idx = np.zeros((0, 0), np.int64)
            self.wts = np.zeros((0, 0))
            self.acc = np.zeros(self.shape)
            return
        wts = rm.strength[ys, xs].astype(np.float64)
        ang = rm.direction_deg[ys, xs].astype(np.float64)
        qx = self.xs - (w - 1) / 2.0
        qy = self.ys - (h - 1) / 2.0
        # every voter's 2 sp + 1 directions at once (n, 2 sp + 1), their sines and cosines
        # from a table of the 180 angle bins
        das = np.arange(-sp, sp + 1)
        ai = np.round(ang[:, None] + das[None, :]).astype(np.int64) % 180
        th = np.radians(np.arange(180, dtype=np.float64))
        rho = -qx[:, None] * np.sin(th)[ai] + qy[:, None] * np.cos(th)[ai] + self.D
        r0 = np.clip(np.floor(rho).astype(np.int64), 0, 2 * self.D - 1)
        fr = np.clip(rho - r0, 0.0, 1.0)
        g = wts[:, None] * np.array([math.exp(-0.5 * (da / max(sp, 1)) ** 2) for da in range(-sp, sp + 1)])
        # per voter and direction: the two offset bins and their shares, in that order
        i0 = ai * ncol + r0
        self.idx = np.stack([i0, i0 + 1], axis=2).reshape(n, -1)     # (n, 2 (2 sp + 1))
        self.wts = np.stack([g * (1.0 - fr), g * fr], axis=2).reshape(n, -1)
        self.acc = np.bincount(self.idx.ravel(), weights=self.wts.ravel(),
                               minlength=self.shape[0] * ncol).reshape(self.shape)
        if angle_ok is not None:
            self.acc[~angle_ok] = 0.0

    def peak(self, angle_range=None):
        """Strongest remaining line (of angle bins in ``[lo, hi)`` when given) ->
        (angle deg, offset index, value) or None."""
        if angle_range is None:
            flat = int(np.argmax(self.acc))
            i, j = divmod(flat, self.shape[1])
        else:
            lo, hi = int(angle_range[0]), int(min(angle_range[1], 180))
            sub = self.acc[lo:hi]
            if sub.size == 0:
                return None
            i, j = divmod(int(np.argmax(sub)), self.shape[1])
            i += lo
        v = float(self.acc[i, j])
        if not v > 0:
            return None
        return refine_peak(self.acc[:, j], i, circular=True) % 180.0, refine_peak(self.acc[i], j), v

    def remove_near(self, a, b, radius):
        """Withdraw the votes of the pixels within ``radius`` of the segment a-b (reduced px)."""
        d = b - a
        L = float(np.hypot(*d))
        u = d / L if L > 0 else np.array([1.0, 0.0])
        # only pixels in the segment's bounding box can be near it
        h, w = self.where.shape
        x0 = max(int(math.floor(min(a[0], b[0]) - radius)), 0)
        x1 = min(int(math.ceil(max(a[0], b[0]) + radius)), w - 1)
        y0 = max(int(math.floor(min(a[1], b[1]) - radius)), 0)
        y1 = min(int(math.ceil(max(a[1], b[1]) + radius)), h - 1)
        if x1 < x0 or y1 < y0:
            return
        cand = self.where[y0:y1 + 1, x0:x1 + 1].ravel()
        cand = cand[cand >= 0]
        cand = cand[self.alive[cand]]
        if len(cand) == 0:
            return
        px, py = self.xs[cand] - a[0], self.ys[cand] - a[1]
        s = px * u[0] + py * u[1]
        nrm = np.abs(-px * u[1] + py * u[0])
        gone = cand[(nrm <= radius) & (s >= -radius) & (s <= L + radius)]
        if len(gone):
            self.alive[gone] = False
            # subtract their share from the accumulator cells they voted in, and only those:
            # summed per cell in the voters' order (a bincount over the cells' ranks; the
            # span between the lowest and the highest cell is thousands of cells for a few
            # dozen votes)
            cells, rank = np.unique(self.idx[gone].ravel(), return_inverse=True)
            flat = self.acc.reshape(-1)
            left = flat[cells] - np.bincount(rank, weights=self.wts[gone].ravel(), minlength=len(cells))
            np.maximum(left, 0.0, out=left)
            flat[cells] = left
            if self.angle_ok is not None:
                self.acc[~self.angle_ok] = 0.0

    def suppress(self, angle_deg, rho_index, da, dr):
        """Zero the accumulator around a peak that gave no segment."""
        i = int(round(angle_deg)) % 180
        j = int(round(rho_index))
        rows = (i + np.arange(-da, da + 1)) % 180
        self.acc[rows, max(j - dr, 0):j + dr + 1] = 0.0


def _segment(rm: RidgeMaps, angle_deg, rho, D, bias, roi_mask):
    """Best segment along the line (angle, rho) of the accumulator -> reduced-px ends + gain."""
    h, w = rm.strength.shape
    th = math.radians(angle_deg)
    d = np.array([math.cos(th), math.sin(th)])
    n = np.array([-math.sin(th), math.cos(th)])
    p0 = np.array([(w - 1) / 2.0, (h - 1) / 2.0]) + (rho - D) * n
    t = np.arange(-D, D + 1, dtype=np.float64)
    px = p0[0] + t * d[0]
    py = p0[1] + t * d[1]
    inside = (px >= 0) & (px <= w - 1) & (py >= 0) & (py <= h - 1)
    k = np.flatnonzero(inside)
    if len(k) == 0:
        return None
    # the samples inside the frame are one run of t
    t, px, py = t[k[0]:k[-1] + 1], px[k[0]:k[-1] + 1], py[k[0]:k[-1] + 1]
    vals = cv2.remap(rm.strength, px.astype(np.float32)[None, :], py.astype(np.float32)[None, :],
                     cv2.INTER_LINEAR)[0].astype(np.float64)
    # px, py lie in [0, w - 1] x [0, h - 1]: their rounding needs no clipping
    xi = np.rint(px).astype(np.intp)
    yi = np.rint(py).astype(np.intp)
    # only ridge along the line counts: a layer it crosses is a ridge the other way
    dd = np.radians(rm.direction_deg[yi, xi].astype(np.float64) - angle_deg)
    vals *= np.maximum(np.cos(2.0 * dd), 0.0)
    vals -= bias
    z = np.where(rm.valid[yi, xi], vals, -bias)
    C = np.empty(len(z) + 1)
    C[0] = 0.0
    np.cumsum(z, out=C[1:])
    mins = np.minimum.accumulate(C)
    j = int(np.argmax(C - mins))
    gain = float(C[j] - mins[j])
    i = int(np.argmin(C[:j + 1]))
    if j - i < 2 or not gain > 0:
        return None
    # a region of interest says where the needle is, not where it ends: the segment runs on
    # beyond it, but a quarter of it must lie inside
    if roi_mask is not None and float(roi_mask[yi[i:j], xi[i:j]].mean()) < 0.25:
        return None
    a = p0 + t[i] * d
    b = p0 + t[j - 1] * d
    return a, b, gain


def _same_line(c: LineCandidate, k: LineCandidate, tol_px: float, gap_px: float = 0.0) -> str:
    """How ``c`` relates to ``k``: ``"overlap"`` when it lies on the line of ``k`` (both its
    ends within ``tol_px`` of it) and overlaps it; ``"continues"`` when it lies beyond one
    of the ends of ``k``, at most ``gap_px`` away, in the same direction (within 5 deg) and
    the line through the two segments' outer ends passes within ``1.5 tol_px`` of all four
    ends (two pieces of one straight structure, each with its own small angle error);
    ``""`` otherwise."""
    n, u = k.normal, k.direction
    s0, s1 = sorted((float((c.start - k.start) @ u), float((c.end - k.start) @ u)))
    if max(abs(float((c.start - k.start) @ n)), abs(float((c.end - k.start) @ n))) <= tol_px:
        if s1 > -tol_px and s0 < k.length_px + tol_px:
            return "overlap"
    if gap_px <= 0 or angle_diff_deg(c.angle_deg, k.angle_deg) > 5.0:
        return ""
    gap = max(-s1, s0 - k.length_px)
    if not (0.0 <= gap <= gap_px):
        return ""
    pts = np.array([k.start, k.end, c.start, c.end])
    t = (pts - k.start) @ u
    a, b = pts[int(np.argmin(t))], pts[int(np.argmax(t))]
    d = b - a
    L = float(np.hypot(*d))
    if L <= 0:
        return ""
    nn = np.array([-d[1], d[0]]) / L
    return "continues" if float(np.abs((pts - a) @ nn).max()) <= 1.5 * tol_px else ""


def _joined(k: LineCandidate, c: LineCandidate) -> LineCandidate:
    """One segment from the outer end of ``k`` to that of its continuation ``c``."""
    pts = np.array([k.start, k.end, c.start, c.end])
    t = (pts - k.start) @ k.direction
    a, b = pts[int(np.argmin(t))].copy(), pts[int(np.argmax(t))].copy()
    if a[1] > b[1] or (a[1] == b[1] and a[0] > b[0]):
        a, b = b, a
    ang = float(np.degrees(np.arctan2(b[1] - a[1], b[0] - a[0])) % 180.0)
    return LineCandidate(start=a, end=b, angle_deg=ang, votes=k.votes + c.votes,
                         gain=k.gain + c.gain, scale=k.scale)


def line_candidates(bank, *, angle_range_deg=None, roi_mask=None, merge_offset_px: float = 6.0,
                    join_gap_px: float = 0.0,
                    settings: CandidateSettings = CandidateSettings()) -> tuple[LineCandidate, ...]:
    """Straight bright segments of a frame, strongest first (method in the module docstring).

    Parameters
    ----------
    bank : tuple of RidgeMaps
        From :func:`ridge_bank`.
    angle_range_deg : (float, float) or None
        Only lines with ``angle_deg`` in this range (deg, mod 180; ``lo > hi``
        wraps through 0).
    roi_mask : ndarray (H, W) bool or None
        Full-resolution region of interest: only its pixels vote, and a segment
        must lie at least a quarter inside it (it is not cut at its edge: the
        ROI says where the needle is, not where it ends).
    merge_offset_px : float
        Segments found at two scales (or twice at one) whose ends both lie
        within this distance (full-resolution px) of a stronger one's line and
        that overlap it are the same structure and are dropped. Half the expected needle echo: a shaft's
        reverberation copies, a shaft width below it, stay separate.
    join_gap_px : float
        Such a segment that continues a stronger one beyond its end, at most
        this far (full-resolution px), is joined to it.
    settings : CandidateSettings

    Returns
    -------
    tuple of LineCandidate
        At most ``settings.max_candidates``; empty when nothing line-like is
        in the frame.
    """
    angle_ok = None
    if angle_range_deg is not None:
        lo, hi = angle_range_deg
        # accumulator bin a holds lines of angle a
        angle_ok = angle_in_range(np.arange(180.0), lo, hi)
    found = []
    for si, rm in enumerate(bank):
        if any(rm is bank[k] for k in range(si)):
            continue                              # a repeated scale finds what it found before
        h, w = rm.strength.shape
        roi_small = None
        if roi_mask is not None:
            roi_small = cv2.resize(np.asarray(roi_mask, dtype=np.uint8), (w, h),
                                   interpolation=cv2.INTER_NEAREST) > 0
        votes = _Votes(rm, settings, angle_ok, roi_small)
        D = votes.D
        dr = max(int(round(settings.nms_offset * rm.sigma)), 1)
        da = int(round(settings.nms_angle_deg))
        def take(pk):
            a, rho, v = pk
            seg = _segment(rm, a, rho, D, settings.segment_bias, roi_small)
            if seg is None or np.hypot(*(seg[1] - seg[0])) < settings.min_length * rm.sigma:
                votes.suppress(a, rho, da, dr)
                if seg is not None:
                    votes.remove_near(seg[0], seg[1], settings.nms_offset * rm.sigma)
                return
            pa, pb, gain = seg
            # progressive Hough: the segment's own pixels vote no more (no spokes around it)
            votes.remove_near(pa, pb, settings.nms_offset * rm.sigma)
            votes.suppress(a, rho, 1, 1)
            fa, fb = rm.to_full(pa), rm.to_full(pb)
            if fa[1] > fb[1] or (fa[1] == fb[1] and fa[0] > fb[0]):
                fa, fb = fb, fa
            ang = float(np.degrees(np.arctan2(fb[1] - fa[1], fb[0] - fa[0])) % 180.0)
            if angle_range_deg is not None and not angle_in_range(ang, *angle_range_deg):
                return
            # gain in full-resolution px, so that scales compare
            found.append(LineCandidate(start=fa, end=fb, angle_deg=ang, votes=v * rm.factor[0],
                                       gain=gain * rm.factor[0], scale=si))

        for _ in range(settings.peaks_per_scale):
            pk = votes.peak()
            if pk is None:
                break
            take(pk)
        # then the best remaining line of every angle sector: long tissue layers at one
        # angle must not crowd out a short shaft at another
        sec = settings.sector_deg
        for lo in np.arange(0.0, 180.0, sec):
            if any(lo <= c.angle_deg < lo + sec for c in found if c.scale == si):
                continue
            pk = votes.peak(angle_range=(lo, lo + sec))
            if pk is not None:
                take(pk)
    found.sort(key=lambda c: -c.gain)
    kept: list[LineCandidate] = []
    for c in found:
        rel = [_same_line(c, k, merge_offset_px, join_gap_px) for k in kept]
        if "overlap" in rel:
            continue
        if "continues" in rel:
            j = rel.index("continues")
            kept[j] = _joined(kept[j], c)
            continue
        kept.append(c)
    # the strongest overall, and the strongest of every sector
    top = kept[:settings.max_candidates]
    for lo in np.arange(0.0, 180.0, settings.sector_deg):
        inside = [c for c in kept if lo <= c.angle_deg < lo + settings.sector_deg]
        if inside and inside[0] not in top:
            top.append(inside[0])
    kept = sorted(top, key=lambda c: -c.gain)
    return tuple(kept)
