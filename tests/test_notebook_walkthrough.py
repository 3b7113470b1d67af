"""Notebooks 3 and 4 run the algorithm in their cells, and a parameter changed in one cell changes
every later step.

The cells tagged ``walkthrough`` are executed here in order, in one namespace,
as a student who runs them top to bottom would; then again with one
parameter cell edited (the threshold, the Gabor wavelength, the filter's
orientation) -- the edit a student makes -- and the later results compared.
The reference for the unchanged run is the library's :func:`needleloc.locate.locate`.
"""

import json
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
NB04 = ROOT / "notebooks" / "04_localization_step_by_step.ipynb"
NB03 = ROOT / "notebooks" / "03_gabor_filter.ipynb"

# the library's stage functions and building blocks each walkthrough must call in its cells
CALLS_04 = ("prepare(", "find_hypotheses(", "gabor_stage(", "fit_axis(", "refine_axis(", "estimate_tip(",
            "decide(", "gabor.gabor_filter(", "threshold.otsu_threshold(", "threshold.entropies(",
            "threshold.w_ratio(", "threshold.binarize(", "ransac.ransac_line(", "roi.roi_corners(",
            "tipmap.tip_probability(")
CALLS_03 = ("gabor.gabor_kernel(", "gabor.gabor_filter(", "line_contrast(")


def walkthrough_cells(path):
    nb = json.loads(path.read_text())
    return ["".join(c["source"]) for c in nb["cells"]
            if c["cell_type"] == "code" and "walkthrough" in c["metadata"].get("tags", [])]


def run(path, edits=()):
    """Execute the walkthrough cells; ``edits``: (regex, replacement) applied to their source."""
    import matplotlib.pyplot as plt

    ns = {}
    for src in walkthrough_cells(path):
        for pat, rep in edits:
            src = re.sub(pat, rep, src, flags=re.M)
        src = "\n".join(line for line in src.splitlines() if not line.lstrip().startswith("%"))
        exec(compile(src, str(path), "exec"), ns)
        plt.close("all")
    return ns


@pytest.fixture(scope="module")
def default04():
    return run(NB04)


def test_walkthrough_04_calls_every_public_stage_in_its_cells():
    text = "\n".join(walkthrough_cells(NB04))
    missing = [c for c in CALLS_04 if c not in text]
    assert not missing


def test_walkthrough_04_by_default_gives_what_locate_gives(default04):
    from needleloc.locate import locate

    ns = default04
    ref = locate(ns["img"], pixel_mm=ns["PIXEL_MM"])
    assert ns["res"].found and ref.found
    assert ns["res"].angle_deg == ref.angle_deg
    assert np.array_equal(ns["res"].tip, ref.tip)
    # the error against the truth of truth.json, by hand: |angle - 50|, |tip - (250, 300)| x 0.06 mm
    assert ns["truth"].angle_deg == 50.0 and tuple(ns["truth"].tip) == (250.0, 300.0)
    assert ns["err"]["angle_error_deg"] == pytest.approx(abs(ref.angle_deg - 50.0))
    assert ns["err"]["tip_error_mm"] == pytest.approx(np.hypot(*(ref.tip - [250.0, 300.0])) * 0.06)


@pytest.mark.parametrize("edit", [
    (r'^THRESHOLD = "tuned"', 'THRESHOLD = "otsu"'),
    (r"^WAVELENGTH_PX = None", "WAVELENGTH_PX = 12.0"),
], ids=["threshold", "wavelength"])
def test_walkthrough_04_one_edit_changes_axis_tip_and_error(default04, edit):
    base = default04
    ns = run(NB04, [edit])
    assert ns[edit[1].split(" = ")[0]] != base[edit[1].split(" = ")[0]]          # the edit was made
    assert ns["axis"].angle_deg != base["axis"].angle_deg                        # the axis moved
    assert not np.allclose(ns["tip"].tip, base["tip"].tip)                       # so did the tip
    assert ns["err"]["angle_error_deg"] != base["err"]["angle_error_deg"]        # and the final error
    assert ns["err"]["tip_error_mm"] != base["err"]["tip_error_mm"]


def test_walkthrough_04_threshold_cell_falls_back_when_tuned_is_clipped(default04):
    # errata E12: on this frame alpha * T_otsu > 255, the stage binarizes with the mean threshold
    ns = default04
    assert ns["t_tuned"] == 255.0 and ns["alpha"] * ns["t_otsu"] > 255.0
    assert ns["kind"] == "mean" and ns["T"] == pytest.approx(0.5 * (ns["t_otsu"] + 255.0))
    assert ns["axis"].threshold_kind == "mean"


def test_walkthrough_03_calls_the_library_and_a_turn_changes_the_contrast():
    text = "\n".join(walkthrough_cells(NB03))
    assert not [c for c in CALLS_03 if c not in text]
    base = run(NB03)
    turned = run(NB03, [(r"^TURN_DEG = 0\.0", "TURN_DEG = 90.0")])
    flipped = run(NB03, [(r"^TURN_DEG = 0\.0", "TURN_DEG = 180.0")])
    # the needle of agar_L35_01 (35 deg) stands out at theta = 125 only
    assert base["THETA_DEG"] == 125.0 and base["contrast"] > 2.0
    assert abs(turned["contrast"]) < 0.2 * base["contrast"]
    # Im{g} is odd: turned by 180 deg the response changes sign (the positive lobe changes side)
    scale = float(np.abs(base["ig"]).max())
    assert np.allclose(flipped["ig"], -base["ig"], atol=1e-4 * scale)
