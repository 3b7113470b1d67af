"""Generate the simulated B-mode sample images in ``data/samples/`` with PyMUST.

This script is a *data generator*, not part of the ``needleloc`` package: the
tests must never import or run it (PyMUST is not a project dependency). It
needs PyMUST 0.1.9 (``pip install pymust==0.1.9``) on top of
``environment.lock``; see ``data/README.md`` for the set-up.

What it makes
-------------
640 x 480 (width x height) 8-bit greyscale PNGs, 0.06 mm per pixel
(38.4 mm lateral x 28.8 mm depth), each simulated with one 0-degree plane
wave from the 128-element L11-5v linear array (7.6 MHz, pitch 0.3 mm, so the
38.4 mm aperture spans exactly the image width), plus ``truth.json`` with the
ground truth of every image.

Geometry (conventions C1)
-------------------------
Pixel ``(x_px, y_px)`` (x = column to the right, y = row downward, origin at
the centre of the top-left pixel) is the beamformed point

    x_m = (X0_MM + PIXEL_MM * x_px) * 1e-3      (lateral, 0 = array centre)
    z_m = (FIRST_ROW_MM + PIXEL_MM * y_px) * 1e-3  (depth below the array)

with ``X0_MM = -19.17`` (image centred on the array) and
``FIRST_ROW_MM = 1.5``. DAS beamforming (``dasmtx``) is evaluated exactly at
these pixel centres, so a scatterer at (x_m, z_m) images at that pixel; this
was checked with point targets (peak within 0.1 px, for c = 1540 and
1496.7 m/s). The same ``param.c`` (the medium's speed of sound) is used in
``simus`` and ``dasmtx``, so the geometry is exact for every medium.

``angle_deg = atan2(dy, dx) mod 180`` of the shaft direction (entry -> tip)
in image coordinates: 15-60 deg for a needle entering at the left / top-left
and going down-right, 120-165 deg for one entering at the right / top-right;
the hard cases are shallower (8 and 12 deg; 168 and 172 deg).
``entry`` is where the shaft line crosses the image border (x = 0, x = 639 or
y = 0 in pixel coordinates), ``tip`` the end of the shaft band.

Physical model (all scatterers are 2-D, y = 0)
----------------------------------------------
* Medium: uniformly random scatterers over x in [-20.5, 20.5] mm,
  z in [0.5, 31] mm, Rayleigh-distributed reflection coefficients; density
  and strength per medium (``MEDIA``): water and water-ethanol have a few
  weak scatterers (nearly black background), gelatin a sparse weak speckle,
  agar and agar-gelatin a dense speckle (agar-gelatin with a smooth +-3 dB
  inhomogeneity). Speed of sound in ``param.c``; attenuation in
  ``param.attenuation``, compensated by an ideal TGC (see below).
* Needle (22G, outer diameter 0.72 mm): a 0.7 mm thick band of dense,
  strong, randomly placed scatterers from beyond the image border to the
  tip. Point scatterers reflect isotropically, so a steeper needle is
  dimmed by ``sqrt(cos(steepness))`` to mimic the specular loss of real
  needles (-0.1 dB at 15 deg, -3 dB at 60 deg). Optional bevel: a small brighter blob
  (radius 0.3 mm) just behind the tip, ending at the tip.
* Reverberation (comet tail): copies of the same shaft scatterers shifted
  deeper by 0.5-1.0 mm steps with amplitudes decaying by about 0.5 per step.
* Bright layer (container bottom / organ wall): a horizontal band, a few mm
  thick, of dense scatterers about 6 dB stronger than the needle, with the
  medium below it attenuated (acoustic shadow) when ``shadow`` is set.
* Electronic noise: white Gaussian noise added to the RF signals.

Processing chain (PyMUST 0.1.9)
-------------------------------
``param = getparam('L11-5v')``; ``param.c`` = medium speed;
``param.fs = 4 * param.fc``; ``param.attenuation`` = medium attenuation;
``param.fnumber = None`` (f-number chosen by ``dasmtx`` from the element
directivity); ``txdel = txdelay(param, 0)`` (0-degree plane wave);
``RF, _ = simus(xs, zs, RC, txdel, param, options)`` (2-D, no elevation
focusing, ``options.dBThresh = -60``); ``IQ = rf2iq(RF, param)``; DAS with
``M = dasmtx(1j * np.array(IQ.shape), x, z, txdel, param, 'linear')`` on the
pixel grid (in blocks of rows to bound memory); envelope ``|IQb|`` times an
ideal TGC ``10**(alpha * fc_MHz * 2 z_cm / 20)`` (the two-way attenuation at
fc) times a fixed per-medium depth gain (``DEPTH_GAIN_POLY``, measured once
on uniform speckle with ``--calibrate``: it evens out the darker near field
of the plane wave + automatic f-number, and the overcompensation of the
ideal TGC due to the spectral downshift); log compression with the formula of
``pymust.bmode`` (``255 * (20 log10(env / ref) + DR) / DR``, DR = 55 dB) but
with a FIXED reference amplitude ``REF_ENV`` for all images instead of each
image's maximum: a fixed scanner gain, so that a water frame without a needle
stays nearly black instead of being stretched to full brightness.
``pymust.genscat`` is not used because it draws from NumPy's global random
state; the scatterers are drawn with ``numpy.random.default_rng(seed)``, one
generator per image, so the output is deterministic (BLAS / OpenMP are
pinned to one thread per process for bit-reproducible sums).

Usage
-----
    python data/generate_samples.py               # all images, 2 processes
    python data/generate_samples.py --jobs 1
    python data/generate_samples.py --only agar_L35_01 --only water_R140_01
    python data/generate_samples.py --skip-existing
    python data/generate_samples.py --list        # print the image table
    python data/generate_samples.py --verify      # check PNGs vs truth.json
    python data/generate_samples.py --calibrate   # re-measure DEPTH_GAIN_POLY
    python data/generate_samples.py --out /tmp/x  # another output directory

Each PNG is written as soon as it is finished and ``truth.json`` is rewritten
after every image (records of images not regenerated are kept), so a crash
loses at most the images in progress.

Runtime (measured)
------------------
Full run of the 33 images with ``--jobs 2`` on the 2-core project machine
(other processes running, load about 2.4): 625 s wall (10 min 25 s), 1240 s
summed over images, peak memory about 0.9 GB per process. Per image (two
running at once): agar / agar-gelatin (23 000-35 000 scatterers) 46-109 s,
median 62 s; gelatin 6-25 s; water / water-ethanol 3.5-19 s. Most of it is
``simus`` (about 2 ms per scatterer); ``dasmtx`` + the DAS product take about
4-8 s per image. ``--calibrate`` (5 media) takes about 3 min.
"""

from __future__ import annotations

import os

# One thread per process: reproducible floating-point sums and no
# oversubscription of the 2-core machine when two images run in parallel.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# --------------------------------------------------------------------------
# Image grid and probe
# --------------------------------------------------------------------------
WIDTH = 640  # columns (x)
HEIGHT = 480  # rows (y)
PIXEL_MM = 0.06
FIRST_ROW_MM = 1.5  # depth of the centre of row 0
X0_MM = -(WIDTH - 1) / 2 * PIXEL_MM  # lateral position of the centre of column 0
PROBE = "L11-5v"
DR_DB = 55.0  # displayed dynamic range
DAS_BLOCK_ROWS = 60  # rows per dasmtx call (memory bound)

# Scatterer domain (mm): a little wider / deeper than the image.
DOMAIN_X_MM = (-20.5, 20.5)
DOMAIN_Z_MM = (0.5, 31.0)

# Levels, in units of the RF/envelope amplitude produced by PyMUST for the
# reflection coefficients below (calibrated once, see data/README.md).
# REF_ENV (0 dB of the display) = 40 dB above the median envelope of agar
# speckle at 15 mm depth (6629, from --calibrate). The RF noise gives a
# beamformed noise envelope median of about 3.3 * NOISE_RF_STD at 15 mm
# BEFORE the depth gain (TGC); after it, as displayed, the noise is only
# ~14 dB below the agar speckle at the top, ~6 dB at 15 mm and above it below
# ~25 mm (measured later, see data/README.md "Noise"), so the deep half of
# the dense-speckle samples is largely noise texture. The committed samples
# were made with this level; the sequence uses a tenth of it.
REF_ENV = 6.63e5
NOISE_RF_STD = 250.0

OUT_DIR = Path(__file__).resolve().parent / "samples"
TRUTH_NAME = "truth.json"


@dataclass(frozen=True)
class Medium:
    """Acoustic and scattering properties of one phantom medium."""

    c_m_per_s: float
    attenuation_db_per_cm_mhz: float
    density_per_mm2: float  # background scatterers per mm^2 (2-D)
    rc_scale: float  # mean reflection coefficient of the background
    inhomogeneity_db: float = 0.0  # amplitude of a smooth RC modulation
    note: str = ""


MEDIA: dict[str, Medium] = {
    # Marczak (1997) at 25 C (errata E6); source: 0.0022 dB/(cm MHz).
    "water": Medium(1496.7, 0.0022, 0.12, 0.4, note="distilled water, 25 C"),
    # phantomkit.ethanol.sound_speed(0.072, 25.0) (corrected model) = 1540.35.
    "water_ethanol": Medium(1540.35, 0.0022, 0.12, 0.4, note="7.2 % ethanol, 25 C"),
    # Source ch. III: gelatin 1520 m/s, 0.12 dB/(cm MHz), nearly black/sparse.
    "gelatin": Medium(1520.0, 0.12, 1.5, 0.45, note="8 % gelatin"),
    # Source ch. III: agar ~1540 m/s, 0.54 dB/(cm MHz), dense speckle.
    "agar": Medium(1540.0, 0.54, 18.0, 1.0, note="3 % agar + n-propanol"),
    "agar_gelatin": Medium(
        1540.0, 0.5, 18.0, 0.9, inhomogeneity_db=3.0, note="agar-gelatin, soft tissue"
    ),
}

# Needle and distractor strengths (mean reflection coefficient, density).
NEEDLE_THICKNESS_MM = 0.7
NEEDLE_DENSITY_PER_MM2 = 60.0
NEEDLE_RC = 3.4
BEVEL_RADIUS_MM = 0.3
BEVEL_DENSITY_PER_MM2 = 150.0
BEVEL_RC_FACTOR = 1.6
LAYER_DENSITY_PER_MM2 = 60.0
LAYER_RC_FACTOR = 2.0  # x NEEDLE_RC: +6 dB over the needle
SHADOW_FACTOR = 0.35  # background RC below a shadowing layer
SHAFT_MIN_Z_MM = 0.3  # the shaft band is extended backward up to here


@dataclass(frozen=True)
class Layer:
    z_top_mm: float
    thickness_mm: float
    shadow: bool = True


@dataclass(frozen=True)
class Spec:
    """One sample image. ``tip_px`` in pixels (x, y); ``angle_deg`` per conventions C3 (docs/errata.md)."""

    name: str
    medium: str
    seed: int
    angle_deg: float | None = None
    tip_px: tuple[float, float] | None = None
    reverb_steps: int = 0
    reverb_step_mm: float = 0.75
    bevel: bool = False
    layers: tuple[Layer, ...] = field(default_factory=tuple)

    @property
    def needle(self) -> bool:
        return self.angle_deg is not None

    @property
    def distractors(self) -> list[str]:
        out = []
        if self.layers:
            out.append("layer")
        if self.reverb_steps:
            out.append("reverberation")
        return out


def _L(z, t=3.0, shadow=True):
    return (Layer(z, t, shadow),)


# The image table. Seeds are fixed per image; nothing else is random.
SPECS: list[Spec] = [
    # ---- left entry (angle 15-60 deg) ----
    Spec("water_L15_01", "water", 101, 15.0, (560.0, 170.0)),
    Spec("agar_L20_01", "agar", 102, 20.0, (250.0, 180.0), bevel=True),
    Spec("gelatin_L25_01", "gelatin", 103, 25.0, (520.0, 330.0), reverb_steps=4, reverb_step_mm=0.6),
    Spec("agar_gelatin_L28_01", "agar_gelatin", 104, 28.0, (400.0, 230.0), layers=_L(22.0, 3.0)),
    Spec("water_ethanol_L30_01", "water_ethanol", 105, 30.0, (430.0, 300.0), reverb_steps=5, reverb_step_mm=0.8),
    Spec("agar_L35_01", "agar", 106, 35.0, (380.0, 330.0)),
    Spec("gelatin_L40_01", "gelatin", 107, 40.0, (300.0, 400.0), bevel=True, layers=_L(27.0, 2.5)),
    Spec(
        "agar_gelatin_L42_01", "agar_gelatin", 108, 42.0, (460.0, 250.0), reverb_steps=3, reverb_step_mm=1.0,
        layers=_L(7.0, 2.0, shadow=False),  # a wall the needle crosses
    ),
    Spec("water_L45_01", "water", 109, 45.0, (350.0, 400.0), layers=_L(27.5, 2.0)),
    Spec("agar_L50_01", "agar", 110, 50.0, (250.0, 300.0), reverb_steps=4, reverb_step_mm=0.7),
    Spec("water_ethanol_L55_01", "water_ethanol", 111, 55.0, (160.0, 250.0), bevel=True),
    Spec("agar_gelatin_L60_01", "agar_gelatin", 112, 60.0, (330.0, 420.0)),
    # ---- right entry (angle 120-165 deg) ----
    Spec("agar_R165_01", "agar", 201, 165.0, (90.0, 150.0)),
    Spec("water_R160_01", "water", 202, 160.0, (160.0, 260.0), reverb_steps=6, reverb_step_mm=0.5),
    Spec("agar_gelatin_R155_01", "agar_gelatin", 203, 155.0, (420.0, 260.0), bevel=True),
    Spec("gelatin_R152_01", "gelatin", 204, 152.0, (230.0, 190.0), layers=_L(18.0, 3.5)),
    Spec("water_ethanol_R150_01", "water_ethanol", 205, 150.0, (200.0, 350.0)),
    Spec("agar_R145_01", "agar", 206, 145.0, (260.0, 250.0), bevel=True, layers=_L(24.0, 3.0)),
    Spec("water_R140_01", "water", 207, 140.0, (280.0, 400.0), reverb_steps=4, reverb_step_mm=0.9),
    Spec("agar_gelatin_R138_01", "agar_gelatin", 208, 138.0, (330.0, 360.0), reverb_steps=3, reverb_step_mm=0.7),
    Spec("gelatin_R135_01", "gelatin", 209, 135.0, (200.0, 420.0)),
    Spec(
        "agar_R130_01", "agar", 210, 130.0, (380.0, 280.0), reverb_steps=5, reverb_step_mm=0.6, layers=_L(25.0, 2.5)
    ),
    Spec("water_ethanol_R125_01", "water_ethanol", 211, 125.0, (300.0, 300.0), layers=_L(24.5, 2.5)),
    Spec("agar_gelatin_R120_01", "agar_gelatin", 212, 120.0, (360.0, 440.0), bevel=True),
    # ---- hard cases: shallow needles, both sides ----
    Spec("agar_L08_01", "agar", 301, 8.0, (430.0, 150.0)),
    Spec("gelatin_L12_01", "gelatin", 302, 12.0, (380.0, 240.0), reverb_steps=3, reverb_step_mm=0.8),
    Spec("agar_gelatin_R172_01", "agar_gelatin", 303, 172.0, (200.0, 200.0), layers=_L(20.0, 3.0)),
    Spec("water_R168_01", "water", 304, 168.0, (250.0, 330.0), reverb_steps=4, reverb_step_mm=0.6),
    # ---- no needle ----
    Spec("noneedle_water_01", "water", 401),
    Spec("noneedle_gelatin_01", "gelatin", 402),
    Spec("noneedle_agar_01", "agar", 403, layers=_L(19.0, 3.0)),
    Spec("noneedle_agar_gelatin_01", "agar_gelatin", 404),
    Spec("noneedle_water_ethanol_01", "water_ethanol", 405, layers=_L(25.0, 2.0, shadow=False)),
]


# --------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------
def px_to_mm(x_px: float, y_px: float) -> tuple[float, float]:
    """Pixel (x = column, y = row) -> physical (x_mm lateral, z_mm depth)."""
    return X0_MM + PIXEL_MM * x_px, FIRST_ROW_MM + PIXEL_MM * y_px


def mm_to_px(x_mm: float, z_mm: float) -> tuple[float, float]:
    """Physical (x_mm, z_mm) -> pixel (x = column, y = row)."""
    return (x_mm - X0_MM) / PIXEL_MM, (z_mm - FIRST_ROW_MM) / PIXEL_MM


def shaft_direction(angle_deg: float) -> np.ndarray:
    """Unit vector (dx, dy), entry -> tip, pointing down (dy > 0)."""
    a = math.radians(angle_deg)
    d = np.array([math.cos(a), math.sin(a)])
    return d if d[1] > 0 else -d


def entry_point(tip_px, angle_deg: float) -> tuple[float, float]:
    """Where the shaft line, followed back from the tip, leaves the image.

    The image border is x = 0, x = WIDTH - 1 or y = 0 (pixel centres).
    """
    tip = np.asarray(tip_px, float)
    back = -shaft_direction(angle_deg)  # from the tip towards the entry
    ts = []
    if back[0] < 0:
        ts.append((0.0 - tip[0]) / back[0])
    elif back[0] > 0:
        ts.append((WIDTH - 1 - tip[0]) / back[0])
    if back[1] < 0:
        ts.append((0.0 - tip[1]) / back[1])
    t = min(ts)
    e = tip + t * back
    return float(e[0]), float(e[1])


# --------------------------------------------------------------------------
# Scatterers
# --------------------------------------------------------------------------
def _uniform(rng, n, xr, zr):
    return rng.uniform(xr[0], xr[1], n), rng.uniform(zr[0], zr[1], n)


def _rayleigh(rng, n, mean):
    # Rayleigh with the given mean (as pymust.genscat: rayleigh(1)/sqrt(pi/2)).
    return rng.rayleigh(mean / math.sqrt(math.pi / 2), n)


def _smooth_field(rng, x_mm, z_mm, amp_db, n_blobs=14, scale_mm=5.0):
    """Smooth random multiplicative RC modulation of about +-amp_db."""
    g = np.zeros_like(x_mm)
    cx = rng.uniform(*DOMAIN_X_MM, n_blobs)
    cz = rng.uniform(*DOMAIN_Z_MM, n_blobs)
    s = rng.uniform(0.6, 1.4, n_blobs) * scale_mm
    w = rng.choice([-1.0, 1.0], n_blobs) * rng.uniform(0.5, 1.0, n_blobs)
    for k in range(n_blobs):
        g += w[k] * np.exp(-((x_mm - cx[k]) ** 2 + (z_mm - cz[k]) ** 2) / (2 * s[k] ** 2))
    g = np.clip(g, -1.0, 1.0)
    return 10 ** (amp_db * g / 20)


def build_scatterers(spec: Spec, rng: np.random.Generator):
    """Scatterer positions (mm) and reflection coefficients for one image."""
    med = MEDIA[spec.medium]
    area = (DOMAIN_X_MM[1] - DOMAIN_X_MM[0]) * (DOMAIN_Z_MM[1] - DOMAIN_Z_MM[0])
    n_bg = int(round(med.density_per_mm2 * area))
    xb, zb = _uniform(rng, n_bg, DOMAIN_X_MM, DOMAIN_Z_MM)
    rb = _rayleigh(rng, n_bg, med.rc_scale)
    if med.inhomogeneity_db:
        rb *= _smooth_field(rng, xb, zb, med.inhomogeneity_db)
    xs, zs, rcs = [xb], [zb], [rb]

    for layer in spec.layers:
        if layer.shadow:  # weaker medium below the layer
            rb[zb > layer.z_top_mm + layer.thickness_mm] *= SHADOW_FACTOR
        n = int(round(LAYER_DENSITY_PER_MM2 * (DOMAIN_X_MM[1] - DOMAIN_X_MM[0]) * layer.thickness_mm))
        xl, zl = _uniform(rng, n, DOMAIN_X_MM, (layer.z_top_mm, layer.z_top_mm + layer.thickness_mm))
        xs.append(xl)
        zs.append(zl)
        rcs.append(_rayleigh(rng, n, LAYER_RC_FACTOR * NEEDLE_RC))

    if spec.needle:
        d = shaft_direction(spec.angle_deg)  # (dx, dz) in mm too (square pixels)
        tip_x, tip_z = px_to_mm(*spec.tip_px)
        # Length from the tip back to z = SHAFT_MIN_Z_MM or out of the domain.
        lens = [(tip_z - SHAFT_MIN_Z_MM) / d[1]]
        if d[0] > 0:
            lens.append((tip_x - DOMAIN_X_MM[0]) / d[0])
        elif d[0] < 0:
            lens.append((tip_x - DOMAIN_X_MM[1]) / d[0])
        length = min(lens)
        n = int(round(NEEDLE_DENSITY_PER_MM2 * NEEDLE_THICKNESS_MM * length))
        u = rng.uniform(-length, 0.0, n)  # along the shaft, 0 at the tip
        v = rng.uniform(-NEEDLE_THICKNESS_MM / 2, NEEDLE_THICKNESS_MM / 2, n)
        nx, nz = -d[1], d[0]  # unit normal
        xn = tip_x + u * d[0] + v * nx
        zn = tip_z + u * d[1] + v * nz
        steep = math.degrees(math.atan2(abs(d[1]), abs(d[0])))
        rc_n = NEEDLE_RC * math.sqrt(math.cos(math.radians(steep)))
        rn = _rayleigh(rng, n, rc_n)
        xs.append(xn)
        zs.append(zn)
        rcs.append(rn)
        # Reverberation: the same scatterers, shifted deeper, decaying.
        for k in range(1, spec.reverb_steps + 1):
            decay = 0.5**k * rng.uniform(0.85, 1.15)
            xs.append(xn.copy())
            zs.append(zn + k * spec.reverb_step_mm)
            rcs.append(rn * decay)
        if spec.bevel:
            nb = int(round(BEVEL_DENSITY_PER_MM2 * math.pi * BEVEL_RADIUS_MM**2))
            rr = BEVEL_RADIUS_MM * np.sqrt(rng.uniform(0, 1, nb))
            th = rng.uniform(0, 2 * math.pi, nb)
            # centred one radius behind the tip, so the needle still ends there
            bx, bz = tip_x - BEVEL_RADIUS_MM * d[0], tip_z - BEVEL_RADIUS_MM * d[1]
            xs.append(bx + rr * np.cos(th))
            zs.append(bz + rr * np.sin(th))
            rcs.append(_rayleigh(rng, nb, BEVEL_RC_FACTOR * rc_n))

    x = np.concatenate(xs)
    z = np.concatenate(zs)
    rc = np.concatenate(rcs)
    keep = (z > 0.2) & (z < DOMAIN_Z_MM[1] + 3.0)
    return x[keep], z[keep], rc[keep]


# --------------------------------------------------------------------------
# Simulation and image formation
# --------------------------------------------------------------------------
def pixel_grid_m():
    cols = np.arange(WIDTH)
    rows = np.arange(HEIGHT)
    xg, zg = np.meshgrid((X0_MM + PIXEL_MM * cols) * 1e-3, (FIRST_ROW_MM + PIXEL_MM * rows) * 1e-3)
    return xg, zg


# Depth gain per medium ("TGC set on a uniform phantom"): natural-log
# polynomial coefficients (highest power first) in z_mm, from
# ``--calibrate``: log(gain) = -polyval(coeffs, z_mm), normalized to 1 at
# z = 15 mm. It evens out both the plane-wave near field (fewer receiving
# elements at shallow depth with the automatic f-number) and what the ideal
# attenuation TGC at fc leaves (the spectrum downshift with depth).
DEPTH_GAIN_POLY: dict[str, tuple[float, ...]] = {
    "water": (9.768363e-05, -6.400991e-03, 1.561193e-01, 7.310758e+00),
    "water_ethanol": (9.514212e-05, -6.271540e-03, 1.544215e-01, 7.387072e+00),
    "gelatin": (9.496596e-05, -6.236929e-03, 1.559755e-01, 7.354105e+00),
    "agar": (8.963649e-05, -5.767740e-03, 1.600089e-01, 7.394260e+00),
    "agar_gelatin": (9.024179e-05, -5.818103e-03, 1.595078e-01, 7.393945e+00),
}


def depth_gain(medium: str, z_mm: np.ndarray) -> np.ndarray:
    """Fixed depth gain of one medium (1 at 15 mm depth)."""
    coeffs = DEPTH_GAIN_POLY.get(medium)
    if coeffs is None:
        return np.ones_like(z_mm)
    return np.exp(-(np.polyval(coeffs, z_mm) - np.polyval(coeffs, 15.0)))


def calibrate(medium: str, seed: int = 999) -> dict:
    """Depth profile of uniform dense speckle in ``medium`` (no needle).

    Uses the medium's c and attenuation but the agar scatterer density and
    unit mean RC, no noise and no depth gain; returns the fitted polynomial
    (cubic, natural log of the row-median envelope vs depth in mm) and the
    median envelope at 15 mm depth (REF_ENV is set from the agar value).
    """
    base = MEDIA[medium]
    MEDIA["_calib"] = Medium(base.c_m_per_s, base.attenuation_db_per_cm_mhz, 18.0, 1.0)
    spec = Spec("_calib", "_calib", seed)
    env, _ = beamform(spec, np.random.default_rng(seed), apply_depth_gain=False, noise=False)
    del MEDIA["_calib"]
    z_mm = FIRST_ROW_MM + PIXEL_MM * np.arange(HEIGHT)
    rows = np.arange(0, HEIGHT, 10)
    med = np.array([np.median(env[r : r + 10, 60:580]) for r in rows])
    zc = z_mm[rows] + 4.5 * PIXEL_MM
    coeffs = np.polyfit(zc, np.log(med), 3)
    fit_err = np.log(med) - np.polyval(coeffs, zc)
    return {
        "medium": medium,
        "coeffs": [float(c) for c in coeffs],
        "median_at_15mm": float(np.exp(np.polyval(coeffs, 15.0))),
        "fit_rms": float(np.sqrt(np.mean(fit_err**2))),
        "profile": [round(float(m), 1) for m in med],
    }


def make_param(medium: str):
    """PyMUST parameters of the L11-5v for ``medium`` and the 0-degree plane-wave delays."""
    import pymust

    med = MEDIA[medium]
    param = pymust.getparam(PROBE)
    param.c = med.c_m_per_s
    param.fs = 4 * param.fc
    param.attenuation = med.attenuation_db_per_cm_mhz
    param.fnumber = None
    txdel = pymust.txdelay(param, 0)
    return param, txdel


def simulate_rf(x_mm: np.ndarray, z_mm: np.ndarray, rc: np.ndarray, txdel, param) -> np.ndarray:
    """RF signals (time x element) of 2-D scatterers (positions in mm) with ``simus``.

    A fresh ``Options`` per call: ``simus`` writes into it (FrequencyStep, RC).
    """
    import pymust

    options = pymust.utils.Options()
    options.dBThresh = -60
    options.ParPool = False
    options.WaitBar = False
    RF, _ = pymust.simus(
        (x_mm * 1e-3).reshape(1, -1), (z_mm * 1e-3).reshape(1, -1), rc.reshape(1, -1), txdel, param, options
    )
    return RF


def das_blocks(iq_shape, txdel, param):
    """DAS matrices of the pixel grid, ``DAS_BLOCK_ROWS`` rows at a time.

    Yields ``(r0, M)``: ``M`` (CSR) maps the column-major flattened IQ array
    of shape ``iq_shape`` to rows ``r0 .. r0 + DAS_BLOCK_ROWS - 1`` of the
    image (column-major within the block). A generator, so a caller that
    applies each block at once holds only one block in memory; a caller that
    beamforms many frames of the same IQ shape can keep the list.
    """
    import pymust

    xg, zg = pixel_grid_m()
    for r0 in range(0, HEIGHT, DAS_BLOCK_ROWS):
        xb = xg[r0 : r0 + DAS_BLOCK_ROWS]
        zb = zg[r0 : r0 + DAS_BLOCK_ROWS]
        yield r0, pymust.dasmtx(1j * np.array(iq_shape), xb, zb, txdel, param, "linear").tocsr()


def das_apply(IQ: np.ndarray, blocks) -> np.ndarray:
    """Beamformed complex image (HEIGHT x WIDTH) of ``IQ`` with the ``das_blocks`` matrices."""
    xg, _ = pixel_grid_m()
    iqb = np.zeros(xg.shape, dtype=complex)
    iq_flat = IQ.flatten(order="F")
    for r0, M in blocks:
        shape = xg[r0 : r0 + DAS_BLOCK_ROWS].shape
        iqb[r0 : r0 + DAS_BLOCK_ROWS] = (M @ iq_flat).reshape(shape, order="F")
    return iqb


def envelope(iqb: np.ndarray, medium: str, param, apply_depth_gain: bool = True) -> np.ndarray:
    """Envelope ``|iqb|`` times the ideal TGC and (optionally) the medium's depth gain."""
    med = MEDIA[medium]
    _, zg = pixel_grid_m()
    env = np.abs(iqb)
    z_cm = zg * 1e2
    tgc = 10 ** (med.attenuation_db_per_cm_mhz * param.fc * 1e-6 * 2 * z_cm / 20)
    env *= tgc
    if apply_depth_gain:
        env *= depth_gain(medium, zg * 1e3)
    return env


def beamform(spec: Spec, rng: np.random.Generator, apply_depth_gain: bool = True, noise: bool = True):
    """Simulate RF with simus, demodulate, DAS on the pixel grid; return envelope."""
    import pymust

    param, txdel = make_param(spec.medium)
    x_mm, z_mm, rc = build_scatterers(spec, rng)
    RF = simulate_rf(x_mm, z_mm, rc, txdel, param)
    if noise and NOISE_RF_STD > 0:
        RF = RF + rng.normal(0.0, NOISE_RF_STD, RF.shape)
    IQ = pymust.rf2iq(RF, param)
    iqb = das_apply(IQ, das_blocks(IQ.shape, txdel, param))
    return envelope(iqb, spec.medium, param, apply_depth_gain), len(rc)


def log_compress(env: np.ndarray, ref: float = None, dr_db: float = DR_DB) -> np.ndarray:
    """8-bit log compression, formula of pymust.bmode with a fixed reference."""
    ref = REF_ENV if ref is None else ref
    with np.errstate(divide="ignore"):
        db = 20 * np.log10(env / ref)
    img = 255 * (db + dr_db) / dr_db
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def write_png(path: Path, img: np.ndarray) -> None:
    from PIL import Image

    assert img.shape == (HEIGHT, WIDTH) and img.dtype == np.uint8
    tmp = path.with_suffix(".tmp.png")
    Image.fromarray(img, mode="L").save(tmp, optimize=True)
    os.replace(tmp, path)


def truth_record(spec: Spec, runtime_s: float, n_scatterers: int) -> dict:
    med = MEDIA[spec.medium]
    rec = {
        "image": spec.name + ".png",
        "medium": spec.medium,
        "c_m_per_s": med.c_m_per_s,
        "attenuation_db_per_cm_mhz": med.attenuation_db_per_cm_mhz,
        "needle": spec.needle,
    }
    if spec.needle:
        tip = [float(spec.tip_px[0]), float(spec.tip_px[1])]
        entry = entry_point(spec.tip_px, spec.angle_deg)
        dx, dy = tip[0] - entry[0], tip[1] - entry[1]
        angle = math.degrees(math.atan2(dy, dx)) % 180.0
        assert abs(angle - spec.angle_deg) < 1e-6
        tx_mm, tz_mm = px_to_mm(*tip)
        rec.update(
            entry=[round(entry[0], 3), round(entry[1], 3)],
            tip=tip,
            tip_mm=[round(tx_mm, 4), round(tz_mm, 4)],
            angle_deg=spec.angle_deg,
            visible_length_px=round(math.hypot(dx, dy), 2),
            bevel=spec.bevel,
        )
        if spec.reverb_steps:
            rec["reverberation"] = {"steps": spec.reverb_steps, "step_mm": spec.reverb_step_mm}
    rec["distractors"] = spec.distractors
    if spec.layers:
        rec["layers"] = [
            {
                "z_top_mm": ly.z_top_mm,
                "thickness_mm": ly.thickness_mm,
                "y_top_px": round(mm_to_px(0.0, ly.z_top_mm)[1], 2),
                "y_bottom_px": round(mm_to_px(0.0, ly.z_top_mm + ly.thickness_mm)[1], 2),
                "shadow": ly.shadow,
            }
            for ly in spec.layers
        ]
    rec["seed"] = spec.seed
    rec["n_scatterers"] = n_scatterers
    rec["runtime_s"] = round(runtime_s, 1)
    return rec


def render(spec: Spec, out_dir: Path) -> dict:
    """Simulate one image, write its PNG, return its truth record."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(spec.seed)
    env, n_scat = beamform(spec, rng)
    img = log_compress(env)
    write_png(out_dir / (spec.name + ".png"), img)
    return truth_record(spec, time.perf_counter() - t0, n_scat)


# --------------------------------------------------------------------------
# Verification of the ground truth on the written PNGs (--verify)
# --------------------------------------------------------------------------
def _gabor_response(img: np.ndarray, angle_deg: float) -> np.ndarray:
    """Gabor line filter along ``angle_deg`` (cv2 kernel, stripes parallel to it).

    lambda = 24 px (about twice the 0.7 mm needle width), sigma = 0.56 lambda,
    aspect ratio 0.5 (elongated along the needle), psi = 0; the kernel is
    scaled to unit sum of its positive part (so a uniform line as wide as the
    central lobe and of brightness B gives about B). Not clipped.
    """
    import cv2

    lam = 24.0
    k = cv2.getGaborKernel((61, 61), 0.56 * lam, math.radians(angle_deg + 90.0), lam, 0.5, 0.0, ktype=cv2.CV_64F)
    k /= k[k > 0].sum()
    return cv2.filter2D(img.astype(np.float64), cv2.CV_64F, k, borderType=cv2.BORDER_REFLECT)


def _step_fit(x: np.ndarray, y: np.ndarray) -> float:
    """Position of the best least-squares down-step (high before, low after)."""
    best, best_err = float("nan"), np.inf
    for i in range(3, len(x) - 3):
        a, b = y[:i], y[i:]
        err = ((a - a.mean()) ** 2).sum() + ((b - b.mean()) ** 2).sum()
        if a.mean() > b.mean() and err < best_err:
            best, best_err = 0.5 * (x[i - 1] + x[i]), err
    return best


def verify_image(img: np.ndarray, rec: dict) -> dict:
    """Check that the bright band lies on the true axis and ends at the tip.

    Uses the along-axis coordinate u (px, 0 at the tip, negative towards the
    entry) and the signed normal offset v (px, positive = deeper side).
    Returns:
      v_peak_px: centre of the bright band across the axis: the cross
        profile is the mean intensity on lines parallel to the true axis at
        offsets v (1 px apart, over the shaft), and the centre is the
        midpoint of its half-level crossings; 0 = on the true axis.
      band_width_px: the distance between those crossings.
      tip_u_px: least-squares step position of the along-axis profile
        (|v| <= 3 px) over u in [-60, 40]; 0 = band ends at the true tip.
      raw_ratio: median pixel value on the shaft (|v| <= 3) / median of the
        background 40-80 px away on the shallow side (same u range).
      gabor_ratio: on the Gabor-filtered image (``_gabor_response``, oriented
        along the true axis): median response on the shaft / 95th percentile
        of the response in that background (the Gabor background is about
        zero-mean, so a ratio of medians would be meaningless).
    """
    h, w = img.shape
    yy, xx = np.mgrid[0:h, 0:w]
    tip = np.array(rec["tip"], float)
    entry = np.array(rec["entry"], float)
    d = shaft_direction(rec["angle_deg"])
    n = np.array([-d[1], d[0]]) if d[0] >= 0 else np.array([d[1], -d[0]])  # n[1] >= 0: deeper
    rel = np.stack([xx - tip[0], yy - tip[1]], -1)
    u = rel @ d
    v = rel @ n
    length = float(np.hypot(*(tip - entry)))
    shaft = (u < -10) & (u > -length + 10)
    f = img.astype(np.float64)
    offs = np.arange(-30, 31)
    prof = np.array([f[shaft & (np.abs(v - o) <= 0.5)].mean() for o in offs])
    # Band centre: midpoint of the two half-level crossings of the cross
    # profile (half-way between its maximum and its median), |v| <= 25.
    c = np.abs(offs) <= 25
    o, pr = offs[c], prof[c]
    half = 0.5 * (pr.max() + np.median(prof))
    k = int(np.argmax(pr))
    lo = k
    while lo > 0 and pr[lo - 1] >= half:
        lo -= 1
    hi = k
    while hi < len(pr) - 1 and pr[hi + 1] >= half:
        hi += 1
    v_lo = o[lo] - (pr[lo] - half) / (pr[lo] - pr[lo - 1]) if lo > 0 else o[lo]
    v_hi = o[hi] + (pr[hi] - half) / (pr[hi] - pr[hi + 1]) if hi < len(pr) - 1 else o[hi]
    v_peak = 0.5 * (v_lo + v_hi)
    us = np.arange(-60, 41)
    band = np.abs(v) <= 3
    along = np.array([f[band & (np.abs(u - k) <= 0.5)].mean() for k in us])
    tip_u = _step_fit(us, along)
    bg = shaft & (v < -40) & (v > -80)  # beyond the Gabor kernel's reach of the band
    sh = shaft & band
    g = _gabor_response(img, rec["angle_deg"])
    return {
        "v_peak_px": round(float(v_peak), 2),
        "tip_u_px": round(float(tip_u), 1),
        "raw_ratio": round(float(np.median(f[sh]) / max(np.median(f[bg]), 1.0)), 2),
        "gabor_ratio": round(float(np.median(g[sh]) / max(np.percentile(g[bg], 95), 1.0)), 2),
        "band_width_px": round(float(v_hi - v_lo), 1),
    }


def verify(out_dir: Path) -> int:
    from PIL import Image

    truth = json.loads((out_dir / TRUTH_NAME).read_text())
    for rec in truth["images"]:
        img = np.asarray(Image.open(out_dir / rec["image"]))
        assert img.shape == (truth["height"], truth["width"]) and img.dtype == np.uint8
        line = f"{rec['image']:32s} mean={img.mean():6.1f}"
        if rec["needle"]:
            r = verify_image(img, rec)
            line += "  " + "  ".join(f"{k}={v}" for k, v in r.items())
        if rec.get("layers"):
            ly = rec["layers"][0]
            y0, y1 = int(math.ceil(ly["y_top_px"])), int(ly["y_bottom_px"])
            y0, y1 = max(y0, 0), min(y1, truth["height"] - 1)
            line += f"  layer_mean={img[y0:y1 + 1].mean():.1f}"
        print(line, flush=True)
    return 0


def truth_header() -> dict:
    return {
        "pixel_mm": PIXEL_MM,
        "width": WIDTH,
        "height": HEIGHT,
        "probe": PROBE,
        "first_row_depth_mm": FIRST_ROW_MM,
        "x0_mm": round(X0_MM, 6),
        "coordinates": (
            "pixels: x = column (right), y = row (down), origin at the centre of the "
            "top-left pixel; x_mm = x0_mm + pixel_mm * x, z_mm = first_row_depth_mm + "
            "pixel_mm * y (x_mm = 0 at the array centre, z_mm = depth below the array)"
        ),
        "angle_convention": "angle_deg = atan2(dy, dx) mod 180 of the shaft direction entry -> tip",
        "transmit": "one plane wave, 0 deg",
        "dynamic_range_db": DR_DB,
        "generator": "data/generate_samples.py",
        "pymust_version": "0.1.9",
        "images": [],
    }


def write_truth(out_dir: Path, records: dict[str, dict]) -> None:
    truth = truth_header()
    order = [s.name + ".png" for s in SPECS]
    truth["images"] = [records[k] for k in order if k in records]
    tmp = out_dir / (TRUTH_NAME + ".tmp")
    tmp.write_text(json.dumps(truth, indent=1) + "\n")
    os.replace(tmp, out_dir / TRUTH_NAME)


def load_records(out_dir: Path) -> dict[str, dict]:
    p = out_dir / TRUTH_NAME
    if not p.exists():
        return {}
    known = {s.name + ".png" for s in SPECS}
    return {r["image"]: r for r in json.loads(p.read_text())["images"] if r["image"] in known}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--only", action="append", default=[], metavar="NAME", help="image name (repeatable)")
    ap.add_argument("--skip-existing", action="store_true", help="skip images whose PNG and record exist")
    ap.add_argument("--jobs", type=int, default=2, help="parallel processes (default 2)")
    ap.add_argument("--out", type=Path, default=OUT_DIR, help="output directory")
    ap.add_argument("--list", action="store_true", help="print the image table and exit")
    ap.add_argument("--verify", action="store_true", help="check the written images against truth.json and exit")
    ap.add_argument(
        "--calibrate", action="store_true", help="print the depth-gain calibration of every medium and exit"
    )
    args = ap.parse_args(argv)

    if args.verify:
        return verify(args.out)

    if args.calibrate:
        with ProcessPoolExecutor(max_workers=args.jobs) as ex:
            for res in ex.map(calibrate, list(MEDIA)):
                print(json.dumps(res), flush=True)
        return 0

    if args.list:
        for s in SPECS:
            print(f"{s.name:28s} {s.medium:14s} angle={s.angle_deg} tip={s.tip_px} {s.distractors}")
        return 0

    out_dir = args.out
    out_dir.mkdir(parents=True, exist_ok=True)
    records = load_records(out_dir)
    names = {s.name for s in SPECS}
    only = {n[:-4] if n.endswith(".png") else n for n in args.only}
    unknown = only - names
    if unknown:
        ap.error(f"unknown image name(s): {sorted(unknown)}")
    todo = [s for s in SPECS if not only or s.name in only]
    if args.skip_existing:
        todo = [s for s in todo if not ((out_dir / (s.name + ".png")).exists() and s.name + ".png" in records)]
    # Dense media first: better load balance over the processes.
    todo.sort(key=lambda s: -MEDIA[s.medium].density_per_mm2)

    t_start = time.perf_counter()
    print(f"{len(todo)} image(s), {args.jobs} process(es)", flush=True)
    if args.jobs <= 1:
        for s in todo:
            rec = render(s, out_dir)
            records[rec["image"]] = rec
            write_truth(out_dir, records)
            print(f"  {rec['image']:32s} {rec['runtime_s']:6.1f} s", flush=True)
    else:
        with ProcessPoolExecutor(max_workers=args.jobs) as ex:
            futs = {ex.submit(render, s, out_dir): s for s in todo}
            for f in as_completed(futs):
                rec = f.result()
                records[rec["image"]] = rec
                write_truth(out_dir, records)
                print(f"  {rec['image']:32s} {rec['runtime_s']:6.1f} s", flush=True)
    print(f"total wall time {time.perf_counter() - t_start:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
