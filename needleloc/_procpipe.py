"""Process backend of the bin-packed pipeline (internal; see :class:`needleloc.pipeline.ProcessPipeline`).

Why processes: a Python thread holds the interpreter lock (GIL) while it runs
Python code, so two bins in two threads overlap only where OpenCV or numpy
release the lock (about half of a localizer frame, see
:mod:`needleloc.pipeline`). One *process* per bin has its own interpreter:
the bins run truly in parallel and the pipeline can approach its ideal
speed-up (the sum of the bin times over the slowest bin).

Workers that cannot hang
------------------------
The workers are started with the ``forkserver`` method (``spawn`` where
there is none): each is forked from a small single-threaded server process
(started once, with numpy, OpenCV and needleloc preloaded), never from the
caller. ``fork`` of the caller copied whatever locks its other threads held
at that moment -- OpenCV's thread pool, a logging or an allocator lock --
into a child where no thread will ever release them; that was the cause of
the rare hangs of the forked workers. With a clean server there is nothing to
inherit. The price: everything a worker gets travels pickled -- the stages
(a list of :class:`~needleloc.pipeline.Stage` s with module-level functions,
or a *stage factory*: a picklable callable that builds them in the worker,
e.g. :class:`needleloc.pipeline.LocalizerStages`), ``worker_init`` and the
frames. A closure or a lambda is refused with a clear error.

What moving frames costs, and how that is kept small
----------------------------------------------------
* Every numpy array of at least ``min_shared_bytes`` anywhere in a frame's
  context is copied once into a slot of a shared-memory ring between the two
  bins (``pickle``'s ``persistent_id`` hook finds it); the receiver gets a
  view of the slot, without a second copy. The rest of the context (small
  values) travels pickled over a pipe. A 640 x 480 localizer frame moves
  about 3.5 MB from bin 1 to bin 2: a memcpy of ~0.3 ms. The ring is a file
  in ``/dev/shm`` (a temporary folder where there is none) mapped by both
  ends; it is removed when the run ends.
* A slot is reused only after its receiver has finished the frame and sent
  it on (a semaphore per ring counts the free slots), so a view is never
  overwritten while in use. The consumer (the calling process) copies the
  arrays of each result out of the last ring before it frees the slot.
* Each process has its own copy of everything, so stages must not depend on
  state shared between frames (an ``int`` seed is fine; one
  ``numpy.random.Generator`` shared by the frames in order is not -- each bin
  would draw from its own copy).

Failures
--------
The bin's loop is the one of the thread pipeline
(:func:`needleloc.pipeline.run_bin`). A stage error is sent on as a failure
message with the stage's name, the frame and the worker's traceback; a
worker that dies (a signal, ``os._exit``, a crash in C) is seen by the
consumer, which names the stage it was running (a shared status word the
worker updates) and shows the Python traceback that ``faulthandler`` wrote
when it crashed, or the stacks of stuck workers on a stall.
"""

from __future__ import annotations

import contextlib
import io
import mmap
import multiprocessing as mp
import os
import pickle
import tempfile
import time
import traceback as _tb

import numpy as np

_END = b"E"           # message kinds
_FRAME = b"F"
_ABORT = b"A"         # the input iterator raised, or a worker broke outside a stage
_FAIL = b"X"          # a stage raised (on_error="raise")

#: Modules the forkserver imports once, so that every worker starts with them loaded.
PRELOAD = ["numpy", "cv2", "needleloc.io", "needleloc.pipeline", "needleloc._procpipe",
           "needleloc.locate"]

_CTX = None


def start_context():
    """The multiprocessing context of the workers: ``forkserver`` where it exists, else ``spawn``.

    The forkserver preloads :data:`PRELOAD` (when it is started by this call's
    context for the first time).
    """
    global _CTX
    if _CTX is None:
        methods = mp.get_all_start_methods()
        ctx = mp.get_context("forkserver" if "forkserver" in methods else "spawn")
        if ctx.get_start_method() == "forkserver":
            ctx.set_forkserver_preload(list(PRELOAD))
        _CTX = ctx
    return _CTX


def check_picklable(obj, what: str) -> None:
    """Raise a ``TypeError`` naming ``what`` when ``obj`` cannot be sent to a worker process."""
    try:
        pickle.dumps(obj)
    except Exception as exc:  # noqa: BLE001 - pickling raises many kinds
        raise TypeError(
            f"{what} cannot be sent to a worker process ({type(exc).__name__}: {exc}); the workers "
            "are started with forkserver/spawn, so stages must be module-level functions, or "
            "give a stage factory (a picklable callable that returns the stages, e.g. "
            "needleloc.pipeline.LocalizerStages); worker_init must be picklable too") from None


def _shm_dir() -> str | None:
    d = "/dev/shm"
    return d if os.path.isdir(d) and os.access(d, os.W_OK) else None


class _Ring:
    """``n_slots`` shared-memory slots of ``slot_bytes`` between one sender and one receiver.

    Made in the caller; pickled to the workers at their start (the mapping
    file is opened again there). Both ends use the slots in the same
    round-robin order (one sender, one receiver, FIFO), so a slot index never
    travels.
    """

    def __init__(self, ctx, n_slots: int, slot_bytes: int):
        self.n_slots, self.slot_bytes = int(n_slots), int(slot_bytes)
        fd, self.path = tempfile.mkstemp(prefix="needleloc_ring_", dir=_shm_dir())
        try:
            os.ftruncate(fd, self.n_slots * self.slot_bytes)
            self.mem = mmap.mmap(fd, self.n_slots * self.slot_bytes)     # MAP_SHARED
        finally:
            os.close(fd)
        self.owner = True
        self.buf = np.frombuffer(self.mem, dtype=np.uint8)
        self.free = ctx.Semaphore(self.n_slots)
        self.recv_conn, self.send_conn = ctx.Pipe(duplex=False)
        self.send_seq = 0          # next slot to write (sender side)
        self.recv_seq = 0          # next slot to read (receiver side)

    def __getstate__(self):
        return dict(n_slots=self.n_slots, slot_bytes=self.slot_bytes, path=self.path,
                    free=self.free, recv_conn=self.recv_conn, send_conn=self.send_conn)

    def __setstate__(self, st):
        self.__dict__.update(st)
        with open(self.path, "r+b") as f:
            self.mem = mmap.mmap(f.fileno(), self.n_slots * self.slot_bytes)
        self.owner = False
        self.buf = np.frombuffer(self.mem, dtype=np.uint8)
        self.send_seq = self.recv_seq = 0

    def slot(self, seq: int) -> np.ndarray:
        i = seq % self.n_slots
        return self.buf[i * self.slot_bytes:(i + 1) * self.slot_bytes]

    def close(self) -> None:
        for c in (self.recv_conn, self.send_conn):
            with contextlib.suppress(OSError):
                c.close()
        self.buf = None
        with contextlib.suppress(BufferError, ValueError):
            self.mem.close()
        if self.owner:
            with contextlib.suppress(OSError):
                os.unlink(self.path)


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


class WorkerSetup:
    """What a worker process runs first (picklable): OpenCV's thread count, then ``worker_init``."""

    def __init__(self, opencv_threads, worker_init):
        self.opencv_threads, self.worker_init = opencv_threads, worker_init

    def __call__(self):
        if self.opencv_threads is not None:
            import cv2

            cv2.setNumThreads(int(self.opencv_threads))
        if self.worker_init is not None:
            self.worker_init()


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


class RingInbox:
    """The process side of :func:`needleloc.pipeline.run_bin`'s inbox."""

    def __init__(self, ring, stop, poll_s):
        self.ring, self.stop, self.poll_s = ring, stop, poll_s

    def get(self):
        return recv(self.ring, self.stop, self.poll_s)

    def done(self):
        release(self.ring)


class RingOutbox:
    """The process side of :func:`needleloc.pipeline.run_bin`'s outbox."""

    def __init__(self, ring, stop, poll_s, min_bytes):
        self.ring, self.stop, self.poll_s, self.min_bytes = ring, stop, poll_s, min_bytes

    def put(self, kind, obj) -> bool:
        if kind == _FRAME and obj.error is not None:
            obj.error = picklable(obj.error)
        elif kind == _FAIL:
            obj = dict(obj, error=picklable(obj["error"]))
        return send(self.ring, kind, obj, self.min_bytes, self.stop, self.poll_s)


class Status:
    """A shared status word per worker: the name of the stage it is running (for a dead worker)."""

    def __init__(self, ctx, n: int = 64):
        self.arr = ctx.Array("c", n, lock=False)
        self.n = n

    def set(self, name: str) -> None:
        b = name.encode("utf-8", "replace")[: self.n - 1]
        self.arr.raw = b + b"\0" * (self.n - len(b))

    def get(self) -> str:
        return self.arr.raw.split(b"\0", 1)[0].decode("utf-8", "replace")


def worker_main(spec: dict) -> None:
    """Body of the process of one bin (``spec``: :meth:`needleloc.pipeline.ProcessPipeline.map`)."""
    from needleloc import pipeline as _pl

    b = spec["bin"]
    dumps, status = spec["dumps"], spec["status"]
    if dumps is not None:
        dumps.arm(b)
    ring_in, ring_out = spec["ring_in"], spec["ring_out"]
    stop, poll_s = spec["stop"], spec["poll_s"]
    try:
        status.set("(starting)")
        if spec["setup"] is not None:
            spec["setup"]()
        stages = _pl.resolve_stages(spec["stages"])
        stages = [stages[i] for i in spec["indices"]]
        status.set("(waiting)")
        _pl.run_bin(b, stages, RingInbox(ring_in, stop, poll_s),
                    RingOutbox(ring_out, stop, poll_s, spec["min_bytes"]),
                    is_first=spec["is_first"], is_last=spec["is_last"], keep_keys=spec["keep_keys"],
                    detach=False, on_error=spec["on_error"], status=status,
                    worker=f"pipeline-bin{b} (pid {os.getpid()})")
    except KeyboardInterrupt:
        return
    except BaseException:  # noqa: BLE001 - a broken worker: report and let the consumer see it die
        msg = _tb.format_exc()
        with contextlib.suppress(Exception):
            ring_out.send_conn.send_bytes(_ABORT + pickle.dumps(RuntimeError(
                f"pipeline bin {b} (pid {os.getpid()}) failed outside a stage "
                f"(in {status.get() or 'its set-up'}):\n{msg}")))
        raise


def frame_parallel_main(spec: dict) -> None:
    """Body of one frame-parallel worker: all stages on its share of the frames, timed."""
    from needleloc import pipeline as _pl

    j = spec["worker"]
    if spec["dumps"] is not None:
        spec["dumps"].arm(j)
    if spec["setup"] is not None:
        spec["setup"]()
    try:
        stages = _pl.resolve_stages(spec["stages"])
    except BaseException:  # noqa: BLE001 - reported to the parent
        spec["out"].put((j, "error", _tb.format_exc()))
        spec["ready"].release()
        return
    frames = spec["frames"]
    spec["ready"].release()
    spec["go"].wait()
    t0 = time.perf_counter()
    for r in _pl.run_sequential(frames, stages, on_error="record"):
        if r.error is not None:
            spec["out"].put((j, "error", f"frame-parallel-{j}: stage {r.error_stage!r} failed on "
                                         f"frame {j + r.index * spec['n_workers']}:\n{r.traceback}"))
            return
    t1 = time.perf_counter()
    spec["out"].put((j, t0, t1))


class StackDumps:
    """Ask stuck worker processes for their Python stacks, keep the traces of crashed ones.

    ``arm(j)`` in worker ``j`` registers ``faulthandler`` on SIGUSR1 (its
    stacks on demand) and for fatal signals (its traceback when it crashes),
    each writing to a file of a temporary folder; ``collect(procs)`` in the
    parent signals the live ones, waits a moment and returns their stacks as
    text; ``crash(j)`` returns what a crashed worker wrote; ``cleanup()``
    removes the folder. Picklable (only the folder's path travels).
    """

    def __init__(self):
        self.dir = tempfile.mkdtemp(prefix="needleloc_stacks_")
        self._files = []

    def __getstate__(self):
        return {"dir": self.dir}

    def __setstate__(self, st):
        self.dir = st["dir"]
        self._files = []

    def arm(self, j: int) -> None:
        import faulthandler
        import signal

        f = open(os.path.join(self.dir, f"{j}.txt"), "w")
        c = open(os.path.join(self.dir, f"{j}.crash"), "w")
        self._files += [f, c]
        faulthandler.register(signal.SIGUSR1, file=f, all_threads=True)
        faulthandler.enable(file=c, all_threads=True)

    def collect(self, procs, wait_s: float = 0.5) -> str:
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

    def crash(self, j: int) -> str:
        with contextlib.suppress(OSError):
            with open(os.path.join(self.dir, f"{j}.crash")) as f:
                return f.read().strip()
        return ""

    def cleanup(self) -> None:
        import shutil

        shutil.rmtree(self.dir, ignore_errors=True)
