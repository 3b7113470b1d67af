"""The source thesis' reference figures, read from one data file.

``needleloc/data/thesis_reference.json`` holds what the thesis reports and
this toolkit is set against: accuracy on real images (RMS angle and tip
error, detections), the tracking simulation's RMS, the timings (axis, tip,
whole frame sequential and bin-packed) and Table 3 stage by stage. They are
typed in once, there; the bench (``needleloc bench``), the evaluation report,
the main job's summary and the notebooks read them through this module, so
no figure is repeated as a literal. What the figures mean and the source's
errors about them: ``docs/errata.md``.

:func:`thesis_reference`  the file as a dict (a fresh copy each call)
:func:`source_figures`    the figures as one flat dict (``tip_rms_mm``, ``frame_sequential_ms``, ...)
:func:`table3_stages_ms`  Table 3: stage -> (mean ms, std ms), in processing order
:func:`source_timings_ms` axis, tip, frame_sequential, frame_bin_packed -> (mean ms, std ms)
"""

from __future__ import annotations

import copy
import json
from functools import lru_cache
from pathlib import Path

#: The data file.
PATH = Path(__file__).resolve().parent / "data" / "thesis_reference.json"

__all__ = ["PATH", "thesis_reference", "source_figures", "table3_stages_ms", "source_timings_ms"]


@lru_cache(maxsize=1)
def _load() -> dict:
    return json.loads(PATH.read_text(encoding="utf-8"))


def thesis_reference() -> dict:
    """The whole data file (sections ``accuracy``, ``tracking``, ``timings_ms``, ``table3_stages_ms``)."""
    return copy.deepcopy(_load())


def _pairs(section: dict) -> dict:
    return {k: (float(v[0]), float(v[1])) for k, v in section.items() if isinstance(v, list)}


def table3_stages_ms() -> dict[str, tuple[float, float]]:
    """Table 3 of the source: stage name -> (mean ms, std ms), in processing order."""
    return _pairs(_load()["table3_stages_ms"])


def source_timings_ms() -> dict[str, tuple[float, float]]:
    """The source's timings: ``axis``, ``tip``, ``frame_sequential``, ``frame_bin_packed`` -> (mean, std) ms."""
    return _pairs(_load()["timings_ms"])


def source_figures() -> dict:
    """Every reference figure as one flat dict.

    Keys: ``angle_rms_deg``, ``angle_n_images``, ``tip_rms_mm``, ``tip_n_images``,
    ``detected``, ``n_images``, ``tracker_mm``, ``tracker_deg`` (accuracy);
    ``tracking_rms_mm_best``, ``tracking_rms_mm_worst``; ``axis_ms``, ``tip_ms``,
    ``frame_sequential_ms``, ``frame_bin_packed_ms`` and their ``*_std_ms``;
    ``no_entropy_tuning_ms``, ``bin_packed_n_frames``.
    """
    ref = _load()
    out = {k: v for k, v in ref["accuracy"].items() if k != "about"}
    out.update({f"tracking_{k}": v for k, v in ref["tracking"].items() if k != "about"})
    for k, (m, s) in source_timings_ms().items():
        out[f"{k}_ms"], out[f"{k}_std_ms"] = m, s
    t = ref["timings_ms"]
    out["no_entropy_tuning_ms"] = float(t["no_entropy_tuning"])
    out["bin_packed_n_frames"] = int(t["bin_packed_n_frames"])
    return out
