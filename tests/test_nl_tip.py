"""The tip stage's centring across the shaft and its third estimate (needleloc.tip, steps 6-7).

The frames are drawn here (speckle plus a bright band with a known centreline), so the true
tip is known by construction and not by the code under test.
"""

import dataclasses

import cv2
import numpy as np
import pytest

from needleloc import locate
from needleloc.hypotheses import Hypotheses
from needleloc.settings import DEFAULT_SETTINGS, TipSettings


def _frame(pieces, rng=0):
    """480 x 640 Rayleigh speckle with bright 10 px bands along ``pieces`` [(a, b), ...] px."""
    rng = np.random.default_rng(rng)
    img = cv2.GaussianBlur(rng.rayleigh(20, (480, 640)).astype(np.float32), (0, 0), 1.2)
    band = np.zeros_like(img)
    for a, b in pieces:
        # 1/16 px coordinates (shift=4): the band's centreline is exactly a-b
        cv2.line(band, tuple(int(round(v * 16)) for v in a), tuple(int(round(v * 16)) for v in b),
                 1.0, 10, cv2.LINE_AA, shift=4)
    return np.clip(img + 150 * cv2.GaussianBlur(band, (0, 0), 1.5), 0, 255).astype(np.uint8)


def _unit(angle_deg):
    a = np.radians(angle_deg)
    u = np.array([np.cos(a), np.sin(a)])
    return u, np.array([-u[1], u[0]])


@pytest.mark.parametrize("angle", [20.0, 35.0, 50.0, 130.0, 145.0, 160.0])
def test_the_tip_lies_on_the_centre_of_a_straight_shaft(angle):
    # a box as wide as the echo made the profile's peak a plateau whose first sample was
    # taken: 0.9-2 px to one side at four of these six angles
    u, n = _unit(angle)
    entry = np.array([60.0, 50.0]) if angle < 90 else np.array([580.0, 50.0])
    tip = entry + 420 * u
    r = locate(_frame([(entry, tip)]), 0.06)
    assert r.found
    assert abs(float((r.tip - tip) @ n)) <= 0.5
    # the band's round cap reaches 5 px beyond its end
    assert -1.0 <= float((r.tip - tip) @ u) <= 7.0


def _stepped(offset_px):
    """A straight shaft whose last 110 px are moved ``offset_px`` sideways (a kinked shaft)."""
    u, n = _unit(30.0)
    e = np.array([40.0, 60.0])
    k = e + 360 * u
    tip = k + 110 * u + offset_px * n
    return _frame([(e, k), (k + offset_px * n, tip)]), tip, u, n


@pytest.mark.parametrize("offset", [6.0, -6.0])
def test_the_tip_is_centred_on_the_shaft_just_before_it(offset):
    img, tip, u, n = _stepped(offset)
    local = locate(img, 0.06, return_intermediates=True)
    whole = locate(img, 0.06, settings=dataclasses.replace(
        DEFAULT_SETTINGS, tip=dataclasses.replace(DEFAULT_SETTINGS.tip, tip_centre_wavelengths=0.0)))
    err_local = abs(float((local.tip - tip) @ n))
    err_whole = abs(float((whole.tip - tip) @ n))
    assert err_local <= 1.2 < err_whole
    te = local.intermediates.tip
    assert abs(te.tip_shift_px - te.centre_shift_px) >= 1.0


def test_tip_settings_are_checked():
    for bad in (-1.0, float("nan"), float("inf"), True, "1"):
        with pytest.raises(ValueError, match="candidate_end_shift"):
            TipSettings(candidate_end_shift=bad)
        with pytest.raises(ValueError, match="tip_centre_wavelengths"):
            TipSettings(tip_centre_wavelengths=bad)
    assert TipSettings(candidate_end_shift=0, tip_centre_wavelengths=0).candidate_end_shift == 0


def test_line_end_sigma_is_the_scale_of_the_candidate_that_ends_the_line():
    u, _ = _unit(30.0)
    entry = np.array([60.0, 50.0])
    r = locate(_frame([(entry, entry + 420 * u)]), 0.06, return_intermediates=True)
    hyp = r.intermediates.hypotheses
    end = hyp.line_end
    owner = [hyp.candidates[j] for j in hyp.line_members
             if np.allclose(hyp.candidates[j].end, end) or np.allclose(hyp.candidates[j].start, end)]
    rm = hyp.bank[owner[0].scale]
    assert hyp.line_end_sigma_px == pytest.approx(rm.sigma * 0.5 * (rm.factor[0] + rm.factor[1]))
    assert hyp.line_end_sigma_px > 1.0
    empty = Hypotheses(bank=hyp.bank, candidates=(), evidence=(), probabilities=np.zeros(0))
    assert empty.line_end is None and empty.line_end_sigma_px == 0.0


def test_the_half_level_run_bridges_the_dips_of_a_beaded_shaft():
    from needleloc.tip import half_level_tip

    lambd, half, L = 20.0, 60, 300
    resp = np.zeros((2 * half + 1, L))
    # glints 30 px long, 2 lambda apart (the RANSAC run covers the first); the shaft's last
    # glint ends at column 240. Bridging 1.5 lambda only, the tip was the first glint's end
    for c0 in (0, 70, 140, 210):
        resp[half - 2:half + 3, c0:c0 + 30] = 1.0
    col = half_level_tip(resp, half, lambd, col=10.0, c_first=0.0, c_last=30.0)
    assert 235.0 <= col <= 242.0
