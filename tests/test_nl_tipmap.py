"""Tests for needleloc.tipmap (thesis eqs. 27-33)."""

import numpy as np
import pytest

from needleloc import tipmap


def _direct(row, g=None):
    """Loop over positions, counting whites/blacks before (0..n) and after (n+1..)."""
    L = len(row)
    out = np.zeros(L)
    for n in range(L):
        before, after = row[:n + 1], row[n + 1:]
        wb, bb = int(np.sum(before)), int(np.sum(~before))
        wa, ba = int(np.sum(after)), int(np.sum(~after))
        p1, p2 = wb / (wb + bb), bb / (wb + bb)
        p3, p4 = (wa / (wa + ba), ba / (wa + ba)) if wa + ba else (0.0, 0.0)
        pn = (p1 + p3) * p1 + (p2 + p4) * p4
        pp = (p1 + p3) * p1 + (p2 + p4) * p2
        out[n] = pn * p1 / pp * (1.0 if g is None else abs(g[n]))
    return out


def test_white_run_peaks_at_its_end():
    row = np.array([1] * 10 + [0] * 10)
    t = tipmap.tip_terms(row)
    # at the last white (n = 9): P1 = 1, P2 = 0, P3 = 0, P4 = 1
    assert (t["P1"][9], t["P2"][9], t["P3"][9], t["P4"][9]) == (1.0, 0.0, 0.0, 1.0)
    assert t["P_N"][9] == 2.0 and t["P_plus"][9] == 1.0 and t["P_N_given_plus"][9] == 2.0
    # at n = 4: P3 = 5/15, P4 = 10/15 -> P(N|+) = 1 + P4^2/(1 + P3)
    p3, p4 = 5 / 15, 10 / 15
    assert t["P_N_given_plus"][4] == pytest.approx(1 + p4 ** 2 / (1 + p3))
    # at the first black (n = 10): P1 = 10/11
    p1, p2 = 10 / 11, 1 / 11
    expected = (p1 * p1 + p2 + 1) * p1 / (p1 * p1 + (p2 + 1) * p2)
    assert t["P_N_given_plus"][10] == pytest.approx(expected)
    assert int(np.argmax(t["P_N_given_plus"])) == 9
    m = tipmap.tip_probability(row)
    assert (m.row, m.col, m.value) == (0, 9, 2.0)


def test_matches_direct_loop():
    rng = np.random.default_rng(0)
    b = rng.random((6, 40)) < 0.4
    g = rng.normal(size=(6, 40))
    m = tipmap.tip_probability(b, g, white_only=False)
    for r in range(6):
        np.testing.assert_allclose(m.prob[r], _direct(b[r], g[r]))
        np.testing.assert_allclose(m.p_needle[r], _direct(b[r]))
    assert m.value == pytest.approx(m.prob.max())


def test_gabor_weight_and_white_only():
    # two rows: the same run; the second has a larger |I_g| near its end
    b = np.zeros((2, 30), bool)
    b[:, :12] = True
    g = np.ones((2, 30))
    g[1, 11] = 3.0
    m = tipmap.tip_probability(b, g)
    assert (m.row, m.col) == (1, 11)
    # gaps inside the run lower the probability but the end still wins
    row = np.array([1, 1, 0, 1, 1, 1, 0, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0], bool)
    assert tipmap.tip_probability(row).col == 10
    # black pixels are never chosen with white_only
    m2 = tipmap.tip_probability(row, white_only=True)
    assert m2.prob[~row[None, :]].max() == 0


def test_p_needle_given_plus_is_tip_terms_eq31_exactly():
    from needleloc.tipmap import p_needle_given_plus, tip_terms

    rng = np.random.default_rng(3)
    for shape in [(5, 40), (21, 300), (1, 7), (3, 1)]:
        b = rng.random(shape) < 0.4
        assert np.array_equal(p_needle_given_plus(b), tip_terms(b)["P_N_given_plus"])
