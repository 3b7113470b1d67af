"""Tests for needleloc.kalman: the constant-velocity tip filter of eq. (34).

References are independent: ``cv2.KalmanFilter`` (OpenCV's implementation of
the same equations, in float64), ``scipy.stats`` for the chi-square gate and
the Gaussian log-likelihood, and hand-computed matrices.
"""

import math

import cv2
import numpy as np
import pytest
from scipy import stats

from needleloc.kalman import CHI2_2DOF, ConstantVelocityKalman, KalmanTip, white_noise_accel_q

DT = 1 / 30


# ----------------------------------------------------------------------------- matrices
def test_model_matrices_eq34():
    kf = KalmanTip.constant_velocity(0.2, process_noise=10.0, measurement_noise_px=3.0)
    np.testing.assert_array_equal(kf.F, [[1, 0, 0.2, 0], [0, 1, 0, 0.2], [0, 0, 1, 0], [0, 0, 0, 1]])
    # errata E9: H is 2 x 4, not the printed column
    assert kf.H.shape == (2, 4)
    np.testing.assert_array_equal(kf.H, [[1, 0, 0, 0], [0, 1, 0, 0]])
    np.testing.assert_array_equal(kf.R, 9.0 * np.eye(2))
    assert kf.x.shape == (4,) and kf.P.shape == (4, 4)
    assert ConstantVelocityKalman is KalmanTip


def test_white_noise_q_by_hand():
    # discrete (piecewise-constant) acceleration: s^2 [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]
    q = white_noise_accel_q(0.1, 2.0, "discrete")
    assert q[0, 0] == pytest.approx(4 * 1e-4 / 4)
    assert q[0, 2] == pytest.approx(4 * 1e-3 / 2)
    assert q[2, 2] == pytest.approx(4 * 1e-2)
    assert q[1, 1] == q[0, 0] and q[1, 3] == q[0, 2] and q[3, 3] == q[2, 2]
    assert q[0, 1] == 0 and q[0, 3] == 0 and q[2, 3] == 0   # x and y independent
    np.testing.assert_array_equal(q, q.T)
    # continuous white noise of PSD q = s^2 dt: q [[dt^3/3, dt^2/2], [dt^2/2, dt]]
    c = white_noise_accel_q(0.1, 2.0, "continuous")
    qc = 4 * 0.1
    assert c[0, 0] == pytest.approx(qc * 1e-3 / 3)
    assert c[0, 2] == pytest.approx(qc * 1e-2 / 2)
    assert c[2, 2] == pytest.approx(qc * 0.1)
    assert c[2, 2] == pytest.approx(q[2, 2])      # same velocity variance per step
    assert np.all(np.linalg.eigvalsh(c) > 0)      # continuous Q is positive definite
    with pytest.raises(ValueError):
        white_noise_accel_q(0.1, 2.0, "brownian")
    with pytest.raises(ValueError):
        white_noise_accel_q(0.0, 2.0)


def test_gate_constant_is_chi2_quantile():
    for p, v in CHI2_2DOF.items():
        assert v == pytest.approx(stats.chi2.ppf(p, 2), abs=1e-3)
    assert KalmanTip(DT, np.eye(4), 1.0).gate_chi2 == CHI2_2DOF[0.99]


# ----------------------------------------------------------------------------- vs OpenCV
def _cv_filter(kf, x0, P0):
    cvk = cv2.KalmanFilter(4, 2, 0, cv2.CV_64F)
    cvk.transitionMatrix = kf.F.copy()
    cvk.measurementMatrix = kf.H.copy()
    cvk.processNoiseCov = kf.Q.copy()
    cvk.measurementNoiseCov = kf.R.copy()
    cvk.errorCovPost = P0.copy()
    cvk.statePost = x0.reshape(4, 1).copy()
    return cvk


@pytest.mark.parametrize("q_model", ["discrete", "continuous"])
def test_equals_opencv_kalman_step_by_step(q_model):
    x0 = np.array([100.0, 50.0, 120.0, 80.0])
    P0 = np.diag([16.0, 16.0, 900.0, 900.0])
    R = np.array([[9.0, 2.0], [2.0, 4.0]])
    kf = KalmanTip(DT, white_noise_accel_q(DT, 300.0, q_model), R, x0=x0, P0=P0, gate_chi2=None)
    cvk = _cv_filter(kf, x0, P0)
    rng = np.random.default_rng(3)
    missed = {5, 6, 7, 15}
    for k in range(25):
        truth = x0[:2] + x0[2:] * DT * (k + 1)
        z = truth + rng.normal(0, 3, 2)
        xp = kf.predict()
        cp = cvk.predict().ravel()
        np.testing.assert_allclose(xp, cp, rtol=1e-9, atol=1e-6)
        np.testing.assert_allclose(kf.P, cvk.errorCovPre, rtol=1e-9, atol=1e-6)
        if k in missed:          # missed frame: OpenCV's predict only
            assert kf.update(None) is False
            np.testing.assert_allclose(kf.x, cp, atol=1e-9)
            continue
        assert kf.update(z) is True
        cc = cvk.correct(z.reshape(2, 1)).ravel()
        np.testing.assert_allclose(kf.x, cc, rtol=1e-9, atol=1e-6)
        np.testing.assert_allclose(kf.P, cvk.errorCovPost, rtol=1e-9, atol=1e-6)
        np.testing.assert_allclose(kf.K, cvk.gain, rtol=1e-9, atol=1e-9)


# ----------------------------------------------------------------------------- initialisation
def test_initialise_from_first_measurement():
    kf = KalmanTip.constant_velocity(DT, 100.0, 2.0, init_velocity_std=500.0)
    assert not kf.initialized
    kf.predict()                           # no-op before the first measurement
    np.testing.assert_array_equal(kf.x, np.zeros(4))
    assert kf.update([10.0, 20.0]) is True
    assert kf.initialized
    np.testing.assert_array_equal(kf.x, [10.0, 20.0, 0.0, 0.0])
    np.testing.assert_array_equal(kf.P, np.diag([4.0, 4.0, 500.0 ** 2, 500.0 ** 2]))
    assert kf.gated is False and kf.missed is False
    # a missed frame before any measurement keeps it uninitialised
    kf2 = KalmanTip.constant_velocity(DT)
    kf2.predict()
    assert kf2.update(None) is False and not kf2.initialized


def test_x0_given_and_two_vector():
    kf = KalmanTip.constant_velocity(DT, x0=[5.0, 6.0])
    assert kf.initialized
    np.testing.assert_array_equal(kf.x, [5, 6, 0, 0])
    kf = KalmanTip.constant_velocity(DT, x0=[5.0, 6.0, 30.0, 0.0])
    kf.predict()
    np.testing.assert_allclose(kf.x, [5 + 30 * DT, 6, 30, 0])


# ----------------------------------------------------------------------------- behaviour
def _cv_track(n=60, v=(240.0, 150.0), p0=(50.0, 40.0)):
    t = np.arange(n) * DT
    return np.array(p0) + np.outer(t, v)


def test_constant_velocity_noise_filtered_rms_below_raw():
    truth = _cv_track()
    rng = np.random.default_rng(0)
    z = truth + rng.normal(0, 4.0, truth.shape)
    kf = KalmanTip.constant_velocity(DT, process_noise=50.0, measurement_noise_px=4.0)
    est = []
    for zi in z:
        kf.step(zi)
        est.append(kf.position)
    est = np.array(est)
    raw = np.sqrt(np.mean(np.sum((z - truth) ** 2, 1)))
    filt = np.sqrt(np.mean(np.sum((est[10:] - truth[10:]) ** 2, 1)))
    assert filt < 0.6 * raw, (filt, raw)
    np.testing.assert_allclose(kf.velocity, [240, 150], atol=25)


def test_stop_converges_back():
    # 300 px/s, then an abrupt stop (the model's worst case)
    moving = _cv_track(30, v=(300.0, 0.0), p0=(0.0, 100.0))
    stop = np.repeat(moving[-1:], 40, axis=0)
    truth = np.vstack([moving, stop])
    kf = KalmanTip.constant_velocity(DT, process_noise=3000.0, measurement_noise_px=2.0)
    err = []
    for zi in truth:
        kf.step(zi)
        err.append(np.hypot(*(kf.position - zi)))
    assert max(err[30:36]) > 1.0          # it overshoots at the stop ...
    assert max(err[-10:]) < 0.2           # ... and converges back
    assert np.hypot(*kf.velocity) < 5.0


def test_dropouts_continue_along_velocity():
    truth = _cv_track(40)
    kf = KalmanTip.constant_velocity(DT, process_noise=10.0, measurement_noise_px=1.0)
    for zi in truth[:30]:
        kf.step(zi)
    x_last, P_last = kf.x.copy(), kf.P.copy()
    for k in range(1, 8):                   # 7 missed frames
        kf.predict()
        assert kf.update(None) is False and kf.missed and not kf.gated
        expect = np.linalg.matrix_power(kf.F, k) @ x_last
        np.testing.assert_allclose(kf.x, expect, atol=1e-9)
    np.testing.assert_allclose(kf.position, truth[36], atol=1.0)
    assert np.trace(kf.P[:2, :2]) > np.trace(P_last[:2, :2])   # uncertainty grows
    assert kf.y is None and kf.S is None


def test_outlier_gated_then_accepted_again():
    truth = _cv_track(30)
    kf = KalmanTip.constant_velocity(DT, process_noise=50.0, measurement_noise_px=2.0)
    for zi in truth[:20]:
        kf.step(zi)
    prior = kf.predict()
    bad = truth[20] + [60.0, -40.0]
    assert kf.update(bad) is False
    assert kf.gated and kf.missed
    np.testing.assert_allclose(kf.x, prior)              # only the prediction is kept
    np.testing.assert_allclose(kf.y, bad - prior[:2])
    S = kf.H @ kf.P_prior @ kf.H.T + kf.R
    np.testing.assert_allclose(kf.S, S)
    d2 = float(kf.y @ np.linalg.solve(S, kf.y))
    assert d2 > 9.21 and kf.mahalanobis == pytest.approx(math.sqrt(d2))
    assert kf.log_likelihood == pytest.approx(
        stats.multivariate_normal(mean=prior[:2], cov=S).logpdf(bad))
    # the next good measurement goes through
    kf.predict()
    assert kf.update(truth[21]) is True and not kf.gated
    assert kf.log_likelihood == pytest.approx(
        stats.multivariate_normal(mean=kf.x_prior[:2], cov=kf.S).logpdf(truth[21]))


def test_gate_disabled_accepts_outlier():
    kf = KalmanTip.constant_velocity(DT, 50.0, 2.0, gate_chi2=None)
    for zi in _cv_track(10):
        kf.step(zi)
    assert kf.step(kf.position + 200.0) is True and not kf.gated


def test_reinit_after_consistent_gated_measurements():
    # the target jumps 80 px and stays: three consistent gated measurements re-initialise
    kf = KalmanTip.constant_velocity(DT, 10.0, 2.0, reinit_after=3)
    for _ in range(15):
        kf.step([100.0, 100.0])
    results = [kf.step([180.0, 100.0]) for _ in range(3)]
    assert results == [False, False, True]
    assert kf.reinitialized
    np.testing.assert_array_equal(kf.x, [180.0, 100.0, 0.0, 0.0])
    # inconsistent outliers (each far from the previous) never re-initialise
    kf = KalmanTip.constant_velocity(DT, 10.0, 2.0, reinit_after=2)
    for _ in range(15):
        kf.step([100.0, 100.0])
    for z in ([200.0, 100.0], [100.0, 250.0], [0.0, 100.0], [100.0, -50.0]):
        assert kf.step(z) is False and kf.gated
    assert np.hypot(*(kf.position - [100, 100])) < 1.0


def test_deterministic():
    def run():
        kf = KalmanTip.constant_velocity(DT, 100.0, 3.0)
        out = []
        for zi in _cv_track(20) + np.sin(np.arange(20))[:, None]:
            kf.step(zi)
            out.append(kf.x.copy())
        return np.array(out)

    np.testing.assert_array_equal(run(), run())


# ----------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("z", [[1.0, 2.0, 3.0], [[1.0, 2.0], [3.0, 4.0]], [np.nan, 1.0],
                               [1.0, np.inf], 5.0, []])
def test_bad_measurement_raises(z):
    kf = KalmanTip.constant_velocity(DT, x0=[0.0, 0.0])
    kf.predict()
    with pytest.raises(ValueError):
        kf.update(z)


def test_column_measurement_accepted():
    kf = KalmanTip.constant_velocity(DT)
    kf.update(np.array([[3.0], [4.0]]))
    np.testing.assert_array_equal(kf.position, [3, 4])


@pytest.mark.parametrize("kw", [dict(dt=0.0), dict(dt=-1.0), dict(dt=np.nan)])
def test_bad_dt(kw):
    with pytest.raises(ValueError):
        KalmanTip.constant_velocity(**kw)


@pytest.mark.parametrize("R", [0.0, -1.0, np.nan, [[1.0, 2.0], [2.0, 1.0]], [[1.0, 0.0], [1.0, 1.0]],
                               np.eye(3)])
def test_bad_measurement_noise(R):
    with pytest.raises(ValueError):
        KalmanTip(DT, np.eye(4), R)


def test_bad_q_and_x0():
    with pytest.raises(ValueError):
        KalmanTip(DT, np.eye(3), 1.0)
    with pytest.raises(ValueError):
        KalmanTip(DT, np.eye(4), 1.0, x0=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError):
        KalmanTip(DT, np.eye(4), 1.0, gate_chi2=0.0)


# ----------------------------------------------------------------------------- along the shaft
def test_q_along_a_direction_by_hand():
    sa, sc, dt = 100.0, 20.0, 0.05
    blk = np.array([[dt ** 4 / 4, dt ** 3 / 2], [dt ** 3 / 2, dt ** 2]])   # per axis, discrete
    Q = white_noise_accel_q(dt, sa, direction=(1.0, 0.0), across_std=sc)
    idx_x, idx_y = np.ix_([0, 2], [0, 2]), np.ix_([1, 3], [1, 3])
    np.testing.assert_allclose(Q[idx_x], sa ** 2 * blk)
    np.testing.assert_allclose(Q[idx_y], sc ** 2 * blk)
    assert Q[0, 1] == 0 and Q[0, 3] == 0
    # rotated: Q = T Q0 T' with T the rotation by the shaft angle, on position and velocity
    a = math.radians(35.0)
    Rm = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    T = np.kron(np.eye(2), Rm)
    np.testing.assert_allclose(white_noise_accel_q(dt, sa, direction=(math.cos(a), math.sin(a)),
                                                   across_std=sc), T @ Q @ T.T, atol=1e-15)
    with pytest.raises(ValueError):
        white_noise_accel_q(dt, sa, across_std=1.0)          # across needs a direction
    with pytest.raises(ValueError):
        white_noise_accel_q(dt, sa, direction=(0.0, 0.0))


def test_set_direction_projects_the_velocity_and_coasts_on_the_line():
    kf = KalmanTip.constant_velocity(0.1, 50.0, 0.3, init_velocity_std=30.0,
                                     init_velocity_across_std=0.01)
    u = np.array([math.cos(math.radians(30)), math.sin(math.radians(30))])
    n = np.array([-u[1], u[0]])
    for k in range(6):                          # a tip moving 10 mm/s along u, 0.2 mm/s across
        kf.predict()
        kf.update(u * k + n * 0.02 * k)
    kf.set_direction(u)
    np.testing.assert_allclose(kf.velocity @ n, 0.0, atol=1e-12)       # no velocity across
    assert kf.P[2:, 2:] @ n @ n == pytest.approx(0.01 ** 2 + 0.0, abs=1e-9)
    p0, v = kf.position.copy(), kf.velocity.copy()
    for _ in range(3):                          # missed frames: straight on along u
        kf.predict()
        kf.update(None)
    np.testing.assert_allclose(kf.position, p0 + 3 * 0.1 * v, atol=1e-12)
    assert abs((kf.position - p0) @ n) < 1e-12
