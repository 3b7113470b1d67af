"""needleloc.pipeline: bin packing (exact vs brute force, Table 3), the threaded
pipeline (order, bounded queues, shutdown, errors, equality with the sequential
run, thread-local buffers), the timing summary, and the localizer's stages.

No test here measures speed: the benchmark is ``needleloc bench``.
"""

import itertools
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from needleloc import pipeline as pl
from needleloc.locate import localizer_stages
from needleloc._scratch import buffer
from needleloc.pipeline import (TABLE3_STAGES_MS, FrameResult, Pipeline, Stage, StageError, bin_times,
                                pack_bins, run_sequential, summarize, validate_bins)


# ----------------------------------------------------------------------------- pack_bins
def brute_force(times, k):
    """All partitions into min(k, n) non-empty contiguous bins -> (best max, best sumsq at that max)."""
    n = len(times)
    k = min(k, n)
    best = None
    for cuts in itertools.combinations(range(1, n), k - 1):
        edges = (0, *cuts, n)
        sums = [sum(times[a:b]) for a, b in zip(edges[:-1], edges[1:])]
        key = (max(sums), sum(s * s for s in sums))
        if best is None or key[0] < best[0] - 1e-9 or (abs(key[0] - best[0]) <= 1e-9 and key[1] < best[1]):
            best = key
    return best


@settings(max_examples=300, deadline=None)
@given(st.lists(st.integers(0, 1000), min_size=1, max_size=9), st.integers(1, 10))
def test_pack_bins_matches_brute_force(cents, k):
    times = [c / 100 for c in cents]            # ms with 2 decimals, like Table 3
    bins = pack_bins(times, k)
    assert validate_bins(bins, len(times)) == bins
    assert len(bins) == min(k, len(times))
    sums = bin_times(times, bins)
    bmax, bsq = brute_force(times, k)
    assert max(sums) == pytest.approx(bmax, abs=1e-9)
    assert sum(s * s for s in sums) == pytest.approx(bsq, abs=1e-6)


def test_pack_bins_table3_four_bins():
    names = list(TABLE3_STAGES_MS)
    t = [m for m, _ in TABLE3_STAGES_MS.values()]
    assert sum(t) == pytest.approx(30.23)        # the itemised stages (the table's overall row is larger)
    bins = pack_bins(t, 4)
    # By hand: "image read + gabor + median" = 2.51 + 0.92 + 7.43 = 10.86 ms. No 4-bin packing does
    # better: with the first median in bin 1 that bin is >= 10.86; starting bin 2 instead, bins 2-4
    # must hold median .. tip (26.80 ms), and median+otsu+tuning+morphology = 9.93 leaves
    # ransac .. tip (16.87 ms) for two bins, where ransac+gabor2+median2 = 11.55 and
    # median2+otsu2+tuning2+tip = 12.57 -- both above 10.86.
    assert max(bin_times(t, bins)) == pytest.approx(10.86)
    assert [[names[i] for i in b] for b in bins] == [
        ["image read", "gabor", "median"],
        ["otsu", "tuning", "morphology", "ransac", "gabor 2"],
        ["median 2"],
        ["otsu 2", "tuning 2", "tip"],
    ]
    assert bin_times(t, bins) == pytest.approx([10.86, 6.80, 7.25, 5.32])
    # the source's own packing (P1 read..median, P2 otsu..ransac, P3 gabor2+median2,
    # P4 otsu2..tip) has the same largest bin, but is less even
    src = [[0, 1, 2], [3, 4, 5, 6], [7, 8], [9, 10, 11]]
    assert bin_times(t, src) == pytest.approx([10.86, 6.49, 7.56, 5.32])
    assert max(bin_times(t, src)) == pytest.approx(max(bin_times(t, bins)))


def test_pack_bins_small_cases_and_errors():
    assert pack_bins([5.0], 3) == [[0]]
    assert pack_bins([1, 1, 1, 1], 2) == [[0, 1], [2, 3]]
    assert pack_bins([10, 1, 1, 1], 2) == [[0], [1, 2, 3]]
    assert pack_bins([1, 1, 1, 10], 2) == [[0, 1, 2], [3]]
    assert pack_bins([0, 0, 0], 2) == [[0], [1, 2]]      # ties: earliest cut
    for bad in ([], [1, -1], [1, float("nan")]):
        with pytest.raises(ValueError):
            pack_bins(bad, 2)
    with pytest.raises(ValueError):
        pack_bins([1, 2], 0)
    with pytest.raises(ValueError):
        validate_bins([[0, 2], [1]], 3)
    with pytest.raises(ValueError):
        validate_bins([[0], [], [1]], 2)
    with pytest.raises(ValueError):
        validate_bins([[0]], 2)


# ----------------------------------------------------------------------------- helpers
def delay_stage(name, key, f, rng_seed):
    """ctx[key] = f(ctx[...]) after a pseudo-random per-frame delay (0-4 ms)."""
    def fn(ctx):
        r = np.random.default_rng([rng_seed, ctx["index"]])
        time.sleep(float(r.uniform(0, 0.004)))
        ctx[key] = f(ctx)
    return Stage(name, fn)


def chain_stages():
    return [
        delay_stage("a", "a", lambda c: c["frame"] * 3, 1),
        delay_stage("b", "b", lambda c: c["a"] + 1, 2),
        delay_stage("c", "c", lambda c: c["b"] ** 2, 3),
        delay_stage("d", "result", lambda c: (c["index"], c["c"] - 7), 4),
    ]


# ----------------------------------------------------------------------------- order, equality
@pytest.mark.parametrize("bins", [[[0], [1], [2], [3]], [[0, 1], [2, 3]], [[0, 1, 2, 3]], 3])
def test_pipeline_order_with_random_delays(bins):
    frames = list(range(40))
    with Pipeline(chain_stages(), bins, queue_size=2) as p:
        res = list(p.map(frames))
    assert [r.index for r in res] == frames
    assert [r.value for r in res] == [(i, (3 * i + 1) ** 2 - 7) for i in frames]
    assert all(r.ok and list(r.stage_ms) == ["a", "b", "c", "d"] for r in res)
    assert all(r.latency_ms >= r.busy_ms * 0.999 for r in res)
    s = p.stats
    assert s.frames == 40 and len(s.intervals_ms) == 40 and len(s.latency_ms) == 40
    assert s.wall_ms == pytest.approx(sum(s.intervals_ms))


def test_sequential_equals_pipelined_on_images():
    import cv2

    rng = np.random.default_rng(5)
    frames = [rng.integers(0, 256, (120, 160), dtype=np.uint8) for _ in range(12)]
    stages = [
        Stage("blur", lambda c: c.__setitem__("b", cv2.GaussianBlur(c["frame"], (5, 5), 1.5))),
        Stage("median", lambda c: c.__setitem__("m", cv2.medianBlur(c["b"], 5))),
        Stage("otsu", lambda c: c.__setitem__("t", cv2.threshold(c["m"], 0, 255,
                                                                  cv2.THRESH_BINARY | cv2.THRESH_OTSU))),
        Stage("count", lambda c: c.__setitem__("result", (c["t"][0], int(np.count_nonzero(c["t"][1]))))),
    ]
    seq = list(run_sequential(frames, stages))
    with Pipeline(stages, [[0], [1, 2], [3]]) as p:
        par = list(p.map(frames))
    assert [r.value for r in seq] == [r.value for r in par]
    for a, b in zip(seq, par):
        np.testing.assert_array_equal(a.ctx["m"], b.ctx["m"])
    # reference for one frame straight from OpenCV, no runner
    m = cv2.medianBlur(cv2.GaussianBlur(frames[3], (5, 5), 1.5), 5)
    assert seq[3].value[1] == int(np.count_nonzero(cv2.threshold(m, 0, 255, cv2.THRESH_BINARY
                                                                 | cv2.THRESH_OTSU)[1]))


def test_bins_really_run_concurrently():
    """Frame 1 in bin 0 waits until frame 0 is inside bin 1: only possible with two live bins."""
    in_bin1 = threading.Event()
    seen = {}

    def s0(ctx):
        if ctx["index"] == 1:
            seen["overlap"] = in_bin1.wait(timeout=5)

    def s1(ctx):
        if ctx["index"] == 0:
            in_bin1.set()
            time.sleep(0.05)
        ctx["result"] = ctx["index"]

    with Pipeline([Stage("s0", s0), Stage("s1", s1)], [[0], [1]]) as p:
        assert [r.value for r in p.map(range(4))] == [0, 1, 2, 3]
    assert seen["overlap"] is True


# ----------------------------------------------------------------------------- bounded queues
@pytest.mark.parametrize("queue_size,bins", [(1, [[0], [1, 2]]), (2, [[0], [1], [2]]), (3, [[0, 1, 2]])])
def test_producer_bounded(queue_size, bins):
    state = {"pulled": 0, "consumed": 0, "max_ahead": 0}

    def frames():
        for i in range(30):
            state["max_ahead"] = max(state["max_ahead"], state["pulled"] - state["consumed"])
            state["pulled"] += 1
            yield i

    stages = [Stage(n, lambda c: c.__setitem__("result", c["frame"])) for n in "xyz"]
    with Pipeline(stages, bins, queue_size=queue_size) as p:
        assert p.max_in_flight == queue_size * len(bins)
        for r in p.map(frames()):
            time.sleep(0.005)                  # slow consumer: the producer runs ahead to the limit
            assert state["pulled"] - state["consumed"] <= p.max_in_flight
            state["consumed"] += 1
    # max_ahead is measured before a pull: in flight once that frame is taken = max_ahead + 1
    assert state["max_ahead"] + 1 == p.max_in_flight
    assert state["consumed"] == 30


# ----------------------------------------------------------------------------- shutdown
def _wait_threads(baseline, timeout=5.0):
    t_end = time.monotonic() + timeout
    while threading.active_count() > baseline and time.monotonic() < t_end:
        time.sleep(0.01)
    return threading.active_count()


def test_shutdown_consumer_stops_early():
    base = threading.active_count()
    stages = chain_stages()
    with Pipeline(stages, [[0], [1], [2, 3]], queue_size=2) as p:
        for r in p.map(itertools.count()):        # endless input
            if r.index == 5:
                break
    assert _wait_threads(base) == base
    # generator closed by hand, no context manager
    p2 = Pipeline(stages, 2)
    g = p2.map(itertools.count())
    assert next(g).index == 0
    g.close()
    assert _wait_threads(base) == base
    assert not any(th.name.startswith("pipeline-") for th in threading.enumerate())
    # the pipeline object can run again after close
    assert [r.index for r in p2.map(range(3))] == [0, 1, 2]
    assert _wait_threads(base) == base


def test_shutdown_while_a_stage_raises_everywhere():
    base = threading.active_count()

    def boom(ctx):
        raise RuntimeError("always")

    with Pipeline([Stage("ok", lambda c: None), Stage("boom", boom)], [[0], [1]],
                  on_error="record") as p:
        res = list(p.map(range(5)))
    assert all(isinstance(r.error, RuntimeError) and r.error_stage == "boom" for r in res)
    assert _wait_threads(base) == base
    # by default the first stage error ends the run, naming the stage, with the traceback
    with Pipeline([Stage("ok", lambda c: None), Stage("boom", boom)], [[0], [1]]) as p:
        with pytest.raises(StageError, match="stage 'boom' failed on frame 0") as ei:
            list(p.map(range(5)))
    assert ei.value.stage == "boom" and "always" in ei.value.traceback and "boom" in ei.value.traceback
    assert "thread pipeline-bin1" in ei.value.worker
    assert _wait_threads(base) == base


def test_input_iterator_error_reraised_after_earlier_frames():
    base = threading.active_count()

    def frames():
        yield 0
        yield 1
        raise KeyError("camera unplugged")

    got = []
    with Pipeline(chain_stages(), 2) as p:
        with pytest.raises(KeyError, match="camera unplugged"):
            for r in p.map(frames()):
                got.append(r.index)
    assert got == [0, 1]
    assert _wait_threads(base) == base


def test_one_map_at_a_time():
    p = Pipeline(chain_stages(), 2)
    g = p.map(range(100))
    next(g)
    with pytest.raises(RuntimeError, match="already running"):
        next(p.map(range(3)))
    g.close()
    p.close()


# ----------------------------------------------------------------------------- errors
def _error_stages():
    def bad(ctx):
        if ctx["index"] == 3:
            raise ValueError("frame 3 is broken")
        ctx["y"] = ctx["frame"] + 100

    return [Stage("x", lambda c: c.__setitem__("x", c["frame"])), Stage("bad", bad),
            Stage("z", lambda c: c.__setitem__("result", c["y"] * 2))]


@pytest.mark.parametrize("runner", ["sequential", "pipeline"])
def test_error_recorded_in_its_frame_only(runner):
    frames = range(8)
    if runner == "sequential":
        res = list(run_sequential(frames, _error_stages(), on_error="record"))
    else:
        with Pipeline(_error_stages(), [[0, 1], [2]], on_error="record") as p:
            res = list(p.map(frames))
    assert [r.index for r in res] == list(frames)
    r3 = res[3]
    assert isinstance(r3.error, ValueError) and r3.error_stage == "bad" and not r3.ok
    assert "frame 3 is broken" in r3.traceback
    assert "z" not in r3.stage_ms and r3.value is None and r3.ctx["x"] == 3   # later stages skipped
    for r in res:
        if r.index != 3:
            assert r.ok and r.value == (r.index + 100) * 2


@pytest.mark.parametrize("runner", ["sequential", "pipeline"])
def test_error_ends_the_run_after_the_frames_before_it(runner):
    got = []
    with pytest.raises(StageError) as ei:
        if runner == "sequential":
            for r in run_sequential(range(8), _error_stages()):
                got.append(r.value)
        else:
            with Pipeline(_error_stages(), [[0, 1], [2]]) as p:
                for r in p.map(range(8)):
                    got.append(r.value)
    assert got == [200, 202, 204]
    e = ei.value
    assert e.stage == "bad" and e.index == 3 and isinstance(e.error, ValueError)
    assert "frame 3 is broken" in e.traceback and "in bad" in e.traceback
    with pytest.raises(ValueError, match="on_error"):
        list(run_sequential(range(2), _error_stages(), on_error="skip"))


def test_done_flag_skips_remaining_stages():
    def first(ctx):
        if ctx["frame"] % 2:
            ctx["result"], ctx["done"] = "early", True

    stages = [Stage("first", first), Stage("second", lambda c: c.__setitem__("result", "full"))]
    for res in (list(run_sequential(range(4), stages)), Pipeline(stages, 2).run(range(4))):
        assert [r.value for r in res] == ["full", "early", "full", "early"]
        assert all(r.ok for r in res) and "second" not in res[1].stage_ms


# ----------------------------------------------------------------------------- thread-local buffers
def test_thread_local_buffers_detached_between_bins():
    """Bin 0 writes each frame into one per-thread scratch buffer; bin 1 reads it later.

    Without the copy at the bin boundary bin 1 would read a later frame's data
    (bin 0 has moved on and rewritten its buffer)."""
    def write(ctx):
        b = buffer("test_pipeline_tl", (64,), np.int64)
        b[:] = ctx["frame"]
        ctx["buf"] = b
        ctx.setdefault("_thread_local", set()).add("buf")

    def read(ctx):
        time.sleep(0.01)          # bin 0 runs ahead meanwhile
        ctx["result"] = int(ctx["buf"].min()), int(ctx["buf"].max())

    stages = [Stage("write", write), Stage("read", read)]
    with Pipeline(stages, [[0], [1]], queue_size=2) as p:
        res = list(p.map(range(10)))
    assert [r.value for r in res] == [(i, i) for i in range(10)]
    assert all(not r.ctx["_thread_local"] for r in res)
    # the hazard is real: the same thing without the copy gives wrong answers
    orig = pl.detach_thread_local
    try:
        pl.detach_thread_local = lambda ctx: None
        with Pipeline(stages, [[0], [1]], queue_size=2) as p:
            bad = list(p.map(range(10)))
    finally:
        pl.detach_thread_local = orig
    assert [r.value for r in bad] != [(i, i) for i in range(10)]


# ----------------------------------------------------------------------------- summary
def test_summarize_by_hand():
    rs = []
    for i, (t0, t1) in enumerate([(0.0, 0.010), (0.005, 0.020), (0.010, 0.030), (0.015, 0.045)]):
        rs.append(FrameResult(index=i, ctx={}, t_start=t0, t_done=t1, latency_ms=(t1 - t0) * 1e3))
    s = summarize(rs, t_begin=0.0, n_warmup=1)
    assert s.frames == 4
    assert s.wall_ms == pytest.approx(45.0)
    assert s.ms_per_frame == pytest.approx(11.25)
    assert s.intervals_ms == pytest.approx([10.0, 10.0, 10.0, 15.0])
    assert s.steady_ms == pytest.approx((45.0 - 20.0) / 2)        # outputs 1 -> 3
    assert s.throughput_fps == pytest.approx(1000 / 12.5)
    assert s.latency_ms == pytest.approx([10.0, 15.0, 20.0, 30.0])
    assert summarize([]).frames == 0


# ----------------------------------------------------------------------------- the localizer's stages
ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def _frames():
    from needleloc.io import read_image
    from needleloc.synth import needle_image

    seq = sorted((ROOT / "data" / "sequence").glob("*.png"))[::6]
    smp = sorted((ROOT / "data" / "samples").glob("*.png"))[::8]
    out = [read_image(p) for p in seq + smp]
    out += [needle_image((240, 320), a, rng=k).image for k, a in enumerate((25, 150))]
    out.append(np.full((64, 64), 9, np.uint8))          # constant: ends in the read stage
    return out


def _same(a, b):
    assert a.to_dict() == b.to_dict()
    for k in ("axis", "tip", "roi", "tip_mm"):
        x, y = getattr(a, k), getattr(b, k)
        assert (x is None) == (y is None) and (x is None or np.array_equal(x, y))
    assert a.score == b.score and a.theta_deg == b.theta_deg and set(a.timings_ms) == set(b.timings_ms)


def test_localizer_stages_names_and_args():
    from needleloc.locate import STAGE_NAMES
    from needleloc.settings import Hints

    stages = localizer_stages(0.06)
    assert [s.name for s in stages] == list(STAGE_NAMES) == ["prepare", "candidates", "gabor", "ransac",
                                                             "tip", "score"]
    with pytest.raises(TypeError):
        localizer_stages(nonsense=1)
    with pytest.raises(ValueError, match="entry"):
        localizer_stages(hints=Hints(entry="up"))
    with pytest.raises(ValueError, match="pixel_mm"):
        localizer_stages(-1.0)


@pytest.mark.parametrize("kw", [dict(pixel_mm=0.06), dict(entry="right")])
def test_stages_sequential_and_pipelined_equal_locate(kw):
    from needleloc.locate import locate, make_hints

    frames = _frames() + [np.full((480, 640), 30, np.uint8)]
    ref = [locate(f, **kw) for f in frames]
    assert sum(r.found for r in ref) >= 2 and not ref[-2].found       # both kinds are exercised
    skw = dict(pixel_mm=kw.get("pixel_mm"), hints=make_hints(entry=kw.get("entry")))
    stages = localizer_stages(**skw)
    seq = list(run_sequential(frames, stages))
    # 2 bins as the bench packs them, and one stage per bin: every frame's state crosses
    # threads at every boundary
    with Pipeline(stages, [[0, 1, 2], [3, 4, 5]]) as p:
        par2 = list(p.map(frames))
    with Pipeline(stages, [[i] for i in range(6)], queue_size=1) as p:
        par6 = list(p.map(frames))
    for r, a, b, c in zip(ref, seq, par2, par6):
        assert a.ok and b.ok and c.ok
        _same(r, a.value)
        _same(r, b.value)
        _same(r, c.value)
    assert "candidates" not in seq[-1].stage_ms                       # a blank frame: done after "prepare"


def test_a_context_handed_on_pickled_carries_what_the_later_stages_read():
    # ProcessPipeline pickles the frame context between bins: the later stages must give
    # locate's answer from what travels, and without intermediates the ridge maps, the input
    # image and the tip stage's strips stay behind
    import pickle

    from needleloc.locate import locate

    frame = _frames()[5]                                  # data/sequence frame 30
    ref = locate(frame, 0.06)
    assert ref.found
    stages = localizer_stages(0.06)
    sizes = []
    for cut in range(1, len(stages)):
        ctx = {"frame": frame, "index": 0}
        for st in stages[:cut]:
            st.fn(ctx)
        blob = pickle.dumps(ctx)
        sizes.append(len(blob))
        ctx = pickle.loads(blob)
        for st in stages[cut:]:
            st.fn(ctx)
        _same(ref, ctx["result"])
    # after the candidate search: the frame (image, fill, region; 3 x 0.3 MB at most) and
    # small things, not the 3 scales' ridge maps (~1 MB more)
    assert sizes[1] < 1.0e6, sizes
    # with intermediates everything travels, and arrives
    ctx = {"frame": frame, "index": 0}
    stages = localizer_stages(0.06, return_intermediates=True)
    for st in stages[:2]:
        st.fn(ctx)
    full = pickle.dumps(ctx)
    assert len(full) > sizes[1] + 0.5e6
    ctx = pickle.loads(full)
    for st in stages[2:]:
        st.fn(ctx)
    bank = ctx["result"].intermediates.hypotheses.bank
    assert bank[0].strength.size > 0 and ctx["result"].intermediates.tip.response.size > 0
    _same(ref, ctx["result"])


# ----------------------------------------------------------------------------- bench
def test_bench_pipeline_json(capsys):
    import json

    from needleloc import cli

    files = [str(p) for p in sorted((ROOT / "data" / "sequence").glob("*.png"))[20:26]]
    assert cli.main(["bench", *files, "--repeat", "1", "--bins", "3", "--json", "--quiet"]) == 0
    cap = capsys.readouterr()
    d = json.loads(cap.out)
    for k in ("frames", "stages", "sequential_ms", "sequential_threaded_ms", "pipelined_ms", "speedup",
              "speedup_vs_threaded", "throughput_fps", "bins", "pipeline_stages", "histogram", "cores"):
        assert k in d, k
    assert d["frames"] == 6 and d["results_identical"] is True
    names = [s.name for s in localizer_stages()]
    assert list(d["pipeline_stages"]) == names
    assert [s for b in d["bins"] for s in b["stages"]] == names and len(d["bins"]) == 3
    assert sum(b["ms"] for b in d["bins"]) == pytest.approx(
        sum(v["mean_ms"] for v in d["pipeline_stages"].values()))
    # the bins are the exact packing of the reported stage means (one repeat: the same pass)
    t = [v["mean_ms"] for v in d["pipeline_stages"].values()]
    assert [[names[i] for i in b] for b in pack_bins(t, 3)] == [b["stages"] for b in d["bins"]]
    assert [v["bin"] for v in d["pipeline_stages"].values()] == sorted(v["bin"] for v in d["pipeline_stages"].values())
    assert d["speedup"] == pytest.approx(d["sequential_ms"] / d["pipelined_ms"])
    assert d["speedup_vs_threaded"] == pytest.approx(d["sequential_threaded_ms"] / d["pipelined_ms"])
    assert d["throughput_fps"] == pytest.approx(1000 / d["pipelined_ms"])
    # one process per bin by default, the threaded variant and the frame-parallel ceiling beside it
    assert d["backend"] == "process" and d["speedup_per_repeat"] == [pytest.approx(d["speedup"])]
    assert d["speedup_threads"] == pytest.approx(d["sequential_ms"] / d["pipelined_threads_ms"])
    # the ceiling, measured in the same run, and the pipeline's throughput against it per repeat
    assert d["speedup_frame_parallel"] == pytest.approx(d["sequential_ms"] / d["frame_parallel_ms"])
    assert d["vs_ceiling_per_repeat"] == [pytest.approx(d["frame_parallel_ms"] / d["pipelined_ms"])]
    assert d["vs_ceiling"] == pytest.approx(d["vs_ceiling_per_repeat"][0])
    assert 0.0 < d["bins_limit_vs_ceiling"] <= 1.0
    assert len(d["histogram"]["sequential_ms"]) == 6 and len(d["histogram"]["pipelined_ms"]) == 6 - 3
    # human form
    assert cli.main(["bench", *files[:3], "--repeat", "1", "--bins", "2", "--quiet"]) == 0
    out = capsys.readouterr().out
    assert "pipelined" in out and "speedup" in out and "P2:" in out and "one process per bin" in out
    assert "ceiling" in out
    # --backend thread: threads only
    assert cli.main(["bench", *files[:3], "--repeat", "1", "--bins", "2", "--json", "--quiet",
                     "--backend", "thread"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["backend"] == "thread" and "pipelined_threads_ms" not in d and d["results_identical"]


def test_bins_limit_counts_the_work_per_frame_over_all_frames():
    # 4 frames; stage "c" ran on 2 of them only (the others ended before it): per frame it
    # costs 5 ms, not the 10 of its mean where it ran
    from needleloc.pipeline import BenchResult
    r = BenchResult(stage_names=("a", "b", "c"), stage_ms={"a": [4.0] * 4, "b": [6.0] * 4, "c": [10.0, 10.0]},
                    bins=[[0], [1, 2]], bin_ms=[4.0, 16.0], runs={}, ceiling_ms=[], ceiling_error=None,
                    identical=True, backend="process", cores=2, threads_default=1)
    # bins of 4 and 6 + 5 = 11 ms per frame: (4 + 11) / (2 x 11)
    assert r.bins_limit() == pytest.approx(15.0 / 22.0)
    r2 = BenchResult(stage_names=("a", "b"), stage_ms={"a": [5.0] * 3, "b": [5.0] * 3}, bins=[[0], [1]],
                     bin_ms=[5.0, 5.0], runs={}, ceiling_ms=[], ceiling_error=None, identical=True,
                     backend="process", cores=2, threads_default=1)
    assert r2.bins_limit() == pytest.approx(1.0)
