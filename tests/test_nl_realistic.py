"""The localizer on simulated images made to look like convex-probe sector frames.

Real images differ from the linear-probe simulations (data/real/README.md): a
convex probe gives a fan with black outside, whose straight borders look
like needles to a line filter. Here every PyMUST sample is cut to a fan
(black outside) and the localizer must still meet the targets on the needles
whose tip lies inside the fan, and still reject the no-needle frames.
"""

from pathlib import Path

import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from needleloc import locate, read_image
from needleloc.evaluate import angle_error_deg, load_truth
from needleloc.synth import sector_mask

TRUTH = Path(__file__).resolve().parents[1] / "data" / "samples" / "truth.json"


@pytest.mark.skipif(not TRUTH.exists(), reason="data/samples not present")
def test_sector_cut_pymust_samples_meet_targets():
    truth = load_truth(TRUTH)
    fan = sector_mask((480, 640), apex_depth_frac=0.5, half_angle_deg=40.0)
    depth_inside = distance_transform_edt(fan)
    ang, tip_px, rejected, n_empty, missed = [], [], 0, 0, []
    for t in truth:
        img = read_image(t.path).copy()
        img[~fan] = 0
        res = locate(img, pixel_mm=truth.pixel_mm)
        if not t.needle:
            n_empty += 1
            rejected += not res.found
            continue
        x, y = t.tip
        if depth_inside[int(round(y)), int(round(x))] <= 20:  # tip not clearly inside the fan
            continue
        if not res.found:
            missed.append((t.image, res.reason))
            continue
        ang.append(angle_error_deg(res.angle_deg, t.angle_deg))
        tip_px.append(float(np.hypot(*(np.asarray(res.tip) - t.tip))))
    # regression guard at the measured level: the samples' own two misses (a needle
    # crossing a bright layer, an 8-deg needle above one) stay missed in the fan
    assert len(missed) <= 3, missed
    assert len(ang) >= 20
    assert np.sqrt(np.mean(np.square(ang))) <= 1.0
    assert np.sqrt(np.mean(np.square(tip_px))) * truth.pixel_mm <= 0.5
    assert rejected == n_empty
