"""The widget :class:`Explorer` and what it shows: :func:`signature`, :func:`display_bundle`.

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
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

__all__ = ["Explorer", "signature", "display_bundle"]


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
