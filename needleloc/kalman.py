"""Constant-velocity Kalman filter for the needle tip (thesis section 5.1, eq. 34).

State ``x = [x, y, vx, vy]`` (px, px/s; x = column, y = row downward,
conventions C1 of docs/errata.md), dynamic model ``x_k = F x_{k-1} + w_k`` and measurement model
``z_k = H x_k + v_k`` with ``w ~ N(0, Q)``, ``v ~ N(0, R)``::

        [1 0 dt  0]            [1 0 0 0]
    F = [0 1  0 dt]  (the      H = [0 1 0 0]   (2 x 4, errata E9: the
        [0 0  1  0]   thesis'A)                 thesis prints a 4 x 1 column)
        [0 0  0  1]

Names follow filterpy (``x``, ``P``, ``F``, ``H``, ``Q``, ``R``, ``y``, ``S``,
``K``, ``log_likelihood``, ``mahalanobis``, ``x_prior``/``P_prior``,
``x_post``/``P_post``) and the equations are the textbook ones, the same as
``cv2.KalmanFilter`` (tested against it):

    predict:  x = F x,  P = F P F' + Q
    update:   y = z - H x,  S = H P H' + R,  K = P H' S^-1,
              x = x + K y,  P = (I - K H) P

(the simple form of the covariance update, as OpenCV's ``correct``; the
result is symmetrised).

Missed frames and gating
------------------------
``update(None)`` is a missed frame (no measurement): only the prediction is
kept (``x_post = x_prior``). A measurement is *gated out* -- treated as
missed -- when its squared Mahalanobis distance ``d2 = y' S^-1 y`` exceeds
``gate_chi2``: under the model ``d2`` is chi-square distributed with 2
degrees of freedom, so the default 9.21 rejects 1 % of the good measurements
(99 % gate; 5.99 is the 95 % one, 13.82 the 99.9 % one; ``None`` disables
gating). The last innovation ``y``, ``S``, ``mahalanobis = sqrt(d2)``,
``log_likelihood = -(d2 + ln det(2 pi S)) / 2`` and the decision ``gated``
stay available after each update.

The gate can also be bounded in the filter's length unit (mm for the
tracker): with ``gate_min`` an innovation ``|y| <= gate_min`` is never
rejected by the chi-square test (an over-confident filter after a long,
steady insertion must not reject the measurement of a real stop), and with
``gate_max`` an innovation ``|y| > gate_max`` is always rejected, whatever
the covariance (after missed frames ``P`` grows and the chi-square gate
alone would take a measurement many millimetres off). The decision and its
reason stay in ``gated`` / ``gate_reason``; :meth:`KalmanTip.gate_radius`
is the largest accepted innovation along the worst direction.

A gate alone can lock the filter out for good: after an abrupt change of
motion that the model does not foresee (the needle stops), every later
measurement may lie outside the gate while the prediction runs away.
``reinit_after = n`` (default None: never) re-initialises the filter on the
measurement after ``n`` consecutive gated measurements that agree with each
other (each within ``gate_max`` of the previous one, or, without
``gate_max``, within the chi-square gate of the previous one with covariance
``2 R``): it *re-acquires* the target, with the velocity of the last two
rejected measurements (``reinitialized`` is set).

Constant velocity along the shaft
---------------------------------
A needle tip moves along its shaft. :meth:`KalmanTip.set_direction` (or the
``direction`` of :meth:`KalmanTip.constant_velocity`) orients the model: the
white-noise acceleration has the standard deviation ``sigma_a`` along the
unit direction ``u`` and ``across_std`` across it (``A = sigma_a^2 u u' +
sigma_c^2 n n'`` in :func:`white_noise_accel_q`), and the velocity is
projected onto ``u`` (its covariance across ``u`` reset to the small
``init_velocity_across_std``). With ``across_std = 0`` the filter keeps a
constant line: through missed frames it coasts along the shaft at the
estimated insertion speed.

Initialisation
--------------
Without ``x0`` the filter starts uninitialised: ``predict()`` does nothing and
the first ``update(z)`` sets ``x = [z, 0, 0]`` with ``P = diag(R, v0^2,
v0^2)``, ``v0 = init_velocity_std`` (px/s, large: the velocity is unknown).

Process noise: white-noise acceleration
---------------------------------------
:meth:`KalmanTip.constant_velocity` builds Q from an acceleration standard
deviation ``sigma_a`` (px/s^2 -- or mm/s^2: the filter is unit-agnostic),
independently in x and y, or along and across a direction. ``q_model=
"discrete"`` (default; filterpy's ``Q_discrete_white_noise``): the
acceleration is constant within a frame interval and independent between
intervals (discrete white-noise acceleration, Bar-Shalom et al. 2001, sec.
6.3.3), per axis ``sigma_a^2 [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]``.
``q_model="continuous"``: continuous white-noise acceleration of power
spectral density ``q = sigma_a^2 dt`` (px^2/s^3, chosen so both have the
same velocity variance per step), per axis ``q [[dt^3/3, dt^2/2], [dt^2/2,
dt]]``. ``R = sigma^2 I`` with ``sigma = measurement_noise_px``, or a full
2 x 2 covariance (e.g. larger along the needle than across it).

Everything is deterministic (no random numbers).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["KalmanTip", "ConstantVelocityKalman", "white_noise_accel_q", "CHI2_2DOF"]

#: Chi-square quantiles for 2 degrees of freedom: ``-2 ln(1 - p)``.
CHI2_2DOF = {0.90: 4.605, 0.95: 5.991, 0.99: 9.210, 0.999: 13.816}


def _unit(direction) -> np.ndarray:
    d = np.asarray(direction, dtype=float).reshape(-1)
    if d.shape != (2,) or not np.all(np.isfinite(d)) or not np.any(d):
        raise ValueError(f"direction must be a finite non-zero 2-vector, got {direction!r}")
    return d / math.hypot(*d)


def white_noise_accel_q(dt: float, accel_std: float, model: str = "discrete", *,
                        direction=None, across_std: float | None = None) -> np.ndarray:
    """Process noise Q (4 x 4, state ``[x, y, vx, vy]``) of white-noise acceleration.

    Parameters
    ----------
    dt : float
        Frame interval (s).
    accel_std : float
        Acceleration standard deviation ``sigma_a`` (px/s^2, or mm/s^2): in x
        and in y, or along ``direction``.
    model : {"discrete", "continuous"}
        See the module docstring.
    direction : (2,) array_like or None
        The shaft direction ``u``: the acceleration covariance is
        ``sigma_a^2 u u' + across_std^2 n n'`` (``n`` perpendicular to ``u``)
        instead of ``sigma_a^2 I``.
    across_std : float or None
        Acceleration std across ``direction`` (default 0: the tip stays on
        its line).

    Returns
    -------
    ndarray (4, 4)
        px^2, px^2/s, px^2/s^2 blocks (or mm^2, mm^2/s, mm^2/s^2).
    """
    dt = float(dt)
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError("dt must be a positive number (s)")
    s2 = float(accel_std) ** 2
    if not (s2 >= 0 and math.isfinite(s2)):
        raise ValueError("accel_std must be a finite number >= 0")
    if model == "discrete":
        q = np.array([[dt ** 4 / 4, dt ** 3 / 2], [dt ** 3 / 2, dt ** 2]])
    elif model == "continuous":
        q = dt * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
    else:
        raise ValueError("model must be 'discrete' or 'continuous'")
    if direction is None:
        if across_std is not None:
            raise ValueError("across_std needs a direction")
        A = s2 * np.eye(2)
    else:
        u = _unit(direction)
        n = np.array([-u[1], u[0]])
        c2 = 0.0 if across_std is None else float(across_std) ** 2
        if not (c2 >= 0 and math.isfinite(c2)):
            raise ValueError("across_std must be a finite number >= 0")
        A = s2 * np.outer(u, u) + c2 * np.outer(n, n)
    # state order [x, y, vx, vy]: Q = kron(q, A) (position block q[0,0] A, cross q[0,1] A, ...)
    return np.kron(q, A)


def _as_cov2(r) -> np.ndarray:
    a = np.asarray(r, dtype=float)
    if a.ndim == 0:
        if not (a > 0 and np.isfinite(a)):
            raise ValueError("measurement noise must be a positive number (px)")
        return float(a) ** 2 * np.eye(2)
    if a.shape != (2, 2) or not np.all(np.isfinite(a)):
        raise ValueError("R must be a scalar std (px) or a finite 2 x 2 covariance (px^2)")
    if not np.allclose(a, a.T) or np.any(np.linalg.eigvalsh(a) <= 0):
        raise ValueError("R must be symmetric positive definite")
    return a.copy()


class KalmanTip:
    """Constant-velocity Kalman filter of the tip position (eq. 34), filterpy attribute names.

    Parameters
    ----------
    dt : float
        Frame interval (s); ``F`` uses it.
    Q : (4, 4) array_like
        Process noise covariance.
    R : (2, 2) array_like or float
        Measurement noise covariance (px^2, or mm^2), or its standard deviation.
    x0 : (4,) or (2,) array_like or None
        Initial state ``[x, y, vx, vy]`` (a 2-vector: position, zero
        velocity). None: initialise from the first measurement.
    P0 : (4, 4) array_like or None
        Initial covariance; default ``diag(R, v0^2, v0^2)``.
    init_velocity_std : float
        ``v0`` (px/s) of the default P0.
    gate_chi2 : float or None
        Gate on ``d2 = y' S^-1 y`` (default 9.21: 99 % for 2 dof); None: no gating.
    reinit_after : int or None
        Re-acquire after this many consecutive, mutually consistent gated
        measurements (module docstring); None: never.
    gate_min, gate_max : float or None
        Bounds of the gate in the filter's length unit (module docstring):
        innovations up to ``gate_min`` always pass the chi-square test,
        innovations beyond ``gate_max`` are always rejected.
    init_velocity_across_std : float or None
        With a direction (:meth:`set_direction`): the velocity std across the
        shaft at the first measurement (default ``init_velocity_std``).

    Attributes
    ----------
    x : ndarray (4,)
        State ``[x, y, vx, vy]`` (px, px/s).
    P : ndarray (4, 4)
    F, H, Q, R : ndarray
    x_prior, P_prior, x_post, P_post : ndarray
        After the last predict / update.
    y : ndarray (2,) or None
        Last innovation ``z - H x_prior`` (px), also for a gated measurement.
    S : ndarray (2, 2) or None
        Last innovation covariance ``H P H' + R``.
    K : ndarray (4, 2) or None
        Last gain (zeros when the measurement was missed or gated).
    mahalanobis : float or None
        ``sqrt(y' S^-1 y)`` of the last measurement.
    log_likelihood : float or None
        ``ln N(y; 0, S)`` of the last measurement.
    gated : bool
        The last measurement was rejected by the gate.
    gate_reason : str
        Why (``''`` when it was not).
    missed : bool
        The last update had no usable measurement (None or gated).
    initialized : bool
    reinitialized : bool
        The last update re-acquired the target (``reinit_after``).
    n_consecutive_gated : int
    direction : ndarray (2,) or None
        Unit shaft direction of the model (:meth:`set_direction`).
    """

    def __init__(self, dt: float, Q, R, *, x0=None, P0=None, init_velocity_std: float = 1000.0,
                 gate_chi2: float | None = CHI2_2DOF[0.99], reinit_after: int | None = None,
                 gate_min: float | None = None, gate_max: float | None = None,
                 init_velocity_across_std: float | None = None):
        dt = float(dt)
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError("dt must be a positive number (s)")
        self.dt = dt
        self.F = np.array([[1.0, 0, dt, 0], [0, 1.0, 0, dt], [0, 0, 1.0, 0], [0, 0, 0, 1.0]])
        self.H = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
        self.Q = np.array(Q, dtype=float)
        if self.Q.shape != (4, 4) or not np.all(np.isfinite(self.Q)):
            raise ValueError("Q must be a finite 4 x 4 matrix")
        self.R = _as_cov2(R)
        if gate_chi2 is not None and not gate_chi2 > 0:
            raise ValueError("gate_chi2 must be positive or None")
        self.gate_chi2 = gate_chi2
        for name, v in (("gate_min", gate_min), ("gate_max", gate_max)):
            if v is not None and not (float(v) > 0 and math.isfinite(float(v))):
                raise ValueError(f"{name} must be a positive number or None")
        if gate_min is not None and gate_max is not None and float(gate_min) > float(gate_max):
            raise ValueError("gate_min must not exceed gate_max")
        self.gate_min = None if gate_min is None else float(gate_min)
        self.gate_max = None if gate_max is None else float(gate_max)
        self.reinit_after = None if reinit_after is None else int(reinit_after)
        if self.reinit_after is not None and self.reinit_after < 1:
            raise ValueError("reinit_after must be an integer >= 1 or None")
        self.init_velocity_std = float(init_velocity_std)
        self.init_velocity_across_std = (None if init_velocity_across_std is None
                                         else float(init_velocity_across_std))
        self._P0 = None if P0 is None else np.array(P0, dtype=float)
        if self._P0 is not None and self._P0.shape != (4, 4):
            raise ValueError("P0 must be 4 x 4")
        self.direction = None
        self._q_params = None          # (accel_std, across_std, model) when built by constant_velocity
        self.x = np.zeros(4)
        self.P = np.eye(4)
        self.initialized = False
        if x0 is not None:
            x0 = np.asarray(x0, dtype=float).ravel()
            if x0.shape not in ((2,), (4,)) or not np.all(np.isfinite(x0)):
                raise ValueError("x0 must be a finite [x, y] or [x, y, vx, vy]")
            self._initialize(x0)
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()
        self.x_post, self.P_post = self.x.copy(), self.P.copy()
        self.y = self.S = self.K = None
        self.mahalanobis = self.log_likelihood = None
        self.gated = False
        self.gate_reason = ""
        self.missed = False
        self.n_consecutive_gated = 0
        self.reinitialized = False
        self._gated_z: list[np.ndarray] = []

    # ------------------------------------------------------------------ constructors
    @classmethod
    def constant_velocity(cls, dt: float, process_noise: float = 3000.0,
                          measurement_noise_px=4.0, *, x0=None, q_model: str = "discrete",
                          direction=None, across_noise: float | None = None,
                          P0=None, init_velocity_std: float = 1000.0,
                          init_velocity_across_std: float | None = None,
                          gate_chi2: float | None = CHI2_2DOF[0.99],
                          reinit_after: int | None = None, gate_min: float | None = None,
                          gate_max: float | None = None) -> KalmanTip:
        """Filter from physical parameters.

        Parameters
        ----------
        dt : float
            Frame interval (s), e.g. ``1 / fps``.
        process_noise : float
            Acceleration standard deviation ``sigma_a`` (px/s^2, or mm/s^2) of
            the white-noise-acceleration Q (module docstring); along
            ``direction`` when one is given.
        measurement_noise_px : float or (2, 2) array_like
            Localizer noise: std (``R = sigma^2 I``) or covariance.
        x0 : array_like or None
            Initial state; None: from the first measurement.
        q_model : {"discrete", "continuous"}
        direction : (2,) array_like or None
            Shaft direction of a constant-velocity model along the shaft
            (:meth:`set_direction`); None: isotropic.
        across_noise : float or None
            Acceleration std across the shaft (default 0).
        P0, init_velocity_std, init_velocity_across_std, gate_chi2, reinit_after, gate_min, gate_max
            As for :class:`KalmanTip`.
        """
        kf = cls(dt, white_noise_accel_q(dt, process_noise, q_model), measurement_noise_px,
                 x0=None, P0=P0, init_velocity_std=init_velocity_std, gate_chi2=gate_chi2,
                 reinit_after=reinit_after, gate_min=gate_min, gate_max=gate_max,
                 init_velocity_across_std=init_velocity_across_std)
        kf._q_params = (float(process_noise), None if across_noise is None else float(across_noise),
                        q_model)
        if direction is not None:
            kf.set_direction(direction)
        if x0 is not None:
            x0 = np.asarray(x0, dtype=float).ravel()
            if x0.shape not in ((2,), (4,)) or not np.all(np.isfinite(x0)):
                raise ValueError("x0 must be a finite [x, y] or [x, y, vx, vy]")
            kf._initialize(x0)
            kf.x_prior, kf.P_prior = kf.x.copy(), kf.P.copy()
            kf.x_post, kf.P_post = kf.x.copy(), kf.P.copy()
        return kf

    # ------------------------------------------------------------------ the shaft direction
    def set_direction(self, direction) -> None:
        """Orient the model along the unit shaft direction ``u`` (module docstring).

        ``Q`` is rebuilt with the acceleration along ``u`` (when the filter was
        made by :meth:`constant_velocity`); an initialised filter's velocity is
        projected onto ``u`` and its covariance across ``u`` replaced by
        ``init_velocity_across_std^2`` (``P`` stays symmetric positive
        semi-definite: ``P' = T P T' + c^2 n n'`` on the velocity block, with
        ``T = blockdiag(I, u u')``).
        """
        u = _unit(direction)
        self.direction = u
        if self._q_params is not None:
            a, c, model = self._q_params
            self.Q = white_noise_accel_q(self.dt, a, model, direction=u, across_std=c)
        if self.initialized:
            T = np.eye(4)
            T[2:, 2:] = np.outer(u, u)
            self.x = T @ self.x
            self.P = T @ self.P @ T.T
            n = np.array([-u[1], u[0]])
            c = self.init_velocity_across_std
            c = self.init_velocity_std if c is None else c
            self.P[2:, 2:] += c ** 2 * np.outer(n, n)
            self.P = 0.5 * (self.P + self.P.T)

    # ------------------------------------------------------------------ helpers
    def _velocity_cov(self) -> np.ndarray:
        v2 = self.init_velocity_std ** 2
        if self.direction is None:
            return v2 * np.eye(2)
        u = self.direction
        n = np.array([-u[1], u[0]])
        c = self.init_velocity_across_std
        c2 = v2 if c is None else c ** 2
        return v2 * np.outer(u, u) + c2 * np.outer(n, n)

    def _initialize(self, z, velocity=None, velocity_cov=None):
        z = np.asarray(z, dtype=float)
        if z.shape == (4,):
            self.x = z.copy()
        else:
            v = np.zeros(2) if velocity is None else np.asarray(velocity, dtype=float)
            self.x = np.array([z[0], z[1], v[0], v[1]])
        if self._P0 is not None:
            self.P = self._P0.copy()
        else:
            self.P = np.zeros((4, 4))
            self.P[:2, :2] = self.R
            self.P[2:, 2:] = self._velocity_cov() if velocity_cov is None else velocity_cov
        if self.direction is not None and velocity is not None:
            u = self.direction
            self.x[2:] = u * float(self.x[2:] @ u)
        self.initialized = True

    @staticmethod
    def _check_z(z) -> np.ndarray:
        a = np.asarray(z, dtype=float)
        if a.shape == (2, 1):
            a = a[:, 0]
        if a.shape != (2,):
            raise ValueError(f"z must be a measured tip [x, y] (shape (2,)), got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"z must be finite, got {a.tolist()}")
        return a

    @property
    def position(self) -> np.ndarray:
        """Filtered tip ``[x, y]`` (px)."""
        return self.x[:2].copy()

    @property
    def velocity(self) -> np.ndarray:
        """Filtered tip velocity ``[vx, vy]`` (px/s)."""
        return self.x[2:].copy()

    def innovation_cov(self) -> np.ndarray:
        """``S = H P H' + R`` for the current (predicted) state."""
        return self.H @ self.P @ self.H.T + self.R

    def gate_radius(self) -> float:
        """Largest innovation the gate accepts in the worst direction (px, or mm).

        ``sqrt(gate_chi2 * lambda_max(S))`` (S of the current prediction),
        raised to ``gate_min`` and capped at ``gate_max``; ``inf`` without any
        gate.
        """
        r = math.inf
        if self.gate_chi2 is not None:
            lam = float(np.linalg.eigvalsh(self.innovation_cov())[-1])
            r = math.sqrt(self.gate_chi2 * max(lam, 0.0))
            if self.gate_min is not None:
                r = max(r, self.gate_min)
        if self.gate_max is not None:
            r = min(r, self.gate_max)
        return r

    # ------------------------------------------------------------------ predict / update
    def set_dt(self, dt: float) -> None:
        """Change the frame interval (s): ``F`` and, for a :meth:`constant_velocity` filter, ``Q``."""
        dt = float(dt)
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError("dt must be a positive number (s)")
        if dt == self.dt:
            return
        if self._q_params is None:
            raise ValueError("dt can only change for a filter made by constant_velocity() "
                             "(its Q is rebuilt from the acceleration std)")
        self.dt = dt
        self.F[0, 2] = self.F[1, 3] = dt
        a, c, model = self._q_params
        self.Q = white_noise_accel_q(dt, a, model, direction=self.direction,
                                     across_std=c if self.direction is not None else None)

    def predict(self, dt: float | None = None) -> np.ndarray:
        """Time update: ``x = F x``, ``P = F P F' + Q``. No-op before initialisation.

        ``dt`` (s): the interval since the last frame when it differs from the
        filter's (frame times of a DICOM cine; :meth:`set_dt`).
        Returns the predicted state (a copy).
        """
        if dt is not None:
            self.set_dt(dt)
        if self.initialized:
            self.x = self.F @ self.x
            self.P = self.F @ self.P @ self.F.T + self.Q
            self.P = 0.5 * (self.P + self.P.T)
        self.x_prior, self.P_prior = self.x.copy(), self.P.copy()
        return self.x.copy()

    def _gate(self, y, d2) -> str:
        """Why the innovation ``y`` (squared Mahalanobis ``d2``) is rejected ('' if it is not)."""
        dist = float(math.hypot(*y))
        if self.gate_max is not None and dist > self.gate_max:
            return f"innovation {dist:.3g} > gate_max {self.gate_max:.3g}"
        if self.gate_chi2 is not None and d2 > self.gate_chi2:
            if self.gate_min is not None and dist <= self.gate_min:
                return ""
            return f"Mahalanobis d2 {d2:.3g} > {self.gate_chi2:.3g} (innovation {dist:.3g})"
        return ""

    def update(self, z=None) -> bool:
        """Measurement update with the measured tip ``z = [x, y]`` (px), or None for a missed frame.

        Returns
        -------
        bool
            True if the measurement was used (False: missed, gated out).

        Raises
        ------
        ValueError
            ``z`` of the wrong shape or not finite.
        """
        self.reinitialized = False
        self.K = None
        self.gate_reason = ""
        if z is None:
            self.y = self.S = None
            self.mahalanobis = self.log_likelihood = None
            self.gated = False
            self.missed = True
            self.x_post, self.P_post = self.x.copy(), self.P.copy()
            return False
        z = self._check_z(z)
        if not self.initialized:
            self._initialize(z)
            self.y = np.zeros(2)
            self.S = self.R.copy()
            self.mahalanobis = 0.0
            self.log_likelihood = self._loglik(0.0, self.S)
            self.gated = self.missed = False
            self.n_consecutive_gated = 0
            self._gated_z = []
            self.x_post, self.P_post = self.x.copy(), self.P.copy()
            self.x_prior, self.P_prior = self.x.copy(), self.P.copy()
            return True
        H, P, R = self.H, self.P, self.R
        y = z - H @ self.x
        S = H @ P @ H.T + R
        Si = np.linalg.inv(S)
        d2 = float(y @ Si @ y)
        self.y, self.S = y, S
        self.mahalanobis = math.sqrt(max(d2, 0.0))
        self.log_likelihood = self._loglik(d2, S)
        reason = self._gate(y, d2)
        if reason:
            if not self._consistent_with_last_gated(z):
                self._gated_z = []
            self._gated_z.append(z)
            self.n_consecutive_gated = len(self._gated_z)
            if self.reinit_after is not None and self.n_consecutive_gated >= self.reinit_after:
                self._reacquire()
                self.x_post, self.P_post = self.x.copy(), self.P.copy()
                return True
            self.gated = self.missed = True
            self.gate_reason = reason
            self.K = np.zeros((4, 2))
            self.x_post, self.P_post = self.x.copy(), self.P.copy()
            return False
        K = P @ H.T @ Si
        self.K = K
        self.x = self.x + K @ y
        self.P = (np.eye(4) - K @ H) @ P
        self.P = 0.5 * (self.P + self.P.T)
        self.gated = self.missed = False
        self.n_consecutive_gated = 0
        self._gated_z = []
        self.x_post, self.P_post = self.x.copy(), self.P.copy()
        return True

    def _reacquire(self) -> None:
        self.reacquire(self._gated_z)

    def reacquire(self, zs) -> None:
        """Re-initialise on a run of measurements ``zs`` (oldest first, one per frame).

        The state becomes the last one, with the velocity of the last two
        (``(z[-1] - z[-2]) / dt``, along the direction when there is one) and
        its covariance ``2 R / dt^2``; one measurement: zero velocity and the
        default covariance. ``reinitialized`` is set.
        """
        zs = [self._check_z(z) for z in zs]
        if not zs:
            raise ValueError("reacquire needs at least one measurement")
        if len(zs) >= 2:
            v = (zs[-1] - zs[-2]) / self.dt
            vcov = 2.0 * self.R / self.dt ** 2
            if self.direction is not None:
                u = self.direction
                n = np.array([-u[1], u[0]])
                c = self.init_velocity_across_std
                c2 = self.init_velocity_std ** 2 if c is None else c ** 2
                vcov = float(u @ vcov @ u) * np.outer(u, u) + c2 * np.outer(n, n)
            self._initialize(zs[-1], velocity=v, velocity_cov=vcov)
        else:
            self._initialize(zs[-1])
        self.n_consecutive_gated = 0
        self._gated_z = []
        self.reinitialized = True
        self.gated = self.missed = False

    def step(self, z=None) -> bool:
        """``predict()`` then ``update(z)``; returns whether ``z`` was used."""
        self.predict()
        return self.update(z)

    def _consistent_with_last_gated(self, z) -> bool:
        if not self._gated_z:
            return True
        d = z - self._gated_z[-1]
        if self.gate_max is not None:
            # one frame of motion plus the noise of two measurements
            return float(math.hypot(*d)) <= self.gate_max
        # two measurements of nearly the same point: difference covariance 2R
        # (plus the motion over one frame, absorbed by the chi-square gate's margin)
        gate = self.gate_chi2 if self.gate_chi2 is not None else CHI2_2DOF[0.99]
        return float(d @ np.linalg.solve(2.0 * self.R, d)) <= gate

    @staticmethod
    def _loglik(d2, S):
        sign, logdet = np.linalg.slogdet(2.0 * math.pi * S)
        return float(-0.5 * (d2 + logdet)) if sign > 0 else -math.inf

    def __repr__(self) -> str:  # pragma: no cover - cosmetic
        return (f"KalmanTip(dt={self.dt}, x={np.round(self.x, 3).tolist()}, "
                f"initialized={self.initialized})")


#: Alias.
ConstantVelocityKalman = KalmanTip
