"""Bin-packed (pipelined) frame processing (thesis section 5.3, Fig. 26; 6.1.4, Fig. 28).

The localizer is a chain of processing steps, each depending on the output of
the previous one, so one frame cannot be split across cores. A *sequence* of
frames can: the steps are packed into ``k`` contiguous bins of about equal
time, and each bin runs in its own worker on a different frame -- frame
``n + 1`` enters bin 1 as soon as frame ``n`` has left it (a pipeline). With
bins of equal time ``T/k`` a new result comes out every ``T/k`` once the
pipeline is full, while each frame still takes ``T`` from entry to result
(latency).

What the source's numbers mean (errata E11): four frames in
``1.75 T`` instead of ``4 T`` is a 56 % cut; the measured sequential ->
bin-packed times per frame (``needleloc/data/thesis_reference.json``) are a
62 % cut. Both are best cases for 4 bins on
a machine with at least 4 cores: the steady state of ``k`` perfect bins is
``T/k`` per frame (a 75 % cut for ``k = 4``), but never better than the
slowest bin, and never more than ``min(k, cores)`` bins run at once. In
Python the threads also share the interpreter lock: only the parts of a stage
that run inside OpenCV (or numpy on large arrays) with the lock released
overlap.

Measured on the project's 2-core machine (``needleloc bench``, 60 frames of
``data/sequence``): one *thread* per bin gives 1.16-1.30 x the sequential
run, because about half of a frame's time holds the interpreter lock (the
angle refinement's small ``cv2.warpAffine`` calls with Python between them,
RANSAC, the tip stage and the score); one *process* per bin
(:class:`ProcessPipeline`) reaches the ceiling of the machine's two cores on
this workload, two processes working on independent whole frames
(:func:`frame_parallel_ms`), measured in the same run.

Pieces
------
:class:`Stage`
    ``Stage(name, fn)``; ``fn(ctx)`` mutates the frame's context dict.
:func:`pack_bins`
    Exact linear partition of the ordered stage times into ``k`` contiguous
    bins minimising the largest bin time (dynamic programming; the source
    packs by hand).
:func:`run_sequential`
    All stages of each frame, one frame after the other, in the calling thread.
:func:`run_bin`
    The loop of one bin's worker -- take a frame, run the bin's stages, hand
    it on -- shared by both pipelines (a thread's queues or a process's
    shared-memory rings are its inbox and outbox).
:class:`Pipeline`
    One worker thread per bin, bounded ``queue.Queue`` s between them, results
    in frame order, clean shutdown.
:class:`ProcessPipeline`
    The same with one worker process per bin, started by ``forkserver`` (or
    ``spawn``), never forked from the caller, so that no lock held by another
    thread of the caller can hang a worker; frames handed on through
    shared-memory rings (:mod:`needleloc._procpipe`). Its stages travel
    pickled: module-level functions, or a *stage factory* such as
    :class:`LocalizerStages` (:func:`resolve_stages`).
:func:`frame_parallel_ms`
    The machine's ceiling: processes on alternate whole frames.
:func:`benchmark`
    The one benchmark of ``needleloc bench``, notebook 06 and the main job:
    sequential, pipelined (processes and threads) and the ceiling,
    interleaved per repeat (:class:`BenchResult`).
:func:`localizer_stages` (from :mod:`needleloc.locate`) / :class:`LocalizerStages`
    The steps of :func:`needleloc.locate.locate` as stages (``locate`` runs
    exactly these).
:func:`summarize`
    Wall time, steady-state ms per frame, throughput and the output intervals
    (the data of Fig. 28) of a list of results from either runner.

The frame context
-----------------
Each input frame ``item`` starts as ``ctx = {"frame": item, "index": i}``.
Stages read and add keys. Two keys have a meaning for the runners:

``ctx["done"] = True``
    the frame is finished early (e.g. "no needle" decided before the last
    stage): the remaining stages are skipped, without an error.
``ctx["_thread_local"]``
    a set of keys whose values are per-thread scratch arrays
    (:mod:`needleloc._scratch`), overwritten by the next frame in the same
    thread. When a frame leaves a bin, :class:`Pipeline` replaces those values
    by copies and empties the set, so the next bin (another thread) never sees
    a buffer that its previous owner is rewriting. :func:`run_sequential`
    needs no copies (one thread, one frame at a time).

Errors
------
``on_error="raise"`` (the default of every runner): an exception raised by a
stage ends the run with a :class:`StageError` naming the stage, the frame, the
worker and carrying the worker's traceback (after the results of the frames
before it); a worker process that dies ends it with a ``RuntimeError``
naming the worker, its exit code, the stage it was running and the Python
traceback it left when it crashed. ``on_error="record"``: the exception is
recorded in that frame's result (``error``, ``error_stage``, ``traceback``),
the frame's remaining stages are skipped and the stream goes on.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import queue
import threading
import time
import traceback as _tb
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator, Sequence

import numpy as np

from needleloc.reference import table3_stages_ms

__all__ = [
    "Stage",
    "FrameResult",
    "StageError",
    "RunStats",
    "pack_bins",
    "bin_times",
    "validate_bins",
    "run_sequential",
    "run_bin",
    "Pipeline",
    "ProcessPipeline",
    "LocalizerStages",
    "resolve_stages",
    "frame_parallel_ms",
    "localizer_pipeline",
    "summarize",
    "detach_thread_local",
    "benchmark",
    "BenchResult",
    "TABLE3_STAGES_MS",
    "ON_ERROR",
]

#: What a runner does with a stage's exception (module docstring).
ON_ERROR = ("raise", "record")

#: Table 3 of the source: stage name -> (mean ms, std ms), C++/OpenCV on a Xeon
#: E5-2620 at 2 GHz, 640 x 480 frames; in processing order. The stages sum to
#: 30.23 ms while the table's "overall" row (the sequential frame time of
#: :func:`needleloc.reference.source_timings_ms`) is larger: the rest is not
#: itemised in the source. Read from ``needleloc/data/thesis_reference.json``.
TABLE3_STAGES_MS = table3_stages_ms()


# --------------------------------------------------------------------------- stages
@dataclass(frozen=True)
class Stage:
    """One processing step: ``fn(ctx) -> None`` mutates the frame context ``ctx``."""

    name: str
    fn: Callable[[dict], None]

    def __call__(self, ctx: dict) -> None:
        self.fn(ctx)


@dataclass
class FrameResult:
    """One frame after all stages.

    Attributes
    ----------
    index : int
        Position of the frame in the input (0-based).
    ctx : dict
        The frame context after the stages (partial when ``error`` is set).
    stage_ms : dict
        Stage name -> ms (``time.perf_counter``) for the stages that ran.
    latency_ms : float
        From the start of the first stage to the end of the last one (ms),
        including the waits between bins in a pipeline.
    t_start, t_done : float
        ``time.perf_counter()`` (s) at those two moments.
    error : BaseException or None
        The exception a stage raised (the frame's later stages were skipped).
    error_stage : str or None
        Name of that stage.
    traceback : str or None
        Its formatted traceback.
    """

    index: int
    ctx: dict
    stage_ms: dict = field(default_factory=dict)
    latency_ms: float = 0.0
    t_start: float = 0.0
    t_done: float = 0.0
    error: BaseException | None = None
    error_stage: str | None = None
    traceback: str | None = None

    @property
    def ok(self) -> bool:
        """True when no stage raised."""
        return self.error is None

    @property
    def value(self):
        """``ctx.get("result")``: what the stages produced (the localizer: a Localization)."""
        return self.ctx.get("result")

    @property
    def busy_ms(self) -> float:
        """Sum of the stage times (ms): the frame's processing time without waits."""
        return float(sum(self.stage_ms.values()))


class StageError(RuntimeError):
    """A stage raised: the run ended (``on_error="raise"``).

    Attributes
    ----------
    stage : str
        The stage's name.
    index : int
        The frame's index.
    worker : str
        Which worker ran it (thread or process, with its pid).
    traceback : str
        The worker's formatted traceback.
    error : BaseException
        The exception (also ``__cause__``; a RuntimeError with its text when
        the original could not be pickled across processes).
    """

    def __init__(self, stage: str, index: int, worker: str, traceback: str, error: BaseException):
        super().__init__(f"stage {stage!r} failed on frame {index} in {worker}: "
                         f"{type(error).__name__}: {error}\nworker traceback:\n{traceback}")
        self.stage, self.index, self.worker = stage, index, worker
        self.traceback, self.error = traceback, error

    def __reduce__(self):
        return (StageError, (self.stage, self.index, self.worker, self.traceback, self.error))


def _check_on_error(on_error):
    if on_error not in ON_ERROR:
        raise ValueError(f"on_error must be one of {ON_ERROR}, got {on_error!r}")
    return on_error


def _new_result(i: int, item) -> FrameResult:
    return FrameResult(index=i, ctx={"frame": item, "index": i})


def _run_stages(res: FrameResult, stages: Sequence[Stage], status=None) -> None:
    """Run ``stages`` on ``res.ctx`` unless the frame failed or is done; times in ``res.stage_ms``.

    ``status``: an object with ``set(name)``, told the stage about to run.
    """
    ctx = res.ctx
    clock = time.perf_counter
    for st in stages:
        if res.error is not None or ctx.get("done"):
            return
        if status is not None:
            status.set(st.name)
        t0 = clock()
        try:
            st.fn(ctx)
        except Exception as exc:  # noqa: BLE001 - recorded in the frame's result
            res.error, res.error_stage = exc, st.name
            res.traceback = "".join(_tb.format_exception(exc))
        res.stage_ms[st.name] = (clock() - t0) * 1e3


def _fail_info(b, res: FrameResult, worker: str) -> dict:
    return dict(stage=res.error_stage, index=res.index, bin=b, worker=worker,
                traceback=res.traceback, error=res.error)


def _raise_fail(info: dict):
    raise StageError(info["stage"], info["index"], info["worker"], info["traceback"],
                     info["error"]) from info["error"]


def detach_thread_local(ctx: dict) -> None:
    """Replace the values of the keys in ``ctx["_thread_local"]`` by copies; empty the set.

    Called by :class:`Pipeline` when a frame leaves a bin (see the module
    docstring). numpy arrays are copied with ``.copy()``; other values with
    their own ``copy()`` method when they have one.
    """
    keys = ctx.get("_thread_local")
    if not keys:
        return
    for k in list(keys):
        v = ctx.get(k)
        if v is not None and hasattr(v, "copy"):
            ctx[k] = v.copy()
    keys.clear()


# --------------------------------------------------------------------------- bins
def _check_times(times_ms) -> np.ndarray:
    t = np.asarray(list(times_ms), dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ValueError("times_ms must be a non-empty 1-D sequence of stage times")
    if not np.all(np.isfinite(t)) or np.any(t < 0):
        raise ValueError("stage times must be finite and >= 0 (ms)")
    return t


def pack_bins(times_ms: Sequence[float], k: int) -> list[list[int]]:
    """Pack ordered stages into ``k`` contiguous bins minimising the largest bin time.

    Exact linear partition by dynamic programming, O(k n^2): first the
    smallest achievable largest bin time ``M*``; among the partitions reaching
    it, the one with the smallest sum of squared bin times (the most even
    one); remaining ties go to the earliest cut. The source (section 5.3)
    packs its twelve steps into four bins by hand.

    Parameters
    ----------
    times_ms : sequence of float
        Time of each stage, in processing order (ms, >= 0).
    k : int
        Number of bins (>= 1). With more bins than stages, each stage gets its
        own bin (``min(k, n)`` bins; a bin is never empty).

    Returns
    -------
    list of list of int
        Stage indices of each bin, in order; together ``0 .. n-1``.
    """
    t = _check_times(times_ms)
    if int(k) != k or k < 1:
        raise ValueError("k must be an integer >= 1")
    n, k = t.size, min(int(k), t.size)
    P = np.concatenate([[0.0], np.cumsum(t)])

    def seg(a, b):  # time of stages a .. b-1
        return P[b] - P[a]

    inf = math.inf
    # phase 1: best[j][i] = smallest largest bin for the first i stages in j bins
    best = [[inf] * (n + 1) for _ in range(k + 1)]
    best[0][0] = 0.0
    for j in range(1, k + 1):
        for i in range(j, n + 1):
            b = inf
            for m in range(j - 1, i):
                v = max(best[j - 1][m], seg(m, i))
                if v < b:
                    b = v
            best[j][i] = b
    m_star = best[k][n]
    tol = 1e-9 * max(1.0, P[n])
    # phase 2: smallest sum of squares with every bin <= M*
    sq = [[inf] * (n + 1) for _ in range(k + 1)]
    cut = [[-1] * (n + 1) for _ in range(k + 1)]
    sq[0][0] = 0.0
    for j in range(1, k + 1):
        for i in range(j, n + 1):
            for m in range(j - 1, i):
                s = seg(m, i)
                if s > m_star + tol or sq[j - 1][m] == inf:
                    continue
                v = sq[j - 1][m] + s * s
                if v < sq[j][i] - tol * tol:
                    sq[j][i], cut[j][i] = v, m
    bins, i = [], n
    for j in range(k, 0, -1):
        m = cut[j][i]
        bins.append(list(range(m, i)))
        i = m
    return bins[::-1]


def validate_bins(bins: Sequence[Sequence[int]], n_stages: int) -> list[list[int]]:
    """Check that ``bins`` are non-empty, contiguous and cover ``0 .. n_stages-1`` in order."""
    out = [list(map(int, b)) for b in bins]
    flat = [i for b in out for i in b]
    if not out or any(len(b) == 0 for b in out) or flat != list(range(n_stages)):
        raise ValueError(f"bins must be non-empty contiguous runs covering stages 0..{n_stages - 1} "
                         f"in order, got {out}")
    return out


def bin_times(times_ms: Sequence[float], bins: Sequence[Sequence[int]]) -> list[float]:
    """Sum of the stage times of each bin (ms)."""
    t = _check_times(times_ms)
    return [float(t[list(b)].sum()) for b in bins]


# --------------------------------------------------------------------------- sequential
def run_sequential(frames: Iterable, stages, *, on_error: str = "raise") -> Iterator[FrameResult]:
    """Run all ``stages`` on each frame in turn, in the calling thread (a generator).

    ``stages``: a list of :class:`Stage` or a stage factory (:func:`resolve_stages`).
    Same results, timing fields and error handling (``on_error``) as
    :class:`Pipeline`.
    """
    stages = resolve_stages(stages)
    _check_on_error(on_error)
    clock = time.perf_counter
    for i, item in enumerate(frames):
        res = _new_result(i, item)
        res.t_start = clock()
        _run_stages(res, stages)
        res.t_done = clock()
        res.latency_ms = (res.t_done - res.t_start) * 1e3
        if res.error is not None and on_error == "raise":
            _raise_fail(_fail_info(0, res, f"the calling thread (pid {os.getpid()})"))
        yield res


# --------------------------------------------------------------------------- the bins' loop
_END = b"E"            # message kinds (the same as needleloc._procpipe's)
_FRAME = b"F"
_ABORT = b"A"
_FAIL = b"X"


def run_bin(b: int, stages: Sequence[Stage], inbox, outbox, *, is_first: bool, is_last: bool,
            keep_keys=None, detach: bool = False, on_error: str = "raise", status=None,
            worker: str = "") -> None:
    """The loop of bin ``b``'s worker, the same for threads and processes.

    ``inbox.get()`` returns ``(kind, obj)`` or None (stopped), ``inbox.done()``
    frees the message just taken (a process ring's slot), ``outbox.put(kind,
    obj)`` hands it on (False: stopped). A frame (``kind`` FRAME, obj a
    :class:`FrameResult`) gets the bin's stages (timed; ``t_start`` in the
    first bin, ``t_done`` and ``latency_ms`` in the last, whose context is
    reduced to ``keep_keys``); with ``detach`` its thread-local buffers are
    copied (:func:`detach_thread_local`). A stage error with ``on_error=
    "raise"`` becomes a FAIL message (stage, frame, worker, traceback) and ends
    the loop; END and ABORT (and FAIL from an earlier bin) are passed on and
    end it too.
    """
    clock = time.perf_counter
    while True:
        got = inbox.get()
        if got is None:                                  # stopped
            return
        kind, res = got
        if kind != _FRAME:
            inbox.done()
            outbox.put(kind, res)
            return
        if is_first:
            res.t_start = clock()
        _run_stages(res, stages, status)
        if status is not None:
            status.set("(waiting)")
        if res.error is not None and on_error == "raise":
            info = _fail_info(b, res, worker)
            inbox.done()
            outbox.put(_FAIL, info)
            return
        if is_last:
            res.t_done = clock()
            res.latency_ms = (res.t_done - res.t_start) * 1e3
            if keep_keys is not None:
                res.ctx = {k: v for k, v in res.ctx.items() if k in keep_keys}
        elif detach:
            detach_thread_local(res.ctx)
        ok = outbox.put(_FRAME, res)
        inbox.done()                   # after the put: res's views into the inbox were copied out
        if not ok:
            return


class _QueueBox:
    """A thread's inbox / outbox for :func:`run_bin`: a bounded queue that notices a stop."""

    def __init__(self, q: queue.Queue, stop: threading.Event, poll_s: float, on_done=None):
        self.q, self.stop, self.poll_s, self.on_done = q, stop, poll_s, on_done

    def get(self):
        while not self.stop.is_set():
            try:
                return self.q.get(timeout=self.poll_s)
            except queue.Empty:
                pass
        return None

    def done(self):
        if self.on_done is not None:
            self.on_done()

    def put(self, kind, obj) -> bool:
        while not self.stop.is_set():
            try:
                self.q.put((kind, obj), timeout=self.poll_s)
                return True
            except queue.Full:
                pass
        return False


class _Abort:
    """The input iterator raised: forwarded to the consumer, which re-raises it."""

    def __init__(self, exc: BaseException):
        self.exc = exc


def resolve_stages(stages) -> list:
    """The list of :class:`Stage` s of ``stages``: a sequence of them, or a *stage factory*.

    A stage factory is a callable without arguments returning the stages (a
    picklable one, such as :class:`LocalizerStages`, can be sent to a worker
    process that builds its own stages, closures included).
    """
    if isinstance(stages, Stage):
        raise TypeError("stages must be a sequence of Stage or a stage factory, not one Stage")
    if callable(stages) and not isinstance(stages, (list, tuple)):
        out = list(stages())
    else:
        out = list(stages)
    for st in out:
        if not isinstance(st, Stage):
            raise TypeError(f"a stage must be a needleloc.pipeline.Stage, got {type(st).__name__}")
    return out


def _stages_and_bins(stages, bins, queue_size):
    """Checked ``(list of stages, bins)`` for a pipeline; ``bins`` may be a count."""
    stages = resolve_stages(stages)
    n = len(stages)
    if n == 0:
        raise ValueError("a pipeline needs at least one stage")
    if isinstance(bins, (int, np.integer)):
        bins = pack_bins([1.0] * n, int(bins))
    if int(queue_size) != queue_size or queue_size < 1:
        raise ValueError("queue_size must be an integer >= 1")
    return stages, validate_bins(bins, n)


class _Runner:
    """What both pipelines share: ``run``, the ``with`` block, one ``map()`` at a time."""

    _active = False

    def _begin(self) -> None:
        with self._lock:
            if self._active:
                raise RuntimeError(f"this {type(self).__name__} is already running; one map() at a time")
            self._active = True

    def _end(self) -> None:
        with self._lock:
            self._active = False

    def run(self, frames: Iterable) -> list[FrameResult]:
        """``list(self.map(frames))``."""
        return list(self.map(frames))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class Pipeline(_Runner):
    """Bin-packed pipeline: one worker thread per bin, bounded queues between bins.

    Parameters
    ----------
    stages : sequence of Stage, or a stage factory
        The processing steps in order (:func:`resolve_stages`).
    bins : list of list of int, or int
        Stage indices of each bin (contiguous, in order, covering all stages;
        e.g. from :func:`pack_bins`), or a number of bins ``k`` (stages split
        into ``k`` runs of about equal count).
    queue_size : int
        Capacity of each queue between bins (>= 1). The input iterator is
        never more than ``queue_size * len(bins)`` frames ahead of the
        consumer: at most that many frames are in flight (taken from the input,
        and the consumer has not yet asked for the result after theirs).
    worker_init : callable or None
        Called once at the start of each worker thread (e.g. to set
        ``cv2.setNumThreads(1)``; note that OpenCV's setting is process-wide).
    poll_s : float
        Timeout of the blocking queue operations, so that :meth:`close` is seen
        within that time by a thread waiting on a full or empty queue.
    on_error : {"raise", "record"}
        A stage's exception ends the run with a :class:`StageError` (default),
        or is recorded in its frame's result (module docstring).

    Use
    ---
    ``with Pipeline(stages, bins) as p: for r in p.map(frames): ...``

    :meth:`map` yields :class:`FrameResult` s in frame order. Leaving the
    ``with`` block, calling :meth:`close`, or closing the generator (a
    ``break`` out of the loop, then garbage collection) stops the input and
    joins the threads; frames in flight are dropped. After a complete run,
    :attr:`stats` holds the :class:`RunStats`.
    """

    def __init__(self, stages, bins, queue_size: int = 2, *,
                 worker_init: Callable[[], None] | None = None, poll_s: float = 0.05,
                 on_error: str = "raise"):
        self.stages, self.bins = _stages_and_bins(stages, bins, queue_size)
        self.queue_size = int(queue_size)
        self.worker_init = worker_init
        self.poll_s = float(poll_s)
        self.on_error = _check_on_error(on_error)
        self.max_in_flight = self.queue_size * len(self.bins)
        self.stats: RunStats | None = None
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._lock = threading.Lock()

    # ---- threads
    def _feeder(self, frames, box, sem, stop):
        it = iter(frames)
        for i in itertools.count():
            while not sem.acquire(timeout=self.poll_s):
                if stop.is_set():
                    return
            if stop.is_set():
                return
            try:
                item = next(it)
            except StopIteration:
                box.put(_END, None)
                return
            except BaseException as exc:  # noqa: BLE001 - handed to the consumer
                box.put(_ABORT, _Abort(exc))
                return
            if not box.put(_FRAME, _new_result(i, item)):
                return

    def _worker(self, b, box_in, box_out):
        if self.worker_init is not None:
            self.worker_init()
        stages = [self.stages[i] for i in self.bins[b]]
        run_bin(b, stages, box_in, box_out, is_first=b == 0, is_last=b == len(self.bins) - 1,
                detach=True, on_error=self.on_error,
                worker=f"thread pipeline-bin{b} (pid {os.getpid()})")

    def map(self, frames: Iterable) -> Iterator[FrameResult]:
        """Process ``frames`` through the bins; yield the results in frame order.

        The threads start with the first ``next()``; the input iterator is
        consumed in a feeder thread. An exception raised by the input iterator
        is re-raised here after the results before it; a stage's (with
        ``on_error="raise"``) as a :class:`StageError`.
        """
        self._begin()
        self._stop = stop = threading.Event()
        self.stats = None
        nb = len(self.bins)
        qs = [queue.Queue(maxsize=self.queue_size) for _ in range(nb + 1)]
        sem = threading.Semaphore(self.max_in_flight)
        boxes = [_QueueBox(q, stop, self.poll_s) for q in qs]
        self._threads = [threading.Thread(target=self._feeder, args=(frames, boxes[0], sem, stop),
                                          name="pipeline-feeder", daemon=True)]
        self._threads += [threading.Thread(target=self._worker, args=(b, boxes[b], boxes[b + 1]),
                                           name=f"pipeline-bin{b}", daemon=True) for b in range(nb)]
        t0 = time.perf_counter()
        for th in self._threads:
            th.start()
        results = []
        try:
            while True:
                got = boxes[-1].get()
                if got is None:
                    break
                kind, res = got
                if kind == _END:
                    break
                if kind == _ABORT:
                    raise res.exc
                if kind == _FAIL:
                    _raise_fail(res)
                # FIFO queues and one thread per bin keep the order
                assert res.index == len(results), "pipeline out of order"
                results.append(res)
                yield res
                sem.release()       # the consumer is done with it: room for one more frame
            self.stats = summarize(results, t_begin=t0, n_warmup=nb)
        finally:
            self.close()

    def close(self, timeout_s: float = 10.0) -> None:
        """Stop the input, drop the frames in flight and join the threads.

        A thread still inside a stage finishes that stage first (Python threads
        cannot be interrupted); it is a daemon thread and does not block exit.
        """
        self._stop.set()
        me = threading.current_thread()
        deadline = time.monotonic() + timeout_s
        for th in self._threads:
            if th is not me and th.ident is not None:
                th.join(max(deadline - time.monotonic(), 0.0))
        self._threads = [th for th in self._threads if th.is_alive()]
        self._end()


#: Seconds a worker process may take to start (the forkserver's fork, the unpickling of its
#: stages, ``worker_init``) before ``stall_timeout_s`` counts against it.
STARTUP_TIMEOUT_S = 60.0


class ProcessPipeline(_Runner):
    """Bin-packed pipeline with one worker *process* per bin (no shared interpreter lock).

    Same use, results and error handling as :class:`Pipeline`; the bins run in
    processes started by ``forkserver`` (``spawn`` where there is none), never
    forked from the caller, and frames move between them through
    shared-memory rings (details and limits in :mod:`needleloc._procpipe`).
    Use it when the stages hold the GIL for a large part of their time (the
    localizer: about half), so that threads cannot overlap them.

    Parameters
    ----------
    stages : sequence of Stage, or a stage factory
        Sent to the workers pickled: stages with module-level functions, or a
        picklable factory returning the stages (:class:`LocalizerStages`),
        called once in each worker; anything else is a ``TypeError`` at the
        construction, naming the stage.
    bins, queue_size, poll_s, on_error
        As for :class:`Pipeline`.
    worker_init : callable or None
        Runs once in each worker process (must be picklable).
    slot_mb : float
        Capacity of one shared-memory slot (MB): the large arrays of one frame
        context. Arrays that do not fit are pickled through the pipe instead
        (correct, slower). The memory is reserved, not used, until touched.
    min_shared_bytes : int
        Arrays at least this large go through shared memory; smaller ones and
        all other values are pickled, through a pipe. The default (4 kB) keeps
        that message small: a message beyond the pipe's buffer (64 kB on
        Linux) makes the sending bin wait until the receiving one reads it,
        which couples the two bins. With 64 kB, an experimental split of the
        localizer's candidate stage sent 297 kB of maps that way and reached
        0.65 of the frame-parallel ceiling; with 4 kB, 0.85-0.87.
    result_keys : iterable of str or None
        Keys of the frame context sent back to the caller (``None``: all).
        The localizer needs only ``("result",)``; sending the intermediate
        images back costs a copy per frame in the calling process.
    opencv_threads : int or None
        ``cv2.setNumThreads(opencv_threads)`` at the start of each worker
        process, before ``worker_init`` (default 1: one bin, one core).
        ``None`` leaves OpenCV alone.
    stall_timeout_s : float or None
        If no result arrives for this long (s) while the workers are alive,
        the run stops with a ``RuntimeError`` (with the workers' stacks)
        instead of waiting forever. ``None``: wait forever. A worker still
        starting (its process started, its stages not yet built) is given
        up to :data:`STARTUP_TIMEOUT_S` more: a forkserver start on a busy
        machine takes seconds, which is not a stall.

    Notes
    -----
    Each process works on its own copy of any state: stages must not share
    state between frames (see :mod:`needleloc._procpipe`). As with any
    forkserver/spawn start, the caller's main module is imported again in the
    workers: a script must create and run the pipeline under ``if __name__ ==
    "__main__":`` (notebooks, ``python -m`` modules with that guard and the
    ``needleloc`` command need nothing). Values left in a
    frame context must be picklable. A worker process that dies stops the run
    with a ``RuntimeError`` naming it, its exit code, the stage it was in and
    the traceback it left.
    """

    def __init__(self, stages, bins, queue_size: int = 2, *,
                 worker_init: Callable[[], None] | None = None, poll_s: float = 0.05,
                 slot_mb: float = 16.0, min_shared_bytes: int = 4096, result_keys=None,
                 opencv_threads: int | None = 1, stall_timeout_s: float | None = 120.0,
                 on_error: str = "raise"):
        from needleloc import _procpipe

        self._pp = _procpipe
        self.stages, self.bins = _stages_and_bins(stages, bins, queue_size)
        if callable(stages) and not isinstance(stages, (list, tuple)):
            _procpipe.check_picklable(stages, f"the stage factory {stages!r}")
            self._send_stages = stages
        else:
            for st in self.stages:
                _procpipe.check_picklable(st, f"stage {st.name!r} ({getattr(st.fn, '__qualname__', st.fn)!r})")
            self._send_stages = list(self.stages)
        if worker_init is not None:
            _procpipe.check_picklable(worker_init, f"worker_init {worker_init!r}")
        if not (float(slot_mb) > 0):
            raise ValueError("slot_mb must be > 0")
        if int(min_shared_bytes) != min_shared_bytes or min_shared_bytes < 1:
            raise ValueError("min_shared_bytes must be an integer >= 1")
        if opencv_threads is not None and (int(opencv_threads) != opencv_threads or opencv_threads < 0):
            raise ValueError("opencv_threads must be None or an integer >= 0")
        self.queue_size = int(queue_size)
        self.worker_init = _procpipe.WorkerSetup(opencv_threads, worker_init)
        self.poll_s = float(poll_s)
        self.slot_bytes = int(float(slot_mb) * 2**20)
        self.min_shared_bytes = int(min_shared_bytes)
        self.result_keys = None if result_keys is None else frozenset(result_keys)
        self.on_error = _check_on_error(on_error)
        if stall_timeout_s is not None and not (float(stall_timeout_s) > 0):
            raise ValueError("stall_timeout_s must be None or > 0 (s)")
        self.stall_timeout_s = None if stall_timeout_s is None else float(stall_timeout_s)
        self.stats: RunStats | None = None
        self._procs: list = []
        self._threads: list[threading.Thread] = []
        self._rings: list = []
        self._stop = None
        self._dumps = None
        self._lock = threading.Lock()

    def _feeder(self, frames, ring, stop):
        pp = self._pp
        it = iter(frames)
        for i in itertools.count():
            if stop.is_set():
                return
            try:
                item = next(it)
            except StopIteration:
                pp.send(ring, pp._END, None, self.min_shared_bytes, stop, self.poll_s)
                return
            except BaseException as exc:  # noqa: BLE001 - handed to the consumer
                pp.send(ring, pp._ABORT, pp.picklable(exc), self.min_shared_bytes, stop, self.poll_s)
                return
            if not pp.send(ring, pp._FRAME, _new_result(i, item), self.min_shared_bytes, stop,
                           self.poll_s):
                return

    def _death(self, procs, statuses, results) -> str:
        """The message for a worker that died: name, exit code, stage, traceback."""
        import signal as _signal

        parts = []
        for j, p in enumerate(procs):
            if p.exitcode in (None, 0):
                continue
            code = p.exitcode
            how = f"exit code {code}"
            if code < 0:
                with contextlib.suppress(ValueError):
                    how = f"killed by {_signal.Signals(-code).name}"
            stage = statuses[j].get()
            crash = self._dumps.crash(j) if self._dumps is not None else ""
            if not stage:
                parts.append(f"pipeline worker process {p.name} (pid {p.pid}) died ({how}) before its "
                             "set-up: the forkserver/spawn start imports the caller's main module "
                             "again in the worker, so a script that makes a ProcessPipeline must "
                             "start it under `if __name__ == '__main__':` (see the worker's stderr)")
                continue
            parts.append(f"pipeline worker process {p.name} (pid {p.pid}) died ({how}) while in "
                         f"stage {stage!r}" + (f"; its traceback:\n{crash}" if crash else
                                                " (no Python traceback: it did not crash in Python)"))
        last = len(results) - 1
        return "\n".join(parts) + f"\n(after frame {last})"

    def map(self, frames: Iterable) -> Iterator[FrameResult]:
        """Process ``frames`` through the bins' processes; yield the results in frame order."""
        pp = self._pp
        self._begin()
        try:
            ctx = pp.start_context()
            nb = len(self.bins)
            self._stop = stop = ctx.Event()
            self.stats = None
            self._rings = rings = [pp._Ring(ctx, self.queue_size + 1, self.slot_bytes)
                                   for _ in range(nb + 1)]
            self._dumps = dumps = pp.StackDumps()
            statuses = [pp.Status(ctx) for _ in range(nb)]
            self._procs = []
            for b in range(nb):
                spec = dict(bin=b, stages=self._send_stages, indices=list(self.bins[b]),
                            ring_in=rings[b], ring_out=rings[b + 1], stop=stop,
                            min_bytes=self.min_shared_bytes, poll_s=self.poll_s,
                            setup=self.worker_init, keep_keys=self.result_keys, is_first=b == 0,
                            is_last=b == nb - 1, dumps=dumps, status=statuses[b],
                            on_error=self.on_error)
                self._procs.append(ctx.Process(target=pp.worker_main, name=f"pipeline-bin{b}",
                                               daemon=True, args=(spec,)))
        except BaseException:
            self.close()
            raise
        results = []
        try:
            for pr in self._procs:
                pr.start()
            t0 = time.perf_counter()
            th = threading.Thread(target=self._feeder, args=(frames, rings[0], stop),
                                  name="pipeline-feeder", daemon=True)
            self._threads = [th]
            th.start()
            procs = self._procs

            def alive():
                return all(p.exitcode in (None, 0) for p in procs)

            stall = self.stall_timeout_s
            t_start = time.monotonic()
            while True:
                deadline = None if stall is None else time.monotonic() + stall
                got = pp.recv(rings[-1], stop, self.poll_s, copy=True, alive=alive, deadline=deadline)
                if got is pp.STALLED and time.monotonic() - t_start < STARTUP_TIMEOUT_S and any(
                        st.get() in ("", "(starting)") for st in statuses):
                    continue                   # still starting up (imports, set-up): not a stall
                if got is pp.STALLED:
                    alive_names = [p.name for p in procs if p.is_alive()]
                    stacks = dumps.collect(procs)
                    where = {p.name: statuses[j].get() for j, p in enumerate(procs)}
                    for pr in procs:           # a stuck worker would not see the stop event
                        pr.terminate()
                    raise RuntimeError(f"pipeline stalled: no result for {stall:g} s after frame "
                                       f"{len(results) - 1} (workers alive: {alive_names}; stages: "
                                       f"{where}); stopped\n{stacks}")
                if got is None:
                    if any(p.exitcode not in (None, 0) for p in procs):
                        raise RuntimeError(self._death(procs, statuses, results))
                    break
                kind, res = got
                pp.release(rings[-1])
                if kind == pp._END:
                    break
                if kind == pp._ABORT:
                    raise res
                if kind == pp._FAIL:
                    _raise_fail(res)
                assert res.index == len(results), "pipeline out of order"
                results.append(res)
                yield res
            self.stats = summarize(results, t_begin=t0, n_warmup=nb)
        finally:
            self.close()

    def close(self, timeout_s: float = 10.0) -> None:
        """Stop the input, drop the frames in flight, join (or terminate) the worker processes."""
        if self._stop is not None:
            self._stop.set()
        deadline = time.monotonic() + timeout_s
        for th in self._threads:
            if th is not threading.current_thread():
                th.join(max(deadline - time.monotonic(), 0.0))
        for pr in self._procs:
            if pr.pid is None:
                continue
            pr.join(max(deadline - time.monotonic(), 0.0))
            if pr.is_alive():
                pr.terminate()
                pr.join(1.0)
            with contextlib.suppress(Exception):
                pr.close()
        for r in self._rings:
            r.close()
        if self._dumps is not None:
            self._dumps.cleanup()
            self._dumps = None
        self._procs, self._threads, self._rings = [], [], []
        self._end()


@dataclass(frozen=True, eq=False)
class LocalizerStages:
    """A picklable stage factory: the stages of :func:`needleloc.locate.localizer_stages`.

    Calling it builds the stages (in the process that calls it: a worker of
    :class:`ProcessPipeline` builds its own). The fields are
    :func:`~needleloc.locate.localizer_stages`' arguments.
    """

    pixel_mm: float | None = None
    hints: object = None
    settings: object = None
    rng: object = 0
    region: object = None
    return_intermediates: bool = False

    def __call__(self) -> list:
        from needleloc.locate import localizer_stages
        from needleloc.settings import DEFAULT_SETTINGS

        return localizer_stages(self.pixel_mm, hints=self.hints,
                                settings=DEFAULT_SETTINGS if self.settings is None else self.settings,
                                rng=self.rng, region=self.region,
                                return_intermediates=self.return_intermediates)


class _OneThread:
    """``cv2.setNumThreads(1)`` (a picklable worker_init)."""

    def __call__(self):
        import cv2

        cv2.setNumThreads(1)


def localizer_pipeline(stages, bins, backend: str = "process", *, queue_size: int = 2):
    """A pipeline of the localizer's ``stages`` in ``bins``, one ``backend`` worker per bin.

    ``stages``: a list of stages or a stage factory (:class:`LocalizerStages`;
    the process backend needs picklable ones). ``backend="process"``:
    :class:`ProcessPipeline` (only the ``result`` key comes back); ``"thread"``:
    :class:`Pipeline`. OpenCV runs one thread per worker in both (the bench's
    setting: one bin, one core).
    """
    if backend == "process":
        return ProcessPipeline(stages, bins, queue_size, result_keys=("result",), opencv_threads=1)
    if backend == "thread":
        return Pipeline(stages, bins, queue_size, worker_init=_OneThread())
    raise ValueError(f"backend must be 'process' or 'thread', got {backend!r}")


def frame_parallel_ms(frames: Sequence, stages, n_workers: int, *,
                      worker_init: Callable[[], None] | None = None, timeout_s: float = 300.0) -> float:
    """Wall time per frame (ms) of ``n_workers`` processes each running all stages on its share.

    Worker ``j`` runs :func:`run_sequential` on ``frames[j::n_workers]``; no data
    moves between processes and nothing is returned. The workers are started
    (forkserver/spawn, as :class:`ProcessPipeline`'s), get their frames and
    build their stages first; the clock runs from a common start signal to the
    last worker's end (each worker's own ``time.perf_counter``, the system's
    monotonic clock). This is not a pipeline (it has ``n_workers`` times the
    latency of one frame and needs independent frames); it measures what the
    machine allows: the throughput of ``n_workers`` cores on this workload,
    the ceiling that a pipeline of ``n_workers`` perfectly balanced bins could
    reach. ``needleloc bench`` prints it beside the pipelined runs. Workers
    still running after ``timeout_s`` are terminated and a ``RuntimeError``
    (with their stacks) is raised; so is a stage error.
    """
    from needleloc import _procpipe as pp

    frames = list(frames)
    if int(n_workers) != n_workers or n_workers < 1:
        raise ValueError("n_workers must be an integer >= 1")
    if not frames:
        raise ValueError("frames is empty")
    send = stages if (callable(stages) and not isinstance(stages, (list, tuple))) else resolve_stages(stages)
    pp.check_picklable(send, "the stages")
    if worker_init is not None:
        pp.check_picklable(worker_init, f"worker_init {worker_init!r}")
    ctx = pp.start_context()
    dumps = pp.StackDumps()
    ready, go, out = ctx.Semaphore(0), ctx.Event(), ctx.SimpleQueue()
    n = int(n_workers)
    procs = [ctx.Process(target=pp.frame_parallel_main, daemon=True, name=f"frame-parallel-{j}",
                         args=(dict(worker=j, n_workers=n, stages=send, frames=frames[j::n],
                                    setup=worker_init,
                                    dumps=dumps, ready=ready, go=go, out=out),))
             for j in range(n)]
    try:
        for pr in procs:
            pr.start()
        deadline = time.monotonic() + timeout_s
        got_ready = 0
        while got_ready < n and time.monotonic() < deadline:
            if ready.acquire(timeout=0.05):
                got_ready += 1
            elif any(p.exitcode not in (None, 0) for p in procs):
                break
        t_go = time.perf_counter()
        go.set()
        for pr in procs:
            pr.join(max(deadline - time.monotonic(), 0.0))
        hung = [pr for pr in procs if pr.is_alive()]
        if hung:
            stacks = dumps.collect(procs)
            raise RuntimeError(f"frame-parallel workers still running after {timeout_s:g} s: "
                               f"stopped\n{stacks}")
        bad = [(pr.name, pr.exitcode) for pr in procs if pr.exitcode != 0]
        if bad:
            crash = "\n".join(dumps.crash(j) for j in range(n) if dumps.crash(j))
            raise RuntimeError(f"frame-parallel worker failed (exit codes {bad})"
                               + (f":\n{crash}" if crash else ""))
        ends = []
        while not out.empty():
            ends.append(out.get())
        errs = [e for e in ends if e[1] == "error"]
        if errs:
            raise RuntimeError("frame-parallel worker failed:\n" + "\n".join(e[2] for e in errs))
        if len(ends) != n:
            raise RuntimeError(f"frame-parallel: {len(ends)} of {n} workers reported their times")
        wall = (max(t1 for _, _, t1 in ends) - t_go) * 1e3
        return wall / len(frames)
    finally:
        for pr in procs:
            if pr.is_alive():
                pr.terminate()
            if pr.pid is not None:
                pr.join(1.0)
        dumps.cleanup()


# --------------------------------------------------------------------------- statistics
@dataclass(frozen=True)
class RunStats:
    """Timing of a run (ms; from :func:`summarize`).

    Attributes
    ----------
    frames : int
    wall_ms : float
        From ``t_begin`` (or the first frame's start) to the last result.
    ms_per_frame : float
        ``wall_ms / frames``.
    steady_ms : float
        Mean interval between consecutive results after the first
        ``n_warmup`` (the pipeline filling): the wall time per frame in the
        steady state (``ms_per_frame`` when there are too few frames).
    throughput_fps : float
        ``1000 / steady_ms`` (frames/s).
    intervals_ms : list of float
        Time between consecutive results (the first from ``t_begin``): the
        per-frame time of a pipelined run, the data of Fig. 28.
    latency_ms : list of float
        Per-frame latency (first stage start to last stage end).
    """

    frames: int
    wall_ms: float
    ms_per_frame: float
    steady_ms: float
    throughput_fps: float
    intervals_ms: list
    latency_ms: list

    def to_dict(self) -> dict:
        return dict(frames=self.frames, wall_ms=self.wall_ms, ms_per_frame=self.ms_per_frame,
                    steady_ms=self.steady_ms, throughput_fps=self.throughput_fps,
                    intervals_ms=list(self.intervals_ms), latency_ms=list(self.latency_ms))


def summarize(results: Sequence[FrameResult], *, t_begin: float | None = None,
              n_warmup: int = 0) -> RunStats:
    """Timing statistics of ``results`` (from :func:`run_sequential` or :meth:`Pipeline.map`).

    ``n_warmup``: results excluded from ``steady_ms`` (use ``len(bins)`` for
    a pipeline: the first result needs the whole latency).
    """
    results = list(results)
    n = len(results)
    if n == 0:
        return RunStats(0, 0.0, math.nan, math.nan, math.nan, [], [])
    done = np.array([r.t_done for r in results])
    t_begin = results[0].t_start if t_begin is None else t_begin
    wall = (done[-1] - t_begin) * 1e3
    iv = np.diff(np.concatenate([[t_begin], done])) * 1e3
    w = min(max(int(n_warmup), 0), n - 1)
    if n - 1 - w >= 1:
        steady = (done[-1] - done[w]) * 1e3 / (n - 1 - w)
    else:
        steady = wall / n
    return RunStats(frames=n, wall_ms=float(wall), ms_per_frame=float(wall / n),
                    steady_ms=float(steady), throughput_fps=float(1e3 / steady) if steady > 0 else math.inf,
                    intervals_ms=[float(v) for v in iv],
                    latency_ms=[float(r.latency_ms) for r in results])


# --------------------------------------------------------------------------- the benchmark
#: Names of the timed runs of :func:`benchmark` (``BenchResult.runs``).
BENCH_RUNS = ("sequential", "sequential (OpenCV threads)", "pipeline (processes)",
              "pipeline (threads)", "frame-parallel ceiling")


@dataclass(frozen=True, eq=False)
class BenchResult:
    """What :func:`benchmark` measured (ms; one entry per repeat where a list).

    Attributes
    ----------
    stage_names : tuple of str
    stage_ms : dict
        Stage name -> every frame's time of it in the single-thread sequential
        passes (ms).
    bins : list of list of int
        The packing (from the first pass's stage means).
    bin_ms : list of float
        Each bin's mean time (ms).
    runs : dict
        :data:`BENCH_RUNS` name -> list of :class:`RunStats` (one per repeat;
        the ceiling has none, see ``ceiling_ms``).
    ceiling_ms : list of float
        :func:`frame_parallel_ms` per repeat (empty when not measured).
    ceiling_error : str or None
        Why the ceiling was not measured.
    identical : bool
        Every pipelined answer equal to the sequential one.
    backend : str
        The main pipelined backend (``"process"`` or ``"thread"``).
    cores : int
    threads_default : int
        OpenCV's default thread count.
    """

    stage_names: tuple
    stage_ms: dict
    bins: list
    bin_ms: list
    runs: dict
    ceiling_ms: list
    ceiling_error: str | None
    identical: bool
    backend: str
    cores: int
    threads_default: int

    def _ms(self, name):
        st = self.runs.get(name) or []
        return np.array([s.ms_per_frame if name.startswith("sequential") else s.steady_ms for s in st])

    @property
    def main(self) -> str:
        return "pipeline (processes)" if self.backend == "process" else "pipeline (threads)"

    def vs_ceiling(self) -> list:
        """Per repeat: pipelined throughput / the frame-parallel ceiling's (ceiling ms / pipelined ms)."""
        p = self._ms(self.main)
        c = np.asarray(self.ceiling_ms, float)
        n = min(len(p), len(c))
        return [float(c[k] / p[k]) for k in range(n)]

    def bins_limit(self) -> float:
        """The most of the frame-parallel ceiling that these bins allow, whatever the hand-offs cost.

        The pipeline's interval is at least its busiest bin's work per frame, the
        ceiling's about the sum of the bins' divided by their number. Work per frame
        is a stage's total time over *all* the frames, counting 0 where it did not
        run (a frame without a needle ends after the candidate search: the later
        bins wait), not the mean over the frames where it ran (``bin_ms``).
        """
        n = max((len(v) for v in self.stage_ms.values()), default=0)
        if n == 0:
            return float("nan")
        per_bin = bin_times([float(np.sum(self.stage_ms[nm])) / n for nm in self.stage_names], self.bins)
        return float(sum(per_bin) / (len(per_bin) * max(per_bin))) if max(per_bin) > 0 else float("nan")

    def to_dict(self) -> dict:
        """The JSON of ``needleloc bench``'s pipelined part (keys documented in :mod:`needleloc.cli`)."""
        def stat(v):
            a = np.asarray(v, dtype=float)
            return {"mean_ms": float(a.mean()) if a.size else 0.0,
                    "std_ms": float(a.std(ddof=1)) if a.size > 1 else 0.0, "n": int(a.size)}

        names = list(self.stage_names)
        means = [stat(self.stage_ms[n])["mean_ms"] for n in names]
        bin_of = {i: b for b, idx in enumerate(self.bins) for i in idx}
        s1 = self._ms("sequential")
        st_ = self._ms("sequential (OpenCV threads)")
        main = self._ms(self.main)
        runs_main = self.runs[self.main]
        out = {
            "cores": self.cores,
            "threads_default": self.threads_default,
            "backend": self.backend,
            "pipeline_stages": {n: dict(stat(self.stage_ms[n]), bin=bin_of[i]) for i, n in enumerate(names)},
            "bins": [{"stages": [names[i] for i in idx], "ms": float(sum(means[i] for i in idx))}
                     for idx in self.bins],
            "sequential_ms": float(s1.mean()),
            "sequential_threaded_ms": float(st_.mean()),
            "pipelined_ms": float(main.mean()),
            "pipelined_latency_ms": float(np.mean([v for s in runs_main for v in s.latency_ms])),
            "throughput_fps": 1e3 / float(main.mean()),
            "speedup": float(np.median(s1 / main)),
            "speedup_vs_threaded": float(np.median(st_ / main)),
            "speedup_per_repeat": [float(v) for v in s1 / main],
            "sequential_ms_per_repeat": [float(v) for v in s1],
            "pipelined_ms_per_repeat": [float(v) for v in main],
            "ideal_speedup": float(sum(self.bin_ms) / max(self.bin_ms)),
            "results_identical": bool(self.identical),
            "histogram": {"sequential_ms": [float(v) for s in self.runs["sequential"] for v in s.latency_ms],
                          "pipelined_ms": [float(v) for s in runs_main
                                           for v in s.intervals_ms[len(self.bins):]]},
        }
        if self.backend == "process" and self.runs.get("pipeline (threads)"):
            th = self._ms("pipeline (threads)")
            out["pipelined_threads_ms"] = float(th.mean())
            out["speedup_threads"] = float(np.median(s1 / th))
        if self.ceiling_ms:
            c = np.asarray(self.ceiling_ms, float)
            out["frame_parallel_ms"] = float(c.mean())
            out["frame_parallel_ms_per_repeat"] = [float(v) for v in c]
            out["speedup_frame_parallel"] = float(np.median(s1[:len(c)] / c))
            r = self.vs_ceiling()
            out["vs_ceiling"] = float(np.median(r))
            out["vs_ceiling_per_repeat"] = r
            out["bins_limit_vs_ceiling"] = self.bins_limit()
        elif self.ceiling_error:
            out["ceiling_error"] = self.ceiling_error
        return out


def benchmark(frames, *, stages=None, pixel_mm: float | None = None, bins=2, repeat: int = 3,
              backends=("process", "thread"), ceiling: bool = True,
              progress: Callable | None = None) -> BenchResult:
    """Sequential against pipelined processing of ``frames``: the one benchmark of the toolkit.

    ``needleloc bench``, notebook 06 (``coursework.realtime.time_runs`` beside the notebooks)
    and the main job (through ``needleloc bench``) call it. Per repeat,
    interleaved (the machine may be shared): one sequential pass with OpenCV
    limited to one thread (its per-stage times give the packing: the bins are
    packed from the first pass's stage means), one with OpenCV's default
    threads, one pipelined pass per backend (one worker per bin, OpenCV one
    thread each) and the frame-parallel ceiling (:func:`frame_parallel_ms`
    with as many workers as bins). Compare within a repeat: the speed-ups and
    the ratio to the ceiling (:meth:`BenchResult.vs_ceiling`) are per repeat.

    Parameters
    ----------
    frames : sequence of 2-D arrays
        After one warm-up pass.
    stages : stage factory or sequence of Stage or None
        Default :class:`LocalizerStages` ``(pixel_mm)``; the process backend
        and the ceiling need picklable ones.
    pixel_mm : float or None
    bins : int or list of list of int
        Number of bins (packed) or the bins themselves.
    repeat : int
    backends : tuple of {"process", "thread"}
        The first is the main one (``BenchResult.backend``).
    ceiling : bool
        Measure the frame-parallel ceiling (needs the process backend's start method).
    progress : callable or None
        ``progress(repeat_done, repeat)``.

    Returns
    -------
    BenchResult
    """
    import cv2

    frames = list(frames)
    if not frames:
        raise ValueError("frames is empty")
    if int(repeat) != repeat or repeat < 1:
        raise ValueError("repeat must be an integer >= 1")
    backends = tuple(backends)
    if not backends or any(b not in ("process", "thread") for b in backends):
        raise ValueError("backends must be a non-empty tuple of 'process' and/or 'thread'")
    factory = LocalizerStages(pixel_mm) if stages is None else stages
    st_list = resolve_stages(factory)
    names = tuple(st.name for st in st_list)
    threads_default = cv2.getNumThreads()
    label = {"process": "pipeline (processes)", "thread": "pipeline (threads)"}
    runs = {"sequential": [], "sequential (OpenCV threads)": []}
    for b in backends:
        runs[label[b]] = []
    stage_ms = {n: [] for n in names}
    ceiling_ms, ceiling_error = [], None
    identical = True
    packed = None if isinstance(bins, (int, np.integer)) else validate_bins(bins, len(names))

    def seq(nthreads):
        cv2.setNumThreads(nthreads)
        t0 = time.perf_counter()
        res = list(run_sequential(frames, st_list))
        return res, summarize(res, t_begin=t0)

    try:
        seq(1)                                                 # warm-up (caches, kernels)
        for rep in range(int(repeat)):
            r1, s1 = seq(1)
            runs["sequential"].append(s1)
            for r in r1:
                for n, ms in r.stage_ms.items():
                    stage_ms[n].append(ms)
            _, stt = seq(threads_default)
            runs["sequential (OpenCV threads)"].append(stt)
            if packed is None:
                means = [float(np.mean(stage_ms[n])) if stage_ms[n] else 0.0 for n in names]
                packed = pack_bins(means, int(bins))
            cv2.setNumThreads(1)
            for b in backends:
                with localizer_pipeline(factory if b == "process" else st_list, packed, b) as p:
                    rp = list(p.map(frames))
                runs[label[b]].append(p.stats)
                identical &= len(r1) == len(rp) and all(
                    a.ok and c.ok and _same(a.value, c.value) for a, c in zip(r1, rp))
            if ceiling and ceiling_error is None:
                try:
                    ceiling_ms.append(frame_parallel_ms(frames, factory, len(packed),
                                                        worker_init=_OneThread(),
                                                        timeout_s=max(60.0, 1.0 * len(frames))))
                except (RuntimeError, TypeError) as exc:
                    ceiling_error = f"{type(exc).__name__}: {exc}"
                    ceiling_ms = []
            if progress is not None:
                progress(rep + 1, int(repeat))
    finally:
        cv2.setNumThreads(threads_default)
    means = [float(np.mean(stage_ms[n])) if stage_ms[n] else 0.0 for n in names]
    return BenchResult(stage_names=names, stage_ms=stage_ms, bins=packed,
                       bin_ms=bin_times(means, packed), runs=runs, ceiling_ms=ceiling_ms,
                       ceiling_error=ceiling_error, identical=bool(identical), backend=backends[0],
                       cores=os.cpu_count() or 1, threads_default=int(threads_default))


def _same(a, b) -> bool:
    """Two stage results equal (``to_dict()`` when they have one)."""
    if hasattr(a, "to_dict") and hasattr(b, "to_dict"):
        return a.to_dict() == b.to_dict()
    try:
        return bool(a == b)
    except Exception:  # noqa: BLE001 - arrays and other values without a truth value
        return False
