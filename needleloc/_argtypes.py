"""argparse ``type=`` converters and small helpers shared by the needleloc command lines."""

from __future__ import annotations

import argparse
import math
from pathlib import Path


def output_folder(path) -> Path | None:
    """``path`` (a ``--save-overlay`` folder) made with its parents; None when ``path`` is None.

    Raises
    ------
    OSError
        With a message naming the folder and why it cannot be made.
    """
    if path is None:
        return None
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f"cannot create overlay folder {out}: {exc.strerror or exc}") from None
    return out


def positive_float(s: str) -> float:
    """A finite number > 0."""
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {s!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {s!r}")
    return v


def int_at_least(minimum: int):
    """A converter accepting integers >= ``minimum``."""

    def convert(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {s!r}") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {s!r}")
        return v

    return convert
