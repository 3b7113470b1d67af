"""Make the hybrid sets: synthetic needles with exact truth drawn into real frames.

A data generator (not part of the ``needleloc`` package): real backgrounds
from ``data/real/`` (bone, spine phantom, convex fans with wires, TRUS,
muscle; all without a needle, see ``data/real/README.md``), a needle drawn
into each with :func:`needleloc.synth.insert_needle` (``data/scenes.py``).
Deterministic: fixed seeds, one generator per set. Takes a few seconds.

Sets (``data/hybrid/<set>/`` with ``truth.json``; the no-needle frames are the
backgrounds themselves, referenced from ``data/real/``):

* ``dev`` -- for fitting the needle score: the 11 extra PLUS frames of
  ``data/real/backgrounds`` (wire phantoms, TRUS) and half of the 22 real
  no-needle frames (group A below), 3 needles each;
* ``eval`` -- never used for fitting or tuning: the other half (group B),
  3 needles each, drawn with another seed and wider ranges (shaft 5-20 px,
  echo -8 to +4 dB re the frame's 99th percentile).

Group A: BoneUltrasound_L14_00/04/08, Prostate10_video_00,
SpinePhantomFreehand_00/04, UltrasonixCurvilinear..._00/01,
vanderzee_muscle_2, BkCurvilinear..._00, UltrasonixLinear..._00.
Group B: BoneUltrasound_L14_12/16, Prostate10_video_05,
SpinePhantomFreehand_08/12/16, UltrasonixCurvilinear..._02/03/04,
vanderzee_muscle_3/4. Frames of one group are other frames of the same
recordings as the other group's (the real sources hold few scenes), so
``eval`` is unseen frames, not unseen scanners.

Usage: ``make hybrid`` (``make test`` and ``make demo`` run it first), or
``.venv/bin/python data/generate_hybrid.py`` (rewrites both sets). The sets
are not kept in git: they are made again, identically on one machine, in a few seconds (on
another CPU, numpy's vector exp/log may round the last bit differently; see the README).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

from scenes import hybrid_needle  # noqa: E402

from needleloc.io import read_image  # noqa: E402

GROUP_A = ["BoneUltrasound_L14_00", "BoneUltrasound_L14_04", "BoneUltrasound_L14_08", "Prostate10_video_00",
           "SpinePhantomFreehand_00", "SpinePhantomFreehand_04", "UltrasonixCurvilinearScanConvertedData_00",
           "UltrasonixCurvilinearScanConvertedData_01", "vanderzee_muscle_2", "BkCurvilinearScanConvertedData_00",
           "UltrasonixLinearScanConvertedData_00"]
GROUP_B = ["BoneUltrasound_L14_12", "BoneUltrasound_L14_16", "Prostate10_video_05", "SpinePhantomFreehand_08",
           "SpinePhantomFreehand_12", "SpinePhantomFreehand_16", "UltrasonixCurvilinearScanConvertedData_02",
           "UltrasonixCurvilinearScanConvertedData_03", "UltrasonixCurvilinearScanConvertedData_04",
           "vanderzee_muscle_3", "vanderzee_muscle_4"]
SETS = {
    "dev": dict(seed=20261216, per=3, thickness_px=(6.0, 16.0), contrast_db=(-6.0, 3.0),
                backgrounds=[("backgrounds", p.stem) for p in sorted((HERE / "real" / "backgrounds").glob("*.png"))]
                + [("no-needle", n) for n in GROUP_A]),
    "eval": dict(seed=777001, per=3, thickness_px=(5.0, 20.0), contrast_db=(-8.0, 4.0),
                 backgrounds=[("no-needle", n) for n in GROUP_B]),
}


def make(name: str, spec: dict) -> dict:
    out = HERE / "hybrid" / name
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.png"):
        old.unlink()
    rng = np.random.default_rng(spec["seed"])
    images = []
    for folder, stem in spec["backgrounds"]:
        src = HERE / "real" / folder / f"{stem}.png"
        bg = read_image(src)
        images.append(dict(image=f"../../real/{folder}/{stem}.png", needle=False, background=stem))
        for k in range(spec["per"]):
            im = hybrid_needle(bg, rng, thickness_px=spec["thickness_px"], contrast_db=spec["contrast_db"])
            fn = f"{stem}_n{k}.png"
            cv2.imwrite(str(out / fn), im.image)
            t, p = im.truth, im.truth.params
            images.append(dict(image=fn, needle=True, background=stem,
                               entry=[round(float(v), 2) for v in t.entry],
                               tip=[round(float(v), 2) for v in t.tip], angle_deg=round(t.angle_deg, 3),
                               thickness_px=round(p["thickness_px"], 2), contrast_db=round(p["contrast_db"], 2),
                               reverberation=p["reverberation"], shadow=round(p["shadow"], 3),
                               visible_length_px=round(p["length_px"], 1)))
    doc = dict(generator="data/generate_hybrid.py", set=name, seed=spec["seed"],
               coordinates="pixels: x = column (right), y = row (down), origin at the centre of the top-left pixel",
               angle_convention="angle_deg = atan2(dy, dx) mod 180 of the shaft direction entry -> tip",
               entry="the proximal end of the visible shaft (where it leaves the imaging region, or starts)",
               pixel_mm=None, images=images)
    (out / "truth.json").write_text(json.dumps(doc, indent=1) + "\n")
    return doc


if __name__ == "__main__":
    for name, spec in SETS.items():
        doc = make(name, spec)
        n = sum(r["needle"] for r in doc["images"])
        print(f"data/hybrid/{name}: {n} needle + {len(doc['images']) - n} no-needle frames")
