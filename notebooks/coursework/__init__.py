"""coursework: the teaching code of the notebooks, kept beside them and out of the libraries.

``phantomkit`` and ``needleloc`` are the libraries (what a lab script or the
``needleloc`` command uses, overlay drawing included); this package holds
what only the notebooks need: the plotting helpers, the widget
:class:`Explorer`, the exercise checkers and the demos of the source's
figures. It is not installed: a notebook in ``notebooks/`` imports it as a
sibling package (``from coursework.gabor import ...``), the way the helper
module of *Kalman and Bayesian Filters in Python* sits beside its notebooks;
the solution notebooks put ``notebooks/`` on ``sys.path`` first, and the
tests do the same in ``tests/conftest.py``.

``coursework.checks``        :class:`Check` and the shared checker helpers
``coursework.widgets``       :class:`Explorer` (ipywidgets bound to a plain ``render``)
``coursework.acoustics``     notebook 1 (acoustics and the water tank)
``coursework.phantoms``      notebook 2 (recipes and the planner)
``coursework.gabor``         notebook 3 (the Gabor filter)
``coursework.localization``  notebook 4 (localization step by step)
``coursework.walkthrough``   thin plotting helpers of the step-by-step cells of notebooks 3 and 4
``coursework.tracking``      notebook 5 (sequences and tracking)
``coursework.realtime``      notebook 6 (real time)
``coursework.evaluation``    notebook 7 (evaluation)

The source's reference figures (Table 3 timings, reported errors) are read
from the library's one data file, :func:`needleloc.reference.thesis_reference`.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

from coursework.checks import (Check, as_number, check_choice, check_number, first_mistake, near,
                               not_answered)
from coursework.widgets import Explorer, display_bundle, signature

#: The repository (found through the installed, editable ``needleloc``, so that a copy of
#: this package elsewhere, e.g. the temporary folder of ``make demo``, finds the same data).
ROOT = Path(importlib.util.find_spec("needleloc").origin).resolve().parents[1]
#: The repository's data folder.
DATA = ROOT / "data"

__all__ = ["Check", "check_number", "check_choice", "not_answered", "as_number", "near", "first_mistake",
           "Explorer", "signature", "display_bundle", "ROOT", "DATA"]
