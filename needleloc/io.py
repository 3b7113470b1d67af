"""Image input for needleloc: explicit conversion to 8-bit greyscale and file reading.

Every needleloc function works on 2-D ``uint8`` greyscale images indexed
``img[y, x]`` (row, column; conventions C1). :func:`as_gray_u8` is the single
place where other inputs are converted, each conversion explicit and
documented, and where bad input is rejected with a ``ValueError`` or
``TypeError`` that names the problem. :func:`read_image` reads a file into
the same form and raises :class:`ImageReadError` (a ``ValueError``) naming the
file and the cause.

Conversions made by :func:`as_gray_u8` (``rescale="dtype"``, the default)
-------------------------------------------------------------------------
=================  ==========================================================
input              output grey level
=================  ==========================================================
uint8              unchanged (no copy when already 2-D and C-contiguous)
bool               False -> 0, True -> 255
uint16             linear over the dtype range: ``round(v * 255 / 65535)``
                   (= ``round(v / 257)``); 12-bit data stored in 16 bits
                   comes out dark: pass ``rescale="range"`` for it
int8, int16        linear over the dtype range ``[min, max]`` of the dtype
                   (int8: ``v + 128``; int16: ``round((v + 32768) / 257)``)
wider integers     (u)int32/64 are not image bit depths but what arithmetic
                   or a Python list gives, so their dtype range would map
                   every real image to a flat 128: their values must lie in
                   [0, 255] and are taken as grey levels as they are;
                   otherwise ``ValueError`` (scale them, or ``rescale="range"``)
float, in [0, 1]   ``round(v * 255)``
float, otherwise   min-max over the image: ``round(255 (v - min) / (max - min))``;
                   a constant float image keeps its value clipped to [0, 255]
=================  ==========================================================

With ``rescale="range"`` every numeric dtype is min-max scaled over the
image's own values (a constant image keeps its value clipped to [0, 255]).

Shapes: ``(H, W)`` as is; ``(H, W, 1)`` squeezed; ``(H, W, 3)`` converted
to grey with OpenCV's ITU-R BT.601 weights (0.299 R + 0.587 G + 0.114 B),
the channel order given by ``channel_order`` ("bgr", as returned by
``cv2.imread``, the default; or "rgb", as from matplotlib / PIL / imageio);
``(H, W, 4)`` drops the alpha channel first (BGRA / RGBA). The intensity
scaling above is applied to the colour channels jointly, before the grey
conversion.

DICOM ultrasound (:func:`read_dicom`)
-------------------------------------
Single- and multi-frame DICOM files (pydicom) give their frames as uint8
grey images: MONOCHROME2 as is, MONOCHROME1 inverted, RGB with the BT.601
weights above, YBR_FULL / YBR_FULL_422 / YBR_* through pydicom's conversion
to RGB (whose BT.601 grey is the file's luma Y); more than 8 bits stored are
scaled over the stored range. The frame times come from the header
(``FrameTimeVector``, ``FrameTime``, ``CineRate`` or
``RecommendedDisplayFrameRate``, in that order), the pixel spacing from the
Sequence of Ultrasound Regions (``PhysicalDeltaX`` / ``PhysicalDeltaY`` of
the largest 2-D region, in cm), else from ``PixelSpacing``; a region
without physical units (or without square pixels) is a clear
:class:`ImageReadError` when the spacing is needed. :func:`read_image`
reads a single-frame DICOM file too.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

__all__ = [
    "ImageReadError",
    "MIN_SIZE_PX",
    "MAX_PIXELS",
    "as_gray_u8",
    "read_image",
    "constant_image_reason",
    "DicomFrames",
    "read_dicom",
    "is_dicom",
    "DICOM_SUFFIXES",
    "IMAGE_SUFFIXES",
    "US_UNITS",
    "expand_inputs",
]

#: File suffixes taken as DICOM (besides files with the ``DICM`` preamble marker).
DICOM_SUFFIXES = (".dcm", ".dicom", ".dic")

#: File suffixes of the images a folder given on the command line contributes (with
#: :data:`DICOM_SUFFIXES`; :func:`expand_inputs`).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp")

#: PhysicalUnitsX/YDirection codes of the Sequence of Ultrasound Regions (DICOM PS3.3 C.8.5.5.1.15).
US_UNITS = {0: "none", 1: "percent", 2: "dB", 3: "cm", 4: "seconds", 5: "hertz", 6: "dB/seconds",
            7: "cm/sec", 8: "cm^2", 9: "cm^2/sec", 10: "cm^3", 11: "cm^3/sec", 12: "degrees"}

#: Smallest accepted image side (px): a smaller image cannot hold a needle
#: together with the 7 x 7 median and the Gabor kernel of the localizer.
MIN_SIZE_PX = 32
#: Largest accepted image (pixels, 40 megapixels): larger frames are refused
#: rather than silently taking seconds and gigabytes.
MAX_PIXELS = 40_000_000


class ImageReadError(ValueError):
    """An image file could not be read; the message names the file and the cause."""


def _fail_type(name: str, what: str) -> TypeError:
    return TypeError(f"{name}: {what}; expected a 2-D greyscale (or H x W x 3/4 colour) numeric array")


def _scale_to_u8(a: np.ndarray, rescale: str, name: str) -> np.ndarray:
    """Scale a numeric array (any shape) to uint8 following the module table."""
    if a.dtype == np.uint8 and rescale == "dtype":
        return a
    if a.dtype == np.bool_:
        return a.astype(np.uint8) * np.uint8(255)
    if rescale == "dtype" and np.issubdtype(a.dtype, np.integer):
        info = np.iinfo(a.dtype)
        if a.dtype.itemsize > 2:
            vmin, vmax = int(a.min()), int(a.max())
            if vmin < 0 or vmax > 255:
                raise ValueError(
                    f"{name}: {a.dtype} values span [{vmin}, {vmax}]; {a.dtype} images must hold grey "
                    "levels 0..255 (convert to uint8/uint16 yourself, or pass rescale='range')"
                )
            return a.astype(np.uint8)
        if a.dtype == np.uint16:
            # exact integer rounding of v / 257 (65535 / 255 = 257)
            return ((a.astype(np.uint32) + 128) // 257).astype(np.uint8)
        lo, hi = float(info.min), float(info.max)
        out = (a.astype(np.float64) - lo) * (255.0 / (hi - lo))
        return np.rint(out).clip(0, 255).astype(np.uint8)
    # floats (either mode) and integers with rescale="range"
    f = a.astype(np.float64, copy=False)  # finiteness was checked by the caller
    vmin, vmax = float(f.min()), float(f.max())
    if rescale == "dtype" and vmin >= 0.0 and vmax <= 1.0:
        return np.rint(f * 255.0).astype(np.uint8)
    if vmax == vmin:
        return np.full(a.shape, int(np.clip(np.rint(vmin), 0, 255)), dtype=np.uint8)
    out = (f - vmin) * (255.0 / (vmax - vmin))
    return np.rint(out).clip(0, 255).astype(np.uint8)


def as_gray_u8(
    image,
    *,
    name: str = "image",
    channel_order: str = "bgr",
    rescale: str = "dtype",
    min_size: int = MIN_SIZE_PX,
    max_pixels: int = MAX_PIXELS,
) -> np.ndarray:
    """Convert an image to a 2-D C-contiguous ``uint8`` greyscale array, explicitly.

    Parameters
    ----------
    image : array_like
        ``(H, W)``, ``(H, W, 1)``, ``(H, W, 3)`` or ``(H, W, 4)`` array of a
        bool, integer or float dtype, indexed ``img[y, x]``. Conversions are
        listed in the module docstring.
    name : str, optional
        What to call the image in error messages (e.g. the file name).
    channel_order : {"bgr", "rgb"}, optional
        Channel order of 3/4-channel input. "bgr" (default) is what
        ``cv2.imread`` returns; "rgb" is matplotlib / PIL order.
    rescale : {"dtype", "range"}, optional
        "dtype" (default): integers scaled linearly over their dtype range,
        floats in [0, 1] times 255, other floats min-max. "range": min-max
        over the image's own values for every dtype (use it for 12-bit data
        in uint16 containers).
    min_size : int, optional
        Smallest accepted height and width in px (default 32).
    max_pixels : int, optional
        Largest accepted ``H * W`` (default 40 megapixels).

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` uint8, C-contiguous. A 2-D C-contiguous uint8 input is
        returned as is (not copied): do not modify it in place if the caller
        still needs it.

    Raises
    ------
    TypeError
        ``None``, objects that do not convert to a numeric array, object,
        string or complex dtypes.
    ValueError
        Wrong number of dimensions or channels, empty arrays, images smaller
        than ``min_size`` or larger than ``max_pixels``, NaN or inf values.
    """
    if channel_order not in ("bgr", "rgb"):
        raise ValueError(f"channel_order must be 'bgr' or 'rgb', not {channel_order!r}")
    if rescale not in ("dtype", "range"):
        raise ValueError(f"rescale must be 'dtype' or 'range', not {rescale!r}")
    if image is None:
        raise _fail_type(name, "got None (was the image read correctly?)")
    if isinstance(image, (str, bytes, os.PathLike)):
        raise _fail_type(name, f"got a {type(image).__name__}, not pixels (use needleloc.io.read_image for files)")
    try:
        a = np.asarray(image)
    except (ValueError, TypeError) as exc:
        raise _fail_type(name, f"cannot be converted to an array ({exc})") from None
    if a.dtype == object:
        raise _fail_type(name, "has object dtype (ragged list or non-numeric elements?)")
    if a.dtype.kind in "USV":
        raise _fail_type(name, f"has non-numeric dtype {a.dtype}")
    if a.dtype.kind == "c":
        raise _fail_type(name, f"has complex dtype {a.dtype}; take np.abs() (envelope) first")
    if a.dtype.kind not in "biuf":
        raise _fail_type(name, f"has unsupported dtype {a.dtype}")

    if a.ndim < 2:
        raise ValueError(f"{name}: is {a.ndim}-D with shape {a.shape}; an image must be 2-D (H, W) or (H, W, C)")
    if a.ndim > 3:
        raise ValueError(
            f"{name}: is {a.ndim}-D with shape {a.shape}; pass one 2-D frame at a time (not a stack or video)"
        )
    if a.size == 0:
        raise ValueError(f"{name}: is empty (shape {a.shape})")
    if a.ndim == 3:
        c = a.shape[2]
        if c not in (1, 3, 4):
            hint = ""
            if a.shape[0] in (1, 3, 4):
                hint = "; it looks channels-first: use np.moveaxis(image, 0, -1)"
            raise ValueError(
                f"{name}: has {c} channels (shape {a.shape}); expected 1, 3 (colour) or 4 (colour + alpha){hint}"
            )
    h, w = a.shape[:2]
    if h < min_size or w < min_size:
        raise ValueError(f"{name}: {w} x {h} px (W x H) is too small to hold a needle (minimum {min_size} x {min_size})")
    if h * w > max_pixels:
        raise ValueError(
            f"{name}: {w} x {h} px ({h * w / 1e6:.1f} megapixels, limit {max_pixels / 1e6:g}) "
            "is too large; resize it first"
        )

    if a.ndim == 3:
        if a.shape[2] == 1:
            a = a[:, :, 0]
        elif a.shape[2] == 4:
            a = a[:, :, :3]
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        n_nan = int(np.isnan(a).sum())
        n_inf = int(np.isinf(a).sum())
        raise ValueError(f"{name}: contains {n_nan} NaN and {n_inf} inf values; replace them before locating")

    u8 = _scale_to_u8(a, rescale, name)
    if u8.ndim == 3:
        code = cv2.COLOR_BGR2GRAY if channel_order == "bgr" else cv2.COLOR_RGB2GRAY
        u8 = cv2.cvtColor(np.ascontiguousarray(u8), code)
    return np.ascontiguousarray(u8)


def read_image(path, *, rescale: str = "dtype", channel_order: str = "bgr") -> np.ndarray:
    """Read an image file into a 2-D ``uint8`` greyscale array.

    The file is decoded by OpenCV with ``IMREAD_UNCHANGED`` (so 16-bit PNGs
    keep their 16 bits until :func:`as_gray_u8` scales them, and colour files
    are converted with their true channel order, BGR as OpenCV decodes them),
    then converted with :func:`as_gray_u8`. EXIF orientation is ignored.

    Parameters
    ----------
    path : str or os.PathLike
        Image file (PNG, JPEG, BMP, TIFF, ... anything OpenCV decodes; the
        first page of a multi-page TIFF).
    rescale : {"dtype", "range"}, optional
        Passed to :func:`as_gray_u8` ("range" for 12-bit data in 16-bit files).
    channel_order : {"bgr", "rgb"}, optional
        Passed to :func:`as_gray_u8`; "bgr" is right for anything decoded by
        OpenCV and should not normally be changed.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` uint8, C-contiguous.

    Raises
    ------
    ImageReadError
        Missing file, directory, unreadable (permissions), empty, not an
        image OpenCV can decode, or an image that :func:`as_gray_u8` refuses
        (e.g. too small); the message names the file and the cause. A
        single-frame DICOM file is read with :func:`read_dicom`.
    """
    p = Path(path)
    if not p.exists():
        raise ImageReadError(f"{p}: no such file")
    if p.is_dir():
        raise ImageReadError(f"{p}: is a directory, not an image file")
    if is_dicom(p):
        d = read_dicom(p, need_spacing=False)
        if d.n_frames != 1:
            raise ImageReadError(f"{p}: a multi-frame DICOM file ({d.n_frames} frames): read it with "
                                 f"needleloc.io.read_dicom")
        return d.frames[0]
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ImageReadError(f"{p}: cannot be read ({exc.strerror or exc})") from None
    if not data:
        raise ImageReadError(f"{p}: is an empty file")
    buf = np.frombuffer(data, dtype=np.uint8)
    try:
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:  # pragma: no cover - OpenCV normally returns None
        raise ImageReadError(f"{p}: not an image OpenCV can decode ({exc})") from None
    if img is None:
        raise ImageReadError(f"{p}: not an image OpenCV can decode (wrong format or corrupt file)")
    try:
        return as_gray_u8(img, name=str(p), rescale=rescale, channel_order=channel_order)
    except (ValueError, TypeError) as exc:
        raise ImageReadError(str(exc)) from None


def constant_image_reason(img: np.ndarray) -> str | None:
    """Return why a constant image cannot show a needle, or ``None``.

    Parameters
    ----------
    img : numpy.ndarray
        2-D image (any numeric dtype, normally the output of :func:`as_gray_u8`).

    Returns
    -------
    str or None
        ``"constant image (all V)"`` when every pixel has the value ``V``
        (a frozen or blank frame: no line can be found, so locate returns
        ``found=False`` with this reason), otherwise ``None``.
    """
    a = np.asarray(img)
    if a.size == 0:
        return "empty image"
    if a.dtype == np.uint8 and a.ndim == 2:
        vmin, vmax, _, _ = cv2.minMaxLoc(a)
    else:
        vmin, vmax = float(a.min()), float(a.max())
    if vmin == vmax:
        v = int(vmin) if float(vmin).is_integer() else float(vmin)
        return f"constant image (all {v})"
    return None


# ----------------------------------------------------------------------------- DICOM
def is_dicom(path) -> bool:
    """Whether ``path`` is a DICOM file: a :data:`DICOM_SUFFIXES` suffix or the ``DICM`` marker."""
    p = Path(path)
    if p.suffix.lower() in DICOM_SUFFIXES:
        return True
    try:
        with open(p, "rb") as f:
            head = f.read(132)
    except OSError:
        return False
    return len(head) == 132 and head[128:132] == b"DICM"


@dataclass(frozen=True, eq=False)
class DicomFrames:
    """The frames of a DICOM file (:func:`read_dicom`).

    Attributes
    ----------
    path : str
    frames : ndarray (n, H, W) uint8
        Grey frames (module docstring: the conversions).
    pixel_mm : float or None
        Square pixel size (mm per px); None when unknown (``spacing_error`` says why).
    pixel_spacing_mm : (float, float) or None
        ``(dx, dy)`` (mm per px along x = column and y = row).
    spacing_source : str
        ``"SequenceOfUltrasoundRegions"``, ``"PixelSpacing"`` or ``"none"``.
    spacing_error : str or None
        Why there is no usable pixel size.
    frame_times_s : ndarray (n,) or None
        Time of each frame from the first (s); None when the header has none.
    fps : float or None
        ``1 / median frame interval`` (frames/s).
    photometric : str
        PhotometricInterpretation of the file.
    region : (int, int, int, int) or None
        ``(x0, y0, x1, y1)`` px of the ultrasound region the spacing came from.
    """

    path: str
    frames: np.ndarray
    pixel_mm: float | None
    pixel_spacing_mm: tuple | None
    spacing_source: str
    spacing_error: str | None
    frame_times_s: np.ndarray | None
    fps: float | None
    photometric: str
    region: tuple | None = None

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])


def _dicom_spacing(ds, name):
    """(dx, dy, source, region, error) from the US regions or PixelSpacing."""
    regions = ds.get("SequenceOfUltrasoundRegions")
    if regions:
        best, area = None, -1.0
        for r in regions:
            fmt = int(r.get("RegionSpatialFormat", 0) or 0)
            x0, y0 = int(r.get("RegionLocationMinX0", 0)), int(r.get("RegionLocationMinY0", 0))
            x1, y1 = int(r.get("RegionLocationMaxX1", 0)), int(r.get("RegionLocationMaxY1", 0))
            a = float(max(x1 - x0 + 1, 0) * max(y1 - y0 + 1, 0))
            key = (fmt == 1, a)                     # a 2-D tissue image first, then the largest
            if best is None or key > (int(best.get("RegionSpatialFormat", 0) or 0) == 1, area):
                best, area = r, a
        r = best
        box = (int(r.get("RegionLocationMinX0", 0)), int(r.get("RegionLocationMinY0", 0)),
               int(r.get("RegionLocationMaxX1", 0)), int(r.get("RegionLocationMaxY1", 0)))
        ux = int(r.get("PhysicalUnitsXDirection", 0) or 0)
        uy = int(r.get("PhysicalUnitsYDirection", 0) or 0)
        if ux != 3 or uy != 3:
            return None, None, "SequenceOfUltrasoundRegions", box, (
                f"{name}: the ultrasound region {box} has no physical units of length "
                f"(PhysicalUnitsXDirection = {ux:#06x} {US_UNITS.get(ux, 'unknown')}, "
                f"PhysicalUnitsYDirection = {uy:#06x} {US_UNITS.get(uy, 'unknown')}; cm = 0x0003 "
                f"is needed): its pixel size is unknown; give it (--pixel-mm)")
        try:
            dx, dy = 10.0 * float(r.PhysicalDeltaX), 10.0 * float(r.PhysicalDeltaY)
        except (AttributeError, TypeError, ValueError):
            return None, None, "SequenceOfUltrasoundRegions", box, (
                f"{name}: the ultrasound region {box} has no PhysicalDeltaX / PhysicalDeltaY")
        return abs(dx), abs(dy), "SequenceOfUltrasoundRegions", box, None
    ps = ds.get("PixelSpacing")
    if ps is not None and len(ps) == 2:
        dy, dx = float(ps[0]), float(ps[1])       # row spacing, column spacing (mm)
        return dx, dy, "PixelSpacing", None, None
    return None, None, "none", None, (
        f"{name}: no pixel spacing in the header (neither a Sequence of Ultrasound Regions with "
        f"physical units nor PixelSpacing); give it (--pixel-mm)")


def _dicom_times(ds, n):
    """(frame times from the first frame in s, or None; fps or None)."""
    ftv = ds.get("FrameTimeVector")
    if ftv is not None and n > 1 and len(ftv) in (n, n - 1):
        inc = np.asarray([float(v) for v in ftv], float) / 1e3
        if len(inc) == n:
            inc = inc[1:]                          # the first increment is 0 (the first frame)
        if np.all(inc > 0):
            t = np.concatenate([[0.0], np.cumsum(inc)])
            return t, float(1.0 / np.median(inc))
    ft = ds.get("FrameTime")
    if ft is not None and float(ft) > 0:
        dt = float(ft) / 1e3
        return np.arange(n) * dt, 1.0 / dt
    for key in ("CineRate", "RecommendedDisplayFrameRate"):
        v = ds.get(key)
        if v is not None and float(v) > 0:
            return np.arange(n) / float(v), float(v)
    return None, None


def read_dicom(path, *, need_spacing: bool = True) -> DicomFrames:
    """Read the frames, frame times and pixel spacing of a DICOM (ultrasound) file.

    Parameters
    ----------
    path : str or os.PathLike
        A single- or multi-frame DICOM file (pydicom).
    need_spacing : bool
        Raise when the header gives no usable square pixel size (a region
        without physical units, non-square pixels, none at all); False: give
        ``pixel_mm=None`` and the reason in ``spacing_error``.

    Returns
    -------
    DicomFrames

    Raises
    ------
    ImageReadError
        Missing file, not a DICOM file, no or undecodable pixel data, an
        unsupported layout, or (``need_spacing``) no pixel size; the message
        names the file and the cause.
    """
    p = Path(path)
    if not p.exists():
        raise ImageReadError(f"{p}: no such file")
    if p.is_dir():
        raise ImageReadError(f"{p}: is a directory, not a DICOM file")
    try:
        import pydicom
        from pydicom.errors import InvalidDicomError
    except ImportError as exc:  # pragma: no cover - a dependency
        raise ImageReadError(f"{p}: reading DICOM needs pydicom ({exc})") from None
    try:
        ds = pydicom.dcmread(str(p))
    except InvalidDicomError as exc:
        raise ImageReadError(f"{p}: not a DICOM file ({exc})") from None
    except (OSError, EOFError, ValueError, TypeError, KeyError) as exc:
        raise ImageReadError(f"{p}: cannot be read as DICOM ({type(exc).__name__}: {exc})") from None
    if "PixelData" not in ds and "FloatPixelData" not in ds and "DoubleFloatPixelData" not in ds:
        raise ImageReadError(f"{p}: a DICOM file without pixel data")
    try:
        arr = ds.pixel_array
    except Exception as exc:  # noqa: BLE001 - pydicom raises many kinds for undecodable data
        raise ImageReadError(f"{p}: the pixel data cannot be decoded ({type(exc).__name__}: {exc})") from None
    arr = np.asarray(arr)
    n = int(ds.get("NumberOfFrames", 1) or 1)
    spp = int(ds.get("SamplesPerPixel", 1) or 1)
    photometric = str(ds.get("PhotometricInterpretation", "MONOCHROME2"))
    if n == 1:
        arr = arr[None]
    want = 4 if spp > 1 else 3
    if arr.ndim != want or arr.shape[0] != n or (spp > 1 and arr.shape[-1] != spp):
        raise ImageReadError(f"{p}: pixel data of shape {arr.shape} does not match {n} frame(s) of "
                             f"{spp} sample(s) per pixel")
    bits = int(ds.get("BitsStored", arr.dtype.itemsize * 8) or arr.dtype.itemsize * 8)
    signed = int(ds.get("PixelRepresentation", 0) or 0) == 1
    if arr.dtype.kind == "f":
        lo, hi = float(arr.min()), float(arr.max())
        a = (arr - lo) * (255.0 / (hi - lo)) if hi > lo else np.zeros_like(arr)
    elif arr.dtype == np.uint8 and not signed:
        a = arr
    else:
        lo = -(2 ** (bits - 1)) if signed else 0
        hi = 2 ** (bits - 1) - 1 if signed else 2 ** bits - 1
        a = (arr.astype(np.float64) - lo) * (255.0 / (hi - lo))
    a = np.clip(np.rint(a), 0, 255).astype(np.uint8) if a.dtype != np.uint8 else a
    if photometric == "MONOCHROME1":
        a = 255 - a
    if spp > 1 and photometric not in ("RGB",) and not photometric.startswith("YBR"):
        raise ImageReadError(f"{p}: PhotometricInterpretation {photometric} is not supported "
                             "(MONOCHROME1/2, RGB, YBR_*)")
    out = []
    for k in range(n):
        f = a[k]
        try:
            # pydicom gives YBR_* pixel data converted to RGB: its BT.601 grey is the luma Y
            out.append(as_gray_u8(f, name=f"{p} frame {k}", channel_order="rgb"))
        except (ValueError, TypeError) as exc:
            raise ImageReadError(str(exc)) from None
    frames = np.stack(out)
    dx, dy, source, region, err = _dicom_spacing(ds, str(p))
    px = None
    if err is None and dx is not None:
        if not (dx > 0 and dy > 0 and math.isfinite(dx) and math.isfinite(dy)):
            err = f"{p}: the pixel spacing ({dx:g} x {dy:g} mm) is not a positive size"
        elif abs(dx - dy) > 0.01 * 0.5 * (dx + dy):
            err = (f"{p}: the pixels are not square ({dx:.4g} x {dy:.4g} mm per px, x by y): resample "
                   f"the frames to square pixels first")
        else:
            px = 0.5 * (dx + dy)
    if err is not None and need_spacing:
        raise ImageReadError(err)
    times, fps = _dicom_times(ds, n)
    return DicomFrames(path=str(p), frames=frames, pixel_mm=px,
                       pixel_spacing_mm=None if dx is None else (float(dx), float(dy)),
                       spacing_source=source, spacing_error=err, frame_times_s=times, fps=fps,
                       photometric=photometric, region=region)


def _natural_key(path: Path):
    """Sort key: digit runs compare as numbers (``frame_2`` before ``frame_10``)."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", path.name)]


def expand_inputs(paths) -> list[str]:
    """The command line's inputs with every folder replaced by the frames in it.

    A folder contributes its image (:data:`IMAGE_SUFFIXES`) and DICOM
    (:data:`DICOM_SUFFIXES`) files, not its sub-folders, in natural order of
    their names (``frame_2`` before ``frame_10``: the order of a recording's
    frames). Files are kept as given, in the order given, whether they exist or
    not (reading them reports what is wrong).

    Raises
    ------
    ImageReadError
        A folder that holds no such file.
    """
    out = []
    for p in paths:
        q = Path(p)
        if not q.is_dir():
            out.append(str(p))
            continue
        files = sorted((f for f in q.iterdir()
                        if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES + DICOM_SUFFIXES), key=_natural_key)
        if not files:
            raise ImageReadError(f"{p}: a folder without image or DICOM files "
                                 f"({', '.join(IMAGE_SUFFIXES + DICOM_SUFFIXES)})")
        out += [str(f) for f in files]
    return out
