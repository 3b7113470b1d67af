"""Process backend of the bin-packed pipeline (internal; see :class:`needleloc.pipeline.ProcessPipeline`).

Why processes: a Python thread holds the interpreter lock (GIL) while it runs
Python code, so two bins in two threads overlap only where OpenCV or numpy
release the lock (about half of a localizer frame, see
:mod:`needleloc.pipeline`). One *process* per bin has its own interpreter:
the bins run truly in parallel and the pipeline can approach its ideal
speed-up (the sum of the bin times over the slowest bin).

What it costs, and how that is kept small:

* Frames move between processes. Every numpy array of at least
  ``min_shared_bytes`` anywhere in a frame's context is copied once into a
  slot of a shared-memory ring between the two bins (``pickle``'s
  ``persistent_id`` hook finds it); the receiver gets a view of the slot,
  without a second copy. The rest of the context (small values) travels
  pickled over a pipe. A 640 x 480 localizer frame moves about 3.5 MB from
  bin 1 to bin 2: a memcpy of ~0.3 ms.
* A slot is reused only after its receiver has finished the frame and sent
  it on (a semaphore per ring counts the free slots), so a view is never
  overwritten while in use. The consumer (the calling process) copies the
  arrays of each result out of the last ring before it frees the slot.
* The stages are *inherited* by the workers (``fork`` start method, Linux and
  macOS), not pickled: closures and lambdas work. Each process has its own
  copy of everything, so stages must not depend on state shared between
  frames (an ``int`` seed is fine; one ``numpy.random.Generator`` shared by
  the frames in order is not -- each bin would draw from its own copy).
"""

from __future__ import annotations

import contextlib
import io
import mmap
import multiprocessing as mp
import pickle
import sys
import time
import traceback as _tb

import numpy as np

_END = b"E"           # message kinds
_FRAME = b"F"
_ABORT = b"A"


class _Ring:
    """``n_slots`` shared-memory slots of ``slot_bytes`` between one sender and one receiver.

    Created before ``fork``; both ends use the slots in the same round-robin
    order (one sender, one receiver, FIFO), so a slot index never travels.
    """

    def __init__(self, ctx, n_slots: int, slot_bytes: int):
        self.n_slots, self.slot_bytes = int(n_slots), int(slot_bytes)
        self.mem = mmap.mmap(-1, self.n_slots * self.slot_bytes)       # MAP_SHARED | MAP_ANONYMOUS
        self.buf = np.frombuffer(self.mem, dtype=np.uint8)
        self.free = ctx.Semaphore(self.n_slots)
        self.recv_conn, self.send_conn = ctx.Pipe(duplex=False)
        self.send_seq = 0          # next slot to write (sender side)
        self.recv_seq = 0          # next slot to read (receiver side)

    def slot(self, seq: int) -> np.ndarray:
        i = seq % self.n_slots
        return self.buf[i * self.slot_bytes:(i + 1) * self.slot_bytes]


class _SlotPickler(pickle.Pickler):
    """Pickles large arrays as references into a slot (copied there once)."""

    def __init__(self, file, slot: np.ndarray, min_bytes: int):
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self.slot, self.min_bytes, self.used = slot, min_bytes, 0
        self.seen: dict[int, tuple] = {}

    def persistent_id(self, obj):
        if type(obj) is not np.ndarray or obj.nbytes < self.min_bytes or obj.dtype.hasobject:
            return None
        ref = self.seen.get(id(obj))
        if ref is not None:
            return ref
        off = -(-self.used // 64) * 64                        # 64-byte aligned
        if off + obj.nbytes > self.slot.size:
            return None                                       # does not fit: pickled in-band
        dst = self.slot[off:off + obj.nbytes].view(obj.dtype).reshape(obj.shape)
        np.copyto(dst, obj, casting="no")
        self.used = off + obj.nbytes
        ref = ("a", off, obj.shape, obj.dtype.str)
        self.seen[id(obj)] = ref
        return ref


class _SlotUnpickler(pickle.Unpickler):
    def __init__(self, file, slot: np.ndarray, copy: bool):
        super().__init__(file)
        self.slot, self.copy = slot, copy
        self.made: dict[int, np.ndarray] = {}

    def persistent_load(self, pid):
        _, off, shape, dt = pid
        a = self.made.get(off)
        if a is None:
            dt = np.dtype(dt)
            n = int(np.prod(shape, dtype=np.int64)) * dt.itemsize
            a = self.slot[off:off + n].view(dt).reshape(shape)
            if self.copy:
                a = a.copy()
            self.made[off] = a
        return a


def picklable(exc: BaseException) -> BaseException:
    """``exc``, or a RuntimeError with its text when ``exc`` cannot be pickled."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: BLE001
        return RuntimeError(f"{type(exc).__name__}: {exc}")


def _picklable_error(res) -> None:
    if res.error is not None:
        res.error = picklable(res.error)


@contextlib.contextmanager
def opencv_quiet():
    """Stop OpenCV's thread pool for the duration (around a ``fork``), then restore its size.

    A forked child inherits the pool's locks but not its threads; if the pool
    was running, the child's first ``cv2.setNumThreads`` (or parallel call)
    waits forever on a lock held by a thread that does not exist there.
    ``cv2.setNumThreads(1)`` in the parent joins the pool's threads first
    (``0`` does not, on OpenCV 5.1's pthreads backend).
    """
    cv2 = sys.modules.get("cv2")
    if cv2 is None:
        yield
        return
    n = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(n)


def worker_setup(opencv_threads, worker_init):
    """The function a worker process runs first: OpenCV's thread count, then ``worker_init``."""
    def setup():
        if opencv_threads is not None:
            import cv2

            cv2.setNumThreads(int(opencv_threads))
        if worker_init is not None:
            worker_init()
    return setup


def send(ring: _Ring, kind: bytes, obj, min_bytes: int, stop, poll_s: float) -> bool:
    """Write ``obj`` into the next slot of ``ring`` and announce it; False if stopped."""
    while not ring.free.acquire(timeout=poll_s):
        if stop.is_set():
            return False
    slot = ring.slot(ring.send_seq)
    ring.send_seq += 1
    f = io.BytesIO()
    f.write(kind)
    if obj is not None:
        _SlotPickler(f, slot, min_bytes).dump(obj)
    ring.send_conn.send_bytes(f.getbuffer())
    return True


STALLED = object()     # recv: nothing arrived before the deadline


def recv(ring: _Ring, stop, poll_s: float, copy: bool = False, alive=None, deadline=None):
    """Next ``(kind, obj)`` from ``ring``; ``None`` if stopped (or ``alive()`` turned false).

    :data:`STALLED` when ``deadline`` (``time.monotonic()``) passes first.
    """
    while not ring.recv_conn.poll(poll_s):
        if stop.is_set() or (alive is not None and not alive()):
            return None
        if deadline is not None and time.monotonic() > deadline:
            return STALLED
    data = ring.recv_conn.recv_bytes()
    slot = ring.slot(ring.recv_seq)
    ring.recv_seq += 1
    kind, body = data[:1], data[1:]
    obj = _SlotUnpickler(io.BytesIO(body), slot, copy).load() if body else None
    return kind, obj


def release(ring: _Ring) -> None:
    """The receiver is done with its oldest slot."""
    ring.free.release()


def worker_main(b, stages, ring_in, ring_out, stop, min_bytes, poll_s, worker_init, keep_keys,
                run_stages, is_first, is_last, dumps=None) -> None:
    """Body of the process of bin ``b``."""
    if dumps is not None:
        dumps.arm(b)
    try:
        if worker_init is not None:
            worker_init()
        clock = time.perf_counter
        while True:
            got = recv(ring_in, stop, poll_s)
            if got is None:
                return
            kind, res = got
            if kind != _FRAME:
                release(ring_in)
                send(ring_out, kind, res, min_bytes, stop, poll_s)
                return
            if is_first:
                res.t_start = clock()
            run_stages(res, stages)
            if is_last:
                res.t_done = clock()
                res.latency_ms = (res.t_done - res.t_start) * 1e3
                if keep_keys is not None:
                    res.ctx = {k: v for k, v in res.ctx.items() if k in keep_keys}
            _picklable_error(res)
            ok = send(ring_out, _FRAME, res, min_bytes, stop, poll_s)
            release(ring_in)             # after the send: res's views into ring_in were copied out
            if not ok:
                return
    except KeyboardInterrupt:
        return
    except BaseException:  # noqa: BLE001 - a broken worker: report and let the consumer see it die
        msg = _tb.format_exc()
        try:
            ring_out.send_conn.send_bytes(_ABORT + pickle.dumps(RuntimeError(
                f"pipeline bin {b} failed outside a stage:\n{msg}")))
        except Exception:  # noqa: BLE001
            pass
        raise


class StackDumps:
    """Ask stuck worker processes for their Python stacks (``faulthandler`` on SIGUSR1).

    ``arm(j)`` in worker ``j`` (after the fork) registers the handler, writing to
    a file of a temporary folder; ``collect(procs)`` in the parent signals the
    live ones, waits a moment and returns their stacks as text; ``cleanup()``
    removes the folder.
    """

    def __init__(self):
        import tempfile

        self.dir = tempfile.mkdtemp(prefix="needleloc_stacks_")

    def arm(self, j: int) -> None:
        import faulthandler
        import os
        import signal

        faulthandler.register(signal.SIGUSR1, file=open(os.path.join(self.dir, f"{j}.txt"), "w"),
                              all_threads=True)

    def collect(self, procs, wait_s: float = 0.5) -> str:
        import os
        import signal

        live = [(j, p) for j, p in enumerate(procs) if p.is_alive()]
        for _, p in live:
            with contextlib.suppress(OSError):
                os.kill(p.pid, signal.SIGUSR1)
        if not live:
            return ""
        time.sleep(wait_s)
        out = []
        for j, p in live:
            with contextlib.suppress(OSError):
                with open(os.path.join(self.dir, f"{j}.txt")) as f:
                    out.append(f"{p.name}:\n{f.read().strip()}")
        return "\n".join(out)

    def cleanup(self) -> None:
        import shutil

        shutil.rmtree(self.dir, ignore_errors=True)


def fork_context():
    """The ``fork`` multiprocessing context, or a clear error where there is none."""
    if "fork" not in mp.get_all_start_methods():
        raise RuntimeError("ProcessPipeline needs the 'fork' start method (Linux, macOS); "
                           "use Pipeline (threads) on this platform")
    return mp.get_context("fork")
