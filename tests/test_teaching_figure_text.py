"""Figure titles of the notebook helpers are at least 11 pt (issue 12: 9 pt was too small)."""

import ast
from pathlib import Path

import matplotlib
import pytest
from matplotlib import font_manager

ROOT = Path(__file__).resolve().parent.parent
# every module of the notebooks' helper package
MODULES = ["notebooks/coursework/evaluation.py", "notebooks/coursework/gabor.py",
           "notebooks/coursework/tracking.py", "notebooks/coursework/realtime.py",
           "notebooks/coursework/localization.py", "notebooks/coursework/walkthrough.py",
           "notebooks/coursework/checks.py", "notebooks/coursework/widgets.py",
           "notebooks/coursework/acoustics.py", "notebooks/coursework/phantoms.py"]
MIN_PT = 11.0


def _points(size) -> float:
    """A matplotlib font size (number or name such as 'large') in points."""
    return font_manager.FontProperties(size=size).get_size_in_points()


def test_default_title_sizes_are_large_enough():
    assert _points(matplotlib.rcParams["axes.titlesize"]) >= MIN_PT
    assert _points(matplotlib.rcParams["figure.titlesize"]) >= MIN_PT


@pytest.mark.parametrize("module", MODULES)
def test_every_title_call_is_at_least_11_pt(module):
    small = []
    for node in ast.walk(ast.parse((ROOT / module).read_text())):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) \
                and node.func.attr in ("set_title", "suptitle"):
            for kw in node.keywords:
                if kw.arg == "fontsize":
                    assert isinstance(kw.value, ast.Constant), f"{module}:{node.lineno}: literal size expected"
                    if _points(kw.value.value) < MIN_PT:
                        small.append(f"{module}:{node.lineno}: {kw.value.value}")
    assert not small, small


def test_rendered_figures_have_large_titles():
    import matplotlib.pyplot as plt

    from coursework import gabor as tg
    from coursework import localization as tl

    for fig in (tg.kernel_figure(theta_deg=90.0), tl.roi_figure()):
        titles = [ax.title for ax in fig.axes if ax.get_title()]
        if fig._suptitle is not None:
            titles.append(fig._suptitle)
        assert titles
        assert min(t.get_fontsize() for t in titles) >= MIN_PT
        plt.close(fig)
