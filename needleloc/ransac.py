"""RANSAC line fitting with a total-least-squares refit (thesis section 4.3.2).

Points are ``(x, y)`` px (x = column, y = row downward). A line is a point and
a unit direction; the direction is oriented downward (``dy > 0``, or
``dx > 0`` when horizontal), so :func:`line_angle_deg` gives the needle
angle ``atan2(dy, dx)`` in [0, 180).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from needleloc._scratch import buffer as _buffer

__all__ = ["LineFit", "ransac_line", "tls_line", "line_angle_deg", "canonical_direction"]


def canonical_direction(d) -> np.ndarray:
    """Unit vector of ``d`` pointing downward (``dy > 0``; ``dx > 0`` if ``dy == 0``)."""
    d = np.asarray(d, dtype=float)
    n = np.hypot(d[0], d[1])
    if n == 0:
        raise ValueError("zero direction")
    d = d / n
    if d[1] < 0 or (d[1] == 0 and d[0] < 0):
        d = -d
    return d


def line_angle_deg(direction) -> float:
    """Line angle ``atan2(dy, dx) mod 180`` (deg, in [0, 180)) of a direction vector."""
    d = np.asarray(direction, dtype=float)
    return float(np.degrees(np.arctan2(d[1], d[0])) % 180.0)


def tls_line(points_xy, weights=None):
    """Total-least-squares (PCA) line through points.

    Returns
    -------
    (point, direction) : centroid (2,) and unit principal direction (2,), downward.
    """
    p = np.asarray(points_xy, dtype=float)
    if weights is None:
        return _tls_xy(np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1]))
    else:
        w = np.asarray(weights, dtype=float)
        c = (p * w[:, None]).sum(0) / w.sum()
        q = p - c
        cov = (q * w[:, None]).T @ q
    evals, evecs = np.linalg.eigh(cov)
    return c, canonical_direction(evecs[:, np.argmax(evals)])


def _tls_xy(x, y):
    """:func:`tls_line` of the points ``(x[i], y[i])`` (contiguous 1-D arrays), no BLAS call."""
    cx, cy = float(x.mean()), float(y.mean())
    qx, qy = x - cx, y - cy
    sxy = float((qx * qy).sum())
    cov = np.array([[float((qx * qx).sum()), sxy], [sxy, float((qy * qy).sum())]])
    evals, evecs = np.linalg.eigh(cov)
    return np.array([cx, cy]), canonical_direction(evecs[:, np.argmax(evals)])


@dataclass(frozen=True)
class LineFit:
    """Result of :func:`ransac_line`.

    Attributes
    ----------
    point : ndarray (2,)
        Centroid of the inliers ``[x, y]`` px (on the line).
    direction : ndarray (2,)
        Unit direction, pointing downward.
    inliers : ndarray (n,) bool
        Inlier mask over the input points (perpendicular distance <= threshold).
    n_inliers : int
    angle_deg : float
        ``atan2(dy, dx) mod 180`` (deg).
    rms_px : float
        RMS perpendicular distance of the inliers to the refitted line (px).
    extent : (float, float)
        Min and max of the inliers' coordinate along ``direction`` from ``point`` (px).
    n_trials : int
        Hypotheses drawn.
    """

    point: np.ndarray
    direction: np.ndarray
    inliers: np.ndarray
    n_inliers: int
    angle_deg: float
    rms_px: float
    extent: tuple
    n_trials: int

    @property
    def normal(self) -> np.ndarray:
        """Unit normal ``(-dy, dx)``."""
        return np.array([-self.direction[1], self.direction[0]])

    def endpoints(self) -> np.ndarray:
        """The inliers' extreme points projected on the line, upper first.

        Returns ``[[x0, y0], [x1, y1]]`` px.
        """
        return np.vstack([self.point + self.extent[0] * self.direction,
                          self.point + self.extent[1] * self.direction])

    def distance(self, points_xy) -> np.ndarray:
        """Signed perpendicular distance (px) of points to the line (positive along ``normal``)."""
        q = np.asarray(points_xy, dtype=float) - self.point
        return q @ self.normal


def ransac_line(points_xy, *, threshold_px: float = 3.0, max_trials: int = 200,
                min_inliers: int = 10, rng=None, angle_prior_deg: float | None = None,
                angle_tol_deg: float = 90.0, max_points: int = 2000,
                refit_iterations: int = 2, refit_threshold_px: float | None = None,
                wide_refit_iterations: int = 3) -> LineFit | None:
    """Robust line fit: RANSAC on point pairs, then a TLS refit on the inliers.

    All hypotheses are scored at once (vectorised): each trial draws two
    distinct points, the candidate is the line through them, its score the
    number of points within ``threshold_px`` (ties: smaller summed residual,
    computed only for the tied trials; then the first trial).
    The best candidate's inliers are refitted by total least squares (PCA,
    :func:`tls_line`), the inliers recomputed on the refit and refitted again
    (``refit_iterations`` times). With ``refit_threshold_px`` the line is then
    refitted ``wide_refit_iterations`` more times on the points within that
    wider distance (a documented departure from the source: an inlier
    distance narrower than the binarized shaft makes the inliers a slice of
    it, which can lie tilted inside the band by up to its width over its
    length; the band's own axis does not), and the inliers are those within
    ``threshold_px`` of the final line.

    Parameters
    ----------
    points_xy : (n, 2) array_like
        ``(x, y)`` px.
    threshold_px : float
        Inlier distance (px).
    max_trials : int
        Number of hypotheses.
    min_inliers : int
        Fewer inliers than this: no line (returns None).
    rng : None, int or Generator
        ``np.random.default_rng(rng)``; pass an int for reproducible fits.
    angle_prior_deg, angle_tol_deg : float
        If a prior is given, hypotheses whose angle differs from it by more than
        ``angle_tol_deg`` (modulo 180) are discarded.
    max_points : int
        Hypotheses are scored on a random subset of at most this many points
        (the refit uses all of them).
    refit_iterations : int
    refit_threshold_px : float or None
        Distance (px) of the points of the final refits; None: no wide refit
        (the source's fit).
    wide_refit_iterations : int

    Returns
    -------
    LineFit or None
    """
    p = np.asarray(points_xy, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError("points_xy must have shape (n, 2)")
    n = len(p)
    if n < max(2, min_inliers):
        return None
    rng = np.random.default_rng(rng)
    sub = p if n <= max_points else p[rng.choice(n, max_points, replace=False)]
    m = len(sub)
    i = rng.integers(0, m, max_trials)
    j = (i + rng.integers(1, m, max_trials)) % m            # j != i
    d = sub[j] - sub[i]
    norm = np.hypot(d[:, 0], d[:, 1])
    ok = norm > 1e-9
    if angle_prior_deg is not None:
        ang = np.degrees(np.arctan2(d[:, 1], d[:, 0])) % 180.0
        diff = np.abs((ang - angle_prior_deg + 90.0) % 180.0 - 90.0)
        ok &= diff <= angle_tol_deg
    if not ok.any():
        return None
    i, d, norm = i[ok], d[ok], norm[ok]
    nrm = np.stack([-d[:, 1], d[:, 0]], axis=1) / norm[:, None]
    # distances of all (subset) points to all candidates, (trials, m), computed elementwise
    # in reused scratch buffers: no BLAS call (a multi-threaded BLAS stalls for milliseconds
    # on a busy machine) and no fresh 200 x 2000 float64 temporaries per call
    c0 = (sub[i] * nrm).sum(1)
    t = len(i)
    sx, sy = np.ascontiguousarray(sub[:, 0]), np.ascontiguousarray(sub[:, 1])
    dist = _buffer("ransac_dist", (t, m), np.float64)
    tmp = _buffer("ransac_tmp", (t, m), np.float64)
    np.multiply(nrm[:, :1], sx, out=dist)
    np.multiply(nrm[:, 1:], sy, out=tmp)
    dist += tmp
    dist -= c0[:, None]
    np.abs(dist, out=dist)
    inl = _buffer("ransac_inl", (t, m), np.bool_)
    np.less_equal(dist, threshold_px, out=inl)
    counts = inl.view(np.uint8).sum(axis=1, dtype=np.int64)
    # most inliers; ties: smallest summed residual, then the first trial
    top = np.flatnonzero(counts == counts.max())
    if len(top) > 1:
        resid = np.where(inl[top], dist[top], 0.0).sum(1)
        best = int(top[np.argmin(resid)])
    else:
        best = int(top[0])
    if counts[best] < 2:
        return None
    # refit on all points
    px, py = np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1])

    def inliers(point, direction, dist=threshold_px):
        nx_, ny_ = -direction[1], direction[0]
        return np.abs(px * nx_ + py * ny_ - (point[0] * nx_ + point[1] * ny_)) <= dist

    point = sub[i[best]]
    direction = canonical_direction(d[best])
    mask = inliers(point, direction)
    for _ in range(max(1, refit_iterations)):
        if np.count_nonzero(mask) < 2:
            break
        point, direction = _tls_xy(px[mask], py[mask])
        mask = inliers(point, direction)
    if refit_threshold_px is not None and refit_threshold_px > threshold_px:
        kept = (point, direction, mask)
        for _ in range(max(0, int(wide_refit_iterations))):
            wide = inliers(point, direction, refit_threshold_px)
            if np.count_nonzero(wide) < 2:
                break
            point, direction = _tls_xy(px[wide], py[wide])
        narrow = inliers(point, direction)
        if np.count_nonzero(narrow) >= min_inliers:
            mask = narrow
        else:                                      # the wide refit lost the shaft: keep the fit
            point, direction, mask = kept
    k = int(np.count_nonzero(mask))
    if k < min_inliers:
        return None
    qx, qy = px[mask] - point[0], py[mask] - point[1]
    along = qx * direction[0] + qy * direction[1]
    across = qy * direction[0] - qx * direction[1]
    return LineFit(point=point, direction=direction, inliers=mask, n_inliers=k,
                   angle_deg=line_angle_deg(direction),
                   rms_px=float(np.sqrt(np.mean(across ** 2))),
                   extent=(float(along.min()), float(along.max())), n_trials=int(max_trials))
