"""Tests for needleloc.ransac."""

import numpy as np
import pytest

from needleloc import ransac


def _line_points(angle_deg, n, noise, rng, p0=(100.0, 50.0), length=300.0):
    a = np.deg2rad(angle_deg)
    s = rng.uniform(0, length, n)
    d = np.array([np.cos(a), np.sin(a)])
    nrm = np.array([-d[1], d[0]])
    return np.asarray(p0) + s[:, None] * d + rng.normal(0, noise, n)[:, None] * nrm


def test_line_angle_and_direction():
    assert ransac.line_angle_deg([1, 1]) == pytest.approx(45)
    assert ransac.line_angle_deg([-1, 1]) == pytest.approx(135)
    assert ransac.line_angle_deg([-1, -1]) == pytest.approx(45)
    np.testing.assert_allclose(ransac.canonical_direction([1, -1]), [-2 ** -0.5, 2 ** -0.5])
    np.testing.assert_allclose(ransac.canonical_direction([-3, 0]), [1, 0])


def test_tls_exact_line():
    pts = np.array([[0, 0], [1, 2], [2, 4], [3, 6]], dtype=float)
    c, d = ransac.tls_line(pts)
    np.testing.assert_allclose(c, [1.5, 3])
    np.testing.assert_allclose(d, np.array([1, 2]) / np.sqrt(5))


@pytest.mark.parametrize("angle", [5.0, 32.43, 60.0, 140.44, 175.0])
def test_fit_with_outliers(angle):
    rng = np.random.default_rng(1)
    line = _line_points(angle, 300, 1.0, rng)
    outliers = rng.uniform([0, 0], [640, 480], (400, 2))  # 57 % outliers
    pts = np.vstack([line, outliers])
    fit = ransac.ransac_line(pts, threshold_px=3.0, max_trials=300, rng=0)
    assert fit is not None
    err = abs((fit.angle_deg - angle + 90) % 180 - 90)
    assert err < 0.5
    # most line points are inliers, few outliers are
    assert fit.inliers[:300].mean() > 0.9
    assert fit.inliers[300:].mean() < 0.05
    assert fit.direction[1] > 0
    assert fit.rms_px == pytest.approx(1.0, rel=0.3)
    # endpoints span at least the sampled length (outliers on the line's extension
    # beyond the segment are inliers too)
    e = fit.endpoints()
    assert np.hypot(*(e[1] - e[0])) > 290
    clean = ransac.ransac_line(line, threshold_px=3.0, rng=0)
    e = clean.endpoints()
    assert np.hypot(*(e[1] - e[0])) == pytest.approx(300, rel=0.02)
    assert e[0][1] < e[1][1]


def test_seeded_and_prior():
    rng = np.random.default_rng(2)
    a = _line_points(30, 200, 0.5, rng)
    b = _line_points(150, 260, 0.5, rng, p0=(500, 40))  # a stronger competing line
    pts = np.vstack([a, b])
    f1 = ransac.ransac_line(pts, rng=7)
    f2 = ransac.ransac_line(pts, rng=7)
    assert f1.n_inliers == f2.n_inliers and np.array_equal(f1.inliers, f2.inliers)
    assert f1.angle_deg == pytest.approx(150, abs=0.5)
    # with an angle prior the weaker line is found
    f3 = ransac.ransac_line(pts, rng=7, angle_prior_deg=28, angle_tol_deg=10)
    assert f3.angle_deg == pytest.approx(30, abs=0.5)


def test_too_few_points_gives_none():
    assert ransac.ransac_line(np.zeros((3, 2)), min_inliers=10) is None
    rng = np.random.default_rng(3)
    scatter = rng.uniform(0, 500, (50, 2))
    assert ransac.ransac_line(scatter, threshold_px=0.5, min_inliers=20, rng=0) is None
    with pytest.raises(ValueError):
        ransac.ransac_line(np.zeros((5, 3)))


def _band(seed, angle_deg=20.0, length=300.0, width=8.0, n=1500):
    """Points filling a straight band (a binarized shaft) ``width`` px wide."""
    r = np.random.default_rng(seed)
    a = np.radians(angle_deg)
    u = np.array([np.cos(a), np.sin(a)])
    nrm = np.array([-u[1], u[0]])
    s = r.uniform(0.0, length, n)
    t = r.uniform(-width / 2, width / 2, n)
    return np.array([100.0, 100.0]) + s[:, None] * u + t[:, None] * nrm


def test_the_wide_refit_fits_the_band_not_a_slice_of_it():
    # an inlier distance of 2 px in an 8 px band: the inliers are a slice that can lie tilted
    # inside it (the source's fit, up to 0.8 deg here); the band's own axis is at 20 deg
    narrow, wide = [], []
    for seed in range(12):
        p = _band(seed)
        f0 = ransac.ransac_line(p, threshold_px=2.0, rng=seed)
        f1 = ransac.ransac_line(p, threshold_px=2.0, rng=seed, refit_threshold_px=4.0)
        narrow.append(abs((f0.angle_deg - 20.0 + 90.0) % 180.0 - 90.0))
        wide.append(abs((f1.angle_deg - 20.0 + 90.0) % 180.0 - 90.0))
        # the inliers are still those within the inlier distance of the final line
        d = np.abs(f1.distance(p))
        assert np.array_equal(f1.inliers, d <= 2.0) and f1.n_inliers == int((d <= 2.0).sum())
    assert max(wide) < 0.15 and np.mean(wide) < 0.5 * np.mean(narrow)


def test_no_wider_refit_distance_is_the_sources_fit():
    p = _band(0)
    f0 = ransac.ransac_line(p, threshold_px=2.0, rng=0, min_inliers=10)
    # no wider distance than the inlier distance: the source's fit, unchanged
    f1 = ransac.ransac_line(p, threshold_px=2.0, rng=0, min_inliers=10, refit_threshold_px=2.0)
    assert np.allclose(f0.point, f1.point) and np.allclose(f0.direction, f1.direction)
