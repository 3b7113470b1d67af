"""The localizer part of the main job (``make demo``).

Localizes the needle in every sample image listed in ``data/samples/truth.json``,
compares each result with the ground truth, and writes under the output folder:

- ``needle/results.csv``           one row per image: angle, tip, errors, score, time
- ``needle/summary.txt``           detection rate, RMS/median errors, no-needle
                                   frames rejected, next to the source's figures
- ``needle/overlays/<image>.png``  axis (green), ROI (amber), tip (red), truth (magenta)

Run ``python -m needleloc.demo --out out`` (``make demo`` does).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2

from needleloc.evaluate import evaluate, load_truth
from needleloc.locate import locate
from needleloc.overlay import draw_overlay

DEFAULT_TRUTH = Path(__file__).resolve().parents[1] / "data" / "samples" / "truth.json"


def run(out: Path, truth_path: Path = DEFAULT_TRUTH, *, overlays: bool = True, folder: str = "needle"):
    """Evaluate the localizer on ``truth_path``; write results under ``out/<folder>``.

    Returns
    -------
    report : needleloc.evaluate.EvaluationReport
    written : list of pathlib.Path
    """
    folder = Path(out) / folder
    (folder / "overlays").mkdir(parents=True, exist_ok=True)
    truth = load_truth(truth_path)
    by_name = {t.image: t for t in truth}
    located = []  # (image, result) in the order evaluate() calls the localizer

    def locate_and_keep(image, **kw):
        res = locate(image, **kw)
        located.append((image, res))
        return res

    report = evaluate(truth, locate_fn=locate_and_keep)
    written = []
    f = folder / "results.csv"
    report.to_frame().to_csv(f, index=False, float_format="%.4f")
    written.append(f)
    f = folder / "summary.txt"
    f.write_text(report.summary() + "\n")
    written.append(f)
    if overlays:
        ok_rows = [r for r in report.rows if r.error is None]
        for row, (image, res) in zip(ok_rows, located):
            t = by_name[row.image]
            f = folder / "overlays" / (Path(row.image).stem + ".png")
            cv2.imwrite(str(f), draw_overlay(image, res, truth=t, pixel_mm=report.pixel_mm))
            written.append(f)
    return report, written


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m needleloc.demo", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out", help="output folder (default out/)")
    ap.add_argument("--truth", default=str(DEFAULT_TRUTH), help="ground-truth JSON (default: the samples)")
    args = ap.parse_args(argv)
    report, written = run(Path(args.out), Path(args.truth))
    print("== Needle localization on the sample images ==\n")
    print(report.summary())
    failed = [r for r in report.rows if r.error or (r.needle and not r.found) or (not r.needle and r.found)]
    if failed:
        print("\nImages the localizer got wrong:")
        for r in failed:
            what = r.error or ("missed (" + (r.reason or "not found") + ")" if r.needle else "false detection")
            print(f"  {r.image}: {what}")
    n_overlays = sum(1 for f in written if f.parent.name == "overlays")
    print(f"\nResults written to: {Path(args.out) / 'needle'}/ (results.csv, summary.txt, "
          f"{n_overlays} overlays in overlays/)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
