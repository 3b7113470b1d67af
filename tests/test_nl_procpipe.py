"""needleloc.pipeline.ProcessPipeline: one process per bin (forkserver/spawn), frames through shared memory.

Order, equality with the sequential run and with locate(), stage errors that end the run (stage
name and the worker's traceback) or are recorded per frame (also unpicklable ones), a dying worker
(its stage and, for a crash, its Python traceback), the input iterator's error, early stop without
leftover processes, arrays larger than a slot, shared arrays kept shared, result_keys, slot reuse
never overwriting a frame in use, unpicklable stages refused, a lock held by another thread of the
caller (the old fork hazard), and frame_parallel_ms. No test measures speed (that is
``needleloc bench``). The stages are module-level functions or picklable factories: the workers
are not forked from the test process.
"""

import itertools
import logging
import multiprocessing as mp
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from needleloc import _procpipe
from needleloc import pipeline as pl
from needleloc.pipeline import (LocalizerStages, ProcessPipeline, Stage, StageError,
                                frame_parallel_ms, run_sequential)


def _no_children(timeout=5.0):
    t_end = time.monotonic() + timeout
    while mp.active_children() and time.monotonic() < t_end:
        time.sleep(0.02)
    return not mp.active_children()


def _jitter(ctx, seed):
    r = np.random.default_rng([seed, ctx["index"]])
    time.sleep(float(r.uniform(0, 0.003)))


def st_a(c):
    _jitter(c, 1)
    c["a"] = c["frame"] * 3


def st_b(c):
    _jitter(c, 2)
    c["b"] = c["a"] + 1


def st_c(c):
    _jitter(c, 3)
    c["c"] = c["b"] ** 2


def st_d(c):
    _jitter(c, 4)
    c["result"] = (c["index"], c["c"] - 7)


def chain_stages():
    return [Stage("a", st_a), Stage("b", st_b), Stage("c", st_c), Stage("d", st_d)]


def chain_value(i):
    return (i, (3 * i + 1) ** 2 - 7)


def test_start_method_is_not_fork():
    ctx = _procpipe.start_context()
    assert ctx.get_start_method() in ("forkserver", "spawn")


@pytest.mark.parametrize("bins", [[[0], [1], [2], [3]], [[0, 1], [2, 3]], [[0, 1, 2, 3]], 3])
def test_order_and_values(bins):
    frames = list(range(30))
    with ProcessPipeline(chain_stages(), bins, queue_size=2) as p:
        res = list(p.map(frames))
    assert [r.index for r in res] == frames
    assert [r.value for r in res] == [chain_value(i) for i in frames]
    assert all(r.ok and list(r.stage_ms) == ["a", "b", "c", "d"] for r in res)
    assert all(r.latency_ms >= r.busy_ms * 0.999 for r in res)
    assert p.stats.frames == 30 and p.stats.wall_ms == pytest.approx(sum(p.stats.intervals_ms))
    assert _no_children()


def pid0(c):
    c["p0"] = os.getpid()


def pid1(c):
    c["result"] = (c["p0"], os.getpid())


def test_bins_run_in_other_processes():
    with ProcessPipeline([Stage("pid0", pid0), Stage("pid1", pid1)], [[0], [1]]) as p:
        res = p.run(range(5))
    pids = {r.value for r in res}
    assert len(pids) == 1
    (a, b), = pids
    assert a != b and os.getpid() not in (a, b)


def arr_make(c):
    r = np.random.default_rng(c["index"])
    c["f32"] = r.normal(size=(120, 160)).astype(np.float32)
    c["u8"] = r.integers(0, 256, (480, 640), dtype=np.uint8)
    c["again"] = c["u8"]                                  # same object
    c["big"] = r.normal(size=(600, 600))                  # 2.9 MB > 1 MB slot
    c["small"] = np.arange(5)
    c["nested"] = {"lst": [c["f32"][:3, :3].copy(), "txt"], "bools": c["u8"] > 128}
    c["view"] = c["f32"][::2, 1::3]                        # not contiguous


def arr_check(c):
    r = np.random.default_rng(c["index"])
    f32 = r.normal(size=(120, 160)).astype(np.float32)
    u8 = r.integers(0, 256, (480, 640), dtype=np.uint8)
    big = r.normal(size=(600, 600))
    ok = (np.array_equal(c["f32"], f32) and np.array_equal(c["u8"], u8) and c["again"] is c["u8"]
          and np.array_equal(c["big"], big) and np.array_equal(c["small"], np.arange(5))
          and np.array_equal(c["nested"]["lst"][0], f32[:3, :3]) and c["nested"]["lst"][1] == "txt"
          and np.array_equal(c["nested"]["bools"], u8 > 128)
          and np.array_equal(c["view"], f32[::2, 1::3]) and c["f32"].dtype == np.float32)
    c["result"] = ok


def test_arrays_cross_bins_exactly_and_big_ones_fall_back():
    """Images of several dtypes, one array under two keys, one far larger than a slot."""
    with ProcessPipeline([Stage("make", arr_make), Stage("check", arr_check)], [[0], [1]],
                         slot_mb=1.0) as p:
        res = p.run(range(8))
    assert [r.value for r in res] == [True] * 8
    # arrays returned to the caller are its own (copied out of the ring), with the right content
    r5 = np.random.default_rng(5)
    np.testing.assert_array_equal(res[5].ctx["f32"], r5.normal(size=(120, 160)).astype(np.float32))
    assert res[5].ctx["u8"].flags.owndata or res[5].ctx["u8"].base is not None


def slot_write(c):
    c["img"] = np.full((200, 200), c["index"], np.int32)


def slot_read(c):
    first = int(c["img"][0, 0])
    time.sleep(0.01)
    c["result"] = (first, int(c["img"].min()), int(c["img"].max()))


def test_slot_reuse_never_overwrites_a_frame_in_use():
    """Bin 0 runs far ahead of a slow bin 1; each frame must still arrive with its own data."""
    with ProcessPipeline([Stage("w", slot_write), Stage("r", slot_read)], [[0], [1]],
                         queue_size=1) as p:
        res = p.run(range(15))
    assert [r.value for r in res] == [(i, i, i) for i in range(15)]


def junk_stage(c):
    c.update(result=c["frame"] + 1, junk=np.zeros((300, 300)))


def test_result_keys():
    with ProcessPipeline([Stage("s", junk_stage)], 1, result_keys=("result",)) as p:
        res = p.run(range(4))
    assert [r.value for r in res] == [1, 2, 3, 4]
    assert all(set(r.ctx) == {"result"} for r in res)


class Unpicklable(Exception):
    def __init__(self, msg):
        super().__init__(msg)
        self.lock = threading.Lock()        # cannot be pickled


def err_x(c):
    pass


def err_bad(c):
    if c["index"] == 2:
        raise ValueError("frame 2 is broken")
    if c["index"] == 4:
        raise Unpicklable("frame 4 holds a lock")
    c["y"] = c["frame"] + 100


def err_z(c):
    c["result"] = c["y"] * 2


def _err_stages():
    return [Stage("x", err_x), Stage("bad", err_bad), Stage("z", err_z)]


def test_stage_error_ends_the_run_with_the_stage_and_the_traceback():
    got = []
    with ProcessPipeline(_err_stages(), [[0, 1], [2]]) as p:
        with pytest.raises(StageError) as ei:
            for r in p.map(range(7)):
                got.append(r.value)
    e = ei.value
    assert got == [200, 202]                         # the frames before it
    assert e.stage == "bad" and e.index == 2 and "pipeline-bin0" in e.worker
    assert "frame 2 is broken" in e.traceback and "err_bad" in e.traceback
    assert isinstance(e.error, ValueError) and isinstance(e.__cause__, ValueError)
    assert "stage 'bad' failed on frame 2" in str(e)
    assert _no_children()


def test_errors_recorded_per_frame_also_unpicklable():
    with ProcessPipeline(_err_stages(), [[0, 1], [2]], on_error="record") as p:
        res = p.run(range(7))
    assert [r.index for r in res] == list(range(7))
    assert isinstance(res[2].error, ValueError) and res[2].error_stage == "bad"
    assert "frame 2 is broken" in res[2].traceback and "z" not in res[2].stage_ms
    assert isinstance(res[4].error, RuntimeError) and "Unpicklable: frame 4 holds a lock" in str(res[4].error)
    assert [r.value for r in res if r.ok] == [(i + 100) * 2 for i in (0, 1, 3, 5, 6)]


def die_ok(c):
    pass


def die_stage(c):
    if c["index"] == 3:
        os._exit(7)
    c["result"] = c["index"]


def segv_stage(c):
    if c["index"] == 2:
        import ctypes

        ctypes.string_at(0)                  # a crash in C: SIGSEGV
    c["result"] = c["index"]


def test_dying_worker_is_reported_with_its_stage():
    got = []
    with pytest.raises(RuntimeError, match="died") as ei:
        with ProcessPipeline([Stage("ok", die_ok), Stage("die", die_stage)], [[0], [1]],
                             poll_s=0.02) as p:
            for r in p.map(range(10)):
                got.append(r.value)
    assert got == [0, 1, 2]
    msg = str(ei.value)
    assert "pipeline-bin1" in msg and "exit code 7" in msg and "'die'" in msg
    assert _no_children()


def test_crashing_worker_leaves_its_python_traceback():
    with pytest.raises(RuntimeError, match="SIGSEGV") as ei:
        with ProcessPipeline([Stage("crash", segv_stage)], 1, poll_s=0.02) as p:
            p.run(range(5))
    msg = str(ei.value)
    assert "'crash'" in msg and "segv_stage" in msg          # faulthandler's traceback
    assert _no_children()


def test_input_iterator_error_reraised_after_earlier_frames():
    def frames():
        yield 0
        yield 1
        raise KeyError("camera unplugged")

    got = []
    with ProcessPipeline(chain_stages(), 2) as p:
        with pytest.raises(KeyError, match="camera unplugged"):
            for r in p.map(frames()):
                got.append(r.index)
    assert got == [0, 1]
    assert _no_children()


def test_early_stop_and_rerun():
    base = threading.active_count()
    p = ProcessPipeline(chain_stages(), [[0], [1], [2, 3]])
    for r in p.map(itertools.count()):                # endless input
        if r.index == 4:
            break
    assert _no_children()
    t_end = time.monotonic() + 5
    while threading.active_count() > base and time.monotonic() < t_end:
        time.sleep(0.01)
    assert threading.active_count() == base
    assert [r.index for r in p.run(range(3))] == [0, 1, 2]       # runs again after a stop
    g = p.map(range(100))
    next(g)
    with pytest.raises(RuntimeError, match="already running"):
        next(p.map(range(3)))
    g.close()
    assert _no_children()


def test_argument_errors():
    st = chain_stages()
    with pytest.raises(ValueError, match="at least one stage"):
        ProcessPipeline([], 1)
    with pytest.raises(ValueError, match="contiguous"):
        ProcessPipeline(st, [[0, 2], [1, 3]])
    with pytest.raises(ValueError, match="queue_size"):
        ProcessPipeline(st, 2, queue_size=0)
    with pytest.raises(ValueError, match="slot_mb"):
        ProcessPipeline(st, 2, slot_mb=0)
    with pytest.raises(ValueError, match="opencv_threads"):
        ProcessPipeline(st, 2, opencv_threads=-1)
    with pytest.raises(ValueError, match="on_error"):
        ProcessPipeline(st, 2, on_error="ignore")
    with pytest.raises(ValueError, match="n_workers"):
        frame_parallel_ms([1], st, 0)
    with pytest.raises(ValueError, match="empty"):
        frame_parallel_ms([], st, 2)


def test_unpicklable_stages_are_refused_with_their_name():
    with pytest.raises(TypeError, match="stage 'lam'.*cannot be sent to a worker process"):
        ProcessPipeline([Stage("ok", st_a), Stage("lam", lambda c: None)], 2)

    def local(c):
        pass

    with pytest.raises(TypeError, match="stage factory"):
        ProcessPipeline([Stage("local", local)], 1)
    with pytest.raises(TypeError, match="worker_init"):
        ProcessPipeline(chain_stages(), 2, worker_init=lambda: None)


def test_localizer_in_processes_equals_locate():
    from needleloc.io import read_image
    from needleloc.locate import locate

    root = Path(__file__).resolve().parents[1]
    files = sorted((root / "data" / "sequence").glob("*.png"))[::7] + \
        sorted((root / "data" / "samples").glob("*.png"))[::9]
    frames = [read_image(f) for f in files] + [np.full((64, 64), 9, np.uint8)]
    ref = [locate(f, 0.06) for f in frames]
    assert sum(r.found for r in ref) >= 3 and not ref[-1].found
    for bins in ([[0, 1, 2], [3, 4, 5]], [[i] for i in range(6)]):
        with ProcessPipeline(LocalizerStages(0.06), bins, result_keys=("result",)) as p:
            got = p.run(frames)
        for r, g in zip(ref, got):
            assert g.ok, g.traceback
            assert g.value.to_dict() == r.to_dict()
            for k in ("axis", "tip", "roi"):
                a, b = getattr(r, k), getattr(g.value, k)
                assert (a is None) == (b is None) and (a is None or np.array_equal(a, b))


@dataclass(frozen=True)
class MarkStages:
    """A picklable stage factory: each frame leaves a file in ``folder``."""

    folder: str

    def __call__(self):
        folder = self.folder

        def mark(c):
            Path(folder, f"{c['frame']}.{os.getpid()}").write_text("x")
        return [Stage("m", mark)]


def test_frame_parallel_runs_every_frame(tmp_path):
    ms = frame_parallel_ms(list(range(12)), MarkStages(str(tmp_path)), 3)
    marks = sorted(p.name for p in tmp_path.iterdir())
    assert ms > 0 and sorted(int(m.split(".")[0]) for m in marks) == list(range(12))
    assert len({m.split(".")[1] for m in marks}) == 3 and str(os.getpid()) not in {m.split(".")[1] for m in marks}


def log_stage(c):
    logging.getLogger(f"needleloc.test.{c['index']}")        # takes logging's module lock
    c["result"] = c["index"]


def test_a_lock_held_by_another_thread_of_the_caller_cannot_hang_a_worker():
    """The old hazard: a worker forked while a thread of the caller held a lock waited for it forever."""
    held, release = threading.Event(), threading.Event()

    def hold():
        with logging._lock:         # the lock logging.getLogger takes
            held.set()
            release.wait(20)

    th = threading.Thread(target=hold, daemon=True)
    th.start()
    held.wait(5)
    try:
        with ProcessPipeline([Stage("log", log_stage)], 1, stall_timeout_s=20) as p:
            assert [r.value for r in p.run(range(3))] == [0, 1, 2]
    finally:
        release.set()
        th.join(5)
    assert _no_children()


def test_opencv_thread_pool_in_the_caller_is_harmless():
    """Regression: a child forked while OpenCV's pool was running hung in cv2.setNumThreads.

    Run in a separate interpreter with a timeout, so that a hang fails the test instead of
    stopping the suite."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent("""
        import cv2, numpy as np
        from needleloc.locate import locate
        from needleloc.pipeline import LocalizerStages, ProcessPipeline
        from needleloc.synth import needle_image
        if __name__ == "__main__":
            cv2.setNumThreads(2)
            imgs = [needle_image((480, 640), a, rng=k).image for k, a in enumerate((30, 60, 120))]
            ref = [locate(im).to_dict() for im in imgs]          # OpenCV's pool now runs
            with ProcessPipeline(LocalizerStages(), [[0, 1, 2], [3, 4, 5]]) as p:
                got = [r.value.to_dict() for r in p.run(imgs)]
            assert got == ref
            assert cv2.getNumThreads() == 2
            print("ok")
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_localizer_pipeline_backends():
    st = chain_stages()
    p = pl.localizer_pipeline(st, [[0, 1], [2, 3]], "process")
    assert isinstance(p, ProcessPipeline) and p.result_keys == frozenset({"result"})
    with p:
        assert [r.value for r in p.run(range(3))] == [chain_value(i) for i in range(3)]
    t = pl.localizer_pipeline(st, 2, "thread")
    assert isinstance(t, pl.Pipeline)
    with t:
        assert [r.value for r in t.run(range(3))] == [chain_value(i) for i in range(3)]
    with pytest.raises(ValueError, match="backend"):
        pl.localizer_pipeline(st, 2, "gpu")


def stuck_stage(c):
    if c["index"] == 2:
        time.sleep(30)                      # a deadlocked worker, as far as the caller can tell
    c["result"] = c["index"]


def slow_start():
    time.sleep(2.5)                         # a slow start-up (a busy machine, big imports)


def test_a_slow_start_is_not_a_stall():
    # stall_timeout_s counts from the worker's first stage on, not from its process start
    with ProcessPipeline([Stage("s", stuck_stage)], 1, stall_timeout_s=1.0, poll_s=0.02,
                         worker_init=slow_start) as p:
        assert [r.value for r in p.map(range(2))] == [0, 1]
    assert _no_children()


def test_stalled_worker_is_reported_not_waited_for():
    got = []
    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match="stalled") as ei:
        with ProcessPipeline([Stage("s", stuck_stage)], 1, stall_timeout_s=1.0, poll_s=0.02) as p:
            for r in p.map(range(5)):
                got.append(r.value)
    assert got == [0, 1] and time.monotonic() - t0 < 20
    msg = str(ei.value)
    assert "pipeline-bin0:" in msg and "stuck_stage" in msg and "'s'" in msg   # its stack, its stage
    assert _no_children()
    with pytest.raises(ValueError, match="stall_timeout_s"):
        ProcessPipeline([Stage("s", stuck_stage)], 1, stall_timeout_s=0)


def sleepy_stage(c):
    time.sleep(30)


def test_frame_parallel_timeout_reports_the_stuck_stacks():
    with pytest.raises(RuntimeError, match="still running") as ei:
        frame_parallel_ms([0, 1], [Stage("s", sleepy_stage)], 2, timeout_s=2.0)
    msg = str(ei.value)
    assert "frame-parallel-0:" in msg and "frame-parallel-1:" in msg and "sleepy_stage" in msg
    assert _no_children()


def bad_fp(c):
    raise ValueError("nope")


def test_frame_parallel_stage_error_is_reported():
    with pytest.raises(RuntimeError, match="stage 'b' failed") as ei:
        frame_parallel_ms([0, 1, 2], [Stage("b", bad_fp)], 2)
    assert "nope" in str(ei.value) and "bad_fp" in str(ei.value)
    assert _no_children()
    assert list(run_sequential([0], [Stage("b", bad_fp)], on_error="record"))[0].error_stage == "b"


def test_mid_size_arrays_go_through_the_ring_and_keep_the_pipe_message_small():
    # a message beyond the pipe's buffer (64 kB on Linux) makes the sending bin wait until the
    # receiver reads it: with the default min_shared_bytes, 20 arrays of 16 kB (320 kB, as the
    # coarse scales' ridge maps) must leave only a few kB for the pipe
    import inspect
    import io

    default = inspect.signature(ProcessPipeline.__init__).parameters["min_shared_bytes"].default
    assert default <= 16 * 1024
    rng = np.random.default_rng(0)
    ctx = {"maps": [rng.normal(size=(64, 64)).astype(np.float32) for _ in range(20)], "n": 3}
    slot = np.zeros(2 * 2**20, np.uint8)
    f = io.BytesIO()
    _procpipe._SlotPickler(f, slot, default).dump(ctx)
    assert len(f.getvalue()) < 8 * 1024
    back = _procpipe._SlotUnpickler(io.BytesIO(f.getvalue()), slot, False).load()
    assert back["n"] == 3 and all(np.array_equal(a, b) for a, b in zip(back["maps"], ctx["maps"]))
    # with the former 64 kB threshold the same context went through the pipe whole
    f64 = io.BytesIO()
    _procpipe._SlotPickler(f64, slot, 65536).dump(ctx)
    assert len(f64.getvalue()) > 300 * 1024
