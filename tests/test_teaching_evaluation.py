"""coursework.evaluation (notebook 7): callbacks, figures, explorer and checkers, without a kernel."""

import math

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

from coursework import evaluation as ev  # noqa: E402
from needleloc.reference import source_figures  # noqa: E402


# ----------------------------------------------------------------------------- the source's figures
def test_source_figures_come_from_the_data_file():
    # the thesis' numbers themselves are pinned in tests/test_thesis_reference.py
    assert ev.SOURCE == source_figures()


# ----------------------------------------------------------------------------- accuracy
def test_evaluate_samples_meets_its_targets():
    run = ev.evaluate_samples()
    m = run.report.metrics()
    # targets: at least 90 % of the 28 needles found, every no-needle image rejected, RMS angle
    # error under 0.5 deg and RMS tip error under 1 mm (the source: 2.29 deg, 1.17 mm)
    assert m["n_needle"] == 28 and m["n_detected"] >= 0.9 * m["n_needle"]
    assert (m["n_rejected"], m["n_no_needle"]) == (5, 5)
    assert m["angle_rms_deg"] < 0.5 and m["tip_rms_mm"] < 1.0
    assert len(run.results) == 33
    assert ev.evaluate_samples() is run          # cached


def test_comparison_table_rows_and_source_column():
    run = ev.evaluate_samples()
    tr = ev.track_sequence("difference")
    timing = {"mean_ms": 14.0, "n": 20, "source": "data/sequence"}
    bench = {"pipelined_ms": 9.0, "bins": [{}, {}], "cores": 2, "speedup": 1.6}
    df = ev.comparison_table(run, tr, timing, bench)
    assert list(df.columns) == ["metric", "this toolkit", "source", "note"]
    src = dict(zip(df["metric"], df["source"]))
    ours = dict(zip(df["metric"], df["this toolkit"]))
    s = source_figures()
    assert src["RMS angle error (deg)"] == f"{s['angle_rms_deg']:.2f}"
    assert src["RMS tip error (mm)"] == f"{s['tip_rms_mm']:.2f}"
    assert src["locate, ms per frame (sequential)"] == f"{s['frame_sequential_ms']:.2f}"
    assert src["pipelined, ms per frame"] == f"{s['frame_bin_packed_ms']:.2f}"
    assert src["speed-up"] == f"{s['frame_sequential_ms'] / s['frame_bin_packed_ms']:.2f}" == "2.64"
    m = run.report.metrics()
    assert ours["detection (needle images)"] == f"{m['n_detected']}/{m['n_needle']}"
    assert ours["no-needle images rejected"] == "5/5"
    assert ours["pipelined, ms per frame"] == "9.0"
    # without timing and bench: the accuracy rows only
    assert len(ev.comparison_table(run, tr)) == 5


def test_worst_images_sorted_and_checked():
    w = ev.worst_images(k=3)
    assert len(w) == 3
    assert list(w["tip_error_mm"]) == sorted(w["tip_error_mm"], reverse=True)
    a = ev.worst_images(k=2, by="angle_error_deg")
    assert a["angle_error_deg"].iloc[0] >= a["angle_error_deg"].iloc[1]
    with pytest.raises(ValueError):
        ev.worst_images(by="score")


def test_error_and_overlay_figures():
    fig = ev.error_figure()
    axes = fig.get_axes()
    assert len(axes) == 2
    assert axes[0].get_title() == "Insertion angle error" and axes[1].get_title() == "Tip error"
    # one point per detected needle image, spread over the media's point series
    n_pts = sum(len(ln.get_xdata()) for ln in axes[1].get_lines() if ln.get_linestyle() == "None")
    assert n_pts == ev.evaluate_samples().report.metrics()["n_detected"] > 0
    names = list(ev.worst_images(k=2)["image"])
    fig = ev.overlay_figure(names, title="worst")
    shown = [ax for ax in fig.get_axes() if ax.get_images()]
    assert len(shown) == 2 and names[0] in shown[0].get_title()
    h, w, c = shown[0].get_images()[0].get_array().shape   # the 640 x 480 frame and its caption below
    assert w == 640 and h > 480 and c == 3
    with pytest.raises(ValueError):
        ev.overlay_figure(["nope.png"])
    with pytest.raises(ValueError):
        ev.overlay_figure([])


# ----------------------------------------------------------------------------- tracking
def test_track_sequence_difference_tracks_from_the_first_needle_frame():
    d = ev.track_sequence("difference")["errors"]
    tl = ev.track_sequence("locate")
    lo = tl["errors"]
    assert d["filtered_rms_mm"] < 0.6                 # README: 0.41 mm
    assert lo["filtered_rms_mm"] is not None and lo["n_filtered"] + lo["n_without_estimate"] == lo["n_needle"]
    # the single-frame localizer misses the first needle frames (a shaft of a few mm), the
    # difference to the needle-free first frame does not
    assert d["n_without_estimate"] == 0 < lo["n_without_estimate"]
    first = int(np.flatnonzero(tl["seq"]["needle"])[0])
    assert tl["records"][first].tip is None
    with pytest.raises(ValueError):
        ev.track_sequence("kalman")


def test_tracking_figure_has_both_measures():
    fig = ev.tracking_figure([ev.track_sequence("difference"), ev.track_sequence("locate")])
    ax = fig.get_axes()[0]
    labels = [ln.get_label() for ln in ax.get_lines()]
    assert any(lab.startswith("difference: filtered") for lab in labels)
    assert any(lab.startswith("locate: measured") for lab in labels)
    assert ax.get_yscale() == "log"


def test_time_locate_small():
    t = ev.time_locate(2)
    assert t["n"] == 2 and 0 < t["min_ms"] <= t["median_ms"] and t["source"] == "data/sequence"
    for bad in (dict(n_frames=0), dict(repeat=0), dict(source="video")):
        with pytest.raises(ValueError):
            ev.time_locate(**{"n_frames": 1, **bad})


# ----------------------------------------------------------------------------- stress tests
def test_stress_case_easy_and_hard():
    s, r, e = ev.stress_case(contrast=3.0, angle_deg=40.0, seed=0)
    assert e["found"] and e["correct"] and e["tip_error_mm"] < 1.0
    # a 2 mm shaft in dense speckle is not found (too little line to stand out)
    s, r, e = ev.stress_case(shaft_mm=2.0, seed=0)
    assert not e["found"] and e["tip_error_mm"] is None
    # shaft length is measured from the image border: tip = entry + L/0.06 px along the angle
    s, _, _ = ev.stress_case(shaft_mm=12.0, angle_deg=30.0, seed=0)
    assert math.isclose(np.hypot(*(s.truth.tip - s.truth.entry)) * 0.06, 12.0, rel_tol=1e-6)
    with pytest.raises(ValueError):
        ev.stress_case(shaft_mm=100.0)
    s, r, e = ev.stress_case(needle=False, seed=0)
    assert not e["found"] and e["correct"]


def test_stress_sweep_and_figures():
    df = ev.stress_sweep("shaft_mm", [2, 20], seeds=range(2))
    assert list(df["value"]) == [2.0, 20.0] and list(df["n"]) == [2, 2]
    assert df["found"].iloc[0] == 0.0 and df["found"].iloc[1] == 1.0
    assert np.isnan(df["median_tip_mm"].iloc[0])
    with pytest.raises(ValueError):
        ev.stress_sweep("noise", [1])
    with pytest.raises(ValueError):
        ev.stress_sweep("contrast", [1], seeds=[])
    fig = ev.stress_figure([df, df])
    assert len(fig.get_axes()) == 2 and fig.get_axes()[0].get_ylim()[1] > 1.0
    fig = ev.stress_overlays([("no needle", dict(needle=False, seed=0))])
    title = [ax for ax in fig.get_axes() if ax.get_images()][0].get_title()
    assert "rejected" in title
    with pytest.raises(ValueError):
        ev.stress_overlays([])


def test_describe_sweeps_from_given_results():
    import pandas as pd

    def sweep(param, values, found, correct, worst):
        return pd.DataFrame(dict(param=param, value=values, n=4, found=found, correct=correct,
                                 median_tip_mm=worst, worst_tip_mm=worst))

    text = ev.describe_sweeps([
        sweep("shaft_mm", [8.0, 2.0, 4.0, 6.0], [1.0, 0.0, 0.5, 1.0], [1.0, 0.0, 0.5, 1.0],
              [0.5, np.nan, 3.0, 0.4]),
        sweep("angle_deg", [3.0, 5.0], [1.0, 1.0], [1.0, 1.0], [0.2, 0.3]),
        sweep("contrast", [1.0, 2.0], [0.5, 1.0], [0.0, 0.75], [9.0, 0.5]),
    ]).splitlines()
    assert text[0] == ("shaft_mm: every frame found and right from 6 mm on; at 2 mm: 0% found, 0% right; "
                       "worst tip error 3.0 mm (at 4 mm)")
    assert text[1].startswith("angle_deg: every frame found and right at every value tried (3 deg and up)")
    assert text[2].startswith("contrast: not every frame is right at any value tried (up to 2 x speckle)")
    assert "at 1 x speckle: 50% found, 0% right" in text[2]


def test_render_stress_and_explorer():
    fig = ev.render_stress(contrast=3.0, angle_deg=40.0, shaft_mm=20.0, seed=0)
    ax = fig.get_axes()[0]
    assert "contrast 3.00x" in ax.get_title() and "right" in ax.get_title()
    fig = ev.render_stress(contrast=3.0, angle_deg=40.0, shaft_mm=2.0, seed=0)
    assert "missed" in fig.get_axes()[0].get_title()
    ex = ev.make_stress_explorer()
    sig, calls = ex.last_signature, ex.calls
    ex.controls["shaft_mm"].value = 5.0
    assert ex.calls == calls + 1 and ex.last_signature != sig
    sig = ex.last_signature
    ex.controls["contrast"].value = 1.5
    assert ex.calls == calls + 2 and ex.last_signature != sig


# ----------------------------------------------------------------------------- comparison filters
def test_auc_by_hand():
    assert ev._auc(np.array([1.0, 2.0]), np.array([0.0])) == 1.0
    assert ev._auc(np.array([0.0]), np.array([1.0, 2.0])) == 0.0
    assert ev._auc(np.array([1.0]), np.array([1.0])) == 0.5          # ties count half
    assert ev._auc(np.array([1.0, 3.0]), np.array([2.0])) == 0.5


def test_filter_contrast_gabor_lights_up_less_than_frangi_and_variance():
    df = ev.filter_contrast("agar_R130_01.png").set_index("filter")
    assert len(df) == 6 and df["auc"].between(0, 1).all()
    g = df.loc["Gabor (eq. 12, |response|)"]
    assert g["bright_off"] < df.loc["Frangi", "bright_off"]
    assert g["bright_off"] < df.loc["variance map", "bright_off"]
    assert g["auc"] > df.loc["Frangi", "auc"] and g["auc"] > df.loc["variance map", "auc"]
    fig = ev.filter_figure("agar_R130_01.png")
    assert len(fig.get_axes()) == 6 and "Fig. 8" in fig._suptitle.get_text()
    with pytest.raises(ValueError):
        ev.filter_contrast("noneedle_agar_01.png")
    with pytest.raises(ValueError):
        ev.filter_contrast("missing.png")


# ----------------------------------------------------------------------------- checkers
def test_check_07_1():
    # sqrt(1.17^2 - 1^2) = sqrt(0.3689) = 0.6074 mm (by hand)
    assert ev.check_07_1(0.6074).ok and ev.check_07_1(0.61).ok
    c = ev.check_07_1(0.17)
    assert not c.ok and "quadrature" in c.message
    c = ev.check_07_1(1.536)
    assert not c.ok and "added" in c.message
    c = ev.check_07_1(1.17)
    assert not c.ok and "tracker" in c.message
    c = ev.check_07_1(0.3689)
    assert not c.ok and "variance" in c.message
    assert not ev.check_07_1(0.9).ok
    assert not ev.check_07_1("abc").ok
    c = ev.check_07_1(None)
    assert not c.ok and "no answer" in c.message


def test_check_07_2():
    # (sequential - bin-packed) / sequential = 62.07 % (by hand from the data file; errata E11)
    assert ev.check_07_2(62.07).ok and ev.check_07_2(62).ok
    c = ev.check_07_2(56)
    assert not c.ok and "1.75T" in c.message
    c = ev.check_07_2(0.6207)
    assert not c.ok and "percent" in c.message
    c = ev.check_07_2(2.64)
    assert not c.ok and "speed-up" in c.message
    c = ev.check_07_2(37.93)
    assert not c.ok and "left" in c.message
    c = ev.check_07_2(163.6)
    assert not c.ok and "pipelined time" in c.message
    assert not ev.check_07_2([62]).ok
    c = ev.check_07_2(None)
    assert not c.ok and "no answer" in c.message


def test_check_07_3():
    assert ev.check_07_3("B").ok and ev.check_07_3(" b ").ok
    c = ev.check_07_3("A")
    assert not c.ok and "gate" in c.message
    assert not ev.check_07_3("C").ok and "35 deg" in ev.check_07_3("C").message
    assert not ev.check_07_3("D").ok
    assert not ev.check_07_3("E").ok and not ev.check_07_3(2).ok
    c = ev.check_07_3(None)
    assert not c.ok and "no answer" in c.message


# ----------------------------------------------------------------------------- held out
def test_held_out_table_next_to_the_fit():
    from needleloc.score import load_model

    t = ev.held_out_table()
    meta = load_model().meta["per_set"]
    assert sorted(t.index) == sorted(meta)
    for s, row in t.iterrows():
        # the fitted columns are the separation the model file recorded when it was fitted
        assert (row["needles"], row["found (fitted)"], row["wrong line (fitted)"], row["no needle"],
                row["false (fitted)"]) == (meta[s]["needle"], meta[s]["found_right"], meta[s]["found_wrong"],
                                           meta[s]["no_needle"], meta[s]["false_found"])
        assert row["found (held out)"] + row["wrong line (held out)"] <= row["needles"]
    # what notebook 7 says of it (README: 0 of 22 fitted, 6 of 22 held out)
    hd = t.loc["hybrid/dev"]
    assert (hd["no needle"], hd["false (fitted)"], hd["false (held out)"]) == (22, 0, 6)


def test_check_07_4():
    assert ev.check_07_4(100 * 6 / 22).ok and ev.check_07_4(27.3).ok
    c = ev.check_07_4(0)
    assert not c.ok and "fitted on these very frames" in c.message
    c = ev.check_07_4(6 / 22)
    assert not c.ok and "fraction" in c.message
    c = ev.check_07_4(6)
    assert not c.ok and "number of frames" in c.message
    assert not ev.check_07_4(50).ok and not ev.check_07_4("many").ok
    c = ev.check_07_4(None)
    assert not c.ok and "no answer" in c.message
