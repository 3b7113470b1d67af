"""Settings of the localizer, one frozen dataclass per stage, and the user's hints.

:class:`LocalizerSettings` groups the parameters of every stage of
:func:`needleloc.locate.locate`; each group is a frozen dataclass with
documented defaults, so a changed setting is explicit and checked::

    from dataclasses import replace
    from needleloc.settings import LocalizerSettings, ThresholdSettings
    s = replace(LocalizerSettings(), threshold=ThresholdSettings(kind="otsu"))
    locate(img, pixel_mm=0.06, settings=s)

Lengths are in pixels of the full-resolution frame unless the name says
otherwise; ``None`` means "derived from the pixel spacing and the needle
diameter" (:class:`Scale`). :class:`Hints` holds what a user may know about
the frame (entry side, a needle guide's angle range, a region of interest,
the previous frame's axis); without hints the search is automatic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from needleloc.candidates import CandidateSettings, angle_in_range
from needleloc.region import RegionSettings

__all__ = ["GaborSettings", "ThresholdSettings", "RansacSettings", "TipSettings", "ScoreSettings",
           "LocalizerSettings", "Hints", "Scale", "resolve_scale", "RegionSettings",
           "CandidateSettings", "DEFAULT_SETTINGS"]


def _positive_or_none(owner, name, v):
    if v is None:
        return
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(float(v)) and float(v) > 0):
        raise ValueError(f"{owner}.{name} must be a positive number or None, got {v!r}")


@dataclass(frozen=True)
class GaborSettings:
    """The Gabor line filter of the axis and tip stages (eqs. 8-12).

    Attributes
    ----------
    sigma_px, lambd_px : float or None
        Gaussian width and carrier wavelength (px); None: from the pixel
        spacing and ``needle_diameter_mm`` (``lambda = 2 x shaft width``,
        :func:`needleloc.gabor.default_gabor_params`), the other one from
        ``relation``.
    needle_diameter_mm : float
        Outer diameter of the needle (mm): 0.7 for 22G, 1.27 for 18G.
    relation : {"octave", "thesis"}
        ``sigma = 0.56 lambda`` (default) or the source's ``lambda = 0.56 sigma``
        (eq. 9 as printed, erratum 7 of docs/errata.md).
    """

    sigma_px: float | None = None
    lambd_px: float | None = None
    needle_diameter_mm: float = 0.7
    relation: str = "octave"

    def __post_init__(self):
        for n in ("sigma_px", "lambd_px", "needle_diameter_mm"):
            _positive_or_none("GaborSettings", n, getattr(self, n))
        if self.relation not in ("octave", "thesis"):
            raise ValueError(f"GaborSettings.relation must be 'octave' or 'thesis', got {self.relation!r}")


@dataclass(frozen=True)
class ThresholdSettings:
    """Median 7 x 7 and thresholds (section 4.3.1, eqs. 21-26).

    Attributes
    ----------
    kind : {"tuned", "otsu", "mean"}
        Axis-stage threshold: entropy-tuned Otsu (eq. 26), Otsu, or their mean.
        When it keeps too little of the shaft, the others are tried in turn.
    tip_kind : {"mean", "tuned", "otsu"}
        Tip-stage threshold (section 4.4: the mean of Otsu and tuned).
    median_grid_step : int
        The threshold histogram is taken from the exact 7 x 7 medians on this
        pixel grid (1: the whole median image, the literal form).
    """

    kind: str = "tuned"
    tip_kind: str = "mean"
    median_grid_step: int = 4

    def __post_init__(self):
        for n in ("kind", "tip_kind"):
            if getattr(self, n) not in ("tuned", "otsu", "mean"):
                raise ValueError(f"ThresholdSettings.{n} must be 'tuned', 'otsu' or 'mean', got {getattr(self, n)!r}")
        if not (isinstance(self.median_grid_step, (int, np.integer)) and self.median_grid_step >= 1):
            raise ValueError(f"ThresholdSettings.median_grid_step must be an integer >= 1, got {self.median_grid_step!r}")


@dataclass(frozen=True)
class RansacSettings:
    """RANSAC axis fit on the white pixels near the chosen candidate (section 4.3.2).

    Attributes
    ----------
    threshold_px : float or None
        Inlier distance (px); None: ``lambda / 4``.
    trials : int
        Hypotheses drawn.
    min_inliers : int
        Fewest inliers of an axis.
    angle_tol_deg : float
        Hypotheses within this of the candidate's angle (deg).
    band_px : float or None
        Half-width of the band around the candidate whose white pixels are
        fitted (px); None: ``max(1.5 lambda, 20)``.
    max_gap_px : float or None
        Largest gap inside the shaft (px); None: ``4 lambda``.
    refine_passes : int
        Gabor filter and RANSAC run again this many times with the kernel
        turned to the fitted angle (:func:`needleloc.axis.refine_axis`): a
        kernel a degree off the shaft skews its response band. 0 by default:
        with the wide refit (``refit_width``) the skew no longer moves the
        fit (the pass changed the development sets' RMS angle by at most
        0.04 deg).
    refit_width : float
        The fitted line is refitted (total least squares, three times) on the
        white pixels within this many inlier distances of it (and at least a
        quarter of the Gabor kernel's wavelength: a kernel widened for a thick
        echo makes a band wider than the frame's inlier distance), and the inliers
        are then those within one (:func:`needleloc.ransac.ransac_line`'s
        ``refit_threshold_px``): the inlier distance lambda / 4 is narrower
        than the binarized shaft, whose inliers then form a slice that can
        lie tilted inside it. 1: the source's fit.
    max_offset_wavelengths : float
        A RANSAC line further than this many Gabor wavelengths across from
        where the candidate puts it (lambda / 4 beside the candidate's
        ridge, at the candidate's midpoint) is another structure in the band
        (the band is 1.5 wavelengths wide): that threshold's fit is not
        taken, and without any the candidate's line is the axis. On the
        development sets the fits on the needle lie within 0.06 lambda of
        it; a parallel band 1 lambda away took a real needle's axis.
    """

    threshold_px: float | None = None
    trials: int = 200
    min_inliers: int = 40
    angle_tol_deg: float = 4.0
    band_px: float | None = None
    max_gap_px: float | None = None
    refine_passes: int = 0
    refit_width: float = 2.0
    max_offset_wavelengths: float = 0.5

    def __post_init__(self):
        for n in ("threshold_px", "band_px", "max_gap_px"):
            _positive_or_none("RansacSettings", n, getattr(self, n))
        if (isinstance(self.refit_width, bool) or not isinstance(self.refit_width, (int, float))
                or not (math.isfinite(self.refit_width) and self.refit_width >= 1.0)):
            raise ValueError(f"RansacSettings.refit_width must be a finite number >= 1, got {self.refit_width!r}")
        if self.trials < 1 or self.min_inliers < 2:
            raise ValueError("RansacSettings.trials must be >= 1 and min_inliers >= 2")
        if not (isinstance(self.refine_passes, (int, np.integer)) and self.refine_passes >= 0):
            raise ValueError(f"RansacSettings.refine_passes must be an integer >= 0, got {self.refine_passes!r}")
        if not (0 < self.angle_tol_deg <= 90):
            raise ValueError(f"RansacSettings.angle_tol_deg must be in (0, 90], got {self.angle_tol_deg!r}")
        v = self.max_offset_wavelengths
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (v > 0):   # inf: no check
            raise ValueError(f"RansacSettings.max_offset_wavelengths must be a number > 0, got {v!r}")


@dataclass(frozen=True)
class TipSettings:
    """Tip stage: ROI of eq. (20), second Gabor, tip probability map (eqs. 27-33).

    Attributes
    ----------
    roi_thickness_px : float or None
        N of eq. (20) (px); None: twice the shaft width.
    extension_px : float or None
        How far beyond the axis's last inlier the ROI reaches (px); None: to
        the region's boundary.
    snap_to_run_end : bool
        Move the eq. (33) argmax to the end of its white run.
    refine_tip : bool
        Then to the half-level crossing of the shaft response, and take the
        median of three estimates (:mod:`needleloc.tip`, step 7).
    candidate_end_shift : float
        The third estimate, the distal end of the candidate segment, is moved
        this many of its ridge filter's scales (``sigma`` x reduction, full px)
        along the axis: the filter blurs the shaft's end and the segment stops
        before it (on the development sets by 0.8-1.5 scales, median).
    tip_centre_wavelengths : float
        The tip is centred across the shaft on this many wavelengths of shaft
        before it (0: on the whole visible run, as the axis).
    extend_run_wavelengths : float
        When the brightness step (:func:`needleloc.tip.step_tip`) lies more
        than this many wavelengths beyond the axis's visible run, the run is
        extended to it and the axis re-fitted to the brightness ridge of the
        whole shaft before the tip is found again (0: never), provided the
        shaft goes on as a ridge there: ...
    extend_ridge_share : float
        ... in at least this share of the columns between the run's end and
        the step, the brightness along the axis exceeds the band lambda / 2 -
        lambda above it by half its excess on the run (a bright layer that
        crosses the ROI beyond the tip lights that band too).
    """

    roi_thickness_px: float | None = None
    extension_px: float | None = None
    snap_to_run_end: bool = True
    refine_tip: bool = True
    candidate_end_shift: float = 1.0
    tip_centre_wavelengths: float = 2.0
    extend_run_wavelengths: float = 2.0
    extend_ridge_share: float = 0.6

    def __post_init__(self):
        for n in ("roi_thickness_px", "extension_px"):
            _positive_or_none("TipSettings", n, getattr(self, n))
        for n in ("candidate_end_shift", "tip_centre_wavelengths", "extend_run_wavelengths",
                  "extend_ridge_share"):
            v = getattr(self, n)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
                raise ValueError(f"TipSettings.{n} must be a finite number >= 0, got {v!r}")


@dataclass(frozen=True)
class ScoreSettings:
    """The needle / no-needle decision (:mod:`needleloc.score`).

    Attributes
    ----------
    threshold : float
        A frame holds a needle when the best candidate's probability reaches
        this (the model is calibrated as a probability; 0.5 by default).
    model_path : str or None
        A score-model JSON file; None: the fitted model shipped with the
        package (``needleloc/data/score_model.json``).
    min_length_mm : float
        Shortest accepted visible shaft (mm; with no pixel spacing, at 0.06
        mm/px).
    crossing_margin : float
        A shaft whose tip and entry both lie within this many shaft widths of
        the imaging region's boundary (along the axis) ...
    crossing_max_angle_deg : float
        ... and that lies within this angle of the horizontal (the probe's
        face) crosses the whole image like a tissue layer or a membrane, and is
        not taken for a needle, whose tip lies inside. A steeper line from one
        side of the region to its bottom is a needle that leaves the field of
        view.
    max_steepness_deg : float
        A line steeper than this (deg from the horizontal) is not taken for a
        needle: an in-plane needle enters at an angle to the probe's face, and
        a near-vertical line is a screen's ruler, a reverberation column or
        the edge of an acoustic shadow.
    """

    threshold: float = 0.5
    model_path: str | None = None
    min_length_mm: float = 4.0
    crossing_margin: float = 1.0
    crossing_max_angle_deg: float = 25.0
    max_steepness_deg: float = 80.0

    def __post_init__(self):
        if not (0.0 < self.threshold < 1.0):
            raise ValueError(f"ScoreSettings.threshold must be in (0, 1), got {self.threshold!r}")
        _positive_or_none("ScoreSettings", "min_length_mm", self.min_length_mm)
        for n in ("crossing_max_angle_deg", "max_steepness_deg"):
            v = getattr(self, n)
            if not (0.0 <= v <= 90.0):
                raise ValueError(f"ScoreSettings.{n} must be in [0, 90] deg, got {v!r}")


@dataclass(frozen=True)
class LocalizerSettings:
    """Every parameter of :func:`needleloc.locate.locate`, grouped by stage."""

    region: RegionSettings = field(default_factory=RegionSettings)
    candidates: CandidateSettings = field(default_factory=CandidateSettings)
    gabor: GaborSettings = field(default_factory=GaborSettings)
    threshold: ThresholdSettings = field(default_factory=ThresholdSettings)
    ransac: RansacSettings = field(default_factory=RansacSettings)
    tip: TipSettings = field(default_factory=TipSettings)
    score: ScoreSettings = field(default_factory=ScoreSettings)

    def __post_init__(self):
        for name, cls in (("region", RegionSettings), ("candidates", CandidateSettings),
                          ("gabor", GaborSettings), ("threshold", ThresholdSettings),
                          ("ransac", RansacSettings), ("tip", TipSettings), ("score", ScoreSettings)):
            if not isinstance(getattr(self, name), cls):
                raise TypeError(f"LocalizerSettings.{name} must be a {cls.__name__}, "
                                f"got {type(getattr(self, name)).__name__}")


#: The documented defaults.
DEFAULT_SETTINGS = LocalizerSettings()


@dataclass(frozen=True, eq=False)
class Hints:
    """What the user knows about a frame; every field is optional.

    Attributes
    ----------
    entry : {None, "left", "right"}
        The needle enters at the left (going down-right, ``angle_deg`` in
        (0, 90)) or at the right (``angle_deg`` in (90, 180)).
    angle_range_deg : (float, float) or None
        The needle's angle lies in ``[lo, hi]`` (deg, conventions C3, mod
        180; ``lo > hi`` wraps through 0): a needle guide's angle, or a known
        insertion angle +- a tolerance.
    roi : ndarray (H, W) bool, (x0, y0, x1, y1) or None
        Region of interest: a mask, or a box in px; the needle lies in it.
    prior_axis : ndarray (2, 2) or None
        The previous frame's axis ``[[x_entry, y_entry], [x_tip, y_tip]]`` px
        (sequences): the angle is searched within ``prior_tol_deg`` of it and
        the shaft within ``prior_band_px`` of its line.
    prior_tol_deg : float
    prior_band_px : float or None
        None: 3 x the expected shaft width.
    """

    entry: str | None = None
    angle_range_deg: tuple | None = None
    roi: object = None
    prior_axis: np.ndarray | None = None
    prior_tol_deg: float = 5.0
    prior_band_px: float | None = None

    def __post_init__(self):
        if self.entry not in (None, "left", "right"):
            raise ValueError(f"entry must be None, 'left' or 'right', got {self.entry!r}")
        if self.angle_range_deg is not None:
            r = self.angle_range_deg
            try:
                lo, hi = (float(v) for v in r)
            except (TypeError, ValueError):
                raise ValueError(f"angle_range_deg must be two numbers (lo, hi) in deg, got {r!r}") from None
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise ValueError(f"angle_range_deg must be finite, got {r!r}")
            object.__setattr__(self, "angle_range_deg", (lo % 180.0, hi % 180.0))
        if self.prior_axis is not None:
            a = np.asarray(self.prior_axis, dtype=float)
            if a.shape != (2, 2) or not np.isfinite(a).all() or not np.any(a[1] - a[0]):
                raise ValueError("prior_axis must be [[x_entry, y_entry], [x_tip, y_tip]] (px), two distinct points")
            object.__setattr__(self, "prior_axis", a)
        if not (0 < self.prior_tol_deg <= 90):
            raise ValueError(f"prior_tol_deg must be in (0, 90], got {self.prior_tol_deg!r}")
        _positive_or_none("Hints", "prior_band_px", self.prior_band_px)

    @property
    def empty(self) -> bool:
        return self.entry is None and self.angle_range_deg is None and self.roi is None \
            and self.prior_axis is None

    def angle_range(self) -> tuple | None:
        """The combined angle constraint ``(lo, hi)`` of entry, angle range and prior axis."""
        ranges = []
        if self.entry == "left":
            ranges.append((0.5, 89.5))
        elif self.entry == "right":
            ranges.append((90.5, 179.5))
        if self.angle_range_deg is not None:
            ranges.append(self.angle_range_deg)
        if self.prior_axis is not None:
            d = self.prior_axis[1] - self.prior_axis[0]
            a = math.degrees(math.atan2(d[1], d[0])) % 180.0
            ranges.append(((a - self.prior_tol_deg) % 180.0, (a + self.prior_tol_deg) % 180.0))
        if not ranges:
            return None
        if len(ranges) == 1:
            return ranges[0]
        # intersect on a 0.1 deg grid (ranges may wrap)
        grid = np.arange(0.0, 180.0, 0.1)
        ok = np.ones(len(grid), bool)
        for lo, hi in ranges:
            ok &= angle_in_range(grid, lo, hi)
        if not ok.any():
            raise ValueError(f"the hints' angle ranges do not overlap: {ranges}")
        idx = np.flatnonzero(ok)
        # the allowed set is an interval (possibly wrapping); find its ends
        gaps = np.flatnonzero(np.diff(idx) > 1)
        if len(gaps) == 0:
            return float(grid[idx[0]]), float(grid[idx[-1]])
        return float(grid[idx[gaps[0] + 1]]), float(grid[idx[gaps[0]]])

    def roi_mask(self, shape, shaft_px: float) -> np.ndarray | None:
        """The combined region of interest (bool (H, W)) of ``roi`` and the prior axis, or None."""
        import cv2

        h, w = int(shape[0]), int(shape[1])
        mask = None
        if self.roi is not None:
            r = self.roi
            if isinstance(r, np.ndarray) and r.ndim == 2:
                if r.shape != (h, w):
                    raise ValueError(f"roi mask has shape {r.shape}, the image {(h, w)}")
                mask = r.astype(bool)
            else:
                try:
                    x0, y0, x1, y1 = (float(v) for v in r)
                except (TypeError, ValueError):
                    raise ValueError(f"roi must be a bool mask (H, W) or a box (x0, y0, x1, y1) px, got {r!r}") from None
                if not (x1 > x0 and y1 > y0):
                    raise ValueError(f"roi box must have x1 > x0 and y1 > y0, got {r!r}")
                mask = np.zeros((h, w), bool)
                mask[max(int(math.floor(y0)), 0):max(int(math.ceil(y1)) + 1, 0),
                     max(int(math.floor(x0)), 0):max(int(math.ceil(x1)) + 1, 0)] = True
            if not mask.any():
                raise ValueError("roi lies outside the image")
        if self.prior_axis is not None:
            band = self.prior_band_px if self.prior_band_px is not None else 3.0 * shaft_px
            p0, p1 = self.prior_axis
            u = (p1 - p0) / np.hypot(*(p1 - p0))
            far = float(h + w)
            n = np.array([-u[1], u[0]])
            poly = np.array([p0 - far * u - band * n, p0 + far * u - band * n,
                             p0 + far * u + band * n, p0 - far * u + band * n])
            m = np.zeros((h, w), np.uint8)
            cv2.fillConvexPoly(m, np.round(poly * 16).astype(np.int32), 1, lineType=cv2.LINE_8, shift=4)
            mask = m.astype(bool) if mask is None else (mask & m.astype(bool))
        return mask


@dataclass(frozen=True)
class Scale:
    """The localizer's lengths in px for one frame (from the pixel spacing and the settings).

    Attributes
    ----------
    pixel_mm : float
        mm per px used (0.06 when the frame's is unknown).
    sigma, lambd : float
        Gabor width and wavelength (px).
    shaft_px : float
        Expected shaft width ``lambda / 2`` (px).
    kernel_radius : int
        ``ceil(3 sigma)`` (px).
    band, ransac_threshold, max_gap, min_length, roi_thickness : float
        See :class:`RansacSettings`, :class:`TipSettings`, :class:`ScoreSettings` (px).
    """

    pixel_mm: float
    sigma: float
    lambd: float
    shaft_px: float
    kernel_radius: int
    band: float
    ransac_threshold: float
    max_gap: float
    min_length: float
    roi_thickness: float


def resolve_scale(pixel_mm: float | None, settings: LocalizerSettings = DEFAULT_SETTINGS) -> Scale:
    """Every length of the localizer in px for a pixel spacing (None: 0.06 mm/px)."""
    from needleloc import gabor as _gabor

    px = _gabor.DEFAULT_PIXEL_MM if pixel_mm is None else float(pixel_mm)
    g = settings.gabor
    if g.sigma_px is None and g.lambd_px is None:
        sigma, lambd = _gabor.default_gabor_params(px, needle_diameter_mm=g.needle_diameter_mm,
                                                   relation=g.relation)
    else:
        sigma, lambd = _gabor.resolve_params(g.sigma_px, g.lambd_px, pixel_mm=px, relation=g.relation)
    r, t, sc = settings.ransac, settings.tip, settings.score
    shaft = lambd / 2.0
    return Scale(pixel_mm=px, sigma=sigma, lambd=lambd, shaft_px=shaft,
                 kernel_radius=int(math.ceil(3 * sigma)),
                 band=r.band_px if r.band_px is not None else max(1.5 * lambd, 20.0),
                 ransac_threshold=r.threshold_px if r.threshold_px is not None else lambd / 4.0,
                 max_gap=r.max_gap_px if r.max_gap_px is not None else 4.0 * lambd,
                 min_length=sc.min_length_mm / px,
                 roi_thickness=t.roi_thickness_px if t.roi_thickness_px is not None else 2.0 * shaft)
