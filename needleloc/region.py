"""The imaging region of a frame: where the scanner's image is, and where it is not.

Real frames are rarely the image alone. A convex or phased probe gives a fan
(sector) with black outside; a screen capture holds the image in a rectangle
among burnt-in text, a depth ruler and a grey-scale bar; many scanners leave a
black margin. The boundary between the image and the black outside is a
straight, strong edge -- exactly what a line detector likes -- and the text and
bars outside are bright, sharp structures. :func:`detect_region` finds the
region so that the localizer looks only inside it and never takes its
boundary for a needle.

Method (at about 256 px on the long side, ~1 ms for a 640 x 480 frame):

1. block means of the frame (``cv2.INTER_AREA``); a block is *lit* when its
   mean exceeds ``black_level`` grey levels, *textured* when the mean
   absolute difference between the frame at half resolution and its 3 x 3
   mean exceeds ``texture_level`` -- speckle is textured, flat screen panels
   and smooth grey-scale bars are not;
2. lit blocks within two blocks of a textured one are opened (3 x 3) and
   split into 4-connected components (no closing: a one-block black gap
   keeps a grey-scale bar off the image); the region is the component with the largest
   ``area x textured_fraction^2`` among those covering at least
   ``min_area_fraction`` of the frame (text, rulers and bars are small or
   flat; a screen's panels are flat; a panel full of text, whose few sharp
   strokes give a mean high-pass far above speckle's, is weighed down); further pieces of at least
   ``join_area_fraction`` within ``join_distance`` blocks and in its columns
   that are textured like it (speckle, not text) join it (a fan split by an
   anechoic band);
3. the component's convex hull is the region: it fills dark (anechoic)
   patches inside the image and gives a fan its straight edges. Just
   outside a real layout's image the frame is black; when a thin ring around
   the hull is not (at least ``black_outside`` of it within a grey level of
   ``black_level``) but dark water or tissue with its noise floor, or when
   the hull fills the frame, the region is the whole frame (an image without
   screen layout: its dark parts are tissue or water, not outside). So is a
   region covering less than ``min_region_fraction``
   of the frame or narrower than ``min_region_width`` of it: a few bright
   structures in a black frame (a needle in a water tank) are not a layout.

A frame in which nothing is lit (a water tank without scatterers) is the whole
frame too. Users with a known layout pass their own mask
(:func:`region_from_mask`); it is then taken as given.

A limit worth knowing: an anechoic part of the image that touches the black
outside (water above a needle in a screen capture) cannot be told from the
outside; it is left out of the region. The localizer fills everything outside
the region with the region's median grey level before filtering, so a needle
lying along such a boundary stays a bright ridge against a darker background.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["ImagingRegion", "RegionSettings", "detect_region", "region_from_mask", "full_region", "distance_to_region_edge"]


@dataclass(frozen=True)
class RegionSettings:
    """Parameters of :func:`detect_region`.

    Attributes
    ----------
    work_px : int
        Long side of the block image the detection works on (px).
    black_level : float
        A block whose mean grey level exceeds this is lit (grey levels, 0-255).
    texture_level : float
        A block whose mean absolute high-pass (the half-resolution frame
        minus its 3 x 3 mean) exceeds this is textured (grey levels).
    min_area_fraction : float
        Smallest region, as a fraction of the frame.
    join_area_fraction : float
        Smallest further piece joined to the region (fraction of the frame),
        when it is textured like it (at least 0.8 times its textured share,
        at most twice its mean high-pass: text has sharp strokes), lies within
        ``join_distance`` blocks of it and mostly within its columns (a fan's
        other piece above or below an anechoic band, not a screen panel
        beside the image).
    join_distance : int
        See ``join_area_fraction`` (blocks of the work image).
    text_level : float
        Mean high-pass (grey levels) above which a component looks like text on
        a panel rather than speckle; its claim to be the image is weighed down
        by ``(text_level / mean)^2``.
    min_region_fraction : float
        A detected region smaller than this share of the frame ...
    min_region_width : float
        ... or narrower (its minimum-area rectangle's short side) than this
        share of the frame's short side is not a layout but a few bright
        structures in a black frame (a needle in a water tank): the whole
        frame is the region then.
    min_fill : float
        Least share of the region's blocks that are lit (mean above
        ``black_level``): the hull of a fan or a rectangle of speckle is
        mostly lit, that of a needle and a ruler in a black water tank is
        not -- the whole frame is the region then.
    black_outside : float
        Least share of black pixels (at most ``black_level + 1``) in a thin
        ring just outside a detected region; a noisy dark ring (water or dark
        tissue with its noise floor, as in a plain B-mode image) means the
        image goes on there, and the whole frame is the region.
    """

    work_px: int = 256
    black_level: float = 2.0
    texture_level: float = 1.0
    min_area_fraction: float = 0.02
    join_area_fraction: float = 0.01
    text_level: float = 4.0
    join_distance: int = 12
    min_region_fraction: float = 0.05
    min_region_width: float = 0.2
    min_fill: float = 0.5
    black_outside: float = 0.9

    def __post_init__(self):
        if not (isinstance(self.work_px, (int, np.integer)) and self.work_px >= 32):
            raise ValueError(f"RegionSettings.work_px must be an integer >= 32, got {self.work_px!r}")
        for name in ("black_level", "texture_level"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"RegionSettings.{name} must be a finite number >= 0, got {v!r}")
        if not (0.0 < self.min_area_fraction < 1.0):
            raise ValueError(f"RegionSettings.min_area_fraction must be in (0, 1), got {self.min_area_fraction!r}")


@dataclass(frozen=True, eq=False)
class ImagingRegion:
    """Where the frame holds image.

    Attributes
    ----------
    mask : ndarray of bool, shape (H, W)
        True inside the imaging region (``mask[y, x]``).
    kind : {"full", "detected", "user"}
        The whole frame; found by :func:`detect_region`; given by the user.
    polygon : ndarray (K, 2) or None
        Vertices ``[x, y]`` (px) of the detected convex region, None otherwise.
    """

    mask: np.ndarray
    kind: str
    polygon: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.mask.shape

    @property
    def fraction(self) -> float:
        """Share of the frame inside the region."""
        return float(self.mask.mean())

    def contains(self, xy) -> np.ndarray:
        """Whether points ``[x, y]`` (px, shape (..., 2)) lie inside (bool array)."""
        p = np.asarray(xy, dtype=float)
        h, w = self.mask.shape
        xi = np.round(p[..., 0]).astype(int)
        yi = np.round(p[..., 1]).astype(int)
        ok = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
        out = np.zeros(p.shape[:-1], bool)
        out[ok] = self.mask[yi[ok], xi[ok]]
        return out


def full_region(shape) -> ImagingRegion:
    """The whole frame as region."""
    h, w = int(shape[0]), int(shape[1])
    return ImagingRegion(mask=np.ones((h, w), bool), kind="full")


def region_from_mask(mask, shape=None) -> ImagingRegion:
    """A user's mask (True = image) as :class:`ImagingRegion`.

    Raises
    ------
    ValueError
        When the mask is not 2-D, does not have the frame's ``shape``, or is
        empty.
    """
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"region mask must be a 2-D array (H, W), got shape {m.shape}")
    if shape is not None and m.shape != tuple(shape[:2]):
        raise ValueError(f"region mask has shape {m.shape}, the image {tuple(shape[:2])}")
    m = m.astype(bool)
    if not m.any():
        raise ValueError("region mask is empty (no True pixel)")
    return ImagingRegion(mask=m, kind="user")


def detect_region(image, settings: RegionSettings = RegionSettings()) -> ImagingRegion:
    """Detect the imaging region of an 8-bit greyscale frame (method in the module docstring).

    Parameters
    ----------
    image : ndarray (H, W) uint8
    settings : RegionSettings

    Returns
    -------
    ImagingRegion
        ``kind="detected"`` with the hull polygon, or ``kind="full"``.
    """
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"detect_region needs a 2-D greyscale image, got shape {img.shape}")
    h, w = img.shape
    f = max(1.0, max(h, w) / float(settings.work_px))
    sw, sh = max(int(round(w / f)), 8), max(int(round(h / f)), 8)
    u8 = img if img.dtype == np.uint8 else np.clip(img, 0, 255).astype(np.uint8)
    # fine texture: the frame at half resolution minus its 3 x 3 mean (speckle is rough at
    # the pixel scale, flat panels and smooth bars are not)
    h2, w2 = max(h // 2, 1), max(w // 2, 1)
    half = cv2.resize(u8, (w2, h2), interpolation=cv2.INTER_AREA).astype(np.float32)
    block_mean = cv2.resize(half, (sw, sh), interpolation=cv2.INTER_AREA)
    hp = cv2.absdiff(half, cv2.blur(half, (3, 3)))
    hp_blocks = cv2.resize(hp, (sw, sh), interpolation=cv2.INTER_AREA)
    textured = hp_blocks > settings.texture_level
    k3 = np.ones((3, 3), np.uint8)
    # lit blocks near texture: a smooth grey-scale bar or a flat panel next to the image is
    # lit but not textured, and must not bridge to it
    near_tex = cv2.dilate(textured.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    lit = ((block_mean > settings.black_level) & near_tex).astype(np.uint8)
    lit = cv2.morphologyEx(lit, cv2.MORPH_OPEN, k3)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(lit, connectivity=4)
    best, best_score = 0, 0.0
    min_area = settings.min_area_fraction * sw * sh
    tex_frac = np.zeros(n)
    tex_mean = np.zeros(n)
    # the labels as intp once: np.bincount would convert the int32 labels at every call
    labels = lab.ravel().astype(np.intp)
    if n > 1:
        area = np.maximum(stats[:, cv2.CC_STAT_AREA], 1)
        # (a count of the textured blocks: the same numbers as summing their weights of 1)
        tex_frac = np.bincount(labels[textured.ravel()], minlength=n) / area
        tex_mean = np.bincount(labels, weights=hp_blocks.ravel(), minlength=n) / area
    for k in range(1, n):
        area = float(stats[k, cv2.CC_STAT_AREA])
        if area < min_area:
            continue
        # speckle is rough everywhere; text is a few sharp strokes on a flat panel (a mean
        # high-pass well above speckle's): a panel of text is not the image
        sharp = min(1.0, settings.text_level / max(tex_mean[k], 1e-9))
        score = area * tex_frac[k] ** 2 * sharp ** 2
        if score > best_score:
            best, best_score = k, score
    if best == 0:
        return full_region((h, w))
    # other textured pieces of the same image (a fan split by an anechoic band) join it when
    # they lie close to it; screen text and panels are farther away
    near = cv2.dilate((lab == best).astype(np.uint8), np.ones((2 * settings.join_distance + 1,) * 2, np.uint8))
    # the labels present near it, ascending (a histogram: faster than np.unique's sort)
    touching = np.flatnonzero(np.bincount(labels[near.ravel() > 0], minlength=n)[1:]) + 1
    bx0 = stats[best, cv2.CC_STAT_LEFT]
    bx1 = bx0 + stats[best, cv2.CC_STAT_WIDTH]

    def within_columns(k):       # pieces above or below the image, not panels beside it
        x0 = stats[k, cv2.CC_STAT_LEFT]
        x1 = x0 + stats[k, cv2.CC_STAT_WIDTH]
        return min(x1, bx1) - max(x0, bx0) >= 0.5 * (x1 - x0)

    keep = [k for k in touching
            if k == best or (stats[k, cv2.CC_STAT_AREA] >= settings.join_area_fraction * sw * sh
                             and tex_frac[k] >= 0.8 * tex_frac[best]
                             and tex_mean[k] <= 2.0 * tex_mean[best] and within_columns(k))]
    lut = np.zeros(n, np.uint8)
    lut[np.asarray(keep, dtype=np.intp)] = 1
    sel = lut[lab]
    # the hull of the pieces' outlines (not of all their blocks: far fewer points)
    contours, _ = cv2.findContours(sel, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    pts = np.concatenate([c.reshape(-1, 2) for c in contours]).astype(np.int32)
    hull = cv2.convexHull(pts).reshape(-1, 2).astype(np.float64)
    # block corners -> full-resolution pixel coordinates (block i spans [i f, (i + 1) f))
    fx, fy = w / sw, h / sh
    poly = np.empty_like(hull)
    cx = hull[:, 0].mean()
    cy = hull[:, 1].mean()
    # push each hull vertex to the outer corner of its block
    poly[:, 0] = (hull[:, 0] + (hull[:, 0] >= cx)) * fx - 0.5
    poly[:, 1] = (hull[:, 1] + (hull[:, 1] >= cy)) * fy - 0.5
    poly[:, 0] = np.clip(poly[:, 0], 0, w - 1)
    poly[:, 1] = np.clip(poly[:, 1], 0, h - 1)
    mask = np.zeros((h, w), np.uint8)
    cv2.fillConvexPoly(mask, np.round(poly * 16).astype(np.int32), 1, lineType=cv2.LINE_8, shift=4)
    (_, _), (rw, rh), _ = cv2.minAreaRect(poly.astype(np.float32))
    if cv2.countNonZero(mask) / mask.size < settings.min_region_fraction or min(rw, rh) < settings.min_region_width * min(h, w):
        # a few bright things in a black frame (a needle in a water tank): no layout to see
        return full_region((h, w))
    hull_blocks = np.zeros((sh, sw), np.uint8)
    cv2.fillConvexPoly(hull_blocks, np.round(hull).astype(np.int32), 1)
    if float((block_mean[hull_blocks > 0] > settings.black_level).mean()) < settings.min_fill:
        # the hull of a few bright structures is mostly black: not an image layout either
        return full_region((h, w))
    # just outside a real layout's image the frame is black; dark water or tissue with its
    # noise floor there means the image goes on beyond the lit part
    k = 2 * max(int(round(0.0125 * min(h, w))), 2) + 1
    # (counted with OpenCV: the ring's share of black pixels, without boolean arrays of the frame)
    ring = cv2.subtract(cv2.dilate(mask, np.ones((k, k), np.uint8)), mask)
    n_ring = cv2.countNonZero(ring)
    n_black = cv2.countNonZero(cv2.bitwise_and(ring, (u8 <= settings.black_level + 1).view(np.uint8)))
    if n_ring < 0.002 * h * w or n_black / n_ring < settings.black_outside:
        return full_region((h, w))
    return ImagingRegion(mask=mask.astype(bool), kind="detected", polygon=poly)


def distance_to_region_edge(point, direction, mask, step: float = 1.0) -> float:
    """Distance (px) from ``point`` along unit ``direction`` until the bool ``mask`` ends
    (or the frame does)."""
    h, w = mask.shape
    p = np.asarray(point, dtype=float)
    d = np.asarray(direction, dtype=float)
    # bound by the frame rectangle first
    tmax = float(h + w)
    for k, lim in ((0, w - 1.0), (1, h - 1.0)):
        if abs(d[k]) > 1e-12:
            t = ((lim if d[k] > 0 else 0.0) - p[k]) / d[k]
            tmax = min(tmax, max(t, 0.0))
    ts = np.arange(0.0, tmax + step, step)
    q = p[None, :] + ts[:, None] * d[None, :]
    xi = np.clip(np.round(q[:, 0]).astype(int), 0, w - 1)
    yi = np.clip(np.round(q[:, 1]).astype(int), 0, h - 1)
    out = ~mask[yi, xi]
    if not out.any():
        return float(min(tmax, ts[-1]))
    k = int(np.argmax(out))
    return float(ts[max(k - 1, 0)])
