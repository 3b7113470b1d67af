"""Notebooks 3, 4, 5 and 6 run the algorithm in their cells, and a parameter changed in one cell changes
every later step.

The cells tagged ``walkthrough`` are executed here in order, in one namespace,
as a student who runs them top to bottom would; then again with one
parameter cell edited (the threshold, the Gabor wavelength, the filter's
orientation) -- the edit a student makes -- and the later results compared.
The reference for the unchanged run is the library's :func:`needleloc.locate.locate`
(notebook 5: ``locate`` with the previous axis as prior, and
:class:`needleloc.kalman.KalmanTip` on the same measurements).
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
NB05 = ROOT / "notebooks" / "05_sequences_tracking.ipynb"
NB06 = ROOT / "notebooks" / "06_real_time.ipynb"

# the library's stage functions and building blocks each walkthrough must call in its cells
CALLS_04 = ("prepare(", "find_hypotheses(", "gabor_stage(", "fit_axis(", "refine_axis(", "estimate_tip(",
            "decide(", "gabor.gabor_filter(", "threshold.otsu_threshold(", "threshold.entropies(",
            "threshold.w_ratio(", "threshold.binarize(", "ransac.ransac_line(", "roi.roi_corners(",
            "tipmap.tip_probability(")
CALLS_03 = ("gabor.gabor_kernel(", "gabor.gabor_filter(", "line_contrast(")
CALLS_05 = ("load_sequence(", "locate(", "prior_axis=", "white_noise_accel_q(", "KalmanTip(", "kf.predict()",
            "kf.update(z)", "np.linalg.solve(S, y)")
CALLS_06 = ("localizer_stages(", "run_sequential(", "pack_bins(", "bin_times(", "table3_stages_ms(",
            "benchmark(", "LocalizerStages(")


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


def test_walkthrough_04_real_frames_against_the_hand_annotation(default04):
    # section 4.12: the annotation (data/real/needle/truth.json) is the reference
    ns = default04
    t40, r40, t63 = ns["t40"], ns["res40"], ns["t63"]
    assert ns["frame40"].region.mask.mean() < 0.6                # the burnt-in text and rulers are outside
    d = abs((r40.angle_deg - t40.angle_deg + 90.0) % 180.0 - 90.0)
    assert r40.found and d <= 5.0
    assert np.hypot(*(r40.tip - t40.tip)) * t40.pixel_mm <= 1.5
    # frame 63 (what the markdown says): the needle's line is the most probable candidate, below 0.5
    assert not ns["res63"].found
    best = ns["hyp63"].best
    assert abs((best.angle_deg - t63.angle_deg + 90.0) % 180.0 - 90.0) <= 5.0
    assert 0.0 < ns["hyp63"].best_probability < 0.5
    ev = ns["hyp63"].evidence[ns["hyp63"].best_index]
    assert ev.symmetry < 0.68                                    # "about 0.6, where the training needles have 0.68"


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


# ------------------------------------------------------------------------------------------ notebook 5
@pytest.fixture(scope="module")
def default05():
    return run(NB05)


def test_walkthrough_05_calls_the_library_and_writes_the_filter_out():
    text = "\n".join(walkthrough_cells(NB05))
    assert not [c for c in CALLS_05 if c not in text]
    # the predict and the update are written in the cells, not only called
    for eq in ("x = F @ x", "P = F @ P @ F.T + Q", "y = z - H @ x", "S = H @ P @ H.T + R",
               "K = P @ H.T @ np.linalg.inv(S)", "P = (np.eye(4) - K @ H) @ P"):
        assert eq in text, eq


def test_walkthrough_05_by_default_gives_the_library_s_answers(default05):
    from needleloc.kalman import KalmanTip
    from needleloc.locate import locate
    from needleloc.track import DEFAULT_TRACKER, load_sequence

    ns = default05
    seq = load_sequence(ROOT / "data" / "sequence")
    assert len(ns["frames"]) == 60 and ns["FPS"] == seq["fps"] and ns["PIXEL_MM"] == seq["pixel_mm"]
    # the parameters are the tracker's defaults, in physical units
    assert ns["ACCEL_STD_MM_S2"] == DEFAULT_TRACKER.accel_std_mm_s2
    assert ns["MEAS_STD_MM"] == DEFAULT_TRACKER.measurement_noise_mm
    assert ns["GATE_CHI2"] == DEFAULT_TRACKER.gate_chi2 and ns["GATE_MIN_MM"] == DEFAULT_TRACKER.gate_min_mm
    # step 1 is locate with the previous measurement's axis as prior
    prior, meas = None, []
    for img in ns["frames"][:24]:
        loc = locate(img, pixel_mm=ns["PIXEL_MM"], prior_axis=prior)
        ok = bool(loc.tip is not None and loc.found)
        meas.append(loc.tip * ns["PIXEL_MM"] if ok else None)
        prior = loc.axis if ok else None
    for a, b in zip(meas, ns["z_mm"][:24]):
        assert (a is None) == (b is None) and (a is None or np.array_equal(a, b))
    # the written-out loop is KalmanTip on the same measurements (checked independently here)
    kf = KalmanTip(1.0 / ns["FPS"], ns["Q"], ns["R"], init_velocity_std=ns["V0_MM_S"],
                   gate_chi2=ns["GATE_CHI2"], gate_min=ns["GATE_MIN_MM"])
    for z, est, dec in zip(ns["z_mm"], ns["est_mm"], ns["decisions"]):
        kf.predict()
        used = kf.update(z)
        assert (est is None) == (not kf.initialized)
        if est is not None:
            assert np.allclose(est, kf.position, atol=1e-9)
        assert used == (dec in ("initialised", "accepted"))
        assert (dec == "rejected") == bool(kf.gated)
    assert ns["same_as_kalmantip"]
    # coasting through the out-of-plane frames 22-25; the error against truth.json by hand
    assert {22, 23, 24, 25} <= set(ns["coasting"])
    d = [np.hypot(*(e - t * ns["PIXEL_MM"])) for e, t in zip(ns["est_mm"], seq["tips"])
         if e is not None and np.isfinite(t).all()]
    assert ns["err"]["rms_mm"] == pytest.approx(np.sqrt(np.mean(np.square(d))))
    assert ns["err"]["rms_mm"] < 0.5 and not ns["rejected"]


@pytest.mark.parametrize("edit", [
    (r"^ACCEL_STD_MM_S2 = 100\.0", "ACCEL_STD_MM_S2 = 3.0"),
    (r"^MEAS_STD_MM = 0\.3 ", "MEAS_STD_MM = 3.0 "),
    (r"^GATE_MIN_MM = 1\.0", "GATE_MIN_MM = None"),
    (r"^MIN_SCORE = 0\.5", "MIN_SCORE = 0.2"),
], ids=["Q", "R", "gate", "score"])
def test_walkthrough_05_one_edit_changes_the_track_and_its_error(default05, edit):
    base = default05
    edits = [edit]
    if "GATE_MIN_MM" in edit[1]:
        edits.append((r"^GATE_CHI2 = CHI2_2DOF\[0\.99\]", "GATE_CHI2 = 1.0"))
    ns = run(NB05, edits)
    name = edit[1].split(" = ")[0]
    assert ns[name] != base[name]                                             # the edit was made
    assert ns["same_as_kalmantip"]                                            # still the library's filter
    assert ns["err"]["rms_mm"] != pytest.approx(base["err"]["rms_mm"], abs=1e-6)   # the final error moved
    if name in ("ACCEL_STD_MM_S2", "GATE_MIN_MM"):
        # a filter that trusts its model (or a tight gate without the mm floor) rejects the stop
        assert ns["rejected"] and ns["err"]["rms_mm"] > 5 * base["err"]["rms_mm"]


# ------------------------------------------------------------------------------------------ notebook 6
# fewer frames and one repeat: the test checks the steps, not the timings
SHORT_06 = [(r"^N_FRAMES = 30", "N_FRAMES = 6"), (r"^REPEATS = 3", "REPEATS = 1")]


@pytest.fixture(scope="module")
def default06():
    return run(NB06, SHORT_06)


def test_walkthrough_06_calls_the_library_in_its_cells():
    text = "\n".join(walkthrough_cells(NB06))
    assert not [c for c in CALLS_06 if c not in text]
    assert re.search(r"^BINS = 2 ", text, flags=re.M) and re.search(r"^N_FRAMES = 30 ", text, flags=re.M)


def test_walkthrough_06_steps_give_the_library_s_answers(default06):
    from needleloc.locate import STAGE_NAMES, locate
    from needleloc.pipeline import bin_times, pack_bins
    from needleloc.reference import table3_stages_ms

    ns = default06
    assert len(ns["frames"]) == 6 and list(ns["stage_ms"]) == list(STAGE_NAMES)
    # every frame run stage by stage gives locate's answer
    for r, img in zip(ns["results"], ns["frames"]):
        ref = locate(img, pixel_mm=ns["PIXEL_MM"])
        assert r.ctx["result"].found == ref.found and np.array_equal(r.ctx["result"].tip, ref.tip)
    assert ns["total_ms"] == pytest.approx(sum(ns["stage_ms"].values()))
    times = [ns["stage_ms"][n] for n in STAGE_NAMES]
    assert ns["bins"] == pack_bins(times, 2) and ns["bin_ms"] == bin_times(times, ns["bins"])
    assert ns["ideal_speedup"] == pytest.approx(sum(times) / max(ns["bin_ms"]))
    t3 = [m for m, _ in table3_stages_ms().values()]
    assert ns["t3_bins"] == bin_times(t3, pack_bins(t3, 2))
    # the bench ran the cell's bins, and the pipelines gave the sequential answers
    assert ns["bench"].bins == ns["bins"] and ns["result"]["results_identical"]
    assert set(ns["timing"]["runs"]) == {"sequential", "pipeline (threads)", "pipeline (processes)"}


def test_walkthrough_06_more_bins_change_the_packing_and_the_bench(default06):
    base = default06
    ns = run(NB06, SHORT_06 + [(r"^BINS = 2 ", "BINS = 3 ")])
    assert ns["BINS"] == 3 and len(ns["bins"]) == 3 and len(ns["bench"].bins) == 3
    # the packing of the run's own stage times (re-measured in each run, so the two runs' times
    # are not compared: on a loaded machine they differ by more than any margin): three bins
    # are packed optimally and their slowest is no slower than two bins' of the same times
    from needleloc.locate import STAGE_NAMES
    from needleloc.pipeline import bin_times, pack_bins

    times = [ns["stage_ms"][n] for n in STAGE_NAMES]
    assert ns["bins"] == pack_bins(times, 3) and ns["bin_ms"] == bin_times(times, ns["bins"])
    assert max(ns["bin_ms"]) <= max(bin_times(times, pack_bins(times, 2)))
    assert ns["t3_bins"] != base["t3_bins"] and len(ns["t3_bins"]) == 3
    assert ns["result"]["ideal_speedup"] != base["result"]["ideal_speedup"]
