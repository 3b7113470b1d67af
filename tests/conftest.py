"""The tests import the notebooks' helper package the way the notebooks do.

``coursework`` (plot helpers, the widget Explorer, the exercise checkers) lives
beside the notebooks in ``notebooks/coursework/`` and is not installed: a
notebook, whose working directory is ``notebooks/``, imports it as a sibling
package. Here ``notebooks/`` goes on ``sys.path`` first, so that
``from coursework.gabor import ...`` means the same in a test as in a notebook.
"""

import sys
from pathlib import Path

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
if str(NOTEBOOKS) not in sys.path:
    sys.path.insert(0, str(NOTEBOOKS))
