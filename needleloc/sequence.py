"""Needle insertion angle from a frame sequence (thesis section 4.2.2, eqs. 14-19, Fig. 13).

At the beginning of an insertion the probe and the tissue are assumed still,
so the only thing that changes between two frames ``k`` apart is the needle:
the frame difference (eq. 14) shows the shaft segment inserted in between.
The pipeline of :func:`sequence_angle`:

1. ``I_n = I[kn] - I[k(n-1)]``, n = 1, 2, ... (eq. 14, :func:`frame_difference`);
2. each difference is binarized (:func:`binarize_difference`: smoothing,
   Otsu's threshold used directly -- section 4.3.1.2 says so for difference
   images -- a morphological opening, and the largest connected component);
   a pair whose component has fewer than ``min_pixels`` pixels or is not
   elongated (major/minor axis ratio < ``min_elongation``: nothing moved, the
   component is noise) is skipped; the binaries of the other pairs are
   accumulated (logical OR: "the sum of the difference images");
3. principal component analysis of the white pixels' coordinates (eqs. 15-17,
   :func:`pca_axis`) gives the insertion angle (eqs. 18-19, corrected, see
   below);
4. refinement as in Fig. 13 (d-e): the Gabor filter (eq. 12) at
   ``theta = angle + 90`` on the accumulated difference, Otsu, and a RANSAC
   line fit with the PCA angle as prior.

:func:`difference_tip` and :class:`DifferenceLocator` use the same
assumption to localize the needle axis and tip in every frame of a sequence
from its difference to a needle-free reference frame (a measurement for the
tracker, :mod:`needleloc.track`). :func:`synthetic_sequence` makes test
sequences with a fixed speckle background.

Sign of the difference
----------------------
``frame_difference(frame_a, frame_b)`` is ``frame_b - frame_a`` with
``frame_a`` the EARLIER frame ``I[k(n-1)]`` and ``frame_b`` the later one
``I[kn]`` (float32, grey levels, signed). The needle is a strong specular
reflector, brighter than the speckle it covers, so where it APPEARS (the
segment inserted between the two frames) the difference is positive; where it
is withdrawn (retraction) it is negative. The speckle near the shaft also
decorrelates (the needle echoes interfere with the medium's within the
point-spread function), and the electronic noise differs from frame to
frame: both give differences of either sign. The default is therefore the
positive part (``part="positive"``, the needle appearing: the insertion,
when the thesis estimates the angle); the absolute value (``"abs"``) also
keeps a withdrawn shaft but doubles the noise that reaches Otsu's
threshold. Measured on ``data/sequence`` (true angle 35 deg), refined angle
positive / abs: k = 30: 35.29 / 35.48 deg; k = 20: 35.54 / 28.70; k = 10:
36.52 / no pair accepted; k = 5: 35.13 / 35.86 (with abs the noise of
frame pairs where the needle hardly moved forms large components).
``"negative"`` (retraction only) is available too.

Eqs. (18)-(19) as printed, and the mapping used here
----------------------------------------------------
The thesis takes the major eigenvector ``v = (v11, v21)`` (its eq. 17, first
column), ``theta_m = -atan(-v21 / v11)`` (eq. 18) and ``theta = theta_m + pi``
(eq. 19) as the Gabor orientation. :func:`eq18_19_literal` implements this
verbatim. With ``v`` in a y-up frame (``v21 = -dy`` for an image direction
``(dx, dy)``, rows growing downward) it gives ``theta = 180 - a`` for a needle
at ``a = angle_deg`` < 90 and ``360 - a`` for ``a`` > 90, whereas the Gabor
orientation that enhances that needle is ``a + 90`` (needleloc.gabor
convention, :func:`needleloc.gabor.theta_from_angle`). The two agree only at
45 and 135 deg, which is where the source's examples lie (Fig. 13: 135.34
deg); at 30 deg the printed formula is 30 deg off. (With ``v`` in image
coordinates, rows down, it gives ``a + 180``: right at no angle.) This module
therefore uses the corrected mapping (errata E8)::

    angle_deg = atan2(v_y, v_x) mod 180     (image coordinates, y = row, down)
    theta_deg = angle_deg + 90              (Gabor orientation, deg in [90, 270))

which is invariant to the eigenvector's sign (mod 180).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from needleloc import gabor as _gabor

__all__ = ["frame_difference", "difference_part", "binarize_difference", "PcaAxis", "pca_axis",
           "pca_angle", "eq18_19_literal", "SequenceAngle", "sequence_angle", "difference_tip",
           "DifferenceLocator", "SyntheticSequence", "synthetic_sequence", "load_frames"]

_PARTS = ("abs", "positive", "negative", "signed")


# ----------------------------------------------------------------------------- input
def _gray(frame, name="frame"):
    """A frame (array or path) as a 2-D uint8 image (:func:`needleloc.io.as_gray_u8`)."""
    from needleloc.io import as_gray_u8, read_image

    if isinstance(frame, (str, Path)):
        return read_image(frame)
    return as_gray_u8(frame, name=name)


def load_frames(frames) -> list[np.ndarray]:
    """Read an iterable of frames (arrays or image paths) into a list of uint8 images.

    Raises :class:`needleloc.io.ImageReadError` / ``ValueError`` / ``TypeError``
    for an unreadable or invalid frame, and ``ValueError`` if the frames do not
    all have the same shape.
    """
    out = [_gray(f, name=f"frame {i}") for i, f in enumerate(frames)]
    if out and any(f.shape != out[0].shape for f in out):
        raise ValueError("all frames must have the same shape")
    return out


# ----------------------------------------------------------------------------- eq. 14
def frame_difference(frame_a, frame_b) -> np.ndarray:
    """Frame difference of eq. (14): ``I_n = I[kn] - I[k(n-1)]``.

    Parameters
    ----------
    frame_a : array_like or path
        The EARLIER frame ``I[k(n-1)]`` (converted by :func:`needleloc.io.as_gray_u8`).
    frame_b : array_like or path
        The LATER frame ``I[kn]``, same shape.

    Returns
    -------
    ndarray (H, W) float32
        ``frame_b - frame_a`` in grey levels, in [-255, 255]. Positive where the
        later frame is brighter: a needle segment inserted in between; negative
        where the needle was withdrawn (see the module docstring).
    """
    a = _gray(frame_a, "frame_a")
    b = _gray(frame_b, "frame_b")
    if a.shape != b.shape:
        raise ValueError(f"frames differ in shape: {a.shape} vs {b.shape}")
    return cv2.subtract(b, a, dtype=cv2.CV_32F)


def difference_part(diff, part: str = "positive") -> np.ndarray:
    """The part of a signed difference used for binarization (float32, >= 0 unless ``signed``).

    ``"abs"``: ``|I_n|`` (needle inserted or withdrawn), ``"positive"``:
    ``max(I_n, 0)`` (inserted), ``"negative"``: ``max(-I_n, 0)`` (withdrawn),
    ``"signed"``: unchanged.
    """
    d = np.asarray(diff, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError("diff must be a 2-D array")
    if part == "abs":
        return np.abs(d)
    if part == "positive":
        return np.maximum(d, 0.0)
    if part == "negative":
        return np.maximum(-d, 0.0)
    if part == "signed":
        return d
    raise ValueError(f"part must be one of {_PARTS}, got {part!r}")


def _smooth(a, smooth_px):
    if smooth_px and smooth_px > 0:
        return cv2.GaussianBlur(a, (0, 0), float(smooth_px), borderType=cv2.BORDER_REFLECT)
    return a


def _to_u8(a):
    """Non-negative float image scaled to uint8 with its maximum at 255."""
    mx = float(a.max()) if a.size else 0.0
    if mx <= 0:
        return np.zeros(a.shape, np.uint8)
    return cv2.convertScaleAbs(a, alpha=255.0 / mx)


def binarize_difference(diff, *, part: str = "positive", smooth_px: float = 2.0,
                        open_px: int = 5, threshold: float | None = None,
                        largest_only: bool = False, min_area_px: int = 0) -> np.ndarray:
    """Binary needle pixels of a difference image (Fig. 13 c: smoothing, thresholding, morphology).

    Parameters
    ----------
    diff : 2-D array
        Signed difference of :func:`frame_difference` (grey levels).
    part : {"positive", "abs", "negative"}
        Which part is thresholded (module docstring): the positive part (the
        needle appearing) by default.
    smooth_px : float
        Standard deviation of the Gaussian smoothing (px); 0 disables it.
        The smoothing averages the speckle decorrelation noise (grains of a few
        px) while keeping a 0.7 mm (12 px) shaft.
    open_px : int
        Side of the square element of the morphological opening (erosion then
        dilation, px); removes white specks smaller than it. 0 or 1 disables it.
    threshold : float or None
        Grey level on the smoothed part scaled to [0, 255] (maximum -> 255);
        None: Otsu's threshold (``cv2.THRESH_OTSU``), used directly as section
        4.3.1.2 does for difference images.
    largest_only : bool
        Keep only the largest 8-connected white component.
    min_area_px : int
        Remove white components smaller than this (px).

    Returns
    -------
    ndarray (H, W) uint8
        0 / 255.
    """
    if part == "signed":
        raise ValueError("binarize_difference needs a non-negative part: 'abs', 'positive' or "
                         "'negative'")
    a = _smooth(difference_part(diff, part), smooth_px)
    u8 = _to_u8(a)
    if not u8.any():
        return np.zeros(u8.shape, np.uint8)
    if threshold is None:
        _, b = cv2.threshold(u8, 0, 255, cv2.THRESH_BINARY | cv2.THRESH_OTSU)
    else:
        _, b = cv2.threshold(u8, float(threshold), 255, cv2.THRESH_BINARY)
    if open_px and open_px > 1:
        b = cv2.morphologyEx(b, cv2.MORPH_OPEN, np.ones((int(open_px), int(open_px)), np.uint8))
    if largest_only or min_area_px > 0:
        n, lab, stats, _ = cv2.connectedComponentsWithStats(b, connectivity=8)
        if n > 1:
            area = stats[:, cv2.CC_STAT_AREA]
            keep = area >= max(int(min_area_px), 1)
            keep[0] = False
            if largest_only:
                big = 1 + int(np.argmax(area[1:]))
                keep[:] = False
                keep[big] = area[big] >= max(int(min_area_px), 1)
            b = np.where(keep[lab], np.uint8(255), np.uint8(0))
    return b


# ----------------------------------------------------------------------------- eqs. 15-19
@dataclass(frozen=True)
class PcaAxis:
    """Principal axis of the white pixels of a binary image (eqs. 15-17).

    Attributes
    ----------
    angle_deg : float
        ``atan2(v_y, v_x) mod 180`` of the major eigenvector, image coordinates (deg).
    theta_deg : float
        Gabor orientation ``angle_deg + 90`` (deg).
    centroid : ndarray (2,)
        ``(x_bar, y_bar)`` px.
    direction : ndarray (2,)
        Unit major eigenvector ``(v_x, v_y)``, pointing downward (``v_y >= 0``).
    eigenvalues : ndarray (2,)
        Variances along the major and minor axes (px^2), descending.
    cov : ndarray (2, 2)
        Eq. (15)-(16), divided by N: ``[[s_xx, s_xy], [s_yx, s_yy]]`` (px^2).
    n_pixels : int
        N, the number of white pixels.
    """

    angle_deg: float
    theta_deg: float
    centroid: np.ndarray
    direction: np.ndarray
    eigenvalues: np.ndarray
    cov: np.ndarray
    n_pixels: int

    @property
    def elongation(self) -> float:
        """``sqrt(major / minor)`` eigenvalue ratio (inf for a 1-px-wide line)."""
        lo = float(self.eigenvalues[1])
        return math.inf if lo <= 0 else math.sqrt(float(self.eigenvalues[0]) / lo)


def pca_axis(binary) -> PcaAxis:
    """Principal component analysis of the white pixels (eqs. 15-17), corrected eq. (18).

    Parameters
    ----------
    binary : 2-D array
        Binary image; pixels > 0 are white. x = column, y = row (downward).

    Returns
    -------
    PcaAxis

    Raises
    ------
    ValueError
        Fewer than 2 white pixels, or all of them on one point.
    """
    b = np.asarray(binary)
    if b.ndim != 2:
        raise ValueError("binary must be a 2-D array")
    pts = cv2.findNonZero((b > 0).astype(np.uint8))
    if pts is None or len(pts) < 2:
        raise ValueError("fewer than 2 white pixels: no principal axis")
    xy = pts.reshape(-1, 2).astype(np.float64)
    n = len(xy)
    c = xy.mean(axis=0)
    q = xy - c
    cov = (q.T @ q) / n                                   # eq. (16), divided by N
    evals, evecs = np.linalg.eigh(cov)                    # ascending
    if evals[1] <= 0:
        raise ValueError("all white pixels on one point: no principal axis")
    v = evecs[:, 1]
    if v[1] < 0 or (v[1] == 0 and v[0] < 0):
        v = -v
    angle = math.degrees(math.atan2(v[1], v[0])) % 180.0
    return PcaAxis(angle_deg=float(angle), theta_deg=float(_gabor.theta_from_angle(angle)),
                   centroid=c, direction=v, eigenvalues=evals[::-1].copy(), cov=cov,
                   n_pixels=int(n))


def pca_angle(binary) -> float:
    """Needle angle (deg, ``atan2(dy, dx) mod 180``, image coordinates) of the white pixels.

    Eqs. (15)-(18) with the corrected mapping of the module docstring; see
    :func:`pca_axis` for the details and :func:`eq18_19_literal` for the
    printed formula.
    """
    return pca_axis(binary).angle_deg


def eq18_19_literal(v11: float, v21: float) -> tuple[float, float]:
    """Eqs. (18)-(19) exactly as printed: ``theta_m = -atan(-v21 / v11)``, ``theta = theta_m + pi``.

    Parameters
    ----------
    v11, v21 : float
        Components of the major eigenvector (eq. 17, first column).

    Returns
    -------
    (theta_m_deg, theta_deg) : tuple of float
        In degrees; ``theta_m`` in (-90, 90).

    Notes
    -----
    Kept for teaching. With ``v`` in a y-up frame this equals the Gabor
    orientation ``angle_deg + 90`` only for needles at 45 or 135 deg; in
    general it is ``180 - a`` (a < 90) or ``360 - a`` (a > 90). Use
    :func:`pca_axis` (module docstring).
    """
    if v11 == 0:                       # atan(-/+inf), taking v11 = +0
        tm = 90.0 if v21 > 0 else -90.0
    else:
        tm = -math.degrees(math.atan(-v21 / v11))
    return tm, tm + 180.0


# ----------------------------------------------------------------------------- Fig. 13
@dataclass(frozen=True)
class SequenceAngle:
    """Result of :func:`sequence_angle`.

    Attributes
    ----------
    found : bool
        False when the accumulated binary has too few white pixels.
    angle_deg : float or None
        Insertion angle (deg, [0, 180)): the refined one when the refinement
        succeeded, else the PCA one.
    theta_deg : float or None
        Gabor orientation ``angle_deg + 90`` (deg).
    pca_angle_deg : float or None
        Angle of the principal axis of the accumulated binary (eqs. 15-18).
    refined : bool
        Whether the Gabor + RANSAC refinement was used.
    n_pixels : int
        White pixels of the accumulated binary (N of eq. 16).
    pairs : tuple of (int, int)
        Frame index pairs ``(k(n-1), kn)`` accepted and accumulated.
    accumulated : ndarray (H, W) uint8
        OR of the binarized differences (0/255).
    difference : ndarray (H, W) float32
        Sum of the smoothed difference parts (grey levels), the image the
        refinement filters.
    line : needleloc.ransac.LineFit or None
        RANSAC line of the refinement (px).
    reason : str
        '' when found.
    """

    found: bool
    angle_deg: float | None
    theta_deg: float | None
    pca_angle_deg: float | None
    refined: bool
    n_pixels: int
    pairs: tuple
    accumulated: np.ndarray = field(repr=False)
    difference: np.ndarray = field(repr=False)
    line: object = field(default=None, repr=False)
    reason: str = ""


def _pairs(n_frames, k):
    return tuple((k * (i - 1), k * i) for i in range(1, (n_frames - 1) // k + 1))


def _refine(acc_diff, binary, a_pca, *, pixel_mm, sigma, lambd, tol_deg, rng, min_inliers):
    """Fig. 13 (d-e): Gabor at theta = a + 90 on the accumulated difference, Otsu, RANSAC."""
    from needleloc import ransac as _ransac
    from needleloc import threshold as _thr

    sigma, lambd = _gabor.resolve_params(sigma, lambd, pixel_mm=pixel_mm)
    theta = _gabor.theta_from_angle(a_pca)
    resp = _gabor.gabor_filter(acc_diff, theta, sigma, lambd)
    pos = np.maximum(resp, 0.0)
    u8 = _thr.median7(_to_u8(pos))
    if not u8.any():
        return None
    b, _ = _thr.binarize(u8, "otsu", angle_deg=a_pca, line_length_px=max(int(round(lambd / 2)), 3))
    # only the responses next to the accumulated needle pixels (within one wavelength)
    near = cv2.dilate(binary, np.ones((2 * int(math.ceil(lambd)) + 1,) * 2, np.uint8))
    b = cv2.bitwise_and(b, near)
    pts = cv2.findNonZero(b)
    if pts is None:
        return None
    pts = pts.reshape(-1, 2).astype(np.float64)
    return _ransac.ransac_line(pts, threshold_px=lambd / 4.0, max_trials=300,
                               min_inliers=min_inliers, rng=rng, angle_prior_deg=a_pca,
                               angle_tol_deg=tol_deg)


def sequence_angle(frames, k: int = 30, *, part: str = "positive", smooth_px: float = 2.0,
                   open_px: int = 5, min_pixels: int = 50, min_elongation: float = 3.0,
                   refine: bool = True,
                   refine_tol_deg: float = 5.0, pixel_mm: float | None = None,
                   sigma: float | None = None, lambd: float | None = None,
                   rng=0) -> SequenceAngle:
    """Insertion angle from a frame sequence (section 4.2.2, Fig. 13).

    Parameters
    ----------
    frames : sequence of 2-D arrays or image paths
        Consecutive frames of a still probe over still tissue, the needle
        moving (converted by :func:`needleloc.io.as_gray_u8`); only the frames
        ``0, k, 2k, ...`` are read.
    k : int
        Frame step of eq. (14); the pairs are ``(k(n-1), kn)``, n = 1, 2, ...
        The thesis uses 30 (1 s at 30 fps). When the sequence has fewer than
        ``k + 1`` frames, ``k = len(frames) - 1`` (one pair, first and last).
    part, smooth_px, open_px
        Passed to :func:`binarize_difference` (``part="positive"``: the needle
        appearing, module docstring).
    min_pixels : int
        A pair whose largest changed component has fewer pixels is skipped;
        fewer accumulated white pixels: ``found=False``.
    min_elongation : float
        A pair whose component has a smaller major/minor axis ratio (sqrt of
        the eigenvalue ratio) is skipped: a needle segment is a band at least
        ``min_elongation`` times longer than thick, noise blobs are not.
    refine : bool
        Gabor filter at the PCA angle and RANSAC line (Fig. 13 d-e). The
        refined angle replaces the PCA one when RANSAC finds a line within
        ``refine_tol_deg`` of it.
    pixel_mm, sigma, lambd
        Gabor scale: ``sigma``/``lambd`` in px, or from ``pixel_mm`` for a 22G
        needle (:func:`needleloc.gabor.default_gabor_params`; None: 0.06 mm/px).
    rng : None, int or Generator
        RANSAC seed (default 0: deterministic).

    Returns
    -------
    SequenceAngle

    Notes
    -----
    Measured: on ``data/sequence`` (PyMUST, true angle 35 deg, frames 0 and
    30) 35.29 deg refined, 33.89 deg PCA alone; on synthetic sequences
    (:func:`synthetic_sequence`, 9 angles from 15 to 165 deg, 2 seeds) RMS
    0.18 deg, max 0.41 deg. About 10 ms without and 25-60 ms with the
    refinement (640 x 480, one pair).
    """
    seq = list(frames)
    if len(seq) < 2:
        raise ValueError("sequence_angle needs at least 2 frames")
    k = int(k)
    if k < 1:
        raise ValueError("k must be >= 1")
    k = min(k, len(seq) - 1)
    pairs = _pairs(len(seq), k)
    # only the frames of the pairs are read (frame k n for n = 0, 1, ...)
    imgs = {i: _gray(seq[i], f"frame {i}") for i in sorted({j for p in pairs for j in p})}
    shape = imgs[0].shape
    if any(im.shape != shape for im in imgs.values()):
        raise ValueError("all frames must have the same shape")
    acc = np.zeros(shape, np.uint8)
    acc_diff = np.zeros(shape, np.float32)
    used = []
    for i0, i1 in pairs:
        d = frame_difference(imgs[i0], imgs[i1])
        b = binarize_difference(d, part=part, smooth_px=smooth_px, open_px=open_px,
                                largest_only=True)
        nb = int(cv2.countNonZero(b))
        if nb < max(int(min_pixels), 2):
            continue
        try:
            if pca_axis(b).elongation < min_elongation:
                continue
        except ValueError:
            continue
        used.append((i0, i1))
        acc = cv2.bitwise_or(acc, b)
        acc_diff += _smooth(difference_part(d, part), smooth_px)
    n = int(cv2.countNonZero(acc))
    if n < max(int(min_pixels), 2):
        return SequenceAngle(False, None, None, None, False, n, tuple(used), acc, acc_diff,
                             reason=f"too few changed pixels ({n} < {min_pixels})")
    try:
        ax = pca_axis(acc)
    except ValueError as exc:
        return SequenceAngle(False, None, None, None, False, n, tuple(used), acc, acc_diff,
                             reason=str(exc))
    angle, refined, line = ax.angle_deg, False, None
    if refine:
        line = _refine(acc_diff, acc, ax.angle_deg, pixel_mm=pixel_mm, sigma=sigma, lambd=lambd,
                       tol_deg=refine_tol_deg, rng=rng, min_inliers=max(min_pixels // 2, 10))
        if line is not None:
            dev = abs((line.angle_deg - ax.angle_deg + 90.0) % 180.0 - 90.0)
            if dev <= refine_tol_deg:
                angle, refined = float(line.angle_deg), True
    return SequenceAngle(True, float(angle), float(_gabor.theta_from_angle(angle)),
                         ax.angle_deg, refined, n, tuple(used), acc, acc_diff, line)


# ----------------------------------------------------------------------------- tip from a difference
def _end_to_border(p, d, shape):
    """Distance (px) from ``p`` along unit ``d`` to the image border."""
    from needleloc.roi import border_point

    q = border_point(p, d, shape)
    return float(max((q - p) @ d, 0.0))



@dataclass(frozen=True, eq=False)
class DifferenceStages:
    """What the difference locator saw (``Localization.intermediates`` of its answers).

    Attributes
    ----------
    z : float
        Shaft contrast of the change (robust z-score).
    profile : ndarray
        The change along the axis.
    binary : ndarray
        The binarized positive change.
    shaft_level, background_level, noise : float
    extent_px : (float, float)
        Start and end of the changed segment along the axis (px).
    length_px : float
        Its length (px).
    strip : Strip
        The difference resampled along the axis.
    """

    z: float
    profile: np.ndarray
    binary: np.ndarray
    shaft_level: float
    background_level: float
    noise: float
    extent_px: tuple
    length_px: float
    strip: object

def difference_tip(frame, reference, *, pixel_mm: float | None = None,
                   thickness_px: float | None = None, smooth_px: float = 2.0, open_px: int = 5,
                   min_pixels: int = 50, min_z: float = 10.0):
    """Needle axis and tip from the difference to a needle-free reference frame.

    The still-probe assumption of section 4.2.2 (and of the motion-based
    methods the thesis cites, Beigi and Rohling [28]: "the last detected point
    along the needle axis in the difference image"): with the probe and the
    tissue still, ``max(frame - reference, 0)`` (eq. 14 with the reference as
    the earlier frame) is the inserted needle on a near-zero background.

    1. ``D = Gaussian(max(frame - reference, 0), smooth_px)``; binarized by
       :func:`binarize_difference` (Otsu, opening, largest component).
    2. Axis: principal axis of that component (eqs. 15-18), through its centroid.
    3. Which end is the tip: the entry end is the one nearer the image border
       along the axis (the needle comes in from outside the field of view);
       the tip is the other one.
    4. Profile of ``D`` along the axis (mean over the needle thickness, the
       band re-centred on the brightest rows); shaft level = median over the
       component's extent, background = median beyond the tip. The tip is
       the last half-level crossing near the component's far end (linear
       interpolation), where a blurred step is crossed at its edge whatever
       its contrast.
    5. Found when ``z = (shaft - background) / (1.4826 MAD of the profile
       beyond the tip)`` >= ``min_z`` (measured: needles 20-90, frames of noise
       alone <= 4.2 on data/sequence).

    Parameters
    ----------
    frame, reference : 2-D arrays (converted by :func:`needleloc.io.as_gray_u8`)
    pixel_mm : float or None
        mm per px: the needle thickness default (0.7 mm, 22G) and ``tip_mm``
        (None: 0.06 mm/px for the thickness, no ``tip_mm``).
    thickness_px : float or None
        Needle band thickness (px).
    smooth_px, open_px, min_pixels
        As in :func:`binarize_difference` / :func:`sequence_angle`.
    min_z : float
        Detection threshold on the shaft contrast.

    Returns
    -------
    needleloc.locate.Localization
        ``found``, ``angle_deg``, ``axis`` (entry on the border, tip),
        ``tip``, ``tip_mm``, ``score = sigmoid((z - min_z) / 2)`` (0.5 at the
        threshold), ``reason``; ``intermediates`` is a :class:`DifferenceStages`
        (``z``, ``profile``, ``binary``, ``length_px`` -- the changed segment's
        length along the axis -- and the levels).
    """
    import time

    from needleloc.locate import Localization
    from needleloc.roi import border_point

    t0 = time.perf_counter()
    px = _gabor.DEFAULT_PIXEL_MM if pixel_mm is None else float(pixel_mm)
    thick = (_gabor.NEEDLE_DIAMETER_MM / px) if thickness_px is None else float(thickness_px)
    img = _gray(frame, "frame")
    ref = _gray(reference, "reference")
    if img.shape != ref.shape:
        raise ValueError(f"frame and reference differ in shape: {img.shape} vs {ref.shape}")

    def answer(found, reason, z=0.0, angle=None, axis=None, tip=None, inter=None):
        score = 1.0 / (1.0 + math.exp(-max(min((z - min_z) / 2.0, 50.0), -50.0)))
        if not found:
            score = min(score, 0.49)
        tip_mm = None if (tip is None or pixel_mm is None) else tip * float(pixel_mm)
        return Localization(found=found, angle_deg=angle, axis=axis, tip=tip, tip_mm=tip_mm,
                            score=float(score), reason=reason,
                            theta_deg=None if angle is None else _gabor.theta_from_angle(angle),
                            roi=None, pixel_mm=None if pixel_mm is None else float(pixel_mm),
                            timings_ms={"total": (time.perf_counter() - t0) * 1e3},
                            intermediates=inter)

    d = cv2.subtract(img, ref, dtype=cv2.CV_32F)
    b = binarize_difference(d, part="positive", smooth_px=smooth_px, open_px=open_px,
                            largest_only=True)
    pts = cv2.findNonZero(b)
    if pts is None or len(pts) < max(min_pixels, 2):
        return answer(False, "no change from the reference frame")
    pts = pts.reshape(-1, 2).astype(np.float64)
    try:
        ax = pca_axis(b)
    except ValueError as exc:
        return answer(False, str(exc))
    c, u = ax.centroid, ax.direction
    s = (pts - c) @ u
    lo, hi = float(s.min()), float(s.max())
    # the entry end is the one nearer the border: orient u from the entry to the tip
    if _end_to_border(c + hi * u, u, img.shape) < _end_to_border(c + lo * u, -u, img.shape):
        u, s = -u, -s
        lo, hi = -hi, -lo
    e0 = border_point(c + lo * u, -u, img.shape)
    e1 = border_point(c + hi * u, u, img.shape)
    if float(np.hypot(*(e1 - e0))) < 2:
        return answer(False, "axis too short")
    D = _smooth(np.maximum(d, 0.0), smooth_px)
    half = int(math.ceil(2 * thick))
    from needleloc import roi as _roi

    st = _roi.crop_strip(D, e0, e1, half)
    s0 = float((c + lo * u - e0) @ st.u)          # component extent in strip columns
    s1 = float((c + hi * u - e0) @ st.u)
    a0, a1 = int(max(math.floor(s0), 0)), int(min(math.ceil(s1), st.image.shape[1] - 1))
    if a1 - a0 < 2:
        return answer(False, "axis too short")
    hb = max(int(round(thick / 2)), 1)
    across = st.image[:, a0:a1 + 1].mean(axis=1)
    r_lo, r_hi = max(half - hb, 0), min(half + hb, st.image.shape[0] - 1)
    rc = r_lo + int(np.argmax(across[r_lo:r_hi + 1]))
    prof = st.image[max(rc - hb, 0):rc + hb + 1].mean(axis=0)
    shaft = float(np.median(prof[a0:a1 + 1]))
    beyond = prof[min(a1 + int(math.ceil(2 * thick)), len(prof)):]
    if len(beyond) < 10:                          # tip near the border: rows beside the shaft
        far = np.r_[st.image[:max(half - 2 * hb, 1)].ravel(), st.image[half + 2 * hb + 1:].ravel()]
        beyond = far if far.size >= 10 else prof[:0]
    if len(beyond) < 10:
        return answer(False, "no background beside the needle")
    bg = float(np.median(beyond))
    noise = 1.4826 * float(np.median(np.abs(beyond - bg)))
    noise = max(noise, 1e-3 * max(shaft, 1.0), 1e-6)
    z = (shaft - bg) / noise
    angle = float(math.degrees(math.atan2(u[1], u[0])) % 180.0)
    inter = DifferenceStages(z=z, profile=prof, binary=b, shaft_level=shaft, background_level=bg,
                             noise=noise, extent_px=(s0, s1), length_px=s1 - s0, strip=st)
    # last half-level crossing near the far end of the component
    level = 0.5 * (shaft + bg)
    j_hi = min(int(math.ceil(s1 + 2 * thick)), len(prof) - 1)
    j_lo = max(int(math.floor(s1 - 2 * thick)), a0)
    above = np.nonzero(prof[j_lo:j_hi + 1] >= level)[0]
    if len(above) == 0:
        col = s1
    else:
        j = j_lo + int(above[-1])
        if j + 1 < len(prof) and prof[j] > prof[j + 1]:
            col = j + min(max((prof[j] - level) / (prof[j] - prof[j + 1]), 0.0), 1.0)
        else:
            col = float(j)
    tip = st.to_image(rc, col)
    tip = np.clip(tip, [0.0, 0.0], [img.shape[1] - 1.0, img.shape[0] - 1.0])
    entry = border_point(tip, -st.u, img.shape)
    axis = np.vstack([entry, tip])
    if z < min_z:
        return answer(False, f"change too weak (contrast {z:.1f} < {min_z})", z, angle, axis,
                      tip, inter)
    return answer(True, "", z, angle, axis, tip, inter)


class DifferenceLocator:
    """A ``locate_fn`` for :func:`needleloc.track.track` using :func:`difference_tip`.

    The first frame it is called with becomes the reference (the needle not
    yet inserted, the probe still: section 4.2.2's assumption), unless
    ``reference`` is given; later calls localize the needle in the difference
    to it. Call :meth:`reset` to start a new sequence.

    When the assumption fails
    -------------------------
    The difference holds only the needle while the probe and the tissue are
    still and the reference has no needle. With ``fallback=True`` (default)
    the locator checks both and, when one fails, says so
    (:attr:`fallback_reason`, :attr:`fallback_frame`) and answers every later
    frame with the single-frame localizer (``locate_fn``, default
    :func:`needleloc.locate.locate`, which then receives the hints the tracker
    passes) instead of returning a wrong tip:

    1. *a needle in the reference frame*: the single-frame localizer finds
       one in the automatically taken reference (``check_reference``; an
       explicit ``reference`` is trusted), or a detected change starts more
       than ``max_entry_gap_mm`` inside the image along its axis -- a needle
       entering from outside changes the image from the border on, so a
       change that begins in the middle is a needle that was already there
       (measured on ``data/sequence``: 0.0-0.6 mm for every frame found);
    2. *probe or tissue motion*: the correlation of the frame with the
       reference, outside a band of ``4 x`` the shaft width around the
       detected axis, falls below ``min_correlation`` (a still probe: 0.94-0.98 on
       ``data/sequence``, the speckle and the electronic noise; a shift of a
       few pixels decorrelates the speckle to < 0.5).

    Parameters
    ----------
    reference : 2-D array or None
    fallback : bool
        Check the assumption and fall back (above); False: always the difference.
    check_reference : bool
        Run the single-frame localizer on the automatically taken reference.
    max_entry_gap_mm : float
        Largest distance (mm) from the image border to the start of the change.
    min_correlation : float
        Smallest correlation with the reference away from the needle.
    locate_fn : callable or None
        The fallback localizer (default :func:`needleloc.locate.locate`).
    thickness_px, smooth_px, open_px, min_pixels, min_z
        Passed to :func:`difference_tip`, with its defaults: the needle band
        thickness (px; None: 0.7 mm at the pixel size), the smoothing and
        opening of :func:`binarize_difference` (px), its least component
        size (px) and the detection threshold on the shaft contrast.

    Attributes
    ----------
    fallback_reason : str or None
        Why the difference is no longer used (None while it is).
    fallback_frame : int or None
        Index (calls since the reference) of the frame where it failed.
    accepts_hints : bool
        True: the tracker may pass the localizer's hints (``prior_axis``,
        ``angle_deg``, ...); they are used by the fallback localizer only.
    """

    accepts_hints = True

    def __init__(self, reference=None, *, fallback: bool = True, check_reference: bool = True,
                 max_entry_gap_mm: float = 3.0, min_correlation: float = 0.8, locate_fn=None,
                 thickness_px: float | None = None, smooth_px: float = 2.0, open_px: int = 5,
                 min_pixels: int = 50, min_z: float = 10.0):
        if not (float(max_entry_gap_mm) > 0):
            raise ValueError("max_entry_gap_mm must be > 0 (mm)")
        if not (-1.0 <= float(min_correlation) <= 1.0):
            raise ValueError("min_correlation must be in [-1, 1]")
        self.fallback = bool(fallback)
        self.check_reference = bool(check_reference)
        self.max_entry_gap_mm = float(max_entry_gap_mm)
        self.min_correlation = float(min_correlation)
        self.locate_fn = locate_fn
        self.params = dict(thickness_px=thickness_px, smooth_px=float(smooth_px), open_px=int(open_px),
                           min_pixels=int(min_pixels), min_z=float(min_z))
        self.reset(reference)

    def reset(self, reference=None):
        """Start a new sequence (``reference``: an explicit reference frame, trusted)."""
        self.reference = None if reference is None else _gray(reference, "reference")
        self._explicit = reference is not None
        self.fallback_reason = None
        self.fallback_frame = None
        self._calls = 0

    def _locate(self, image, pixel_mm, hints):
        if self.locate_fn is not None:
            return self.locate_fn(image, pixel_mm=pixel_mm, **hints)
        from needleloc.locate import locate

        return locate(image, pixel_mm, **hints)

    def _fail(self, reason):
        self.fallback_reason = reason
        self.fallback_frame = self._calls

    def _correlation(self, img, axis, pixel_mm):
        """Correlation of ``img`` with the reference outside a band around ``axis`` (or all of it)."""
        a = img.astype(np.float32)
        b = self.reference.astype(np.float32)
        keep = np.ones(img.shape, bool)
        if axis is not None:
            px = _gabor.DEFAULT_PIXEL_MM if pixel_mm is None else float(pixel_mm)
            half = int(math.ceil(2.0 * _gabor.NEEDLE_DIAMETER_MM / px)) + 2
            m = np.zeros(img.shape, np.uint8)
            p0, p1 = np.asarray(axis, float)
            d = p1 - p0
            far = p1 + d / max(float(np.hypot(*d)), 1e-9) * 4 * half   # a little beyond the tip
            cv2.line(m, tuple(int(round(v)) for v in p0), tuple(int(round(v)) for v in far), 1,
                     thickness=2 * half + 1)
            keep = m == 0
        a, b = a[keep], b[keep]
        sa, sb = float(a.std()), float(b.std())
        if sa < 1e-6 or sb < 1e-6:
            return 1.0 if np.allclose(a, b) else 0.0
        return float(np.mean((a - a.mean()) * (b - b.mean())) / (sa * sb))

    def __call__(self, image, pixel_mm=None, entry=None, rng=None, **hints):
        """Localize the needle in ``image`` (a :class:`needleloc.locate.Localization`).

        ``entry`` and ``rng`` go to the fallback localizer only, as do the
        ``hints`` (``prior_axis``, ``angle_deg``, ``angle_range_deg``,
        ``roi``): the difference finds the entry end from the image border and
        draws no random numbers.
        """
        img = _gray(image)
        fb_kw = dict(hints)
        if entry is not None:
            fb_kw["entry"] = entry
        if rng is not None:
            fb_kw["rng"] = rng
        if self.fallback_reason is not None:
            self._calls += 1
            return self._locate(img, pixel_mm, fb_kw)
        if self.reference is None:
            self.reference = img.copy()
            self._explicit = False
            if self.fallback and self.check_reference:
                r = self._locate(img, pixel_mm, fb_kw)
                if r.found:
                    self._fail("the reference frame holds a needle (the single-frame localizer "
                               "finds one in it)")
                    self._calls += 1
                    return r
        if img.shape != self.reference.shape:
            raise ValueError(f"frame shape {img.shape} differs from the reference's "
                             f"{self.reference.shape}")
        res = difference_tip(img, self.reference, pixel_mm=pixel_mm, **self.params)
        if self.fallback and self._calls > 0:
            reason = None
            px = _gabor.DEFAULT_PIXEL_MM if pixel_mm is None else float(pixel_mm)
            inter = res.intermediates
            if res.found and isinstance(inter, DifferenceStages):
                gap_mm = max(float(inter.extent_px[0]), 0.0) * px
                if gap_mm > self.max_entry_gap_mm:
                    reason = (f"the change starts {gap_mm:.1f} mm inside the image: the needle "
                              f"was already in the reference frame")
            if reason is None:
                corr = self._correlation(img, res.axis if res.found else None, pixel_mm)
                if corr < self.min_correlation:
                    reason = (f"the frame correlates {corr:.2f} < {self.min_correlation:g} with "
                              f"the reference away from the needle: the probe or the tissue moved")
            if reason is not None:
                self._fail(reason)
                self._calls += 1
                return self._locate(img, pixel_mm, fb_kw)
        self._calls += 1
        return res


# ----------------------------------------------------------------------------- synthetic
@dataclass(frozen=True)
class SyntheticSequence:
    """A synthetic insertion sequence of :func:`synthetic_sequence`.

    Attributes
    ----------
    frames : list of ndarray (H, W) uint8
    tips : ndarray (n, 2)
        True tip ``[x, y]`` px per frame (NaN before the needle enters).
    has_needle : ndarray (n,) bool
        The needle is inside the image (visible or not).
    visible : ndarray (n,) bool
        The needle is drawn (False for the pre-insertion and invisible frames).
    angle_deg : float
    entry : ndarray (2,)
        Entry point on the image border ``[x, y]`` px.
    fps : float
    """

    frames: list
    tips: np.ndarray
    has_needle: np.ndarray
    visible: np.ndarray
    angle_deg: float
    entry: np.ndarray
    fps: float

    @property
    def t_s(self) -> np.ndarray:
        return np.arange(len(self.frames)) / self.fps


def synthetic_sequence(inserted_px=None, *, angle_deg: float = 35.0, entry=None,
                       shape=(480, 640), invisible=(), noise_grey: float = 2.0,
                       fps: float = 30.0, rng=0, **needle_kw) -> SyntheticSequence:
    """Synthetic insertion with a FIXED speckle background (:func:`needleloc.synth.needle_image`).

    Every frame is rendered with the same background seed, so the medium, its
    speckle and the needle's brightness modulation (which moves with the
    tip) are the same in every frame; only the tip moves, plus fresh
    Gaussian noise of ``noise_grey`` grey levels per frame (electronic
    noise). A frame without the needle (``inserted_px <= 0`` or NaN) or listed
    in ``invisible`` (out of plane) is rendered with ``needle_contrast = 0``
    (same background, no shaft).

    Parameters
    ----------
    inserted_px : array_like or None
        Shaft length inside the image per frame (px, along the shaft from
        ``entry``). Default: 3 empty frames, then 8 px per frame for 37 frames.
    angle_deg : float
        Shaft direction (deg, (0, 180), not 90).
    entry : (x, y) or None
        Entry point on the border; default ``(0, 0.1 H)`` for a left entry
        (angle < 90) and ``(W - 1, 0.1 H)`` for a right one.
    shape : (H, W)
    invisible : iterable of int
        Frame indices where the needle is not drawn though it is there.
    noise_grey : float
        Std of the per-frame Gaussian noise (grey levels).
    fps : float
    rng : int, None or Generator
        Seed of the background and of the noise.
    **needle_kw
        Passed to :func:`needleloc.synth.needle_image` (``needle_contrast``,
        ``thickness_px``, ``speckle``, ...).

    Returns
    -------
    SyntheticSequence
    """
    from needleloc.synth import needle_image

    h, w = int(shape[0]), int(shape[1])
    if inserted_px is None:
        inserted_px = np.concatenate([np.zeros(3), 8.0 * np.arange(1, 38)])
    s = np.asarray(inserted_px, dtype=float)
    a = float(angle_deg) % 180.0
    d = np.array([math.cos(math.radians(a)), math.sin(math.radians(a))])
    if entry is None:
        entry = (0.0, 0.1 * (h - 1)) if a < 90 else (w - 1.0, 0.1 * (h - 1))
    entry = np.asarray(entry, dtype=float)
    gen = np.random.default_rng(rng)
    bg_seed = int(gen.integers(0, 2 ** 62))
    contrast = float(needle_kw.pop("needle_contrast", 3.0))
    invisible = set(int(i) for i in invisible)
    frames, tips, has, vis = [], [], [], []
    for i, si in enumerate(s):
        inside = bool(np.isfinite(si) and si > 0)
        tip = entry + si * d if inside else None
        if tip is not None and not (0 <= tip[0] <= w - 1 and 0 <= tip[1] <= h - 1):
            raise ValueError(f"frame {i}: tip {tip} outside the image")
        show = inside and i not in invisible
        # a needle of zero contrast leaves the background (and the random stream) unchanged
        t_draw = tip if inside else np.array([0.5 * (w - 1), 0.5 * (h - 1)])
        im = needle_image((h, w), a, t_draw, needle_contrast=contrast if show else 0.0,
                          rng=bg_seed, **needle_kw).image
        if noise_grey > 0:
            im = np.clip(im + gen.normal(0.0, noise_grey, im.shape), 0, 255).astype(np.uint8)
        frames.append(im)
        tips.append(tip if inside else np.array([np.nan, np.nan]))
        has.append(inside)
        vis.append(show)
    return SyntheticSequence(frames, np.array(tips), np.array(has), np.array(vis), a, entry,
                             float(fps))
