"""Helpers for the teaching notebooks: exercise checkers and widget explorers.

The notebooks in ``notebooks/`` hold the explanation and the plots; what they
compute, what their widgets call and what checks a student's answer lives in
the ``teaching`` modules of the two packages, so that the tests can run it
without a kernel:

``phantomkit.teaching.acoustics``   notebook 1 (acoustics and the water tank)
``phantomkit.teaching.phantoms``    notebook 2 (recipes and the planner)
``needleloc.teaching.*``            notebooks 3-7

Two shared pieces are defined here.

:class:`Check`
    The answer of an exercise checker: ``ok`` and a message saying why not
    (or what was right). It prints itself nicely in a notebook.
:class:`Explorer`
    A set of ipywidgets controls bound to a plain ``render(**values)``
    function. ``render`` returns a matplotlib figure, a pandas object or a
    string; the explorer shows it in its ``output`` and keeps a
    :func:`signature` of it in ``last_signature`` so that a test can set a
    control's ``value`` and check that the output changed.
"""

from __future__ import annotations

import base64
import hashlib
import io
import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

__all__ = ["Check", "check_number", "check_choice", "not_answered", "as_number", "near", "first_mistake",
           "Explorer", "signature", "display_bundle"]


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


def signature(obj) -> str:
    """A short hash of what ``obj`` shows: a figure's pixels, an array, a DataFrame or text."""
    h = hashlib.sha1()
    if hasattr(obj, "canvas") and hasattr(obj, "savefig"):          # matplotlib Figure
        if not hasattr(obj.canvas, "buffer_rgba"):                    # a bare Figure(): no backend yet
            from matplotlib.backends.backend_agg import FigureCanvasAgg

            FigureCanvasAgg(obj)
        obj.canvas.draw()
        h.update(np.asarray(obj.canvas.buffer_rgba()).tobytes())
    elif isinstance(obj, np.ndarray):
        h.update(np.ascontiguousarray(obj).tobytes())
        h.update(str(obj.shape).encode())
    elif hasattr(obj, "to_csv"):                                      # pandas
        h.update(obj.to_csv().encode())
    else:
        h.update(repr(obj).encode())
    return h.hexdigest()[:16]


def display_bundle(obj, *, dpi: float = 80.0) -> dict:
    """A notebook ``display_data`` output (mime bundle) of a Figure, a pandas object or text.

    A figure becomes a PNG at ``dpi`` and is closed in pyplot (if it is pyplot's).
    """
    if hasattr(obj, "savefig") and hasattr(obj, "canvas"):
        buf = io.BytesIO()
        obj.savefig(buf, format="png", dpi=dpi)
        data = {"image/png": base64.b64encode(buf.getvalue()).decode("ascii"), "text/plain": repr(obj)}
        import matplotlib.pyplot as plt

        plt.close(obj)
    elif hasattr(obj, "to_html"):
        data = {"text/html": obj.to_html(), "text/plain": repr(obj)}
    elif hasattr(obj, "_repr_markdown_"):
        data = {"text/markdown": obj._repr_markdown_(), "text/plain": str(obj)}
    else:
        data = {"text/plain": str(obj)}
    return {"output_type": "display_data", "data": data, "metadata": {}}


@dataclass
class Explorer:
    """ipywidgets controls bound to a plain ``render(**values)`` function.

    Parameters
    ----------
    render : callable
        ``render(**{name: control.value})`` -> matplotlib Figure, pandas
        object, numpy array or str. Called once at construction and after
        every change of a control.
    controls : dict of str -> ipywidgets widget
        The controls, by the keyword ``render`` receives.

    Attributes
    ----------
    output : ipywidgets.Output
        Where the rendered object is displayed.
    widget : ipywidgets.VBox
        Controls above the output: display this (``Explorer`` also displays
        itself as this box).
    dpi : float
        Resolution of a rendered figure (dots per inch).
    last : object
        What ``render`` returned last; ``last_signature`` its :func:`signature`;
        ``calls`` how many times it ran.
    """

    render: Callable[..., Any]
    controls: dict
    output: Any = None
    widget: Any = None
    last: Any = None
    last_signature: str = ""
    calls: int = 0
    dpi: float = 80.0

    def __post_init__(self):
        import ipywidgets as w

        self.output = w.Output()
        self.widget = w.VBox([*self.controls.values(), self.output])
        for c in self.controls.values():
            c.observe(self._changed, names="value")
        self.update()

    def values(self) -> dict:
        """The controls' current values, by keyword."""
        return {k: c.value for k, c in self.controls.items()}

    def update(self):
        """Run ``render`` with the current values and show the result."""
        obj = self.render(**self.values())
        self.calls += 1
        self.last, self.last_signature = obj, signature(obj)
        # The output widget's state is set directly (a display bundle) rather than by
        # displaying inside ``with output:``: the result looks the same in JupyterLab,
        # and a headless run (nbclient, the notebook tests) need not mirror a captured
        # output back to the kernel, which sometimes stalled a cell until its timeout
        # (jupyter/nbclient issue #312).
        self.output.outputs = (display_bundle(obj, dpi=self.dpi),)
        return obj

    def _changed(self, change):
        self.update()

    def set(self, **values):
        """Set several controls at once (one render per control, as a user would)."""
        for k, v in values.items():
            if k not in self.controls:
                raise KeyError(f"no control {k!r}; controls: {sorted(self.controls)}")
            self.controls[k].value = v
        return self.last

    def _ipython_display_(self):
        from IPython.display import display

        display(self.widget)
