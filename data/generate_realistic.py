"""Generate the realistic B-mode image sets in ``data/realistic/`` with PyMUST.

This script is a *data generator*, not part of the ``needleloc`` package: the
tests must never import or run it (PyMUST is not a project dependency). It
needs PyMUST 0.1.9 (``.venv-sim``, ``make .venv-sim/.installed``) and
imports helpers of ``generate_samples.py`` (grid of the linear sets,
``shaft_direction``, ``entry_point``, ``log_compress``, ``write_png``,
``_rayleigh``, ``_step_fit``); see ``data/README.md``.

What it makes
-------------
Six image sets, three kinds x (a development set ``dev`` and an evaluation
set ``eval``), each in its own folder ``data/realistic/<kind>_<split>/`` with
30 PNGs (24 with a needle, 6 without), 640 x 480 (width x height), 8-bit
greyscale, and a ``truth.json``:

* ``linear``: L11-5v linear array (7.6 MHz), 3 compounded plane waves,
  speckle media (gel, agar, tissue-like; eval also fibrous muscle), one or
  two thin bright specular membranes / fascia (tilted up to 12-15 deg,
  slightly curved, sometimes ending inside the image) with a partial
  acoustic shadow below, sometimes a thicker bottom layer; in half of the
  needle images an anechoic water gap at the top that the needle crosses
  invisibly, so that the visible shaft starts inside the image.
* ``convex``: C5-2v convex array (3.57 MHz), 3 compounded diverging waves
  (eval: also a single one), the sector beamformed directly on the
  Cartesian pixel grid (no separate scan conversion), black outside the fan;
  a phantom with a bright container bottom (flat or curved) and / or a
  bright horizontal membrane; a faint needle above them, entering from the
  side edge of the fan or below a water gap.
* ``artefacts``: the hard cases, L11-5v, ONE 0-degree plane wave: steep
  needles (45-55 / 125-135 deg) with strong echoes in water-like media (the
  plane-wave edge-wave haze / wedge below the shaft), shallow needles
  (10-25 / 155-170 deg) 1-3 mm above a bright bottom layer (full width, or
  only below part of the shaft), needles crossing a membrane; no-needle
  frames with strong point targets / wires in cross-section (plane-wave
  arcs and edge-wave streaks) above a bright bottom layer, or a long tilted
  (20-35 deg) step edge (bright tissue below it, not a thin ridge).

The scene parameters of every image are drawn from the set's own seed
(``SET_SEEDS``) by ``plan_*``; the eval sets use other seeds, other ranges
(``PLAN_CFG``, ``MEDIA``), other transmits and eval-only media (linear:
``muscle``; convex: ``cyst_phantom``; artefacts: ``water_glycerol``) and
another convex fan geometry. The eval sets must never be used for tuning.
``python data/generate_realistic.py --list`` prints every plan.

Geometry
--------
Pixel ``(x, y)``: x = column to the right, y = row down, origin at the
centre of the top-left pixel; ``x_mm = x0_mm + pixel_mm * x``,
``z_mm = first_row_depth_mm + pixel_mm * y`` (x_mm = 0 on the array axis).

* linear / artefacts: the grid of ``data/samples`` (0.06 mm/px, 38.4 x
  28.8 mm, first row 1.5 mm deep, ``x0_mm`` = -19.17).
* convex (PyMUST frame: z = 0 on the chord through the end elements; the
  centre of curvature, the fan apex, at (0, -h), h = 39.44 mm; the probe
  surface is the arc r = R = 49.57 mm around it): the fan is
  R <= r <= R + 64 mm, |theta| <= half angle; dev 0.18 mm/px, half angle
  30 deg; eval 0.19 mm/px, 32 deg (the C5-2v spans +-37.3 deg). The whole
  fan lies inside the image; ``truth.json`` gives ``fan`` (``apex_xy`` in px,
  ``radius_min_px``, ``radius_max_px``, ``half_angle_deg``). DAS is evaluated
  exactly at the pixel centres inside the fan; outside the image is 0.

Ground truth: ``tip`` = end of the shaft band; ``entry`` = proximal end of
the VISIBLE segment: the border crossing (linear), the fan-edge crossing
(convex; the shaft continues outside the fan), or the point where the shaft
leaves the water gap and enters the scattering medium (``entry_at`` =
``water_gap``); ``angle_deg = atan2(dy, dx) mod 180`` of entry -> tip.

Physical model (2-D scatterers, y = 0)
--------------------------------------
* Media: uniform random scatterers with Rayleigh reflection coefficients
  (density and strength per medium, drawn per image from the set's range),
  a smooth random +-dB modulation (Gaussian blobs) for tissue-like media;
  muscle: 14-25 short (2.5-9 mm) thin bright septa within +-8 deg of a
  common direction near horizontal; cyst phantom: 2-4 anechoic disks;
  water-glycerol: sparse bright particles. The convex densities are about a
  quarter of the linear ones (the resolution cell at 3.57 MHz is ~4.5x
  larger). Speed of sound ``param.c`` = the medium's (simus and DAS), so the
  geometry is exact; attenuation ``param.attenuation``.
* Membranes / fascia: thin bands (0.3-1.1 mm) of dense strong scatterers
  along z = z0 + tan(tilt) x + sag (x / 20 mm)^2, brightness varying
  smoothly along them (+-1.5-3.5 dB); below them the medium and the needle
  are weakened (partial shadow, x0.35-0.85, in 80 % of them).
  Bottom layers (container / tank bottom): 1.5-4 mm thick, little below.
* Water gap: no scatterers above the gel surface (z = z0 + tan(tilt) x),
  optionally a weak interface echo; the needle has no echo in the gap.
* Needle: a 0.7 (22G), 1.0 (20G) or 1.2 mm (18G) thick band of dense strong
  random scatterers from beyond the visible entry to the tip, dimmed by
  cos(steepness)^0.75 (specular loss; not in the strong artefact needles),
  a smooth random amplitude variation along the shaft (+-1.5-4 dB, 1.5-5 mm
  correlation), 0-3 dimmer gaps of 1-3 mm (x0.25-0.55), in 30 % a beaded
  look (periodic modulation, 0.8-1.6 mm); none of these dims the last 3 mm
  before the tip (``TIP_KEEP_MM``: the end of the band stays visible, so the
  truth tip is the visible end); in 55 % (convex 35 %) a
  reverberation tail (2-5 copies of half the shaft scatterers shifted
  0.5-1 mm (convex 0.9-1.8 mm) deeper, x0.35-0.6 per step); in 35 % a
  bevel (a brighter 0.35 mm blob ending at the tip).
* Placement: tips at least 25 px inside the image (linear) / 15 px inside
  the fan (convex), at least 1.5 mm (in depth) away from every membrane or
  layer band (linear, ``TIP_CLEARANCE_MM``) or 3 mm above all of them
  (convex); visible lengths 150-600 px (linear probe), 140-400 px (convex).
* Point targets / wires: tiny clusters (0.08 mm) of very strong scatterers.
* Step edge: the medium above a tilted line, dense brighter tissue below.
* Electronic noise: white Gaussian noise on the RF of every transmit.

Processing chain (PyMUST 0.1.9)
-------------------------------
``param = getparam('L11-5v' | 'C5-2v')``, ``param.c``, ``param.fs = 4 fc``,
``param.attenuation``, ``param.fnumber = None`` (f-number from the element
directivity). Transmits: linear ``txdelay(param, tilt)``: tilts (-8, 0, 8)
deg (linear_dev), (-10, 0, 10) or (-5, 0, 5) (linear_eval), 0 (artefacts);
convex: diverging waves from virtual sources (x0, -h) behind the array,
``txdelay(x0, -h, param)`` (x0 = 0 gives zero delays: a circular wave from
the apex that fills the sector; ``txdelay(param, tilt, width)`` is refused
by PyMUST 0.1.9 for a convex array), x0 = (-8, 0, 8) mm (convex_dev),
(-12, 0, 12) mm or 0 alone (convex_eval).
Per transmit: ``simus`` (2-D, ``dBThresh = -60``, ``ElementSplitting = 1``:
each element one segment, 3x faster than the default; the elements are
0.27 / 0.46 mm wide, their far field begins within 0.5 mm) with one extra
zero-RC scatterer at the far corner so the RF length is fixed, + noise,
``rf2iq``, DAS with ``dasmtx(1j*IQ.shape, x, z, txdel, param, 'linear')`` on
the pixel centres (cached per scheme and speed of sound); the envelopes of
the transmits are averaged (incoherent compounding, as in scanner spatial
compounding: smoother speckle than the coherent sum). Then the ideal TGC
(two-way attenuation at fc) times a fixed depth gain per scheme
(``CALIBRATION``, ``--calibrate``: measured on uniform unit speckle at 0
and 0.5 dB/(cm MHz), interpolated in the attenuation; convex: a function of
r - R and theta), and the log compression of ``pymust.bmode`` with a FIXED
reference (a fixed scanner gain, ``LEVEL_DB`` = 37 dB above the unit
speckle, DR = 60 dB). The noise is set ``NOISE_DB`` (16-17 dB) below the
unit speckle at the bottom of the field. Scatterers and noise come from
``numpy.random.default_rng(seed)`` per image (``pymust.genscat`` is not
used); BLAS / OpenMP are pinned to one thread: deterministic output.

Usage
-----
    python data/generate_realistic.py                      # all six sets, dev first
    python data/generate_realistic.py --set linear_dev --set convex_dev
    python data/generate_realistic.py --only agar_L023_00  # one image (of the sets given)
    python data/generate_realistic.py --skip-existing      # finish a broken run
    python data/generate_realistic.py --list               # print the scene plans
    python data/generate_realistic.py --verify             # check PNGs vs truth.json
    python data/generate_realistic.py --overlay /tmp/ov    # truth drawn on the images
    python data/generate_realistic.py --calibrate pw3_8    # re-measure a depth gain
    python data/generate_realistic.py --out /tmp/x         # another output root

Each PNG is written when it is finished and ``truth.json`` is rewritten
after every image (records of images not regenerated are kept).

Runtime (measured)
------------------
One process, one thread, on the shared 2-core machine of the project
(2026-12-17, with other jobs running, so up to 2-3x the quiet-machine time):
median per image linear 110-170 s (3 plane waves; quiet: 40-50 s), convex
80-90 s (3 diverging waves, 37-254 s), artefacts 11-27 s (one plane wave).
``runtime_s`` of every image is in ``truth.json``. Not every set is complete
(see ``data/README.md``): ``--skip-existing`` finishes a set with the same
plans, the scenes of the images already made do not change.
"""

from __future__ import annotations

import os

# One thread per process: reproducible floating-point sums and no
# oversubscription of the shared 2-core machine.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import generate_samples as gs  # noqa: E402

WIDTH, HEIGHT = gs.WIDTH, gs.HEIGHT  # 640 x 480
OUT_ROOT = Path(__file__).resolve().parent / "realistic"
TRUTH_NAME = "truth.json"
KINDS = ("linear", "convex", "artefacts")
SPLITS = ("dev", "eval")
SET_NAMES = tuple(f"{k}_{s}" for s in SPLITS for k in KINDS)  # dev sets first
N_NEEDLE, N_EMPTY = 24, 6
DAS_BLOCK = 20000  # pixels per dasmtx call (memory bound)
# Seeds: set seed (scene parameters) and image seeds (scatterers, noise).
SET_SEEDS = {
    "linear_dev": 11000,
    "convex_dev": 12000,
    "artefacts_dev": 13000,
    "linear_eval": 51000,
    "convex_eval": 52000,
    "artefacts_eval": 53000,
}


# ==========================================================================
# Media
# ==========================================================================
@dataclass(frozen=True)
class Medium:
    """A phantom medium: acoustics, scatterer density / strength ranges, texture."""

    c_m_per_s: float
    attenuation_db_per_cm_mhz: float
    density: tuple[float, float]  # background scatterers per mm^2 (2-D), range drawn per image
    rc: float  # mean reflection coefficient of the background
    inhomogeneity_db: tuple[float, float] = (0.0, 0.0)  # smooth RC modulation amplitude, range
    blob_mm: tuple[float, float] = (3.0, 6.0)  # size of the inhomogeneity blobs
    texture: str = ""  # "", "septa" (fibrous muscle), "cysts" (anechoic inclusions), "particles"
    note: str = ""


# Scatterer densities: 7.6 MHz (L11-5v) and 3.57 MHz (C5-2v) have a
# resolution cell about 4.5 times larger in area at 3.57 MHz, so the convex
# densities are about a quarter of the linear ones for the same speckle
# statistics (and a field of view 5 times larger).
MEDIA: dict[str, dict[str, Medium]] = {
    "linear_dev": {
        "gel": Medium(1520.0, 0.15, (4.0, 7.0), 0.5, note="gelatin: sparse, weak speckle"),
        "agar": Medium(1540.0, 0.5, (11.0, 15.0), 1.0, (0.0, 1.5), note="agar: dense speckle"),
        "tissue": Medium(1540.0, 0.6, (12.0, 16.0), 0.9, (3.0, 5.0), (3.0, 6.0),
                         note="tissue-like: dense speckle, +-3-5 dB inhomogeneity"),
    },
    "linear_eval": {
        "gel": Medium(1520.0, 0.15, (6.0, 9.0), 0.45, (0.0, 2.0), note="gelatin: sparse speckle"),
        "agar": Medium(1545.0, 0.55, (13.0, 17.0), 1.0, (1.0, 2.5), note="agar: dense speckle"),
        "tissue": Medium(1540.0, 0.6, (12.0, 16.0), 0.9, (4.5, 7.0), (2.0, 4.5),
                         note="tissue-like: +-4.5-7 dB, smaller blobs"),
        # eval only
        "muscle": Medium(1570.0, 0.7, (11.0, 14.0), 0.8, (2.0, 3.0), (4.0, 8.0), texture="septa",
                         note="ex-vivo muscle: short bright fibrous septa, +-8 deg around horizontal"),
    },
    "convex_dev": {
        "gel": Medium(1520.0, 0.15, (1.5, 2.1), 0.6, note="gelatin: sparse speckle"),
        "agar": Medium(1540.0, 0.5, (2.2, 3.0), 1.0, (0.0, 1.5), note="agar: dense speckle"),
        "tissue": Medium(1540.0, 0.6, (2.4, 3.1), 0.9, (3.0, 5.0), (6.0, 12.0),
                         note="tissue-like: +-3-5 dB inhomogeneity"),
    },
    "convex_eval": {
        "agar": Medium(1545.0, 0.55, (2.5, 3.2), 1.0, (1.0, 2.5), note="agar: dense speckle"),
        "tissue": Medium(1540.0, 0.6, (2.3, 3.0), 0.9, (4.5, 7.0), (4.0, 9.0),
                         note="tissue-like: +-4.5-7 dB"),
        # eval only
        "cyst_phantom": Medium(1540.0, 0.5, (2.2, 2.9), 1.0, (0.0, 1.0), texture="cysts",
                               note="agar with 2-4 anechoic cysts (3-9 mm)"),
    },
    "artefacts_dev": {
        "water": Medium(1496.7, 0.0022, (0.1, 0.15), 0.4, note="distilled water, 25 C"),
        "water_ethanol": Medium(1540.35, 0.0022, (0.1, 0.15), 0.4, note="7.2 % ethanol, 25 C"),
        "gel": Medium(1520.0, 0.15, (3.0, 6.0), 0.5, note="gelatin: sparse speckle"),
        "agar": Medium(1540.0, 0.5, (11.0, 15.0), 1.0, note="agar: dense speckle"),
    },
    "artefacts_eval": {
        "water": Medium(1496.7, 0.0022, (0.1, 0.2), 0.4, note="distilled water, 25 C"),
        "gel": Medium(1520.0, 0.15, (5.0, 8.0), 0.5, note="gelatin: sparse speckle"),
        "tissue": Medium(1540.0, 0.6, (12.0, 16.0), 0.9, (3.0, 6.0), (3.0, 6.0), note="tissue-like"),
        # eval only
        "water_glycerol": Medium(1560.0, 0.01, (0.3, 0.5), 0.4, texture="particles",
                                 note="water-glycerol with sparse bright particles"),
    },
}

# Medium used for the step-edge "bright tissue" and the calibration.
CAL_DENSITY = {"linear": 14.0, "convex": 3.5}


# ==========================================================================
# Transmit schemes, display levels, calibration
# ==========================================================================
@dataclass(frozen=True)
class Scheme:
    probe: str
    tilts_deg: tuple[float, ...] = ()  # plane waves (linear)
    sources_x_mm: tuple[float, ...] = ()  # diverging waves (convex): virtual sources (x, -h)

    @property
    def n_tx(self) -> int:
        return len(self.tilts_deg) or len(self.sources_x_mm)


SCHEMES = {
    "pw1": Scheme("L11-5v", (0.0,)),
    "pw3_8": Scheme("L11-5v", (-8.0, 0.0, 8.0)),
    "pw3_10": Scheme("L11-5v", (-10.0, 0.0, 10.0)),
    "pw3_5": Scheme("L11-5v", (-5.0, 0.0, 5.0)),
    "dw1": Scheme("C5-2v", sources_x_mm=(0.0,)),
    "dw3_8": Scheme("C5-2v", sources_x_mm=(-8.0, 0.0, 8.0)),
    "dw3_12": Scheme("C5-2v", sources_x_mm=(-12.0, 0.0, 12.0)),
}

DR_DB = 60.0  # displayed dynamic range
COMPOUNDING = "incoherent"  # compounding of the transmits: mean of the DAS envelopes ("coherent": |mean of the IQ|)
# Display level of the unit speckle (calibration density, RC 1) below the
# 0 dB of the display, per kind: grey = 255 * (DR - level) / DR.
LEVEL_DB = {"linear": 39.0, "convex": 37.0, "artefacts": 38.0}
# Electronic noise: median noise envelope at the bottom of the field,
# after the depth gain, in dB relative to the unit speckle.
NOISE_DB = {"linear": -16.0, "convex": -17.0, "artefacts": -16.0}

# Depth gain per scheme (from --calibrate, see calibrate()): natural log of
# the median envelope of unit speckle (after the ideal attenuation TGC)
# as a polynomial (highest power first) in depth z_mm (linear) or in the
# radial distance d_mm = r - R below the convex surface, plus (convex) an
# even polynomial in the angle theta (deg) from the array axis; and the
# median noise envelope per unit RF noise std at the bottom of the field.
CAL_ATTENUATIONS = (0.0, 0.5)  # dB/(cm MHz)
CONVEX_GAIN_MIN_D_MM = 2.0  # the convex depth gain is held constant above this depth
CALIBRATION: dict[str, dict] = {
    "pw1": {
        "0.0": {
            "depth_poly": (-7.195221e-06, 0.0005393749, -0.01525734, 0.218793, 7.090903),
            "theta_poly": (0,),
            "noise_bottom_per_std": 0.000803264,
        },
        "0.5": {
            "depth_poly": (-9.087439e-06, 0.0006479986, -0.01701838, 0.2384921, 7.067154),
            "theta_poly": (0,),
            "noise_bottom_per_std": 0.00734109,
        },
    },
    "pw3_8": {
        "0.0": {
            "depth_poly": (-6.950089e-06, 0.0005252646, -0.0150918, 0.2190691, 7.053396),
            "theta_poly": (0,),
            "noise_bottom_per_std": 0.000892743,
        },
        "0.5": {
            "depth_poly": (-7.949676e-06, 0.0005824197, -0.01586503, 0.230778, 7.043605),
            "theta_poly": (0,),
            "noise_bottom_per_std": 0.00820748,
        },
    },
    "pw3_10": {
        "0.0": {
            "depth_poly": (-7.082758e-06, 0.0005218819, -0.01475198, 0.2143977, 7.056573),
            "theta_poly": (0,),
            "noise_bottom_per_std": 0.000907012,
        },
        "0.5": {
            "depth_poly": (-7.802411e-06, 0.0005663277, -0.01539258, 0.2261824, 7.043252),
            "theta_poly": (0,),
            "noise_bottom_per_std": 0.00835105,
        },
    },
    "pw3_5": {
        "0.0": {
            "depth_poly": (-6.230359e-06, 0.0004799933, -0.0140518, 0.2091584, 7.082485),
            "theta_poly": (0,),
            "noise_bottom_per_std": 0.000847444,
        },
        "0.5": {
            "depth_poly": (-7.739939e-06, 0.0005664671, -0.01537748, 0.2253253, 7.064235),
            "theta_poly": (0,),
            "noise_bottom_per_std": 0.00774595,
        },
    },
    "dw1": {
        "0.0": {
            "depth_poly": (-4.283277e-07, 6.612994e-05, -0.003726826, 0.09355402, 6.666801),
            "theta_poly": (1.24256e-07, 0, -0.0001151454, 0, 0.01579966),
            "noise_bottom_per_std": 0.00199573,
        },
        "0.5": {
            "depth_poly": (-4.343961e-07, 6.636699e-05, -0.003680531, 0.0974472, 6.661853),
            "theta_poly": (8.155632e-08, 0, -7.034806e-05, 0, 0.006412312),
            "noise_bottom_per_std": 0.0177498,
        },
    },
    "dw3_8": {
        "0.0": {
            "depth_poly": (-4.885421e-07, 7.408142e-05, -0.004085038, 0.09985638, 6.598886),
            "theta_poly": (1.324488e-07, 0, -0.0001221846, 0, 0.01592825),
            "noise_bottom_per_std": 0.00215126,
        },
        "0.5": {
            "depth_poly": (-5.000678e-07, 7.530004e-05, -0.004082235, 0.1038136, 6.593787),
            "theta_poly": (9.829138e-08, 0, -8.538471e-05, 0, 0.01022941),
            "noise_bottom_per_std": 0.0192984,
        },
    },
    "dw3_12": {
        "0.0": {
            "depth_poly": (-4.635413e-07, 7.127431e-05, -0.003968717, 0.09707716, 6.615205),
            "theta_poly": (3.492981e-09, 0, -5.060557e-05, 0, 0.01528797),
            "noise_bottom_per_std": 0.00223188,
        },
        "0.5": {
            "depth_poly": (-4.70836e-07, 7.189217e-05, -0.003941157, 0.1005706, 6.609137),
            "theta_poly": (-5.417142e-08, 0, 1.881934e-05, 0, 0.003588067),
            "noise_bottom_per_std": 0.0203599,
        },
    },
}


# ==========================================================================
# Geometry
# ==========================================================================
class LinearGeom:
    """The pixel grid of data/samples (0.06 mm/px, row 0 at 1.5 mm depth)."""

    kind = "linear"
    pixel_mm = gs.PIXEL_MM
    x0_mm = gs.X0_MM
    z0_mm = gs.FIRST_ROW_MM
    domain_x = (-20.5, 20.5)
    domain_z = (0.5, 31.0)

    def px_to_mm(self, x_px, y_px):
        return self.x0_mm + self.pixel_mm * np.asarray(x_px, float), self.z0_mm + self.pixel_mm * np.asarray(y_px, float)

    def mm_to_px(self, x_mm, z_mm):
        return (np.asarray(x_mm, float) - self.x0_mm) / self.pixel_mm, (np.asarray(z_mm, float) - self.z0_mm) / self.pixel_mm

    def inside(self, x_px, y_px, margin=0.0):
        return margin - 1e-9 <= x_px <= WIDTH - 1 - margin + 1e-9 and margin - 1e-9 <= y_px <= HEIGHT - 1 - margin + 1e-9

    def dist_to_boundary_px(self, x_px, y_px):
        return min(x_px, WIDTH - 1 - x_px, y_px, HEIGHT - 1 - y_px)

    def pixel_grid_m(self):
        return gs.pixel_grid_m()


@lru_cache(maxsize=None)
def convex_array():
    """(R, h, theta_max) of the C5-2v in mm / rad, as in Param.getElementPositions."""
    import pymust

    p = pymust.getparam("C5-2v")
    R = p.radius * 1e3
    chord = 2 * R * math.sin(math.asin(p.pitch * 1e3 / 2 / R) * (p.Nelements - 1))
    h = math.sqrt(R**2 - chord**2 / 4)
    return R, h, math.atan2(chord / 2, h)


class ConvexGeom:
    """Sector of the C5-2v scan-converted onto a 640 x 480 Cartesian grid.

    PyMUST frame (mm): x lateral (0 = array centre), z depth, z = 0 at the
    chord through the end elements; the centre of curvature (the apex of the
    fan) is at (0, -h), the probe surface is the arc r = R around it. The fan
    is R <= r <= R + depth_mm, |theta| <= half_angle_deg (theta from the
    array axis, positive to the right). Pixel (x_px, y_px):
    x_mm = x0_mm + pixel_mm x_px, z_mm = z0_mm + pixel_mm y_px.
    """

    kind = "convex"

    def __init__(self, pixel_mm: float, half_angle_deg: float, depth_mm: float, top_margin_px: float = 3.0):
        self.pixel_mm = pixel_mm
        self.half_angle_deg = half_angle_deg
        self.alpha = math.radians(half_angle_deg)
        self.depth_mm = depth_mm
        R, h, th_max = convex_array()
        assert self.alpha < th_max
        self.R, self.h = R, h
        self.r_max = R + depth_mm
        self.x0_mm = -(WIDTH - 1) / 2 * pixel_mm
        self.z0_mm = R * math.cos(self.alpha) - h - top_margin_px * pixel_mm
        ax, ay = self.mm_to_px(0.0, -h)
        self.apex_px = (float(ax), float(ay))
        # the fan must fit into the image
        assert self.r_max * math.sin(self.alpha) <= (WIDTH - 1) / 2 * pixel_mm - 2 * pixel_mm
        assert self.r_max - h <= self.z0_mm + (HEIGHT - 1) * pixel_mm - 2 * pixel_mm
        self.domain_theta = self.alpha + math.radians(2.5)
        self.domain_r = (R + 0.3, self.r_max + 2.0)

    def px_to_mm(self, x_px, y_px):
        return self.x0_mm + self.pixel_mm * np.asarray(x_px, float), self.z0_mm + self.pixel_mm * np.asarray(y_px, float)

    def mm_to_px(self, x_mm, z_mm):
        return (np.asarray(x_mm, float) - self.x0_mm) / self.pixel_mm, (np.asarray(z_mm, float) - self.z0_mm) / self.pixel_mm

    def polar_mm(self, x_mm, z_mm):
        """(r, theta) of physical points around the apex (theta > 0 to the right)."""
        x_mm, z_mm = np.asarray(x_mm, float), np.asarray(z_mm, float)
        return np.hypot(x_mm, z_mm + self.h), np.arctan2(x_mm, z_mm + self.h)

    def polar_px(self, x_px, y_px):
        return self.polar_mm(*self.px_to_mm(x_px, y_px))

    def dist_to_boundary_px(self, x_px, y_px):
        """Signed distance (px) to the fan boundary, > 0 inside."""
        r, th = self.polar_px(x_px, y_px)
        d_edge = r * np.sin(self.alpha - np.abs(th))  # to the straight edge line
        d = np.minimum(np.minimum(r - self.R, self.r_max - r), d_edge)
        return d / self.pixel_mm

    def inside(self, x_px, y_px, margin=0.0):
        return bool(0 <= x_px <= WIDTH - 1 and 0 <= y_px <= HEIGHT - 1 and self.dist_to_boundary_px(x_px, y_px) >= margin - 1e-6)

    def fan_mask(self):
        yy, xx = np.mgrid[0:HEIGHT, 0:WIDTH]
        return self.dist_to_boundary_px(xx, yy) >= 0

    def fan_record(self) -> dict:
        return {
            "apex_xy": [round(self.apex_px[0], 3), round(self.apex_px[1], 3)],
            "radius_min_px": round(self.R / self.pixel_mm, 3),
            "radius_max_px": round(self.r_max / self.pixel_mm, 3),
            "half_angle_deg": self.half_angle_deg,
            "apex_mm": [0.0, round(-self.h, 4)],
            "radius_min_mm": round(self.R, 4),
            "radius_max_mm": round(self.r_max, 4),
            "inside": (
                "pixel (x, y) is inside the fan iff radius_min_px <= r <= radius_max_px and |theta| <= "
                "half_angle_deg, with r = hypot(x - ax, y - ay), theta = atan2(x - ax, y - ay), (ax, ay) = apex_xy; "
                "outside it the image is 0"
            ),
        }


CONVEX_GEOMS = {
    "convex_dev": dict(pixel_mm=0.18, half_angle_deg=30.0, depth_mm=64.0),
    "convex_eval": dict(pixel_mm=0.19, half_angle_deg=32.0, depth_mm=64.0),
}


def geometry(set_name: str):
    kind = set_name.split("_")[0]
    if kind == "convex":
        return ConvexGeom(**CONVEX_GEOMS[set_name])
    return LinearGeom()


def direction(angle_deg: float) -> np.ndarray:
    """Unit vector (dx, dy) entry -> tip (pointing down), square pixels so also in mm."""
    return gs.shaft_direction(angle_deg)


def angle_of(entry, tip) -> float:
    return math.degrees(math.atan2(tip[1] - entry[1], tip[0] - entry[0])) % 180.0


def exit_point(geom, tip_px, angle_deg, step=0.25):
    """First point where the shaft, followed back from the tip, leaves the visible field.

    Linear: the image border (gs.entry_point). Convex: the fan boundary,
    located by stepping and bisection (1e-4 px). Returns (point, boundary)."""
    if isinstance(geom, LinearGeom):
        e = gs.entry_point(tip_px, angle_deg)
        if abs(e[1]) < 1e-6:
            b = "top_border"
        else:
            b = "left_border" if e[0] < WIDTH / 2 else "right_border"
        return e, b
    tip = np.asarray(tip_px, float)
    back = -direction(angle_deg)
    t = 0.0
    while geom.dist_to_boundary_px(*(tip + t * back)) >= 0:
        t += step
        if t > 5000:
            raise RuntimeError("no exit")
    lo, hi = t - step, t
    while hi - lo > 1e-4:
        mid = 0.5 * (lo + hi)
        if geom.dist_to_boundary_px(*(tip + mid * back)) >= 0:
            lo = mid
        else:
            hi = mid
    e = tip + lo * back
    r, th = geom.polar_px(*e)
    tol = 0.05 * geom.pixel_mm
    if abs(r - geom.R) < tol:
        b = "probe_surface"
    elif abs(r - geom.r_max) < tol:
        b = "fan_bottom"
    else:
        b = "left_fan_edge" if th < 0 else "right_fan_edge"
    return (float(e[0]), float(e[1])), b


def line_surface_entry(geom, tip_px, angle_deg, surf):
    """Intersection of the shaft line with a surface z = z0 + tan(tilt) x (mm)."""
    d = direction(angle_deg)
    tx, tz = geom.px_to_mm(*tip_px)
    tx, tz = float(tx), float(tz)
    k = math.tan(math.radians(surf["tilt_deg"]))
    # point tip - s d (mm, s > 0 backwards): tz - s dz = z0 + k (tx - s dx)
    denom = d[1] - k * d[0]
    s = (tz - surf["z_mm"] - k * tx) / denom
    ex, ez = tx - s * d[0], tz - s * d[1]
    px, py = geom.mm_to_px(ex, ez)
    return (float(px), float(py)), float(s)


# ==========================================================================
# Random helpers
# ==========================================================================
def rayleigh(rng, n, mean):
    return gs._rayleigh(rng, n, mean)


def smooth_1d(rng, length_mm, corr_mm, step_mm=0.05):
    """Smooth zero-mean unit-std random function on [0, length] (returns grid, values)."""
    from scipy.ndimage import gaussian_filter1d

    n = max(int(math.ceil(length_mm / step_mm)) + 1, 4)
    g = gaussian_filter1d(rng.normal(size=n + 200), corr_mm / step_mm, mode="wrap")[100:-100]
    g = (g - g.mean()) / (g.std() + 1e-12)
    return np.linspace(0, length_mm, n), g


def blob_field(rng, x, z, xr, zr, amp_db, scale_mm, n_blobs):
    """Smooth multiplicative RC modulation of about +-amp_db (Gaussian blobs)."""
    g = np.zeros_like(x)
    if amp_db <= 0 or n_blobs <= 0:
        return np.ones_like(x)
    cx = rng.uniform(xr[0], xr[1], n_blobs)
    cz = rng.uniform(zr[0], zr[1], n_blobs)
    s = rng.uniform(scale_mm[0], scale_mm[1], n_blobs)
    w = rng.choice([-1.0, 1.0], n_blobs) * rng.uniform(0.5, 1.0, n_blobs)
    for k in range(n_blobs):
        g += w[k] * np.exp(-((x - cx[k]) ** 2 + (z - cz[k]) ** 2) / (2 * s[k] ** 2))
    return 10 ** (amp_db * np.clip(g, -1.0, 1.0) / 20)


def curve_z(m: dict, x):
    """Depth (mm) of a membrane / surface curve at lateral x (mm)."""
    x = np.asarray(x, float)
    return m["z_mm"] + math.tan(math.radians(m["tilt_deg"])) * x + m.get("sag_mm", 0.0) * (x / 20.0) ** 2


# ==========================================================================
# Scatterers
# ==========================================================================
def medium_points(geom, rng, density):
    """Uniform random background points over the scatterer domain (mm)."""
    if isinstance(geom, LinearGeom):
        xr, zr = geom.domain_x, geom.domain_z
        n = int(round(density * (xr[1] - xr[0]) * (zr[1] - zr[0])))
        return rng.uniform(*xr, n), rng.uniform(*zr, n)
    r0, r1 = geom.domain_r
    th = geom.domain_theta
    n = int(round(density * th * (r1**2 - r0**2)))  # area = th_total / 2 (r1^2 - r0^2), th_total = 2 th
    r = np.sqrt(rng.uniform(r0**2, r1**2, n))
    t = rng.uniform(-th, th, n)
    return r * np.sin(t), r * np.cos(t) - geom.h


def band_points(rng, x0, x1, zfun, thickness, density):
    """Points in a thin band around the curve z = zfun(x), x in [x0, x1]."""
    n = int(round(density * (x1 - x0) * thickness))
    x = rng.uniform(x0, x1, n)
    z = zfun(x) + rng.uniform(-thickness / 2, thickness / 2, n)
    return x, z


def domain_x_range(geom):
    if isinstance(geom, LinearGeom):
        return geom.domain_x
    rr = geom.domain_r[1]
    return (-rr * math.sin(geom.domain_theta), rr * math.sin(geom.domain_theta))


def build_scatterers(scene: dict, geom, rng: np.random.Generator):
    """Scatterer positions (mm) and reflection coefficients of one scene."""
    med = scene["medium_params"]
    xs, zs, rcs, tags = [], [], [], []

    def add(x, z, rc, tag):
        xs.append(np.asarray(x, float))
        zs.append(np.asarray(z, float))
        rcs.append(np.asarray(rc, float))
        tags.append(np.full(len(np.atleast_1d(x)), tag))

    xr = domain_x_range(geom)
    # ---- background medium
    xb, zb = medium_points(geom, rng, med["density"])
    rb = rayleigh(rng, len(xb), med["rc"])
    if med["inhomogeneity_db"] > 0:
        zr = (float(zb.min()), float(zb.max())) if len(zb) else (0, 1)
        area = (xr[1] - xr[0]) * (zr[1] - zr[0])
        n_blobs = int(np.clip(area / (np.mean(med["blob_mm"]) ** 2 * 4), 6, 40))
        rb *= blob_field(rng, xb, zb, xr, zr, med["inhomogeneity_db"], med["blob_mm"], n_blobs)
    for cyst in scene.get("cysts", []):
        inside = (xb - cyst["x_mm"]) ** 2 + (zb - cyst["z_mm"]) ** 2 < cyst["radius_mm"] ** 2
        rb[inside] *= 0.03
    # step edge: bright tissue below a tilted line, the medium above
    se = scene.get("step_edge")
    if se:
        below = zb > curve_z(se, xb)
        xb, zb, rb = xb[~below], zb[~below], rb[~below]
        xt, zt = medium_points(geom, rng, se["density"])
        keep = zt > curve_z(se, xt)
        xt, zt = xt[keep], zt[keep]
        add(xt, zt, rayleigh(rng, len(xt), se["rc"]), 1)
    # water gap: no scatterers above the gel surface
    gap = scene.get("water_gap")
    if gap:
        keep = zb > curve_z(gap, xb)
        xb, zb, rb = xb[keep], zb[keep], rb[keep]
        if gap.get("interface_rc", 0) > 0:
            xi, zi = band_points(rng, xr[0], xr[1], lambda x: curve_z(gap, x) + 0.1, 0.2, 40.0)
            add(xi, zi, rayleigh(rng, len(xi), gap["interface_rc"]), 2)
    # bottom of the container: nothing below it but a few weak scatterers
    for ly in scene.get("layers", []):
        if ly.get("bottom"):
            below = (zb > curve_z(ly, xb) + ly["thickness_mm"] / 2) & (xb >= ly.get("x_from_mm", -1e9)) & (xb <= ly.get("x_to_mm", 1e9))
            rb[below] *= ly.get("below_factor", 0.15)
    add(xb, zb, rb, 0)

    # ---- texture: fibrous septa (muscle), bright particles
    if med.get("texture") == "septa":
        for sp in scene.get("septa", []):
            d = np.array([math.cos(math.radians(sp["tilt_deg"])), math.sin(math.radians(sp["tilt_deg"]))])
            n = int(round(40.0 * sp["length_mm"] * sp["thickness_mm"]))
            u = rng.uniform(-sp["length_mm"] / 2, sp["length_mm"] / 2, n)
            v = rng.uniform(-sp["thickness_mm"] / 2, sp["thickness_mm"] / 2, n)
            x = sp["x_mm"] + u * d[0] - v * d[1]
            z = sp["z_mm"] + u * d[1] + v * d[0]
            taper = np.cos(0.5 * math.pi * u / (sp["length_mm"] / 2)) ** 0.5
            add(x, z, rayleigh(rng, n, sp["rc"]) * taper, 3)
    for pt in scene.get("particles", []):
        add([pt[0]], [pt[1]], [pt[2]], 3)

    # ---- point targets / wires in cross-section (tiny dense clusters)
    for pt in scene.get("points", []):
        n = 6
        rr = 0.08 * np.sqrt(rng.uniform(0, 1, n))
        th = rng.uniform(0, 2 * math.pi, n)
        add(pt["x_mm"] + rr * np.cos(th), pt["z_mm"] + rr * np.sin(th), np.full(n, pt["rc"] / math.sqrt(n)), 4)

    # ---- membranes / layers (thin bands of strong scatterers)
    for m in scene.get("membranes", []) + scene.get("layers", []):
        x0 = max(xr[0], m.get("x_from_mm", -1e9))
        x1 = min(xr[1], m.get("x_to_mm", 1e9))
        xm, zm = band_points(rng, x0, x1, lambda x, m=m: curve_z(m, x), m["thickness_mm"], m["density"])
        gm, gv = smooth_1d(rng, x1 - x0, m.get("corr_mm", 4.0))
        mod = 10 ** (m.get("mod_db", 2.0) * np.interp(xm - x0, gm, gv) / 20)
        add(xm, zm, rayleigh(rng, len(xm), m["rc"]) * mod, 5)

    # ---- needle
    nd = scene.get("needle")
    if nd:
        add(*needle_points(nd, geom, rng), 6)

    x = np.concatenate(xs)
    z = np.concatenate(zs)
    rc = np.concatenate(rcs)
    tag = np.concatenate(tags)
    # acoustic shadows below membranes (partial), along the depth direction
    # (linear) / along the rays from the apex (convex, full-width membranes)
    for m in scene.get("membranes", []):
        sf = m.get("shadow", 1.0)
        if sf >= 1.0:
            continue
        x0 = m.get("x_from_mm", -1e9)
        x1 = m.get("x_to_mm", 1e9)
        below = (z > curve_z(m, x) + m["thickness_mm"] / 2 + 0.05) & (x >= x0) & (x <= x1)
        rc[below] *= sf
    # keep the field bounded (RF length fixed by the dummy scatterer, see simulate())
    if isinstance(geom, LinearGeom):
        keep = (z > 0.2) & (z < geom.domain_z[1] + 3.0)
    else:
        r, _ = geom.polar_mm(x, z)
        keep = (r > geom.R + 0.2) & (r < geom.domain_r[1] + 1.0)
    return x[keep], z[keep], rc[keep], tag[keep]


TIP_KEEP_MM = 3.0  # no dimming (variation below the mean, gaps, beading) in the last mm of the shaft


def needle_points(nd: dict, geom, rng):
    """Needle shaft band (+ reverberation copies, bevel) in mm."""
    d = direction(nd["angle_deg"])
    tx, tz = (float(v) for v in geom.px_to_mm(*nd["tip"]))
    L_vis = nd["visible_length_px"] * geom.pixel_mm
    ext = nd["extend_mm"]  # shaft beyond the visible entry (outside the field of view)
    length = L_vis + ext
    th = nd["thickness_mm"]
    n = int(round(nd["density"] * th * length))
    u = rng.uniform(-length, 0.0, n)  # along the shaft, 0 at the tip
    v = rng.uniform(-th / 2, th / 2, n)
    nx, nz = -d[1], d[0]
    x = tx + u * d[0] + v * nx
    z = tz + u * d[1] + v * nz
    # amplitude along the shaft: smooth variation, gaps, beading
    ug, g = smooth_1d(rng, length, nd["var_corr_mm"])
    amp_db = nd["var_db"] * np.interp(u + length, ug, g)
    near_tip = u > -TIP_KEEP_MM  # the last mm keep at least the mean brightness: the tip stays visible
    amp_db[near_tip] = np.maximum(amp_db[near_tip], 0.0)
    amp = 10 ** (amp_db / 20)
    for gp in nd.get("gaps", []):
        s0 = -gp["from_tip_mm"]
        w = np.clip(1 - np.abs(u - s0) / (gp["length_mm"] / 2), 0, 1)
        amp *= np.where(near_tip, 1.0, 1 - (1 - gp["factor"]) * np.minimum(1.0, 2 * w))
    if nd.get("bead_period_mm"):
        bead = 1 - nd["bead_depth"] * 0.5 * (1 + np.cos(2 * math.pi * u / nd["bead_period_mm"] + nd["bead_phase"]))
        amp *= np.where(u > -TIP_KEEP_MM / 2, 1.0, bead)
    rc = rayleigh(rng, n, nd["rc"]) * amp
    xs, zs, rcs = [x], [z], [rc]
    rv = nd.get("reverberation")
    if rv:
        for k in range(1, rv["steps"] + 1):
            sel = rng.uniform(size=n) < 0.5  # half the scatterers, sqrt(2) stronger
            decay = rv["decay"] ** k * rng.uniform(0.85, 1.15)
            xs.append(x[sel])
            zs.append(z[sel] + k * rv["step_mm"])
            rcs.append(rc[sel] * decay * math.sqrt(2))
    if nd.get("bevel"):
        br = 0.35
        nb = int(round(150.0 * math.pi * br**2))
        rr = br * np.sqrt(rng.uniform(0, 1, nb))
        t = rng.uniform(0, 2 * math.pi, nb)
        bx, bz = tx - br * d[0], tz - br * d[1]
        xs.append(bx + rr * np.cos(t))
        zs.append(bz + rr * np.sin(t))
        rcs.append(rayleigh(rng, nb, 1.6 * nd["rc"]))
    x, z, rc = np.concatenate(xs), np.concatenate(zs), np.concatenate(rcs)
    gap = nd.get("surface")
    if gap:  # no needle echo in the water gap
        keep = z >= curve_z(gap, x) - 1e-9
        x, z, rc = x[keep], z[keep], rc[keep]
    return x, z, rc


# ==========================================================================
# Simulation and image formation
# ==========================================================================
def make_param(probe: str, c: float, attenuation: float):
    import pymust

    param = pymust.getparam(probe)
    param.c = c
    param.fs = 4 * param.fc
    param.attenuation = attenuation
    param.fnumber = None
    return param


def tx_delays(scheme: Scheme, param):
    """Transmit delay laws (one row each) of a scheme."""
    import pymust

    if scheme.tilts_deg:
        return [pymust.txdelay(param, math.radians(t)) for t in scheme.tilts_deg]
    _, h, _ = convex_array()
    out = []
    for xs in scheme.sources_x_mm:
        # diverging wave from the virtual source (xs, -h) (the apex for xs = 0:
        # all delays 0, a circular wave that fills the sector)
        out.append(np.asarray(pymust.txdelay(xs * 1e-3, -h * 1e-3, param), float).reshape(1, -1))
    return out


def dummy_point(geom):
    """A zero-RC scatterer at the far edge: fixes the RF length (simus picks it from the farthest point)."""
    if isinstance(geom, LinearGeom):
        return geom.domain_x[0] - 0.5, geom.domain_z[1] + 3.5
    r = geom.domain_r[1] + 1.5
    t = geom.domain_theta + 0.02
    return -r * math.sin(t), r * math.cos(t) - geom.h


def simulate_rf(x_mm, z_mm, rc, txdel, param):
    import pymust

    options = pymust.utils.Options()
    options.dBThresh = -60
    options.ParPool = False
    options.WaitBar = False
    # Each element as one segment (far-field element directivity): 3x faster
    # than the default 2 segments; the element is only 0.27 (L11-5v) /
    # 0.46 mm (C5-2v) wide, its far field starts within 0.5 mm.
    options.ElementSplitting = 1
    RF, _ = pymust.simus(
        (x_mm * 1e-3).reshape(1, -1), (z_mm * 1e-3).reshape(1, -1), rc.reshape(1, -1), txdel, param, options
    )
    return RF


def beam_points_m(geom):
    """Beamformed points (m): the whole pixel grid (linear) or the fan pixels (convex)."""
    if isinstance(geom, LinearGeom):
        xg, zg = gs.pixel_grid_m()
        return xg.ravel(), zg.ravel(), None
    mask = geom.fan_mask()
    yy, xx = np.nonzero(mask)
    xm, zm = geom.px_to_mm(xx, yy)
    return xm * 1e-3, zm * 1e-3, mask


_DAS_CACHE: dict = {}


def das_matrix(key, k, iq_shape, txdel, param, xm, zm):
    """DAS matrix (CSR blocks of rows) of transmit k; cached for the last key (scheme, c) only.

    The RF length (so the IQ shape) can differ between the transmits of a
    scheme: simus adds the largest transmit delay to the time window.
    """
    import pymust

    if key not in _DAS_CACHE:
        _DAS_CACHE.clear()
        _DAS_CACHE[key] = {}
    cache = _DAS_CACHE[key]
    if (k, iq_shape) not in cache:
        param.TXdelay = txdel
        blocks = []
        for i0 in range(0, len(xm), DAS_BLOCK):
            M = pymust.dasmtx(1j * np.array(iq_shape), xm[i0 : i0 + DAS_BLOCK], zm[i0 : i0 + DAS_BLOCK], txdel, param, "linear")
            blocks.append((i0, M.tocsr()))
        cache[(k, iq_shape)] = blocks
    return cache[(k, iq_shape)]


def das_apply(IQ, blocks, n):
    out = np.zeros(n, complex)
    flat = IQ.flatten(order="F")
    for i0, M in blocks:
        out[i0 : i0 + M.shape[0]] = M @ flat
    return out


def beamform(set_name, geom, scheme_name, c, attenuation, x_mm, z_mm, rc, rng, noise_std):
    """Compounded DAS image (complex, at the beam points) of the scatterers."""
    import pymust

    scheme = SCHEMES[scheme_name]
    param = make_param(scheme.probe, c, attenuation)
    delays = tx_delays(scheme, param)
    dx, dz = dummy_point(geom)
    x_all = np.r_[x_mm, dx]
    z_all = np.r_[z_mm, dz]
    rc_all = np.r_[rc, 0.0]
    xm, zm, mask = beam_points_m(geom)
    acc = np.zeros(len(xm), complex)
    acc_env = np.zeros(len(xm))
    t_sim = t_das = 0.0
    for k, txdel in enumerate(delays):
        param.TXdelay = txdel
        t0 = time.perf_counter()
        RF = simulate_rf(x_all, z_all, rc_all, txdel, param)
        t_sim += time.perf_counter() - t0
        if noise_std > 0:
            RF = RF + rng.normal(0.0, noise_std, RF.shape)
        IQ = pymust.rf2iq(RF, param)
        t0 = time.perf_counter()
        M = das_matrix((set_name, scheme_name, c), k, IQ.shape, txdel, param, xm, zm)
        iqk = das_apply(IQ, M, len(xm))
        acc += iqk
        acc_env += np.abs(iqk)
        t_das += time.perf_counter() - t0
    timing = {"simus_s": round(t_sim, 1), "das_s": round(t_das, 1)}
    if COMPOUNDING == "incoherent":
        return acc_env / len(delays), mask, param, timing
    return acc / len(delays), mask, param, timing


def _cal_weights(scheme_name, attenuation):
    """Calibration entries and weights for linear interpolation in the attenuation."""
    cal = CALIBRATION[scheme_name]
    if "depth_poly" in cal:  # a single entry (used while calibrating)
        return [(cal, 1.0)]
    a0, a1 = sorted(cal, key=float)
    w = float(np.clip((attenuation - float(a0)) / (float(a1) - float(a0)), 0.0, 1.6))
    return [(cal[a0], 1.0 - w), (cal[a1], w)]


def tgc_gain(geom, scheme_name, attenuation, fc_hz, xm_m, zm_m):
    """Ideal two-way attenuation TGC at fc times the calibrated depth gain.

    The depth gain ("TGC set on a uniform phantom") is calibrated at two
    attenuations and interpolated linearly (in log gain) in between; it
    evens out the plane / diverging-wave depth profile and what the ideal
    TGC at fc over-compensates (the spectral downshift with depth)."""
    x_mm, z_mm = xm_m * 1e3, zm_m * 1e3
    if isinstance(geom, LinearGeom):
        d_mm = z_mm
        th = None
    else:
        r, th = geom.polar_mm(x_mm, z_mm)
        d_mm = r - geom.R
    g = 0.0
    for cal, w in _cal_weights(scheme_name, attenuation):
        if th is None:
            g = g - w * np.polyval(cal["depth_poly"], d_mm)
        else:
            g = g - w * (np.polyval(cal["depth_poly"], np.maximum(d_mm, CONVEX_GAIN_MIN_D_MM)) + np.polyval(cal["theta_poly"], np.degrees(th)))
    tgc = 10 ** (attenuation * fc_hz * 1e-6 * 2 * (d_mm / 10) / 20)
    return tgc * np.exp(g)


def noise_std(kind, scheme_name):
    """RF noise std: the noise is NOISE_DB below the unit speckle at the bottom of the field
    for a 0.5 dB/(cm MHz) medium; a fixed electronic noise, so it is weaker in the image of
    a less attenuating medium (lower TGC)."""
    return 10 ** (NOISE_DB[kind] / 20) / CALIBRATION[scheme_name]["0.5"]["noise_bottom_per_std"]


def to_image(env_points, mask):
    if mask is None:
        return env_points.reshape(HEIGHT, WIDTH)
    img = np.zeros((HEIGHT, WIDTH))
    img[mask] = env_points
    return img



# ==========================================================================
# Calibration (--calibrate): depth gain and noise level of every scheme
# ==========================================================================
def calibrate(scheme_name: str, att: float = 0.5, seed: int = 999) -> dict:
    """Median envelope of uniform unit speckle vs depth (and angle), and of pure noise.

    Unit speckle: the kind's CAL_DENSITY, mean RC 1, c = 1540 m/s,
    attenuation ``att`` dB/(cm MHz), no noise, the ideal attenuation TGC only. Linear: row
    medians of the pixel grid (columns 60-579), ln fitted by a quartic in
    z_mm. Convex (the convex_eval fan, which contains the dev fan): medians
    in 1 mm bins of d = r - R (quintic fit of ln), then the residual in 2 deg
    bins of theta (even quartic). Noise: the same chain on RF white noise of
    unit std: median envelope at the bottom of the field after the gain.
    """
    import pymust

    scheme = SCHEMES[scheme_name]
    kind = "convex" if scheme.sources_x_mm else "linear"
    geom = ConvexGeom(**CONVEX_GEOMS["convex_eval"]) if kind == "convex" else LinearGeom()
    rng = np.random.default_rng(seed)
    scene = {"medium_params": {"density": CAL_DENSITY[kind], "rc": 1.0, "inhomogeneity_db": 0.0}}
    x, z, rc, _ = build_scatterers(scene, geom, rng)
    c = 1540.0
    iqb, mask, param, _ = beamform("cal", geom, scheme_name, c, att, x, z, rc, rng, 0.0)
    xm, zm, _ = beam_points_m(geom)
    CALIBRATION.setdefault(scheme_name, {"depth_poly": [0.0], "theta_poly": [0.0]})
    saved = dict(CALIBRATION[scheme_name])
    CALIBRATION[scheme_name] = {"depth_poly": [0.0], "theta_poly": [0.0]}
    env = np.abs(iqb) * tgc_gain(geom, scheme_name, att, param.fc, xm, zm)
    out = {"scheme": scheme_name, "attenuation": att, "compounding": COMPOUNDING, "n_scatterers": int(len(rc))}
    if kind == "linear":
        img = env.reshape(HEIGHT, WIDTH)
        zmm = gs.FIRST_ROW_MM + gs.PIXEL_MM * np.arange(HEIGHT)
        rows = np.arange(0, HEIGHT, 10)
        med = np.array([np.median(img[r : r + 10, 60:580]) for r in rows])
        zc = zmm[rows] + 4.5 * gs.PIXEL_MM
        dp = np.polyfit(zc, np.log(med), 4)
        out["depth_poly"] = [float(v) for v in dp]
        out["theta_poly"] = [0.0]
        out["fit_rms"] = float(np.sqrt(np.mean((np.log(med) - np.polyval(dp, zc)) ** 2)))
        out["profile"] = [round(float(m), 2) for m in med]
    else:
        r, th = geom.polar_mm(xm * 1e3, zm * 1e3)
        d = r - geom.R
        thd = np.degrees(th)
        edges = np.arange(0.0, geom.depth_mm + 1e-9, 1.0)
        dc, md = [], []
        for a, b in zip(edges[:-1], edges[1:]):
            sel = (d >= a) & (d < b) & (np.abs(thd) <= geom.half_angle_deg - 1)
            if sel.sum() > 50:
                dc.append(0.5 * (a + b))
                md.append(np.median(env[sel]))
        dc, md = np.array(dc), np.array(md)
        fit = dc >= CONVEX_GAIN_MIN_D_MM  # the first mm below the surface is nearly empty
        dc, md = dc[fit], md[fit]
        dp = np.polyfit(dc, np.log(md), 4)
        resid = np.log(env + 1e-30) - np.polyval(dp, np.maximum(d, CONVEX_GAIN_MIN_D_MM))
        tc, mt = [], []
        for a in np.arange(-geom.half_angle_deg, geom.half_angle_deg - 1e-9, 2.0):
            sel = (thd >= a) & (thd < a + 2) & (d > 3)
            tc.append(a + 1)
            mt.append(np.median(np.exp(resid[sel])))
        tc, mt = np.array(tc), np.log(np.array(mt))
        tp2 = np.polyfit(tc**2, mt, 2)  # in theta^2
        tp = [float(tp2[0]), 0.0, float(tp2[1]), 0.0, float(tp2[2])]
        out["depth_poly"] = [float(v) for v in dp]
        out["theta_poly"] = tp
        out["fit_rms"] = float(np.sqrt(np.mean((np.log(md) - np.polyval(dp, dc)) ** 2)))
        out["theta_fit_rms"] = float(np.sqrt(np.mean((mt - np.polyval(tp, tc)) ** 2)))
        out["profile"] = [round(float(m), 2) for m in md]
        out["theta_profile_db"] = [round(float(v) * 20 / math.log(10), 2) for v in mt]
    # noise: unit-std white noise through the same chain, with the new gain
    CALIBRATION[scheme_name] = {"depth_poly": out["depth_poly"], "theta_poly": out["theta_poly"]}
    cache = next(iter(_DAS_CACHE.values()))
    acc = np.zeros(len(xm), complex)
    for (k, iq_shape), M in sorted(cache.items()):
        RFn = rng.normal(0.0, 1.0, iq_shape)
        acc += das_apply(pymust.rf2iq(RFn, param), M, len(xm))
    delays = [None] * len(cache)
    if COMPOUNDING == "incoherent":
        acc = np.zeros(len(xm))
        for (k, iq_shape), M in sorted(cache.items()):
            RFn = rng.normal(0.0, 1.0, iq_shape)
            acc += np.abs(das_apply(pymust.rf2iq(RFn, param), M, len(xm)))
    envn = np.abs(acc / len(delays)) * tgc_gain(geom, scheme_name, att, param.fc, xm, zm)
    if kind == "linear":
        bottom = envn.reshape(HEIGHT, WIDTH)[-20:, 60:580]
    else:
        bottom = envn[(d > geom.depth_mm - 3) & (np.abs(thd) < geom.half_angle_deg - 1)]
    out["noise_bottom_per_std"] = float(np.median(bottom))
    CALIBRATION[scheme_name] = saved
    return out


# ==========================================================================
# Scene plans: every image's parameters, drawn from the set's own seed
# ==========================================================================
# Set-specific ranges. The eval sets draw from other seeds AND other
# ranges; the media of MEDIA[set] include eval-only kinds (muscle,
# cyst_phantom, water_glycerol) and the eval transmits differ.
PLAN_CFG = {
    "linear_dev": dict(
        schemes=("pw3_8",), gap_mm=(3.5, 7.0), gap_tilt=2.0, membranes_p=(0.15, 0.5, 0.35),
        membrane_rc=(3.0, 5.5), membrane_tilt=12.0, shadow=(0.45, 0.85), needle_rc=(2.3, 3.8),
        layer_p=0.3, partial_p=0.2,
    ),
    "linear_eval": dict(
        schemes=("pw3_10", "pw3_5"), gap_mm=(3.0, 8.0), gap_tilt=4.0, membranes_p=(0.1, 0.45, 0.45),
        membrane_rc=(2.6, 6.0), membrane_tilt=15.0, shadow=(0.35, 0.8), needle_rc=(2.1, 4.0),
        layer_p=0.35, partial_p=0.3,
    ),
    "convex_dev": dict(
        schemes=("dw3_8",), gap_mm=(3.0, 9.0), gap_tilt=2.0, bottom_p=0.85, membrane_p=0.6,
        bottom_rc=(3.4, 6.0), membrane_rc=(2.5, 4.4), shadow=(0.45, 0.8), needle_rc=(1.3, 1.9),
        n_gap=10,
    ),
    "convex_eval": dict(
        schemes=("dw3_12", "dw1"), gap_mm=(2.5, 11.0), gap_tilt=3.0, bottom_p=0.8, membrane_p=0.65,
        bottom_rc=(3.0, 6.5), membrane_rc=(2.2, 4.7), shadow=(0.35, 0.8), needle_rc=(1.2, 2.0),
        n_gap=10,
    ),
    "artefacts_dev": dict(
        schemes=("pw1",), steep_rc=(5.0, 9.0), needle_rc=(2.2, 3.8), layer_rc=(3.5, 6.0),
        point_rc=(15.0, 60.0), water_media=("water", "water_ethanol"), soft_media=("gel", "agar"),
        dots_media=("water", "gel"),
    ),
    "artefacts_eval": dict(
        schemes=("pw1",), steep_rc=(4.5, 10.0), needle_rc=(2.0, 4.2), layer_rc=(3.0, 6.5),
        point_rc=(12.0, 70.0), water_media=("water", "water_glycerol"), soft_media=("gel", "tissue"),
        dots_media=("water_glycerol", "gel"),
    ),
}

GAUGES = {"22G": 0.7, "20G": 1.0, "18G": 1.2}


def u(rng, r):
    return float(rng.uniform(r[0], r[1]))


def draw_medium(set_name, name, rng):
    m = MEDIA[set_name][name]
    return {
        "name": name,
        "c_m_per_s": m.c_m_per_s,
        "attenuation_db_per_cm_mhz": m.attenuation_db_per_cm_mhz,
        "density": round(u(rng, m.density), 3),
        "rc": m.rc,
        "inhomogeneity_db": round(u(rng, m.inhomogeneity_db), 2),
        "blob_mm": list(m.blob_mm),
        "texture": m.texture,
    }


def draw_needle(rng, angle_deg, kind, rc_range, strong=False):
    """Needle parameters (everything but the geometry)."""
    gauge = str(rng.choice(list(GAUGES), p=[0.45, 0.3, 0.25]))
    steep = math.degrees(math.atan2(abs(math.sin(math.radians(angle_deg))), abs(math.cos(math.radians(angle_deg)))))
    # specular loss: steeper needles return less to the probe
    spec_loss = math.cos(math.radians(steep)) ** 0.75
    if kind == "convex":
        density = 20.0
    else:
        density = 50.0
    nd = {
        "gauge": gauge,
        "thickness_mm": GAUGES[gauge],
        "density": density,
        "rc_base": round(u(rng, rc_range), 3),
        "specular_loss": round(spec_loss, 4),
        "var_db": round(u(rng, (1.5, 4.0)), 2),
        "var_corr_mm": round(u(rng, (1.5, 5.0)), 2),
        "gaps": [],
        "bevel": bool(rng.uniform() < 0.35),
        "reverberation": None,
    }
    nd["rc"] = round(nd["rc_base"] * (1.0 if strong else spec_loss), 4)
    n_gaps = int(rng.choice([0, 1, 2, 3], p=[0.35, 0.35, 0.2, 0.1]))
    nd["_n_gaps"] = n_gaps
    if rng.uniform() < 0.3:
        nd["bead_period_mm"] = round(u(rng, (0.8, 1.6)), 3)
        nd["bead_depth"] = round(u(rng, (0.3, 0.6)), 3)
        nd["bead_phase"] = round(u(rng, (0, 2 * math.pi)), 3)
    if rng.uniform() < (0.55 if kind != "convex" else 0.35):
        nd["reverberation"] = {
            "steps": int(rng.integers(2, 6)),
            "step_mm": round(u(rng, (0.5, 1.0)) * (1.8 if kind == "convex" else 1.0), 3),
            "decay": round(u(rng, (0.35, 0.6)), 3),
        }
    return nd


def place_gaps(rng, nd):
    """Gaps of lower brightness (1-3 mm) along the visible shaft."""
    L = nd["visible_length_px"] * nd["_pixel_mm"]
    gaps = []
    for _ in range(nd.pop("_n_gaps")):
        if L < 8:
            break
        gaps.append({
            "from_tip_mm": round(u(rng, (3.0, L - 2.0)), 3),
            "length_mm": round(u(rng, (1.0, 3.0)), 3),
            "factor": round(u(rng, (0.25, 0.55)), 3),
        })
    nd["gaps"] = gaps
    nd.pop("_pixel_mm")


def stratified_angles(rng, lo, hi, n):
    edges = np.linspace(lo, hi, n + 1)
    a = rng.uniform(edges[:-1], edges[1:])
    return [round(float(v), 2) for v in rng.permutation(a)]


def membrane(rng, z_mm, tilt_max, rc_range, shadow_range, thickness=(0.3, 0.8), sag=1.0, density=60.0, partial=False, xr=(-20.5, 20.5)):
    m = {
        "z_mm": round(z_mm, 3),
        "tilt_deg": round(u(rng, (-tilt_max, tilt_max)), 2),
        "sag_mm": round(u(rng, (-sag, sag)), 3),
        "thickness_mm": round(u(rng, thickness), 3),
        "density": density,
        "rc": round(u(rng, rc_range), 3),
        "mod_db": round(u(rng, (1.5, 3.5)), 2),
        "corr_mm": round(u(rng, (2.0, 6.0)), 2),
        "shadow": round(u(rng, shadow_range), 3) if rng.uniform() < 0.8 else 1.0,
    }
    if partial:
        if rng.uniform() < 0.5:
            m["x_from_mm"] = round(u(rng, (xr[0] * 0.6, xr[1] * 0.3)), 2)
        else:
            m["x_to_mm"] = round(u(rng, (xr[0] * 0.3, xr[1] * 0.6)), 2)
    return m


def _needle_name(medium, angle):
    return f"{medium}_{'L' if angle < 90 else 'R'}{int(round(angle)):03d}"


def plan_linear(set_name, rng):
    cfg = PLAN_CFG[set_name]
    geom = LinearGeom()
    media = list(MEDIA[set_name])
    scenes = []
    angles_l = stratified_angles(rng, 10.0, 60.0, N_NEEDLE // 2)
    angles_r = [round(180.0 - a, 2) for a in stratified_angles(rng, 10.0, 60.0, N_NEEDLE // 2)]
    gap_flags = rng.permutation([True] * (N_NEEDLE // 2) + [False] * (N_NEEDLE - N_NEEDLE // 2))
    med_cycle = [media[i % len(media)] for i in rng.permutation(N_NEEDLE + N_EMPTY)]
    for i in range(N_NEEDLE + N_EMPTY):
        needle = i < N_NEEDLE
        sc = {"index": i, "kind": "needle" if needle else "no-needle", "seed": SET_SEEDS[set_name] + 1 + i}
        sc["scheme"] = str(rng.choice(cfg["schemes"]))
        sc["medium_params"] = draw_medium(set_name, med_cycle[i], rng)
        has_gap = bool(gap_flags[i]) if needle else bool(rng.uniform() < 0.35)
        if has_gap:
            sc["water_gap"] = {
                "z_mm": round(u(rng, cfg["gap_mm"]), 3),
                "tilt_deg": round(u(rng, (-cfg["gap_tilt"], cfg["gap_tilt"])), 2),
                "interface_rc": round(u(rng, (0.8, 2.0)), 3) if rng.uniform() < 0.6 else 0.0,
            }
        top = sc["water_gap"]["z_mm"] + 2.5 if has_gap else 4.0
        # membranes / fascia (and a thicker layer) below the gap
        n_m = int(rng.choice([0, 1, 2], p=cfg["membranes_p"])) if needle else int(rng.choice([1, 2], p=[0.4, 0.6]))
        mems = []
        for _ in range(200):
            if len(mems) == n_m:
                break
            z = u(rng, (top + 1.0, 27.5))
            if all(abs(z - m["z_mm"]) > 4.0 for m in mems):
                mems.append(membrane(rng, z, cfg["membrane_tilt"], cfg["membrane_rc"], cfg["shadow"],
                                     partial=bool(rng.uniform() < cfg["partial_p"])))
        if not needle and rng.uniform() < 0.6 and mems:  # a clearly tilted fascia line
            mems[0]["tilt_deg"] = round(float(rng.choice([-1, 1]) * u(rng, (8.0, cfg["membrane_tilt"]))), 2)
        sc["membranes"] = mems
        layers = []
        if rng.uniform() < (cfg["layer_p"] if needle else 0.6):
            z = u(rng, (22.0, 27.5))
            if all(abs(z - m["z_mm"]) > 3.0 for m in mems):
                ly = membrane(rng, z, 3.0, tuple(0.9 * x for x in cfg["membrane_rc"]), (1.0, 1.0), thickness=(1.5, 3.0), sag=0.3)
                ly["shadow"] = 1.0
                ly["bottom"] = True
                ly["below_factor"] = round(u(rng, (0.1, 0.4)), 3)
                layers.append(ly)
        sc["layers"] = layers
        if sc["medium_params"]["texture"] == "septa":
            sc["septa"] = draw_septa(rng, geom, top)
        if needle:
            angle = angles_l[i // 2] if i % 2 == 0 else angles_r[i // 2]
            nd = draw_needle(rng, angle, "linear", cfg["needle_rc"])
            place_linear_needle(rng, geom, sc, nd, angle, layers)
            sc["needle"] = nd
            sc["name"] = _needle_name(sc["medium_params"]["name"], angle) + f"_{i:02d}"
        else:
            sc["name"] = f"noneedle_{sc['medium_params']['name']}_{i:02d}"
        scenes.append(sc)
    return scenes


def draw_septa(rng, geom, top):
    n = int(rng.integers(14, 26))
    base = u(rng, (-5.0, 5.0))
    out = []
    for _ in range(n):
        out.append({
            "x_mm": round(u(rng, geom.domain_x), 3),
            "z_mm": round(u(rng, (top, geom.domain_z[1])), 3),
            "tilt_deg": round(base + u(rng, (-3.0, 3.0)), 2),
            "length_mm": round(u(rng, (2.5, 9.0)), 3),
            "thickness_mm": round(u(rng, (0.15, 0.35)), 3),
            "rc": round(u(rng, (1.0, 1.8)), 3),
        })
    return out


def place_linear_needle(rng, geom, sc, nd, angle, layers, tip_y=(60.0, 440.0), tip_x=(40.0, 600.0), length=(150.0, 560.0), below_gap_px=25.0):
    """Draw the tip (and entry) of a linear-array needle until it fits."""
    d = direction(angle)
    gap = sc.get("water_gap")
    ylim_layer = min([mm_row(geom, ly["z_mm"] - ly["thickness_mm"] / 2) for ly in layers] + [tip_y[1]]) - 15.0
    for _ in range(5000):
        if gap:
            ex = u(rng, (25.0, WIDTH - 26.0))
            ez = float(curve_z(gap, geom.px_to_mm(ex, 0)[0]))
            ey = float(geom.mm_to_px(0, ez)[1])
            L = u(rng, (length[0], min(length[1], 480.0)))
            tip = (ex + L * d[0], ey + L * d[1])
            if not (geom.inside(*tip, margin=25.0) and tip[1] <= ylim_layer and tip[1] >= ey + below_gap_px):
                continue
            (entry, s_mm) = line_surface_entry(geom, tip, angle, gap)
            entry_at = "water_gap"
        else:
            # mostly from the side border of the insertion side, some from the top border
            if rng.uniform() < 0.8:
                e0 = (0.0 if d[0] > 0 else WIDTH - 1.0, u(rng, (5.0, 220.0)))
            else:
                e0 = (u(rng, (40.0, WIDTH - 41.0)), 0.0)
            L = u(rng, length)
            tip = (e0[0] + L * d[0], e0[1] + L * d[1])
            if not (geom.inside(*tip, margin=25.0) and tip_x[0] <= tip[0] <= tip_x[1] and tip_y[0] <= tip[1] <= min(tip_y[1], ylim_layer)):
                continue
            entry, entry_at = exit_point(geom, tip, angle)
        L = math.hypot(tip[0] - entry[0], tip[1] - entry[1])
        if not (length[0] <= L <= length[1]) or not geom.inside(*entry):
            continue
        if not clear_of_bands(geom, sc.get("membranes", []) + list(layers), tip, TIP_CLEARANCE_MM):
            continue
        break
    else:
        raise RuntimeError(f"cannot place the needle of {sc['index']}")
    set_needle_geometry(geom, nd, angle, tip, entry, entry_at, gap)
    place_gaps(rng, nd)


TIP_CLEARANCE_MM = 1.5  # the tip is at least this far (in depth) from every membrane / layer band


def clear_of_bands(geom, bands, tip, clearance_mm):
    """True if the tip is not within clearance_mm of a membrane / layer band (so its end is visible)."""
    tx, tz = (float(v) for v in geom.px_to_mm(*tip))
    for m in bands:
        if not (m.get("x_from_mm", -1e9) - clearance_mm <= tx <= m.get("x_to_mm", 1e9) + clearance_mm):
            continue
        if abs(tz - float(curve_z(m, tx))) < m["thickness_mm"] / 2 + clearance_mm:
            return False
    return True


def mm_row(geom, z_mm):
    return float(geom.mm_to_px(0.0, z_mm)[1])


def set_needle_geometry(geom, nd, angle, tip, entry, entry_at, gap, ext_mm=None):
    nd["angle_deg"] = round(angle_of(entry, tip), 6)
    assert abs(nd["angle_deg"] - angle) < 1e-4 or abs(abs(nd["angle_deg"] - angle) - 180) < 1e-4
    nd["tip"] = [round(float(tip[0]), 3), round(float(tip[1]), 3)]
    nd["entry"] = [round(float(entry[0]), 3), round(float(entry[1]), 3)]
    nd["angle_deg"] = round(angle_of(nd["entry"], nd["tip"]), 4)
    nd["visible_length_px"] = round(math.hypot(nd["tip"][0] - nd["entry"][0], nd["tip"][1] - nd["entry"][1]), 3)
    nd["entry_at"] = entry_at
    nd["_pixel_mm"] = geom.pixel_mm
    if gap:
        nd["surface"] = {k: gap[k] for k in ("z_mm", "tilt_deg")} | ({"sag_mm": gap["sag_mm"]} if "sag_mm" in gap else {})
        # cut at the surface by the surface test; long enough for the band's
        # corners (half the thickness over the tangent of the crossing angle)
        steep = abs(math.sin(math.radians(nd["angle_deg"])))
        nd["extend_mm"] = round(min(10.0, nd["thickness_mm"] / 2 / max(steep, 0.08) + 0.5), 3)
    else:
        nd["extend_mm"] = 4.0 if ext_mm is None else ext_mm


def plan_convex(set_name, rng):
    cfg = PLAN_CFG[set_name]
    geom = ConvexGeom(**CONVEX_GEOMS[set_name])
    media = list(MEDIA[set_name])
    z_surface = geom.R - geom.h  # probe surface on the axis
    z_fan_bottom = geom.r_max - geom.h  # fan bottom on the axis
    angles_l = stratified_angles(rng, 15.0, 60.0, N_NEEDLE // 2)
    angles_r = [round(180.0 - a, 2) for a in stratified_angles(rng, 15.0, 60.0, N_NEEDLE // 2)]
    gap_flags = rng.permutation([True] * cfg["n_gap"] + [False] * (N_NEEDLE - cfg["n_gap"]))
    med_cycle = [media[i % len(media)] for i in rng.permutation(N_NEEDLE + N_EMPTY)]
    scenes = []
    for i in range(N_NEEDLE + N_EMPTY):
        needle = i < N_NEEDLE
        sc = {"index": i, "kind": "needle" if needle else "no-needle", "seed": SET_SEEDS[set_name] + 1 + i}
        sc["scheme"] = str(rng.choice(cfg["schemes"]))
        sc["medium_params"] = draw_medium(set_name, med_cycle[i], rng)
        has_gap = bool(gap_flags[i]) if needle else i in (N_NEEDLE + 1, N_NEEDLE + 4)
        if has_gap:
            sc["water_gap"] = {
                "z_mm": round(z_surface + u(rng, cfg["gap_mm"]), 3),
                "tilt_deg": round(u(rng, (-cfg["gap_tilt"], cfg["gap_tilt"])), 2),
                "interface_rc": round(u(rng, (0.3, 0.8)), 3) if rng.uniform() < 0.6 else 0.0,
            }
        top = sc["water_gap"]["z_mm"] if has_gap else z_surface
        layers, mems = [], []
        has_bottom = rng.uniform() < cfg["bottom_p"]
        has_mem = (rng.uniform() < cfg["membrane_p"]) or not has_bottom
        if has_bottom:
            ly = membrane(rng, z_fan_bottom - u(rng, (5.0, 16.0)), 3.0, cfg["bottom_rc"], (1.0, 1.0),
                          thickness=(1.5, 3.0), sag=0.0, density=12.0)
            if rng.uniform() < 0.5:  # curved container bottom
                ly["sag_mm"] = round(u(rng, (-0.9, 0.6)), 3)
            ly.update(shadow=1.0, bottom=True, below_factor=round(u(rng, (0.05, 0.25)), 3), corr_mm=round(u(rng, (6, 15)), 2))
            layers.append(ly)
        zmin = top + (28.0 if needle else 14.0)  # room for the needle above the membrane
        zmax = (layers[0]["z_mm"] - 10.0) if layers else z_fan_bottom - 15.0
        if has_mem and zmax > zmin:
            m = membrane(rng, u(rng, (zmin, zmax)), 5.0, cfg["membrane_rc"], cfg["shadow"],
                         thickness=(0.5, 1.1), sag=0.25, density=12.0)
            m["corr_mm"] = round(u(rng, (5, 12)), 2)
            mems.append(m)
        sc["membranes"], sc["layers"] = mems, layers
        if sc["medium_params"]["texture"] == "cysts":
            sc["cysts"] = []
            for _ in range(int(rng.integers(2, 5))):
                r = u(rng, (1.5, 4.5))
                rr = u(rng, (geom.R + 15, geom.r_max - 10))
                t = u(rng, (-geom.alpha * 0.85, geom.alpha * 0.85))
                sc["cysts"].append({"x_mm": round(rr * math.sin(t), 3), "z_mm": round(rr * math.cos(t) - geom.h, 3), "radius_mm": round(r, 3)})
        if needle:
            angle = angles_l[i // 2] if i % 2 == 0 else angles_r[i // 2]
            nd = draw_needle(rng, angle, "convex", cfg["needle_rc"])
            place_convex_needle(rng, geom, sc, nd, angle)
            sc["needle"] = nd
            sc["name"] = _needle_name(sc["medium_params"]["name"], angle) + f"_{i:02d}"
        else:
            sc["name"] = f"noneedle_{sc['medium_params']['name']}_{i:02d}"
        scenes.append(sc)
    return scenes


def above_all(geom, sc, tip, clearance_mm):
    tx, tz = (float(v) for v in geom.px_to_mm(*tip))
    for m in sc["membranes"] + sc["layers"]:
        if tz > float(curve_z(m, tx)) - m["thickness_mm"] / 2 - clearance_mm:
            return False
    return True


def place_convex_needle(rng, geom, sc, nd, angle):
    d = direction(angle)
    gap = sc.get("water_gap")
    want = "left_fan_edge" if angle < 90 else "right_fan_edge"
    for _ in range(20000):
        if gap:
            ex = u(rng, (0.0, WIDTH - 1.0))
            ez = float(curve_z(gap, geom.px_to_mm(ex, 0)[0]))
            ey = float(geom.mm_to_px(0, ez)[1])
            if not geom.inside(ex, ey, margin=12.0):
                continue
            L = u(rng, (140.0, 360.0))
            tip = (ex + L * d[0], ey + L * d[1])
            entry, _ = line_surface_entry(geom, tip, angle, gap)
            entry_at = "water_gap"
        else:
            rr = u(rng, (geom.R + 12.0, geom.r_max - 8.0))
            t = u(rng, (-geom.alpha + 0.07, geom.alpha - 0.07))
            tip = tuple(float(v) for v in geom.mm_to_px(rr * math.sin(t), rr * math.cos(t) - geom.h))
            if not geom.inside(*tip, margin=15.0):
                continue
            entry, entry_at = exit_point(geom, tip, angle)
            if entry_at != want:
                continue
        if not geom.inside(*tip, margin=15.0) or not above_all(geom, sc, tip, 3.0):
            continue
        L = math.hypot(tip[0] - entry[0], tip[1] - entry[1])
        if not (140.0 <= L <= 400.0):
            continue
        break
    else:
        raise RuntimeError(f"cannot place the needle of {sc['index']}")
    set_needle_geometry(geom, nd, angle, tip, entry, entry_at, gap, ext_mm=10.0)
    place_gaps(rng, nd)


def plan_artefacts(set_name, rng):
    cfg = PLAN_CFG[set_name]
    geom = LinearGeom()
    scenes = []
    cats = ["steep"] * 8 + ["shallow"] * 8 + ["crossing"] * 8 + ["dots"] * 3 + ["step_edge"] * 3
    ang = {
        "steep": (stratified_angles(rng, 45.0, 55.0, 4), [round(180 - a, 2) for a in stratified_angles(rng, 45.0, 55.0, 4)]),
        "shallow": (stratified_angles(rng, 10.0, 25.0, 4), [round(180 - a, 2) for a in stratified_angles(rng, 10.0, 25.0, 4)]),
        "crossing": (stratified_angles(rng, 20.0, 60.0, 4), [round(180 - a, 2) for a in stratified_angles(rng, 20.0, 60.0, 4)]),
    }
    for i, cat in enumerate(cats):
        needle = i < N_NEEDLE
        sc = {"index": i, "kind": "needle" if needle else "no-needle", "seed": SET_SEEDS[set_name] + 1 + i, "category": cat}
        sc["scheme"] = "pw1"
        j = i % 8
        angle = None
        if cat == "steep":
            medium = cfg["water_media"][j % 2]
        elif cat == "shallow":
            medium = (cfg["soft_media"] + cfg["water_media"][:1])[j % 3]
        elif cat == "crossing":
            medium = list(MEDIA[set_name])[2 + j % 2] if len(MEDIA[set_name]) > 2 else cfg["soft_media"][j % 2]
            medium = cfg["soft_media"][j % 2]
        elif cat == "dots":
            medium = cfg["dots_media"][(i - N_NEEDLE) % 2]
        else:
            medium = (cfg["water_media"][0], "gel")[(i - N_NEEDLE) % 2]
        sc["medium_params"] = draw_medium(set_name, medium, rng)
        if sc["medium_params"]["texture"] == "particles":
            n = int(rng.integers(25, 60))
            sc["particles"] = [[round(u(rng, geom.domain_x), 3), round(u(rng, (2.0, 30.0)), 3), round(u(rng, (1.0, 3.5)), 3)] for _ in range(n)]
        sc["membranes"], sc["layers"] = [], []
        if needle:
            angle = ang[cat][j % 2][j // 2]
        if cat == "steep":
            if rng.uniform() < 0.5:  # tank bottom
                sc["layers"].append(bottom_layer(rng, cfg, u(rng, (24.0, 28.0))))
            nd = draw_needle(rng, angle, "artefacts", cfg["steep_rc"])
            place_linear_needle(rng, geom, sc, nd, angle, sc["layers"], tip_y=(150.0, 440.0), length=(200.0, 560.0))
        elif cat == "shallow":
            nd = draw_needle(rng, angle, "artefacts", cfg["needle_rc"])
            place_linear_needle(rng, geom, sc, nd, angle, [], tip_y=(150.0, 360.0), tip_x=(120.0, 520.0), length=(220.0, 600.0))
            tx, tz = (float(v) for v in geom.px_to_mm(*nd["tip"]))
            ly = bottom_layer(rng, cfg, 0.0)
            ly["tilt_deg"], ly["sag_mm"] = 0.0, 0.0
            ly["z_mm"] = round(tz + u(rng, (1.0, 3.0)) + ly["thickness_mm"] / 2, 3)  # top 1-3 mm below the tip
            if rng.uniform() < 0.5:
                # only below part of the shaft: from the entry-side border to the
                # point P of the shaft (35-75 % of the way to the tip), its top 1-3 mm
                # below P; the tip lies beyond the end of the layer
                ex, ez = (float(v) for v in geom.px_to_mm(*nd["entry"]))
                f = u(rng, (0.35, 0.75))
                xm, zp = ex + (tx - ex) * f, ez + (tz - ez) * f
                ly["z_mm"] = round(zp + u(rng, (1.0, 3.0)) + ly["thickness_mm"] / 2, 3)
                if angle < 90:
                    ly["x_to_mm"] = round(xm, 3)
                else:
                    ly["x_from_mm"] = round(xm, 3)
                ly["partial"] = True
            sc["layers"].append(ly)
        elif cat == "crossing":
            m = membrane(rng, u(rng, (7.0, 19.0)), 15.0, (cfg["layer_rc"][0] * 0.8, cfg["layer_rc"][1]), (0.4, 0.75),
                         thickness=(0.4, 0.9), sag=0.5)
            m["shadow"] = round(u(rng, (0.4, 0.75)), 3)
            sc["membranes"].append(m)
            nd = draw_needle(rng, angle, "artefacts", cfg["needle_rc"])
            for _ in range(200):
                place_linear_needle(rng, geom, sc, nd, angle, [], tip_y=(80.0, 440.0), length=(200.0, 600.0))
                tx, tz = (float(v) for v in geom.px_to_mm(*nd["tip"]))
                ex, ez = (float(v) for v in geom.px_to_mm(*nd["entry"]))
                below = tz - float(curve_z(m, tx))
                if 2.0 + m["thickness_mm"] / 2 <= below <= 8.0 and ez < float(curve_z(m, ex)) - 1.0:
                    break
                nd = draw_needle(rng, angle, "artefacts", cfg["needle_rc"])
            else:
                raise RuntimeError("crossing needle")
        elif cat == "dots":
            sc["layers"].append(bottom_layer(rng, cfg, u(rng, (20.0, 27.0))))
            zmax = sc["layers"][0]["z_mm"] - 3.0
            sc["points"] = [{"x_mm": round(u(rng, (-17.0, 17.0)), 3), "z_mm": round(u(rng, (3.0, zmax)), 3),
                             "rc": round(u(rng, cfg["point_rc"]), 2)} for _ in range(int(rng.integers(3, 9)))]
        else:  # step edge: a long bright straight tilted reflector, bright tissue below
            tilt = float(rng.choice([-1, 1])) * u(rng, (20.0, 35.0))
            sc["step_edge"] = {"z_mm": round(u(rng, (11.0, 19.0)), 3), "tilt_deg": round(tilt, 2),
                               "density": CAL_DENSITY["linear"], "rc": round(u(rng, (1.2, 2.0)), 3)}
            sc["points"] = [{"x_mm": round(u(rng, (-17.0, 17.0)), 3), "z_mm": round(u(rng, (3.0, 10.0)), 3),
                             "rc": round(u(rng, cfg["point_rc"]), 2)} for _ in range(int(rng.integers(0, 3)))]
            sc["points"] = [p for p in sc["points"] if p["z_mm"] < float(curve_z(sc["step_edge"], p["x_mm"])) - 2]
            if (i - N_NEEDLE) % 3 == 2:
                sc["layers"].append(bottom_layer(rng, cfg, u(rng, (25.0, 28.0))))
        if needle:
            sc["needle"] = nd
            sc["name"] = f"{cat}_" + _needle_name(medium, angle) + f"_{i:02d}"
        else:
            sc["name"] = f"noneedle_{cat}_{medium}_{i:02d}"
        scenes.append(sc)
    return scenes


def bottom_layer(rng, cfg, z_mm):
    ly = {
        "z_mm": round(z_mm, 3), "tilt_deg": round(u(rng, (-2.0, 2.0)), 2), "sag_mm": 0.0,
        "thickness_mm": round(u(rng, (1.5, 4.0)), 3), "density": 60.0, "rc": round(u(rng, cfg["layer_rc"]), 3),
        "mod_db": round(u(rng, (1.0, 3.0)), 2), "corr_mm": round(u(rng, (4.0, 10.0)), 2), "shadow": 1.0,
        "bottom": True, "below_factor": round(u(rng, (0.05, 0.3)), 3),
    }
    ly["z_mm"] = round(z_mm + ly["thickness_mm"] / 2, 3) if z_mm else 0.0
    return ly


@lru_cache(maxsize=None)
def plan(set_name: str) -> tuple:
    rng = np.random.default_rng(SET_SEEDS[set_name])
    kind = set_name.split("_")[0]
    scenes = {"linear": plan_linear, "convex": plan_convex, "artefacts": plan_artefacts}[kind](set_name, rng)
    names = [s["name"] for s in scenes]
    assert len(set(names)) == len(names)
    return tuple(scenes)


# ==========================================================================
# Rendering, truth
# ==========================================================================
def describe(sc: dict) -> tuple[str, list[str]]:
    """Short scene description and the list of distractors."""
    med = sc["medium_params"]
    parts = [f"{med['name']} ({med['density']:.3g}/mm2" + (f", +-{med['inhomogeneity_db']:.1f} dB" if med["inhomogeneity_db"] else "") + ")"]
    dis = []
    if sc.get("water_gap"):
        g = sc["water_gap"]
        parts.append(f"water gap to {g['z_mm']:.1f} mm" + (" (interface echo)" if g.get("interface_rc") else ""))
        dis.append("water_gap")
    for m in sc.get("membranes", []):
        p = "partial " if ("x_from_mm" in m or "x_to_mm" in m) else ""
        parts.append(f"{p}membrane at {m['z_mm']:.1f} mm tilt {m['tilt_deg']:+.1f} deg" + (f", shadow x{m['shadow']:.2f}" if m["shadow"] < 1 else ""))
    if sc.get("membranes"):
        dis.append("membrane")
        if any(m["shadow"] < 1 for m in sc["membranes"]):
            dis.append("shadow")
    for ly in sc.get("layers", []):
        p = "partial " if ("x_from_mm" in ly or "x_to_mm" in ly) else ""
        parts.append(f"{p}bottom layer at {ly['z_mm'] - ly['thickness_mm'] / 2:.1f}-{ly['z_mm'] + ly['thickness_mm'] / 2:.1f} mm")
    if sc.get("layers"):
        dis.append("bottom_layer")
    if sc.get("step_edge"):
        parts.append(f"tilted step edge {sc['step_edge']['tilt_deg']:+.1f} deg (bright tissue below)")
        dis.append("step_edge")
    if sc.get("points"):
        parts.append(f"{len(sc['points'])} point targets")
        dis.append("point_targets")
    if sc.get("cysts"):
        parts.append(f"{len(sc['cysts'])} cysts")
        dis.append("cysts")
    if sc.get("septa"):
        parts.append(f"{len(sc['septa'])} septa")
        dis.append("septa")
    if sc.get("particles"):
        parts.append(f"{len(sc['particles'])} bright particles")
        dis.append("particles")
    nd = sc.get("needle")
    if nd:
        s = f"{nd['gauge']} needle from {nd['entry_at'].replace('_', ' ')}"
        if nd.get("reverberation"):
            s += ", reverberation"
            dis.append("reverberation")
        if nd["gaps"]:
            s += f", {len(nd['gaps'])} dim gap(s)"
        if nd.get("bead_period_mm"):
            s += ", beaded"
        if nd["bevel"]:
            s += ", bevel"
        parts.insert(0, s)
    else:
        parts.insert(0, "no needle")
    return "; ".join(parts), dis


def render(set_name: str, sc: dict, out_dir: Path) -> dict:
    """Simulate one image, write its PNG, return its truth record."""
    kind = set_name.split("_")[0]
    geom = geometry(set_name)
    t0 = time.perf_counter()
    rng = np.random.default_rng(sc["seed"])
    x, z, rc, tag = build_scatterers(sc, geom, rng)
    med = sc["medium_params"]
    nstd = noise_std(kind, sc["scheme"])
    iqb, mask, param, timing = beamform(set_name, geom, sc["scheme"], med["c_m_per_s"], med["attenuation_db_per_cm_mhz"], x, z, rc, rng, nstd)
    xm, zm, _ = beam_points_m(geom)
    env = np.abs(iqb) * tgc_gain(geom, sc["scheme"], med["attenuation_db_per_cm_mhz"], param.fc, xm, zm)
    img = gs.log_compress(to_image(env, mask), ref=10 ** (LEVEL_DB[kind] / 20), dr_db=DR_DB)
    if mask is not None:
        img[~mask] = 0
    gs.write_png(out_dir / (sc["name"] + ".png"), img)
    rec = truth_record(set_name, sc, geom)
    rec["n_scatterers"] = int(len(rc))
    rec["n_needle_scatterers"] = int((tag == 6).sum())
    rec["timing_s"] = timing
    rec["runtime_s"] = round(time.perf_counter() - t0, 1)
    return rec


def truth_record(set_name, sc, geom) -> dict:
    med = sc["medium_params"]
    scene_txt, dis = describe(sc)
    rec = {
        "image": sc["name"] + ".png",
        "kind": sc["kind"],
        "scene": scene_txt,
        "medium": med["name"],
        "c_m_per_s": med["c_m_per_s"],
        "attenuation_db_per_cm_mhz": med["attenuation_db_per_cm_mhz"],
        "needle": sc["kind"] == "needle",
    }
    nd = sc.get("needle")
    if nd:
        tx, tz = geom.px_to_mm(*nd["tip"])
        ex, ez = geom.px_to_mm(*nd["entry"])
        rec.update(
            entry=nd["entry"],
            tip=nd["tip"],
            tip_mm=[round(float(tx), 4), round(float(tz), 4)],
            entry_mm=[round(float(ex), 4), round(float(ez), 4)],
            angle_deg=nd["angle_deg"],
            visible_length_px=nd["visible_length_px"],
            bevel=nd["bevel"],
            entry_at=nd["entry_at"],
            gauge=nd["gauge"],
            needle_thickness_mm=nd["thickness_mm"],
            needle_rc=nd["rc"],
        )
        if nd.get("reverberation"):
            rec["reverberation"] = nd["reverberation"]
        if nd["gaps"]:
            rec["shaft_gaps"] = nd["gaps"]
    rec["distractors"] = dis
    if sc.get("category"):
        rec["category"] = sc["category"]
    rec["transmit"] = sc["scheme"]
    for key in ("water_gap", "membranes", "layers", "step_edge", "points", "cysts"):
        if sc.get(key):
            rec[key] = sc[key]
    rec["medium_params"] = {k: med[k] for k in ("density", "rc", "inhomogeneity_db")}
    rec["seed"] = sc["seed"]
    return rec


def transmit_text(kind):
    if kind == "linear":
        return "coherently compounded plane waves (scheme per image: pw3_A = tilts -A, 0, +A deg), L11-5v"
    if kind == "convex":
        return "diverging waves from virtual sources (x, -h) (scheme per image: dw1 = apex only, dw3_A = x = -A, 0, +A mm), coherently compounded, C5-2v"
    return "one plane wave, 0 deg, L11-5v"


def truth_header(set_name: str) -> dict:
    kind, split = set_name.split("_")
    geom = geometry(set_name)
    h = {
        "pixel_mm": geom.pixel_mm,
        "width": WIDTH,
        "height": HEIGHT,
        "probe": "C5-2v" if kind == "convex" else "L11-5v",
        "first_row_depth_mm": round(geom.z0_mm, 6),
        "x0_mm": round(geom.x0_mm, 6),
        "coordinates": (
            "pixels: x = column (right), y = row (down), origin at the centre of the top-left pixel; x_mm = x0_mm + "
            "pixel_mm * x, z_mm = first_row_depth_mm + pixel_mm * y (x_mm = 0 at the array centre; z_mm = depth below "
            + ("the array" if kind != "convex" else "the chord through the end elements of the convex array; the apex (centre of curvature) is at z_mm = -h")
            + ")"
        ),
        "angle_convention": "angle_deg = atan2(dy, dx) mod 180 of the shaft direction entry -> tip",
        "entry_convention": (
            "entry = proximal end of the visible shaft segment: where the shaft crosses the image border (linear) "
            "or the fan boundary (convex), or where it leaves the water gap and enters the scattering medium "
            "(entry_at = water_gap); tip = end of the shaft band"
        ),
        "transmit": transmit_text(kind),
        "dynamic_range_db": DR_DB,
        "generator": "data/generate_realistic.py",
        "pymust_version": "0.1.9",
        "set": set_name,
        "split": split,
        "tuning": "never tune on this set" if split == "eval" else "development set (tuning allowed)",
        "set_seed": SET_SEEDS[set_name],
    }
    if kind == "convex":
        h["fan"] = geom.fan_record()
    h["images"] = []
    return h


def write_truth(set_name, out_dir: Path, records: dict) -> None:
    truth = truth_header(set_name)
    order = [s["name"] + ".png" for s in plan(set_name)]
    truth["images"] = [records[k] for k in order if k in records]
    tmp = out_dir / (TRUTH_NAME + ".tmp")
    tmp.write_text(json.dumps(truth, indent=1) + "\n")
    os.replace(tmp, out_dir / TRUTH_NAME)


def load_records(set_name, out_dir: Path) -> dict:
    p = out_dir / TRUTH_NAME
    if not p.exists():
        return {}
    known = {s["name"] + ".png" for s in plan(set_name)}
    return {r["image"]: r for r in json.loads(p.read_text())["images"] if r["image"] in known}


# ==========================================================================
# Verification (--verify) and overlays (--overlay)
# ==========================================================================
def _profiles(img, rec):
    """Along-axis coordinate u (0 at the tip, < 0 towards the entry) and normal offset v of every pixel."""
    h, w = img.shape
    yy, xx = np.mgrid[0:h, 0:w]
    tip = np.array(rec["tip"], float)
    d = direction(rec["angle_deg"])
    n = np.array([-d[1], d[0]]) if d[0] >= 0 else np.array([d[1], -d[0]])  # n[1] >= 0: deeper
    rel = np.stack([xx - tip[0], yy - tip[1]], -1)
    return rel @ d, rel @ n


def verify_needle(img, rec, fan_mask=None):
    """Band centre / width (gs.verify_image without the Gabor part), tip and entry step positions.

    tip_u_px: step (bright -> dark) of the along-axis profile (|v| <= 3 px)
    around the tip, 0 = at the true tip, > 0 beyond it. entry_u_px (only for
    entry_at = water_gap): step (dark -> bright) around the true entry, 0 = at
    the entry, > 0 = inside the shaft. raw_ratio: median on the shaft /
    median of the background 40-80 px away on the shallow side.
    """
    f = img.astype(float)
    uu, vv = _profiles(img, rec)
    tip = np.array(rec["tip"], float)
    entry = np.array(rec["entry"], float)
    L = float(np.hypot(*(tip - entry)))
    shaft = (uu < -10) & (uu > -L + 10)
    if fan_mask is not None:
        shaft &= fan_mask
    offs = np.arange(-25, 26)
    prof = np.array([f[shaft & (np.abs(vv - o) <= 0.5)].mean() for o in offs])
    half = 0.5 * (prof.max() + np.median(prof))
    k = int(np.argmax(prof))
    lo = k
    while lo > 0 and prof[lo - 1] >= half:
        lo -= 1
    hi = k
    while hi < len(prof) - 1 and prof[hi + 1] >= half:
        hi += 1
    band = np.abs(vv) <= 3
    us = np.arange(-60, 41)
    along = np.array([f[band & (np.abs(uu - q) <= 0.5)].mean() if (band & (np.abs(uu - q) <= 0.5)).any() else np.nan for q in us])
    ok = ~np.isnan(along)
    out = {
        "v_peak_px": round(float(0.5 * (offs[lo] + offs[hi])), 1),
        "band_width_px": int(offs[hi] - offs[lo] + 1),
        "tip_u_px": round(float(gs._step_fit(us[ok], along[ok])), 1),
    }
    if rec.get("entry_at") == "water_gap":
        ue = np.arange(-40, 61)  # from the entry, > 0 towards the tip
        s = uu + L  # 0 at the entry
        prof_e = np.array([f[band & (np.abs(s - q) <= 0.5)].mean() for q in ue])
        # dark -> bright step = bright -> dark step of the reversed profile
        out["entry_u_px"] = round(float(-gs._step_fit(-ue[::-1], prof_e[::-1])), 1)
    bg = shaft & (vv < -40) & (vv > -80)
    if fan_mask is not None:
        bg &= fan_mask
    if bg.sum() > 50:
        out["raw_ratio"] = round(float(np.median(f[shaft & band]) / max(np.median(f[bg]), 1.0)), 2)
    return out


def verify(sets, root: Path) -> int:
    from PIL import Image

    bad = 0
    for set_name in sets:
        out_dir = root / set_name
        truth = json.loads((out_dir / TRUTH_NAME).read_text())
        geom = geometry(set_name)
        fan = geom.fan_mask() if isinstance(geom, ConvexGeom) else None
        recs = truth["images"]
        n_needle = sum(r["needle"] for r in recs)
        print(f"== {set_name}: {len(recs)} records ({n_needle} needle, {len(recs) - n_needle} no-needle)", flush=True)
        if len(recs) != N_NEEDLE + N_EMPTY or n_needle != N_NEEDLE:
            print("   WRONG COUNT")
            bad += 1
        for rec in recs:
            p = out_dir / rec["image"]
            if not p.exists():
                print(f"   missing {rec['image']}")
                bad += 1
                continue
            img = np.asarray(Image.open(p))
            assert img.shape == (HEIGHT, WIDTH) and img.dtype == np.uint8, rec["image"]
            line = f"   {rec['image']:40s} mean={img.mean():5.1f}"
            if rec["needle"]:
                problems = []
                for key in ("entry", "tip"):
                    x, y = rec[key]
                    if not (0 <= x <= WIDTH - 1 and 0 <= y <= HEIGHT - 1):
                        problems.append(f"{key} outside the image")
                    if fan is not None and geom.dist_to_boundary_px(x, y) < -0.01:
                        problems.append(f"{key} outside the fan")
                if abs(angle_of(rec["entry"], rec["tip"]) - rec["angle_deg"]) > 1e-3:
                    problems.append("angle")
                r = verify_needle(img, rec, fan)
                line += "  " + "  ".join(f"{k}={v}" for k, v in r.items())
                if problems:
                    line += "  PROBLEM: " + ", ".join(problems)
                    bad += 1
            print(line, flush=True)
    print("OK" if not bad else f"{bad} problem(s)")
    return 1 if bad else 0


def overlay(sets, root: Path, dest: Path) -> None:
    """Copies of the images with the true entry (green), tip (red) and fan drawn (RGB PNG)."""
    from PIL import Image, ImageDraw

    dest.mkdir(parents=True, exist_ok=True)
    for set_name in sets:
        truth = json.loads((root / set_name / TRUTH_NAME).read_text())
        for rec in truth["images"]:
            p = root / set_name / rec["image"]
            if not p.exists():
                continue
            im = Image.open(p).convert("RGB")
            dr = ImageDraw.Draw(im)
            if rec["needle"]:
                (ex, ey), (tx, ty) = rec["entry"], rec["tip"]
                d = direction(rec["angle_deg"])
                nx, ny = -d[1], d[0]
                off = 14  # draw the axis 14 px to the shallow side, not over the shaft
                dr.line([(ex - off * nx, ey - off * ny), (tx - off * nx, ty - off * ny)], fill=(255, 255, 0), width=1)
                for (x, y), col in (((ex, ey), (0, 255, 0)), ((tx, ty), (255, 0, 0))):
                    dr.ellipse([x - 5, y - 5, x + 5, y + 5], outline=col, width=2)
            im.save(dest / f"{set_name}__{rec['image']}")


# ==========================================================================
# Command line
# ==========================================================================
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--set", action="append", default=[], choices=SET_NAMES, help="set to make (repeatable; default: all six, dev first)")
    ap.add_argument("--only", action="append", default=[], metavar="NAME", help="image name (repeatable)")
    ap.add_argument("--skip-existing", action="store_true", help="skip images whose PNG and record exist")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    ap.add_argument("--out", type=Path, default=OUT_ROOT, help="output root (one folder per set)")
    ap.add_argument("--list", action="store_true", help="print the image plans and exit")
    ap.add_argument("--verify", action="store_true", help="check the written sets and exit")
    ap.add_argument("--overlay", type=Path, metavar="DIR", help="write images with the truth drawn on them to DIR and exit")
    ap.add_argument("--calibrate", action="append", default=[], metavar="SCHEME[:ATT]",
                    help="print the calibration of a transmit scheme (at attenuation ATT, default 0 and 0.5) and exit")
    args = ap.parse_args(argv)
    sets = args.set or list(SET_NAMES)

    if args.calibrate:
        for s in args.calibrate:
            name, _, att = s.partition(":")
            for a in ([float(att)] if att else CAL_ATTENUATIONS):
                print(json.dumps(calibrate(name, a)), flush=True)
        return 0
    if args.verify:
        return verify(sets, args.out)
    if args.overlay:
        overlay(sets, args.out, args.overlay)
        return 0
    if args.list:
        for set_name in sets:
            for sc in plan(set_name):
                rec = truth_record(set_name, sc, geometry(set_name))
                extra = f" angle={rec['angle_deg']:.2f} entry={rec['entry']} tip={rec['tip']}" if rec["needle"] else ""
                print(f"{set_name:15s} {rec['image']:40s} {sc['scheme']:7s}{extra}\n    {rec['scene']}")
        return 0

    only = {n[:-4] if n.endswith(".png") else n for n in args.only}
    all_names = {s["name"] for set_name in sets for s in plan(set_name)}
    if only - all_names:
        ap.error(f"unknown image name(s): {sorted(only - all_names)}")
    t_start = time.perf_counter()
    for set_name in sets:
        out_dir = args.out / set_name
        out_dir.mkdir(parents=True, exist_ok=True)
        records = load_records(set_name, out_dir)
        todo = [s for s in plan(set_name) if not only or s["name"] in only]
        if args.skip_existing:
            todo = [s for s in todo if not ((out_dir / (s["name"] + ".png")).exists() and s["name"] + ".png" in records)]
        # group by DAS matrices (scheme, speed of sound): they are built once per group
        todo.sort(key=lambda s: (s["scheme"], s["medium_params"]["c_m_per_s"], s["index"]))
        print(f"{set_name}: {len(todo)} image(s), {args.jobs} process(es)", flush=True)
        if args.jobs <= 1:
            for s in todo:
                rec = render(set_name, s, out_dir)
                # another run may have added images to the set meanwhile: keep its records
                records = {**records, **load_records(set_name, out_dir), rec["image"]: rec}
                write_truth(set_name, out_dir, records)
                print(f"  {rec['image']:44s} {rec['runtime_s']:6.1f} s  {rec['timing_s']}  n={rec['n_scatterers']}", flush=True)
        else:
            from concurrent.futures import ProcessPoolExecutor, as_completed

            with ProcessPoolExecutor(max_workers=args.jobs) as ex:
                futs = [ex.submit(render, set_name, s, out_dir) for s in todo]
                for f in as_completed(futs):
                    rec = f.result()
                    records[rec["image"]] = rec
                    write_truth(set_name, out_dir, records)
                    print(f"  {rec['image']:44s} {rec['runtime_s']:6.1f} s", flush=True)
        if records:
            write_truth(set_name, out_dir, records)
    print(f"total wall time {time.perf_counter() - t_start:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
