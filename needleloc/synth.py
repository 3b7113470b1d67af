"""Fast synthetic B-mode images of a needle, with exact ground truth.

A few milliseconds per 640 x 480 frame, seeded, for unit tests and the
teaching notebooks. This is *not* a physical simulation (the PyMUST images in
``data/samples/`` are): it builds a scatterer-amplitude map ``A(x, y)``
(background medium, needle band, reverberation copies, bevel blob, bright
layer), multiplies it by complex white Gaussian noise, blurs the result with an
anisotropic Gaussian point-spread function (axial resolution finer than the
lateral one), takes the envelope (a Rayleigh speckle where ``A`` is constant)
and log-compresses it to 8 bits like a scanner with a fixed gain:

    grey = 255 * (20 log10(env) - DB_FLOOR) / DYNAMIC_RANGE_DB,  clipped,

with ``env`` normalised so that the dense background has unit RMS amplitude
(0 dB -> grey 112).

Conventions (C1 of docs/errata.md): x = column (right), y = row (down), origin at
the centre of the top-left pixel, ``image[y, x]``. ``angle_deg`` is
``atan2(dy, dx)`` of the shaft direction (entry -> tip) modulo 180, so the
shaft always points downward from its entry: below 90 deg it enters at the
upper left and goes down-right, above 90 deg it enters at the upper right and
goes down-left.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import cv2
import numpy as np

__all__ = ["SynthImage", "SynthTruth", "needle_image", "no_needle_image", "border_entry",
           "visible_entry", "sector_mask", "insert_needle", "DYNAMIC_RANGE_DB", "DB_FLOOR"]

#: Displayed dynamic range of the log compression (dB).
DYNAMIC_RANGE_DB = 50.0
#: Envelope level (dB re the dense background RMS) that maps to grey 0.
DB_FLOOR = -22.0

_BACKGROUNDS = {
    # name: (background amplitude, sparse point density or None, point amplitude)
    "dense": (1.0, None, 0.0),
    "sparse": (0.05, 0.01, 2.0),   # gelatin-like: mostly dark, isolated bright points
    "none": (0.0, None, 0.0),       # water: nearly black, only the noise floor
}
_DEFAULT_NOISE = {"dense": 0.05, "sparse": 0.06, "none": 0.06}
_INT8_STD = float(np.sqrt((256.0 ** 2 - 1.0) / 12.0))  # std of a uniform integer in [-128, 127]


@dataclass(frozen=True)
class SynthTruth:
    """Ground truth of a synthetic frame.

    Attributes
    ----------
    has_needle : bool
    angle_deg : float or None
        Shaft direction ``atan2(dy, dx) mod 180`` in [0, 180) (deg).
    entry : ndarray (2,) or None
        ``[x, y]`` px of the proximal end of the visible shaft: where the
        shaft, followed from the tip backwards, leaves the image rectangle
        ``[0, W-1] x [0, H-1]`` (pixel centres) or the sector, or where it
        leaves a water gap or a shorter visible shaft begins
        (:func:`visible_entry`).
    tip : ndarray (2,) or None
        ``[x, y]`` px of the tip (end of the shaft band).
    axis : ndarray (2, 2) or None
        ``[entry, tip]`` px.
    shape : tuple
        ``(H, W)`` px.
    support : ndarray (H, W) bool
        Pixels inside the imaged field (all True unless ``sector``).
    params : dict
        The generator's parameters (speckle, needle_contrast, thickness_px,
        reverberation, layer as ``(y, thickness, brightness)`` or None,
        sector, noise, bevel, psf_px).
    """

    has_needle: bool
    angle_deg: float | None
    entry: np.ndarray | None
    tip: np.ndarray | None
    axis: np.ndarray | None
    shape: tuple
    support: np.ndarray = field(repr=False)
    params: dict = field(default_factory=dict)

    @property
    def entry_side(self) -> str | None:
        """``'left'`` for angles below 90 deg, ``'right'`` above, None without a needle."""
        if not self.has_needle:
            return None
        return "left" if self.angle_deg < 90.0 else "right"


@dataclass(frozen=True)
class SynthImage:
    """A synthetic frame: ``image`` (uint8, H x W) and its ``truth``."""

    image: np.ndarray
    truth: SynthTruth


def border_entry(tip_xy, angle_deg: float, shape) -> np.ndarray:
    """Where the line through ``tip_xy`` at ``angle_deg`` leaves the image going backwards.

    Parameters
    ----------
    tip_xy : (2,) array_like
        ``[x, y]`` px, inside the image.
    angle_deg : float
        Shaft direction (deg); the shaft points along ``(cos a, sin a)``.
    shape : (H, W)

    Returns
    -------
    ndarray (2,)
        ``[x, y]`` px on the border of ``[0, W-1] x [0, H-1]``.
    """
    h, w = shape[:2]
    a = np.deg2rad(angle_deg)
    d = -np.array([np.cos(a), np.sin(a)])  # backwards
    p = np.asarray(tip_xy, dtype=float)
    ts = []
    for k, lo, hi in ((0, 0.0, w - 1.0), (1, 0.0, h - 1.0)):
        if abs(d[k]) > 1e-12:
            for b in (lo, hi):
                t = (b - p[k]) / d[k]
                if t >= 0:
                    ts.append(t)
    # the first boundary reached is the smallest non-negative t whose point is inside
    for t in sorted(ts):
        q = p + t * d
        if -1e-6 <= q[0] <= w - 1 + 1e-6 and -1e-6 <= q[1] <= h - 1 + 1e-6:
            return np.clip(q, [0.0, 0.0], [w - 1.0, h - 1.0])
    return p.copy()


def visible_entry(tip_xy, angle_deg: float, shape, *, gap_px: float = 0.0,
                  visible_length_px: float | None = None, support=None) -> np.ndarray:
    """Proximal end of the visible shaft ``[x, y]`` px: from the tip backwards, the first of
    the image border (:func:`border_entry`), the far side of a water gap (``y = gap_px``),
    the end of a shaft of ``visible_length_px``, or the edge of the ``support`` (a sector)."""
    p = np.asarray(tip_xy, dtype=float)
    a = np.deg2rad(angle_deg)
    d = -np.array([np.cos(a), np.sin(a)])          # backwards, upward
    q = border_entry(p, angle_deg, shape)
    t = float(np.hypot(*(q - p)))
    if gap_px > 0 and d[1] < 0:
        t = min(t, (p[1] - float(gap_px)) / -d[1])
    if visible_length_px is not None:
        t = min(t, float(visible_length_px))
    if support is not None:
        ts = np.arange(0.0, t + 0.5, 0.5)
        pts = p[None, :] + ts[:, None] * d[None, :]
        xi = np.clip(np.round(pts[:, 0]).astype(int), 0, shape[1] - 1)
        yi = np.clip(np.round(pts[:, 1]).astype(int), 0, shape[0] - 1)
        out = ~np.asarray(support)[yi, xi]
        if out.any():
            t = float(ts[max(int(np.argmax(out)) - 1, 0)])
    return p + t * d


def sector_mask(shape, *, apex_depth_frac=0.5, half_angle_deg=35.0, top_frac=0.03) -> np.ndarray:
    """Support of a convex-probe sector (fan) image: True inside.

    The fan's apex lies ``apex_depth_frac * H`` above the top row, centred
    laterally; it spans ``+-half_angle_deg`` about the vertical, from radius
    ``(apex_depth_frac + top_frac) * H`` to ``(apex_depth_frac + 0.98) * H``.
    """
    return _sector_mask_cached(int(shape[0]), int(shape[1]), float(apex_depth_frac),
                               float(half_angle_deg), float(top_frac)).copy()


@functools.lru_cache(maxsize=8)
def _sector_mask_cached(h, w, apex_depth_frac, half_angle_deg, top_frac):
    y, x = np.ogrid[0:h, 0:w]
    ax, ay = (w - 1) / 2.0, -apex_depth_frac * h
    dx, dy = x - ax, y - ay
    r = np.sqrt(dx * dx + dy * dy)
    phi = np.degrees(np.arctan2(dx, dy))
    r0 = (apex_depth_frac + top_frac) * h
    r1 = (apex_depth_frac + 0.98) * h
    return (r >= r0) & (r <= r1) & (np.abs(phi) <= half_angle_deg)


def _parse_layer(layer, needle_contrast):
    if layer is None:
        return None
    if np.isscalar(layer):
        return (float(layer), 24.0, 2.0 * max(needle_contrast, 1.0))
    vals = tuple(float(v) for v in layer)
    if len(vals) == 1:
        return (vals[0], 24.0, 2.0 * max(needle_contrast, 1.0))
    if len(vals) == 2:
        return (vals[0], vals[1], 2.0 * max(needle_contrast, 1.0))
    if len(vals) == 3:
        return vals
    raise ValueError("layer must be None, a depth in px, or (y, thickness, brightness)")


def _draw_band(amp, needle, shift, hw, peak, geom, beads=None):
    """Power-add one band of the shaft (the shaft itself, a reverberation copy or a row of
    the comet tail, ``shift`` px deeper) into ``amp`` in place, row by row."""
    tx, ty, ca, sa, mod_vals, n_mod, diag = geom
    h, w = amp.shape
    cy = ty + shift
    ys = np.arange(h, dtype=np.float64)
    # pixels with |d| <= hw + 1 where d = -(x - tx) sa + (y - cy) ca
    if abs(sa) < 1e-9:
        return
    xc = tx + (ys - cy) * ca / sa                 # x where d = 0 on each row
    dx = (hw + 1.0) / abs(sa)
    x0 = np.clip(np.floor(xc - dx), 0, w - 1).astype(np.int64)
    x1 = np.clip(np.ceil(xc + dx), -1, w - 1).astype(np.int64)
    cnt = np.maximum(x1 - x0 + 1, 0)
    cnt[(xc + dx < 0) | (xc - dx > w - 1)] = 0
    if cnt.sum() == 0:
        return
    rows = np.repeat(np.arange(h), cnt)
    cols = np.repeat(x0, cnt) + (np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt))
    xf, yf = cols.astype(np.float64), rows.astype(np.float64)
    d = -(xf - tx) * sa + (yf - cy) * ca
    sv = (xf - tx) * ca + (yf - cy) * sa          # along the shaft, 0 at the (shifted) tip
    across = np.clip(hw + 0.5 - np.abs(d), 0.0, 1.0)
    along = np.clip(0.5 - sv, 0.0, 1.0)
    if needle.get("visible_px") is not None:      # the shaft starts inside the image
        along *= np.clip(sv + needle["visible_px"] + 0.5, 0.0, 1.0)
    idx = np.clip((sv + diag) / 16.0, 0, n_mod - 1.001)
    i0 = idx.astype(np.int64)
    fr = idx - i0
    m = mod_vals[i0] * (1 - fr) + mod_vals[i0 + 1] * fr
    if beads is not None:
        pos, amp_b = beads
        near = np.searchsorted(-pos, -sv).clip(0, len(pos) - 1)
        width = 0.5 * needle["thickness_px"] / 2.0
        for k in (np.maximum(near - 1, 0), near):
            m = m * (1.0 + amp_b[k] * np.exp(-0.5 * ((sv - pos[k]) / width) ** 2))
    val = (peak * across * along * m).astype(np.float32)
    cur = amp[rows, cols]
    amp[rows, cols] = np.sqrt(cur * cur + val * val)


def _draw_needle(amp, needle, rng):
    """Power-add the shaft (and its reverberation copies and bevel) into ``amp`` in place.

    Only the pixels within the bands are evaluated (a few thousand), so this costs
    well under a millisecond.
    """
    h, w = amp.shape
    a = np.deg2rad(needle["angle_deg"])
    ca, sa = float(np.cos(a)), float(np.sin(a))
    tx, ty = float(needle["tip"][0]), float(needle["tip"][1])
    half = needle["thickness_px"] / 2.0
    contrast = needle["contrast"]
    diag = float(np.hypot(h, w))
    n_mod = int(diag / 8) + 3
    m = float(needle["modulation"])
    mod_vals = rng.uniform(1.0 - m, 1.0 + m, n_mod)   # one value every 16 px along the shaft
    beads = float(needle.get("beads", 0.0))
    bead_pos = bead_amp = None
    if beads > 0:
        # bright beads (specular glints of the shaft's surface) every 0.5-2 shaft widths
        step = 2.0 * half
        n_b = int(diag / max(step * 0.5, 1.0)) + 2
        bead_pos = -np.cumsum(rng.uniform(0.5, 2.0, n_b) * step)
        bead_amp = rng.uniform(0.5, 1.0, n_b) * beads
    bands = [(0.0, half, contrast)]
    for k in range(1, int(needle["reverberation"]) + 1):
        bands.append((k * needle["reverb_spacing"], 0.6 * half, contrast * 0.5 ** k))
    geom = (tx, ty, ca, sa, mod_vals, n_mod, diag)
    for shift, hw, peak in bands:
        _draw_band(amp, needle, shift, hw, peak, geom, beads=(bead_pos, bead_amp) if beads > 0 and shift == 0.0 else None)
    tail = float(needle.get("tail", 0.0))
    if tail > 0:
        # comet tail: the shaft's ring-down, a continuous echo decaying with depth below it
        decay = float(needle.get("tail_px", 3.0 * half))
        for k in range(1, int(np.ceil(3 * decay / max(half, 1.0))) + 1):
            shift = k * half
            _draw_band(amp, needle, shift, 0.6 * half, contrast * tail * float(np.exp(-shift / decay)), geom)
    if needle["bevel"]:
        r = int(np.ceil(3 * 0.7 * half)) + 1
        y0, y1 = max(int(ty) - r, 0), min(int(ty) + r + 1, h)
        x0, x1 = max(int(tx) - r, 0), min(int(tx) + r + 1, w)
        yy, xx = np.mgrid[y0:y1, x0:x1]
        r2 = (xx - tx) ** 2 + (yy - ty) ** 2
        blob = (1.6 * contrast * np.exp(-r2 / (2 * (0.7 * half) ** 2))).astype(np.float32)
        sub = amp[y0:y1, x0:x1]
        np.maximum(sub, blob, out=sub)


def _membrane_distance(h, w, m):
    """Signed distance (px, positive below) of every pixel to a membrane's centre curve."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    cx = (w - 1) / 2.0
    t = np.tan(np.deg2rad(m["angle_deg"]))
    yc = m["y"] + (xx - cx) * t + m["curvature"] * (xx - cx) ** 2
    return (yy - yc) * np.float32(np.cos(np.arctan(t)))


def _parse_membranes(membranes):
    """Normalise the ``membranes`` argument to a list of dicts."""
    out = []
    for m in membranes or ():
        d = dict(y=None, thickness=6.0, brightness=4.0, angle_deg=0.0, curvature=0.0, shadow=1.0)
        if isinstance(m, dict):
            unknown = set(m) - set(d)
            if unknown:
                raise ValueError(f"unknown membrane key(s) {sorted(unknown)}; valid: {sorted(d)}")
            d.update(m)
        else:
            raise TypeError("each membrane must be a dict (y, thickness, brightness, angle_deg, curvature, shadow)")
        if d["y"] is None:
            raise ValueError("a membrane needs its depth 'y' (px)")
        d = {k: float(v) for k, v in d.items()}
        if not (d["thickness"] > 0 and d["brightness"] > 0 and 0 < d["shadow"] <= 1):
            raise ValueError("membrane thickness and brightness must be > 0 and shadow in (0, 1]")
        out.append(d)
    return out


def _speckle_power(amp, psf_px, rng) -> np.ndarray:
    """Speckle power of an echo amplitude map: complex Gaussian x ``amp``, blurred by the PSF.

    Uniform int8 noise instead of Gaussian (6x faster to draw): after the PSF
    blur (Gaussian, ``psf_px = (sigma_x, sigma_y)`` px), a weighted sum of ~20
    independent samples, the field is Gaussian to a very good approximation
    (central limit), so the envelope is Rayleigh. Normalised to unit RMS for
    ``amp = 1``.
    """
    h, w = amp.shape
    z = rng.integers(-128, 128, (h, w, 2), dtype=np.int8).astype(np.float32)
    z *= (amp * np.float32(np.sqrt(0.5) / _INT8_STD))[:, :, None]
    sx, sy = psf_px
    kx = cv2.getGaussianKernel(2 * int(np.ceil(3 * sx)) + 1, sx, cv2.CV_32F)
    ky = cv2.getGaussianKernel(2 * int(np.ceil(3 * sy)) + 1, sy, cv2.CV_32F)
    zb = cv2.sepFilter2D(z, cv2.CV_32F, kx, ky, borderType=cv2.BORDER_REFLECT)
    power = zb[:, :, 0] ** 2 + zb[:, :, 1] ** 2
    power /= np.float32(float((kx ** 2).sum() * (ky ** 2).sum()))
    return power


def _render(shape, *, speckle, noise, layer, sector, rng, needle=None, psf_px=(2.6, 1.1),
            membranes=(), gap_px=0.0):
    """Shared renderer; ``needle`` is None or a dict of the needle geometry."""
    if speckle not in _BACKGROUNDS:
        raise ValueError(f"speckle must be one of {sorted(_BACKGROUNDS)}, got {speckle!r}")
    h, w = int(shape[0]), int(shape[1])
    if h < 16 or w < 16:
        raise ValueError("shape must be at least 16 x 16 px")
    rng = np.random.default_rng(rng)
    bg, density, point_amp = _BACKGROUNDS[speckle]
    if noise is None:
        noise = _DEFAULT_NOISE[speckle]

    # --- scatterer amplitude map -------------------------------------------------
    if density is None:
        amp = np.full((h, w), bg, dtype=np.float32)
    else:
        amp = np.where(rng.random((h, w), dtype=np.float32) < density,
                       np.float32(point_amp), np.float32(bg))
    if speckle == "dense":
        # smooth +-2 dB tissue inhomogeneity
        coarse = rng.standard_normal((6, 8)).astype(np.float32)
        inh = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
        amp *= np.float32(10.0) ** (np.float32(0.1) * inh)

    yy = np.arange(h, dtype=np.float32)[:, None]
    if needle is not None:
        _draw_needle(amp, needle, rng)

    if gap_px > 0:
        # anechoic water above the gel: no scatterers, and the shaft drawn above is erased
        # with them (in the phantoms it is the needle's way in, seen from the side)
        amp[: int(np.ceil(gap_px))] = 0.0

    if layer is not None:
        ly, lt, lb = layer
        prof = np.clip(lt / 2.0 + 0.5 - np.abs(yy - np.float32(ly)), 0.0, 1.0) * np.float32(lb)
        amp = np.maximum(amp, prof)

    for m in membranes:
        dist = _membrane_distance(h, w, m)
        prof = np.clip(m["thickness"] / 2.0 + 0.5 - np.abs(dist), 0.0, 1.0) * np.float32(m["brightness"])
        if m["shadow"] < 1.0:
            amp[dist > m["thickness"] / 2.0] *= np.float32(m["shadow"])
        amp = np.maximum(amp, prof.astype(np.float32))

    amp = np.sqrt(amp * amp + np.float32(noise) ** 2)  # electronic noise floor (power sum)

    # --- speckle: complex Gaussian x amplitude, blurred by the PSF ------------------
    power = _speckle_power(amp, psf_px, rng)
    db = np.float32(10.0) * np.log10(np.maximum(power, np.float32(1e-12)))
    grey = (db - np.float32(DB_FLOOR)) * np.float32(255.0 / DYNAMIC_RANGE_DB)
    img = np.clip(grey, 0, 255).astype(np.uint8)

    if sector:
        kw = sector if isinstance(sector, dict) else {}
        support = sector_mask((h, w), **kw)
        img[~support] = 0
    else:
        support = np.ones((h, w), dtype=bool)
    return img, support, float(noise)


def needle_image(shape=(480, 640), angle_deg: float = 40.0, tip=None, *, speckle: str = "dense",
                 needle_contrast: float = 3.0, thickness_px: float = 12.0, reverberation: int = 0,
                 reverb_spacing_px: float | None = None, bevel: bool = False,
                 modulation: float = 0.3, layer=None,
                 sector=False, noise: float | None = None, psf_px=(2.6, 1.1),
                 membranes=(), gap_px: float = 0.0, visible_length_px: float | None = None,
                 beads: float = 0.0, tail: float = 0.0, tail_px: float | None = None,
                 rng=None) -> SynthImage:
    """Synthetic B-mode frame with one straight needle.

    Parameters
    ----------
    shape : (H, W)
        Image size (px); default 480 x 640.
    angle_deg : float
        Shaft direction ``atan2(dy, dx) mod 180`` (deg), 0 < angle < 180, not 90.
        Below 90 the needle enters at the upper left, above 90 at the upper right.
    tip : (x, y) px or None
        Tip position; default ``(0.62 W, 0.6 H)`` for a left entry and
        ``(0.38 W, 0.6 H)`` for a right entry.
    speckle : {"dense", "sparse", "none"}
        Background medium: dense Rayleigh speckle (agar-like), sparse bright
        points on a dark background (gelatin-like) or none (water: nearly black,
        only the noise floor).
    needle_contrast : float
        Scatter amplitude of the shaft relative to the dense background (x; 3 = +9.5 dB).
    thickness_px : float
        Shaft band thickness (px); a 22G needle (0.7 mm) at 0.06 mm/px is about 12 px.
    reverberation : int
        Number of fading copies (amplitude halves each time, 0.6 x thickness) below the shaft.
    reverb_spacing_px : float or None
        Vertical step between copies (px); default 1.3 x thickness.
    bevel : bool
        Add a brighter blob (1.6 x the shaft amplitude) centred on the tip.
    modulation : float
        Depth of the random brightness modulation along the shaft: amplitude
        factors uniform in ``[1 - m, 1 + m]``, one every 16 px, linearly
        interpolated (0.3: +-2.3 dB; 0.45 makes parts of a 3x shaft fade into
        dense speckle).
    layer : None, float, or (y, thickness, brightness)
        A bright horizontal band across the whole width (y and thickness in px,
        brightness as an amplitude relative to the background; default thickness
        24 px and brightness ``2 * needle_contrast``, i.e. brighter than the needle).
    sector : bool or dict
        Convex-probe sector (fan) with black outside; a dict is passed to :func:`sector_mask`.
    noise : float or None
        Electronic noise amplitude relative to the dense background; default per medium.
    psf_px : (lateral, axial)
        Gaussian PSF standard deviations (px); the axial one is finer.
    membranes : sequence of dict
        Bright specular membranes / fascia: each a dict with ``y`` (depth of
        the centre line at the image's centre column, px), ``thickness`` (px,
        default 6), ``brightness`` (amplitude relative to the background,
        default 4), ``angle_deg`` (tilt, deg, default 0), ``curvature``
        (``y`` grows by ``curvature * (x - x_c)^2``, 1/px, default 0) and
        ``shadow`` (amplitude factor of everything below it, in (0, 1],
        default 1 = no shadow).
    gap_px : float
        Depth of an anechoic water gap at the top (px): no scatterers above
        it, and the shaft is not seen there, so its visible part starts at
        the gap's far side.
    visible_length_px : float or None
        Length of the visible shaft, back from the tip (px); None: to the
        border (or the gap).
    beads : float
        Bright beads along the shaft (specular glints, as real shafts show):
        one every 0.5-2 shaft widths, each raising the echo by a factor up to
        ``1 + beads``; 0: none.
    tail : float
        Comet tail (the shaft's ring-down): a continuous echo below the shaft
        starting at ``tail`` times its amplitude and decaying with depth
        over ``tail_px`` (default 1.5 shaft widths); 0: none.
    rng : None, int or Generator
        Seed or generator (``np.random.default_rng(rng)``).

    Returns
    -------
    SynthImage
        ``image`` uint8 (H, W) and ``truth`` (:class:`SynthTruth`), whose
        ``entry`` is the proximal end of the visible shaft.
    """
    h, w = int(shape[0]), int(shape[1])
    angle = float(angle_deg) % 180.0
    if angle <= 0.0 or abs(angle - 90.0) < 1e-9:
        raise ValueError("angle_deg must be in (0, 180) and not 90 (the entry side is undefined)")
    if tip is None:
        tip = (0.62 * (w - 1), 0.6 * (h - 1)) if angle < 90 else (0.38 * (w - 1), 0.6 * (h - 1))
    tip = np.asarray(tip, dtype=float)
    if not (0 <= tip[0] <= w - 1 and 0 <= tip[1] <= h - 1):
        raise ValueError("tip must lie inside the image")
    lay = _parse_layer(layer, needle_contrast)
    spacing = 1.3 * thickness_px if reverb_spacing_px is None else float(reverb_spacing_px)
    mems = _parse_membranes(membranes)
    gap = float(gap_px)
    if not (0.0 <= gap < tip[1]):
        raise ValueError(f"gap_px must be in [0, tip y) px, got {gap_px!r}")
    geom = dict(angle_deg=angle, tip=tip, thickness_px=float(thickness_px),
                contrast=float(needle_contrast), reverberation=int(reverberation),
                reverb_spacing=spacing, bevel=bool(bevel), modulation=float(modulation),
                visible_px=None if visible_length_px is None else float(visible_length_px),
                beads=float(beads), tail=float(tail),
                tail_px=1.5 * float(thickness_px) if tail_px is None else float(tail_px))
    img, support, nz = _render((h, w), speckle=speckle, noise=noise, layer=lay, sector=sector,
                               rng=rng, needle=geom, psf_px=psf_px, membranes=mems, gap_px=gap)
    entry = visible_entry(tip, angle, (h, w), gap_px=gap, visible_length_px=visible_length_px,
                          support=support if sector else None)
    params = dict(speckle=speckle, needle_contrast=float(needle_contrast),
                  thickness_px=float(thickness_px), reverberation=int(reverberation),
                  reverb_spacing_px=spacing, bevel=bool(bevel), modulation=float(modulation),
                  layer=lay, sector=sector, membranes=mems, gap_px=gap,
                  visible_length_px=visible_length_px, beads=float(beads), tail=float(tail),
                  noise=nz, psf_px=tuple(psf_px))
    truth = SynthTruth(True, angle, entry, tip.copy(), np.vstack([entry, tip]), (h, w),
                       support, params)
    return SynthImage(img, truth)


def no_needle_image(shape=(480, 640), *, speckle: str = "dense", layer=None, sector=False,
                    noise: float | None = None, psf_px=(2.6, 1.1), rng=None,
                    needle_contrast: float = 3.0, membranes=(), gap_px: float = 0.0) -> SynthImage:
    """Synthetic frame with the same medium options as :func:`needle_image` but no needle.

    ``needle_contrast`` only sets the default layer brightness (``2 * needle_contrast``).
    """
    lay = _parse_layer(layer, needle_contrast)
    mems = _parse_membranes(membranes)
    img, support, nz = _render(shape, speckle=speckle, noise=noise, layer=lay, sector=sector,
                               rng=rng, needle=None, psf_px=psf_px, membranes=mems,
                               gap_px=float(gap_px))
    params = dict(speckle=speckle, layer=lay, sector=sector, noise=nz, psf_px=tuple(psf_px),
                  membranes=mems, gap_px=float(gap_px))
    truth = SynthTruth(False, None, None, None, None, (int(shape[0]), int(shape[1])),
                       support, params)
    return SynthImage(img, truth)


def insert_needle(background, angle_deg: float, tip, *, length_px: float | None = None,
                  thickness_px: float = 10.0, contrast_db: float = 0.0, reverberation: int = 1,
                  reverb_spacing_px: float | None = None, modulation: float = 0.35,
                  shadow: float = 1.0, bevel: bool = False, psf_px=(2.6, 1.1), support=None,
                  beads: float = 0.0, tail: float = 0.0, min_reference: float = 96.0,
                  rng=None) -> SynthImage:
    """Draw a synthetic needle with known truth into a real (or any) B-mode frame.

    The frame's grey levels are read as log-compressed envelope with this
    module's compression (:data:`DYNAMIC_RANGE_DB`, :data:`DB_FLOOR`); the
    needle's speckled echo (the shaft band of :func:`needle_image`, its
    reverberation copies and optional bevel, times complex Gaussian speckle
    blurred by ``psf_px``) is added to the frame's power, everything below the
    shaft in the same columns is attenuated by ``shadow`` (amplitude factor),
    and the sum is compressed back to 8 bits. Used to make the hybrid sets:
    real backgrounds (bone, fascia, fans, wires), synthetic needles with exact
    ground truth.

    Parameters
    ----------
    background : ndarray (H, W) uint8
    angle_deg : float
        Shaft direction ``atan2(dy, dx) mod 180`` in (0, 180), not 90.
    tip : (x, y) px
        Inside the frame (and inside ``support`` if given).
    length_px : float or None
        Visible shaft length back from the tip (px); None: to the border or
        the edge of ``support``.
    thickness_px : float
        Shaft band thickness (px).
    contrast_db : float
        Shaft echo level relative to the frame's 99th grey-level percentile
        (inside ``support``) or ``min_reference``, whichever is brighter, in dB
        of envelope.
    reverberation, reverb_spacing_px, modulation, bevel, psf_px, beads, tail
        As for :func:`needle_image`.
    shadow : float
        Amplitude factor (0, 1] below the shaft (1: no shadow).
    min_reference : float
        Least reference grey level: in a dark frame (a water tank, whose 99th
        percentile is the noise floor) a needle is still a clear echo.
    support : ndarray (H, W) bool or None
        The frame's imaging region; the shaft is drawn only inside it.
    rng : None, int or Generator

    Returns
    -------
    SynthImage
        With ``truth.entry`` the proximal end of the visible shaft.
    """
    bg = np.asarray(background)
    if bg.ndim != 2 or bg.dtype != np.uint8:
        raise ValueError("background must be a 2-D uint8 image")
    h, w = bg.shape
    angle = float(angle_deg) % 180.0
    if angle <= 0.0 or abs(angle - 90.0) < 1e-9:
        raise ValueError("angle_deg must be in (0, 180) and not 90")
    tip = np.asarray(tip, dtype=float)
    if not (0 <= tip[0] <= w - 1 and 0 <= tip[1] <= h - 1):
        raise ValueError("tip must lie inside the image")
    sup = np.ones((h, w), bool) if support is None else np.asarray(support, dtype=bool)
    if sup.shape != (h, w):
        raise ValueError("support must have the background's shape")
    if not (0.0 < shadow <= 1.0):
        raise ValueError("shadow must be in (0, 1]")
    rng = np.random.default_rng(rng)
    entry = visible_entry(tip, angle, (h, w), visible_length_px=length_px,
                          support=None if support is None else sup)
    vis = float(np.hypot(*(tip - entry)))
    spacing = 1.3 * thickness_px if reverb_spacing_px is None else float(reverb_spacing_px)
    geom = dict(angle_deg=angle, tip=tip, thickness_px=float(thickness_px), contrast=1.0,
                reverberation=int(reverberation), reverb_spacing=spacing, bevel=bool(bevel),
                modulation=float(modulation), visible_px=vis, beads=float(beads), tail=float(tail),
                tail_px=1.5 * float(thickness_px))
    amp = np.zeros((h, w), np.float32)
    _draw_needle(amp, geom, rng)
    amp[~sup] = 0.0
    # speckle of the needle echo (as in _render)
    p_needle = _speckle_power(amp, psf_px, rng)
    ref = max(float(np.percentile(bg[sup], 99.0)) if sup.any() else 255.0, float(min_reference))
    ref_db = ref * DYNAMIC_RANGE_DB / 255.0 + DB_FLOOR
    gain = np.float32(10.0 ** ((ref_db + contrast_db) / 10.0))   # power of a unit-amplitude echo
    bg_db = bg.astype(np.float32) * np.float32(DYNAMIC_RANGE_DB / 255.0) + np.float32(DB_FLOOR)
    p_bg = np.float32(10.0) ** (bg_db / np.float32(10.0))
    if shadow < 1.0:
        band = amp > 0.05
        under = np.maximum.accumulate(band, axis=0) & ~band
        p_bg[under] *= np.float32(shadow * shadow)
    total = p_bg + gain * p_needle
    db = np.float32(10.0) * np.log10(np.maximum(total, np.float32(1e-12)))
    grey = (db - np.float32(DB_FLOOR)) * np.float32(255.0 / DYNAMIC_RANGE_DB)
    img = np.where(sup, np.clip(grey, 0, 255), bg).astype(np.uint8)
    params = dict(thickness_px=float(thickness_px), contrast_db=float(contrast_db),
                  reverberation=int(reverberation), reverb_spacing_px=spacing,
                  modulation=float(modulation), shadow=float(shadow), bevel=bool(bevel),
                  psf_px=tuple(psf_px), length_px=vis, beads=float(beads), tail=float(tail))
    truth = SynthTruth(True, angle, entry, tip.copy(), np.vstack([entry, tip]), (h, w), sup, params)
    return SynthImage(img, truth)
