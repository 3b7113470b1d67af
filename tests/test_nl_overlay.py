"""needleloc.overlay: the caption band below the image, no ROI without a needle, errors vs truth."""

import numpy as np
import pytest

from needleloc.overlay import COLORS, caption_lines, draw_overlay

H, W = 240, 320
BAND_GREY = 40


def grey():
    return np.full((H, W), 60, np.uint8)


def found_result(angle=30.0, tip=(100.0, 60.0), pixel_mm=None):
    tip = np.asarray(tip, float)
    roi = np.array([[tip[0] - 10, tip[1] - 5], [tip[0] + 10, tip[1] - 5],
                    [tip[0] + 10, tip[1] + 5], [tip[0] - 10, tip[1] + 5]])
    return dict(found=True, angle_deg=angle, score=0.87, reason="", axis=np.array([[0.0, 0.0], tip]),
                tip=tip, roi=roi, pixel_mm=pixel_mm)


TRUTH = {"entry": [0.0, 0.0], "tip": [103.0, 64.0]}   # 5 px from (100, 60); atan2(64, 103) = 31.86 deg


def texts(items):
    return [t for t, key in items if key == "text"]


def test_legend_is_a_band_below_the_image_and_covers_nothing():
    img = grey()
    plain = draw_overlay(img, found_result(), truth=TRUTH, legend=False)
    with_legend = draw_overlay(img, found_result(), truth=TRUTH, pixel_mm=0.2)
    assert plain.shape == (H, W, 3)
    assert with_legend.shape[0] > H and with_legend.shape[1:] == (W, 3)
    # the image part is pixel for pixel the picture without a legend
    assert np.array_equal(with_legend[:H], plain)
    band = with_legend[H:]
    ink = (band != BAND_GREY).any(axis=2)
    assert ink.any()                               # the caption is written there
    # the colour key is there: some pixels of the band are the axis green and the truth magenta
    for key in ("axis", "truth"):
        assert (np.abs(band.astype(int) - COLORS[key]).max(axis=2) == 0).any(), key


def test_caption_text_is_readable_size():
    img = np.full((480, 640), 60, np.uint8)
    band = draw_overlay(img, found_result(), truth=TRUTH)[480:]
    rows = np.flatnonzero((band != BAND_GREY).any(axis=2).any(axis=1))
    first_line = rows[: np.argmax(np.diff(rows) > 1) + 1]
    # the first caption line ("needle 30.0 deg, ...") is at least 12 px tall on a 640 px frame
    assert first_line[-1] - first_line[0] + 1 >= 12


def test_no_roi_axis_or_tip_drawn_on_a_frame_without_needle():
    # a rejected candidate: the localizer reports the ROI it looked at, but found=False
    rejected = dict(found_result(), found=False, reason="score 0.31 below the threshold")
    img = grey()
    assert np.all(draw_overlay(img, rejected, legend=False) == 60)
    items = caption_lines(rejected)
    assert texts(items) == ["no needle: score 0.31 below the threshold"]
    assert [k for _, k in items] == ["text"]      # no ROI, axis or tip in the key either
    # and the band holds no ROI amber, the image part stays grey
    ov = draw_overlay(img, rejected)
    assert np.all(ov[:H] == 60)
    assert not (np.abs(ov.astype(int) - COLORS["roi"]).max(axis=2) <= 30).any()


def test_error_in_mm_with_a_pixel_size():
    items = caption_lines(found_result(), TRUTH, pixel_mm=0.2)
    assert texts(items) == ["needle 30.0 deg, score 0.87", "error vs truth: angle 1.9 deg, tip 1.00 mm"]
    assert [k for _, k in items][2:] == ["axis", "tip", "roi", "truth"]


def test_pixel_size_taken_from_truth_then_result():
    class Truth:      # like needleloc.evaluate.TruthImage
        needle = True
        entry = np.array([0.0, 0.0])
        tip = np.array([103.0, 64.0])
        angle_deg = 32.0
        pixel_mm = 0.1

    assert texts(caption_lines(found_result(), Truth()))[1] == "error vs truth: angle 2.0 deg, tip 0.50 mm"
    assert texts(caption_lines(found_result(pixel_mm=0.3), TRUTH))[1] == \
        "error vs truth: angle 1.9 deg, tip 1.50 mm"
    # without any pixel size the tip error is in px, and says so
    assert texts(caption_lines(found_result(), TRUTH))[1] == \
        "error vs truth: angle 1.9 deg, tip 5.0 px (no pixel size given)"


def test_angle_error_is_modulo_180():
    truth = {"entry": [0.0, 0.0], "tip": [103.0, 64.0], "angle_deg": 1.0}
    assert "angle 2.0 deg" in texts(caption_lines(found_result(angle=179.0), truth, pixel_mm=0.2))[1]


@pytest.mark.parametrize("result, truth, expected", [
    (dict(found=False, reason="no line"), TRUTH, "missed: the truth has a needle at 31.9 deg"),
    (dict(found=False, reason="no line"), {"needle": False}, "correct: the truth has no needle either"),
    (found_result(), {"needle": False}, "false detection: the truth has no needle"),
])
def test_outcome_against_truth(result, truth, expected):
    assert texts(caption_lines(result, truth))[-1] == expected


def test_long_reason_is_wrapped_inside_the_band():
    reason = "no needle-like line: " + "the candidate was too short and too dim " * 4
    ov = draw_overlay(grey(), dict(found=False, reason=reason))
    ink = (ov[H:] != BAND_GREY).any(axis=2)
    assert ink.any() and not ink[:, -3:].any()     # nothing runs off the right edge
    n_rows = np.count_nonzero(np.diff(np.flatnonzero(ink.any(axis=1))) > 1) + 1
    assert n_rows >= 3                             # several lines


def test_caption_band_for_a_picture_shown_smaller():
    from needleloc.overlay import caption_band

    band = caption_band(found_result(), TRUTH, width=160, pixel_mm=0.2)
    assert band.shape[1:] == (160, 3) and band.dtype == np.uint8
    ink = (band != BAND_GREY).any(axis=2)
    assert ink.any() and not ink[:, -2:].any()       # wrapped to the narrow width
    with pytest.raises(ValueError, match="width"):
        caption_band(found_result(), width=4)
