"""Input checks shared by phantomkit.

Every public function validates its arguments with these helpers so that a
user gets a ``ValueError``/``TypeError`` that names the offending parameter,
its unit and the accepted range, never a NaN or a traceback from deep inside
numpy.
"""

from __future__ import annotations

import difflib
import warnings
from typing import Iterable

import numpy as np


from phantomkit._warnings import PlausibilityWarning, ValidityWarning  # noqa: F401  (re-exported)


def as_array(value, name: str, unit: str = "") -> np.ndarray:
    """Convert ``value`` to a float array, rejecting non-numbers and NaN.

    Parameters
    ----------
    value : scalar or array_like
        The user's input.
    name : str
        Parameter name, used in the error message.
    unit : str, optional
        Unit of the parameter, used in the error message.

    Returns
    -------
    numpy.ndarray
        ``float64`` array (0-d for a scalar input).
    """
    if isinstance(value, (str, bytes)) or value is None:
        raise TypeError(f"{name} must be a number{_unit(unit)}, got {value!r}")
    _warn_bool(value, name, unit)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number{_unit(unit)}, got {value!r}") from None
    if arr.size == 0:
        raise ValueError(f"{name} is empty")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite{_unit(unit)}, got {value!r}")
    return arr


def _warn_bool(value, name: str, unit: str) -> None:
    """A bool where a number is expected: numpy reads True as 1, almost surely a slip."""
    is_bool = isinstance(value, (bool, np.bool_))
    if not is_bool and not isinstance(value, (int, float, complex, np.number)):
        try:
            is_bool = np.asarray(value).dtype == np.bool_
        except Exception:  # noqa: BLE001 - not array-like; as_array reports it
            is_bool = False
    if is_bool:
        warnings.warn(
            f"{name} is a bool ({value!r}); it is taken as {np.asarray(value, dtype=float).tolist()!r}"
            f"{_unit(unit)}. Give a number{_unit(unit)}; a bool here is almost certainly a mistake",
            PlausibilityWarning, stacklevel=4)


def warn_implausible(message: str, stacklevel: int = 3) -> None:
    """Emit :class:`PlausibilityWarning` with ``message`` (which names the input)."""
    warnings.warn(message, PlausibilityWarning, stacklevel=stacklevel)


def warn_unless_within(value, name: str, lo: float, hi: float, unit: str, why: str,
                       stacklevel: int = 4) -> None:
    """:class:`PlausibilityWarning` if any of ``value`` lies outside [lo, hi].

    ``why`` completes the message: what the value probably is instead
    (``"was it given in mm?"``).
    """
    arr = np.asarray(value, dtype=float)
    outside = (arr < lo) | (arr > hi)
    if np.any(outside):
        shown = arr if arr.ndim == 0 else arr[outside]
        warnings.warn(f"{name} = {_show(shown)} {unit} is outside the plausible range [{lo:g}, {hi:g}] {unit}; "
                      f"{why}", PlausibilityWarning, stacklevel=stacklevel)


def positive(value, name: str, unit: str = "") -> np.ndarray:
    """Return ``value`` as a float array, raising ``ValueError`` unless > 0."""
    arr = as_array(value, name, unit)
    if np.any(arr <= 0):
        shown = arr if arr.ndim == 0 else arr[arr <= 0]
        raise ValueError(f"{name} must be positive{_unit(unit)}, got {_show(shown)}")
    return arr


def in_range(value, name: str, lo: float, hi: float, unit: str = "") -> np.ndarray:
    """Return ``value`` as a float array, raising ``ValueError`` outside [lo, hi]."""
    arr = as_array(value, name, unit)
    outside = (arr < lo) | (arr > hi)
    if np.any(outside):
        shown = arr if arr.ndim == 0 else arr[outside]
        raise ValueError(f"{name} must lie in [{lo:g}, {hi:g}]{_unit(unit)}, got {_show(shown)}")
    return arr


def warn_outside(value, name: str, lo: float, hi: float, model: str, unit: str = "",
                 stacklevel: int = 3) -> None:
    """Emit :class:`ValidityWarning` if any of ``value`` lies outside [lo, hi]."""
    arr = np.asarray(value, dtype=float)
    outside = (arr < lo) | (arr > hi)
    if np.any(outside):
        shown = arr if arr.ndim == 0 else arr[outside]
        warnings.warn(
            f"{name} {_show(shown)}{_unit(unit)} is outside the validity range "
            f"[{lo:g}, {hi:g}] of {model}; the result is an extrapolation",
            ValidityWarning,
            stacklevel=stacklevel,
        )


def choice(value: str, name: str, choices: Iterable[str]) -> str:
    """Return ``value`` if it is one of ``choices``, else raise ``ValueError``.

    Matching ignores case, surrounding blanks, and treats ``-``, ``_`` and
    spaces alike. The error message lists the closest valid names.
    """
    choices = list(choices)
    if not isinstance(value, str):
        raise TypeError(f"{name} must be a string, one of {choices}, got {value!r}")
    key = normalize_key(value)
    for c in choices:
        if normalize_key(c) == key:
            return c
    raise unknown(name, value, choices)


def unknown(name: str, value: str, choices: Iterable[str]) -> ValueError:
    """Build the ``ValueError`` for an unknown name, suggesting close matches."""
    choices = list(choices)
    by_key = {normalize_key(c): c for c in choices}
    close = difflib.get_close_matches(normalize_key(str(value)), list(by_key), n=3, cutoff=0.5)
    msg = f"unknown {name} {value!r}"
    if close:
        msg += "; did you mean " + " or ".join(repr(by_key[c]) for c in close) + "?"
    msg += " Valid names: " + "; ".join(choices)
    return ValueError(msg)


def normalize_key(text: str) -> str:
    """Lower-case ``text`` and fold ``-``, ``_`` and runs of blanks to one space."""
    return " ".join(text.strip().lower().replace("-", " ").replace("_", " ").split())


def scalar_or_array(arr: np.ndarray):
    """Return a Python float for a 0-d array, else the array itself."""
    return float(arr) if np.ndim(arr) == 0 else arr


def _unit(unit: str) -> str:
    return f" (in {unit})" if unit else ""


def _show(arr: np.ndarray) -> str:
    if arr.ndim == 0:
        return f"{float(arr):g}"
    bad = arr.ravel()
    return np.array2string(bad[:6], precision=6) + (" ..." if bad.size > 6 else "")
