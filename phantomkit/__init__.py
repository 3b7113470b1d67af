"""phantomkit: acoustics of tissue-mimicking ultrasound phantoms.

Modules
-------
water        speed of sound and density of pure water vs temperature
tank         water-tank measurement equations (thesis eqs. 1-6) and reflection
signals      from recorded waveforms to delay, spectra and backscatter
ethanol      water-ethanol mixtures (thesis eq. 7 and a corrected default)
tables       tissue and material property tables (thesis Tables 1, 2)
recipes      every phantom recipe of thesis chapter III, scalable to any volume
planner      propose a recipe for a target tissue and a use (``plan``)
fabrication  a printable lab sheet for a recipe or a plan

Units are SI at the API (m, s, kg, Hz, Pa*s/m) unless the parameter name says
otherwise (``temp_c``, ``db_per_cm_mhz``, ``volume_l``).

The submodules are imported on first use (PEP 562), so that ``import
phantomkit`` and the ``phantomkit`` command line start quickly;
``from phantomkit import water, plan`` works as usual.
"""

from __future__ import annotations

import importlib

from phantomkit._warnings import PlausibilityWarning, ValidityWarning

__version__ = "0.1.0"

_SUBMODULES = ("ethanol", "fabrication", "planner", "recipes", "signals", "tables", "tank", "water")

__all__ = ["PlausibilityWarning", "ValidityWarning", "ethanol", "fabrication", "plan", "planner", "recipes",
           "signals", "tables", "tank", "water", "__version__"]


def __getattr__(name: str):
    if name in _SUBMODULES:
        module = importlib.import_module(f"phantomkit.{name}")
        globals()[name] = module
        return module
    if name == "plan":
        from phantomkit.planner import plan

        globals()["plan"] = plan
        return plan
    raise AttributeError(f"module 'phantomkit' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
