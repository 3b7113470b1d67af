"""Tests for phantomkit.tables (thesis Tables 1 and 2, chapter III materials)."""

import math

import numpy as np
import pandas as pd
import pytest

from phantomkit import tables

TABLE1_NAMES = ["Soft Tissue", "Liver", "Breast", "Fat", "Blood", "Brain", "Water",
                "Bone, Cortical", "Bone, Trabecular", "Muscle", "Tendon", "Marrow", "Air"]

# Thesis Table 1 as printed: speed, density, attenuation, impedance ("-" -> nan)
TABLE1 = {
    "Soft Tissue": (1561, 1043, 0.54, 1.63),
    "Liver": (1595, 1060, 0.5, 1.69),
    "Breast": (1510, 1020, 0.75, 1.54),
    "Fat": (1478, 950, 0.48, 1.40),
    "Blood": (1584, 1060, 0.2, 1.68),
    "Brain": (1560, 1040, 0.6, 1.62),
    "Water": (1480, 1000, 0.0022, 1.48),
    "Bone, Cortical": (3476, 1975, 6.9, 7.38),
    "Bone, Trabecular": (1886, 1055, 9.94, 1.45),
    "Muscle": (1547, 1050, 1.09, 1.62),
    "Tendon": (1670, 1100, 4.7, 1.84),
    "Marrow": (1435, math.nan, 0.5, math.nan),
    "Air": (330, 1.2, math.nan, 0.0004),
}


def _same(a, b):
    return (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b)


def test_tissues_shape_and_columns():
    df = tables.tissues()
    assert len(df) == 13
    assert list(df.columns) == ["tissue", "speed_m_per_s", "density_kg_per_m3",
                                "attenuation_db_per_cm_mhz", "impedance_mrayl",
                                "impedance_computed_mrayl", "source", "note"]
    assert df["tissue"].tolist() == TABLE1_NAMES
    assert tables.tissue_names() == TABLE1_NAMES


def test_units_in_numeric_column_names():
    unit_tokens = ("_m_per_s", "_kg_per_m3", "_db_per_cm_mhz", "_mrayl", "_kpa", "_pct", "_c")
    for df in (tables.tissues(), tables.agar_gelatin(), tables.materials()):
        for col in df.select_dtypes("number").columns:
            assert col.endswith(unit_tokens), col


@pytest.mark.parametrize("name", TABLE1_NAMES)
def test_table1_values_as_printed(name):
    row = tables.tissue(name)
    expected = TABLE1[name]
    got = (row.speed_m_per_s, row.density_kg_per_m3, row.attenuation_db_per_cm_mhz, row.impedance_mrayl)
    for g, e in zip(got, expected):
        assert _same(g, e), (name, got, expected)


def test_soft_tissue_key_values():
    st_ = tables.tissue("soft tissue")
    assert st_["speed_m_per_s"] == 1561
    assert st_["density_kg_per_m3"] == 1043
    assert st_["attenuation_db_per_cm_mhz"] == 0.54
    assert st_["impedance_mrayl"] == 1.63
    assert "Culjat" in st_["source"] and "[33]" in st_["source"]


def test_missing_values_are_nan():
    df = tables.tissues().set_index("tissue")
    assert np.isnan(df.loc["Marrow", "density_kg_per_m3"])
    assert np.isnan(df.loc["Marrow", "impedance_mrayl"])
    assert np.isnan(df.loc["Marrow", "impedance_computed_mrayl"])
    assert np.isnan(df.loc["Air", "attenuation_db_per_cm_mhz"])
    assert df.drop(index=["Marrow", "Air"])[["speed_m_per_s", "density_kg_per_m3",
                                            "attenuation_db_per_cm_mhz"]].notna().all().all()


def test_impedance_computed_matches_published_except_bones():
    df = tables.tissues().set_index("tissue")
    # second method: rho * c by hand for soft tissue: 1043 * 1561 = 1628123 -> 1.628 MRayl
    assert df.loc["Soft Tissue", "impedance_computed_mrayl"] == pytest.approx(1.628123)
    for name in TABLE1_NAMES:
        z_pub = df.loc[name, "impedance_mrayl"]
        z = df.loc[name, "impedance_computed_mrayl"]
        if name in ("Bone, Cortical", "Bone, Trabecular") or np.isnan(z_pub):
            continue
        if name == "Air":  # published to one significant figure: 0.0004 +- 0.00005
            assert abs(z - z_pub) <= 0.00005
            continue
        assert abs(z - z_pub) / z_pub < 0.01, name
    # the two bones disagree (thesis Table 1 vs rho * c: 7.38 vs 6.87, 1.45 vs 1.99)
    assert df.loc["Bone, Cortical", "impedance_computed_mrayl"] == pytest.approx(6.87, abs=0.005)
    assert df.loc["Bone, Trabecular", "impedance_computed_mrayl"] == pytest.approx(1.99, abs=0.005)
    for bone in ("Bone, Cortical", "Bone, Trabecular"):
        rel = abs(df.loc[bone, "impedance_computed_mrayl"] / df.loc[bone, "impedance_mrayl"] - 1)
        assert rel > 0.05
        assert "disagrees" in df.loc[bone, "note"]


def test_water_note_explains_mhz2():
    note = tables.tissue("water")["note"]
    assert "MHz^2" in note and "0.022" in note


@pytest.mark.parametrize("query, expected", [
    ("soft tissue", "Soft Tissue"),
    ("Soft-Tissue", "Soft Tissue"),
    ("  SOFT_tissue ", "Soft Tissue"),
    ("Bone, Cortical", "Bone, Cortical"),
    ("bone cortical", "Bone, Cortical"),
    ("cortical bone", "Bone, Cortical"),
    ("bone-trabecular", "Bone, Trabecular"),
    ("air", "Air"),
])
def test_tissue_lookup_is_forgiving(query, expected):
    assert tables.tissue(query).name == expected
    assert tables.tissue(query)["tissue"] == expected


def test_tissue_lookup_unknown_suggests():
    with pytest.raises(ValueError, match="Liver"):
        tables.tissue("livr")
    with pytest.raises(ValueError, match="Muscle"):
        tables.tissue("musle")
    with pytest.raises(TypeError):
        tables.tissue(3)


def test_returned_frames_are_copies():
    df = tables.tissues()
    df.loc[0, "speed_m_per_s"] = 0
    assert tables.tissues().loc[0, "speed_m_per_s"] == 1561
    row = tables.tissue("liver")
    row["speed_m_per_s"] = 0
    assert tables.tissue("liver")["speed_m_per_s"] == 1595


# ------------------------------------------------------------------ Table 2
def test_agar_gelatin_table():
    df = tables.agar_gelatin()
    assert len(df) == 5
    assert list(df.columns) == ["gelatin_pct", "agar_pct", "modulus_kpa", "modulus_sd_kpa",
                                "human_tissue_kpa", "human_tissue_sd_kpa",
                                "mechanical_tissue_type", "acoustic_tissue_type", "source"]
    assert df["gelatin_pct"].tolist() == [1, 2, 5, 12, 15]
    assert df["agar_pct"].tolist() == [0.5, 1, 2, 4, 5]
    assert df["modulus_kpa"].tolist() == [22, 36, 33, 73, 117]
    assert df["modulus_sd_kpa"].tolist() == [2, 2, 1, 9, 8]
    h = df["human_tissue_kpa"].tolist()
    assert h[0] == 19 and h[2] == 33 and h[4] == 99
    assert np.isnan(h[1]) and np.isnan(h[3])
    assert df["human_tissue_sd_kpa"].iloc[[0, 2, 4]].tolist() == [7, 1, 33]
    assert df["mechanical_tissue_type"].tolist() == ["Fat", "Fat/Glandular", "Glandular",
                                                     "Cancer", "Cancer/Fibrous"]
    assert df["acoustic_tissue_type"].tolist() == ["Fat", "Fat", "Fat/Glandular",
                                                   "Glandular", "Cancer"]
    assert df["source"].str.contains("Dang").all() and df["source"].str.contains(r"\[45\]").all()


def test_agar_gelatin_recipe_percent_basis_matches_docstring():
    # The soft-tissue recipe: 110 g gelatin + 890 ml water, 20 g agar + 980 ml water.
    # Per beaker by mass: 110/1000 = 11 %, 20/1000 = 2 % (not 110/890 = 12.4 %).
    assert 110 / (110 + 890) == pytest.approx(0.11)
    assert 20 / (20 + 980) == pytest.approx(0.02)
    doc = tables.agar_gelatin.__doc__
    assert "per beaker" in doc and "swaps" in doc


# ---------------------------------------------------------------- materials
MATERIALS = ["water", "water-ethanol", "gelatin", "agar", "agar-gelatin", "evaporated milk",
             "PVA", "paraffin", "silicone", "magnesium silicate"]


def test_materials_rows_and_columns():
    df = tables.materials()
    assert df["material"].tolist() == MATERIALS
    assert tables.material_names() == MATERIALS
    assert list(df.columns) == ["material", "speed_min_m_per_s", "speed_max_m_per_s",
                                "attenuation_min_db_per_cm_mhz", "attenuation_max_db_per_cm_mhz",
                                "additives", "preservative", "stability", "melting_point_c",
                                "recommended", "notes", "source"]
    assert df["recommended"].dtype == bool
    assert df.set_index("material")["recommended"].to_dict() == {
        m: (m != "silicone") for m in MATERIALS}
    assert (df["source"].str.contains("thesis 3.")).all()


@pytest.mark.parametrize("name, smin, smax, amin, amax", [
    ("water", 1480, 1480, 0.0022, 0.0022),
    ("gelatin", 1520, 1520, 0.12, 0.12),
    ("agar", 1498, 1600, 0.3, 2.0),
    ("evaporated milk", 1547, 1547, 0.8, 0.8),
    ("PVA", 1520, 1610, 0.075, 0.28),
    ("paraffin", 1425, 1480, 0.32, 2.04),
    ("silicone", 1059, 1142, 0.84, 1.72),
    ("magnesium silicate", 1458, 1458, 0.04, 0.04),
])
def test_material_numbers_from_chapter_iii(name, smin, smax, amin, amax):
    r = tables.material(name)
    assert (r.speed_min_m_per_s, r.speed_max_m_per_s) == (smin, smax)
    assert r.attenuation_min_db_per_cm_mhz == pytest.approx(amin)
    assert r.attenuation_max_db_per_cm_mhz == pytest.approx(amax)
    assert r.speed_min_m_per_s <= r.speed_max_m_per_s


def test_material_additives_and_details():
    g = tables.material("gelatine")
    assert "n-propanol" in g.additives and "1650" in g.additives
    assert "metamucil 4 %" in g.additives and "0.54" in g.additives
    assert "0.073 g/cm^3" in g.additives and "1.45" in g.additives
    assert "benzalkonium" in g.preservative
    assert tables.material("paraffin").melting_point_c == 80
    assert tables.material("evaporated milk").melting_point_c == 80
    assert "thimerosal" in tables.material("evaporated milk").preservative
    assert "1180" in tables.material("silicon").additives
    assert "0.94" in tables.material("magnesium silicate").additives
    assert "thixotropic" in tables.material("magnesium silicate").stability
    we = tables.material("water ethanol")
    assert we.speed_min_m_per_s == 1560 and np.isnan(we.attenuation_min_db_per_cm_mhz)
    assert "errata E5" in we.notes
    ag = tables.material("Agar-Gelatin")
    assert np.isnan(ag.speed_min_m_per_s) and "swapped" in ag.notes
    assert "0.022" in tables.material("water").notes


def test_material_lookup_unknown_suggests():
    with pytest.raises(ValueError, match="paraffin"):
        tables.material("parafin")
    assert tables.material("Polyvinyl Alcohol").name == "PVA"
    assert tables.material("MAGNESIUM-SILICATE").name == "magnesium silicate"


def test_data_files_are_shipped_csv():
    from importlib import resources

    for f in ("tissues.csv", "agar_gelatin.csv", "materials.csv"):
        p = resources.files("phantomkit").joinpath("data", f)
        assert p.is_file()
        assert isinstance(pd.read_csv(p.open()), pd.DataFrame)
