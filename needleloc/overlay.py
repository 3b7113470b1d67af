"""Draw a localization result (and optionally the ground truth) over the image.

Coordinates follow conventions C1 (x = column, y = row, origin at the centre
of the top-left pixel), which is also OpenCV's drawing convention, so points
are drawn where they are; sub-pixel positions are kept with OpenCV's
fixed-point ``shift`` argument.
"""

from __future__ import annotations

from collections.abc import Mapping

import cv2
import numpy as np

from needleloc.io import as_gray_u8

__all__ = ["draw_overlay", "caption_lines", "caption_band", "COLORS"]

#: BGR colours used by :func:`draw_overlay`.
COLORS = {
    "axis": (0, 220, 0),  # green: detected needle axis
    "roi": (0, 215, 255),  # amber: eq. (20) ROI rectangle
    "tip": (0, 0, 255),  # red: detected tip
    "truth": (255, 0, 255),  # magenta: ground-truth axis and tip
    "region": (255, 160, 0),  # blue: detected imaging region
    "text": (255, 255, 255),
}

_SHIFT = 4  # fixed-point bits for sub-pixel drawing
_SCALE = 1 << _SHIFT


def _pt(p) -> tuple[int, int]:
    x, y = float(p[0]), float(p[1])
    return (int(round(x * _SCALE)), int(round(y * _SCALE)))


def _get(obj, key):
    if obj is None:
        return None
    if isinstance(obj, Mapping):
        return obj.get(key)
    return getattr(obj, key, None)


def _as_points(v, n: int) -> np.ndarray | None:
    if v is None:
        return None
    a = np.asarray(v, dtype=float)
    if a.size != 2 * n or not np.isfinite(a).all():
        return None
    return a.reshape(n, 2)


def _truth_axis(truth) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(entry, tip) of a truth record: a mapping or object with ``entry``/``tip`` or ``axis``."""
    axis = _as_points(_get(truth, "axis"), 2)
    if axis is not None:
        return axis[0], axis[1]
    entry = _as_points(_get(truth, "entry"), 1)
    tip = _as_points(_get(truth, "tip"), 1)
    return (None if entry is None else entry[0]), (None if tip is None else tip[0])


def _truth_angle(truth, t_entry, t_tip) -> float | None:
    ang = _get(truth, "angle_deg")
    if ang is not None and np.isfinite(float(ang)):
        return float(ang) % 180.0
    if t_entry is None or t_tip is None:
        return None
    d = np.asarray(t_tip, float) - np.asarray(t_entry, float)
    if not np.any(d):
        return None
    return float(np.degrees(np.arctan2(d[1], d[0])) % 180.0)


def _spacing(pixel_mm, truth, result) -> float | None:
    for v in (pixel_mm, _get(truth, "pixel_mm"), _get(result, "pixel_mm")):
        if v is not None and np.isfinite(float(v)) and float(v) > 0:
            return float(v)
    return None


def caption_lines(result, truth=None, *, pixel_mm=None) -> list[tuple[str, str]]:
    """The caption :func:`draw_overlay` writes below the image, as text.

    Parameters
    ----------
    result : Localization or None
        As for :func:`draw_overlay`.
    truth : mapping or object, optional
        As for :func:`draw_overlay`; it may also carry ``angle_deg`` (else the
        angle of its entry -> tip line is used), ``needle`` (False: the frame
        has no needle) and ``pixel_mm``.
    pixel_mm : float, optional
        Pixel spacing (mm per px) for the tip error in mm; defaults to the
        truth's ``pixel_mm``, then the result's.

    Returns
    -------
    list of (str, str)
        ``(text, colour)`` items in reading order, ``colour`` a key of
        :data:`COLORS`. Items with colour ``"text"`` are sentences, each on a
        line of its own: the result (angle and score, or why no needle was
        found), then, with a truth, the error against it (angle error in deg,
        tip error in mm, or in px without a pixel spacing) or what was missed.
        The other items are the colour key (``"axis"``, ``"tip"``, ...), laid
        out side by side.

    Examples
    --------
    >>> res = dict(found=True, angle_deg=31.0, score=0.9, axis=[[0, 0], [100, 60]],
    ...            tip=[100, 60], roi=None)
    >>> truth = {"entry": [0, 0], "tip": [103, 64], "angle_deg": 32.0}
    >>> caption_lines(res, truth, pixel_mm=0.1)[:2]
    [('needle 31.0 deg, score 0.90', 'text'), ('error vs truth: angle 1.0 deg, tip 0.50 mm', 'text')]
    """
    items: list[tuple[str, str]] = []
    found = bool(_get(result, "found")) if result is not None else False
    t_entry, t_tip = _truth_axis(truth)
    has_truth = t_entry is not None or t_tip is not None
    truth_no_needle = truth is not None and _get(truth, "needle") is False
    if result is not None:
        if found:
            ang, score = _get(result, "angle_deg"), _get(result, "score")
            txt = "needle"
            if ang is not None:
                txt += f" {float(ang):.1f} deg"
            if score is not None:
                txt += f", score {float(score):.2f}"
            items.append((txt, "text"))
        else:
            items.append((f"no needle: {_get(result, 'reason') or 'not found'}", "text"))
    tip = _as_points(_get(result, "tip"), 1) if found else None
    t_ang = _truth_angle(truth, t_entry, t_tip) if has_truth else None
    if result is not None and found and has_truth:
        parts = []
        ang = _get(result, "angle_deg")
        if ang is not None and t_ang is not None:
            d = abs(float(ang) - t_ang) % 180.0
            parts.append(f"angle {min(d, 180.0 - d):.1f} deg")
        if tip is not None and t_tip is not None:
            e_px = float(np.hypot(*(tip[0] - t_tip)))
            px = _spacing(pixel_mm, truth, result)
            parts.append(f"tip {e_px * px:.2f} mm" if px is not None
                         else f"tip {e_px:.1f} px (no pixel size given)")
        if parts:
            items.append(("error vs truth: " + ", ".join(parts), "text"))
    elif result is not None and found and truth_no_needle:
        items.append(("false detection: the truth has no needle", "text"))
    elif result is not None and not found and has_truth:
        at = f" at {t_ang:.1f} deg" if t_ang is not None else ""
        items.append((f"missed: the truth has a needle{at}", "text"))
    elif result is not None and not found and truth_no_needle:
        items.append(("correct: the truth has no needle either", "text"))
    if found and _as_points(_get(result, "axis"), 2) is not None:
        items.append(("axis", "axis"))
    if tip is not None:
        items.append(("tip", "tip"))
    if found and _as_points(_get(result, "roi"), 4) is not None:
        items.append(("ROI (eq. 20)", "roi"))
    if _get(result, "region") is not None:
        items.append(("imaging region", "region"))
    if has_truth:
        items.append(("ground truth", "truth"))
    return items


def _wrap(text: str, font, fs: float, width: int) -> list[str]:
    words, lines, cur = text.split(), [], ""
    for wd in words:
        cand = wd if not cur else cur + " " + wd
        if cur and cv2.getTextSize(cand, font, fs, 1)[0][0] > width:
            lines.append(cur)
            cur = wd
        else:
            cur = cand
    return lines + ([cur] if cur else [])


def _caption_band(items, width: int) -> np.ndarray:
    """A dark grey ``(h, width, 3)`` band with the caption items written on it."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    fs = max(0.45, 0.6 * width / 640)          # 12 px capitals on a 640 px frame, 10 px at least
    thick = 1 if fs < 0.9 else 2
    pad = int(round(8 * fs / 0.6))
    (_, cap), base = cv2.getTextSize("Ag", font, fs, thick)
    line_h = cap + base + pad // 2
    usable = width - 2 * pad
    rows: list[list[tuple[str, str, int]]] = []   # per row: (text, colour key, x)
    key_row: list[tuple[str, str, int]] | None = None
    for text, key in items:
        if key == "text":
            rows += [[(ln, key, pad)] for ln in _wrap(text, font, fs, usable)]
            key_row = None
            continue
        seg_w = cv2.getTextSize(text, font, fs, thick)[0][0] + 3 * cap   # swatch, label, gap
        x = pad if key_row is None else key_row[-1][2]
        if key_row is None or x + seg_w > width - pad:
            key_row, x = [], pad
            rows.append(key_row)
        key_row.append((text, key, x))
        key_row.append(("", "", x + seg_w))   # where the next item starts
    h = max(1, len(rows)) * line_h + pad
    band = np.full((h, width, 3), 40, np.uint8)   # dark grey: set apart from black image borders
    for i, row in enumerate(rows):
        yb = pad // 2 + i * line_h + cap + pad // 4
        for text, key, x in row:
            if not key:
                continue
            color = COLORS[key]
            if key != "text":   # a colour swatch before the label
                cv2.rectangle(band, (x, yb - cap), (x + cap, yb), color, -1)
                x += int(1.5 * cap)
            cv2.putText(band, text, (x, yb), font, fs, color, thick, cv2.LINE_AA)
    return band


def caption_band(result, truth=None, *, width: int, pixel_mm=None) -> np.ndarray:
    """The caption of :func:`caption_lines` written on a band ``width`` px wide.

    For a picture drawn at another scale than the frame: draw the overlay
    with ``legend=False``, resize it, and stack this band below it.

    Parameters
    ----------
    result, truth, pixel_mm
        As for :func:`caption_lines`.
    width : int
        Width of the band in px (the text size follows it, at least 12 px
        capitals on 640 px; long sentences are wrapped).

    Returns
    -------
    numpy.ndarray
        ``(h, width, 3)`` uint8 BGR image, dark grey.
    """
    width = int(width)
    if width < 16:
        raise ValueError(f"width must be at least 16 px, got {width}")
    return _caption_band(caption_lines(result, truth, pixel_mm=pixel_mm), width)


def draw_overlay(image, result, *, truth=None, legend: bool = True, pixel_mm=None) -> np.ndarray:
    """Draw the needle axis, the ROI rectangle and the tip over an image.

    Parameters
    ----------
    image : array_like
        The image that was localized (anything :func:`needleloc.io.as_gray_u8`
        accepts; drawn in grey).
    result : Localization or None
        Result of :func:`needleloc.locate.locate` (any object or mapping with
        ``found``, ``axis`` (2, 2), ``tip`` (2,), ``roi`` (4, 2), ``angle_deg``,
        ``score`` and ``reason``, optionally ``region``). The axis is drawn in
        green from entry to tip, the ROI (eq. 20) as an amber quadrilateral
        (only for a found needle), the tip as a red circle with a cross, the
        detected imaging region (``region``, a polygon) in blue. ``None``
        draws the truth only.
    truth : mapping or object, optional
        Ground truth with ``entry`` and ``tip`` (``[x, y]`` px) or ``axis``
        (``[[x_entry, y_entry], [x_tip, y_tip]]``), e.g. one record of
        ``truth.json`` or a :class:`needleloc.evaluate.TruthImage`; drawn in
        magenta (a thin line and a square around the tip).
    legend : bool, optional
        Add a caption band below the image (default True): the result (angle
        and score, or why no needle was found), the error against the truth
        when one is given (angle in deg, tip in mm when a pixel spacing is
        known), and the colour key; see :func:`caption_lines`. The image
        itself is not covered.
    pixel_mm : float, optional
        Pixel spacing (mm per px) for the tip error; defaults to the truth's
        ``pixel_mm``, then the result's.

    Returns
    -------
    numpy.ndarray
        ``(H, W, 3)`` uint8 BGR image without a legend, ``(H + h, W, 3)``
        with one (the caption band of height ``h`` below the image); the
        first ``H`` rows are the same either way. Write it with
        ``cv2.imwrite``.
    """
    gray = as_gray_u8(image)
    out = cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)
    h, w = gray.shape
    th = max(1, int(round(min(h, w) / 320)))
    r_tip = max(4, 3 * th + 2)

    # ground truth first, so the detection is drawn on top of it
    t_entry, t_tip = _truth_axis(truth)
    if t_entry is not None and t_tip is not None:
        cv2.line(out, _pt(t_entry), _pt(t_tip), COLORS["truth"], th, cv2.LINE_AA, _SHIFT)
    if t_tip is not None:
        half = r_tip + 1
        p0 = _pt(t_tip - half)
        p1 = _pt(t_tip + half)
        cv2.rectangle(out, p0, p1, COLORS["truth"], th, cv2.LINE_AA, _SHIFT)

    region = _get(result, "region")
    if region is not None:
        poly = np.asarray(region, dtype=float)
        if poly.ndim == 2 and poly.shape[1] == 2 and len(poly) >= 3:
            pts = np.round(poly * _SCALE).astype(np.int32).reshape(-1, 1, 2)
            cv2.polylines(out, [pts], True, COLORS["region"], th, cv2.LINE_AA, _SHIFT)
    found = bool(_get(result, "found")) if result is not None else False
    # the ROI belongs to a found needle: a frame without one gets none drawn
    roi = _as_points(_get(result, "roi"), 4) if found else None
    if roi is not None:
        pts = np.round(roi * _SCALE).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(out, [pts], True, COLORS["roi"], th, cv2.LINE_AA, _SHIFT)
    axis = _as_points(_get(result, "axis"), 2)
    if found and axis is not None:
        cv2.line(out, _pt(axis[0]), _pt(axis[1]), COLORS["axis"], th + 1, cv2.LINE_AA, _SHIFT)
    tip = _as_points(_get(result, "tip"), 1)
    if found and tip is not None:
        c = _pt(tip[0])
        cv2.circle(out, c, r_tip * _SCALE, COLORS["tip"], th + 1, cv2.LINE_AA, _SHIFT)
        d = r_tip * _SCALE
        cv2.line(out, (c[0] - d, c[1]), (c[0] + d, c[1]), COLORS["tip"], th, cv2.LINE_AA, _SHIFT)
        cv2.line(out, (c[0], c[1] - d), (c[0], c[1] + d), COLORS["tip"], th, cv2.LINE_AA, _SHIFT)

    if legend:
        # below the image, so that nothing of the image is covered
        out = np.vstack([out, caption_band(result, truth, width=w, pixel_mm=pixel_mm)])
    return out
