"""Tissue and tissue-mimicking material property tables of thesis chapter III.

The tables are shipped as CSV files in ``phantomkit/data/`` and read with
pandas through :mod:`importlib.resources`; every call returns a fresh copy,
so callers may modify it.

Functions
---------
tissues()          thesis Table 1: acoustic properties of 13 tissues
tissue(name)       one row of Table 1, looked up by name
tissue_names()     the 13 names
agar_gelatin()     thesis Table 2: agar-gelatin phantoms, elasticity
materials()        one row per tissue-mimicking material of sections 3.2-3.10
material(name)     one row of :func:`materials`
material_names()   the 10 names

Units are in the column names (``speed_m_per_s``, ``density_kg_per_m3``,
``attenuation_db_per_cm_mhz``, ``impedance_mrayl``, ``modulus_kpa`` ...).
Values the thesis leaves out (printed "-") are NaN.

Name lookups ignore case, blanks, hyphens, underscores and commas, and word
order: "soft tissue", "Soft-Tissue", "bone cortical", "Bone, Cortical" and
"cortical bone" all work. An unknown name raises ``ValueError`` listing the
closest valid names.
"""

from __future__ import annotations

import functools
import re
from importlib import resources

import pandas as pd

from phantomkit._validate import normalize_key, unknown

__all__ = [
    "tissues",
    "tissue",
    "tissue_names",
    "agar_gelatin",
    "materials",
    "material",
    "material_names",
]


def _read(filename: str, **kwargs) -> pd.DataFrame:
    path = resources.files("phantomkit").joinpath("data", filename)
    with path.open("r", encoding="utf-8") as fh:
        return pd.read_csv(fh, na_values=["-"], keep_default_na=True, **kwargs)


@functools.lru_cache(maxsize=None)
def _tissues() -> pd.DataFrame:
    df = _read("tissues.csv")
    num = ["speed_m_per_s", "density_kg_per_m3", "attenuation_db_per_cm_mhz", "impedance_mrayl"]
    df[num] = df[num].astype(float)
    df["note"] = df["note"].fillna("")
    df.insert(
        df.columns.get_loc("impedance_mrayl") + 1,
        "impedance_computed_mrayl",
        df["density_kg_per_m3"] * df["speed_m_per_s"] / 1e6,
    )
    return df


@functools.lru_cache(maxsize=None)
def _agar_gelatin() -> pd.DataFrame:
    df = _read("agar_gelatin.csv")
    num = ["gelatin_pct", "agar_pct", "modulus_kpa", "modulus_sd_kpa", "human_tissue_kpa",
           "human_tissue_sd_kpa"]
    df[num] = df[num].astype(float)
    return df


@functools.lru_cache(maxsize=None)
def _materials() -> pd.DataFrame:
    df = _read("materials.csv", dtype={"recommended": bool})
    for col in ("additives", "preservative", "stability", "notes"):
        df[col] = df[col].fillna("")
    return df


def tissues() -> pd.DataFrame:
    """Thesis Table 1: acoustic properties of tissues.

    Reproduced in the thesis from Culjat et al. (2010), "A review of tissue
    substitutes for ultrasound imaging", Ultrasound Med. Biol. 36(6),
    861-873 (thesis ref. [33]).

    Returns
    -------
    pandas.DataFrame
        13 rows (Soft Tissue, Liver, Breast, Fat, Blood, Brain, Water,
        Bone Cortical, Bone Trabecular, Muscle, Tendon, Marrow, Air) and
        columns

        - ``tissue`` (str, as printed, e.g. "Bone, Cortical")
        - ``speed_m_per_s``
        - ``density_kg_per_m3``
        - ``attenuation_db_per_cm_mhz`` (dB/(cm MHz); but see Water)
        - ``impedance_mrayl`` (published, MRayl)
        - ``impedance_computed_mrayl`` (density * speed / 1e6, eq. 3,
          computed at load)
        - ``source``, ``note``

        Marrow's density and impedance and Air's attenuation are NaN ("-"
        in the thesis).

    Notes
    -----
    What is odd in the table (also in the ``note`` column):

    - Water's attenuation, 0.0022, is really in dB/(cm MHz^2): water's
      attenuation rises with f^2, so the per-MHz figure only holds at 1 MHz.
      The thesis's section 3.2 prints 0.022, which is ten times too high
      (errata E6; see :func:`phantomkit.water.attenuation_db_per_cm_mhz2`).
    - The published impedances of cortical bone (7.38 MRayl) and trabecular
      bone (1.45 MRayl) disagree with density * speed (6.87 and 1.99 MRayl);
      every other row agrees within 1 % (Air within the rounding of its one
      printed digit).
    """
    return _tissues().copy()


def tissue_names() -> list[str]:
    """Names of the 13 tissues of Table 1, as printed."""
    return _tissues()["tissue"].tolist()


def tissue(name: str) -> pd.Series:
    """One tissue of Table 1, looked up by name.

    Parameters
    ----------
    name : str
        Tissue name; case, blanks, hyphens, commas and word order are
        ignored ("soft tissue", "Soft-Tissue", "bone cortical",
        "cortical bone").

    Returns
    -------
    pandas.Series
        The row, indexed by the column names of :func:`tissues`; its
        ``name`` is the tissue as printed.

    Raises
    ------
    ValueError
        Unknown name; the message suggests the closest names.
    """
    df = _tissues()
    i = _lookup(name, df["tissue"].tolist(), "tissue", {})
    row = df.iloc[i].copy()
    row.name = df["tissue"].iloc[i]
    return row


def agar_gelatin() -> pd.DataFrame:
    """Thesis Table 2: agar-gelatin phantoms, elasticity and tissue types.

    From Dang et al. (2009), "Development of breast anthropomorphic phantoms
    for combined PET-ultrasound elastography imaging", IEEE NSS/MIC 2009,
    3088-3092 (thesis ref. [45]).

    Returns
    -------
    pandas.DataFrame
        5 rows; columns ``gelatin_pct``, ``agar_pct``, ``modulus_kpa`` and
        ``modulus_sd_kpa`` (Young's modulus of the phantom, mean and the
        "+-" figure, kPa), ``human_tissue_kpa`` and ``human_tissue_sd_kpa``
        (the tissue it is compared with; NaN where the thesis prints "-"),
        ``mechanical_tissue_type``, ``acoustic_tissue_type``, ``source``.

    Notes
    -----
    Percentage basis. The thesis does not state it for Table 2. For its own
    recipe (section 3.5) the percentages are per beaker, by mass of that
    beaker's solution: "110 g gelatine ... to 890 ml" is 110 g in 1000 g,
    i.e. 11 %, and "20 g agar ... to 980 ml" is 20 g in 1000 g, 2 %; not
    grams per 100 ml of water (110/890 = 12.4 %) and not per final volume
    (the two beakers together hold 5.5 % gelatin and 1 % agar) (errata
    E10). Presumably Table 2 uses the same convention; Dang et al. were
    not available to check.

    Order. The thesis text swaps the order of the two materials: "Agar and
    gelatin percentages ... are 11 % and 2 %" for soft tissue, and "15 % and
    5 %" for the cancer model, while the recipe has 110 g *gelatin* and 20 g
    *agar* and Table 2's cancer row is gelatin 15 %, agar 5 %. Read both as
    gelatin first.

    The modulus is not monotonic in the table (36 kPa at 2 %/1 %, 33 kPa at
    5 %/2 %); it is reproduced as printed.
    """
    return _agar_gelatin().copy()


def materials() -> pd.DataFrame:
    """Tissue-mimicking materials of thesis chapter III (sections 3.2-3.10).

    Returns
    -------
    pandas.DataFrame
        One row per material: water, water-ethanol, gelatin, agar,
        agar-gelatin, evaporated milk, PVA, paraffin, silicone, magnesium
        silicate. Columns:

        - ``material``
        - ``speed_min_m_per_s``, ``speed_max_m_per_s`` (min = max where the
          thesis gives one value; NaN where it gives none)
        - ``attenuation_min_db_per_cm_mhz``, ``attenuation_max_db_per_cm_mhz``
        - ``additives``: each additive and its effect, as in the thesis
        - ``preservative``, ``stability``
        - ``melting_point_c`` (NaN where not given)
        - ``recommended`` (bool; False for silicone, which the thesis calls
          "not preferable")
        - ``notes``, ``source`` (thesis section and reference numbers)

    Notes
    -----
    Every number is from thesis sections 3.2-3.10. Corrections are in
    ``notes``: water's attenuation is 0.0022 dB/(cm MHz^2), not the 0.022
    of section 3.2 (errata E6); the water-ethanol figure (1560 m/s at
    7.2 %) is inconsistent with eq. 7 (errata E5, see
    :mod:`phantomkit.ethanol`); the agar-gelatin percentages are per beaker
    and printed in swapped order (errata E10).
    """
    return _materials().copy()


def material_names() -> list[str]:
    """Names of the materials of :func:`materials`."""
    return _materials()["material"].tolist()


_MATERIAL_ALIASES = {
    "gelatine": "gelatin",
    "silicon": "silicone",
    "silicone rubber": "silicone",
    "polyvinyl alcohol": "PVA",
    "poly vinyl alcohol": "PVA",
    "pva cryogel": "PVA",
    "water ethanol mixture": "water-ethanol",
    "ethanol": "water-ethanol",
    "agar gelatine": "agar-gelatin",
    "gelatin agar": "agar-gelatin",
    "milk": "evaporated milk",
    "paraffin gel": "paraffin",
    "paraffine": "paraffin",
    "distilled water": "water",
}


def material(name: str) -> pd.Series:
    """One material of :func:`materials`, looked up by name.

    Parameters
    ----------
    name : str
        Material name; matching as for :func:`tissue`. A few spellings from
        the thesis are accepted too ("gelatine", "silicon", "polyvinyl
        alcohol").

    Returns
    -------
    pandas.Series
        The row; its ``name`` is the material name.

    Raises
    ------
    ValueError
        Unknown name; the message suggests the closest names.
    """
    df = _materials()
    names = df["material"].tolist()
    i = _lookup(name, names, "material", _MATERIAL_ALIASES)
    row = df.iloc[i].copy()
    row.name = names[i]
    return row


def _key(text: str) -> str:
    return normalize_key(re.sub(r"[,;:/()]", " ", text))


def _lookup(name, names: list[str], what: str, aliases: dict[str, str]) -> int:
    if not isinstance(name, str):
        raise TypeError(f"{what} name must be a string, got {name!r}")
    key = _key(name)
    keys = [_key(n) for n in names]
    if key in keys:
        return keys.index(key)
    alias = {_key(a): t for a, t in aliases.items()}
    if key in alias:
        return names.index(alias[key])
    bag = sorted(key.split())
    bags = [sorted(k.split()) for k in keys]
    if bag in bags:
        return bags.index(bag)
    raise unknown(what, name, names)

