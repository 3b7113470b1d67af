"""Needle tip tracking simulation with tissue deformation (thesis section 5.2, 6.2.1).

A straight needle is driven by a PD controller along a fixed axis into a 2-D
soft-tissue mesh, to a target that sits in a "suspicious region" and moves
with the deforming tissue, and is then retracted (insertion and retraction
take equal times, thesis 6.2.1). Every frame (``dt_s``, 50 ms in the source)
the needle tip is "measured" as the true tip plus white Gaussian noise, or
not at all while the needle and the image plane are misaligned, and a
constant-velocity Kalman filter (:mod:`needleloc.kalman`) smooths the
measurements. :func:`qr_study` repeats the simulation (50 runs of 222 frames
= 11 100 frames in the source) and tabulates the RMS tip error of the filter
for a grid of its noise parameters Q and R (source: 0.25 mm at best, 0.84 mm
at worst; reference figures in docs/errata.md).

Units and coordinates
---------------------
At the API: positions in mm with ``x`` lateral (right) and ``y`` depth (down),
as ``tip_mm`` of the localizer (conventions C4); times in s; forces in N;
stiffnesses in N/m; modulus in Pa; density in kg/m^3. Internally the
integrator works in mm, kg, s, so a force is in mN (1 mN = 1 kg mm s^-2) and
a stiffness in mN/mm (numerically equal to N/m). The needle direction is
``d = (cos a, sin a)`` with ``a = insertion_angle_deg`` (``atan2(dy, dx)``
of the shaft, entry -> tip, conventions C3) and ``n = (-d_y, d_x)`` is the
across-needle direction. Local mesh coordinates are ``(along, across)``: a
point is ``entry + along * d + across * n``.

Model (documented simplifications)
----------------------------------
Mesh. Nodes on a regular ``n_across x n_along`` grid (``mesh_nodes``; Fig. 23
uses 11 x 24, Fig. 25 7 x 7) filling a rectangle aligned with the needle: it
starts at the entry point (the skin, ``along = 0``), ends ``margin_beyond_mm``
past the suspicious-region centre and is ``2 * roi_width_mm`` wide (the
needle ROI of Fig. 23 is the central half). The nodes are triangulated with
:class:`scipy.spatial.Delaunay` (of the grid sheared by 1e-3 cell per row, so
that every cell gets the same diagonal: a regular grid's Delaunay triangulation
is not unique); every triangle edge is a linear spring plus a damper. Boundary conditions: the two long sides (``across = +-W/2``) and
the far end (``along = L``) are fixed (they stand for the surrounding
tissue); the skin side ``along = 0`` where the needle enters is free.

Springs. A mass-spring lattice cannot reproduce an arbitrary Poisson's
ratio (a regular triangular lattice of equal springs has nu = 1/3), so the
spring constants use the Van Gelder (1998) calibration
``k_e = E' * t * sum(A_T for the triangles T sharing edge e) / L_e**2`` with
the plane-stress modulus ``E' = E / (1 - nu**2)`` and the out-of-plane
thickness ``t``; nu enters only through ``E'``. This is a simplification,
good for the order of magnitude of the deformation, not a finite-element
solution.

Masses. Lumped (diagonal ``M``): each triangle gives a third of
``rho * t * A_T`` to each of its nodes, so ``sum(m) = rho * t * area``.
``mass_scaling`` multiplies all masses (standard mass scaling of explicit
quasi-static analyses): the substep grows with its square root. The default 10
keeps the tissue's lowest natural frequency (16 Hz for the default 11 x 24
mesh, 50 Hz unscaled) far above the needle motion (< 1 Hz) and the lattice
wave speed ``sqrt(E'/rho)`` (1.3 m/s, 4.2 unscaled) far above the needle speed
(< 20 mm/s); against ``mass_scaling=1`` the tip trajectory changes by < 0.01 mm
and the target (which moves ~1.8 mm) by < 0.01 mm in 95 % of the frames and
< 0.1 mm in the frames after the needle leaves the tissue (elastic snap-back),
at about a fifth of the cost. On a coarse mesh the nodes are heavy and the scaling must
stay small (7 x 7 with ``mass_scaling=100`` has node masses comparable to the
needle's). Use 1 for the physical tissue inertia.

Dynamics, eq. (36), ``M a = F_applied - K u - C v``, with ``K`` assembled from
the springs in the reference configuration (small displacements, linearly
elastic tissue as in the source) and Rayleigh damping ``C = alpha M + beta K``
(``beta K`` is exactly a damper ``beta k_e`` in parallel with every spring).
``F_applied`` is the needle-tip contact force, spread over the three nodes of
the triangle holding the contact point by its barycentric weights.

Integration, eq. (37), ``u_{t+1} = u_t + v_t h + a_t h^2 / 2``, completed to
velocity Verlet: ``v_{t+1/2} = v_t + a_t h/2``, ``u_{t+1} = u_t + v_{t+1/2} h``
(identical to eq. 37), ``a_{t+1}`` from eq. (36) with the damping evaluated
at ``v_{t+1/2}``, ``v_{t+1} = v_{t+1/2} + a_{t+1} h/2``. Without damping this
is symplectic (the energy oscillates but does not drift). The frame step
``dt_s`` (50 ms) is far above the stability limit, so each frame is split into
``n_sub`` substeps ``h = dt_s / n_sub`` with ``h = substep_safety * h_crit``,
``h_crit = (2 / w) (sqrt(1 + z^2) - z)``, ``z = (alpha / w + beta w) / 2``,
evaluated at ``w = w_max``, a Gershgorin upper bound of the highest natural
frequency of ``M^-1 (K + contact spring)`` (and of the needle's PD loop).

Needle and cutting, eq. (35). The needle is rigid and straight and moves
only along its axis: ``s`` is the tip's distance from the entry point, the
tip is ``entry + s d``. It has a mass ``needle_mass_kg`` and is pushed by the
PD controller ``F_applied = clip(Kp (s_ref - s) + Kd (ds_ref - ds), +-max_force)``
tracking a minimum-jerk reference (the "needle motion model") from the start
position ``-start_offset_mm`` to the projection of the *current* target on the
axis (insertion), then back to the start (retraction), each move taking
``move_fraction`` of its phase; the two phases last ``duration_s / 2``. The
tip is tied to a material point of the tissue (the anchor) by a contact
spring ``k_c``; the anchor's position is interpolated from the nodes. Along
the axis the contact force is limited (stick-slip cutting, an elastic-plastic
friction element): pushing, at most ``cutting_force_n`` (beyond it the tissue
is cut and the anchor slips forward); pulling back, at most
``friction_force_n``. Across the axis there is no slip (the shaft holds the
tissue). So eq. (35) is the needle's force balance: the part of the applied
force left to accelerate the needle,
``F_cutting = F_applied - F_tissue``, where ``F_tissue`` (the tissue's elastic
and viscous reaction, ``F_stiffness + F_damping``, transmitted through the
contact) is the axial contact force. Contact starts when the tip crosses the
skin (``s >= 0``) and ends when the anchor slips out of the mesh. Only the tip
interacts with the tissue (no shaft friction), a simplification.

Target. A material point: its triangle and barycentric weights are fixed in
the reference mesh, so it moves with the tissue.

Measurements. Frame ``k`` is at ``t = k dt_s`` (``n_frames = round(duration_s
/ dt_s)``; 11.1 s -> 222 frames as in the source's 11 100 frames / 50 runs).
Measured tip = true tip + N(0, noise_sigma_mm^2) per coordinate (seeded
``rng``). During a misalignment interval ``[t0, t1)`` no measurement arrives
(``None``) with ``misalignment_report='none'``; with ``'crossing'`` the point
where the needle crosses the image plane is reported instead (thesis 5.1): a
point on the shaft ``crossing_offset_mm`` behind the tip (drawn once per
interval, uniformly in the given range), plus the same noise.

Kalman filter. :class:`needleloc.kalman.KalmanTip` in constant-velocity form
(eq. 34 with the 2 x 4 ``H`` of errata E9), positions in mm (the filter
is unit-agnostic: its "px" are mm here). It is started at the first
measurement with zero velocity; frames before it have no estimate (NaN) and
are excluded from the RMS. It then runs ``predict()`` + ``update(z)`` every
frame, ``update(None)`` for a missing measurement; no innovation gate (see
:func:`kalman_track`).

Q/R study (measured, :func:`qr_study`, 50 runs x 222 frames = 11 100 frames,
dt 50 ms, noise 0.25 mm per coordinate = 0.355 mm raw 2-D RMS, no
misalignment as in 6.2.1, seed 2024; q = acceleration std in mm/s^2, r =
measurement std in mm)::

    q | r =  0.10   0.25   0.50   1.00
    3       0.298  0.629  1.210  2.188
    10      0.242  0.260  0.397  0.748
    30      0.280  0.247  0.239  0.298
    100     0.322  0.291  0.265  0.242

The filter depends on q / r only; the best RMS (0.24 mm, q / r ~ 60 s^-2) is
about 0.67 x the raw RMS for noise 0.2-0.3 mm, so the source's 0.25 mm
best corresponds to a noise of about 0.26 mm per coordinate (its noise level
is not stated). Too small q / r over-smooths and lags (~0.75 mm at q / r = 10,
about the source's worst 0.84 mm, whatever the noise); too large q / r tends
to the raw RMS. With the default misalignment intervals (1.2 s of 11.1 s
without measurement) the best is 0.45 mm.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time as _time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.spatial import Delaunay

__all__ = [
    "SimParams",
    "SimResult",
    "TissueMesh",
    "build_mesh",
    "stiffness_matrix",
    "spring_forces",
    "mesh_energy",
    "stable_substep",
    "omega_max",
    "tissue_step",
    "integrate_free",
    "kalman_track",
    "simulate",
    "qr_study",
    "DEFAULT_KALMAN_Q",
    "DEFAULT_KALMAN_R",
]

#: Default Kalman process noise (acceleration std, mm/s^2) for ``KalmanTip.constant_velocity``:
#: the best q / r ratio (~60) of the Q/R study at the default noise (module docstring).
DEFAULT_KALMAN_Q = 15.0
#: Default Kalman measurement noise (mm, standard deviation).
DEFAULT_KALMAN_R = 0.25


# --------------------------------------------------------------------------------------------
# parameters
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SimParams:
    """All inputs of the simulation (thesis 5.2, items i-viii). Units in the names.

    Attributes
    ----------
    target_mm : (float, float)
        (i) Centre of the suspicious region (x lateral, y depth), mm. The needle
        axis passes through it.
    target_offset_mm : (float, float)
        Offset of the actual target from that centre in (along, across) needle
        coordinates, mm. The needle only moves along its axis, so an across
        offset is a lateral miss that the controller cannot remove.
    suspicious_radius_mm : float
        Radius of the suspicious region (for drawing and for :func:`qr_study`'s
        random targets), mm.
    insertion_angle_deg : float
        (ii) Shaft direction ``atan2(dy, dx)`` (entry -> tip), deg; 0-90 enters at
        the upper left going down-right.
    insertion_depth_mm : float
        Distance from the entry point (skin) to the suspicious-region centre, mm.
    roi_width_mm : float
        (iii) Width of the needle ROI, mm; the mesh is twice as wide (Fig. 23).
    margin_beyond_mm : float
        Length of mesh beyond the suspicious-region centre, mm.
    mesh_nodes : (int, int)
        Grid size ``(n_across, n_along)``; Fig. 23: (11, 24), Fig. 25: (7, 7).
    kp_n_per_m, kd_n_s_per_m : float
        (iv) PD gains of the needle controller, N/m and N s/m.
    move_fraction : float
        (iv) Fraction of each phase (insertion, retraction) taken by the
        minimum-jerk move; the needle holds its position for the rest.
    start_offset_mm : float
        The tip starts (and ends) this far outside the skin, mm.
    needle_mass_kg : float
        Effective moving mass of needle + driver, kg.
    noise_sigma_mm : float
        (v) Standard deviation of the white Gaussian tip measurement noise, per
        coordinate, mm.
    misalignment_s : tuple of (t_start, t_end)
        (v) Intervals (s) with the needle out of the image plane.
    misalignment_report : {'none', 'crossing'}
        What is measured during misalignment: nothing (``None``) or the
        point where the needle crosses the image plane.
    crossing_offset_mm : (float, float)
        Range of the distance behind the tip of that crossing point, mm.
    youngs_modulus_pa, poisson_ratio : float
        (vi) Tissue modulus of elasticity (Pa) and Poisson's ratio.
    density_kg_m3, thickness_mm : float
        Tissue density and out-of-plane thickness of the 2-D slab.
    rayleigh_alpha_per_s, rayleigh_beta_s : float
        Rayleigh damping ``C = alpha M + beta K`` (1/s, s).
    max_force_n : float
        (vii) Largest force the driver applies to the needle, N.
    cutting_force_n : float
        Axial contact force at which the tip cuts the tissue, N.
    friction_force_n : float
        Axial contact force at which the tissue slips when the needle is
        pulled back, N.
    contact_stiffness_n_per_m : float
        Stiffness of the tip-tissue contact spring, N/m.
    dt_s : float
        (viii) Frame time step, s (50 ms in the source; 0.2 s in Fig. 22).
    duration_s : float
        Length of one run, s (insertion and retraction take half each).
    mass_scaling : float
        Factor on all tissue masses (1 = physical density; the default 10 is a
        quasi-static speed-up, see the module docstring).
    substep_safety : float
        Fraction of the critical explicit step used as substep, in (0, 1).
    """

    target_mm: tuple[float, float] = (35.0, 32.0)
    target_offset_mm: tuple[float, float] = (0.0, 0.0)
    suspicious_radius_mm: float = 3.0
    insertion_angle_deg: float = 40.0
    insertion_depth_mm: float = 40.0
    roi_width_mm: float = 10.0
    margin_beyond_mm: float = 15.0
    mesh_nodes: tuple[int, int] = (11, 24)
    kp_n_per_m: float = 2000.0
    kd_n_s_per_m: float = 20.0
    move_fraction: float = 0.8
    start_offset_mm: float = 5.0
    needle_mass_kg: float = 0.05
    noise_sigma_mm: float = 0.25
    misalignment_s: tuple[tuple[float, float], ...] = ((1.6, 2.2), (7.6, 8.2))
    misalignment_report: str = "none"
    crossing_offset_mm: tuple[float, float] = (3.0, 8.0)
    youngs_modulus_pa: float = 15e3
    poisson_ratio: float = 0.45
    density_kg_m3: float = 1050.0
    thickness_mm: float = 10.0
    rayleigh_alpha_per_s: float = 20.0
    rayleigh_beta_s: float = 2e-4
    max_force_n: float = 3.0
    cutting_force_n: float = 0.4
    friction_force_n: float = 0.15
    contact_stiffness_n_per_m: float = 300.0
    dt_s: float = 0.05
    duration_s: float = 11.1
    mass_scaling: float = 10.0
    substep_safety: float = 0.7

    def __post_init__(self):
        if self.dt_s <= 0 or self.duration_s <= 0:
            raise ValueError("dt_s and duration_s must be > 0")
        if self.duration_s < self.dt_s:
            raise ValueError("duration_s must be at least one dt_s")
        na, nl = self.mesh_nodes
        if int(na) < 3 or int(nl) < 3:
            raise ValueError("mesh_nodes must be at least (3, 3)")
        if not 0.0 <= self.poisson_ratio < 0.5:
            raise ValueError("poisson_ratio must be in [0, 0.5)")
        for name in ("youngs_modulus_pa", "density_kg_m3", "thickness_mm", "needle_mass_kg",
                     "roi_width_mm", "insertion_depth_mm", "mass_scaling"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0")
        if not 0.0 < self.substep_safety < 1.0:
            raise ValueError("substep_safety must be in (0, 1)")
        if not 0.0 < self.move_fraction <= 1.0:
            raise ValueError("move_fraction must be in (0, 1]")
        if self.noise_sigma_mm < 0:
            raise ValueError("noise_sigma_mm must be >= 0")
        if self.misalignment_report not in ("none", "crossing"):
            raise ValueError("misalignment_report must be 'none' or 'crossing'")
        for iv in self.misalignment_s:
            if len(iv) != 2 or iv[1] < iv[0]:
                raise ValueError(f"bad misalignment interval {iv!r}; want (t_start, t_end)")

    @property
    def n_frames(self) -> int:
        """Number of frames, ``round(duration_s / dt_s)`` (frame k at ``k * dt_s``)."""
        return max(1, int(round(self.duration_s / self.dt_s)))

    @property
    def direction(self) -> np.ndarray:
        """Unit needle direction ``d`` (x, y)."""
        a = math.radians(self.insertion_angle_deg)
        return np.array([math.cos(a), math.sin(a)])

    @property
    def entry_mm(self) -> np.ndarray:
        """Entry point on the skin (x, y), mm."""
        return np.asarray(self.target_mm, float) - self.insertion_depth_mm * self.direction

    def replace(self, **changes) -> "SimParams":
        """A copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)


# --------------------------------------------------------------------------------------------
# mesh
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TissueMesh:
    """A triangulated mass-spring tissue mesh (reference configuration).

    Attributes
    ----------
    nodes_mm : ndarray (n, 2)
        Reference node positions (x, y), mm.
    local_mm : ndarray (n, 2)
        The same in (along, across) needle coordinates, mm.
    triangles : ndarray (m, 3) int
        Delaunay triangles (node indices).
    edges : ndarray (e, 2) int
        Unique triangle edges = springs, ``i < j``.
    spring_k : ndarray (e,)
        Spring constants, N/m (= mN/mm).
    rest_length_mm : ndarray (e,)
    unit : ndarray (e, 2)
        Unit vectors from node i to node j (reference).
    masses_kg : ndarray (n,)
        Lumped node masses (after ``mass_scaling``).
    fixed : ndarray (n,) bool
        Fixed nodes (long sides and far end).
    triangle_area_mm2 : ndarray (m,)
    thickness_mm, density_kg_m3, mass_scaling : float
    K : scipy.sparse.csr_matrix (2n, 2n)
        Stiffness matrix, N/m; dof ``2i`` is x of node i, ``2i+1`` its y.
    locator : _TriLocator
        Point location in the reference mesh (``find(x) -> (triangle, barycentric)``).
    shape : (int, int)
        ``(n_across, n_along)``.
    """

    nodes_mm: np.ndarray
    local_mm: np.ndarray
    triangles: np.ndarray
    edges: np.ndarray
    spring_k: np.ndarray
    rest_length_mm: np.ndarray
    unit: np.ndarray
    masses_kg: np.ndarray
    fixed: np.ndarray
    triangle_area_mm2: np.ndarray
    thickness_mm: float
    density_kg_m3: float
    mass_scaling: float
    K: sp.csr_matrix = field(repr=False)
    locator: object = field(repr=False)
    shape: tuple[int, int] = (0, 0)

    @property
    def n_nodes(self) -> int:
        return len(self.nodes_mm)

    @property
    def area_mm2(self) -> float:
        return float(self.triangle_area_mm2.sum())

    @property
    def inv_mass(self) -> np.ndarray:
        """Per-dof inverse mass (2n,), 0 for fixed nodes (they never move), 1/kg."""
        im = np.where(self.fixed, 0.0, 1.0 / self.masses_kg)
        return np.repeat(im, 2)


def _tri_areas(p: np.ndarray, tris: np.ndarray) -> np.ndarray:
    a, b, c = p[tris[:, 0]], p[tris[:, 1]], p[tris[:, 2]]
    e1, e2 = b - a, c - a
    return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def build_mesh(params: SimParams | None = None, *, mesh_nodes=None) -> TissueMesh:
    """Build the tissue mesh of ``params`` (see the module docstring).

    Parameters
    ----------
    params : SimParams, optional
    mesh_nodes : (int, int), optional
        Overrides ``params.mesh_nodes`` (``(n_across, n_along)``).

    Returns
    -------
    TissueMesh
    """
    p = params or SimParams()
    n_across, n_along = (int(v) for v in (mesh_nodes or p.mesh_nodes))
    length = p.insertion_depth_mm + p.margin_beyond_mm
    width = 2.0 * p.roi_width_mm
    a, c = np.meshgrid(np.linspace(0.0, length, n_along), np.linspace(-width / 2, width / 2, n_across),
                       indexing="ij")
    local = np.column_stack([a.ravel(), c.ravel()])
    # The Delaunay triangulation of a regular grid is not unique (every cell is co-circular)
    # and qhull then picks the diagonals cell by cell, making masses and springs irregular.
    # A tiny shear (1e-3 of a cell per row) makes one diagonal strictly Delaunay in every cell.
    da = length / (n_along - 1)
    dc = width / (n_across - 1)
    dl = Delaunay(np.column_stack([local[:, 0] + 1e-3 * da * local[:, 1] / dc, local[:, 1]]))
    tris = dl.simplices.astype(np.int64)
    area = _tri_areas(local, tris)
    keep = area > 1e-9 * length * width
    tris, area = tris[keep], area[keep]
    d = p.direction
    nrm = np.array([-d[1], d[0]])
    nodes = p.entry_mm[None, :] + local[:, :1] * d[None, :] + local[:, 1:] * nrm[None, :]

    # unique edges and, for each, the summed area of the (one or two) triangles sharing it
    pairs = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    pairs.sort(axis=1)
    pair_area = np.tile(area, 3)
    edges, inv = np.unique(pairs, axis=0, return_inverse=True)
    inv = inv.ravel()
    edge_area = np.bincount(inv, weights=pair_area, minlength=len(edges))
    vec = local[edges[:, 1]] - local[edges[:, 0]]
    length_e = np.hypot(vec[:, 0], vec[:, 1])
    unit_local = vec / length_e[:, None]
    unit = unit_local[:, :1] * d[None, :] + unit_local[:, 1:] * nrm[None, :]

    e_eff_kpa = p.youngs_modulus_pa / (1.0 - p.poisson_ratio ** 2) * 1e-3   # kPa = mN/mm^2
    k = e_eff_kpa * p.thickness_mm * edge_area / length_e ** 2                # mN/mm = N/m

    rho = p.density_kg_m3 * 1e-9                                              # kg/mm^3
    masses = np.bincount(tris.ravel(), weights=np.repeat(area / 3.0, 3), minlength=len(local))
    masses = masses * rho * p.thickness_mm * p.mass_scaling

    tol = 1e-9 * max(length, width)
    fixed = (np.abs(local[:, 1] - width / 2) < tol) | (np.abs(local[:, 1] + width / 2) < tol) | \
            (np.abs(local[:, 0] - length) < tol)

    # point location on the spatial positions with the same simplices (re-triangulating the
    # rotated, co-circular grid points could pick the other diagonals)
    locator = _TriLocator(nodes, tris)
    mesh = TissueMesh(nodes_mm=nodes, local_mm=local, triangles=tris, edges=edges, spring_k=k,
                      rest_length_mm=length_e, unit=unit, masses_kg=masses, fixed=fixed,
                      triangle_area_mm2=area, thickness_mm=p.thickness_mm,
                      density_kg_m3=p.density_kg_m3, mass_scaling=p.mass_scaling,
                      K=None, locator=locator, shape=(n_across, n_along))
    object.__setattr__(mesh, "K", stiffness_matrix(mesh))
    return mesh


class _TriLocator:
    """Point location in a fixed triangulation (vectorized barycentric test)."""

    def __init__(self, points: np.ndarray, simplices: np.ndarray):
        self.points = points
        self.simplices = simplices
        a = points[simplices[:, 0]]
        e1 = points[simplices[:, 1]] - a
        e2 = points[simplices[:, 2]] - a
        det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        # inverse of [e1 e2] per triangle
        self._a = a
        self._inv = np.stack([np.column_stack([e2[:, 1], -e2[:, 0]]),
                              np.column_stack([-e1[:, 1], e1[:, 0]])], axis=1) / det[:, None, None]

    def find(self, x: np.ndarray, eps: float = 1e-9) -> tuple[int, np.ndarray]:
        """Triangle index and barycentric weights (3,) of point ``x``, or (-1, None)."""
        r = np.asarray(x, float)[None, :] - self._a
        lam = np.einsum("tij,tj->ti", self._inv, r)
        bary = np.column_stack([1.0 - lam.sum(1), lam])
        ok = np.all(bary >= -eps, axis=1)
        if not ok.any():
            return -1, None
        t = int(np.flatnonzero(ok)[0])
        return t, bary[t]

    def find_simplex(self, x):
        return self.find(x)[0]


def stiffness_matrix(mesh: TissueMesh) -> sp.csr_matrix:
    """Assemble ``K`` (2n x 2n, N/m) from the springs: block ``k_e n n^T`` per edge (eq. 36).

    Each spring contributes ``+k n n^T`` to the (i, i) and (j, j) blocks and
    ``-k n n^T`` to (i, j) and (j, i), so every column of ``K`` sums to zero per
    direction (internal forces cancel, Newton's third law).
    """
    i, j = mesh.edges[:, 0], mesh.edges[:, 1]
    n = mesh.unit
    blk = mesh.spring_k[:, None, None] * n[:, :, None] * n[:, None, :]     # (e, 2, 2)
    rows, cols, vals = [], [], []
    for a in range(2):
        for b in range(2):
            v = blk[:, a, b]
            rows += [2 * i + a, 2 * j + a, 2 * i + a, 2 * j + a]
            cols += [2 * i + b, 2 * j + b, 2 * j + b, 2 * i + b]
            vals += [v, v, -v, -v]
    nd = 2 * mesh.n_nodes
    K = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(nd, nd)).tocsr()
    K.sum_duplicates()
    return K


def spring_forces(mesh: TissueMesh, u_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear spring forces for node displacements ``u_mm`` (n, 2).

    Returns
    -------
    tension_mn : ndarray (e,)
        Axial spring force ``k_e * n_e . (u_j - u_i)`` (mN; > 0 stretched).
    nodal_mn : ndarray (n, 2)
        Resulting force on every node (mN), equal to ``-K u``: the spring
        pulls node i by ``+tension n_e`` and node j by ``-tension n_e``.
    """
    u = np.asarray(u_mm, float).reshape(-1, 2)
    i, j = mesh.edges[:, 0], mesh.edges[:, 1]
    tension = mesh.spring_k * np.einsum("ed,ed->e", mesh.unit, u[j] - u[i])
    f = tension[:, None] * mesh.unit
    nodal = np.zeros_like(u)
    for dim in range(2):
        nodal[:, dim] = (np.bincount(i, weights=f[:, dim], minlength=len(u))
                         - np.bincount(j, weights=f[:, dim], minlength=len(u)))
    return tension, nodal


def mesh_energy(mesh: TissueMesh, u_mm: np.ndarray, v_mm_s: np.ndarray) -> tuple[float, float]:
    """Kinetic ``v^T M v / 2`` and spring potential ``u^T K u / 2`` energies, in uJ (kg mm^2/s^2)."""
    u = np.asarray(u_mm, float).ravel()
    v = np.asarray(v_mm_s, float).ravel()
    m = np.repeat(mesh.masses_kg, 2)
    return 0.5 * float(np.dot(m * v, v)), 0.5 * float(u @ (mesh.K @ u))


def omega_max(mesh: TissueMesh) -> float:
    """Highest natural frequency (rad/s) of the free mesh: ``sqrt(max eig M^-1 K)`` over free dofs.

    Computed once per mesh (``scipy.sparse.linalg.eigsh`` on ``M^-1/2 K M^-1/2``) and cached.
    """
    cached = mesh.__dict__.get("_omega_max")
    if cached is not None:
        return cached
    from scipy.sparse.linalg import eigsh

    free = mesh.inv_mass > 0
    dsc = np.sqrt(mesh.inv_mass[free])
    A = sp.diags(dsc) @ mesh.K[free][:, free] @ sp.diags(dsc)
    if A.shape[0] <= 3:
        lam = float(np.linalg.eigvalsh(A.toarray()).max())
    else:
        lam = float(eigsh(A.tocsc(), k=1, which="LA", return_eigenvectors=False,
                          v0=np.ones(A.shape[0]), tol=1e-6)[0])
    w = math.sqrt(max(lam, 0.0)) * 1.001           # tiny margin for the iterative solver
    object.__setattr__(mesh, "_omega_max", w)
    return w


def stable_substep(mesh: TissueMesh, *, alpha: float = 0.0, beta: float = 0.0,
                   extra_k_n_per_m: float = 0.0, safety: float = 0.7) -> float:
    """Safe explicit substep (s) for the mesh (see the module docstring).

    ``h = safety * (2 / w) * (sqrt(1 + z^2) - z)``, the stability limit of a damped
    oscillator integrated with central differences / velocity Verlet, at the
    highest frequency ``w`` and its Rayleigh damping ratio
    ``z = (alpha / w + beta * w) / 2``. ``w^2 = omega_max(mesh)^2 + k_c / m_min``
    bounds the highest frequency with the needle-contact spring ``k_c``
    (``extra_k_n_per_m``) on the lightest free node (Weyl's inequality: the
    contact adds a rank-one term of largest eigenvalue <= k_c / m_min).
    """
    free = ~mesh.fixed
    m_min = float(mesh.masses_kg[free].min()) if free.any() else float(mesh.masses_kg.min())
    w = math.sqrt(omega_max(mesh) ** 2 + extra_k_n_per_m / m_min)
    w = max(w, 1e-12)
    z = 0.5 * (alpha / w + beta * w)
    return safety * (2.0 / w) * (math.sqrt(1.0 + z * z) - z)


def tissue_step(mesh: TissueMesh, u: np.ndarray, v: np.ndarray, a: np.ndarray, h: float, *,
                alpha: float = 0.0, beta: float = 0.0, f_ext=None, K=None, inv_mass=None):
    """One velocity-Verlet step of eq. (36)-(37) on flat (2n,) arrays, in place.

    ``u += v h + a h^2/2`` (eq. 37); ``a`` is then recomputed from eq. (36) with
    the Rayleigh damping at the half-step velocity; ``v`` gets the mean of the
    old and new accelerations. ``f_ext`` (2n,) in mN, or a callable
    ``f_ext(u) -> (2n,)`` evaluated at the new positions. Returns ``(u, v, a)``.
    """
    K = mesh.K if K is None else K
    im = mesh.inv_mass if inv_mass is None else inv_mass
    v += 0.5 * h * a
    u += h * v
    f = _tissue_accel(K, im, u, v, alpha, beta, np.empty_like(u))
    if f_ext is not None:
        f += f_ext(u) if callable(f_ext) else f_ext
    a[:] = im * f - alpha * v
    v += 0.5 * h * a
    return u, v, a


def integrate_free(mesh: TissueMesh, u0_mm: np.ndarray, v0_mm_s: np.ndarray | None = None, *,
                   h: float | None = None, n_steps: int = 1000, alpha: float = 0.0,
                   beta: float = 0.0, f_ext_mn: np.ndarray | None = None, record_every: int = 1):
    """Integrate the mesh alone (no needle) from ``u0`` with a constant external force.

    Returns
    -------
    u, v : ndarray (n, 2)
        Final displacement (mm) and velocity (mm/s); fixed nodes are held at zero.
    energy : ndarray (k, 2)
        Kinetic and spring energy (uJ) at the start and every ``record_every`` steps.
    """
    fixed2 = np.repeat(mesh.fixed, 2)
    u = np.asarray(u0_mm, float).ravel().copy()
    v = np.zeros_like(u) if v0_mm_s is None else np.asarray(v0_mm_s, float).ravel().copy()
    u[fixed2] = 0.0
    v[fixed2] = 0.0
    if h is None:
        h = stable_substep(mesh, alpha=alpha, beta=beta)
    im = mesh.inv_mass
    K = mesh.K
    fe = None if f_ext_mn is None else np.asarray(f_ext_mn, float).ravel()
    f = -(K @ (u + beta * v)) + (0.0 if fe is None else fe)
    a = im * f - alpha * v
    a[fixed2] = 0.0
    en = [mesh_energy(mesh, u, v)]
    for k in range(1, n_steps + 1):
        tissue_step(mesh, u, v, a, h, alpha=alpha, beta=beta, f_ext=fe, K=K, inv_mass=im)
        if k % record_every == 0:
            en.append(mesh_energy(mesh, u, v))
    return u.reshape(-1, 2), v.reshape(-1, 2), np.asarray(en)


# --------------------------------------------------------------------------------------------
# results
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SimResult:
    """Per-frame output of :func:`simulate` (n = number of frames).

    Attributes
    ----------
    params : SimParams
    mesh : TissueMesh
        Reference mesh (``mesh.triangles`` for drawing).
    time_s : ndarray (n,)
    tip_true_mm, measured_mm, filtered_mm, target_mm : ndarray (n, 2)
        True tip, measurement (NaN rows when none arrived), Kalman output
        (NaN before the first measurement) and the moving target, mm.
    error_mm : ndarray (n,)
        ``|filtered - true|`` (mm), NaN where there is no estimate.
    raw_error_mm : ndarray (n,)
        ``|measured - true|`` (mm), NaN where nothing was measured.
    phase : ndarray (n,) of str
        'insertion' or 'retraction'.
    misaligned : ndarray (n,) bool
    needle_s_mm : ndarray (n,)
        Tip distance from the entry point along the axis (negative = outside).
    applied_force_n, tissue_force_n, cutting_force_n : ndarray (n,)
        Eq. (35): PD force on the needle, axial tissue reaction at the tip
        (``F_stiffness + F_damping`` transmitted by the contact) and their
        difference ``F_cutting``, N.
    in_contact : ndarray (n,) bool
    node_positions_mm : ndarray (n, n_nodes, 2) or None
        Deformed mesh every frame (``record_mesh=True``).
    n_substeps : int
        Integration substeps per frame.
    kalman_q, kalman_r : float
    """

    params: SimParams
    mesh: TissueMesh = field(repr=False)
    time_s: np.ndarray = field(repr=False)
    tip_true_mm: np.ndarray = field(repr=False)
    measured_mm: np.ndarray = field(repr=False)
    filtered_mm: np.ndarray = field(repr=False)
    target_mm: np.ndarray = field(repr=False)
    error_mm: np.ndarray = field(repr=False)
    raw_error_mm: np.ndarray = field(repr=False)
    phase: np.ndarray = field(repr=False)
    misaligned: np.ndarray = field(repr=False)
    needle_s_mm: np.ndarray = field(repr=False)
    applied_force_n: np.ndarray = field(repr=False)
    tissue_force_n: np.ndarray = field(repr=False)
    cutting_force_n: np.ndarray = field(repr=False)
    in_contact: np.ndarray = field(repr=False)
    node_positions_mm: np.ndarray | None = field(repr=False)
    n_substeps: int = 0
    kalman_q: float = DEFAULT_KALMAN_Q
    kalman_r: float = DEFAULT_KALMAN_R

    @property
    def n_frames(self) -> int:
        return len(self.time_s)

    @property
    def measured(self) -> list:
        """Per-frame measurement: an (2,) array in mm, or ``None`` when none arrived."""
        return [None if not np.all(np.isfinite(m)) else m.copy() for m in self.measured_mm]

    @property
    def rms_error_mm(self) -> float:
        """RMS Kalman tip error over all frames with an estimate (mm)."""
        e = self.error_mm[np.isfinite(self.error_mm)]
        return float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan")

    @property
    def raw_rms_error_mm(self) -> float:
        """RMS error of the raw measurements over the frames that have one (mm)."""
        e = self.raw_error_mm[np.isfinite(self.raw_error_mm)]
        return float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan")

    @property
    def triangles(self) -> np.ndarray:
        """Mesh triangles (m, 3), for ``matplotlib.tri.Triangulation``."""
        return self.mesh.triangles

    def nodes_at(self, frame: int) -> np.ndarray:
        """Deformed node positions (n_nodes, 2) mm at a frame (needs ``record_mesh``)."""
        if self.node_positions_mm is None:
            raise ValueError("the mesh was not recorded; simulate(..., record_mesh=True)")
        return self.node_positions_mm[frame]

    def displacement_mm(self) -> np.ndarray:
        """Node displacements (n_frames, n_nodes, 2) mm (needs ``record_mesh``)."""
        if self.node_positions_mm is None:
            raise ValueError("the mesh was not recorded; simulate(..., record_mesh=True)")
        return self.node_positions_mm - self.mesh.nodes_mm[None]

    def roi_corners_mm(self, *, mesh: bool = False) -> np.ndarray:
        """Corners (4, 2) of the needle ROI (or of the whole mesh with ``mesh=True``), mm."""
        p = self.params
        length = p.insertion_depth_mm + p.margin_beyond_mm
        half = p.roi_width_mm if mesh else p.roi_width_mm / 2
        d = p.direction
        n = np.array([-d[1], d[0]])
        e = p.entry_mm
        return np.array([e - half * n, e + length * d - half * n, e + length * d + half * n,
                         e + half * n])

    def needle_axis_mm(self, frame: int) -> np.ndarray:
        """Visible shaft ``[[x_entry, y_entry], [x_tip, y_tip]]`` (2, 2) mm at a frame."""
        p = self.params
        start = p.entry_mm - p.start_offset_mm * p.direction
        return np.array([start, self.tip_true_mm[frame]])

    def to_frame(self):
        """Per-frame pandas DataFrame (one row per frame; NaN where not defined)."""
        import pandas as pd

        return pd.DataFrame({
            "frame": np.arange(self.n_frames),
            "time_s": self.time_s,
            "phase": self.phase,
            "misaligned": self.misaligned,
            "in_contact": self.in_contact,
            "tip_x_mm": self.tip_true_mm[:, 0], "tip_y_mm": self.tip_true_mm[:, 1],
            "meas_x_mm": self.measured_mm[:, 0], "meas_y_mm": self.measured_mm[:, 1],
            "filt_x_mm": self.filtered_mm[:, 0], "filt_y_mm": self.filtered_mm[:, 1],
            "error_mm": self.error_mm, "raw_error_mm": self.raw_error_mm,
            "target_x_mm": self.target_mm[:, 0], "target_y_mm": self.target_mm[:, 1],
            "needle_s_mm": self.needle_s_mm,
            "applied_force_n": self.applied_force_n,
            "tissue_force_n": self.tissue_force_n,
            "cutting_force_n": self.cutting_force_n,
        })


# --------------------------------------------------------------------------------------------
# Kalman tracking
# --------------------------------------------------------------------------------------------
def kalman_track(measured_mm: np.ndarray, dt_s: float, *, q: float = DEFAULT_KALMAN_Q,
                 r: float = DEFAULT_KALMAN_R, gate_chi2: float | None = None) -> np.ndarray:
    """Run :class:`needleloc.kalman.KalmanTip` over a measurement sequence.

    Parameters
    ----------
    measured_mm : ndarray (n, 2)
        Measurements, NaN rows for missing frames.
    dt_s : float
        Frame time step (s).
    q : float
        ``process_noise`` of ``KalmanTip.constant_velocity``: the standard
        deviation of the white-noise acceleration (discrete model), mm/s^2.
    r : float
        ``measurement_noise_px``: measurement noise standard deviation, mm.
    gate_chi2 : float or None
        Innovation gate of the filter; default None (no gating: the source's
        filter has none, and a gate with a mistuned small R locks the filter
        out for good, which would make the Q/R table measure the gate).

    Returns
    -------
    ndarray (n, 2)
        Filtered tip after each frame's update; NaN before the first measurement.
    """
    from needleloc.kalman import KalmanTip

    z = np.asarray(measured_mm, float)
    out = np.full_like(z, np.nan)
    ok = np.all(np.isfinite(z), axis=1)
    if not ok.any():
        return out
    k0 = int(np.argmax(ok))
    kf = KalmanTip.constant_velocity(dt_s, process_noise=q, measurement_noise_px=r,
                                     x0=np.array([z[k0, 0], z[k0, 1], 0.0, 0.0]),
                                     gate_chi2=gate_chi2)
    out[k0] = np.asarray(kf.x, float).ravel()[:2]
    for k in range(k0 + 1, len(z)):
        kf.predict()
        kf.update(z[k] if ok[k] else None)
        out[k] = np.asarray(kf.x, float).ravel()[:2]
    return out


# --------------------------------------------------------------------------------------------
# simulation
# --------------------------------------------------------------------------------------------
def _min_jerk(tau: float) -> tuple[float, float]:
    """Minimum-jerk profile p(tau) and dp/dtau on [0, 1] (clamped)."""
    if tau <= 0.0:
        return 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0
    t2 = tau * tau
    return t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2), 30.0 * t2 * (1.0 - 2.0 * tau + t2)


def _misalignment_mask(params: SimParams, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Misaligned flag per frame and the index of the interval (-1 if none)."""
    which = np.full(len(t), -1)
    for k, (t0, t1) in enumerate(params.misalignment_s):
        which[(t >= t0) & (t < t1) & (which < 0)] = k
    return which >= 0, which


def _tissue_accel(K, im, u, vh, alpha, beta, tmp):
    """Spring + stiffness-proportional damper forces ``-K (u + beta vh)`` (2n,), mN.

    With ``alpha M vh`` this is ``K u + C v`` of eq. (36) (Rayleigh ``C = alpha M + beta K``),
    the damping taken at the half-step velocity ``vh``. Fixed dofs have ``im = 0`` and
    ``vh = 0``, so the caller's acceleration ``im * f - alpha * vh`` is 0 there.
    """
    np.multiply(vh, beta, out=tmp)
    tmp += u
    f = K @ tmp
    f *= -1.0
    return f


def _simulate_core(p: SimParams, rng: np.random.Generator, record_mesh: bool,
                   mesh: TissueMesh | None):
    mesh = build_mesh(p) if mesh is None else mesh
    nf = p.n_frames
    dt = p.dt_s
    d = p.direction
    dx, dy = float(d[0]), float(d[1])
    entry = p.entry_mm
    ex, ey = float(entry[0]), float(entry[1])
    alpha, beta = float(p.rayleigh_alpha_per_s), float(p.rayleigh_beta_s)
    kc = float(p.contact_stiffness_n_per_m)          # mN/mm
    f_cut = p.cutting_force_n * 1e3                  # mN
    f_fric = p.friction_force_n * 1e3
    f_max = p.max_force_n * 1e3
    kp = float(p.kp_n_per_m)                         # mN/mm
    kd = float(p.kd_n_s_per_m)                       # mN s/mm
    mn = float(p.needle_mass_kg)

    # substep: tissue (+ contact spring) and the needle's PD loop (+ contact spring)
    h_t = stable_substep(mesh, alpha=alpha, beta=beta, extra_k_n_per_m=kc, safety=p.substep_safety)
    wn = math.sqrt((kp + kc) / mn)
    zn = kd / (2.0 * math.sqrt((kp + kc) * mn))
    h_n = p.substep_safety * (2.0 / wn) * (math.sqrt(1.0 + zn * zn) - zn)
    n_sub = max(1, int(math.ceil(dt / min(h_t, h_n))))
    h = dt / n_sub

    K = mesh.K
    im = mesh.inv_mass
    X = mesh.nodes_mm
    Xx = X[:, 0].tolist()
    Xy = X[:, 1].tolist()
    tris = mesh.triangles
    loc = mesh.locator
    nd = 2 * mesh.n_nodes
    u = np.zeros(nd)
    vh = np.zeros(nd)          # half-step velocity (leapfrog form of velocity Verlet)
    acc = np.zeros(nd)
    tmp = np.zeros(nd)
    tmp2 = np.zeros(nd)

    # target: a material point
    off = np.asarray(p.target_offset_mm, float)
    nrm = np.array([-dy, dx])
    target0 = np.asarray(p.target_mm, float) + off[0] * d + off[1] * nrm
    t_tri, t_bary = loc.find(target0)
    if t_tri < 0:
        raise ValueError("the target lies outside the tissue mesh")
    tn = [int(i) for i in tris[t_tri]]
    tb = [float(b) for b in t_bary]

    def target_pos():
        x = y = 0.0
        for i, b in zip(tn, tb):
            x += b * (Xx[i] + u[2 * i])
            y += b * (Xy[i] + u[2 * i + 1])
        return x, y

    # needle (s along the axis from the entry point; sdh its half-step velocity)
    s_start = -float(p.start_offset_mm)
    st = {"s": s_start, "sdh": 0.0, "sa": 0.0, "s_ret0": None,
          "tri": -1, "n": (0, 0, 0), "b": (0.0, 0.0, 0.0), "f_app": 0.0, "f_ax": 0.0}
    t_half = 0.5 * p.duration_s
    t_move = p.move_fraction * t_half

    def node_xy(i):
        return Xx[i] + u[2 * i], Xy[i] + u[2 * i + 1]

    def anchor_xy():
        n0, n1, n2 = st["n"]
        b0, b1, b2 = st["b"]
        x0, y0 = node_xy(n0)
        x1, y1 = node_xy(n1)
        x2, y2 = node_xy(n2)
        return b0 * x0 + b1 * x1 + b2 * x2, b0 * y0 + b1 * y1 + b2 * y2

    def set_anchor(tri, bary):
        st["tri"] = int(tri)
        if tri >= 0:
            st["n"] = tuple(int(i) for i in tris[tri])
            st["b"] = tuple(float(b) for b in bary)

    def bary_current(nodes, x, y):
        P = [node_xy(i) for i in nodes]
        e1x, e1y = P[1][0] - P[0][0], P[1][1] - P[0][1]
        e2x, e2y = P[2][0] - P[0][0], P[2][1] - P[0][1]
        det = e1x * e2y - e1y * e2x
        if abs(det) < 1e-15:
            return None
        rx, ry = x - P[0][0], y - P[0][1]
        l1 = (rx * e2y - ry * e2x) / det
        l2 = (e1x * ry - e1y * rx) / det
        return (1.0 - l1 - l2, l1, l2)

    def locate_current(x, y):
        # the tissue is at rest before first contact, so the reference location is exact then;
        # afterwards refine the weights in the deformed triangle
        tri, bary = loc.find(np.array([x, y]))
        if tri < 0:
            return -1, None
        b = bary_current(tris[tri], x, y)
        return (tri, b) if b is not None and min(b) >= -1e-9 else (tri, bary)

    def slip(ddx, ddy):
        """Move the anchor by (ddx, ddy) in space (cutting / sliding): new material point."""
        nodes = st["n"]
        xa, ya = anchor_xy()
        b = bary_current(nodes, xa + ddx, ya + ddy)   # affine map of the deformed triangle
        if b is not None and min(b) >= -1e-12:
            st["b"] = b
            return
        if b is None:
            set_anchor(-1, None)
            return
        # left the triangle: extrapolated material point, located in the reference mesh
        Xm = np.array([sum(bi * Xx[i] for bi, i in zip(b, nodes)),
                       sum(bi * Xy[i] for bi, i in zip(b, nodes))])
        tri, bary = loc.find(Xm)
        set_anchor(tri, bary)                          # tri = -1: slipped out, contact released

    def forces(t):
        """Needle PD + contact at the current state; tissue acceleration into ``acc``."""
        s, sdh = st["s"], st["sdh"]
        if t < t_half:                  # insertion to the current target (needle motion model)
            tx, ty = target_pos()
            s_goal = (tx - ex) * dx + (ty - ey) * dy
            pr, dpr = _min_jerk(t / t_move)
            s_ref = s_start + (s_goal - s_start) * pr
            sd_ref = (s_goal - s_start) * dpr / t_move
        else:                           # retraction to the start
            if st["s_ret0"] is None:
                st["s_ret0"] = s
            s0 = st["s_ret0"]
            pr, dpr = _min_jerk((t - t_half) / t_move)
            s_ref = s0 + (s_start - s0) * pr
            sd_ref = (s_start - s0) * dpr / t_move
        f_app = kp * (s_ref - s) + kd * (sd_ref - sdh)
        f_app = min(max(f_app, -f_max), f_max)
        f_ax = fcx = fcy = 0.0
        tipx, tipy = ex + s * dx, ey + s * dy
        if st["tri"] < 0 and s >= 0.0 and t < t_half:    # first contact (insertion only)
            tri, bary = locate_current(tipx, tipy)
            if tri >= 0:
                set_anchor(tri, bary)
        if st["tri"] >= 0:
            xa, ya = anchor_xy()
            fcx, fcy = kc * (tipx - xa), kc * (tipy - ya)
            f_ax = fcx * dx + fcy * dy
            excess = f_ax - f_cut if f_ax > f_cut else (f_ax + f_fric if f_ax < -f_fric else 0.0)
            if excess != 0.0:
                slip(excess / kc * dx, excess / kc * dy)
                if st["tri"] >= 0:
                    fcx -= excess * dx
                    fcy -= excess * dy
                    f_ax -= excess
                else:
                    fcx = fcy = f_ax = 0.0
        st["sa"] = (f_app - f_ax) / mn
        f = _tissue_accel(K, im, u, vh, alpha, beta, tmp)
        if st["tri"] >= 0:
            for i, b in zip(st["n"], st["b"]):
                f[2 * i] += b * fcx
                f[2 * i + 1] += b * fcy
        np.multiply(im, f, out=acc)
        np.multiply(vh, alpha, out=tmp2)
        np.subtract(acc, tmp2, out=acc)
        st["f_app"], st["f_ax"] = f_app, f_ax

    t_frames = np.arange(nf) * dt
    tip = np.empty((nf, 2))
    tgt = np.empty((nf, 2))
    s_rec = np.empty(nf)
    fa_rec = np.empty(nf)
    ft_rec = np.empty(nf)
    cont = np.empty(nf, bool)
    nodes_rec = np.empty((nf, mesh.n_nodes, 2)) if record_mesh else None

    # velocity Verlet in leapfrog form: v_{1/2} = v_0 + a_0 h/2, then per substep
    # u += h v_{n+1/2} (= eq. 37), a_{n+1} from eq. (36) with damping at v_{n+1/2},
    # v_{n+3/2} = v_{n+1/2} + h a_{n+1}  (the two half kicks of velocity Verlet fused)
    forces(0.0)
    vh += 0.5 * h * acc
    st["sdh"] += 0.5 * h * st["sa"]
    step = 0
    for k in range(nf):
        if k > 0:
            for _ in range(n_sub):
                tmp2[:] = vh
                tmp2 *= h
                u += tmp2
                st["s"] += h * st["sdh"]
                step += 1
                forces(step * h)
                tmp2[:] = acc
                tmp2 *= h
                vh += tmp2
                st["sdh"] += h * st["sa"]
        s = st["s"]
        tip[k] = (ex + s * dx, ey + s * dy)
        tgt[k] = target_pos()
        s_rec[k] = s
        fa_rec[k] = st["f_app"] * 1e-3
        ft_rec[k] = st["f_ax"] * 1e-3
        cont[k] = st["tri"] >= 0
        if record_mesh:
            nodes_rec[k] = X + u.reshape(-1, 2)

    # measurements
    mis, which = _misalignment_mask(p, t_frames)
    noise = rng.normal(0.0, p.noise_sigma_mm, size=(nf, 2))
    meas = tip + noise
    if p.misalignment_report == "crossing" and len(p.misalignment_s):
        lo, hi = p.crossing_offset_mm
        offs = rng.uniform(lo, hi, size=len(p.misalignment_s))
        meas[mis] = tip[mis] - offs[which[mis]][:, None] * d[None, :] + noise[mis]
    else:
        meas[mis] = np.nan
    phase = np.where(t_frames < t_half, "insertion", "retraction")
    return dict(mesh=mesh, time_s=t_frames, tip_true_mm=tip, measured_mm=meas, target_mm=tgt,
                phase=phase, misaligned=mis, needle_s_mm=s_rec, applied_force_n=fa_rec,
                tissue_force_n=ft_rec, cutting_force_n=fa_rec - ft_rec, in_contact=cont,
                node_positions_mm=nodes_rec, n_substeps=n_sub)


def simulate(params: SimParams | None = None, *, rng=None, record_mesh: bool = True,
             kalman_q: float = DEFAULT_KALMAN_Q, kalman_r: float = DEFAULT_KALMAN_R,
             mesh: TissueMesh | None = None) -> SimResult:
    """Simulate one insertion/retraction with tissue deformation and Kalman tracking.

    Parameters
    ----------
    params : SimParams, optional
        All inputs (defaults: dt 50 ms, 11.1 s = 222 frames, 11 x 24 mesh).
    rng : None, int or numpy.random.Generator
        Measurement noise (and crossing offsets); ``np.random.default_rng(rng)``.
        The mechanics are deterministic.
    record_mesh : bool
        Keep the deformed node positions of every frame (n_frames x n_nodes x 2).
    kalman_q, kalman_r : float
        Kalman ``process_noise`` and ``measurement_noise_px`` (mm units), see
        :func:`kalman_track`.
    mesh : TissueMesh, optional
        A prebuilt ``build_mesh(params)`` to skip rebuilding it.

    Returns
    -------
    SimResult
    """
    p = params or SimParams()
    gen = np.random.default_rng(rng)
    out = _simulate_core(p, gen, record_mesh, mesh)
    filt = kalman_track(out["measured_mm"], p.dt_s, q=kalman_q, r=kalman_r)
    tip = out["tip_true_mm"]
    err = np.hypot(*(filt - tip).T)
    raw = np.hypot(*(out["measured_mm"] - tip).T)
    return SimResult(params=p, filtered_mm=filt, error_mm=err, raw_error_mm=raw,
                     kalman_q=float(kalman_q), kalman_r=float(kalman_r), **out)


# --------------------------------------------------------------------------------------------
# Q/R study
# --------------------------------------------------------------------------------------------
class _Progress:
    """A plain-text progress bar on stderr."""

    def __init__(self, total: int, label: str, enabled: bool, width: int = 30):
        self.total, self.label, self.enabled, self.width = total, label, enabled, width
        self.t0 = _time.perf_counter()

    def update(self, done: int):
        if not self.enabled:
            return
        frac = done / max(self.total, 1)
        bar = "#" * int(round(frac * self.width))
        el = _time.perf_counter() - self.t0
        sys.stderr.write(f"\r{self.label} [{bar:<{self.width}}] {done}/{self.total} {el:5.1f} s")
        if done >= self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def _run_params(base: SimParams, rng: np.random.Generator) -> SimParams:
    """Per-run variation: a random target, uniform inside the suspicious region."""
    r = base.suspicious_radius_mm * math.sqrt(rng.uniform())
    phi = rng.uniform(0.0, 2.0 * math.pi)
    return base.replace(target_offset_mm=(r * math.cos(phi), r * math.sin(phi)))


_MESH_CACHE: dict = {}


def _study_mesh(base: SimParams) -> TissueMesh:
    # the mesh depends on the geometry, not on the target offset drawn per run
    key = base.replace(target_offset_mm=(0.0, 0.0))
    if key not in _MESH_CACHE:
        if len(_MESH_CACHE) > 4:
            _MESH_CACHE.clear()
        _MESH_CACHE[key] = build_mesh(key)
    return _MESH_CACHE[key]


def _study_run(args):
    base, seed = args
    g = np.random.default_rng(seed)
    p = _run_params(base, g)
    out = _simulate_core(p, g, False, _study_mesh(base))
    return out["tip_true_mm"], out["measured_mm"]


def _study_pair(args):
    q, r, dt, meas, tips = args
    errs = np.concatenate([np.hypot(*(kalman_track(z, dt, q=q, r=r) - tr).T)
                           for z, tr in zip(meas, tips)])
    e = errs[np.isfinite(errs)]
    return dict(q=q, r=r, rms_mm=float(np.sqrt(np.mean(e ** 2))), mean_mm=float(e.mean()),
                max_mm=float(e.max()), p95_mm=float(np.percentile(e, 95)), frames=int(e.size))


def qr_study(q_values, r_values, *, runs: int = 50, dt: float = 0.05, rng=None,
             progress: bool = True, params: SimParams | None = None, n_jobs: int = 1,
             return_runs: bool = False):
    """RMS Kalman tip error for every (Q, R) pair over many simulated runs (thesis 6.2.1).

    Every run is simulated once (measurement noise and a random target,
    uniform inside the suspicious region, from the seeded ``rng``), then the
    Kalman filter is re-run on its measurements for each (Q, R) pair, so all
    pairs see identical data. The source: 50 runs, 11 100 frames at 50 ms
    (222 per run), RMS 0.25 mm (best) to 0.84 mm (worst); its noise level is
    not given.

    With the white-noise-acceleration Q of :mod:`needleloc.kalman` the filter
    gains depend on ``q / r`` only (up to the initial covariance), so the
    table is essentially a function of that ratio.

    Parameters
    ----------
    q_values : sequence of float
        Kalman ``process_noise``: acceleration standard deviation, mm/s^2.
    r_values : sequence of float
        Kalman ``measurement_noise_px``: measurement standard deviation, mm.
    runs : int
        Number of simulated insertions.
    dt : float
        Frame time step (s); overrides ``params.dt_s``.
    rng : None, int or Generator
        Seed; one independent generator per run is spawned from it
        (deterministic, also with ``n_jobs > 1``).
    progress : bool
        Plain-text progress bar on stderr.
    params : SimParams, optional
        Base parameters. Default: ``SimParams(misalignment_s=())`` -- as in
        6.2.1, white Gaussian noise on every frame and no misalignment; pass
        ``SimParams()`` to include the default misalignment intervals.
    n_jobs : int
        Worker processes (``concurrent.futures.ProcessPoolExecutor``); 1 = in
        process.
    return_runs : bool
        Also return ``{'tip_true_mm', 'measured_mm'}`` arrays (runs, frames, 2).

    Returns
    -------
    pandas.DataFrame
        One row per (q, r): ``q``, ``r``, ``rms_mm``, ``mean_mm``, ``max_mm``,
        ``p95_mm``, ``frames`` (frames with an estimate, all runs), ``runs``,
        ``raw_rms_mm`` (RMS of the raw measurements), ``noise_sigma_mm``.
        ``df.attrs``: ``total_frames``, ``noise_sigma_mm``, ``dt_s``,
        ``sim_seconds``, ``filter_seconds``.
    """
    import pandas as pd

    base = (params or SimParams(misalignment_s=())).replace(dt_s=float(dt))
    if isinstance(rng, np.random.Generator):
        ss = np.random.SeedSequence(int(rng.integers(0, 2 ** 63)))
    else:
        ss = np.random.SeedSequence(rng)
    seeds = ss.spawn(int(runs))
    pairs = [(float(q), float(r)) for q in q_values for r in r_values]
    pool = None
    if int(n_jobs) > 1:
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(max_workers=int(n_jobs))
    mapper = pool.map if pool is not None else map
    try:
        bar = _Progress(int(runs), "simulating", progress)
        t0 = _time.perf_counter()
        tips, meas = [], []
        for i, (tr, z) in enumerate(mapper(_study_run, [(base, s) for s in seeds])):
            tips.append(tr)
            meas.append(z)
            bar.update(i + 1)
        sim_s = _time.perf_counter() - t0
        bar = _Progress(len(pairs), "filtering ", progress)
        t0 = _time.perf_counter()
        rows = []
        for n, row in enumerate(mapper(_study_pair, [(q, r, base.dt_s, meas, tips)
                                                      for q, r in pairs])):
            rows.append(row)
            bar.update(n + 1)
        filt_s = _time.perf_counter() - t0
    finally:
        if pool is not None:
            pool.shutdown()
    tip_all = np.concatenate(tips)
    meas_all = np.concatenate(meas)
    raw = np.hypot(*(meas_all - tip_all).T)
    raw_rms = float(np.sqrt(np.nanmean(raw ** 2)))
    for row in rows:
        row.update(runs=int(runs), raw_rms_mm=raw_rms, noise_sigma_mm=base.noise_sigma_mm)
    df = pd.DataFrame(rows)
    df.attrs.update(total_frames=int(len(tip_all)), noise_sigma_mm=base.noise_sigma_mm,
                    dt_s=base.dt_s, sim_seconds=sim_s, filter_seconds=filt_s)
    if return_runs:
        return df, dict(tip_true_mm=np.stack(tips), measured_mm=np.stack(meas))
    return df
