"""The needle axis at full resolution: the source's steps on the chosen candidate.

Given the candidate line that the score chose (:mod:`needleloc.hypotheses`),
this stage runs the thesis's axis pipeline (sections 4.1-4.3, Fig. 9) at the
frame's full resolution:

1. Gabor filter (eq. 12) at ``theta = angle + 90`` on a strip of the filled
   frame along the candidate (:func:`gabor_stage`), its positive part scaled
   to 8 bits; the wavelength is the frame's (:class:`needleloc.settings.Scale`)
   times the bank scale that found the candidate (a thick shaft gets a
   longer wavelength);
2. median 7 x 7 and the thresholds of eqs. (21)-(26) from its histogram over
   the band around the candidate (:mod:`needleloc.threshold`; the histogram
   from the exact medians on a pixel grid, the binarization through the
   rank identity, no median image formed);
3. binarization with the entropy-tuned threshold (eq. 26), erosion with a line
   element along the needle and a 3 x 3 dilation (sections 4.3.1.3, 4.3.3);
   when the tuned threshold keeps too little of the shaft, the mean of Otsu
   and tuned and then Otsu's own are tried;
4. RANSAC (section 4.3.2) on the white pixels within ``band`` of the
   candidate's line, hypotheses within ``angle_tol_deg`` of its angle, and a
   total-least-squares refit of the inliers, then of the white pixels within
   ``RansacSettings.refit_width`` inlier distances, and at least a quarter of
   the kernel's own wavelength (a departure: the inlier distance lambda / 4 is
   narrower than the binarized shaft -- with a wider kernel for a thick echo
   several times narrower -- and a slice of it can lie tilted inside it);
   a line more than ``RansacSettings.max_offset_wavelengths`` across from
   where the candidate puts it is another structure in the band (the band is
   1.5 wavelengths wide, a parallel layer can lie in it) and is not taken;
5. the visible shaft: the longest run of inliers along the axis without a gap
   above ``max_gap`` px -- its first inlier is the proximal end of the visible
   shaft, its last one where the tip stage starts looking.

When no threshold gives a RANSAC line that agrees with the candidate (in angle and offset), the
candidate's own line is the axis (``AxisFit.from_candidate``).

The candidate's angle comes from the reduced ridge bank and can be a degree
or two off; a Gabor kernel turned that far from the shaft skews the response
band. :func:`refine_axis` can run steps 1-5 again with the kernel at the
fitted angle (``RansacSettings.refine_passes`` times; 0 by default): with
the refit on the whole band (step 4) the skew no longer moves the fit -- on
the development sets the second pass changed the RMS angle by -0.04 to
+0.04 deg and cost a fifth of the frame's time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from needleloc import gabor as _gabor
from needleloc import ransac as _ransac
from needleloc import roi as _roi
from needleloc import threshold as _thr
from needleloc.candidates import LineCandidate, angle_diff_deg
from needleloc.preprocess import Frame
from needleloc.region import distance_to_region_edge
from needleloc.settings import DEFAULT_SETTINGS, LocalizerSettings

__all__ = ["AxisFit", "GaborStage", "gabor_stage", "fit_axis", "refine_axis", "longest_run"]


@dataclass(frozen=True, eq=False)
class GaborStage:
    """Steps 1-2: the Gabor response at the candidate's angle and its thresholds.

    Attributes
    ----------
    angle_deg, theta_deg : float
        Candidate angle and Gabor orientation ``angle + 90`` (deg).
    sigma, lambd : float
        Gabor width and wavelength used (px).
    strip : Strip
        The frame resampled along the candidate (rows across, columns along;
        ``strip.to_image`` maps back).
    response : ndarray float32
        Eq. (12) on the strip.
    u8 : ndarray uint8
        Its positive part scaled so that the strip's maximum is 255.
    u8_scale : float
        That scale factor.
    thresholds : Thresholds
        Otsu, entropy-tuned and mean thresholds of the band's 7 x 7 medians (eqs. 21-26).
    band : float
        Half-width of the band around the candidate (px).
    """

    angle_deg: float
    theta_deg: float
    sigma: float
    lambd: float
    strip: _roi.Strip
    response: np.ndarray
    u8: np.ndarray
    u8_scale: float
    thresholds: _thr.Thresholds
    band: float


@dataclass(frozen=True, eq=False)
class AxisFit:
    """Steps 3-5: the fitted axis.

    Attributes
    ----------
    line : LineFit
        RANSAC + TLS line (point, downward direction, inliers of ``points``).
    angle_deg : float
        ``atan2(dy, dx) mod 180`` of the refit (deg).
    run : (float, float, int)
        Start and end (px along ``line.direction`` from ``line.point``) and
        inlier count of the longest run of inliers: the visible shaft.
    threshold_kind : str
    threshold : float
        The binarization threshold that gave the axis (grey level).
    binary : ndarray uint8
        Its binary strip (0/255).
    points : ndarray (n, 2)
        The white pixels fitted ``[x, y]`` px (image coordinates).
    gabor : GaborStage
    from_candidate : bool
        No RANSAC line agreed with the candidate; the axis is the candidate's.
    """

    line: _ransac.LineFit
    angle_deg: float
    run: tuple
    threshold_kind: str
    threshold: float
    binary: np.ndarray
    points: np.ndarray
    gabor: GaborStage
    from_candidate: bool = False

    @property
    def start(self) -> np.ndarray:
        """Proximal end of the visible shaft on the axis ``[x, y]`` px."""
        return self.line.point + self.run[0] * self.line.direction

    @property
    def end(self) -> np.ndarray:
        """Last inlier of the visible shaft on the axis ``[x, y]`` px."""
        return self.line.point + self.run[1] * self.line.direction


def longest_run(positions, max_gap: float) -> tuple[float, float, int]:
    """Longest run of sorted ``positions`` without a gap above ``max_gap`` -> (start, end, count)."""
    s = np.sort(np.asarray(positions, dtype=float))
    if len(s) == 0:
        return 0.0, 0.0, 0
    gaps = np.nonzero(np.diff(s) > max_gap)[0]
    starts = np.concatenate([[0], gaps + 1])
    ends = np.concatenate([gaps, [len(s) - 1]])
    counts = ends - starts + 1
    k = int(np.argmax(counts))
    return float(s[starts[k]]), float(s[ends[k]]), int(counts[k])


def _strip_span(frame: Frame, candidate: LineCandidate, margin: float):
    """Ends ``(p_start, p_end)`` of the strip along the candidate's line: the segment
    extended by ``margin`` px at both ends, within the region (and the frame)."""
    u = candidate.direction
    back = distance_to_region_edge(candidate.start, -u, frame.region.mask)
    ahead = distance_to_region_edge(candidate.end, u, frame.region.mask)
    p0 = candidate.start - min(margin, back) * u
    p1 = candidate.end + min(margin, ahead) * u
    return p0, p1


def gabor_stage(frame: Frame, candidate: LineCandidate, *, width_factor: float = 1.0,
                settings: LocalizerSettings = DEFAULT_SETTINGS) -> GaborStage:
    """Steps 1-2 of the module docstring on a strip along ``candidate``.

    The frame is resampled along the candidate's line (the segment extended by
    half its length, at least 4 wavelengths, within the region) into a strip
    ``2 (band + kernel radius) + 1`` rows high (:func:`needleloc.roi.crop_strip`);
    in the strip the needle runs along the columns, so eq. (12) at
    ``theta = angle + 90`` is the separable theta = 90 filter of the strip --
    the same convolution, up to the resampling. The thresholds of eqs.
    (21)-(26) come from the 7 x 7 medians of the band rows (the shaft's
    neighbourhood, not the whole frame: a bright membrane elsewhere does not
    move them).

    Parameters
    ----------
    frame : Frame
    candidate : LineCandidate
    width_factor : float
        Multiplies the frame's Gabor sigma and wavelength (the bank scale that
        found the candidate); the band's half-width is the frame's
        (``Scale.band``) or 1.5 of these wavelengths, whichever is wider.
    settings : LocalizerSettings
    """
    sc = frame.scale
    sigma, lambd = sc.sigma * width_factor, sc.lambd * width_factor
    # the band: the frame's, or 1.5 wavelengths of the scaled kernel when that is wider (a
    # thick shaft); not the frame's floor of 20 px times the factor, which on a coarse
    # frame reaches a fan's edge 100 px away
    band = max(sc.band, 1.5 * lambd)
    kr = int(math.ceil(3 * sigma))
    half = int(math.ceil(band)) + kr
    p0, p1 = _strip_span(frame, candidate, max(0.5 * candidate.length_px, 4.0 * lambd))
    # along the shaft the filter is a Gaussian of sigma px: columns every sigma / 6 px (at
    # most 2) lose nothing of it and halve the work
    step = min(2.0, max(sigma / 6.0, 1.0))
    kx = int(math.ceil(3 * sigma / step))
    strip = _roi.crop_strip(frame.filled, p0, p1, half, pad_px=kx, border_value=frame.fill_value,
                            step=step)
    ty = np.arange(-kr, kr + 1, dtype=np.float64)
    tx = np.arange(-kx, kx + 1, dtype=np.float64) * step
    gy = (np.exp(-ty * ty / (2 * sigma * sigma)) * np.sin(2 * np.pi * ty / lambd)).astype(np.float32)
    # each column stands for ``step`` px along the shaft: weigh it so (eq. 12's sum over
    # 1-px steps, not a response ``step`` times smaller)
    gx = (np.exp(-tx * tx / (2 * sigma * sigma)) * step).astype(np.float32)
    # the odd (across) pass on every row, then the along pass on the band rows only;
    # sepFilter2D correlates: flip the odd factor to convolve
    rows = slice(kr, 2 * half + 1 - kr)
    v = cv2.sepFilter2D(strip.image, cv2.CV_32F, np.ones(1, np.float32), np.ascontiguousarray(gy[::-1]),
                        borderType=cv2.BORDER_REFLECT)
    resp = np.zeros_like(v)
    resp[rows] = cv2.sepFilter2D(np.ascontiguousarray(v[rows]), cv2.CV_32F, gx, np.ones(1, np.float32),
                                 borderType=cv2.BORDER_REFLECT)
    cols = slice(kx, resp.shape[1] - kx)
    inner = resp[rows, cols]
    mx = float(inner.max()) if inner.size else 0.0
    scale = 255.0 / mx if mx > 0 else 0.0
    u8 = cv2.multiply(resp, scale, dtype=cv2.CV_8U) if mx > 0 else np.zeros(resp.shape, np.uint8)
    u8[:kr] = 0
    u8[2 * half + 1 - kr:] = 0
    u8[:, :kx] = 0
    u8[:, resp.shape[1] - kx:] = 0
    grid = _thr.median7_grid(np.ascontiguousarray(u8[rows, cols]), int(settings.threshold.median_grid_step))
    return GaborStage(angle_deg=float(candidate.angle_deg) % 180.0,
                      theta_deg=float(_gabor.theta_from_angle(candidate.angle_deg)), sigma=sigma,
                      lambd=lambd, strip=strip, response=resp, u8=u8, u8_scale=scale,
                      thresholds=_thr.thresholds(grid), band=band)


def fit_axis(frame: Frame, candidate: LineCandidate, gab: GaborStage | None = None, *,
             width_factor: float = 1.0, settings: LocalizerSettings = DEFAULT_SETTINGS,
             rng=0, threshold_kinds=None) -> AxisFit:
    """The axis of the needle near ``candidate`` (steps 3-5).

    When no threshold gives a RANSAC line within ``angle_tol_deg`` of the
    candidate (a shaft too faint for the binarization, or another structure
    in the band), the candidate's own line is the axis (``from_candidate``):
    the candidate stage has already seen the shaft.

    Parameters
    ----------
    frame : Frame
    candidate : LineCandidate
        The chosen hypothesis; its line centres the band and its angle the
        RANSAC prior.
    gab : GaborStage or None
        Steps 1-2 (computed when None).
    width_factor : float
        See :func:`gabor_stage`.
    settings : LocalizerSettings
    rng : None, int or Generator
        RANSAC seed (default 0: the same frame always gives the same axis).
    threshold_kinds : sequence of str or None
        The binarizations tried, in order; None: ``settings.threshold.kind``,
        then ``"mean"`` and ``"otsu"`` (step 3). A threshold at or above the
        largest grey level (an entropy-tuned one clipped at 255) keeps nothing
        and is skipped.

    Returns
    -------
    AxisFit
    """
    if gab is None:
        gab = gabor_stage(frame, candidate, width_factor=width_factor, settings=settings)
    rs = settings.ransac
    lambd, strip = gab.lambd, gab.strip
    r_thr = frame.scale.ransac_threshold * width_factor
    max_gap = frame.scale.max_gap * width_factor
    min_run = 4.0 * lambd
    kr = int(math.ceil(3 * gab.sigma))
    # the line element runs along the strip's columns, which are strip.step px apart
    erode_len = max(int(round(lambd / 2 / strip.step)), 3)
    if threshold_kinds is None:
        kinds = [settings.threshold.kind] + [k for k in ("mean", "otsu") if k != settings.threshold.kind]
    else:
        kinds = list(threshold_kinds)
    # where the RANSAC line should lie: on the odd response's positive lobe, lambda / 4 to the
    # (cos theta, sin theta) side of the candidate's ridge (the candidate's own line below)
    th = math.radians(gab.theta_deg)
    lobe = (lambd / 4.0) * np.array([math.cos(th), math.sin(th)])
    expected = 0.5 * (candidate.start + candidate.end) + lobe
    best = None
    for kind in kinds:
        if gab.thresholds.get(kind) >= 255.0:
            continue                               # nothing is above it
        # in the strip the needle is horizontal: the line element runs along the rows
        b, t_used = _thr.binarize(gab.u8, kind, angle_deg=0.0, line_length_px=erode_len,
                                  thr=gab.thresholds, median=True)
        b[:kr] = 0
        b[b.shape[0] - kr:] = 0
        pts_s = cv2.findNonZero(b)
        if pts_s is None:
            continue
        pts_s = pts_s.reshape(-1, 2).astype(np.float64)
        # strip (col, row) -> image (x, y)
        pts = strip.to_image(pts_s[:, 1], pts_s[:, 0])
        f = _ransac.ransac_line(pts, threshold_px=r_thr, max_trials=rs.trials, min_inliers=rs.min_inliers,
                                rng=rng, angle_prior_deg=candidate.angle_deg, angle_tol_deg=rs.angle_tol_deg,
                                refit_threshold_px=None if rs.refit_width <= 1.0 else
                                max(rs.refit_width * r_thr, lambd / 4.0))
        if f is None or angle_diff_deg(f.angle_deg, candidate.angle_deg) > rs.angle_tol_deg:
            continue
        if abs(float(f.distance(expected))) > rs.max_offset_wavelengths * lambd:
            continue                               # a parallel structure elsewhere in the band
        s_in = (pts[f.inliers] - f.point) @ f.direction
        run = longest_run(s_in, max_gap)
        cand = (kind, b, t_used, pts, f, run)
        if best is None or run[1] - run[0] > best[5][1] - best[5][0]:
            best = cand
        if run[2] >= rs.min_inliers and run[1] - run[0] >= min_run:
            best = cand
            break
    if best is not None and best[5][2] >= rs.min_inliers:
        kind, b, t_used, pts, f, run = best
        return AxisFit(line=f, angle_deg=f.angle_deg, run=run, threshold_kind=kind, threshold=t_used,
                       binary=b, points=pts, gabor=gab, from_candidate=False)
    # the candidate's own line, on the lobe as a RANSAC line would be
    u = candidate.direction
    point = expected
    half_len = 0.5 * candidate.length_px
    line = _ransac.LineFit(point=point, direction=u, inliers=np.zeros(0, bool), n_inliers=0,
                           angle_deg=candidate.angle_deg, rms_px=float("nan"),
                           extent=(-half_len, half_len), n_trials=0)
    return AxisFit(line=line, angle_deg=candidate.angle_deg, run=(-half_len, half_len, 0),
                   threshold_kind="none", threshold=float("nan"),
                   binary=np.zeros_like(gab.u8), points=np.zeros((0, 2)), gabor=gab, from_candidate=True)


def refine_axis(frame: Frame, axis: AxisFit, candidate: LineCandidate, *, width_factor: float = 1.0,
                settings: LocalizerSettings = DEFAULT_SETTINGS, rng=0) -> AxisFit:
    """Steps 1-5 again with the Gabor kernel at the fitted angle (module docstring).

    Parameters
    ----------
    frame : Frame
    axis : AxisFit
        From :func:`fit_axis`.
    candidate : LineCandidate
        The hypothesis ``axis`` was fitted on (its extent along the line is kept).
    width_factor : float
        The Gabor kernel's, see :func:`gabor_stage` (the fit itself keeps the
        frame's inlier distance and gap, as :func:`needleloc.locate.locate` does).
    settings : LocalizerSettings
        ``settings.ransac.refine_passes`` passes.
    rng : None, int or Generator
        RANSAC seed.

    Returns
    -------
    AxisFit
        The last pass's fit; the previous one when it came from the candidate,
        or a pass finds no RANSAC line, one more than 2 deg from it or a visible
        run less than 0.8 times as long (then it found another structure).
    """
    for _ in range(settings.ransac.refine_passes):
        if axis.from_candidate:
            break
        f = axis.line
        u = f.direction
        th = math.radians(axis.gabor.theta_deg)
        # the fitted line runs on the odd response's positive lobe, lambda / 4 beside the shaft
        on_shaft = f.point - (axis.gabor.lambd / 4.0) * np.array([math.cos(th), math.sin(th)])
        a = on_shaft + float((candidate.start - f.point) @ u) * u
        b = on_shaft + float((candidate.end - f.point) @ u) * u
        if a[1] > b[1] or (a[1] == b[1] and a[0] > b[0]):
            a, b = b, a
        turned = LineCandidate(start=a, end=b, angle_deg=float(f.angle_deg), votes=candidate.votes,
                               gain=candidate.gain, scale=candidate.scale)
        gab = gabor_stage(frame, turned, width_factor=width_factor, settings=settings)
        # the binarization that gave the first fit (the others were tried already)
        again = fit_axis(frame, turned, gab, settings=settings, rng=rng, threshold_kinds=(axis.threshold_kind,))
        # a refinement, not a new search: the turned kernel must find the same shaft
        if (again.from_candidate or angle_diff_deg(again.angle_deg, axis.angle_deg) > 2.0
                or again.run[1] - again.run[0] < 0.8 * (axis.run[1] - axis.run[0])):
            break
        axis, candidate = again, turned
    return axis
