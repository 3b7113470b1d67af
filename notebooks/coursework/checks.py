"""Exercise checkers shared by every notebook: :class:`Check` and the number/choice helpers.

:class:`Check`
    The answer of an exercise checker: ``ok`` and a message saying why not
    (or what was right). It prints itself nicely in a notebook.
:func:`check_number`, :func:`check_choice`
    Compare a numeric answer (within a tolerance) or a multiple-choice letter;
    :func:`first_mistake` names the usual mistake an answer matches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Check", "check_number", "check_choice", "not_answered", "as_number", "near", "first_mistake"]


@dataclass(frozen=True)
class Check:
    """Result of an exercise checker.

    Attributes
    ----------
    ok : bool
        True when the answer is right.
    message : str
        Why it is wrong (or a short confirmation).
    """

    ok: bool
    message: str

    def __bool__(self) -> bool:
        return self.ok

    def __str__(self) -> str:
        return ("Correct: " if self.ok else "Not yet: ") + self.message

    def _repr_markdown_(self) -> str:
        return ("**Correct.** " if self.ok else "**Not yet.** ") + self.message


def not_answered(answer) -> bool:
    """True when ``answer`` is the notebook's placeholder (``None`` or ``...``)."""
    return answer is None or answer is Ellipsis


def check_number(answer, expected: float, *, rel: float | None = None, abs_tol: float | None = None,
                 what: str = "the value", unit: str = "", hint: str = "") -> Check:
    """Compare a numeric answer with ``expected`` within ``rel`` and/or ``abs_tol``.

    The message names the quantity, the unit, how far off the answer is and,
    when given, a ``hint`` (e.g. the usual mistake that gives this error).
    Default tolerance: 1 % relative.
    """
    if not_answered(answer):
        return Check(False, f"no answer yet: set it to {what}" + (f" in {unit}" if unit else "") + ".")
    try:
        a = float(answer)
    except (TypeError, ValueError):
        return Check(False, f"{what} should be a number, got {type(answer).__name__} {answer!r}.")
    if not math.isfinite(a):
        return Check(False, f"{what} is {a}: not a finite number.")
    if rel is None and abs_tol is None:
        rel = 0.01
    tol = max(abs(expected) * (rel or 0.0), abs_tol or 0.0)
    u = f" {unit}" if unit else ""
    if abs(a - expected) <= tol:
        return Check(True, f"{what} = {a:.6g}{u} (expected {expected:.6g}{u}).")
    ratio = a / expected if expected else math.inf
    msg = f"{what} = {a:.6g}{u}, expected {expected:.6g}{u} (off by {a - expected:+.3g}{u}"
    if expected and math.isfinite(ratio):
        msg += f", a factor {ratio:.3g}"
    msg += ")."
    if hint:
        msg += " " + hint
    return Check(False, msg)


def as_number(answer) -> float | None:
    """``float(answer)`` when it is a finite number, else ``None``."""
    try:
        a = float(answer)
    except (TypeError, ValueError):
        return None
    return a if math.isfinite(a) else None


def near(a: float, b: float, rel: float = 0.01) -> bool:
    """``a`` within ``rel`` (relative) of a non-zero ``b``."""
    return b != 0 and math.isfinite(a) and abs(a - b) <= abs(b) * rel


def first_mistake(a: float, mistakes, rel: float = 0.01) -> str | None:
    """The explanation of the first ``(value, why)`` in ``mistakes`` that ``a`` is ``near``.

    A checker lists what the usual mistakes give (e.g. "10/d instead of
    20/d" -> half the right value) so that it can say *why* an answer is
    wrong rather than only that it is.
    """
    for value, why in mistakes:
        if near(a, value, rel):
            return why
    return None


def check_choice(answer, correct: str, why_not: dict, right: str, *, name: str = "answer") -> Check:
    """Check a multiple-choice answer given as one letter (case, spaces and brackets ignored).

    Parameters
    ----------
    answer : str or None
        The student's letter.
    correct : str
        The right letter.
    why_not : dict of str -> str
        For every wrong letter, why it is wrong.
    right : str
        The message for the right letter (what makes it right).
    name : str
        The answer variable's name, for the "no answer yet" message.
    """
    letters = sorted({correct.lower(), *(k.lower() for k in why_not)})
    listed = ", ".join(f"'{k}'" for k in letters)
    if not_answered(answer):
        return Check(False, f"no answer yet: set {name} to one letter among {listed}.")
    a = str(answer).strip().strip("()").strip().lower()
    if a == correct.lower():
        return Check(True, right)
    why = {k.lower(): v for k, v in why_not.items()}.get(a)
    if why is None:
        return Check(False, f"answer with one letter among {listed}, got {answer!r}.")
    return Check(False, f"({a}) is not it: {why}")
