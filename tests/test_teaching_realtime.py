"""Teaching modules of notebooks 5 and 6 (coursework.tracking and .realtime).

Render callbacks and figures are called without a kernel, every explorer is
driven by setting a control's value, and every checker is given the right
answer, typical wrong ones and None. Reference values come from hand
calculations or from the published numbers (README, module docstrings, the
source), not from the code under test. No test asserts a timing.
"""

import math

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest

from needleloc.pipeline import RunStats
from coursework import realtime as rt
from coursework import tracking as tr
from needleloc.reference import source_figures


def _titles(fig):
    return [ax.get_title() for ax in fig.axes]


def _suptitle(fig):
    return fig._suptitle.get_text() if fig._suptitle is not None else ""


def _changes(ex, **values):
    sig, calls = ex.last_signature, ex.calls
    ex.set(**values)
    assert ex.calls > calls
    assert ex.last_signature != sig


# ============================================================================ notebook 5
def test_sample_sequence_matches_truth_file():
    seq = tr.sample_sequence()
    assert len(seq["images"]) == 60 and seq["images"][0].shape == (480, 640)
    assert seq["fps"] == 30.0 and seq["pixel_mm"] == 0.06 and seq["angle_deg"] == 35.0
    assert not seq["needle"][:3].any() and seq["needle"][3:].all()
    assert list(np.flatnonzero(seq["needle"] & ~seq["visible"])) == [22, 23, 24, 25]
    fig = tr.fig_sequence_frames((0, 30))
    assert len(fig.axes) == 2 and "#30" in fig.axes[1].get_title()
    with pytest.raises(ValueError):
        tr.fig_sequence_frames((0, 60))


def test_fig13_finds_the_35_degree_needle():
    fig = tr.fig13_sequence_angle(k=30)
    assert len(fig.axes) == 5 and "Fig. 13" in _suptitle(fig)
    t = _titles(fig)
    assert t[0] == "(a) frame #0" and t[1] == "(b) frame #30"
    angle = float(t[4].split("angle")[1].split("deg")[0])
    assert abs(angle - 35.0) < 1.0                       # truth.json: 35 deg
    theta = float(t[3].split("=")[1].split("deg")[0])
    assert abs(theta - (angle + 90.0)) < 0.01            # corrected eq. 19: theta = angle + 90
    with pytest.raises(ValueError):
        tr.fig13_sequence_angle(k=60)


def test_render_difference_and_its_explorer():
    fig = tr.render_difference(30, "positive")
    assert len([a for a in fig.axes if a.images]) == 2
    s = _suptitle(fig)
    angle = float(s.split("PCA angle")[1].split("deg")[0])
    assert abs(angle - 35.0) < 3.0 and "1 pair(s)" in s
    with pytest.raises(ValueError):
        tr.render_difference(0)
    ex = tr.make_difference_explorer()
    _changes(ex, k=10)
    _changes(ex, part="abs")


def test_eq18_19_table_against_hand_values():
    df = tr.eq18_19_table((30, 45, 135, 150))
    # printed form in a y-up frame: 180 - a (a < 90) or 360 - a (a > 90); right: a + 90
    assert df.printed_theta_deg.tolist() == [150.0, 135.0, 225.0, 210.0]
    assert df.gabor_theta_deg.tolist() == [120.0, 135.0, 225.0, 240.0]
    assert df.printed_error_deg.tolist() == [30.0, 0.0, 0.0, -30.0]


def test_kalman_matrices_are_eq34_with_the_2x4_h():
    F, H = tr.kalman_matrices(0.2)
    assert F.values.tolist() == [[1, 0, 0.2, 0], [0, 1, 0, 0.2], [0, 0, 1, 0], [0, 0, 0, 1]]
    assert H.shape == (2, 4) and H.values.tolist() == [[1, 0, 0, 0], [0, 1, 0, 0]]


def test_tracking_sample_sequence_matches_readme():
    t = tr.track_sample(1, "difference")
    assert len(t["records"]) == 60 and t["fps"] == 30.0
    assert t["errors"]["filtered_rms_mm"] == pytest.approx(0.37, abs=0.02)   # README: 0.37 mm
    assert t["errors"]["n_needle"] == 57
    t6 = tr.track_sample(6)
    assert list(t6["index"]) == list(range(0, 60, 6)) and t6["fps"] == pytest.approx(5.0)
    df = tr.tracking_table(((6, "difference"),))
    assert df.dt_s.iloc[0] == pytest.approx(0.2) and df.frames.iloc[0] == 10
    with pytest.raises(ValueError):
        tr.track_sample(0)
    with pytest.raises(ValueError):
        tr.track_sample(1, "magic")


def test_fig22_tracking():
    fig = tr.fig22_tracking(step=6)
    assert len(fig.axes) == 2 and "Fig. 22" in _suptitle(fig) and "0.2 s" in _suptitle(fig)
    img_ax, err_ax = fig.axes
    labels = [l.get_label() for l in img_ax.get_lines()]
    assert labels == ["true tip", "measured", "Kalman"]
    y = err_ax.get_lines()[1].get_ydata()
    assert np.nanmax(y) < 2.0                            # mm: tracked, not lost


def test_refilter_constant_velocity_is_exact():
    # noise-free measurements on a straight constant-velocity track: the filter converges to it
    z = [np.array([10.0 + 2.0 * k, 20.0 + 1.0 * k]) for k in range(40)]
    f = tr.refilter(z, 30.0, accel_std_mm_s2=10.0, measurement_noise_mm=0.1)
    assert np.allclose(f[-1], z[-1], atol=0.05)
    f2 = tr.refilter([None, None] + z[:5], 30.0)
    assert np.isnan(f2[:2]).all() and np.isfinite(f2[2:]).all()


def test_render_kalman_lag_and_explorer():
    rms = lambda fig: float(fig.axes[0].get_title().split("RMS")[1].split("mm")[0])  # noqa: E731
    default = rms(tr.render_kalman())
    assert default == pytest.approx(0.38, abs=0.03)      # the tracker's Q and R along the shaft
    assert rms(tr.render_kalman(3.0, 2.0)) > 2 * default  # small q/r: lags behind the stop
    with pytest.raises(ValueError):
        tr.render_kalman(0.0, 0.5)
    ex = tr.make_kalman_explorer()
    _changes(ex, accel_std_mm_s2=1000.0)
    _changes(ex, measurement_noise_mm=0.1)


def test_simulation_errors_compare_the_same_frames():
    """Notebook 05: the run's Kalman RMS (0.535 mm) is above the raw one (0.362 mm) only because it
    includes the misaligned, prediction-only frames; on the frames with a measurement it is lower."""
    res = tr.run_simulation()
    t = tr.simulation_errors(res)
    assert list(t.index) == ["raw measurement", "Kalman", "Kalman, prediction only", "Kalman, all"]
    n = t["n"]
    assert n["raw measurement"] == n["Kalman"] == int(np.isfinite(res.raw_error_mm).sum())
    assert n["Kalman"] + n["Kalman, prediction only"] == n["Kalman, all"] == res.n_frames
    assert n["Kalman, prediction only"] == int(res.misaligned.sum())
    rms = t["rms_mm"]
    assert rms["raw measurement"] == pytest.approx(res.raw_rms_error_mm)
    assert rms["Kalman, all"] == pytest.approx(res.rms_error_mm)
    assert rms["Kalman"] < 0.8 * rms["raw measurement"] < rms["Kalman, all"] < rms["Kalman, prediction only"]


def test_simulation_figures():
    res = tr.run_simulation()
    assert res.n_frames == 222 and res.mesh.shape == (11, 24)      # 11.1 s / 50 ms, Fig. 23 mesh
    assert tr.run_simulation() is res                              # cached
    fig = tr.fig23_snapshots(res)
    assert len([a for a in fig.axes if a.get_visible()]) == 6 and "Fig. 23" in _suptitle(fig)
    t = _titles(fig)
    assert "MISALIGNED" in t[2] and "#36" in t[2]                  # 1.8 s is in (1.6, 2.2)
    assert "MISALIGNED" not in t[3] and "retraction" in t[4]       # 6.75 s > 11.1 / 2
    fig = tr.fig24_error(res)
    assert len(fig.axes) == 1 and "Fig. 24" in _suptitle(fig)
    texts = [x.get_text() for x in fig.axes[0].texts]
    assert texts == [f"#{k}" for k in tr.FIG23_FRAMES]
    fig = tr.fig25_mesh(tr.run_simulation((7, 7)), frames=(20, 60))
    assert len(fig.axes) == 2 and "7 x 7" in _suptitle(fig)
    circles = [ln for ln in fig.axes[0].get_lines() if ln.get_marker() == "o"]
    assert len(circles) == 1 and len(circles[0].get_xdata()) == 49  # the nodes, as circles
    with pytest.raises(ValueError):
        tr.fig23_snapshots(res, frames=())
    with pytest.raises(ValueError):
        tr.render_mesh_frame(222)


def test_mesh_animation_and_explorer():
    anim = tr.mesh_animation(frames=[0, 100])
    html = anim.to_jshtml()
    assert "<img" in html or "data:image/png" in html
    ex = tr.make_mesh_explorer(frame=36)
    _changes(ex, frame=100)
    _changes(ex, magnify=3.0)


def test_qr_study_depends_on_the_ratio_only():
    df = tr.small_qr_study(runs=1, q_values=(3.0, 30.0), r_values=(0.1, 1.0))
    t = tr.qr_pivot(df)
    assert t.shape == (2, 2)
    # q/r = 30 twice: (3, 0.1) and (30, 1.0) give the same error (full study: 0.298 and 0.298)
    assert t.loc[3.0, 0.1] == pytest.approx(t.loc[30.0, 1.0], rel=0.03)
    assert t.loc[3.0, 1.0] > 3 * t.loc[30.0, 1.0]        # q/r = 3 lags badly (full: 2.19 mm)
    fig = tr.fig_qr_study(df)
    assert len(fig.axes) >= 2 and fig.axes[1].get_xscale() == "log"
    full = tr.full_qr_frame()
    assert full.values.min() == 0.239 and full.loc[30.0, 0.5] == 0.239   # published best
    assert full.loc[10.0, 1.0] == 0.748
    with pytest.raises(ValueError):
        tr.small_qr_study(runs=0)


def test_check_5_1_predict_step():
    x = [102.0, 49.0, 20.0, -10.0]                       # x + dt v, dt = 0.1
    P = np.array([[6.0, 0, 10, 0], [0, 6, 0, 10], [10, 0, 102, 0], [0, 10, 0, 102]])
    assert tr.check_5_1((x, P)).ok
    assert tr.check_5_1({"x": x, "P": P.tolist()}).ok
    c = tr.check_5_1(None)
    assert not c.ok and "no answer" in c.message
    F = np.eye(4)
    F[0, 2] = F[1, 3] = 0.1
    P0 = np.diag([4.0, 4, 100, 100])
    Q = np.diag([1.0, 1, 2, 2])
    c = tr.check_5_1((x, F @ P0 @ F.T))
    assert not c.ok and "lacks Q" in c.message
    c = tr.check_5_1((x, P0 + Q))
    assert not c.ok and "ignores F" in c.message
    c = tr.check_5_1((x, np.diag(np.diag(P))))
    assert not c.ok and "not diagonal" in c.message
    c = tr.check_5_1(([100.0, 50, 20, -10], P))
    assert not c.ok and "equals x" in c.message
    c = tr.check_5_1(([120.0, 40, 20, -10], P))
    assert not c.ok and "dt" in c.message
    assert not tr.check_5_1((x, [[1, 2]])).ok
    assert not tr.check_5_1("abc").ok


def test_check_5_1_predict_function_against_the_library():
    assert tr.check_5_1(lambda x, P, F, Q: (F @ x, F @ P @ F.T + Q)).ok
    assert len(tr.ex5_1_inputs()) == 5
    c = tr.check_5_1(lambda x, P, F, Q: (F @ x, F @ P @ F.T))
    assert not c.ok and "lacks Q" in c.message and "EX5_1" in c.message

    def diagonal_formulas(x, P, F, Q):        # right for EX5_1 only
        dt, p, q = F[0, 2], np.diag(P), np.diag(Q)
        Pn = np.zeros((4, 4))
        for i in (0, 1):
            Pn[i, i] = p[i] + dt * dt * p[i + 2] + q[i]
            Pn[i, i + 2] = Pn[i + 2, i] = dt * p[i + 2]
            Pn[i + 2, i + 2] = p[i + 2] + q[i + 2]
        return F @ x, Pn

    c = tr.check_5_1(diagonal_formulas)
    assert not c.ok and "not on input 1" in c.message and "diagonal" in c.message
    c = tr.check_5_1(lambda x, P, F, Q: 1 / 0)
    assert not c.ok and "ZeroDivisionError" in c.message
    assert "pair" in tr.check_5_1(lambda x, P, F, Q: F @ x).message
    assert "no answer" in tr.check_5_1(None).message


def test_check_5_2_measures_q_with_the_tracker():
    ref = tr.ex5_2_reference()
    assert tr.EX5_2_Q == (100.0, 3.0)
    assert 0.3 < ref[0] < 0.45 and ref[1] > ref[0] + 0.1        # a small Q lags
    assert tr.check_5_2(ref).ok and tr.check_5_2(list(ref)).ok
    assert "swapped" in tr.check_5_2(ref[::-1]).message
    assert "px" in tr.check_5_2((ref[0] / 0.06, ref[1] / 0.06)).message
    raw = [tr._ex5_2_run(q)["raw_rms_mm"] for q in tr.EX5_2_Q]
    assert "raw" in tr.check_5_2(raw).message
    assert not tr.check_5_2((0.1, 0.1)).ok and not tr.check_5_2(0.37).ok
    assert "no answer" in tr.check_5_2(None).message


def test_check_5_3_eigenvector_angle():
    # 0.5 atan2(2 * 150, 300 - 120) = 0.5 * 59.036 deg
    assert tr.check_5_3(29.52).ok
    for wrong, word in ((150.48, "flipped the sign of y"), (119.52, "90 deg off"),
                        (209.52, "theta_m + pi"), (0.5152, "radians"), (59.04, "factor 1/2"),
                        (-150.48, "mod 180"), (10.0, "not the major axis")):
        c = tr.check_5_3(wrong)
        assert not c.ok and word in c.message, (wrong, c.message)
    assert "no answer" in tr.check_5_3(None).message
    assert not tr.check_5_3("thirty").ok and not tr.check_5_3(math.nan).ok


# ============================================================================ notebook 6
def test_table3_and_its_bins():
    df = rt.table3_frame()
    assert len(df) == 12 and df.attrs["total_ms"] == pytest.approx(30.23)
    # hand sums of Table 3: P1 = 2.51 + 0.92 + 7.43, P2 = 0.42 + 1.98 + 0.10 + 3.99, ...
    assert df.attrs["source_bin_ms"] == {"P1": 10.86, "P2": 6.49, "P3": 7.56, "P4": 5.32}
    assert max(df.attrs["packed_bin_ms"].values()) == pytest.approx(10.86)
    assert sum(df.attrs["packed_bin_ms"].values()) == pytest.approx(30.23)
    two = rt.table3_frame(k=2)
    assert sorted(set(two.packed_bin)) == ["B1", "B2"]


def test_schedules_against_the_flow_shop_formula():
    T = 1.0
    for k in (1, 2, 4):
        for n in (1, 3, 4, 7):
            s = rt.pipeline_schedule([T / k] * k, n)
            assert rt.makespan_ms(s) == pytest.approx((k + n - 1) * T / k)   # 4, 4: 1.75 T
            assert rt.makespan_ms(rt.sequential_schedule([T / k] * k, n)) == pytest.approx(n * T)
    s = rt.pipeline_schedule([1.0, 2.0, 1.0], 3)
    assert rt.makespan_ms(s) == pytest.approx(4.0 + 2 * 2.0)          # sum + (n - 1) max
    assert len(s) == 9 and set(s.columns) == {"frame", "bin", "core", "start_ms", "end_ms"}
    # precedence: bin b of frame n after bin b-1 of frame n and bin b of frame n-1
    e = {(r.frame, r.bin): r for r in s.itertuples()}
    for (f, b), r in e.items():
        if b > 0:
            assert r.start_ms >= e[(f, b - 1)].end_ms - 1e-12
        if f > 0:
            assert r.start_ms >= e[(f - 1, b)].end_ms - 1e-12
    one = rt.pipeline_schedule([0.25] * 4, 4, cores=1)
    assert rt.makespan_ms(one) == pytest.approx(4.0)                  # one core: sequential
    two = rt.pipeline_schedule([0.25] * 4, 4, cores=2)
    assert 2.0 - 1e-9 <= rt.makespan_ms(two) <= 4.0 and two.core.max() == 1
    for bad in (dict(bin_ms=[]), dict(bin_ms=[1.0, -1.0]), dict(bin_ms=[1.0], n_frames=0),
                dict(bin_ms=[1.0], cores=0)):
        with pytest.raises(ValueError):
            rt.pipeline_schedule(**bad)


def test_fig26_gantt_is_the_source_best_case():
    fig = rt.fig26_gantt()
    assert "Fig. 26" in _suptitle(fig)
    a, b = _titles(fig)
    assert "4 frames in 4 T" in a and "4 frames in 1.75 T" in b and "56.2 % less" in b
    assert len(fig.axes[1].patches) == 16                         # 4 bins x 4 frames
    with pytest.raises(ValueError):
        rt.fig26_gantt(unit="s")


def test_render_gantt_and_explorer():
    fig = rt.render_gantt(k=4, n_frames=4, cores=8)
    s = _suptitle(fig)
    assert "10.86" in s and "ideal T/max bin = 2.78" in s            # 30.23 / 10.86
    fig = rt.render_gantt(k=4, n_frames=4, cores=2)
    assert "speed-up 2.00" in _suptitle(fig)                         # bounded by 2 cores
    fig = rt.render_gantt(k=2, stage_ms={"a": 2.0, "b": 9.0, "c": 1.0, "d": 8.0})
    assert "bins of 11.00, 9.00 ms" in _suptitle(fig)               # 2+9 | 1+8
    ex = rt.make_gantt_explorer()
    _changes(ex, k=2)
    _changes(ex, n_frames=8)
    _changes(ex, cores=1)


def test_ideal_speedups():
    df = rt.ideal_speedups(ks=(1, 4), cores=2)
    assert df.speedup.tolist() == pytest.approx([1.0, 30.23 / 10.86])
    assert df.speedup_on_cores.tolist() == pytest.approx([1.0, 2.0])
    assert rt.ideal_speedups([1.0, 1.0, 1.0, 1.0], ks=(4,)).speedup.iloc[0] == pytest.approx(4.0)


def test_measure_stages_and_tiny_runs_are_correct():
    frames = rt.sample_frames(n=3)
    assert len(frames) == 3 and frames[0].shape == (480, 640)
    df = rt.measure_stages(frames, warmup=0)
    from needleloc.locate import STAGE_NAMES

    assert STAGE_NAMES == ("prepare", "candidates", "gabor", "ransac", "tip", "score")
    assert df.stage.tolist() == list(STAGE_NAMES)
    # every stage says which Table 3 rows it covers; the two of the toolkit's own say "ours"
    rows = dict(zip(df.stage, df.table3_rows))
    assert set(rt.STAGE_TABLE3_ROWS) == set(STAGE_NAMES) and all(rows.values())
    assert "image read" in rows["prepare"] and "quadrant" in rows["candidates"]
    assert "RANSAC" in rows["ransac"] and "tip" in rows["tip"] and "ours" in rows["score"]
    assert (df["n"] == 3).all() and (df.mean_ms >= 0).all()
    assert all(r.ok for r in df.attrs["results"])
    timing = rt.time_runs(frames, k=2, repeats=1)
    assert timing["identical"] and len(timing["bins"]) == 2
    assert set(timing["runs"]) == {"sequential", "pipeline (threads)", "pipeline (processes)"}
    assert all(len(v) == 1 and v[0].frames == 3 for v in timing["runs"].values())
    with pytest.raises(ValueError):
        rt.time_runs(frames, backends=("gpu",))
    with pytest.raises(ValueError):
        rt.sample_frames(n=10, start=55)


def _stats(intervals, latency):
    n = len(intervals)
    wall = float(sum(intervals))
    steady = float(np.mean(intervals[2:])) if n > 3 else wall / n
    return RunStats(frames=n, wall_ms=wall, ms_per_frame=wall / n, steady_ms=steady,
                    throughput_fps=1e3 / steady, intervals_ms=list(intervals),
                    latency_ms=list(latency))


def test_runs_table_and_fig28_from_given_times():
    seq = _stats([20.0] * 6, [20.0] * 6)
    pipe = _stats([30.0, 10.0, 10.0, 10.0, 10.0, 10.0], [30.0] * 6)
    timing = dict(bins=[["a"], ["b"]], bin_ms=[10.0, 10.0], ideal_speedup=2.0,
                  runs={"sequential": [seq], "pipeline (processes)": [pipe]}, identical=True)
    t = rt.runs_table(timing)
    assert t.loc["sequential", "speedup"] == 1.0
    assert t.loc["pipeline (processes)", "ms_per_frame"] == 10.0
    assert t.loc["pipeline (processes)", "speedup"] == 2.0
    s = source_figures()
    assert t.iloc[-1]["speedup"] == pytest.approx(s["frame_sequential_ms"] / s["frame_bin_packed_ms"])
    fig = rt.fig28_histogram(timing)
    assert "Fig. 28" in _suptitle(fig)
    legend = [x.get_text() for x in fig.axes[0].get_legend().get_texts()]
    assert legend[0].startswith("sequential: 20.00 +- 0.00 ms")
    assert legend[1].startswith("pipeline (processes): 10.00 +- 0.00 ms")   # first k=2 left out


def test_check_6_1_two_bins():
    assert rt.check_6_1(16).ok and rt.check_6_1(16.0).ok            # 2+9+1 | 8+3+5
    for wrong, word in ((14, "T/2"), (28, "whole frame"), (17, "cut after stage 2"),
                        (20, "cut after stage 4"), (10, "impossible"), (18, "not the slower bin")):
        c = rt.check_6_1(wrong)
        assert not c.ok and word in c.message, (wrong, c.message)
    assert "not the bins" in rt.check_6_1([[0, 1, 2], [3, 4, 5]]).message
    assert not rt.check_6_1(None).ok and not rt.check_6_1("x").ok


def test_check_6_1_split_function_against_pack_bins():
    def best(t):
        return min(max(sum(t[:c]), sum(t[c:])) for c in range(1, len(t)))

    assert rt.check_6_1(best).ok
    assert len(rt.ex6_1_inputs()) == 5
    c = rt.check_6_1(lambda t: sum(t) / 2)
    assert not c.ok and "EX6_1_TIMES" in c.message and "T/2" in c.message

    def right_for_ex1_only(t):
        return 16.0 if list(t) == list(rt.EX6_1_TIMES) else sum(t)

    c = rt.check_6_1(right_for_ex1_only)
    assert not c.ok and "not on input 1" in c.message
    c = rt.check_6_1(lambda t: [t[:3], t[3:]])
    assert not c.ok and "not the bins" in c.message
    c = rt.check_6_1(lambda t: 1 / 0)
    assert not c.ok and "ZeroDivisionError" in c.message


@pytest.fixture(scope="module")
def bench3():
    from needleloc.pipeline import LocalizerStages, benchmark

    frames = rt.sample_frames(n=4)
    return benchmark(frames, stages=LocalizerStages(0.06), bins=3, repeat=1,
                     backends=("process", "thread"), ceiling=False)


def test_check_6_2_reads_the_bench(bench3):
    d = bench3.to_dict()
    sp, st = d["speedup"], d["speedup_threads"]
    c = rt.check_6_2((bench3, sp, st))
    assert c.ok and "processes" in c.message and "3 bins" in c.message
    if abs(sp - st) > 1e-6:
        assert "swapped" in rt.check_6_2((bench3, st, sp)).message
    assert "ideal" in rt.check_6_2((bench3, d["ideal_speedup"], st)).message
    assert "ms per frame" in rt.check_6_2((bench3, d["pipelined_ms"], st)).message
    assert "read them" in rt.check_6_2((bench3, sp + 1.0, st)).message
    assert "no answer" in rt.check_6_2(None).message
    assert not rt.check_6_2((sp, st)).ok and not rt.check_6_2(("bench", sp, st)).ok


def test_ex6_3_options_are_of_similar_length():
    n = [len(v) for v in rt.EX6_3_CHOICES.values()]
    assert max(n) <= 1.15 * min(n)


def test_check_6_3_gil():
    assert rt.check_6_3("b").ok and rt.check_6_3("(B)").ok
    for wrong, word in (("a", "interpreter lock"), ("c", "microseconds"), ("d", "balanced")):
        c = rt.check_6_3(wrong)
        assert not c.ok and (word in c.message or "7.8" in c.message), (wrong, c.message)
    assert not rt.check_6_3(None).ok and not rt.check_6_3("z").ok


def test_explorer_output_is_a_display_bundle():
    from coursework import Explorer as BaseExplorer

    ex = rt.make_gantt_explorer(k=2)
    assert isinstance(ex, BaseExplorer) and ex.calls == 1
    (out,) = ex.output.outputs
    assert out["output_type"] == "display_data"
    import base64
    assert base64.b64decode(out["data"]["image/png"])[:8] == b"\x89PNG\r\n\x1a\n"
    ex.set(k=3)
    assert ex.output.outputs[0]["data"]["image/png"] != out["data"]["image/png"]
    from coursework import display_bundle

    assert "text/html" in display_bundle(rt.table3_frame())["data"]
