"""``make demo``'s localizer part: every sample image localized, results and overlays written."""

import cv2
import pandas as pd
import pytest

from needleloc import demo
from needleloc.evaluate import load_truth
from needleloc.reference import source_figures

pytestmark = pytest.mark.skipif(not demo.DEFAULT_TRUTH.exists(), reason="data/samples not present")


def test_demo_writes_results_summary_and_overlays(tmp_path, capsys):
    assert demo.main(["--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    n = len(load_truth(demo.DEFAULT_TRUTH))
    results = pd.read_csv(tmp_path / "needle" / "results.csv")
    assert len(results) == n
    assert set(results["image"]) == {t.image for t in load_truth(demo.DEFAULT_TRUTH)}
    overlays = sorted((tmp_path / "needle" / "overlays").glob("*.png"))
    assert len(overlays) == n
    img = cv2.imread(str(overlays[0]), cv2.IMREAD_COLOR)
    assert img.shape[1:] == (640, 3) and img.shape[0] > 480   # the frame and its caption band below
    summary = (tmp_path / "needle" / "summary.txt").read_text()
    assert "detection rate" in summary and f"{source_figures()['angle_rms_deg']} deg" in summary
    assert "Results written to" in out
