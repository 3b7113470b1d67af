"""Probability map of the needle tip (thesis section 4.4, eqs. 27-33).

The ROI is resampled into a strip whose columns run along the needle axis
from the entry side (column 0) towards the tip (:mod:`needleloc.roi`); each
row is one line parallel to the axis. For every position ``n`` on a row,
with "before" = columns ``0..n`` (inclusive) and "after" = columns
``n+1..L-1``::

    P1 = whites before / (whites + blacks before)        (eq. 27)
    P2 = blacks before / (whites + blacks before)
    P3 = whites after  / (whites + blacks after)
    P4 = blacks after  / (whites + blacks after)
    P(N, n)   = (P1 + P3) P1 + (P2 + P4) P4              (eq. 28)
    P(+|N, n) = P1                                        (eq. 29)
    P(+, n)   = (P1 + P3) P1 + (P2 + P4) P2              (eq. 30)
    P(N|+, n) = P(N, n) P(+|N, n) / P(+, n)              (eq. 31)
    P(T|+, n) = P(N|+, n) |I_g(n)|                        (eq. 32)
    tip = argmax P(T|+)                                   (eq. 33)

At the last column "after" is empty; P3 = P4 = 0 there (no evidence beyond
the ROI). Since P1 + P2 = 1, P(+) >= P1^2 + P2^2 > 0 is never zero. Note that
the thesis's "probabilities" are not normalised: for a clean run of whites
followed by blacks, P(N|+) = 2 at the last white. The scan is vectorised with
cumulative sums.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["tip_terms", "p_needle_given_plus", "tip_probability", "TipMap"]


def _eq27_31(b):
    """Eqs. (27)-(31) of a 2-D bool array along its last axis, the one computation of
    :func:`tip_terms` and :func:`p_needle_given_plus`: ``(P1, P2, P3, P4, P_N, P_plus,
    P_N_given_plus)``. After the last column "after" is empty and P3 = P4 = 0."""
    length = b.shape[1]
    wb = np.cumsum(b, axis=1, dtype=np.float64)            # whites in 0..n
    nb = np.arange(1, length + 1, dtype=np.float64)[None, :]  # count in 0..n
    wa = wb[:, -1:] - wb                                   # whites in n+1..L-1
    na = length - nb                                       # count in n+1..L-1
    nsafe = np.where(na > 0, na, 1)
    p1 = wb / nb
    p2 = (nb - wb) / nb
    p3 = wa / nsafe
    p4 = (na - wa) / nsafe
    p3[:, -1] = 0.0
    p4[:, -1] = 0.0
    a = (p1 + p3) * p1
    c = p2 + p4
    pn = a + c * p4                                        # eq. (28)
    pp = a + c * p2                                        # eq. (30)
    return p1, p2, p3, p4, pn, pp, pn * p1 / pp            # eq. (31), P(+|N) = P1 (eq. 29)


def _as_rows(binary):
    b = np.asarray(binary) > 0
    one_d = b.ndim == 1
    if one_d:
        b = b[None, :]
    if b.ndim != 2 or b.shape[1] == 0:
        raise ValueError("binary must be a 1-D or 2-D array with at least one column")
    return b, one_d


def tip_terms(binary) -> dict:
    """Eqs. (27)-(31) for every position of every row.

    Parameters
    ----------
    binary : array_like (rows, L) or (L,)
        Truthy = white (needle candidate). Scanning runs along the last axis.

    Returns
    -------
    dict of ndarrays (same shape as ``binary``, float64)
        ``P1, P2, P3, P4, P_N, P_plus_given_N, P_plus, P_N_given_plus``.
    """
    b, one_d = _as_rows(binary)
    p1, p2, p3, p4, pn, pp, pnp = _eq27_31(b)
    out = dict(P1=p1, P2=p2, P3=p3, P4=p4, P_N=pn, P_plus_given_N=p1, P_plus=pp,
               P_N_given_plus=pnp)
    if one_d:
        out = {k: v[0] for k, v in out.items()}
    return out


def p_needle_given_plus(binary) -> np.ndarray:
    """P(N|+) (eq. 31) alone: ``tip_terms(binary)["P_N_given_plus"]``, without the dict."""
    b, one_d = _as_rows(binary)
    pnp = _eq27_31(b)[-1]
    return pnp[0] if one_d else pnp


@dataclass(frozen=True)
class TipMap:
    """Result of :func:`tip_probability`.

    Attributes
    ----------
    p_needle : ndarray
        P(N|+) (eq. 31).
    prob : ndarray
        P(T|+) = P(N|+) |I_g| (eq. 32); zero at black pixels when ``white_only``.
    row, col : int
        Argmax of ``prob`` (eq. 33) in strip coordinates.
    value : float
        ``prob[row, col]``.
    """

    p_needle: np.ndarray
    prob: np.ndarray
    row: int
    col: int
    value: float


def tip_probability(binary_roi_along_axis, gabor_abs=None, *, white_only: bool = True) -> TipMap:
    """Tip probability map (eqs. 27-32) and its argmax (eq. 33).

    Parameters
    ----------
    binary_roi_along_axis : (rows, L) array
        Binarized ROI resampled along the axis (columns from entry to tip).
    gabor_abs : (rows, L) array or None
        ``|I_g|`` on the same grid (eq. 32); None uses 1 (eq. 31 only).
    white_only : bool
        Only white pixels can be the tip (the thesis evaluates "selected points",
        those classified as needle); black pixels get probability 0.

    Returns
    -------
    TipMap
    """
    b = np.asarray(binary_roi_along_axis)
    if b.ndim == 1:
        b = b[None, :]
    pnp = p_needle_given_plus(b)
    g = np.ones_like(pnp) if gabor_abs is None else np.abs(np.asarray(gabor_abs, dtype=np.float64))
    if g.shape != pnp.shape:
        g = g.reshape(pnp.shape)
    prob = pnp * g
    if white_only:
        prob = np.where(b > 0, prob, 0.0)
    idx = int(np.argmax(prob))
    r, c = np.unravel_index(idx, prob.shape)
    return TipMap(p_needle=pnp, prob=prob, row=int(r), col=int(c), value=float(prob[r, c]))
