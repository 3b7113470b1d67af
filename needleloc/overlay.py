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

__all__ = ["draw_overlay", "COLORS"]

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


def draw_overlay(image, result, *, truth=None, legend: bool = True) -> np.ndarray:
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
        Write a legend (colours, angle, score or the reason for no needle) in
        the bottom-left corner (default True).

    Returns
    -------
    numpy.ndarray
        ``(H, W, 3)`` uint8 BGR image (write it with ``cv2.imwrite``).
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
        lines: list[tuple[str, tuple[int, int, int]]] = []
        if result is not None:
            if found:
                ang = _get(result, "angle_deg")
                score = _get(result, "score")
                txt = "needle"
                if ang is not None:
                    txt += f" {float(ang):.1f} deg"
                if score is not None:
                    txt += f"  score {float(score):.2f}"
                lines.append((txt, COLORS["text"]))
                lines.append(("axis", COLORS["axis"]))
                lines.append(("tip", COLORS["tip"]))
            else:
                reason = _get(result, "reason") or "not found"
                lines.append((f"no needle: {reason}", COLORS["text"]))
            if roi is not None:
                lines.append(("ROI (eq. 20)", COLORS["roi"]))
            if region is not None:
                lines.append(("imaging region", COLORS["region"]))
        if t_tip is not None or t_entry is not None:
            lines.append(("ground truth", COLORS["truth"]))
        # bottom-left corner: needles enter at the top, and convex sectors are black there
        font = cv2.FONT_HERSHEY_SIMPLEX
        fs = 0.4 * th
        sizes = [cv2.getTextSize(text, font, fs, 1) for text, _ in lines]
        y = h - 4 - sum(tht + base + 4 for (_, tht), base in sizes)
        for (text, color), ((tw, tht), base) in zip(lines, sizes):
            cv2.rectangle(out, (2, y), (6 + tw, y + tht + base + 2), (0, 0, 0), -1)
            cv2.putText(out, text, (4, y + tht + 1), font, fs, color, 1, cv2.LINE_AA)
            y += tht + base + 4
    return out
