"""Needle localization in one 2-D B-mode frame: the orchestrator.

:func:`locate` runs the stages, each a public function in its own module
with typed inputs and results:

======================  ===========================================  =============================
stage                   function                                     result
======================  ===========================================  =============================
preprocess              :func:`needleloc.preprocess.prepare`         :class:`~needleloc.preprocess.Frame`
axis candidates         :func:`needleloc.hypotheses.find_hypotheses` :class:`~needleloc.hypotheses.Hypotheses`
Gabor + thresholds      :func:`needleloc.axis.gabor_stage`           :class:`~needleloc.axis.GaborStage`
binarize + RANSAC       :func:`needleloc.axis.fit_axis`              :class:`~needleloc.axis.AxisFit`
tip                     :func:`needleloc.tip.estimate_tip`           :class:`~needleloc.tip.TipEstimate`
score                   :func:`decide`                               :class:`Localization`
======================  ===========================================  =============================

The frame is prepared (grey, imaging region, lengths in px, the outside of
the region filled), several straight bright ridges are found and each is
scored as a needle by its evidence (ridge not step, a finite segment whose
tip lies inside the region, parallel clutter, ...); the best one is refined
at full resolution by the source's steps (Gabor filter at its angle, median
7 x 7, entropy-tuned threshold, RANSAC), and the tip found on its ROI by the
tip probability map (eqs. 27-33). The frame holds a needle when the calibrated
probability of the best candidate's line (the sum over the candidates on it:
a shaft found twice or in pieces) reaches ``settings.score.threshold`` and
its visible shaft is at least ``min_length_mm`` long. A frame without a needle is an
answer (``found=False`` and a reason), not an error.

The same stages as :class:`needleloc.pipeline.Stage` s, for the bin-packed
real-time pipeline, are :func:`localizer_stages`; running them in order gives
exactly :func:`locate`'s answer.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from needleloc.axis import AxisFit, GaborStage, fit_axis, gabor_stage, refine_axis
from needleloc.hypotheses import Hypotheses, crosses_as_layer, find_hypotheses
from needleloc.preprocess import Frame, check_pixel_mm, prepare
from needleloc.ransac import line_angle_deg
from needleloc.region import distance_to_region_edge
from needleloc.settings import DEFAULT_SETTINGS, Hints, LocalizerSettings
from needleloc.tip import TipEstimate, estimate_tip

__all__ = ["Localization", "Stages", "locate", "decide", "localizer_stages", "STAGE_NAMES",
           "make_hints"]

#: Stage names, in order (``timings_ms`` keys and the pipeline's stages).
STAGE_NAMES = ("prepare", "candidates", "gabor", "ransac", "tip", "score")


@dataclass(frozen=True, eq=False)
class Stages:
    """Every stage's typed result for one frame (``return_intermediates=True``)."""

    frame: Frame
    hypotheses: Hypotheses | None = None
    gabor: GaborStage | None = None
    axis: AxisFit | None = None
    tip: TipEstimate | None = None


@dataclass(frozen=True, eq=False)
class Localization:
    """Answer of :func:`locate` (coordinates in px, x = column, y = row down).

    Attributes
    ----------
    found : bool
    angle_deg : float or None
        Needle angle ``atan2(dy, dx) mod 180`` in [0, 180) (deg).
    axis : ndarray (2, 2) or None
        ``[[x_entry, y_entry], [x_tip, y_tip]]`` px; the entry is the proximal
        end of the visible shaft (the image border, or where it comes out of a
        water gap).
    tip : ndarray (2,) or None
        ``[x_tip, y_tip]`` px.
    tip_mm : ndarray (2,) or None
        ``tip * pixel_mm`` (mm), only when ``pixel_mm`` was given.
    score : float
        Calibrated probability that the answer is a needle, in [0, 1].
    reason : str
        '' when found, else why not.
    theta_deg : float or None
        Gabor orientation of the axis stage (``angle_deg + 90``).
    roi : ndarray (4, 2) or None
        Corners of the eq. (20) rectangle (px).
    pixel_mm : float or None
    region : ndarray (K, 2) or None
        Polygon ``[x, y]`` px of the detected imaging region (None: the whole
        frame or a user's mask).
    timings_ms : dict
        Stage name -> ms (``time.perf_counter``), plus ``total``.
    intermediates : Stages or None
        With ``return_intermediates=True``: every stage's result (the
        difference locator of :mod:`needleloc.sequence` gives its own
        :class:`~needleloc.sequence.DifferenceStages`).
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
    region: np.ndarray | None = None
    intermediates: object = None

    @property
    def entry(self) -> np.ndarray | None:
        """``[x_entry, y_entry]`` px (proximal end of the visible shaft) or None."""
        return None if self.axis is None else self.axis[0]

    def to_dict(self) -> dict:
        """JSON-ready dict: found, angle_deg, axis, tip, tip_mm, score, reason."""
        def lst(a):
            return None if a is None else np.asarray(a, dtype=float).round(3).tolist()
        return dict(found=bool(self.found),
                    angle_deg=None if self.angle_deg is None else round(float(self.angle_deg), 3),
                    axis=lst(self.axis), tip=lst(self.tip), tip_mm=lst(self.tip_mm),
                    score=round(float(self.score), 4), reason=self.reason)


def make_hints(entry=None, angle_range_deg=None, roi=None, prior_axis=None, angle_deg=None,
               angle_tol_deg: float = 3.0) -> Hints:
    """:class:`Hints` from :func:`locate`'s keyword arguments (``angle_deg`` = a known angle
    +- ``angle_tol_deg``)."""
    if angle_deg is not None:
        if isinstance(angle_deg, (bool, np.bool_)) or not isinstance(angle_deg, (int, float, np.integer, np.floating)):
            raise TypeError(f"angle_deg must be a real number (deg) or None, got {type(angle_deg).__name__}")
        a = float(angle_deg)
        if not math.isfinite(a):
            raise ValueError(f"angle_deg must be finite, got {angle_deg!r}")
        if not (0 < angle_tol_deg <= 90):
            raise ValueError(f"angle_tol_deg must be in (0, 90] deg, got {angle_tol_deg!r}")
        known = ((a - angle_tol_deg) % 180.0, (a + angle_tol_deg) % 180.0)
        if angle_range_deg is not None:
            raise ValueError("give angle_deg or angle_range_deg, not both")
        angle_range_deg = known
    return Hints(entry=entry, angle_range_deg=angle_range_deg, roi=roi, prior_axis=prior_axis)


def decide(frame: Frame, hyp: Hypotheses | None, axis: AxisFit | None, tip: TipEstimate | None, *,
           settings: LocalizerSettings = DEFAULT_SETTINGS, timings: dict | None = None,
           stages: Stages | None = None) -> Localization:
    """The final answer from the stages' results (the ``score`` stage).

    Found when the probability of the best candidate's line
    (:attr:`Hypotheses.line_probability`) reaches the threshold, the
    visible shaft is at least ``min_length_mm`` long and it does not cross the
    region like a layer (within ``crossing_max_angle_deg`` of the horizontal,
    its tip and its entry within ``crossing_margin`` shaft widths of the
    region's boundary, along the axis; a needle's tip lies inside); otherwise
    ``found=False`` with the first reason that applies. The angle is the axis
    stage's (RANSAC + TLS), or, when the tip stage had to extend the visible
    run (:mod:`needleloc.tip`, step 8: the RANSAC line covered the proximal
    part of a long shaft only), that of its brightness-ridge refit over the
    whole shaft.
    """
    T = {} if timings is None else timings
    px = frame.pixel_mm
    region_poly = frame.region.polygon

    def answer(found, reason, score=0.0, angle=None, axis_pts=None, tip_pt=None, roi=None):
        return Localization(found=found, angle_deg=angle, axis=axis_pts, tip=tip_pt,
                            tip_mm=None if (tip_pt is None or px is None or not found) else tip_pt * px,
                            score=float(score), reason=reason,
                            theta_deg=None if angle is None else (angle % 180.0) + 90.0,
                            roi=roi, pixel_mm=px, timings_ms=T, region=region_poly,
                            intermediates=stages)

    if frame.constant:
        return answer(False, frame.constant)
    if hyp is None or not hyp.candidates:
        return answer(False, "no line-like structure")
    p = hyp.line_probability
    if axis is None:
        return answer(False, "no line-like structure (the axis stage found no line)", score=min(p, 0.49))
    angle = float(axis.angle_deg)
    if tip is None:
        return answer(False, "axis too short", score=min(p, 0.49), angle=angle)
    if tip.extended:            # the tip stage's refit over the whole shaft (needleloc.tip, step 8)
        angle = line_angle_deg(tip.direction)
    length = float(np.hypot(*(tip.tip - tip.entry)))
    u = (tip.tip - tip.entry) / max(length, 1e-9)
    reach = settings.score.crossing_margin * frame.scale.shaft_px
    if (crosses_as_layer(angle, settings) and distance_to_region_edge(tip.tip, u, frame.region.mask) < reach
            and distance_to_region_edge(tip.entry, -u, frame.region.mask) < reach):
        return answer(False, "line crosses the whole imaging region (a layer, not a needle)",
                      score=min(p, 0.49), angle=angle, axis_pts=tip.axis, tip_pt=tip.tip, roi=tip.roi)
    if length < frame.scale.min_length:
        return answer(False, "visible shaft too short", score=min(p, 0.49), angle=angle,
                      axis_pts=tip.axis, tip_pt=tip.tip, roi=tip.roi)
    if p < settings.score.threshold:
        return answer(False, f"no needle-like line (best score {p:.2f})", score=p, angle=angle,
                      axis_pts=tip.axis, tip_pt=tip.tip, roi=tip.roi)
    return answer(True, "", score=p, angle=angle, axis_pts=tip.axis, tip_pt=tip.tip, roi=tip.roi)


class _Run:
    """One frame's way through the stages (the pipeline's frame context)."""

    __slots__ = ("image", "pixel_mm", "hints", "settings", "rng", "keep", "region", "T", "t_all",
                 "frame", "hyp", "gab", "axis", "tip", "result")

    def __init__(self, image, pixel_mm, hints, settings, rng, keep, region):
        self.image, self.pixel_mm, self.hints, self.settings = image, pixel_mm, hints, settings
        self.rng, self.keep, self.region = rng, keep, region
        self.T = {}
        self.t_all = time.perf_counter()
        self.frame = self.hyp = self.gab = self.axis = self.tip = self.result = None

    @property
    def done(self) -> bool:
        return self.result is not None

    def __getstate__(self):
        """The frame context as it is handed on to the next bin's process.

        :class:`needleloc.pipeline.ProcessPipeline` pickles the context between
        bins. Without intermediates (``keep`` False) the parts that no stage
        still to run reads stay behind: the input image once the frame is
        prepared (the frame holds it), the ridge maps of the candidate search
        (the later stages read only the candidates and each scale's ``sigma`` and
        ``factor``) and the tip stage's strips, Gabor response and tip map (the
        score reads the tip, the entry, the ROI and the refit direction). On a
        640 x 480 frame the context after the candidate search shrinks from 1.55
        to 0.62 MB, after the tip stage from about 3.5 to 1.1 MB; the coarse
        scales' maps, each under the pipeline's ``min_shared_bytes`` (64 kB then),
        went through its pipe rather than its shared ring. On ``data/sequence`` the pipeline's
        interval fell from 49.5 to 31.7 ms per frame (medians of 6 alternating
        runs). Run in one process, nothing changes.
        """
        state = {k: getattr(self, k) for k in self.__slots__}
        if not self.keep:
            if self.frame is not None:
                state["image"] = None
            if self.hyp is not None:
                state["hyp"] = replace(self.hyp, bank=tuple(_without_maps(rm) for rm in self.hyp.bank))
            if self.tip is not None:
                state["tip"] = replace(self.tip, strip=None, response=_EMPTY, binary=_EMPTY, tip_map=None)
        return state

    def __setstate__(self, state):
        for k, v in state.items():
            setattr(self, k, v)

    def _finish(self):
        stages = Stages(self.frame, self.hyp, self.gab, self.axis, self.tip) if self.keep else None
        self.result = decide(self.frame, self.hyp, self.axis, self.tip, settings=self.settings,
                             timings=self.T, stages=stages)
        self.T["total"] = (time.perf_counter() - self.t_all) * 1e3

    def _timed(self, name, fn):
        t = time.perf_counter()
        fn()
        self.T[name] = self.T.get(name, 0.0) + (time.perf_counter() - t) * 1e3

    # the stages, in STAGE_NAMES order
    def prepare(self):
        self._timed("prepare", lambda: setattr(self, "frame", prepare(
            self.image, self.pixel_mm, region=self.region, settings=self.settings)))
        if self.frame.constant:
            self._finish()

    def candidates(self):
        self._timed("candidates", lambda: setattr(self, "hyp", find_hypotheses(
            self.frame, self.hints, settings=self.settings)))
        if not self.hyp.candidates:
            self._finish()

    def gabor(self):
        c = self.hyp.best
        wf = self.settings.candidates.scales[c.scale] if c.scale < len(self.settings.candidates.scales) else 1.0
        self._timed("gabor", lambda: setattr(self, "gab", gabor_stage(
            self.frame, c, width_factor=wf, settings=self.settings)))

    def ransac(self):
        c = self.hyp.best
        wf = self.settings.candidates.scales[c.scale] if c.scale < len(self.settings.candidates.scales) else 1.0

        def run():
            ax = fit_axis(self.frame, c, self.gab, settings=self.settings, rng=self.rng)
            self.axis = refine_axis(self.frame, ax, c, width_factor=wf, settings=self.settings, rng=self.rng)
            # the intermediates show the Gabor stage the final axis was fitted on
            self.gab = self.axis.gabor
        self._timed("ransac", run)

    def tip_stage(self):
        self._timed("tip", lambda: setattr(self, "tip", estimate_tip(
            self.frame, self.axis, candidate_end=self.hyp.line_end,
            candidate_sigma_px=self.hyp.line_end_sigma_px, settings=self.settings)))

    def score(self):
        self._timed("score", self._finish)


_STAGE_METHODS = ("prepare", "candidates", "gabor", "ransac", "tip_stage", "score")


#: Stand-in for an array that a handed-on frame context leaves behind (``_Run.__getstate__``).
_EMPTY = np.zeros((0, 0), np.float32)


def _without_maps(rm):
    """``rm`` (a :class:`~needleloc.candidates.RidgeMaps`) without its arrays: scale and
    reduction only."""
    return replace(rm, image=_EMPTY, valid=_EMPTY.astype(bool), region=_EMPTY.astype(bool),
                   strength=_EMPTY, even=_EMPTY, odd=_EMPTY, direction_deg=_EMPTY)


def _check(settings, rng):
    if not isinstance(settings, LocalizerSettings):
        raise TypeError(f"settings must be a LocalizerSettings, got {type(settings).__name__}")
    if not (rng is None or isinstance(rng, (int, np.integer, np.random.Generator))) or isinstance(rng, bool):
        raise TypeError(f"rng must be None, an int seed or a numpy Generator, got {type(rng).__name__}")


def locate(image, pixel_mm: float | None = None, *, entry: str | None = None,
           angle_range_deg=None, angle_deg: float | None = None, roi=None, prior_axis=None,
           region=None, hints: Hints | None = None, settings: LocalizerSettings = DEFAULT_SETTINGS,
           rng=0, return_intermediates: bool = False) -> Localization:
    """Locate the needle's axis and tip in one frame.

    Parameters
    ----------
    image : array_like
        Greyscale or colour frame (converted by :func:`needleloc.io.as_gray_u8`).
    pixel_mm : float or None
        Pixel spacing (mm per px). Sets the scale of the needle (a 22G shaft by
        default, :class:`~needleloc.settings.GaborSettings`) and gives
        ``tip_mm``; None assumes 0.06 mm/px for the scale and returns no mm.
    entry : {None, "left", "right"}
        Hint: the needle enters at the left (going down-right) or the right.
    angle_range_deg : (float, float) or None
        Hint: the needle's angle lies in this range (deg, mod 180), e.g. a
        needle guide's.
    angle_deg : float or None
        Hint: a known insertion angle (deg, thesis 4.2.2); the same as
        ``angle_range_deg=(angle_deg - 3, angle_deg + 3)``.
    roi : ndarray (H, W) bool, (x0, y0, x1, y1) or None
        Hint: the needle lies in this region of interest.
    prior_axis : ndarray (2, 2) or None
        Hint: the previous frame's axis (sequences).
    region : ImagingRegion, ndarray (H, W) bool or None
        The imaging region; None: detected (:func:`needleloc.region.detect_region`).
    hints : Hints or None
        All hints at once (instead of the keywords above).
    settings : LocalizerSettings
        Every parameter, grouped by stage (documented defaults).
    rng : None, int or Generator
        RANSAC seed; the default 0 makes the answer deterministic.
    return_intermediates : bool
        Keep every stage's result in ``intermediates`` (:class:`Stages`).

    Returns
    -------
    Localization
        A frame without a needle gives ``found=False`` and a reason; bad input
        (wrong type or shape, bad hints) raises ``TypeError`` / ``ValueError``.
    """
    _check(settings, rng)
    check_pixel_mm(pixel_mm)
    if hints is None:
        hints = make_hints(entry, angle_range_deg, roi, prior_axis, angle_deg)
    elif any(v is not None for v in (entry, angle_range_deg, roi, prior_axis, angle_deg)):
        raise ValueError("give hints either as a Hints object or as keywords, not both")
    run = _Run(image, pixel_mm, hints, settings, rng, return_intermediates, region)
    for name in _STAGE_METHODS:
        getattr(run, name)()
        if run.done:
            break
    return run.result


def localizer_stages(pixel_mm: float | None = None, *, hints: Hints | None = None,
                     settings: LocalizerSettings = DEFAULT_SETTINGS, rng=0, region=None,
                     return_intermediates: bool = False) -> list:
    """The stages of :func:`locate` as :class:`needleloc.pipeline.Stage` s.

    Running them in order on ``ctx = {"frame": image}`` leaves
    ``ctx["result"]`` equal to ``locate(image, pixel_mm, hints=hints, ...)``.
    A frame that ends early (no needle) sets ``ctx["done"]``. Stage names:
    :data:`STAGE_NAMES`.
    """
    from needleloc.pipeline import Stage

    _check(settings, rng)
    check_pixel_mm(pixel_mm)
    hints = Hints() if hints is None else hints

    def first(ctx):
        run = _Run(ctx["frame"], pixel_mm, hints, settings, rng, return_intermediates, region)
        ctx["run"] = run
        run.prepare()
        _sync(ctx, run)

    def step(method):
        def fn(ctx):
            run = ctx["run"]
            getattr(run, method)()
            _sync(ctx, run)
        return fn

    stages = [Stage(STAGE_NAMES[0], first)]
    stages += [Stage(n, step(m)) for n, m in zip(STAGE_NAMES[1:], _STAGE_METHODS[1:])]
    return stages


def _sync(ctx, run):
    if run.done:
        ctx["result"] = run.result
        ctx["done"] = True
