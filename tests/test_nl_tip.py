"""The tip stage's centring across the shaft and its third estimate (needleloc.tip, steps 6-7).

The frames are drawn here (speckle plus a bright band with a known centreline), so the true
tip is known by construction and not by the code under test.
"""

import dataclasses
import json
from pathlib import Path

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


def _tip_with(frame, axis, **tip_settings):
    from needleloc.tip import estimate_tip

    s = dataclasses.replace(DEFAULT_SETTINGS, tip=dataclasses.replace(DEFAULT_SETTINGS.tip, **tip_settings))
    return estimate_tip(frame, axis, settings=s)


REAL = Path(__file__).resolve().parent.parent / "data" / "real" / "needle"


@pytest.mark.skipif(not (REAL / "truth.json").exists(), reason="data/real not present")
@pytest.mark.parametrize("name", ["wolzenburg_frame_30.png", "wolzenburg_frame_40.png"])
def test_a_long_real_shaft_s_run_is_extended_to_its_bright_tip(name):
    # real linear-probe frames: the axis is about 2 deg off the 30-mm shaft and its run (and
    # the candidate segment) ends 10 mm before the shaft's bright tip echo; the half-level
    # estimate along the off axis fades with it. The reference is the hand annotation
    # (data/real/needle/truth.json, tip uncertainty 0.5 mm)
    from needleloc.io import read_image

    ann = next(i for i in json.loads((REAL / "truth.json").read_text())["images"] if i["image"] == name)
    img = read_image(REAL / name)
    off = dataclasses.replace(DEFAULT_SETTINGS, tip=dataclasses.replace(DEFAULT_SETTINGS.tip,
                                                                       extend_run_wavelengths=0.0))
    err, ang = {}, {}
    for key, st in (("on", DEFAULT_SETTINGS), ("off", off)):
        r = locate(img, ann["pixel_mm"], settings=st, return_intermediates=True)
        assert r.found and r.intermediates.tip.extended == (key == "on")
        err[key] = float(np.hypot(*(r.tip - np.array(ann["tip"])))) * ann["pixel_mm"]
        ang[key] = abs((r.angle_deg - ann["angle_deg"] + 90.0) % 180.0 - 90.0)
    assert err["off"] > 4.0
    assert err["on"] <= 1.7
    # the angle reported is the refit over the whole shaft's: 2.3-2.4 deg -> 0.5 and 1.1 deg
    assert ang["off"] > 2.0 and ang["on"] <= 1.2


def test_a_bright_layer_beyond_the_tip_does_not_extend_the_run():
    # the shaft ends where its run ends; 40-190 px beyond the tip a wide bright layer crosses
    # the ROI, so the brightness step lies beyond the layer, 200 px past the run -- but the
    # band above the axis is as bright there as the axis: no ridge, no extension
    u, n = _unit(32.0)
    entry = np.array([40.0, 40.0])
    tip = entry + 300 * u
    img = _frame([(entry, tip)]).astype(np.float32)
    layer = np.zeros_like(img)
    c = tip + 130 * u
    cv2.line(layer, tuple(int(v) for v in c - 300 * n), tuple(int(v) for v in c + 300 * n), 1.0, 150)
    img = np.clip(img + 90 * cv2.GaussianBlur(layer, (0, 0), 3), 0, 255).astype(np.uint8)
    st = locate(img, 0.06, return_intermediates=True).intermediates
    on = _tip_with(st.frame, st.axis)
    off = _tip_with(st.frame, st.axis, extend_run_wavelengths=0.0)
    unguarded = _tip_with(st.frame, st.axis, extend_ridge_share=0.0)
    assert on.columns[3] > on.last_column + 150            # the step lies beyond the layer
    assert on.last_column == off.last_column and np.allclose(on.tip, off.tip)
    assert unguarded.last_column > on.last_column + 150    # without the ridge test: extended
    assert abs(float((on.tip - tip) @ u)) <= 8.0


def test_run_extension_settings_are_checked():
    for bad in (-1.0, float("nan"), True):
        with pytest.raises(ValueError, match="extend_run_wavelengths"):
            TipSettings(extend_run_wavelengths=bad)
        with pytest.raises(ValueError, match="extend_ridge_share"):
            TipSettings(extend_ridge_share=bad)
