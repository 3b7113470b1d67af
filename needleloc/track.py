"""Needle tip tracking in a frame sequence: localizer + Kalman filter (thesis chapter V, 5.1).

:func:`iter_track` (and :func:`track`, its list form) runs, for each frame,

1. the single-frame localizer (:func:`needleloc.locate.locate`, or any
   ``locate_fn`` returning an object with ``found``, ``tip``, ``axis``,
   ``score`` and ``angle_deg``), with the **frame-to-frame prior**: the axis
   of the previous frame's accepted measurement is passed as
   ``prior_axis`` (the localizer searches within ``Hints.prior_tol_deg`` of
   its angle and a band around its line, see :class:`needleloc.settings.Hints`);
   after a frame without an accepted measurement the next one searches
   freely (with the insertion angle, once it is known);
2. the **measurement checks**: a detection below ``min_score`` is no
   measurement; with a prior (or a known line), the localizer's best
   candidate is taken even below its score threshold (a short shaft at the
   start of an insertion has a low single-frame score but lies on the
   line), from ``prior_min_score`` on. A measurement that contradicts the
   motion model is **rejected** with a reason: its axis is more than
   ``angle_tol_deg`` off the insertion angle, its tip more than
   ``axis_tol_mm`` off the shaft's line (a tip does not leave its shaft's
   line), or it falls outside the Kalman filter's innovation gate (in mm:
   :meth:`needleloc.kalman.KalmanTip.gate_radius`: the 99 % chi-square gate,
   never below ``gate_min_mm`` and never beyond ``gate_min_mm +
   max_speed_mm_s x`` the time since the last accepted measurement -- a
   hand-held needle does not move faster than that);
3. the **Kalman filter** (:mod:`needleloc.kalman`, eq. 34) in mm: predict,
   then update with the accepted tip or ``None`` (missed frame, invisible
   needle, rejected measurement, unreadable frame). Once the insertion angle
   is known the filter is a constant-velocity model *along the shaft*
   (:meth:`~needleloc.kalman.KalmanTip.set_direction`): through missed
   frames it coasts along the shaft at the estimated insertion speed (the
   Theil-Sen slope of the last accepted tips; the last step's speed when the
   last tip lies off that slope's line by more than
   ``velocity_change_sigma`` x the measurement noise: the needle stopped or
   turned back just before the dropout);
4. **re-acquisition**: ``reacquire_after`` consecutive rejected confident
   detections that agree with each other (on one line, each within
   reach of the previous at ``max_speed_mm_s``) restart the line and the filter on them
   (velocity from the last two) instead of locking the tracker out.

The insertion angle (the *sequence estimate*, thesis 4.2.2: determined at the
beginning of the insertion, constant afterwards) is ``angle_deg`` when given,
else the median angle of the first ``n_angle`` accepted detections with an
axis at least ``min_axis_mm`` long; the shaft's line is the median
perpendicular offset of the accepted tips on that angle.

Before the first detection
--------------------------
A confident detection (``found`` and ``score >= min_score``) starts the
filter at once. A weak one (the localizer's candidate below its threshold)
is kept as *tentative*; it becomes the first detection when the next frame
(or the one after) gives a weak or confident candidate that agrees with it:
angle within ``angle_tol_deg`` (or ``atan(axis_tol_mm / L)`` for the
shorter shaft ``L``: a short shaft gives a poor angle), tip within
``axis_tol_mm`` of its line, the
proximal end of both within ``entry_margin_mm`` of the image border (a
needle comes in from outside the image) and the tip advanced along the line
by ``min_advance_mm`` per frame and at most ``max_speed_mm_s`` (a needle being
inserted; a speckle streak of a still probe does not move). The tentative
candidate's axis is the next frame's prior. The filter then starts on the
second one with the velocity of the pair; so does a confident detection
that such a tentative candidate of the frame before (or the one before
that) agrees with.

Every frame gives a :class:`TrackRecord`: ``frame``, ``t_s``, ``found``
(an accepted measurement), ``measured`` (the localizer's tip, px, also when
rejected; None without one), ``tip`` (filtered, px, from the first detection
on; None before), ``tip_mm``, ``predicted`` (the filter's prediction, px),
``decision`` (``initialised``, ``accepted``, ``rejected``, ``re-acquired``,
``coasting``, ``no estimate``), ``gated`` (the measurement was rejected),
``innovation_mm`` and ``gate_mm``, ``prior`` (the localizer got a prior
axis), ``score``, ``reason``, ``error`` (unreadable frame: the stream goes on).

Noise parameters (physical units), from the Q/R study
------------------------------------------------------
The filter works in mm (state ``[x, y, vx, vy]`` in mm and mm/s), so Q and R
are physical (:class:`TrackerSettings`):

``measurement_noise_mm = 0.3`` along the shaft and
``measurement_across_mm = 0.15`` across it (R): the localizer's tip error on
``data/sequence``, 0.31 mm RMS along the shaft (mostly the PSF blur beyond
the tip) and 0.14 mm across (difference measure); before the angle is
known, ``R = 0.3^2 I``.

``accel_std_mm_s2 = 100`` (Q: the discrete white-noise acceleration along
the shaft; ``accel_across_mm_s2 = 20`` across it, a fifth: the tip stays
near its line, but a sequence angle a fraction of a degree off -- 0.5 deg
is 0.17 mm across over 20 mm of shaft -- is followed rather than fought).
The Q/R study (:func:`needleloc.tissue_sim.qr_study`, thesis 6.2.1; table in
:mod:`needleloc.tissue_sim`) shows that the filter depends on ``q / r``
only, that the RMS is flat from ``q / r = 60`` to ``400 s^-2`` (0.24-0.29
mm at 0.25 mm noise) and rises steeply below 40 (the filter lags: 0.75 mm at
10, the source's worst). Its insertion is smooth (minimum-jerk); a hand-held
one stops and reverses within a frame, so the default sits on the flat side
far from the lag: ``q / r = 100 / 0.3 = 333 s^-2``.

``init_velocity_std_mm_s = 30``: the velocity at the first detection is
unknown, up to a fast insertion. The gate: ``gate_chi2 = 9.21`` (99 %),
never below ``gate_min_mm = 1.0`` (a real stop or reversal moves the tip
by up to a millimetre from the prediction within one frame at 30 fps) and
never beyond ``gate_min_mm + max_speed_mm_s dt`` with ``max_speed_mm_s =
25`` (a hand-held insertion runs at 1-20 mm/s; ``dt`` the time since the
last accepted measurement: 1.8 mm at 30 fps, 6 mm at 5 fps, where a
measurement 7 mm along the shaft from the prediction is rejected whatever
the filter's covariance); ``reacquire_after = 3``; ``axis_tol_mm = 1.0``
(the reverberation copies of the shaft, 0.6 mm deeper, still count as on
the line).

Without ``pixel_mm`` the mm values are converted with 0.06 mm/px
(:data:`needleloc.gabor.DEFAULT_PIXEL_MM`) and ``tip_mm`` is None.

CLI
---
:func:`add_parser` adds the ``track`` sub-command to an argparse
sub-parsers object and :func:`cmd_track` runs it::

    needleloc track FRAME... | VIDEO | DICOM [--fps 30] [--pixel-mm MM] [--entry left|right]
                    [--angle-deg A] [--difference] [--json] [--truth TRUTH.json]
                    [--save-overlay DIR] [--gif FILE]

One line per frame (one JSON object per line with ``--json``: ``frame``,
``t_s``, ``found``, ``measured``, ``tip``, ``tip_mm``, ``predicted``,
``decision``, ``gated``, ``innovation_mm``, ``gate_mm``, ``prior``,
``score``, ``reason``, ``image``, plus ``error`` for an unreadable frame,
and with ``--truth`` ``true_tip`` and ``error_mm``). A DICOM file (single or
multi-frame ultrasound, :func:`needleloc.io.read_dicom`) gives its frames,
its frame times and its pixel spacing. ``--truth`` scores the track against
a sequence truth file (:func:`needleloc.evaluate.score_track`, the same
report as ``needleloc evaluate TRUTH.json``), printed after the frames (with
``--json``: one last object ``{"summary": ...}``, the metrics of
:meth:`needleloc.evaluate.SequenceReport.metrics`; without ``--fps`` the
truth file's frame rate is used). ``--save-overlay DIR``
writes ``DIR/<frame>_track.png`` and ``--gif FILE`` an animated GIF, both at
the frames' full resolution (:func:`draw_track_frame`). Exit code 0, 1 if
some frames could not be read (or the video could not be opened), 2 for
usage errors.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import cv2
import numpy as np

from needleloc._argtypes import output_folder, positive_float as _positive_float
from needleloc.io import ImageReadError, as_gray_u8, read_image
from needleloc.kalman import CHI2_2DOF, KalmanTip

__all__ = ["TrackRecord", "TrackerSettings", "DEFAULT_TRACKER", "track", "iter_track",
           "read_video", "video_fps", "make_kalman", "track_errors", "load_sequence",
           "draw_track_frame", "draw_title_frame", "write_track_gif", "add_parser", "cmd_track", "VIDEO_SUFFIXES",
           "DECISIONS"]

#: File suffixes taken as videos by the CLI (a single such argument).
VIDEO_SUFFIXES = (".avi", ".mp4", ".mov", ".mkv", ".mpg", ".mpeg", ".m4v", ".wmv", ".webm")

#: The values of ``TrackRecord.decision``.
DECISIONS = ("no estimate", "initialised", "accepted", "rejected", "re-acquired", "coasting")


@dataclass(frozen=True)
class TrackerSettings:
    """Every parameter of the tracker (module docstring: the defaults and why).

    Attributes
    ----------
    accel_std_mm_s2 : float
        Q: white-noise acceleration std along the shaft (isotropic before the
        insertion angle is known), mm/s^2.
    accel_across_mm_s2 : float
        Q across the shaft once the angle is known, mm/s^2 (0: the tip stays
        on its line).
    measurement_noise_mm : float
        R: the localizer's tip error along the shaft (isotropic before the
        angle is known), mm (std).
    measurement_across_mm : float
        R across the shaft, mm (std).
    init_velocity_std_mm_s : float
        Velocity std at the first detection, mm/s.
    q_model : {"discrete", "continuous"}
        :func:`needleloc.kalman.white_noise_accel_q`.
    gate_chi2 : float or None
        Chi-square gate on the innovation (99 %: 9.21); None: only the mm bounds.
    gate_min_mm : float
        The innovation gate in mm: never below this.
    max_speed_mm_s : float
        The fastest plausible tip motion (mm/s): the gate never reaches
        beyond ``gate_min_mm + max_speed_mm_s x`` the time since the last
        accepted measurement (mm).
    reacquire_after : int or None
        Consecutive consistent rejections that restart the track (None: never).
    axis_tol_mm : float
        Largest distance of a measured tip from the shaft's line, mm.
    angle_tol_deg : float
        Largest difference of a measured axis from the insertion angle, deg.
    fix_angle : bool
        Fix the insertion angle from the first ``n_angle`` accepted detections
        with an axis of at least ``min_axis_mm`` (without ``angle_deg``).
    n_angle : int
    min_axis_mm : float
    min_score : float
        Confident detection: the localizer's score at least this.
    prior : bool
        Pass the previous accepted axis to the localizer (``prior_axis``).
    prior_min_score : float
        With a prior or a known line, the localizer's best candidate counts
        as a measurement from this score on (found or not).
    entry_margin_mm : float
        Tentative first detection: the proximal end of the shaft within this
        distance of the image border, mm.
    min_advance_mm : float
        Tentative first detection: the tip advanced at least this much per
        frame between the two candidates, mm.
    velocity_window : int
        Coasting: at the first missed frame the filter's velocity along the
        shaft becomes the Theil-Sen slope (median of the pairwise slopes) of
        the last ``velocity_window`` accepted tips along the shaft (within
        ``velocity_window + 2`` frames); 0 or 1: the filter's own velocity.
    velocity_change_sigma : float
        ... unless the last of those tips lies more than this many
        ``measurement_noise_mm`` off the Theil-Sen line (the motion changed
        at the last frame: the needle stopped, started or turned back), when
        the velocity is that of the last step (0: never).
    """

    accel_std_mm_s2: float = 100.0
    accel_across_mm_s2: float = 20.0
    measurement_noise_mm: float = 0.3
    measurement_across_mm: float = 0.15
    init_velocity_std_mm_s: float = 30.0
    q_model: str = "discrete"
    gate_chi2: float | None = CHI2_2DOF[0.99]
    gate_min_mm: float = 1.0
    max_speed_mm_s: float = 25.0
    reacquire_after: int | None = 3
    axis_tol_mm: float = 1.0
    angle_tol_deg: float = 5.0
    fix_angle: bool = True
    n_angle: int = 3
    min_axis_mm: float = 5.0
    min_score: float = 0.5
    prior: bool = True
    prior_min_score: float = 0.0
    entry_margin_mm: float = 2.0
    min_advance_mm: float = 0.1
    velocity_window: int = 6
    velocity_change_sigma: float = 3.0

    def __post_init__(self):
        def pos(name, allow_zero=False):
            v = getattr(self, name)
            ok = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) \
                and math.isfinite(float(v)) and (float(v) >= 0 if allow_zero else float(v) > 0)
            if not ok:
                raise ValueError(f"TrackerSettings.{name} must be a finite number "
                                 f"{'>= 0' if allow_zero else '> 0'}, got {v!r}")

        for n in ("accel_std_mm_s2", "measurement_noise_mm", "measurement_across_mm",
                  "init_velocity_std_mm_s", "gate_min_mm", "max_speed_mm_s", "axis_tol_mm",
                  "angle_tol_deg", "min_axis_mm", "entry_margin_mm"):
            pos(n)
        for n in ("accel_across_mm_s2", "min_advance_mm", "velocity_change_sigma"):
            pos(n, allow_zero=True)
        if int(self.velocity_window) != self.velocity_window or self.velocity_window < 0:
            raise ValueError("TrackerSettings.velocity_window must be an integer >= 0")
        if self.q_model not in ("discrete", "continuous"):
            raise ValueError(f"TrackerSettings.q_model must be 'discrete' or 'continuous', got {self.q_model!r}")
        if self.gate_chi2 is not None:
            pos("gate_chi2")
        if self.reacquire_after is not None and (int(self.reacquire_after) != self.reacquire_after
                                                 or self.reacquire_after < 2):
            raise ValueError("TrackerSettings.reacquire_after must be an integer >= 2 or None")
        if int(self.n_angle) != self.n_angle or self.n_angle < 1:
            raise ValueError("TrackerSettings.n_angle must be an integer >= 1")
        for n in ("min_score", "prior_min_score"):
            v = getattr(self, n)
            if not (0.0 <= float(v) <= 1.0):
                raise ValueError(f"TrackerSettings.{n} must be in [0, 1], got {v!r}")
        if self.angle_tol_deg > 90:
            raise ValueError("TrackerSettings.angle_tol_deg must be <= 90")


#: The documented defaults.
DEFAULT_TRACKER = TrackerSettings()


@dataclass(frozen=True)
class TrackRecord:
    """One frame of a track (px: x = column, y = row down; mm = px x pixel_mm).

    Attributes
    ----------
    frame : int
        Index in the sequence (0-based).
    t_s : float
        Frame time (s): ``frame / fps``, or the input's own frame times.
    found : bool
        An accepted needle measurement (it passed every check and the gate).
    measured : ndarray (2,) or None
        The localizer's tip (px), also when it was rejected; None without one.
    tip : ndarray (2,) or None
        Filtered tip (px); None before the first detection.
    tip_mm : ndarray (2,) or None
        ``tip * pixel_mm`` (mm) when pixel_mm was given.
    gated : bool
        The measurement was rejected (gate, angle or line; ``reason`` says which).
    score : float or None
        Localizer confidence.
    angle_deg : float or None
        Localizer's axis angle (deg).
    velocity : ndarray (2,) or None
        Filtered tip velocity (px/s).
    reason : str
        Why no accepted measurement ('' when found).
    error : str or None
        Unreadable / invalid frame.
    image : str or None
        File name of the frame, when it came from a file.
    predicted : ndarray (2,) or None
        The filter's prediction for this frame before its measurement (px).
    decision : str
        One of :data:`DECISIONS`.
    innovation_mm : float or None
        Distance of the measurement from the prediction (mm).
    gate_mm : float or None
        The gate's radius for this frame (mm).
    prior : bool
        The localizer got the previous frame's axis as a hint.
    axis : ndarray (2, 2) or None
        The localizer's axis (entry, tip; px).
    """

    frame: int
    t_s: float
    found: bool
    measured: np.ndarray | None
    tip: np.ndarray | None
    tip_mm: np.ndarray | None
    gated: bool
    score: float | None
    angle_deg: float | None = None
    velocity: np.ndarray | None = None
    reason: str = ""
    error: str | None = None
    image: str | None = None
    predicted: np.ndarray | None = None
    decision: str = "no estimate"
    innovation_mm: float | None = None
    gate_mm: float | None = None
    prior: bool = False
    axis: np.ndarray | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        """JSON-ready dict (px rounded to 0.001, mm to 0.0001)."""
        def vec(a, nd):
            return None if a is None else [round(float(v), nd) for v in np.asarray(a).ravel()]

        def num(v, nd):
            return None if v is None or not math.isfinite(float(v)) else round(float(v), nd)

        d = {"frame": int(self.frame), "t_s": round(float(self.t_s), 6), "found": bool(self.found),
             "measured": vec(self.measured, 3), "tip": vec(self.tip, 3),
             "tip_mm": vec(self.tip_mm, 4), "predicted": vec(self.predicted, 3),
             "decision": self.decision, "gated": bool(self.gated),
             "innovation_mm": num(self.innovation_mm, 4), "gate_mm": num(self.gate_mm, 4),
             "prior": bool(self.prior),
             "score": None if self.score is None else round(float(self.score), 4),
             "reason": self.reason, "image": self.image}
        if self.error is not None:
            d["error"] = self.error
        return d


# ----------------------------------------------------------------------------- input
def read_video(path):
    """Greyscale frames of a video file (``cv2.VideoCapture``), as a generator of uint8 images.

    The file is opened immediately, so a missing or undecodable video raises
    :class:`needleloc.io.ImageReadError` at the call, not at the first frame.
    Colour frames are converted with :func:`needleloc.io.as_gray_u8` (BGR).
    """
    p = Path(path)
    if not p.exists():
        raise ImageReadError(f"{p}: no such file")
    if p.is_dir():
        raise ImageReadError(f"{p}: is a directory, not a video file")
    cap = cv2.VideoCapture(str(p))
    if not cap.isOpened():
        cap.release()
        raise ImageReadError(f"{p}: cannot be opened as a video (unknown format, codec or corrupt file)")

    def frames():
        try:
            while True:
                ok, fr = cap.read()
                if not ok:
                    break
                yield as_gray_u8(fr, name=f"{p.name} frame")
        finally:
            cap.release()

    return frames()


def video_fps(path) -> float | None:
    """Frame rate stored in a video file (frames/s), None if unknown."""
    cap = cv2.VideoCapture(str(path))
    try:
        f = float(cap.get(cv2.CAP_PROP_FPS)) if cap.isOpened() else 0.0
    finally:
        cap.release()
    return f if f > 0 and math.isfinite(f) else None


# ----------------------------------------------------------------------------- filter
def make_kalman(fps: float = 30.0, settings: TrackerSettings = DEFAULT_TRACKER, *,
                direction=None) -> KalmanTip:
    """The tracker's Kalman filter, in mm and mm/s (module docstring: the defaults).

    Parameters
    ----------
    fps : float
        Frame rate (frames/s): ``dt = 1 / fps``.
    settings : TrackerSettings
        ``accel_std_mm_s2`` (Q), ``measurement_noise_mm`` (R), the velocity
        std at the first detection and the gate (``gate_chi2``,
        ``gate_min_mm``; its ``gate_max`` is ``gate_min_mm + max_speed_mm_s dt``,
        the tracker widens it after missed frames).
    direction : (2,) array_like or None
        The shaft direction: a constant-velocity model along it (Q and R
        along and across, :meth:`~needleloc.kalman.KalmanTip.set_direction`);
        None: isotropic until the tracker knows the insertion angle.

    Returns
    -------
    KalmanTip
        Positions in mm (``x = [x_mm, y_mm, vx, vy]``); re-acquisition is done
        by the tracker (``reinit_after=None``).
    """
    if not isinstance(settings, TrackerSettings):
        raise TypeError(f"settings must be a TrackerSettings, got {type(settings).__name__}")
    fps = float(fps)
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError("fps must be a positive number")
    s = settings
    kf = KalmanTip.constant_velocity(
        1.0 / fps, s.accel_std_mm_s2, s.measurement_noise_mm, q_model=s.q_model,
        across_noise=s.accel_across_mm_s2, init_velocity_std=s.init_velocity_std_mm_s,
        init_velocity_across_std=max(s.accel_across_mm_s2 / fps, 1e-3),
        gate_chi2=s.gate_chi2, reinit_after=None, gate_min=s.gate_min_mm,
        gate_max=s.gate_min_mm + s.max_speed_mm_s / fps)
    if direction is not None:
        _orient(kf, direction, s)
    return kf


def _orient(kf: KalmanTip, direction, s: TrackerSettings) -> None:
    """The constant-velocity model along ``direction``: Q (set_direction) and R along / across."""
    kf.set_direction(direction)
    u = kf.direction
    n = np.array([-u[1], u[0]])
    kf.R = s.measurement_noise_mm ** 2 * np.outer(u, u) + s.measurement_across_mm ** 2 * np.outer(n, n)


def _angle_diff(a, b):
    return abs((a - b + 90.0) % 180.0 - 90.0)


def _unit_from_angle(a_deg):
    r = math.radians(a_deg)
    return np.array([math.cos(r), math.sin(r)])


def _default_locate(image, **kw):
    from needleloc.locate import locate

    return locate(image, **kw)


def _accepts_hints(locate_fn) -> bool:
    """Whether the localizer takes hints (``angle_deg=``, ``prior_axis=``): the default does."""
    return locate_fn is None or bool(getattr(locate_fn, "accepts_hints", False))


def _border_distance(p, shape) -> float:
    """Distance (px) of point ``p`` from the nearest image border."""
    h, w = shape[:2]
    x, y = float(p[0]), float(p[1])
    return max(0.0, min(x, y, w - 1.0 - x, h - 1.0 - y))


# ----------------------------------------------------------------------------- tracking
def iter_track(frames, *, fps: float = 30.0, pixel_mm: float | None = None, locate_fn=None,
               kalman: KalmanTip | None = None, measure: str = "locate",
               entry: str | None = None, angle_deg: float | None = None,
               settings: TrackerSettings = DEFAULT_TRACKER, times_s=None, rng=0):
    """Track the needle tip frame by frame; yields one :class:`TrackRecord` per frame.

    Parameters
    ----------
    frames : iterable of 2-D arrays or image paths, or a video path
        A ``str``/``Path`` is read with :func:`read_video`; otherwise each item
        is an image (converted by :func:`needleloc.io.as_gray_u8`) or an image
        file (:func:`needleloc.io.read_image`). An unreadable item gives a
        record with ``error`` and the stream goes on.
    fps : float
        Frame rate (frames/s): ``t_s = frame / fps`` and the filter's dt.
    pixel_mm : float or None
        mm per px: passed to the localizer, gives ``tip_mm``.
    locate_fn : callable or None
        ``locate_fn(image, pixel_mm=..., entry=..., rng=...)`` returning an
        object with ``found``, ``tip``, ``axis``, ``score``, ``angle_deg``
        (default :func:`needleloc.locate.locate`). It gets the hints
        (``angle_deg``, ``prior_axis``) only if it has ``accepts_hints =
        True`` (the default localizer and :class:`needleloc.sequence.DifferenceLocator` do).
    kalman : KalmanTip or None
        A configured filter working in mm (used as is, not copied); None:
        :func:`make_kalman` with ``fps`` and ``settings``.
    measure : {"locate", "difference"}
        Without ``locate_fn``: the single-frame localizer (default), or
        :class:`needleloc.sequence.DifferenceLocator` -- the needle in the
        difference to the first frame, for a still probe over still tissue
        with no needle in the first frame (section 4.2.2's assumption; when it
        fails the locator says so and falls back to the single-frame
        localizer, see its docstring).
    entry : {None, "left", "right"}
        Passed to the localizer.
    angle_deg : float or None
        Known insertion angle (deg); detections more than ``angle_tol_deg``
        off it are rejected.
    settings : TrackerSettings
        The filter's Q and R, the gate, the checks, the prior (module docstring).
    times_s : sequence of float or None
        The frames' own times (s, e.g. from a DICOM header): ``t_s`` and the
        filter's dt per frame; None: ``frame / fps``.
    rng : seed
        Passed to the localizer (default 0: deterministic).

    Returns
    -------
    generator of TrackRecord
        The arguments are checked (``ValueError`` / ``TypeError``) and a video
        opened (:class:`needleloc.io.ImageReadError`) at the call; the frames
        are processed as the generator is consumed.
    """
    fps = float(fps)
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError("fps must be a positive number")
    if pixel_mm is not None:
        pixel_mm = float(pixel_mm)
        if not (pixel_mm > 0 and math.isfinite(pixel_mm)):
            raise ValueError("pixel_mm must be a positive number")
    if not isinstance(settings, TrackerSettings):
        raise TypeError(f"settings must be a TrackerSettings, got {type(settings).__name__}")
    if kalman is None:
        kalman = make_kalman(fps, settings)
    elif not isinstance(kalman, KalmanTip):
        raise TypeError(f"kalman must be a KalmanTip, got {type(kalman).__name__}")
    if times_s is not None:
        times_s = np.asarray(times_s, dtype=float).ravel()
        if not np.all(np.isfinite(times_s)) or np.any(np.diff(times_s) <= 0):
            raise ValueError("times_s must be finite and strictly increasing (s)")
    if isinstance(frames, (str, Path)):
        frames = read_video(frames)
    if measure not in ("locate", "difference"):
        raise ValueError("measure must be 'locate' or 'difference'")
    if locate_fn is None and measure == "difference":
        from needleloc.sequence import DifferenceLocator

        locate_fn = DifferenceLocator()
    hints_ok = _accepts_hints(locate_fn)
    locate_fn = _default_locate if locate_fn is None else locate_fn
    fixed = None if angle_deg is None else float(angle_deg) % 180.0
    from needleloc.gabor import DEFAULT_PIXEL_MM

    tr = _Tracker(kalman, settings, fps, pixel_mm, DEFAULT_PIXEL_MM if pixel_mm is None else pixel_mm,
                  fixed, hints_ok, locate_fn, entry, rng, times_s)
    return tr.run(frames)


def _shaft_mm(res, px_mm) -> float:
    axis = getattr(res, "axis", None)
    if axis is None:
        return 0.0
    a = np.asarray(axis, dtype=float).reshape(2, 2)
    return float(np.hypot(*(a[1] - a[0]))) * px_mm


@dataclass
class _Candidate:
    """The localizer's answer for one frame, in mm."""

    tip: np.ndarray                 # mm
    axis: np.ndarray                # (2, 2) px
    angle: float | None
    score: float | None
    found: bool                     # confident (the localizer's own decision and min_score)
    entry_border_mm: float


class _Tracker:
    """The state of one tracked sequence (see the module docstring)."""

    def __init__(self, kf, s, fps, pixel_mm, px_mm, fixed, hints_ok, locate_fn, entry, rng, times_s):
        self.kf, self.s, self.fps = kf, s, fps
        self.pixel_mm, self.px = pixel_mm, px_mm
        self.fixed = fixed
        self.given_angle = fixed is not None
        self.hints_ok, self.locate_fn, self.entry, self.rng = hints_ok, locate_fn, entry, rng
        self.times_s = times_s
        self.early_angles: list[float] = []
        self.prior_axis = None                # px, for the next frame's localizer
        self.tentative: list[tuple[int, _Candidate]] = []
        self.rejected: list[tuple[int, _Candidate]] = []
        self.last_t = None
        self.history: list[tuple[float, np.ndarray, int]] = []   # accepted (t_s, tip mm, frame)
        self.coasting = False
        if fixed is not None and kf.direction is None:
            _orient(kf, _unit_from_angle(fixed), s)

    # ---- the shaft's line
    def _normal(self):
        u = _unit_from_angle(self.fixed)
        return np.array([-u[1], u[0]])

    def line_offset(self) -> float | None:
        """Median perpendicular offset (mm) of the recent accepted tips on the insertion angle."""
        if self.fixed is None or not self.history:
            return None
        n = self._normal()
        return float(np.median([float(n @ z) for _, z, _ in self.history[-30:]]))

    def off_line_mm(self, c: _Candidate) -> float | None:
        """Distance (mm) of the candidate's tip from the current line (None: no line yet)."""
        if self.fixed is not None:
            off = self.line_offset()
            if off is None:
                return None
            return abs(float(self._normal() @ c.tip) - off)
        if self.prior_axis is not None:
            a = np.asarray(self.prior_axis, float) * self.px
            d = a[1] - a[0]
            L = float(np.hypot(*d))
            if L <= 0:
                return None
            n = np.array([-d[1], d[0]]) / L
            return abs(float(n @ (c.tip - a[0])))
        return None

    def _fix_angle(self, c: _Candidate) -> None:
        """The sequence estimate of the insertion angle: the median of the accepted long axes."""
        s = self.s
        if self.given_angle or not s.fix_angle or c.angle is None or not c.found:
            return
        if _shaft_mm(c, 1.0) * self.px < s.min_axis_mm:
            return
        self.early_angles.append(c.angle)
        self.early_angles = self.early_angles[-30:]
        if len(self.early_angles) >= s.n_angle:
            ref = self.early_angles[0]
            un = [ref + ((a - ref + 90.0) % 180.0 - 90.0) for a in self.early_angles]
            new = float(np.median(un)) % 180.0
            if self.fixed is None or _angle_diff(new, self.fixed) > 0.2:
                self.fixed = new
                _orient(self.kf, _unit_from_angle(self.fixed), s)

    def _coast_velocity(self, i) -> None:
        """At the first missed frame: the filter's velocity along the shaft from the recent tips."""
        w = int(self.s.velocity_window)
        kf = self.kf
        if w < 2 or kf.direction is None:
            return
        h = [(t, z) for t, z, k in self.history[-w:] if i - k <= w + 2]
        if len(h) < max(3, w // 2):
            return
        u = kf.direction
        t = np.array([a for a, _ in h])
        sa = np.array([float(u @ z) for _, z in h])
        dt = t[:, None] - t[None, :]
        ds = sa[:, None] - sa[None, :]
        iu = np.triu_indices(len(t), 1)
        ok = dt[iu] != 0
        if not ok.any():
            return
        v = float(np.median(ds[iu][ok] / dt[iu][ok]))
        # a change of motion (a stop, a start, a reversal) at the last accepted tip: it lies
        # off the window's line by more than the measurement noise allows, and the window's
        # slope is the motion before it -- the last step's velocity is the motion now
        k = self.s.velocity_change_sigma
        if k > 0 and len(h) >= 3 and t[-1] > t[-2]:
            b = float(np.median(sa - v * t))
            if abs(sa[-1] - (v * t[-1] + b)) > k * self.s.measurement_noise_mm:
                v = float((sa[-1] - sa[-2]) / (t[-1] - t[-2]))
        # this frame's prediction was made with the old velocity: make it again with the new one
        prev = kf.x[:2] - kf.x[2:] * kf.dt
        kf.x[2:] = u * v
        kf.x[:2] = prev + kf.x[2:] * kf.dt
        kf.x_prior, kf.x_post = kf.x.copy(), kf.x.copy()

    def _accept(self, c: _Candidate, i: int, t_s: float) -> None:
        """Book-keeping for an accepted measurement."""
        self.history.append((t_s, c.tip.copy(), i))
        self.history = self.history[-32:]
        self._fix_angle(c)
        self.prior_axis = c.axis
        self.rejected = []

    # ---- one frame
    def _locate(self, img):
        kw = dict(pixel_mm=self.pixel_mm, entry=self.entry, rng=self.rng)
        used_prior = False
        if self.hints_ok:
            if self.s.prior and self.prior_axis is not None:
                kw["prior_axis"] = np.asarray(self.prior_axis, float)
                used_prior = True
            elif self.fixed is not None:
                kw["angle_deg"] = self.fixed
        try:
            return self.locate_fn(img, **kw), used_prior
        except ValueError as exc:
            if not used_prior or "overlap" not in str(exc):
                raise
            kw.pop("prior_axis")           # the prior contradicts the entry hint: search freely
            return self.locate_fn(img, **kw), False

    def _candidate(self, res, shape):
        tip = getattr(res, "tip", None)
        axis = getattr(res, "axis", None)
        if tip is None:
            return None
        tip = np.asarray(tip, dtype=float).reshape(-1)
        if tip.shape != (2,) or not np.all(np.isfinite(tip)):
            return None
        if axis is None:
            ax = np.vstack([tip, tip])
        else:
            ax = np.asarray(axis, dtype=float).reshape(2, 2)
            if not np.all(np.isfinite(ax)):
                return None
        score = None if getattr(res, "score", None) is None else float(res.score)
        ang = None if getattr(res, "angle_deg", None) is None else float(res.angle_deg) % 180.0
        found = bool(res.found) and (score is None or score >= self.s.min_score)
        return _Candidate(tip=tip * self.px, axis=ax, angle=ang, score=score, found=found,
                          entry_border_mm=_border_distance(ax[0], shape) * self.px)

    def _check(self, c: _Candidate, used_prior: bool) -> str:
        """'' if the candidate is a measurement to try on the filter, else why not."""
        s = self.s
        if not c.found:
            weak_ok = used_prior or self.line_offset() is not None
            if not weak_ok:
                return "not confident"
            if c.score is not None and c.score < s.prior_min_score:
                return f"score {c.score:.2f} < {s.prior_min_score}"
        if self.fixed is not None and c.angle is not None and _angle_diff(c.angle, self.fixed) > s.angle_tol_deg:
            return (f"axis at {c.angle:.1f} deg, more than {s.angle_tol_deg:g} deg off the "
                    f"insertion angle {self.fixed:.1f} deg")
        off = self.off_line_mm(c) if self.kf.initialized else None   # no line before the track
        if off is not None and off > s.axis_tol_mm:
            return f"tip {off:.2f} mm off the shaft's line (> {s.axis_tol_mm:g} mm)"
        return ""

    def _agree(self, a: _Candidate, b: _Candidate, frames_apart: int) -> bool:
        """Two tentative candidates of a needle being inserted (module docstring)."""
        s = self.s
        if a.angle is None or b.angle is None:
            return False
        # a short shaft gives a poor angle: the tolerance widens to atan(axis_tol / length)
        short = min(_shaft_mm(a, self.px), _shaft_mm(b, self.px))
        tol = max(s.angle_tol_deg, math.degrees(math.atan2(s.axis_tol_mm, max(short, 1e-6))))
        if _angle_diff(a.angle, b.angle) > tol:
            return False
        if a.entry_border_mm > s.entry_margin_mm or b.entry_border_mm > s.entry_margin_mm:
            return False
        d = (a.axis[1] - a.axis[0]) * self.px
        L = float(np.hypot(*d))
        if L <= 0:
            return False
        u = d / L
        n = np.array([-u[1], u[0]])
        if abs(float(n @ (b.tip - a.tip))) > s.axis_tol_mm:
            return False
        adv = float(u @ (b.tip - a.tip)) / max(frames_apart, 1)
        return s.min_advance_mm <= adv <= s.gate_min_mm + s.max_speed_mm_s * self.kf.dt

    def _confirms(self, res, shape, i) -> bool:
        """Whether ``res`` (before the first detection) starts the track."""
        c = self._candidate(res, shape)
        if c is None:
            return False
        if c.found:
            return True
        return any(self._agree(t, c, i - j) for j, t in self.tentative if 1 <= i - j <= 2)

    def _consistent_rejections(self) -> bool:
        rs = self.rejected
        if self.s.reacquire_after is None or len(rs) < self.s.reacquire_after:
            return False
        run = rs[-self.s.reacquire_after:]
        for (i0, a), (i1, b) in zip(run[:-1], run[1:]):
            if i1 - i0 > 2:
                return False
            if a.angle is not None and b.angle is not None and \
                    _angle_diff(a.angle, b.angle) > self.s.angle_tol_deg:
                return False
            if float(np.hypot(*(b.tip - a.tip))) > self.s.gate_min_mm + \
                    self.s.max_speed_mm_s * self.kf.dt * (i1 - i0):
                return False
        return True

    def _reacquire(self):
        """Restart the line and the filter on the run of consistent rejections."""
        run = self.rejected[-self.s.reacquire_after:]
        cands = [c for _, c in run]
        if not self.given_angle:
            angs = [c.angle for c in cands if c.angle is not None]
            if angs:
                ref = angs[0]
                un = [ref + ((a - ref + 90.0) % 180.0 - 90.0) for a in angs]
                self.fixed = float(np.median(un)) % 180.0
                _orient(self.kf, _unit_from_angle(self.fixed), self.s)
        # the filter on the last two (velocity from them, per frame of their spacing)
        (i0, a), (i1, b) = run[-2], run[-1]
        zs = [a.tip + (b.tip - a.tip) * (1.0 - 1.0 / max(i1 - i0, 1)), b.tip] if i1 - i0 > 1 \
            else [a.tip, b.tip]
        self.kf.reacquire(zs)
        self.history = [(float(k) / self.fps, c.tip.copy(), k) for k, c in run]
        self.prior_axis = b.axis
        self.rejected = []
        self.tentative = []

    def step(self, i, res, shape, used_prior, t_s):
        s, kf = self.s, self.kf
        if self.times_s is not None and self.last_t is not None:
            kf.predict(dt=t_s - self.last_t)
        else:
            kf.predict()
        self.last_t = t_s
        if kf.initialized:
            since = t_s - self.history[-1][0] if self.history else kf.dt
            kf.gate_max = s.gate_min_mm + s.max_speed_mm_s * max(since, kf.dt)
        predicted = kf.position if kf.initialized else None
        gate_mm = kf.gate_radius() if kf.initialized else None
        c = None if res is None else self._candidate(res, shape)
        decision, reason, innov, accepted = "", "", None, False
        if res is None:
            reason = "unreadable frame"
        elif c is None:
            reason = getattr(res, "reason", "") or "not found"
        if c is not None:
            why = self._check(c, used_prior)
            if predicted is not None:
                innov = float(np.hypot(*(c.tip - predicted)))
            if not kf.initialized:
                if why and why != "not confident" and not why.startswith("score"):
                    reason = why
                    c_ok = False
                else:
                    c_ok = c.found or (c.score is None or c.score >= s.prior_min_score)
                prev = [(j, t) for j, t in self.tentative if 1 <= i - j <= 2] if c_ok else []
                match = next(((j, t) for j, t in reversed(prev) if self._agree(t, c, i - j)), None)
                if c_ok and c.found and match is None:
                    kf.update(c.tip)
                    decision, accepted = "initialised", True
                elif c_ok:
                    # a tentative candidate of the frame before (or the one before that) that
                    # agrees with this one: the filter starts with the velocity of the pair,
                    # whether this one is confident or not (a track that starts on one
                    # detection has no velocity to coast on)
                    if match is not None:
                        j, match = match
                        v = (c.tip - match.tip) / (kf.dt * (i - j))
                        kf.update(c.tip)
                        kf.x[2:] = v
                        kf.P[2:, 2:] = 2.0 * kf.R / (kf.dt * (i - j)) ** 2
                        if kf.direction is not None:
                            u = kf.direction
                            kf.x[2:] = u * float(u @ v)
                        kf.x_post = kf.x.copy()
                        kf.P_post = kf.P.copy()
                        decision, accepted = "initialised", True
                    else:
                        self.tentative = [(j, t) for j, t in self.tentative if i - j < 2] + [(i, c)]
                        reason = "tentative: " + (getattr(res, "reason", "") or "weak detection")
                if accepted:
                    self.tentative = []
                    self._accept(c, i, t_s)
            elif why:
                if why != "not confident" and not why.startswith("score"):
                    decision, reason = "rejected", why
                    if c.found:                # only confident detections can re-acquire
                        self.rejected.append((i, c))
                else:
                    reason = getattr(res, "reason", "") or why
                kf.update(None)
            else:
                ok = kf.update(c.tip)
                if ok:
                    decision, accepted = "accepted", True
                    self._accept(c, i, t_s)
                else:
                    decision, reason = "rejected", "outside the Kalman gate: " + kf.gate_reason
                    if c.found:
                        self.rejected.append((i, c))
            if decision == "rejected" and self._consistent_rejections():
                self._reacquire()
                decision, reason, accepted = "re-acquired", "", True
        else:
            kf.update(None)
        if not accepted and kf.initialized and decision in ("", "rejected") and not self.coasting:
            self._coast_velocity(i)
        self.coasting = (not accepted) and kf.initialized
        if not accepted:
            # a tentative candidate of a free search is the next frame's prior; one found with a
            # prior that did not confirm it is not (the hint led nowhere: search freely)
            last = self.tentative[-1] if (not kf.initialized and self.tentative) else None
            self.prior_axis = last[1].axis if (last is not None and last[0] == i and not used_prior) \
                else None
        if not decision:
            decision = "coasting" if kf.initialized else "no estimate"
        ftip = kf.position / self.px if kf.initialized else None
        vel = kf.velocity / self.px if kf.initialized else None
        return dict(found=accepted, measured=None if c is None else c.tip / self.px,
                    tip=ftip, tip_mm=None if (ftip is None or self.pixel_mm is None) else ftip * self.pixel_mm,
                    gated=decision == "rejected", score=None if c is None else c.score,
                    angle_deg=None if c is None else c.angle, velocity=vel,
                    reason="" if accepted else reason,
                    predicted=None if predicted is None else predicted / self.px,
                    decision=decision, innovation_mm=innov, gate_mm=gate_mm, prior=used_prior,
                    axis=None if c is None else c.axis)

    def run(self, frames):
        for i, item in enumerate(frames):
            t_s = float(self.times_s[i]) if (self.times_s is not None and i < len(self.times_s)) \
                else i / self.fps
            name = str(item) if isinstance(item, (str, Path)) else None
            err, res, shape, used_prior = None, None, None, False
            try:
                img = read_image(item) if isinstance(item, (str, Path)) else as_gray_u8(item)
                shape = img.shape
                res, used_prior = self._locate(img)
                if used_prior and not self.kf.initialized and not self._confirms(res, shape, i):
                    # before the first detection a tentative prior that leads nowhere costs a
                    # second, free search of the same frame
                    self.prior_axis = None
                    res, used_prior = self._locate(img)
            except (ImageReadError, ValueError, TypeError) as exc:
                err = str(exc) if isinstance(exc, ImageReadError) else f"{type(exc).__name__}: {exc}"
            except Exception as exc:  # noqa: BLE001 - one bad frame must not stop the stream
                err = f"{type(exc).__name__}: {exc}"
            rec = self.step(i, res, shape, used_prior, t_s)
            yield TrackRecord(frame=i, t_s=t_s, error=err, image=name, **rec)


def track(frames, *, fps: float = 30.0, pixel_mm: float | None = None, locate_fn=None,
          kalman: KalmanTip | None = None, measure: str = "locate", entry: str | None = None,
          angle_deg: float | None = None, settings: TrackerSettings = DEFAULT_TRACKER,
          times_s=None, rng=0) -> list[TrackRecord]:
    """Track the needle tip in a frame sequence: list of :class:`TrackRecord` (see :func:`iter_track`)."""
    return list(iter_track(frames, fps=fps, pixel_mm=pixel_mm, locate_fn=locate_fn, kalman=kalman,
                           measure=measure, entry=entry, angle_deg=angle_deg, settings=settings,
                           times_s=times_s, rng=rng))


# ----------------------------------------------------------------------------- evaluation
def load_sequence(directory):
    """Frames and ground truth of a sequence folder with ``truth.json`` (``data/sequence``).

    ``directory`` may also be the ``truth.json`` file itself.

    Returns
    -------
    dict
        ``paths`` (list of Path), ``fps``, ``pixel_mm``, ``tips`` ((n, 2) px,
        NaN where ``needle`` is false), ``needle`` and ``visible`` ((n,) bool),
        ``inserted_mm`` ((n,) the tip's distance past the entry point, NaN
        without a needle), ``angle_deg`` (or None), ``frames`` (the raw records).
    """
    d = Path(directory)
    f = d if d.is_file() else d / "truth.json"
    d = f.parent
    truth = json.loads(f.read_text())
    recs = sorted(truth["frames"], key=lambda r: r["frame"])
    tips = np.array([r["tip"] if r.get("needle") and r.get("tip") is not None else [np.nan, np.nan]
                     for r in recs], dtype=float)
    ins = np.array([float(r["inserted_mm"]) if r.get("needle") and r.get("inserted_mm") is not None
                    else np.nan for r in recs])
    return dict(paths=[d / r["image"] for r in recs], fps=float(truth.get("fps", 30.0)),
                pixel_mm=truth.get("pixel_mm"), tips=tips,
                needle=np.array([bool(r.get("needle")) for r in recs]),
                visible=np.array([bool(r.get("visible")) for r in recs]),
                inserted_mm=ins, angle_deg=truth.get("angle_deg"), frames=recs)


def track_errors(records, true_tips, pixel_mm: float | None = None) -> dict:
    """RMS tip errors of a track against the true tips.

    Parameters
    ----------
    records : list of TrackRecord
    true_tips : (n, 2) array_like
        True tip per frame (px); NaN rows: no needle (not counted).
    pixel_mm : float or None
        For the mm figures.

    Returns
    -------
    dict
        ``filtered_rms_px``: over every frame with a needle AND a filtered tip
        (invisible frames included); ``n_filtered``; ``n_needle`` (frames with
        a needle); ``n_without_estimate`` (needle frames before the first
        detection); ``raw_rms_px`` over the frames where a measurement was
        accepted (``found``); ``n_raw``; ``filtered_rms_px_on_raw_frames`` (same
        frames as raw, for a like-for-like comparison); ``filtered_max_px``;
        and ``*_mm`` versions.
    """
    t = np.asarray(true_tips, dtype=float)
    if len(t) != len(records):
        raise ValueError("one true tip per record is needed")
    has = np.all(np.isfinite(t), axis=1)
    ef, er, efr = [], [], []
    for r, tt, h in zip(records, t, has):
        if not h:
            continue
        if r.tip is not None:
            ef.append(float(np.hypot(*(np.asarray(r.tip) - tt))))
        if r.measured is not None and r.found:
            er.append(float(np.hypot(*(np.asarray(r.measured) - tt))))
            if r.tip is not None:
                efr.append(float(np.hypot(*(np.asarray(r.tip) - tt))))

    def rms(v):
        return float(np.sqrt(np.mean(np.square(v)))) if v else None

    out = dict(filtered_rms_px=rms(ef), n_filtered=len(ef), n_needle=int(has.sum()),
               n_without_estimate=int(has.sum()) - len(ef), raw_rms_px=rms(er), n_raw=len(er),
               filtered_rms_px_on_raw_frames=rms(efr),
               filtered_max_px=max(ef) if ef else None, raw_max_px=max(er) if er else None)
    for k in list(out):
        if k.endswith("_px"):
            out[k[:-3] + "_mm"] = None if (out[k] is None or pixel_mm is None) else out[k] * pixel_mm
    return out


# ----------------------------------------------------------------------------- pictures
#: BGR colours of :func:`draw_track_frame`.
TRACK_COLORS = {"truth": (255, 0, 255), "measured": (40, 40, 255), "rejected": (0, 165, 255),
                "filtered": (0, 230, 0), "predicted": (255, 200, 0), "text": (255, 255, 255)}


def draw_track_frame(image, record: TrackRecord, *, truth_tip=None, pixel_mm: float | None = None,
                     trail=None) -> np.ndarray:
    """One tracked frame drawn at its full resolution (BGR uint8).

    Parameters
    ----------
    image : 2-D array
        The frame (converted by :func:`needleloc.io.as_gray_u8`).
    record : TrackRecord
    truth_tip : (2,) array_like or None
        The true tip (px): a magenta ``+``, and the error (mm) in the caption.
    pixel_mm : float or None
        For the error in mm (without it: px).
    trail : sequence of (2,) or None
        Earlier filtered tips (px), drawn as a thin green line.

    Returns
    -------
    ndarray (H, W, 3) uint8
        The measured tip a red ``x`` (orange when the gate or a check rejected
        it), the prediction a blue dot, the filtered tip a green circle, the
        measured axis a thin red line; a caption with the frame, the decision
        and its reason, and the error.
    """
    g = as_gray_u8(image, name="image")
    out = cv2.cvtColor(g, cv2.COLOR_GRAY2BGR)
    h, w = g.shape
    k = max(4, int(round(min(h, w) / 80)))
    sh = 4
    sc = 1 << sh

    def pt(p):
        return (int(round(float(p[0]) * sc)), int(round(float(p[1]) * sc)))

    C = TRACK_COLORS
    if trail is not None and len(trail) > 1:
        pts = np.array([pt(p) for p in trail if p is not None], np.int32)
        if len(pts) > 1:
            cv2.polylines(out, [pts], False, C["filtered"], 1, cv2.LINE_AA, sh)
    if record.axis is not None and record.measured is not None:
        col = C["rejected"] if record.gated else C["measured"]
        cv2.line(out, pt(record.axis[0]), pt(record.axis[1]), col, 1, cv2.LINE_AA, sh)
    tt = None
    if truth_tip is not None and np.all(np.isfinite(np.asarray(truth_tip, float))):
        tt = np.asarray(truth_tip, float)
        x, y = tt
        cv2.line(out, pt((x - k - 2, y)), pt((x + k + 2, y)), C["truth"], 2, cv2.LINE_AA, sh)
        cv2.line(out, pt((x, y - k - 2)), pt((x, y + k + 2)), C["truth"], 2, cv2.LINE_AA, sh)
    if record.predicted is not None:
        cv2.circle(out, pt(record.predicted), 3 * sc, C["predicted"], -1, cv2.LINE_AA, sh)
    if record.measured is not None:
        col = C["rejected"] if record.gated else C["measured"]
        x, y = record.measured
        cv2.line(out, pt((x - k, y - k)), pt((x + k, y + k)), col, 2, cv2.LINE_AA, sh)
        cv2.line(out, pt((x - k, y + k)), pt((x + k, y - k)), col, 2, cv2.LINE_AA, sh)
    if record.tip is not None:
        cv2.circle(out, pt(record.tip), (k + 2) * sc, C["filtered"], 2, cv2.LINE_AA, sh)
    cap = f"frame {record.frame}  t {record.t_s:.3f} s  {record.decision}"
    if record.reason and record.decision != "accepted":
        cap += f": {record.reason}"
    if tt is not None and record.tip is not None:
        e = float(np.hypot(*(np.asarray(record.tip) - tt)))
        cap += f"  error {e * pixel_mm:.2f} mm" if pixel_mm else f"  error {e:.1f} px"
    _caption_band(out, [cap], legend=True)
    return out


def _text_scale(h: int, w: int) -> float:
    """Font scale of the captions: about 12 px high letters on a 480-line frame."""
    return max(0.4, min(h, w) / 900.0)


def _caption_band(out: np.ndarray, lines, *, legend: bool = True) -> None:
    """Draw ``lines`` (white) and the marker legend (each marker in its colour) in a dark
    band along the bottom of ``out`` (in place): readable at a glance, away from the
    top of the frame where the needle enters."""
    h, w = out.shape[:2]
    C = TRACK_COLORS
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, _text_scale(h, w)
    (_, th), base = cv2.getTextSize("Ag", font, scale, 1)
    row = th + base + 6
    n = len(lines) + (1 if legend else 0)
    y0 = h - n * row - 4
    band = out[y0:h]
    band[:] = (band * 0.25).astype(out.dtype)
    y = y0 + row - base - 2
    for text in lines:
        while cv2.getTextSize(text, font, scale, 1)[0][0] > w - 8 and len(text) > 4:
            text = text[:-4] + "..."
        cv2.putText(out, text, (4, y), font, scale, C["text"], 1, cv2.LINE_AA)
        y += row
    if legend:
        x, k = 6, max(3, th // 2)
        cy = y - th // 2
        items = (("truth", "truth"), ("measured", "measured"), ("rejected", "rejected"),
                 ("predicted", "predicted"), ("filtered", "filtered (Kalman)"))
        for key, label in items:
            c = C[key]
            if key == "truth":
                cv2.line(out, (x, cy), (x + 2 * k, cy), c, 2, cv2.LINE_AA)
                cv2.line(out, (x + k, cy - k), (x + k, cy + k), c, 2, cv2.LINE_AA)
            elif key in ("measured", "rejected"):
                cv2.line(out, (x, cy - k), (x + 2 * k, cy + k), c, 2, cv2.LINE_AA)
                cv2.line(out, (x, cy + k), (x + 2 * k, cy - k), c, 2, cv2.LINE_AA)
            elif key == "predicted":
                cv2.circle(out, (x + k, cy), max(2, k // 2 + 1), c, -1, cv2.LINE_AA)
            else:
                cv2.circle(out, (x + k, cy), k, c, 2, cv2.LINE_AA)
            x += 2 * k + 5
            cv2.putText(out, label, (x, y), font, scale, C["text"], 1, cv2.LINE_AA)
            x += cv2.getTextSize(label, font, scale, 1)[0][0] + 14


def draw_title_frame(image, lines) -> np.ndarray:
    """A title picture for a tracking GIF: ``image`` (a frame where the needle shows)
    dimmed, ``lines`` of text centred on it (the first larger), and the marker legend."""
    g = as_gray_u8(image, name="image")
    out = (cv2.cvtColor(g, cv2.COLOR_GRAY2BGR) * 0.55).astype(np.uint8)
    h, w = g.shape
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, _text_scale(h, w)
    sizes = [scale * 1.5] + [scale * 1.1] * (len(lines) - 1)
    heights = [cv2.getTextSize("Ag", font, s, 1)[0][1] + 14 for s in sizes]
    y = max(20, (h - sum(heights)) // 2)
    for text, s, hh in zip(lines, sizes, heights):
        thick = 2 if s > scale * 1.2 else 1
        while cv2.getTextSize(text, font, s, thick)[0][0] > w - 12 and len(text) > 4:
            text = text[:-4] + "..."
        tw = cv2.getTextSize(text, font, s, thick)[0][0]
        y += hh
        cv2.putText(out, text, ((w - tw) // 2, y), font, s, TRACK_COLORS["text"], thick, cv2.LINE_AA)
    _caption_band(out, [], legend=True)
    return out


def write_track_gif(path, images, records, *, truth_tips=None, pixel_mm: float | None = None,
                    fps: float | None = None, title=None, title_s: float = 2.5) -> Path:
    """Animated GIF of a tracked sequence at the frames' full resolution (:func:`draw_track_frame`).

    Parameters
    ----------
    path : str or Path
    images : sequence of 2-D arrays or image paths
        One per record.
    records : sequence of TrackRecord
    truth_tips : (n, 2) array_like or None
        True tips (px; NaN rows: no needle).
    pixel_mm : float or None
    fps : float or None
        Playback rate (default: from the records' times, else 10).
    title : sequence of str or None
        Lines of a title picture shown first for ``title_s`` seconds
        (:func:`draw_title_frame`, drawn on the last frame with a filtered
        tip, so that the GIF does not open on plain speckle); None: no title.

    Returns
    -------
    Path
        Written with Pillow (shipped with matplotlib), a fixed palette (greys
        and the marker colours, no dithering), looping forever.
    """
    from PIL import Image

    records = list(records)
    images = list(images)
    if not records:
        raise ValueError("no records to draw")
    if len(images) != len(records):
        raise ValueError(f"{len(images)} images for {len(records)} records")
    if fps is None:
        dts = np.diff([r.t_s for r in records])
        fps = 1.0 / float(np.median(dts)) if len(dts) and np.median(dts) > 0 else 10.0
    marks = [tuple(int(v) for v in c[::-1]) for c in TRACK_COLORS.values()]
    greys = [round(255 * i / 59) for i in range(60)]
    pal = Image.new("P", (1, 1))
    pal.putpalette([c for g in greys for c in (g, g, g)] + [c for m in marks for c in m]
                   + [0] * (3 * (256 - 60 - len(marks))))
    tt = None if truth_tips is None else np.asarray(truth_tips, float)
    frames, trail = [], []
    for i, (img, r) in enumerate(zip(images, records)):
        im = read_image(img) if isinstance(img, (str, Path)) else img
        if r.tip is not None:
            trail.append(r.tip)
        bgr = draw_track_frame(im, r, truth_tip=None if tt is None else tt[i], pixel_mm=pixel_mm,
                               trail=trail)
        frames.append(Image.fromarray(bgr[:, :, ::-1].copy()).quantize(palette=pal,
                                                                      dither=Image.Dither.NONE))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    durations = [round(1000.0 / fps)] * len(frames)
    if title:
        # the needle at its longest: the last frame with a filtered tip
        k = next((i for i in range(len(records) - 1, -1, -1) if records[i].tip is not None), 0)
        im = read_image(images[k]) if isinstance(images[k], (str, Path)) else images[k]
        bgr = draw_title_frame(im, list(title))
        frames.insert(0, Image.fromarray(bgr[:, :, ::-1].copy()).quantize(palette=pal,
                                                                         dither=Image.Dither.NONE))
        durations.insert(0, round(1000.0 * title_s))
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=durations,
                   loop=0, optimize=False, disposal=1)
    return path


# ----------------------------------------------------------------------------- CLI
def _angle(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {s!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {s!r}")
    return v % 180.0


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``track`` sub-command to an argparse ``add_subparsers()`` object.

    Wire it into ``needleloc.cli.build_parser`` with
    ``from needleloc.track import add_parser as add_track; add_track(sub)``.
    """
    tp = subparsers.add_parser(
        "track",
        help="track the needle tip in a frame sequence, video or DICOM cine (Kalman filter)",
        description="Localize the needle in each frame (with the previous frame's axis as a hint) "
        "and smooth the tip with a constant-velocity Kalman filter along the shaft (thesis eq. 34) "
        "that rejects measurements contradicting its motion model; one line (or JSON object) per "
        "frame with the measured and the filtered tip and the gate's decision. Exit code 1 if some "
        "frames could not be read, 0 otherwise.",
    )
    tp.add_argument("inputs", nargs="+", metavar="FRAME",
                    help="image files in time order, a folder of them (natural order of the names), "
                    "one video file (" +
                    ", ".join(VIDEO_SUFFIXES[:4]) + ", ...), or DICOM files (single or multi-frame "
                    "ultrasound: frame times and pixel spacing from the header)")
    tp.add_argument("--fps", type=_positive_float, default=None, metavar="FPS",
                    help="frame rate (default: the video's or the DICOM's, else the --truth "
                    "file's, else 30)")
    tp.add_argument("--pixel-mm", type=_positive_float, default=None, metavar="MM",
                    help="pixel spacing in mm per px (gives tip_mm; default: the DICOM's)")
    tp.add_argument("--entry", choices=["left", "right"], default=None,
                    help="side the needle enters from (default: automatic angle search)")
    tp.add_argument("--angle-deg", type=_angle, default=None, metavar="DEG",
                    help="known insertion angle (deg, atan2(dy, dx) mod 180)")
    tp.add_argument("--difference", action="store_true",
                    help="measure the needle in the difference to the first frame (still probe, no "
                    "needle in the first frame; falls back to the single-frame localizer, with a "
                    "warning, when that fails) instead of the single-frame localizer")
    tp.add_argument("--json", action="store_true", help="one JSON object per frame")
    tp.add_argument("--truth", default=None, metavar="TRUTH.json",
                    help="score the track against a sequence truth file (per-frame error, RMS, "
                    "first detection), as `needleloc evaluate TRUTH.json`")
    tp.add_argument("--save-overlay", default=None, metavar="DIR",
                    help="write DIR/<frame>_track.png: measured, predicted and filtered tips, the "
                    "gate's decision (and with --truth the error), at full resolution")
    tp.add_argument("--gif", default=None, metavar="FILE", help="the same pictures as an animated GIF")
    tp.set_defaults(func=cmd_track)
    return tp


def _fmt_pt(p, unit="px", nd=1):
    return "-" if p is None else f"({p[0]:.{nd}f}, {p[1]:.{nd}f}) {unit}"


def _human(rec: dict) -> str:
    s = f"frame {rec['frame']:4d}  t {rec['t_s']:7.3f} s  "
    if "error" in rec:
        s += f"ERROR {rec['error']}  "
    elif rec["measured"] is not None:
        s += f"measured {_fmt_pt(rec['measured'])}"
        s += f"  ({rec['decision']}: {rec['reason']})  " if rec["gated"] else f"  ({rec['decision']})  "
    else:
        s += f"no measurement ({rec['decision']})  "
    s += f"tip {_fmt_pt(rec['tip'])}"
    if rec["tip_mm"] is not None:
        s += f" = {_fmt_pt(rec['tip_mm'], 'mm', 2)}"
    if rec.get("error_mm") is not None:
        s += f"  error {rec['error_mm']:.2f} mm"
    return s


def _is_dicom(p) -> bool:
    from needleloc.io import is_dicom

    return is_dicom(p)


def _inputs(args):
    """(frames, names, fps, pixel_mm, times_s) of the command line's inputs; raises ImageReadError."""
    from needleloc.io import expand_inputs, read_dicom

    inputs = expand_inputs(args.inputs)          # a folder is its frames, in natural order
    fps, px, times = args.fps, args.pixel_mm, None
    if len(inputs) == 1 and Path(inputs[0]).suffix.lower() in VIDEO_SUFFIXES:
        frames = read_video(inputs[0])
        if fps is None:
            fps = video_fps(inputs[0])
        return frames, None, fps, px, None
    if any(_is_dicom(p) for p in inputs):
        frames, names, tlist = [], [], []
        t0 = 0.0
        for p in inputs:
            if not _is_dicom(p):
                raise ImageReadError(f"{p}: not a DICOM file (give DICOM files or image files, not both)")
            d = read_dicom(p, need_spacing=px is None)
            if px is None:
                px = d.pixel_mm
            frames += list(d.frames)
            names += [f"{p}[{k}]" if d.n_frames > 1 else str(p) for k in range(d.n_frames)]
            if d.frame_times_s is not None:
                tlist += list(t0 + d.frame_times_s)
                dt = float(np.median(np.diff(d.frame_times_s))) if d.n_frames > 1 else (
                    1.0 / d.fps if d.fps else 0.0)
                t0 = tlist[-1] + dt
            if fps is None and d.fps:
                fps = d.fps
        if args.fps is None and len(tlist) == len(frames) and len(frames) > 1 \
                and np.all(np.diff(tlist) > 0):
            times = np.asarray(tlist)
        return frames, names, fps, px, times
    return inputs, list(inputs), fps, px, None


def cmd_track(args) -> int:
    """Run ``needleloc track`` (see :func:`add_parser`); returns the exit code."""
    truth = None
    if args.truth is not None:
        try:
            truth = load_sequence(args.truth)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            print(f"needleloc track: cannot read the truth file {args.truth}: {exc}", file=sys.stderr)
            return 2
    try:
        frames, names, fps, px, times = _inputs(args)
    except ImageReadError as exc:
        print(f"needleloc track: {exc}", file=sys.stderr)
        return 1
    if px is None and truth is not None and truth.get("pixel_mm"):
        px = float(truth["pixel_mm"])
    if fps is None and truth is not None and truth.get("fps"):
        fps = float(truth["fps"])
    fps = 30.0 if fps is None else fps
    try:
        out_dir = output_folder(args.save_overlay)
    except OSError as exc:
        print(f"needleloc track: {exc}", file=sys.stderr)
        return 2
    failed = 0
    t0 = time.perf_counter()
    recs, keep_images = [], (out_dir is not None or args.gif is not None)
    images = []
    measure = "difference" if getattr(args, "difference", False) else "locate"
    locate_fn = None
    if measure == "difference":
        from needleloc.sequence import DifferenceLocator

        locate_fn = DifferenceLocator()
    warned = False
    if names is not None and not isinstance(frames, list):
        frames = list(frames)
    it = iter_track(frames, fps=fps, pixel_mm=px, entry=args.entry, angle_deg=args.angle_deg,
                    locate_fn=locate_fn, times_s=times)
    src = frames if isinstance(frames, list) else None
    for rec in it:
        if names is not None and rec.frame < len(names) and rec.image is None:
            rec = replace(rec, image=names[rec.frame])
        d = rec.to_dict()
        if truth is not None and rec.frame < len(truth["tips"]):
            tt = truth["tips"][rec.frame]
            ok = bool(np.all(np.isfinite(tt)))
            d["true_tip"] = [round(float(v), 3) for v in tt] if ok else None
            d["error_mm"] = (round(float(np.hypot(*(rec.tip - tt))) * (px or 0.06), 4)
                             if ok and rec.tip is not None else None)
        failed += rec.error is not None
        recs.append(rec)
        if keep_images:
            images.append(src[rec.frame] if src is not None else None)
        if locate_fn is not None and locate_fn.fallback_reason and not warned:
            print(f"needleloc track: difference mode: {locate_fn.fallback_reason}; the single-frame "
                  f"localizer is used from frame {locate_fn.fallback_frame} on", file=sys.stderr)
            warned = True
        print(json.dumps(d) if args.json else _human(d), flush=True)
    if not args.json:
        print(f"{len(recs)} frames, {failed} unreadable, {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    if truth is not None:
        from needleloc.evaluate import score_track

        rep = replace(score_track(recs, truth, pixel_mm=px, measure=measure), truth_path=str(args.truth))
        if locate_fn is not None and locate_fn.fallback_reason:
            rep = replace(rep, fallback=f"from frame {locate_fn.fallback_frame} on: "
                                        f"{locate_fn.fallback_reason}")
        print(json.dumps({"summary": rep.metrics()}) if args.json else rep.summary(), flush=True)
    if keep_images:
        tips = None if truth is None else truth["tips"][:len(recs)]
        if tips is not None and len(tips) < len(recs):
            tips = np.vstack([tips, np.full((len(recs) - len(tips), 2), np.nan)])
        if any(im is None for im in images):       # a video: read it again
            images = list(read_video(args.inputs[0]))[:len(recs)]
        if out_dir is not None:
            trail = []
            for i, (im, r) in enumerate(zip(images, recs)):
                if r.error is not None or im is None:
                    continue
                try:
                    img = read_image(im) if isinstance(im, (str, Path)) else im
                except ImageReadError:
                    continue
                if r.tip is not None:
                    trail.append(r.tip)
                pic = draw_track_frame(img, r, truth_tip=None if tips is None else tips[i],
                                       pixel_mm=px, trail=trail)
                cv2.imwrite(str(out_dir / f"{r.frame:04d}_track.png"), pic)
        if args.gif is not None:
            ok = [(im, r) for im, r in zip(images, recs) if r.error is None and im is not None]
            if ok:
                idx = [r.frame for _, r in ok]
                write_track_gif(args.gif, [im for im, _ in ok], [r for _, r in ok],
                                truth_tips=None if tips is None else tips[idx], pixel_mm=px)
    return 1 if failed else 0
