"""Accuracy of the localizer against a ground-truth file (thesis section IV results).

Ground-truth format (``truth.json``, as written by ``data/generate_samples.py``)::

    {"pixel_mm": 0.06,
     "images": [{"image": "x.png", "needle": true, "entry": [x, y], "tip": [x, y],
                 "tip_mm": [..], "angle_deg": 32.4, "medium": "gelatin"},
                {"image": "empty.png", "needle": false, "medium": "water"}, ...]}

Pixel coordinates follow conventions C1 of docs/errata.md (x = column, y = row, origin at the
centre of the top-left pixel). Image paths are relative to the folder of the
JSON file (absolute paths are kept). For needle images ``tip`` is required,
and ``angle_deg`` or ``entry`` (the angle is then ``atan2`` of entry -> tip,
mod 180). ``tip_mm`` is kept for reference but not used: the truth file may
give it in the probe's physical frame (``x0_mm``/``first_row_depth_mm``
offsets), so tip errors in mm are the pixel distance times ``pixel_mm``
(square pixels assumed).

Metrics (over the images that could be read):

* detection rate = needle images with ``found`` / needle images;
* angle error = :func:`angle_error_deg` (mod 180), RMS and median over the
  detected needle images, in degrees;
* tip error = Euclidean distance between the detected and the true tip, RMS
  and median over the detected needle images, in px and mm;
* no-needle frames correctly rejected = no-needle images with
  ``found=False`` / no-needle images.

The source's figures (vs an optical tracker of 1 mm / 1 deg accuracy, on real
images: RMS insertion angle and tip error, :data:`SOURCE_FIGURES`, read from
``needleloc/data/thesis_reference.json``); :meth:`EvaluationReport.summary`
prints them beside ours.

Sequences (tracking)
--------------------
A *sequence* truth file (``data/sequence/truth.json``, written by
``data/generate_sequence.py``: ``fps``, ``pixel_mm`` and a ``frames`` list
with ``frame``, ``image``, ``needle``, ``visible``, ``tip`` and
``inserted_mm``) is scored by tracking it (:func:`evaluate_sequence`, the
tracker of :mod:`needleloc.track`) or from a track already made
(:func:`score_track`); :func:`is_sequence_truth` tells the two kinds of file
apart. :class:`SequenceReport` has one row per frame (true, measured and
filtered tip, the filtered error in mm, the tracker's decision) and:

* ``first_detection``: the first frame with a needle and a filtered tip, and the shaft
  in the image then (``inserted_mm``, the tip's distance past the entry
  point); the target: at most 5 mm of shaft, or the needle's first frame
  when it already shows more;
* ``rms_mm`` / ``max_mm``: the filtered tip's RMS and largest error over
  *every* frame with a needle from the first detection on, the out-of-plane
  frames included (targets 0.5 and 1.5 mm); ``raw_rms_mm`` over the accepted
  measurements;
* ``n_false``: frames without a needle that have a filtered tip.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from needleloc.io import ImageReadError, read_image
from needleloc.reference import source_figures

__all__ = [
    "TruthFileError",
    "TruthImage",
    "TruthSet",
    "load_truth",
    "angle_error_deg",
    "EvalRow",
    "EvaluationReport",
    "evaluate",
    "SOURCE_FIGURES",
    "is_sequence_truth",
    "SequenceRow",
    "SequenceReport",
    "score_track",
    "evaluate_sequence",
    "SEQUENCE_TARGETS",
]

#: Targets of the tracker on a sequence (issue 13): filtered RMS and largest error from the first
#: detection on (mm), shaft in the image at the first detection (mm).
SEQUENCE_TARGETS = {"rms_mm": 0.5, "max_mm": 1.5, "first_detection_shaft_mm": 5.0}

#: The thesis' accuracy figures (real images vs an optical tracker), from
#: ``needleloc/data/thesis_reference.json``.
SOURCE_FIGURES = {k: source_figures()[k] for k in ("angle_rms_deg", "angle_n_images", "tip_rms_mm", "tip_n_images")}


class TruthFileError(ValueError):
    """A ground-truth file is missing or malformed; the message names the file and the entry."""


@dataclass(frozen=True)
class TruthImage:
    """Ground truth of one image.

    Attributes
    ----------
    image : str
        Image path as written in the truth file.
    path : pathlib.Path
        Resolved path (relative paths taken from the truth file's folder).
    needle : bool
        Whether a needle is visible.
    tip, entry : numpy.ndarray or None
        ``[x, y]`` px (entry is where the shaft crosses the image border).
    angle_deg : float or None
        Needle angle in [0, 180) (conventions C3).
    tip_mm : numpy.ndarray or None
        As given in the file (not used for the errors).
    medium : str or None
        Phantom medium, if given.
    pixel_mm : float or None
        This image's own pixel spacing (mm per px), when the file gives one
        per image (frames from several scanners); overrides the file's.
    """

    image: str
    path: Path
    needle: bool
    tip: np.ndarray | None = None
    entry: np.ndarray | None = None
    angle_deg: float | None = None
    tip_mm: np.ndarray | None = None
    medium: str | None = None
    pixel_mm: float | None = None

    @property
    def axis(self) -> np.ndarray | None:
        """``[[x_entry, y_entry], [x_tip, y_tip]]`` px, or None without an entry point."""
        if self.entry is None or self.tip is None:
            return None
        return np.array([self.entry, self.tip], dtype=float)


@dataclass(frozen=True)
class TruthSet:
    """A loaded ground-truth file: its path, ``pixel_mm`` (mm per px) and images."""

    path: Path
    pixel_mm: float | None
    images: tuple[TruthImage, ...]

    def __len__(self) -> int:
        return len(self.images)

    def __iter__(self) -> Iterator[TruthImage]:
        return iter(self.images)


def _point(v, where: str, key: str) -> np.ndarray:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        a = None
    if a is None or a.shape != (2,) or not np.isfinite(a).all():
        raise TruthFileError(f"{where}: '{key}' must be two finite numbers [x, y], got {v!r}")
    return a


def load_truth(path) -> TruthSet:
    """Read and check a ground-truth JSON file (format in the module docstring).

    Parameters
    ----------
    path : str or os.PathLike
        The JSON file.

    Returns
    -------
    TruthSet

    Raises
    ------
    TruthFileError
        Missing or unreadable file, invalid JSON, or a malformed entry; the
        message names the file and the entry (``images[3]``).
    """
    p = Path(path)
    if not p.is_file():
        raise TruthFileError(f"{p}: no such truth file" if not p.exists() else f"{p}: is not a file")
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise TruthFileError(f"{p}: cannot be read ({exc.strerror or exc})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise TruthFileError(f"{p}: not valid JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise TruthFileError(f"{p}: the top level must be an object with an 'images' list")
    if "images" not in doc or not isinstance(doc["images"], list):
        raise TruthFileError(f"{p}: needs an 'images' list")
    pixel_mm = doc.get("pixel_mm")
    if pixel_mm is not None:
        if isinstance(pixel_mm, bool) or not isinstance(pixel_mm, (int, float)) or not pixel_mm > 0:
            raise TruthFileError(f"{p}: 'pixel_mm' must be a positive number (mm per px), got {pixel_mm!r}")
        pixel_mm = float(pixel_mm)
    base = p.parent
    images = []
    for i, rec in enumerate(doc["images"]):
        where = f"{p}: images[{i}]"
        if not isinstance(rec, dict):
            raise TruthFileError(f"{where}: must be an object, got {type(rec).__name__}")
        name = rec.get("image")
        if not isinstance(name, str) or not name:
            raise TruthFileError(f"{where}: needs an 'image' file name")
        where = f"{p}: images[{i}] ({name})"
        needle = rec.get("needle")
        if not isinstance(needle, bool):
            raise TruthFileError(f"{where}: 'needle' must be true or false, got {needle!r}")
        medium = rec.get("medium")
        if medium is not None and not isinstance(medium, str):
            raise TruthFileError(f"{where}: 'medium' must be a string, got {medium!r}")
        tip = entry = tip_mm = None
        angle = None
        if needle:
            if "tip" not in rec:
                raise TruthFileError(f"{where}: a needle image needs 'tip' [x, y]")
            tip = _point(rec["tip"], where, "tip")
            if rec.get("entry") is not None:
                entry = _point(rec["entry"], where, "entry")
            if rec.get("tip_mm") is not None:
                tip_mm = _point(rec["tip_mm"], where, "tip_mm")
            a = rec.get("angle_deg")
            if a is not None:
                if isinstance(a, bool) or not isinstance(a, (int, float)) or not math.isfinite(a):
                    raise TruthFileError(f"{where}: 'angle_deg' must be a number, got {a!r}")
                angle = float(a) % 180.0
            elif entry is not None:
                d = tip - entry
                if not np.any(d):
                    raise TruthFileError(f"{where}: 'entry' equals 'tip', no angle can be derived")
                angle = math.degrees(math.atan2(d[1], d[0])) % 180.0
            else:
                raise TruthFileError(f"{where}: a needle image needs 'angle_deg' or 'entry'")
        ipx = rec.get("pixel_mm")
        if ipx is not None:
            if isinstance(ipx, bool) or not isinstance(ipx, (int, float)) or not ipx > 0:
                raise TruthFileError(f"{where}: 'pixel_mm' must be a positive number (mm per px), got {ipx!r}")
            ipx = float(ipx)
        img_path = Path(name)
        if not img_path.is_absolute():
            img_path = base / img_path
        images.append(
            TruthImage(
                image=name,
                path=img_path,
                needle=needle,
                tip=tip,
                entry=entry,
                angle_deg=angle,
                tip_mm=tip_mm,
                medium=medium,
                pixel_mm=ipx,
            )
        )
    return TruthSet(path=p, pixel_mm=pixel_mm, images=tuple(images))


def angle_error_deg(a, b):
    """Smallest difference between two line angles, modulo 180 degrees.

    Lines have no direction, so 179 deg and 1 deg are 2 deg apart.

    Parameters
    ----------
    a, b : float or array_like
        Angles in degrees (any range).

    Returns
    -------
    float or numpy.ndarray
        Difference in [0, 90] deg (a float for scalar input).
    """
    d = np.mod(np.abs(np.asarray(a, dtype=float) - np.asarray(b, dtype=float)), 180.0)
    out = np.minimum(d, 180.0 - d)
    return float(out) if out.ndim == 0 else out


@dataclass(frozen=True)
class EvalRow:
    """One evaluated image. Errors are None where they do not apply."""

    image: str
    medium: str | None
    needle: bool
    found: bool | None  # None when the image could not be read / located
    angle_true_deg: float | None
    angle_deg: float | None
    angle_error_deg: float | None
    tip_error_px: float | None
    tip_error_mm: float | None
    score: float | None
    time_ms: float | None
    reason: str = ""
    error: str | None = None


def _rms(v: list[float]) -> float | None:
    return float(np.sqrt(np.mean(np.square(v)))) if v else None


def _median(v: list[float]) -> float | None:
    return float(np.median(v)) if v else None


@dataclass(frozen=True)
class EvaluationReport:
    """Per-image rows and the summary metrics of one evaluation (module docstring)."""

    truth_path: Path
    pixel_mm: float | None
    rows: tuple[EvalRow, ...] = field(default_factory=tuple)

    # -- counts
    @property
    def n_images(self) -> int:
        return len(self.rows)

    @property
    def n_errors(self) -> int:
        """Images that could not be read or located (reported in their rows, left out of the metrics)."""
        return sum(r.error is not None for r in self.rows)

    def _ok(self, needle: bool) -> list[EvalRow]:
        return [r for r in self.rows if r.error is None and r.needle == needle]

    @property
    def n_needle(self) -> int:
        return len(self._ok(True))

    @property
    def n_detected(self) -> int:
        return sum(bool(r.found) for r in self._ok(True))

    @property
    def detection_rate(self) -> float | None:
        return self.n_detected / self.n_needle if self.n_needle else None

    @property
    def n_no_needle(self) -> int:
        return len(self._ok(False))

    @property
    def n_rejected(self) -> int:
        """No-needle images correctly answered with ``found=False``."""
        return sum(not r.found for r in self._ok(False))

    @property
    def rejection_rate(self) -> float | None:
        return self.n_rejected / self.n_no_needle if self.n_no_needle else None

    # -- errors over detected needle images
    def _vals(self, key: str) -> list[float]:
        return [getattr(r, key) for r in self._ok(True) if r.found and getattr(r, key) is not None]

    def n_within(self, angle_deg: float = 5.0) -> int:
        """Needle images found with the axis within ``angle_deg`` of the truth."""
        return sum(1 for v in self._vals("angle_error_deg") if v <= angle_deg)

    @property
    def angle_rms_deg(self) -> float | None:
        return _rms(self._vals("angle_error_deg"))

    @property
    def angle_median_deg(self) -> float | None:
        return _median(self._vals("angle_error_deg"))

    @property
    def tip_rms_px(self) -> float | None:
        return _rms(self._vals("tip_error_px"))

    @property
    def tip_median_px(self) -> float | None:
        return _median(self._vals("tip_error_px"))

    @property
    def tip_rms_mm(self) -> float | None:
        return _rms(self._vals("tip_error_mm"))

    @property
    def tip_median_mm(self) -> float | None:
        return _median(self._vals("tip_error_mm"))

    @property
    def mean_time_ms(self) -> float | None:
        t = [r.time_ms for r in self.rows if r.time_ms is not None]
        return float(np.mean(t)) if t else None

    def metrics(self) -> dict:
        """The summary metrics as a JSON-ready dict (None where undefined)."""
        return {
            "n_images": self.n_images,
            "n_errors": self.n_errors,
            "n_needle": self.n_needle,
            "n_detected": self.n_detected,
            "detection_rate": self.detection_rate,
            "n_within_5deg": self.n_within(5.0),
            "angle_rms_deg": self.angle_rms_deg,
            "angle_median_deg": self.angle_median_deg,
            "tip_rms_px": self.tip_rms_px,
            "tip_median_px": self.tip_median_px,
            "tip_rms_mm": self.tip_rms_mm,
            "tip_median_mm": self.tip_median_mm,
            "n_no_needle": self.n_no_needle,
            "n_rejected": self.n_rejected,
            "rejection_rate": self.rejection_rate,
            "mean_time_ms": self.mean_time_ms,
            "pixel_mm": self.pixel_mm,
        }

    def to_dict(self) -> dict:
        """``{"truth": path, "summary": metrics(), "source": SOURCE_FIGURES, "images": [rows]}``."""
        return {
            "truth": str(self.truth_path),
            "summary": self.metrics(),
            "source": dict(SOURCE_FIGURES),
            "images": [asdict(r) for r in self.rows],
        }

    def to_frame(self):
        """Per-image rows as a pandas DataFrame (one row per image, columns of :class:`EvalRow`)."""
        import pandas as pd

        cols = list(EvalRow.__dataclass_fields__)
        return pd.DataFrame([asdict(r) for r in self.rows], columns=cols)

    def summary(self) -> str:
        """Human-readable summary with the source's figures beside ours."""

        def f(v, fmt=".2f", unit=""):
            return "n/a" if v is None else f"{v:{fmt}}{unit}"

        lines = [f"Evaluation of {self.truth_path} ({self.n_images} images)"]
        if self.n_errors:
            lines.append(f"  unreadable / failed images: {self.n_errors} (see rows; left out below)")
        rate = self.detection_rate
        lines.append(
            f"  detection rate:          {self.n_detected}/{self.n_needle} needle images"
            + ("" if rate is None else f" ({100 * rate:.1f} %)")
        )
        n_ang = len(self._vals("angle_error_deg"))
        lines.append(
            f"  angle error (deg):       RMS {f(self.angle_rms_deg)}, median {f(self.angle_median_deg)}"
            f"  over {n_ang} detected; {self.n_within(5.0)}/{self.n_needle} within 5 deg"
        )
        n_tip = len(self._vals("tip_error_px"))
        lines.append(
            f"  tip error (px):          RMS {f(self.tip_rms_px)}, median {f(self.tip_median_px)}"
            f"  over {n_tip} detected"
        )
        if self.pixel_mm is not None or self._vals("tip_error_mm"):
            at = f"  at {self.pixel_mm:g} mm/px" if self.pixel_mm is not None else "  (each image's pixel_mm)"
            lines.append(
                f"  tip error (mm):          RMS {f(self.tip_rms_mm)}, median {f(self.tip_median_mm)}" + at
            )
        else:
            lines.append("  tip error (mm):          n/a (no pixel_mm in the truth file or on the command line)")
        rr = self.rejection_rate
        lines.append(
            f"  no-needle rejected:      {self.n_rejected}/{self.n_no_needle}"
            + ("" if rr is None else f" ({100 * rr:.1f} %)")
        )
        if self.mean_time_ms is not None:
            lines.append(f"  mean locate time:        {self.mean_time_ms:.1f} ms per image")
        s = SOURCE_FIGURES
        lines.append(
            f"  source (thesis, real images vs optical tracker): RMS angle {s['angle_rms_deg']} deg on "
            f"{s['angle_n_images']} images, RMS tip {s['tip_rms_mm']} mm on {s['tip_n_images']} images"
        )
        return "\n".join(lines)


def _default_locate():
    from needleloc.locate import locate

    return locate


def evaluate(
    truth_path,
    pixel_mm: float | None = None,
    locate_fn: Callable | None = None,
    progress: Callable[[int, int, str], None] | None = None,
) -> EvaluationReport:
    """Run the localizer on every image of a truth file and measure its accuracy.

    Parameters
    ----------
    truth_path : str, os.PathLike or TruthSet
        Ground-truth JSON file (module docstring) or an already loaded set.
    pixel_mm : float, optional
        mm per pixel; defaults to the file's ``pixel_mm`` (without either,
        mm errors are None).
    locate_fn : callable, optional
        ``locate_fn(image, pixel_mm=...) -> Localization``; default
        :func:`needleloc.locate.locate` (automatic angle search, ``rng=0``).
        Use ``functools.partial`` to pass other parameters.
    progress : callable, optional
        Called as ``progress(i, n, image_name)`` after each image (i from 1).

    Returns
    -------
    EvaluationReport

    Notes
    -----
    An image that cannot be read (missing, corrupt, too small) or on which
    ``locate_fn`` raises ``ValueError``/``TypeError`` gets a row with
    ``error`` set and is left out of the metrics; the evaluation goes on.
    ``time_ms`` is the wall time of the ``locate_fn`` call alone (reading
    excluded).
    """
    truth = truth_path if isinstance(truth_path, TruthSet) else load_truth(truth_path)
    if pixel_mm is None:
        pixel_mm = truth.pixel_mm
    elif not pixel_mm > 0:
        raise ValueError(f"pixel_mm must be > 0 (mm per px), got {pixel_mm!r}")
    fn = locate_fn if locate_fn is not None else _default_locate()
    rows = []
    n = len(truth)
    for i, t in enumerate(truth, start=1):
        base = dict(image=t.image, medium=t.medium, needle=t.needle, angle_true_deg=t.angle_deg)
        px = t.pixel_mm if t.pixel_mm is not None else pixel_mm
        try:
            img = read_image(t.path)
            t0 = time.perf_counter()
            res = fn(img, pixel_mm=px)
            dt = (time.perf_counter() - t0) * 1e3
        except (ImageReadError, ValueError, TypeError) as exc:
            rows.append(
                EvalRow(
                    **base,
                    found=None,
                    angle_deg=None,
                    angle_error_deg=None,
                    tip_error_px=None,
                    tip_error_mm=None,
                    score=None,
                    time_ms=None,
                    error=str(exc),
                )
            )
        else:
            found = bool(res.found)
            ang = None if res.angle_deg is None else float(res.angle_deg)
            ang_err = tip_px = tip_mm = None
            if t.needle and found:
                if ang is not None and t.angle_deg is not None:
                    ang_err = angle_error_deg(ang, t.angle_deg)
                if res.tip is not None and t.tip is not None:
                    tip_px = float(np.hypot(*(np.asarray(res.tip, dtype=float) - t.tip)))
                    if px is not None:
                        tip_mm = tip_px * float(px)
            rows.append(
                EvalRow(
                    **base,
                    found=found,
                    angle_deg=ang,
                    angle_error_deg=ang_err,
                    tip_error_px=tip_px,
                    tip_error_mm=tip_mm,
                    score=float(res.score),
                    time_ms=dt,
                    reason=str(getattr(res, "reason", "") or ""),
                )
            )
        if progress is not None:
            progress(i, n, t.image)
    return EvaluationReport(truth_path=truth.path, pixel_mm=pixel_mm, rows=tuple(rows))


# ----------------------------------------------------------------------------- sequences
def is_sequence_truth(path) -> bool:
    """Whether ``path`` is a sequence truth file (a ``frames`` list of records with ``frame``)."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return False
    fr = doc.get("frames") if isinstance(doc, dict) else None
    return isinstance(fr, list) and bool(fr) and isinstance(fr[0], dict) and "frame" in fr[0]


@dataclass(frozen=True)
class SequenceRow:
    """One frame of a scored track (px, mm).

    ``error_mm``: filtered tip to true tip (None without either);
    ``measured_error_mm``: the accepted measurement's.
    """

    frame: int
    t_s: float
    needle: bool
    visible: bool
    inserted_mm: float | None
    true_tip: list | None
    measured: list | None
    tip: list | None
    found: bool
    decision: str
    reason: str
    error_mm: float | None
    measured_error_mm: float | None


@dataclass(frozen=True, eq=False)
class SequenceReport:
    """A track scored against a sequence truth file (module docstring)."""

    truth_path: Path | None
    pixel_mm: float | None
    measure: str
    rows: tuple[SequenceRow, ...]
    #: Difference mode only: why it fell back to the single-frame localizer and from which
    #: frame on (:class:`needleloc.sequence.DifferenceLocator`), None while it held.
    fallback: str | None = None

    @property
    def first_detection(self) -> int | None:
        """First frame with a needle and a filtered tip (None: never; a tip before the needle
        enters is a false one, counted in ``n_false``)."""
        return next((r.frame for r in self.rows if r.tip is not None and r.needle), None)

    @property
    def first_needle(self) -> int | None:
        return next((r.frame for r in self.rows if r.needle), None)

    @property
    def first_detection_shaft_mm(self) -> float | None:
        k = self.first_detection
        r = next((r for r in self.rows if r.frame == k), None)
        return None if r is None else r.inserted_mm

    @property
    def first_needle_shaft_mm(self) -> float | None:
        k = self.first_needle
        r = next((r for r in self.rows if r.frame == k), None)
        return None if r is None else r.inserted_mm

    def _scored(self) -> list[SequenceRow]:
        k = self.first_detection
        if k is None:
            return []
        return [r for r in self.rows if r.frame >= k and r.needle]

    def _errs(self) -> list[float]:
        return [r.error_mm for r in self._scored() if r.error_mm is not None]

    @property
    def rms_mm(self) -> float | None:
        return _rms(self._errs())

    @property
    def max_mm(self) -> float | None:
        e = self._errs()
        return max(e) if e else None

    @property
    def raw_rms_mm(self) -> float | None:
        return _rms([r.measured_error_mm for r in self.rows if r.found and r.measured_error_mm is not None])

    @property
    def n_false(self) -> int:
        return sum(1 for r in self.rows if not r.needle and r.tip is not None)

    def meets_targets(self) -> dict:
        """Each target of :data:`SEQUENCE_TARGETS`: True / False (None when undefined)."""
        t = SEQUENCE_TARGETS
        sh, sh0 = self.first_detection_shaft_mm, self.first_needle_shaft_mm
        first = None
        if self.first_needle is not None:
            first = self.first_detection is not None and sh is not None and (
                sh <= t["first_detection_shaft_mm"] + 1e-9 or self.first_detection == self.first_needle
                or (sh0 is not None and sh <= sh0 + 1e-9))
        return {"rms_mm": None if self.rms_mm is None else self.rms_mm <= t["rms_mm"],
                "max_mm": None if self.max_mm is None else self.max_mm <= t["max_mm"],
                "first_detection": first}

    def metrics(self) -> dict:
        sc = self._scored()
        return {
            "n_frames": len(self.rows),
            "n_needle": sum(r.needle for r in self.rows),
            "n_invisible": sum(r.needle and not r.visible for r in self.rows),
            "first_needle": self.first_needle,
            "first_needle_shaft_mm": self.first_needle_shaft_mm,
            "first_detection": self.first_detection,
            "first_detection_shaft_mm": self.first_detection_shaft_mm,
            "n_scored": len(sc),
            "n_scored_without_tip": sum(r.error_mm is None for r in sc),
            "rms_mm": self.rms_mm,
            "max_mm": self.max_mm,
            "raw_rms_mm": self.raw_rms_mm,
            "n_accepted": sum(r.found for r in self.rows),
            "n_rejected": sum(r.decision == "rejected" for r in self.rows),
            "n_false": self.n_false,
            "measure": self.measure,
            "fallback": self.fallback,
            "pixel_mm": self.pixel_mm,
            "targets": dict(SEQUENCE_TARGETS),
            "meets_targets": self.meets_targets(),
        }

    def to_dict(self) -> dict:
        """``{"truth": path, "summary": metrics(), "frames": [rows]}``."""
        return {"truth": None if self.truth_path is None else str(self.truth_path),
                "summary": self.metrics(), "frames": [asdict(r) for r in self.rows]}

    def summary(self) -> str:
        """Human-readable summary, the targets beside."""
        m = self.metrics()

        def f(v, nd=2, unit=" mm"):
            return "n/a" if v is None else f"{v:.{nd}f}{unit}"

        ok = m["meets_targets"]

        def mark(v):
            return "" if v is None else ("  (target met)" if v else "  (target MISSED)")

        name = self.truth_path if self.truth_path is not None else "track"
        lines = [f"Tracking evaluation of {name} ({m['n_frames']} frames, {m['n_needle']} with a "
                 f"needle, {m['n_invisible']} of them out of plane; measure: {self.measure or 'locate'})"]
        if m["first_detection"] is None:
            lines.append("  first detection:        never")
        else:
            lines.append(f"  first detection:        frame {m['first_detection']}, "
                         f"{f(m['first_detection_shaft_mm'], 1)} of shaft in the image (the needle's "
                         f"first frame {m['first_needle']}: {f(m['first_needle_shaft_mm'], 1)}; "
                         f"target <= {SEQUENCE_TARGETS['first_detection_shaft_mm']:g} mm)"
                         + mark(ok["first_detection"]))
        lines.append(f"  filtered tip RMS:       {f(m['rms_mm'], 3)} over the {m['n_scored']} needle frames "
                     f"from the first detection on (target <= {SEQUENCE_TARGETS['rms_mm']:g} mm)"
                     + mark(ok["rms_mm"]))
        lines.append(f"  largest filtered error: {f(m['max_mm'], 3)} (target <= {SEQUENCE_TARGETS['max_mm']:g} mm)"
                     + mark(ok["max_mm"]))
        lines.append(f"  measurements:           {m['n_accepted']} accepted (raw RMS {f(m['raw_rms_mm'], 3)}), "
                     f"{m['n_rejected']} rejected; {m['n_false']} no-needle frames with a tip")
        if self.fallback:
            lines.append(f"  difference mode:        fell back to the single-frame localizer {self.fallback}")
        return "\n".join(lines)


def _truth_sequence(truth):
    from needleloc.track import load_sequence

    if isinstance(truth, dict):
        return truth, None
    p = Path(truth)
    try:
        return load_sequence(p), (p if p.is_file() else p / "truth.json")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise TruthFileError(f"{p}: not a sequence truth file ({type(exc).__name__}: {exc})") from None


def score_track(records, truth, *, pixel_mm: float | None = None, measure: str = "") -> SequenceReport:
    """Score a track (:class:`needleloc.track.TrackRecord` s) against a sequence truth.

    Parameters
    ----------
    records : sequence of TrackRecord
        One per frame, in order (fewer than the truth's frames: the rest unscored).
    truth : path or dict
        A sequence truth file or folder, or :func:`needleloc.track.load_sequence`'s dict.
    pixel_mm : float or None
        mm per px (default: the truth's, else 0.06).
    measure : str
        A label for the report.

    Returns
    -------
    SequenceReport
    """
    seq, path = _truth_sequence(truth)
    px = float(pixel_mm if pixel_mm is not None else (seq.get("pixel_mm") or 0.06))
    rows = []
    n = min(len(records), len(seq["tips"]))
    for k in range(n):
        r = records[k]
        tt = seq["tips"][k]
        has = bool(seq["needle"][k]) and bool(np.all(np.isfinite(tt)))
        err = (float(np.hypot(*(np.asarray(r.tip) - tt))) * px) if (has and r.tip is not None) else None
        merr = (float(np.hypot(*(np.asarray(r.measured) - tt))) * px
                if (has and r.measured is not None) else None)
        ins = seq.get("inserted_mm")
        ins = None if ins is None or not np.isfinite(ins[k]) else float(ins[k])
        rows.append(SequenceRow(
            frame=int(r.frame), t_s=float(r.t_s), needle=bool(seq["needle"][k]),
            visible=bool(seq["visible"][k]), inserted_mm=ins,
            true_tip=[float(v) for v in tt] if has else None,
            measured=None if r.measured is None else [float(v) for v in r.measured],
            tip=None if r.tip is None else [float(v) for v in r.tip], found=bool(r.found),
            decision=str(getattr(r, "decision", "")), reason=str(r.reason or ""),
            error_mm=err, measured_error_mm=merr))
    return SequenceReport(truth_path=path, pixel_mm=px, measure=measure, rows=tuple(rows))


def evaluate_sequence(truth, *, measure: str = "locate", locate_fn=None, settings=None,
                      pixel_mm: float | None = None, progress: Callable | None = None) -> SequenceReport:
    """Track a sequence truth file's frames (:func:`needleloc.track.iter_track`) and score them.

    Parameters
    ----------
    truth : path
        A sequence truth file (or its folder).
    measure : {"locate", "difference"}
    locate_fn : callable or None
        The localizer (default: the tracker's).
    settings : needleloc.track.TrackerSettings or None
    pixel_mm : float or None
        Default: the truth file's.
    progress : callable or None
        ``progress(i, n, name)`` after each frame.

    Returns
    -------
    SequenceReport
    """
    from needleloc.track import DEFAULT_TRACKER, iter_track

    seq, path = _truth_sequence(truth)
    px = pixel_mm if pixel_mm is not None else seq.get("pixel_mm")
    if locate_fn is None and measure == "difference":
        from needleloc.sequence import DifferenceLocator

        locate_fn = DifferenceLocator()          # kept, to report its fallback
    recs = []
    n = len(seq["paths"])
    for rec in iter_track(seq["paths"], fps=seq["fps"], pixel_mm=px, locate_fn=locate_fn,
                          measure=measure, settings=DEFAULT_TRACKER if settings is None else settings):
        recs.append(rec)
        if progress is not None:
            progress(len(recs), n, Path(seq["paths"][rec.frame]).name)
    rep = score_track(recs, seq, pixel_mm=px, measure=measure)
    fb = getattr(locate_fn, "fallback_reason", None)
    if fb:
        fb = f"from frame {getattr(locate_fn, 'fallback_frame', '?')} on: {fb}"
    return SequenceReport(truth_path=path, pixel_mm=rep.pixel_mm, measure=measure, rows=rep.rows,
                          fallback=fb or None)
