"""Generate a simulated needle-insertion sequence in ``data/sequence/`` with PyMUST.

A data generator, not part of the ``needleloc`` package: tests must never
import or run it (PyMUST is not a project dependency). It reuses the image
grid, probe, medium, needle model and processing chain of
``generate_samples.py`` (imported, not copied), so a frame of the sequence is
made like a sample image, except for a 20 dB lower electronic noise (see
``NOISE_RF_STD``); see ``data/README.md``.

What it makes
-------------
60 frames ``frame_000.png`` ... ``frame_059.png`` (640 x 480, 8-bit, 0.06 mm
per pixel) at 30 fps equivalent, and ``truth.json`` with the ground truth of
every frame. One medium (agar: dense speckle), the probe and the phantom do
not move, so every frame has the same scatterers and the same speckle; only
the electronic noise is drawn afresh for every frame (20 dB weaker than in
the samples, see ``NOISE_RF_STD``). A 22G needle enters
at the left border (pixel (0, 50), 4.5 mm deep) at ``angle_deg`` = 35 and

* frames 0-2 (``pre-insert``): no needle yet (``needle: false``): a clean
  reference for the frame differences of thesis eq. (14);
* frames 3-39 (``insert``): the tip advances 0.6 mm per frame (18 mm/s at
  30 fps) along the shaft, from 0.6 mm to 22.2 mm inside the image;
  frames 22-25 (``out-of-plane``) are the needle leaving the imaging plane:
  the needle echo is 26 dB down (``needle_rc_scale`` 0.05, below the
  speckle: invisible, ``visible: false``) while the tip keeps advancing
  (its true position is still recorded); frames 21 and 26 are the
  transitions (``needle_rc_scale`` 0.4, -8 dB, still visible);
* frames 40-47 (``hold``): the needle stops (tip at 22.2 mm);
* frames 48-59 (``retract``): it is pulled back 0.5 mm per frame, to 16.2 mm.

Speeds are constant within a phase and change abruptly between phases (a
constant-velocity Kalman model is exact inside a phase, wrong at its ends).

Needle model
------------
As in ``generate_samples.build_scatterers``: a 0.7 mm band of dense, strong,
randomly placed scatterers (``NEEDLE_DENSITY_PER_MM2``, Rayleigh RC of mean
``NEEDLE_RC * sqrt(cos 35 deg)``), from beyond the image border (the left
edge of the scatterer domain, x = -20.5 mm) to the tip, plus mild
reverberation (2 copies 0.6 mm and 1.2 mm deeper, amplitude 0.35 and 0.12).
The scatterer pattern is drawn ONCE in the needle's own frame (coordinate
``u`` along the shaft, 0 at the tip; ``v`` across) and moves with the
needle: in a frame with the tip at ``s`` mm from the entry point, a
scatterer ``(u, v)`` is at ``entry + (s + u) d + v n``, kept if it is inside
the domain (``s + u`` >= -1.62 mm). So consecutive frames show the same
needle sliding in, not a re-drawn one.

Efficiency: linearity
---------------------
``simus`` is linear in the scatterers (a sum over scatterers in the
frequency domain), so the RF of a frame is the RF of the medium (simulated
ONCE, about 22 000 scatterers) plus the RF of the needle scatterers of that
frame (at most about 3 000), plus fresh noise; ``rf2iq`` and DAS are linear
too, and one set of DAS matrices (``dasmtx``) serves every frame. Two
details keep the sum exact: ``simus`` chooses its frequency step (and so the
RF length) from the largest element-scatterer distance, so every needle
simulation gets one extra scatterer with RC = 0 at the medium's farthest
scatterer (same frequency grid, same RF length, no echo); and ``simus``
writes into its ``Options``, so each call gets a fresh one. ``simus`` also
zeroes samples below -100 dB of each RF's own maximum, which is the only
(negligible) departure from linearity. ``--check-linearity`` measures it on
a subset: simus(medium subset + needle) against simus(medium subset) +
simus(needle).

Determinism
-----------
Seeded ``numpy.random.default_rng`` only (no global random state): the
medium from ``SEED`` (via ``generate_samples.build_scatterers``), the needle
pattern from ``[SEED, 2]``, the noise of frame k from ``[SEED, 1, k]``, so a
frame re-rendered alone (``--frames``) is byte-identical. BLAS / OpenMP are
pinned to one thread. Needle RF is cached by tip position and scale (the
hold frames reuse it).

Other insertions (``--scenario``, options)
------------------------------------------
The schedule, medium, seed, angle, entry point, frame rate and speeds are a
:class:`Scenario`; the default one is ``data/sequence`` above (its frames
and ``truth.json`` are unchanged by the options). ``SCENARIOS`` holds the
named ones, ``--scenario NAME`` selects one (output ``data/NAME`` unless
``--out``), and every field can be overridden on the command line
(``--seed``, ``--medium``, ``--angle-deg``, ``--entry X Y``, ``--fps``,
``--start-mm``, ``--phases``, ``--out-of-plane``, ``--transition``).
``--phases`` is a comma-separated list of ``KIND:FRAMES[@MM_PER_FRAME]``
with KIND ``pre``, ``insert``, ``hold`` or ``retract``, e.g.
``pre:2,insert:14@0.8,hold:5,insert:8@0.5,retract:7@0.6``. A scenario's
options are written to ``truth.json`` (``scenario``, ``options``,
``command``), so the data say how they were made.

The named scenarios ``sequence_b``, ``sequence_c`` and ``sequence_d`` are
the unseen evaluation sequences of the tracker (issue 13): never tuned on.

Usage
-----
    python data/generate_sequence.py                  # all 60 frames, 1 process
    python data/generate_sequence.py --scenario sequence_b   # -> data/sequence_b
    python data/generate_sequence.py --frames 0-3,30  # some frames only
    python data/generate_sequence.py --list           # print the schedule
    python data/generate_sequence.py --verify         # check PNGs vs truth.json
    python data/generate_sequence.py --check-linearity
    python data/generate_sequence.py --out /tmp/seq   # another directory

Runtime (measured)
------------------
One process, one BLAS thread, on the 2-core machine with another job on the
other core: 194 s wall for the 60 frames (3 min 14 s): medium ``simus`` 46 s
(22 509 scatterers), ``dasmtx`` 4.7 s (14.2 million non-zeros, kept for all
frames), needle ``simus`` 136 s in all (0.4-4.3 s per frame, growing with the
inserted length: 270-3 003 scatterers with the reverberation copies; hold
frames and frame 59 reuse a cached RF), ``rf2iq`` + DAS + PNG about 0.1 s per
frame. ``--frames K`` alone takes about 55 s (the medium and the DAS
matrices are always made). ``runtime_s`` in ``truth.json`` has the numbers
of the last run.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import generate_samples as gs  # noqa: E402

OUT_DIR = Path(__file__).resolve().parent / "sequence"
DATA_DIR = Path(__file__).resolve().parent
TRUTH_NAME = "truth.json"

SEED = 700
MEDIUM = "agar"
FPS = 30.0
ANGLE_DEG = 35.0
ENTRY_PX = (0.0, 50.0)  # on the left border (x = 0), 4.5 mm deep

N_PRE = 3  # frames without a needle
INSERT_MM_PER_FRAME = 0.6
N_INSERT = 37  # frames 3..39 (out-of-plane ones included)
OUT_OF_PLANE = (22, 23, 24, 25)
TRANSITION = (21, 26)  # partly out of plane, still visible
OUT_OF_PLANE_RC_SCALE = 0.05  # -26 dB: below the speckle
TRANSITION_RC_SCALE = 0.4  # -8 dB
N_HOLD = 8
RETRACT_MM_PER_FRAME = 0.5
N_RETRACT = 12

# Electronic noise: 20 dB below generate_samples.NOISE_RF_STD. With the
# samples' level the TGC-amplified noise is only 6 dB below the agar speckle
# at 15 mm and above it below about 25 mm (measured: beamformed envelope
# medians, see data/README.md), so the deep "speckle" would change from frame
# to frame. With this level the speckle is 33 dB above the noise at the top
# and 17 dB at the bottom of the image, and stays the same in every frame.
NOISE_RF_STD = gs.NOISE_RF_STD / 10

REVERB_STEPS = 2
REVERB_STEP_MM = 0.6
REVERB_DECAY = 0.35  # amplitude factor per step

PHASE_KINDS = {"pre": "pre-insert", "insert": "insert", "hold": "hold", "retract": "retract"}


@dataclass(frozen=True)
class Scenario:
    """One insertion: medium, seed, geometry, frame rate and the motion schedule.

    ``phases``: ``(kind, frames, mm_per_frame)`` with kind ``pre`` (no needle,
    only before the first motion and with ``start_mm`` 0), ``insert``,
    ``hold`` or ``retract``. ``start_mm``: the tip's distance past the entry
    point before the first frame of the first motion phase (> 0: the needle
    is already in the image in frame 0). Frames in ``out_of_plane`` show the
    needle 26 dB down (invisible, phase ``out-of-plane``); those in
    ``transition`` 8 dB down (still visible).
    """

    name: str = "sequence"
    seed: int = SEED
    medium: str = MEDIUM
    fps: float = FPS
    angle_deg: float = ANGLE_DEG
    entry_px: tuple = ENTRY_PX
    start_mm: float = 0.0
    phases: tuple = (("pre", N_PRE, 0.0), ("insert", N_INSERT, INSERT_MM_PER_FRAME),
                     ("hold", N_HOLD, 0.0), ("retract", N_RETRACT, RETRACT_MM_PER_FRAME))
    out_of_plane: tuple = OUT_OF_PLANE
    transition: tuple = TRANSITION
    note: str = ""

    @property
    def n_frames(self) -> int:
        return int(sum(n for _, n, _ in self.phases))

    @property
    def direction(self) -> np.ndarray:
        return gs.shaft_direction(self.angle_deg)  # (dx, dy) = (dx, dz): square pixels

    @property
    def normal(self) -> np.ndarray:
        d = self.direction
        return np.array([-d[1], d[0]])

    @property
    def entry_mm(self) -> np.ndarray:
        return np.array(gs.px_to_mm(*self.entry_px))

    @property
    def is_default(self) -> bool:
        return self == DEFAULT_SCENARIO

    def options(self) -> dict:
        """The generator options of this scenario (written to truth.json)."""
        return {
            "seed": self.seed, "medium": self.medium, "fps": self.fps, "angle_deg": self.angle_deg,
            "entry_px": list(self.entry_px), "start_mm": self.start_mm,
            "phases": format_phases(self.phases), "out_of_plane": list(self.out_of_plane),
            "transition": list(self.transition),
        }

    def command(self, out: str | None = None, *, explicit: bool = False) -> str:
        """A command line that makes this scenario (``explicit``: every option spelled out)."""
        o = self.options()
        parts = ["python data/generate_sequence.py"]
        if not explicit and self.name in SCENARIOS and SCENARIOS[self.name] == self:
            parts.append(f"--scenario {self.name}")
        else:
            parts += [f"--seed {o['seed']}", f"--medium {o['medium']}", f"--fps {o['fps']:g}",
                      f"--angle-deg {o['angle_deg']:g}",
                      f"--entry {o['entry_px'][0]:g} {o['entry_px'][1]:g}",
                      f"--start-mm {o['start_mm']:g}", f"--phases {o['phases']}",
                      "--out-of-plane " + (",".join(map(str, o["out_of_plane"])) or "''"),
                      "--transition " + (",".join(map(str, o["transition"])) or "''")]
        if out:
            parts.append(f"--out {out}")
        return " ".join(parts)


def parse_phases(text: str) -> tuple:
    """``"pre:2,insert:14@0.8,hold:5"`` -> ``(("pre", 2, 0.0), ("insert", 14, 0.8), ("hold", 5, 0.0))``."""
    out = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        kind, _, rest = part.partition(":")
        n, _, v = rest.partition("@")
        if kind not in PHASE_KINDS or not n.isdigit() or int(n) < 1:
            raise SystemExit(f"bad phase {part!r}: KIND:FRAMES[@MM_PER_FRAME], KIND one of {sorted(PHASE_KINDS)}")
        speed = float(v) if v else 0.0
        if kind in ("insert", "retract") and not speed > 0:
            raise SystemExit(f"phase {part!r} needs a speed > 0 (mm per frame), e.g. {kind}:{n}@0.5")
        out.append((kind, int(n), speed))
    return tuple(out)


def format_phases(phases) -> str:
    return ",".join(f"{k}:{n}" + (f"@{v:g}" if k in ("insert", "retract") else "") for k, n, v in phases)


def parse_int_list(text: str) -> tuple:
    return tuple(int(v) for v in text.replace(" ", "").split(",") if v)


DEFAULT_SCENARIO = Scenario()

#: Named scenarios. ``sequence`` is data/sequence; ``sequence_b`` .. ``sequence_d`` are the
#: unseen evaluation sequences of the tracker (issue 13; other seeds, media, angles, speeds,
#: a pause, a retraction, out-of-plane frames).
SCENARIOS: dict[str, Scenario] = {
    "sequence": DEFAULT_SCENARIO,
    # from the right (142 deg = 38 deg below the horizontal), inhomogeneous agar-gelatin,
    # 20 fps, 0.8 mm/frame (16 mm/s), out of plane during the first insertion, a pause, a
    # slower second insertion and a retraction
    "sequence_b": Scenario(
        name="sequence_b", seed=811, medium="agar_gelatin", fps=20.0, angle_deg=142.0,
        entry_px=(639.0, 40.0), start_mm=0.0,
        phases=(("pre", 2, 0.0), ("insert", 14, 0.8), ("hold", 5, 0.0), ("insert", 8, 0.5),
                ("retract", 7, 0.6)),
        out_of_plane=(10, 11, 12), transition=(9, 13),
        note="right entry, agar-gelatin, pause and second insertion, retraction"),
    # from the left at a shallow 27 deg in sparse, dark gelatin, 15 fps, the needle already
    # 6 mm in at frame 0 (no needle-free reference), 0.9 mm/frame (13.5 mm/s), out of plane
    # twice (during the insertion and the retraction), a pause, a retraction
    "sequence_c": Scenario(
        name="sequence_c", seed=923, medium="gelatin", fps=15.0, angle_deg=27.0,
        entry_px=(0.0, 90.0), start_mm=6.0,
        phases=(("insert", 18, 0.9), ("hold", 4, 0.0), ("retract", 12, 0.7)),
        out_of_plane=(11, 12, 13, 29), transition=(10, 14, 28, 30),
        note="left entry, gelatin, needle in the first frame, pause, retraction"),
    # from the left at a steep 48 deg in agar, 25 fps, fast (1.1 mm/frame = 27.5 mm/s), a
    # long dropout (5 frames out of plane), a pause and a retraction
    "sequence_d": Scenario(
        name="sequence_d", seed=1031, medium="agar", fps=25.0, angle_deg=48.0,
        entry_px=(0.0, 30.0), start_mm=0.0,
        phases=(("pre", 2, 0.0), ("insert", 16, 1.1), ("hold", 6, 0.0), ("retract", 12, 0.8)),
        out_of_plane=(9, 10, 11, 12, 13), transition=(8, 14),
        note="left entry, agar, steep and fast, five frames out of plane, pause, retraction"),
    # development sequences of the tracker (tuning allowed, unlike b, c, d): other seeds,
    # media, angles and speeds; e drops out of plane two frames after the shaft appears
    # (the velocity is known from a few short-shaft tips only), f starts with 3 mm in
    "sequence_dev1": Scenario(
        name="sequence_dev1", seed=1207, medium="gelatin", fps=20.0, angle_deg=150.0,
        entry_px=(639.0, 60.0), start_mm=0.0,
        phases=(("pre", 2, 0.0), ("insert", 16, 0.7), ("hold", 4, 0.0), ("retract", 8, 0.6)),
        out_of_plane=(9, 10, 11), transition=(8, 12),
        note="development: right entry, gelatin, dropout just after the first detection, pause, retraction"),
    "sequence_dev2": Scenario(
        name="sequence_dev2", seed=1319, medium="agar_gelatin", fps=10.0, angle_deg=40.0,
        entry_px=(0.0, 50.0), start_mm=3.0,
        phases=(("insert", 14, 1.0), ("hold", 5, 0.0), ("insert", 6, 0.6), ("retract", 9, 0.9)),
        out_of_plane=(15, 16, 17), transition=(14, 18),
        note="development: left entry, agar-gelatin, 3 mm in at frame 0, dropout in the pause, retraction"),
}


@dataclass(frozen=True)
class FrameState:
    frame: int
    phase: str
    needle: bool
    s_mm: float | None = None  # tip distance from the entry point along the shaft
    rc_scale: float = 1.0

    @property
    def visible(self) -> bool:
        return self.needle and self.phase != "out-of-plane"


def schedule(scn: Scenario = DEFAULT_SCENARIO) -> list[FrameState]:
    """The frames of a scenario (for the default one: 3 pre, 37 insert, 8 hold, 12 retract)."""
    out: list[FrameState] = []
    k = 0
    s = float(scn.start_mm)
    moved = s > 0
    oop, trans = set(scn.out_of_plane), set(scn.transition)
    for kind, n, v in scn.phases:
        if kind == "pre":
            if moved:
                raise SystemExit("a 'pre' phase (no needle) must come before the needle enters "
                                 "(and needs --start-mm 0)")
            out += [FrameState(k + i, "pre-insert", False, None, 0.0) for i in range(n)]
            k += n
            continue
        s0 = s
        for i in range(1, n + 1):
            if kind == "insert":
                s = round(s0 + v * i, 9)
            elif kind == "retract":
                s = round(s0 - v * i, 9)
            if not s > 0:
                raise SystemExit(f"frame {k}: the tip would leave the image (s = {s} mm)")
            moved = True
            if k in oop:
                out.append(FrameState(k, "out-of-plane", True, s, OUT_OF_PLANE_RC_SCALE))
            else:
                out.append(FrameState(k, kind, True, s, TRANSITION_RC_SCALE if k in trans else 1.0))
            k += 1
        if kind == "hold" and not moved:
            raise SystemExit("a 'hold' phase needs the needle in the image")
    return out


# --------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------
DIR = DEFAULT_SCENARIO.direction
NORMAL = DEFAULT_SCENARIO.normal
ENTRY_MM = DEFAULT_SCENARIO.entry_mm


def back_extension_mm(scn: Scenario = DEFAULT_SCENARIO) -> float:
    """Shaft length from the entry point back to the edge of the scatterer domain."""
    d, e = scn.direction, scn.entry_mm
    lens = [(e[1] - gs.SHAFT_MIN_Z_MM) / d[1]]
    if d[0] > 0:
        lens.append((e[0] - gs.DOMAIN_X_MM[0]) / d[0])
    elif d[0] < 0:
        lens.append((e[0] - gs.DOMAIN_X_MM[1]) / d[0])
    return float(min(lens))


def tip_mm(s_mm: float, scn: Scenario = DEFAULT_SCENARIO) -> np.ndarray:
    return scn.entry_mm + s_mm * scn.direction


def tip_px(s_mm: float, scn: Scenario = DEFAULT_SCENARIO) -> np.ndarray:
    return np.array(scn.entry_px) + (s_mm / gs.PIXEL_MM) * scn.direction


# --------------------------------------------------------------------------
# Scatterers
# --------------------------------------------------------------------------
def medium_scatterers(scn: Scenario = DEFAULT_SCENARIO):
    """The medium (same for every frame): generate_samples' model, no needle."""
    spec = gs.Spec("sequence_medium", scn.medium, scn.seed)
    return gs.build_scatterers(spec, np.random.default_rng(scn.seed))


@dataclass(frozen=True)
class NeedlePattern:
    """Needle scatterers in the needle's frame: u along the shaft (0 = tip), v across."""

    u: np.ndarray
    v: np.ndarray
    rc: np.ndarray
    reverb_amp: tuple[float, ...]


def needle_pattern(max_s_mm: float, scn: Scenario = DEFAULT_SCENARIO) -> NeedlePattern:
    rng = np.random.default_rng([scn.seed, 2])
    length = max_s_mm + back_extension_mm(scn)
    n = int(round(gs.NEEDLE_DENSITY_PER_MM2 * gs.NEEDLE_THICKNESS_MM * length))
    u = rng.uniform(-length, 0.0, n)
    v = rng.uniform(-gs.NEEDLE_THICKNESS_MM / 2, gs.NEEDLE_THICKNESS_MM / 2, n)
    d = scn.direction
    steep = math.degrees(math.atan2(abs(d[1]), abs(d[0])))
    rc = gs._rayleigh(rng, n, gs.NEEDLE_RC * math.sqrt(math.cos(math.radians(steep))))
    amps = tuple(REVERB_DECAY**k for k in range(1, REVERB_STEPS + 1))
    return NeedlePattern(u, v, rc, amps)


def needle_scatterers(pat: NeedlePattern, s_mm: float, rc_scale: float,
                      scn: Scenario = DEFAULT_SCENARIO):
    """Positions (mm) and RC of the needle (shaft + reverberation) with the tip at ``s_mm``."""
    keep = s_mm + pat.u >= -back_extension_mm(scn)
    along = s_mm + pat.u[keep]
    v = pat.v[keep]
    d, nrm, e = scn.direction, scn.normal, scn.entry_mm
    x = e[0] + along * d[0] + v * nrm[0]
    z = e[1] + along * d[1] + v * nrm[1]
    rc = pat.rc[keep] * rc_scale
    xs, zs, rcs = [x], [z], [rc]
    for k, a in enumerate(pat.reverb_amp, start=1):
        xs.append(x)
        zs.append(z + k * REVERB_STEP_MM)
        rcs.append(rc * a)
    return np.concatenate(xs), np.concatenate(zs), np.concatenate(rcs)


def max_element_distance(x_mm, z_mm, param) -> tuple[float, int]:
    """Largest element-scatterer distance (m) as ``simus`` computes it, and its scatterer."""
    xe, ze, _, _ = param.getElementPositions()
    d2 = (x_mm.reshape(-1, 1) * 1e-3 - xe) ** 2 + (z_mm.reshape(-1, 1) * 1e-3 - ze) ** 2
    i = int(np.argmax(d2.max(axis=1)))
    return float(np.sqrt(d2.max())), i


class Simulator:
    """Medium RF (once), DAS matrices (once), needle RF per frame (cached)."""

    def __init__(self, log=print, scn: Scenario = DEFAULT_SCENARIO):
        import pymust

        self.pymust = pymust
        self.scn = scn
        self.times = {}
        t0 = time.perf_counter()
        self.param, self.txdel = gs.make_param(scn.medium)
        xm, zm, rcm = medium_scatterers(scn)
        self.n_medium = len(rcm)
        self.max_d, i = max_element_distance(xm, zm, self.param)
        self.anchor = (xm[i : i + 1], zm[i : i + 1])  # RC = 0 in needle simulations
        self.rf_medium = gs.simulate_rf(xm, zm, rcm, self.txdel, self.param)
        self.times["medium_simus"] = time.perf_counter() - t0
        log(f"medium: {self.n_medium} scatterers, simus {self.times['medium_simus']:.1f} s, RF {self.rf_medium.shape}")
        t0 = time.perf_counter()
        iq_shape = self.pymust.rf2iq(self.rf_medium, self.param).shape
        self.das = list(gs.das_blocks(iq_shape, self.txdel, self.param))
        self.times["dasmtx"] = time.perf_counter() - t0
        nnz = sum(M.nnz for _, M in self.das)
        log(f"DAS matrices: {nnz} non-zeros, {self.times['dasmtx']:.1f} s")
        s_max = max(st.s_mm for st in schedule(scn) if st.needle)
        self.pattern = needle_pattern(s_max, scn)
        self._cache: dict[tuple[float, float], tuple[np.ndarray, int]] = {}
        self.times["needle_simus"] = 0.0

    def needle_rf(self, st: FrameState) -> tuple[np.ndarray, int]:
        if not st.needle or st.rc_scale == 0:
            return np.zeros_like(self.rf_medium), 0
        key = (st.s_mm, st.rc_scale)
        if key not in self._cache:
            t0 = time.perf_counter()
            x, z, rc = needle_scatterers(self.pattern, st.s_mm, st.rc_scale, self.scn)
            d, _ = max_element_distance(x, z, self.param)
            assert d <= self.max_d, "needle beyond the medium's farthest scatterer"
            x = np.concatenate([x, self.anchor[0]])
            z = np.concatenate([z, self.anchor[1]])
            rc = np.concatenate([rc, [0.0]])
            rf = gs.simulate_rf(x, z, rc, self.txdel, self.param)
            assert rf.shape == self.rf_medium.shape, (rf.shape, self.rf_medium.shape)
            self._cache[key] = (rf, len(rc) - 1)
            self.times["needle_simus"] += time.perf_counter() - t0
        return self._cache[key]

    def render(self, st: FrameState) -> tuple[np.ndarray, int]:
        rf_n, n = self.needle_rf(st)
        RF = self.rf_medium + rf_n
        if NOISE_RF_STD > 0:
            RF = RF + np.random.default_rng([self.scn.seed, 1, st.frame]).normal(0.0, NOISE_RF_STD, RF.shape)
        IQ = self.pymust.rf2iq(RF, self.param)
        env = gs.envelope(gs.das_apply(IQ, self.das), self.scn.medium, self.param)
        return gs.log_compress(env), n


# --------------------------------------------------------------------------
# Ground truth
# --------------------------------------------------------------------------
def frame_name(k: int) -> str:
    return f"frame_{k:03d}.png"


def frame_record(st: FrameState, scn: Scenario = DEFAULT_SCENARIO) -> dict:
    rec = {
        "frame": st.frame,
        "image": frame_name(st.frame),
        "t_s": round(st.frame / scn.fps, 6),
        "visible": st.visible,
        "needle": st.needle,
    }
    if st.needle:
        tp = tip_px(st.s_mm, scn)
        if not (0 <= tp[0] <= gs.WIDTH - 1 and 0 <= tp[1] <= gs.HEIGHT - 1):
            raise SystemExit(f"frame {st.frame}: tip {tp.round(1).tolist()} px outside the image")
        entry = gs.entry_point(tp, scn.angle_deg)
        assert abs(entry[0] - scn.entry_px[0]) < 1e-6 and abs(entry[1] - scn.entry_px[1]) < 1e-6, entry
        ang = math.degrees(math.atan2(tp[1] - entry[1], tp[0] - entry[0])) % 180.0
        assert abs(ang - scn.angle_deg) < 1e-9
        tm = tip_mm(st.s_mm, scn)
        rec.update(
            entry=[round(entry[0], 3), round(entry[1], 3)],
            tip=[round(float(tp[0]), 3), round(float(tp[1]), 3)],
            tip_mm=[round(float(tm[0]), 4), round(float(tm[1]), 4)],
        )
    rec["phase"] = st.phase
    if st.needle:
        rec["inserted_mm"] = round(st.s_mm, 4)  # tip distance from the entry point
        rec["visible_length_px"] = round(st.s_mm / gs.PIXEL_MM, 2)
        rec["needle_rc_scale"] = st.rc_scale
    return rec


def truth_header(scn: Scenario = DEFAULT_SCENARIO) -> dict:
    med = gs.MEDIA[scn.medium]
    head = {
        "pixel_mm": gs.PIXEL_MM,
        "width": gs.WIDTH,
        "height": gs.HEIGHT,
        "fps": scn.fps,
        "probe": gs.PROBE,
        "medium": scn.medium,
        "c_m_per_s": med.c_m_per_s,
        "attenuation_db_per_cm_mhz": med.attenuation_db_per_cm_mhz,
        "first_row_depth_mm": gs.FIRST_ROW_MM,
        "x0_mm": round(gs.X0_MM, 6),
        "angle_deg": scn.angle_deg,
        "generator": "data/generate_sequence.py",
        "pymust_version": "0.1.9",
        "coordinates": (
            "pixels: x = column (right), y = row (down), origin at the centre of the "
            "top-left pixel; x_mm = x0_mm + pixel_mm * x, z_mm = first_row_depth_mm + "
            "pixel_mm * y (x_mm = 0 at the array centre, z_mm = depth below the array)"
        ),
        "angle_convention": "angle_deg = atan2(dy, dx) mod 180 of the shaft direction entry -> tip",
        "transmit": "one plane wave, 0 deg",
        "dynamic_range_db": gs.DR_DB,
        "motion": {
            "insert_mm_per_frame": INSERT_MM_PER_FRAME,
            "insert_mm_per_s": round(INSERT_MM_PER_FRAME * FPS, 6),
            "retract_mm_per_frame": RETRACT_MM_PER_FRAME,
            "retract_mm_per_s": round(RETRACT_MM_PER_FRAME * FPS, 6),
            "note": "tip moves along the fixed shaft line; probe and phantom do not move",
        },
        "out_of_plane_rc_scale": OUT_OF_PLANE_RC_SCALE,
        "noise_rf_std": NOISE_RF_STD,
        "reverberation": {"steps": REVERB_STEPS, "step_mm": REVERB_STEP_MM, "decay_per_step": REVERB_DECAY},
        "seed": scn.seed,
        "n_frames": len(schedule(scn)),
        "frames": [],
    }
    if not scn.is_default:
        head["motion"] = {
            "phases": [{"kind": PHASE_KINDS[k], "frames": n,
                        **({"mm_per_frame": v, "mm_per_s": round(v * scn.fps, 6)}
                           if k in ("insert", "retract") else {})} for k, n, v in scn.phases],
            "start_mm": scn.start_mm,
            "out_of_plane_frames": list(scn.out_of_plane),
            "transition_frames": list(scn.transition),
            "note": "tip moves along the fixed shaft line; probe and phantom do not move",
        }
        frames = head.pop("frames")
        head.update(scenario=scn.name, note=scn.note, options=scn.options(),
                    command=scn.command(), command_explicit=scn.command(f"data/{scn.name}", explicit=True),
                    frames=frames)
    return head


def write_truth(out_dir: Path, runtimes: dict, extra: dict, scn: Scenario = DEFAULT_SCENARIO) -> None:
    truth = truth_header(scn)
    truth.update(extra)
    for st in schedule(scn):
        rec = frame_record(st, scn)
        if st.frame in runtimes:
            rec.update(runtimes[st.frame])
        truth["frames"].append(rec)
    tmp = out_dir / (TRUTH_NAME + ".tmp")
    tmp.write_text(json.dumps(truth, indent=1) + "\n")
    os.replace(tmp, out_dir / TRUTH_NAME)


# --------------------------------------------------------------------------
# Verification on the written PNGs (--verify)
# --------------------------------------------------------------------------
def _axis_coords(rec: dict, shape):
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    tip = np.array(rec["tip"], float)
    d = gs.shaft_direction(rec.get("angle_deg", ANGLE_DEG))
    n = np.array([-d[1], d[0]]) if d[0] >= 0 else np.array([d[1], -d[0]])
    rel = np.stack([xx - tip[0], yy - tip[1]], -1)
    return rel @ d, rel @ n  # u (0 at the tip), v (positive = deeper)


def _diff_tip(diff: np.ndarray, rec: dict) -> float:
    """Step fit of the difference image along the true axis (|v| <= 3), 0 = true tip."""
    u, v = _axis_coords(rec, diff.shape)
    length = rec["visible_length_px"]
    us = np.arange(-int(min(length, 60)) + 2, 41)
    band = np.abs(v) <= 3
    along = np.array([diff[band & (np.abs(u - k) <= 0.5)].mean() for k in us])
    return gs._step_fit(us, along)


def pca_angle(diff: np.ndarray, thresh: float) -> tuple[float, int]:
    """Thesis eq. (14)-(19) on a difference image: angle (angle_deg convention).

    Smoothing (Gaussian, sigma 2 px), thresholding at ``thresh`` grey levels,
    a morphological opening (5 x 5) and the largest connected component, then
    the major principal axis of the white pixels. Returns (angle, pixels).
    """
    import cv2

    sm = cv2.GaussianBlur(diff.astype(np.float64), (0, 0), 2.0)
    bw = (sm > thresh).astype(np.uint8)
    bw = cv2.morphologyEx(bw, cv2.MORPH_OPEN, np.ones((5, 5), np.uint8))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(bw, connectivity=8)
    if n < 2:
        return float("nan"), 0
    big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    ys, xs = np.nonzero(lab == big)
    cov = np.cov(np.stack([xs, ys]), bias=True)  # eq. (15)-(16)
    w, vecs = np.linalg.eigh(cov)
    vx, vy = vecs[:, np.argmax(w)]  # eq. (17)
    return math.degrees(math.atan2(vy, vx)) % 180.0, len(xs)


# Pass criteria of --verify (visible needles with a shaft of >= 80 px; see data/README.md).
MAX_BAND_OFFSET_PX = 2.0  # |band centre - true axis| (mild reverberation moves it deeper)
TIP_U_RANGE_PX = (-3.0, 12.0)  # band end - true tip along the axis (PSF blur: positive)
MIN_CORR_FAR = 0.9  # speckle far from the needle vs the needle-free reference
MAX_INVISIBLE_RATIO = 1.25  # shaft / background median grey for out-of-plane frames
MAX_PCA_ERR_DEG = 2.0
MIN_PCA_GROWTH_MM = 3.0  # eq. 14 pairs: at least this much more needle in the later frame


def verify(out_dir: Path) -> int:
    from PIL import Image

    truth = json.loads((out_dir / TRUTH_NAME).read_text())
    imgs = {}
    for rec in truth["frames"]:
        img = np.asarray(Image.open(out_dir / rec["image"]))
        assert img.shape == (truth["height"], truth["width"]) and img.dtype == np.uint8, rec["image"]
        imgs[rec["frame"]] = img.astype(np.float64)
    ref_frames = [r["frame"] for r in truth["frames"] if not r["needle"]] or [truth["frames"][0]["frame"]]
    # Reference: the first needle-free frame (others are compared with it too); with the needle
    # in every frame, the first frame (its differences then show only the motion since then).
    ref = imgs[ref_frames[0]]
    # Region far from the needle path (> 60 px on the shallow side of the line
    # or > 80 px on the deep side): the speckle must be the same in every frame.
    any_rec = dict(next(r for r in truth["frames"] if r["needle"]), angle_deg=truth["angle_deg"])
    _, v_line = _axis_coords(any_rec, ref.shape)
    far = (v_line < -60) | (v_line > 80)
    corrs, fails = [], 0
    transition = set((truth.get("motion") or {}).get("transition_frames") or [])
    for rec in truth["frames"]:
        k = rec["frame"]
        img = imgs[k]
        diff = img - ref
        line = f"{rec['image']} {rec['phase']:12s}"
        if k != ref_frames[0]:
            corr = float(np.corrcoef(img[far], ref[far])[0, 1])
            corrs.append(corr)
            line += f" corr_far={corr:.4f}" + ("" if corr >= MIN_CORR_FAR else " <-- FAIL")
            fails += corr < MIN_CORR_FAR
        line += f" mean={img.mean():5.1f}"
        if rec["needle"]:
            r = dict(rec, angle_deg=truth["angle_deg"])
            u, v = _axis_coords(r, img.shape)
            L = rec["visible_length_px"]
            if L >= 20:
                shaft = (u < -5) & (u > -L + 5) & (np.abs(v) <= 3)
                bg = (u < -5) & (u > -L + 5) & (v < -40) & (v > -80)
                bg_med = np.median(img[bg]) if bg.any() else np.median(ref[far])
                raw = float(np.median(img[shaft]) / max(bg_med, 1.0))
                dshaft = float(np.mean(diff[shaft]))
                line += f" L={L:6.1f} raw_ratio={raw:4.2f} diff_shaft={dshaft:5.1f}"
                line += f" diff_tip_u={_diff_tip(diff, r):5.1f}"
            else:
                line += f" L={L:6.1f} (too short to check)"
            if L >= 80:
                vi = gs.verify_image(img.astype(np.uint8), r)
                line += f" v_peak={vi['v_peak_px']:5.2f} width={vi['band_width_px']:4.1f} tip_u={vi['tip_u_px']:5.1f}"
                line += f" gabor_ratio={vi['gabor_ratio']:4.2f}"
                if rec["visible"]:
                    # a transition frame (half out of plane) is dimmer: its band may end early
                    ok = (abs(vi["v_peak_px"]) <= MAX_BAND_OFFSET_PX
                          and (rec["frame"] in transition
                               or TIP_U_RANGE_PX[0] <= vi["tip_u_px"] <= TIP_U_RANGE_PX[1]))
                    fails += not ok
                    line += "" if ok else "  <-- FAIL"
            if not rec["visible"]:
                ok = raw < MAX_INVISIBLE_RATIO
                fails += not ok
                line += "  (invisible: ok)" if ok else "  <-- FAIL (should be invisible)"
        print(line, flush=True)
    # Thesis eq. (14): frames k apart (k = fps: one second), binarized, PCA. The sequence angle
    # is the beginning of the insertion's (thesis 4.2.2): pairs within the first insertion (and
    # the frames before it; a dropout between them is allowed, not at either end), and at least
    # MIN_PCA_GROWTH_MM more needle in the later one (a pair across a pause, a dropout or a
    # retraction shows none, or not the shaft alone)
    k = int(round(truth["fps"]))
    recs = {r["frame"]: r for r in truth["frames"]}

    def grown(a, b):
        span = [recs.get(j) for j in range(a, b + 1)]
        if any(r is None or r["phase"] not in ("pre-insert", "insert", "out-of-plane") for r in span):
            return False
        ra, rb = span[0], span[-1]
        if not rb["visible"] or (ra["needle"] and not ra["visible"]):
            return False
        before = (ra.get("inserted_mm") or 0.0) if ra["needle"] else 0.0
        return (rb.get("inserted_mm") or 0.0) - before >= MIN_PCA_GROWTH_MM

    pairs = [(a, a + k) for a in sorted(imgs) if a + k in imgs and grown(a, a + k)]
    if len(pairs) > 5:
        pairs = [pairs[i] for i in np.linspace(0, len(pairs) - 1, 5).round().astype(int)]
    if not pairs:
        print(f"eq.14: no pair of frames {k} apart with {MIN_PCA_GROWTH_MM:g} mm more needle in the "
              "later one (nothing to check)")
    for a, b in pairs:
        ang, npx = pca_angle(imgs[b] - imgs[a], 40.0)
        err = abs((ang - truth["angle_deg"] + 90) % 180 - 90)
        ok = err <= MAX_PCA_ERR_DEG
        fails += not ok
        print(f"eq.14 difference frame {b} - frame {a}: PCA angle {ang:.2f} deg "
              f"(true {truth['angle_deg']}), {npx} px" + ("" if ok else "  <-- FAIL"), flush=True)
    print(f"correlation with frame {ref_frames[0]} far from the needle: min {min(corrs):.4f}, "
          f"median {np.median(corrs):.4f}")
    print("OK" if fails == 0 else f"{fails} FAIL(s)")
    return 0 if fails == 0 else 1


# --------------------------------------------------------------------------
# Linearity check (--check-linearity)
# --------------------------------------------------------------------------
def check_linearity() -> int:
    param, txdel = gs.make_param(MEDIUM)
    xm, zm, rcm = medium_scatterers()
    _, i = max_element_distance(xm, zm, param)
    sub = np.unique(np.r_[np.arange(0, len(rcm), 40), i])  # ~560 medium scatterers + the farthest
    xa, za, ra = xm[sub], zm[sub], rcm[sub]
    s_max = max(st.s_mm for st in schedule() if st.needle)
    xn, zn, rn = needle_scatterers(needle_pattern(s_max), 12.0, 1.0)
    rf_a = gs.simulate_rf(xa, za, ra, txdel, param)
    rf_n = gs.simulate_rf(np.r_[xn, xm[i]], np.r_[zn, zm[i]], np.r_[rn, 0.0], txdel, param)
    rf_all = gs.simulate_rf(np.r_[xa, xn], np.r_[za, zn], np.r_[ra, rn], txdel, param)
    err = np.abs(rf_all - (rf_a + rf_n)).max() / np.abs(rf_all).max()
    print(f"{len(ra)} medium + {len(rn)} needle scatterers; RF shapes {rf_a.shape} {rf_n.shape} {rf_all.shape}")
    print(f"max |simus(A+B) - simus(A) - simus(B)| / max |simus(A+B)| = {err:.2e}")
    return 0 if err < 1e-4 else 1


# --------------------------------------------------------------------------
def parse_frames(text: str, n: int) -> list[int]:
    out = set()
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out.update(range(int(a), int(b) + 1))
        elif part:
            out.add(int(part))
    bad = [k for k in out if not 0 <= k < n]
    if bad:
        raise SystemExit(f"frame(s) out of range: {sorted(bad)}")
    return sorted(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", default="", help="frames to render, e.g. 0-3,30 (default: all)")
    ap.add_argument("--out", type=Path, default=None,
                    help="output directory (default data/sequence, or data/NAME for --scenario NAME)")
    ap.add_argument("--list", action="store_true", help="print the schedule and exit")
    ap.add_argument("--verify", action="store_true", help="check the written frames against truth.json and exit")
    ap.add_argument("--check-linearity", action="store_true", help="check simus linearity on a subset and exit")
    ap.add_argument("--scenario", choices=sorted(SCENARIOS), default="sequence",
                    help="a named scenario (default: data/sequence); the options below override its fields")
    ap.add_argument("--seed", type=int, default=None, help="seed of the medium, the needle pattern and the noise")
    ap.add_argument("--medium", choices=sorted(gs.MEDIA), default=None, help="phantom medium")
    ap.add_argument("--fps", type=float, default=None, help="frame rate (frames/s)")
    ap.add_argument("--angle-deg", type=float, default=None, help="shaft angle, atan2(dy, dx) mod 180")
    ap.add_argument("--entry", type=float, nargs=2, default=None, metavar=("X", "Y"),
                    help="entry point on the image border (px)")
    ap.add_argument("--start-mm", type=float, default=None,
                    help="tip past the entry point before the first motion frame (mm; > 0: needle in frame 0)")
    ap.add_argument("--phases", default=None, help="motion schedule, e.g. pre:2,insert:14@0.8,hold:5,retract:7@0.6")
    ap.add_argument("--out-of-plane", default=None, help="frames with the needle out of plane, e.g. 10,11,12")
    ap.add_argument("--transition", default=None, help="frames half out of plane (still visible)")
    args = ap.parse_args(argv)

    import dataclasses

    scn = SCENARIOS[args.scenario]
    over = {}
    for key, val in (("seed", args.seed), ("medium", args.medium), ("fps", args.fps),
                     ("angle_deg", args.angle_deg), ("start_mm", args.start_mm)):
        if val is not None:
            over[key] = val
    if args.entry is not None:
        over["entry_px"] = tuple(args.entry)
    if args.phases is not None:
        over["phases"] = parse_phases(args.phases)
    if args.out_of_plane is not None:
        over["out_of_plane"] = parse_int_list(args.out_of_plane)
    if args.transition is not None:
        over["transition"] = parse_int_list(args.transition)
    if over:
        scn = dataclasses.replace(scn, name="custom" if args.scenario == "sequence" else args.scenario + "_custom",
                                  note="custom options", **over)
    if args.out is None:
        args.out = DATA_DIR / scn.name if scn.name in SCENARIOS else None
        if args.out is None:
            raise SystemExit("custom options: give --out DIR")
    sched = schedule(scn)
    if args.list:
        for st in sched:
            print(json.dumps(frame_record(st, scn)))
        return 0
    if args.verify:
        return verify(args.out)
    if args.check_linearity:
        return check_linearity()

    todo = parse_frames(args.frames, len(sched)) if args.frames else [st.frame for st in sched]
    out_dir = args.out
    out_dir.mkdir(parents=True, exist_ok=True)
    runtimes: dict[int, dict] = {}
    old = {}
    p = out_dir / TRUTH_NAME
    if p.exists():  # keep the per-frame records of frames not re-rendered
        old_truth = json.loads(p.read_text())
        old = {r["frame"]: {k: r[k] for k in ("runtime_s", "n_needle_scatterers") if k in r}
               for r in old_truth.get("frames", [])}
        runtimes.update(old)

    t_start = time.perf_counter()
    sim = Simulator(log=lambda m: print(m, flush=True), scn=scn)
    for k in todo:
        t0 = time.perf_counter()
        img, n = sim.render(sched[k])
        gs.write_png(out_dir / frame_name(k), img)
        runtimes[k] = {"n_needle_scatterers": n, "runtime_s": round(time.perf_counter() - t0, 2)}
        print(f"  {frame_name(k)} {sched[k].phase:12s} {n:5d} needle scatterers {runtimes[k]['runtime_s']:6.2f} s",
              flush=True)
    total = time.perf_counter() - t_start
    extra = {
        "n_medium_scatterers": sim.n_medium,
        "runtime_s": {
            "frames_rendered": len(todo),
            "medium_simus": round(sim.times["medium_simus"], 1),
            "dasmtx": round(sim.times["dasmtx"], 1),
            "needle_simus": round(sim.times["needle_simus"], 1),
            "total": round(total, 1),
            "note": "1 process, 1 BLAS thread; per-frame runtime_s includes the needle simus (about 0.1 s when its RF is cached)",
        },
    }
    write_truth(out_dir, runtimes, extra, scn)
    print(f"total wall time {total:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
