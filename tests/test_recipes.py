"""Tests of phantomkit.recipes: every recipe of thesis chapter III, exact scaling.

Reference values are hand calculations written out here from the thesis
text (chapter III, sections 3.2-3.10), or come from a second source (the
JSON data read directly, phantomkit.ethanol / phantomkit.water, Table 2).
"""

from __future__ import annotations

import json
import math
from fractions import Fraction
from importlib import resources

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from phantomkit import ValidityWarning, ethanol, recipes, tables, water
from phantomkit.recipes import Recipe, get

ALL = ["water", "water-ethanol", "gelatin", "agar", "agar-gelatin", "agar-gelatin-inclusion",
       "evaporated-milk", "evaporated-milk-liquid", "evaporated-milk-solid", "pva", "paraffin",
       "silicone", "magnesium-silicate"]


def amt(r: Recipe, key: str) -> Fraction:
    return r.ingredient(key).amount


# ------------------------------------------------------------- the list
def test_every_recipe_of_chapter_iii_exists_and_prints():
    assert recipes.names() == ALL
    for name in ALL:
        r = get(name)
        assert r.name == name
        text = str(r)
        assert r.title in text and "Shopping list" in text and "Steps" in text
        assert "Expected properties" in text and r.source.startswith("thesis section")
        assert r.describe() == text
        assert isinstance(r.shopping_list(), str) and isinstance(r.step_list(), str)
        frame = r.to_frame()
        assert list(frame["key"]) == [i.key for i in r.ingredients]
        assert "{" not in text and "}" not in text  # every template placeholder rendered


def test_all_recipes_and_planner_recipes():
    assert [r.name for r in recipes.all_recipes()] == ALL
    planned = [r.name for r in recipes.planner_recipes()]
    assert "evaporated-milk" not in planned and "agar-gelatin-inclusion" not in planned
    assert set(planned) == set(ALL) - {"evaporated-milk", "agar-gelatin-inclusion"}


@pytest.mark.parametrize("alias,name", [
    ("agar-gelatin", "agar-gelatin"), ("Agar Gelatin", "agar-gelatin"),
    ("soft-tissue agar-gelatin", "agar-gelatin"), ("agar_gelatin", "agar-gelatin"),
    ("gelatine", "gelatin"), ("silicon", "silicone"), ("Polyvinyl Alcohol", "pva"),
    ("liquid evaporated milk", "evaporated-milk-liquid"), ("milk evaporated solid", "evaporated-milk-solid"),
    ("cancerous inclusion", "agar-gelatin-inclusion"), ("magnesium silicate", "magnesium-silicate"),
    ("WATER-ETHANOL", "water-ethanol"),
])
def test_lookup_is_case_hyphen_and_alias_insensitive(alias, name):
    assert get(alias).name == name


def test_unknown_recipe_suggests_closest():
    with pytest.raises(ValueError, match="agar-gelatin"):
        get("agar-gelatn")
    with pytest.raises(ValueError, match="unknown recipe"):
        get("chocolate")
    with pytest.raises(TypeError):
        get(3)


def test_amounts_come_from_the_json_data():
    # Second reading of the data file, independent of the module's parser:
    # every plain-number amount must appear unchanged at the base volume.
    path = resources.files("phantomkit").joinpath("data", "recipes.json")
    raw = json.loads(path.read_text(encoding="utf-8"))["recipes"]
    checked = 0
    for rec in raw:
        r = get(rec["name"])
        for ing in rec.get("ingredients", []):
            a = ing.get("amount")
            if a is not None and not str(a).startswith("="):
                assert amt(r, ing["key"]) == Fraction(str(a)), (rec["name"], ing["key"])
                checked += 1
    assert checked >= 15


# ------------------------------------------------- source amounts, by hand
def test_source_amounts_at_source_volumes():
    ag = get("agar-gelatin")
    assert ag.volume_l == 2
    assert [amt(ag, k) for k in ("water_a", "gelatin", "water_b", "agar", "benzalkonium")] == [890, 110, 980, 20, 10]
    g = get("gelatin")
    assert (g.volume_l, amt(g, "water"), amt(g, "gelatin"), amt(g, "benzalkonium")) == (1, 920, 80, 5)
    a = get("agar")
    assert [amt(a, k) for k in ("water", "agar", "n_propanol", "chlorhexidine")] == [860, 30, 107, 10]
    em = get("evaporated-milk")
    assert [amt(em, k) for k in ("margarine", "sugar", "skimmed_milk", "boiled_water")] == [55, 400, 480, 245]
    liq = get("evaporated-milk-liquid")
    assert [amt(liq, k) for k in ("evaporated_milk", "n_propanol", "water")] == [600, 30, 370]
    # thimerosal 1.33 ml per 800 ml evaporated milk: 1.33 * 600 / 800 = 0.9975 ml
    assert amt(liq, "thimerosal") == Fraction("0.9975")
    sol = get("evaporated-milk-solid")
    assert [amt(sol, k) for k in ("water", "n_propanol", "agar", "evaporated_milk")] == [644, 56, 28, 500]
    assert amt(sol, "thimerosal") == Fraction("1.33") * 500 / 800  # 0.83125 ml


def test_agar_gelatin_scaled_to_4_l_by_hand():
    # 4 l is twice the source's 2 l: 2 x 110 g = 220 g gelatin, 2 x 890 = 1780 ml,
    # 2 x 980 = 1960 ml water, 2 x 20 = 40 g agar, 2 x 10 = 20 ml benzalkonium chloride.
    r = get("agar-gelatin").scale(4)
    assert r.volume_l == 4
    assert amt(r, "gelatin") == 220 and amt(r, "water_a") == 1780
    assert amt(r, "water_b") == 1960 and amt(r, "agar") == 40 and amt(r, "benzalkonium") == 20
    shop = r.shopping_list()
    assert "3740 ml" in shop  # 1780 + 1960 ml water, aggregated over the two beakers
    assert "220 g" in shop and "40 g" in shop and "20 ml" in shop


def test_step_text_carries_the_scaled_amounts_times_and_temperatures_do_not_scale():
    base = get("agar-gelatin")
    r = base.scale(4)
    texts = [s.text for s in r.steps]
    assert any("Add 220 g gelatin to 1780 ml water at 55 °C" in t for t in texts)
    assert any("Add 40 g agar to 1960 ml water at 80 °C" in t for t in texts)
    assert any("20 ml benzalkonium chloride" in t for t in texts)
    assert not any("110 g" in t or "890 ml" in t for t in texts)
    assert [(s.temp_c, s.duration_min) for s in r.steps] == [(s.temp_c, s.duration_min) for s in base.steps]
    half = get("gelatin").scale(0.5)  # 460 ml water, 40 g gelatin, 2.5 ml preservative
    assert "Heat 460 ml distilled water to 60 °C" in half.steps[0].text
    assert "Add 40 g gelatin" in half.steps[1].text
    assert "2.5 ml benzalkonium chloride" in half.step_list()


def test_display_rounding_only():
    r = get("gelatin").scale(Fraction(1, 3))  # 920/3 = 306.666... ml, 80/3 = 26.666... g
    assert amt(r, "water") == Fraction(920, 3)
    assert r.ingredient("water").display() == "307 ml"
    assert r.ingredient("gelatin").display() == "26.7 g"
    assert r.ingredient("benzalkonium").display() == "1.7 ml"  # 5/3 ml to 0.1 ml


# ----------------------------------------------------------- errata E10
def test_errata_e10_agar_gelatin_percentages_are_per_beaker():
    r = get("agar-gelatin")
    # by hand: 110 g in 890 ml water -> 110 / (890 + 110) = 11 % w/w of beaker A;
    # 20 g in 980 ml -> 20 / 1000 = 2 % w/w of beaker B; combined: 110 / 2000, 20 / 2000
    assert r.concentration("gelatin_beaker").fraction == Fraction(110, 890 + 110)
    assert r.concentration("agar_beaker").fraction == Fraction(20, 980 + 20)
    assert r.concentration("gelatin_combined").fraction == Fraction(110, 2000)
    assert r.concentration("agar_combined").fraction == Fraction(20, 2000)
    assert r.concentration("gelatin_per_water").fraction == Fraction(110, 890)  # 12.4 %, NOT the basis
    assert "w/w of beaker A" in r.concentration("gelatin_beaker").basis
    assert "NOT the basis" in r.concentration("gelatin_per_water").basis
    text = " ".join(r.notes)
    assert "Errata E10" in text and "per beaker" in text and "not per final volume" in text
    assert "110/(890+110) = 11 % w/w of beaker A" in text and "20/(980+20) = 2 % w/w of beaker B" in text
    assert any("swaps the order" in e for e in r.errata)
    assert r.params == {"gelatin_pct": 11, "agar_pct": 2}
    # the statement stays true after scaling: percentages are scale-invariant
    big = r.scale(4)
    assert big.concentration("gelatin_beaker").fraction == Fraction(11, 100)
    assert "gelatin 11 % w/w of beaker A" in " ".join(big.notes)


def test_errata_e10_solid_evaporated_milk_surplus_is_stated():
    r = get("evaporated-milk-solid")
    # prepared: 644 + 56 = 700 ml; used 500 ml; surplus 200 ml = 2/7 of it;
    # agar actually used: 28 g * 500 / 700 = 20 g (2 % w/v of the 1 l phantom)
    assert r.quantity("agar_solution_prepared") == 700
    assert amt(r, "agar_solution_used") == 500
    assert r.quantity("agar_solution_surplus") == 200
    assert r.quantity("agar_used") == 20 and r.quantity("agar_surplus") == 8
    assert r.quantity("n_propanol_used") == 40 and r.quantity("water_used") == 460
    assert r.concentration("surplus_fraction").fraction == Fraction(2, 7)
    assert r.concentration("agar_in_phantom").fraction == Fraction(2, 100)
    note = " ".join(r.notes)
    assert "Errata E10" in note and "700 ml" in note and "500 ml" in note and "200 ml" in note
    assert "surplus" in note
    assert r.ingredient("agar_solution_used").intermediate
    shop = r.shopping_list()
    assert "agar solution" not in shop  # made within the recipe, not bought
    assert "644 ml" in shop and "56 ml" in shop and "28 g" in shop and "500 ml" in shop
    # scaled: honest amounts for 3 l -> prepare 2100 ml, use 1500 ml, 600 ml left over
    big = r.scale(3)
    assert big.quantity("agar_solution_prepared") == 2100
    assert big.quantity("agar_solution_surplus") == 600
    assert any("1500 ml of the agar solution; 600 ml of agar solution (with 24 g agar) is left over" in s.text
               for s in big.steps)


def test_every_percentage_carries_its_basis():
    bases = ("w/w", "w/v", "v/v", "of the", "basis not stated", "of beaker")
    for r in recipes.all_recipes():
        for c in r.concentrations:
            assert any(b in c.basis for b in bases), (r.name, c.key, c.basis)
        spec = r._spec
        levels = list(spec.params.values()) + [o.level for o in spec.options.values() if o.level]
        for p in levels:
            if "%" in p.unit:
                assert p.basis and any(b in p.unit + " " + p.basis for b in bases + ("of the",)), (r.name, p.name)
        for i in r.ingredients:
            if "%" in i.unit:
                assert i.basis, (r.name, i.key)


# ---------------------------------------------------------- exact scaling
@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(ALL),
       v=st.floats(min_value=0.01, max_value=50, allow_nan=False, allow_infinity=False),
       k=st.floats(min_value=0.01, max_value=100, allow_nan=False, allow_infinity=False))
def test_scale_round_trip_is_exact(name, v, k):
    r = get(name).scale(v)
    assert r.scale(k * v).scale(v) == r
    assert r.volume_l == Fraction(str(v))


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(ALL),
       x=st.fractions(min_value=Fraction(1, 1000), max_value=1000))
def test_scaled_amounts_are_exactly_proportional(name, x):
    base = get(name)
    r = base.scale(x)
    factor = x / base.volume_l
    for b, s in zip(base.ingredients, r.ingredients):
        if b.amount is None:
            assert s.amount is None
        elif b.scales:
            assert s.amount == b.amount * factor
        else:
            assert s.amount == b.amount


def test_scale_rejects_bad_volumes():
    r = get("gelatin")
    for bad in (0, -1, 0.0, float("nan"), float("inf"), Fraction(-1, 2)):
        with pytest.raises(ValueError, match="volume_l"):
            r.scale(bad)
    with pytest.raises(TypeError):
        r.scale("2")
    with pytest.raises(TypeError):
        r.scale(True)


def test_recipe_is_frozen_and_hashable():
    r = get("agar")
    with pytest.raises(AttributeError):
        r.name = "x"
    assert hash(r) == hash(get("agar").scale(1))


# ------------------------------------------------------------- additives
def test_gelatin_metamucil_and_graphite():
    g = get("gelatin")
    m = g.with_additive("metamucil")
    # 4 % w/v of 1 l = 40 g; attenuation 0.54 dB/(cm MHz) [40]
    assert amt(m, "metamucil") == 40 and m.expected.attenuation_db_per_cm_mhz == pytest.approx(0.54)
    half = g.with_additive("Metamucil", 2)  # linear: 0.12 + (0.54 - 0.12) / 2 = 0.33
    assert half.expected.attenuation_db_per_cm_mhz == pytest.approx(0.33)
    gr = g.with_additive("graphite")  # 0.073 g/cm^3 x 1000 cm^3 = 73 g
    assert amt(gr, "graphite") == 73 and gr.expected.attenuation_db_per_cm_mhz == pytest.approx(0.54)
    assert not gr.expected.extrapolated
    with pytest.warns(ValidityWarning, match="graphite 0.2311 g/cm³ lies outside"):
        far = g.with_additive("graphite", 0.2311)  # near the 1.45 maximum, beyond the source's amount
    assert far.expected.attenuation_db_per_cm_mhz == pytest.approx(0.12 + 0.42 * 0.2311 / 0.073)
    assert far.expected.attenuation_db_per_cm_mhz <= 1.45 and far.expected.extrapolated
    with pytest.raises(ValueError, match="alternatives"):
        m.with_additive("graphite")
    with pytest.raises(ValueError, match="must lie in"):
        g.with_additive("metamucil", 5)
    assert "metamucil" not in {n for n, _ in m.without_additive("metamucil").additives}
    assert m.without_additive("metamucil") == g


def test_gelatin_n_propanol_replaces_water_and_raises_speed():
    g = get("gelatin")
    with pytest.raises(ValueError, match="no default"):
        g.with_additive("n-propanol")
    p = g.with_additive("propanol", 8.2)
    # 8.2 % v/v of 1 l = 82 ml, taken from the 920 ml of water -> 838 ml
    assert amt(p, "n_propanol") == 82 and amt(p, "water") == 838
    assert p.expected.speed_m_per_s == pytest.approx(1520 + 5 * 8.2)  # 1561 m/s
    assert g.with_additive("n-propanol", 26).expected.speed_m_per_s == pytest.approx(1650)
    with pytest.raises(ValueError):
        g.with_additive("n-propanol", 27)
    assert any("82 ml n-propanol" in s.text for s in p.steps)


def test_formalin_and_cacl2():
    g = get("gelatin")
    f = g.with_additive("formalin")
    assert amt(f, "formalin") == 3 and f.expected.melting_point_c == 78
    keys = [s.key for s in f.steps]
    assert keys.index("formalin") == keys.index("cool") - 1  # added at 37 °C on the way down to 25 °C
    assert f.steps[keys.index("formalin")].temp_c == 37
    with pytest.raises(ValueError, match="fixed amount"):
        g.with_additive("formalin", 5)
    c = g.with_additive("calcium chloride")
    # 0.5 mol/l x 110.98 g/mol = 55.49 g/l; dihydrate 0.5 x 147.01 = 73.505 g/l
    assert amt(c, "cacl2_anhydrous") == Fraction("55.49")
    assert amt(c, "cacl2_dihydrate") == Fraction("73.505")
    assert c.ingredient("cacl2_anhydrous").unit == "g/l of bath"
    big = c.scale(5)  # per litre of bath: does not scale with the gel
    assert amt(big, "cacl2_anhydrous") == Fraction("55.49")
    assert c.steps[-1].duration_min == 24 * 60
    # order of applying additives does not matter
    assert g.with_additive("cacl2").with_additive("formalin") == g.with_additive("formalin").with_additive("cacl2")


def test_unknown_additive_and_parameter():
    with pytest.raises(ValueError, match="metamucil"):
        get("gelatin").with_additive("metamucill")
    with pytest.raises(ValueError, match="no additives"):
        get("water").with_additive("salt")
    with pytest.raises(ValueError, match="gelatin_pct"):
        get("agar-gelatin").with_params(gelatine_pct=5)
    with pytest.raises(ValueError, match="no parameters"):
        get("gelatin").with_params(x=1)
    with pytest.raises(TypeError):
        get("agar").with_params(n_propanol_pct="10")


def test_agar_gelatin_composition_and_cellulose():
    r = get("agar-gelatin").with_params(gelatin_pct=5, agar_pct=2)
    # per beaker of 1000 g (2 l batch): 50 g gelatin + 950 ml, 20 g agar + 980 ml
    assert [amt(r, k) for k in ("gelatin", "water_a", "agar", "water_b")] == [50, 950, 20, 980]
    assert r.expected.elasticity_kpa == 33  # Table 2 row 5 % / 2 %
    c = get("agar-gelatin").with_additive("cellulose").scale(4)
    assert amt(c, "cellulose") == 10
    keys = [s.key for s in c.steps]
    assert keys.index("cellulose") == keys.index("cool") - 1 and c.steps[keys.index("cellulose")].temp_c == 45


def test_agar_n_propanol_parameter():
    r = get("agar").with_params(n_propanol_pct=14.9)
    # 149 ml n-propanol; water + n-propanol stay 967 ml -> 818 ml water
    assert amt(r, "n_propanol") == 149 and amt(r, "water") == 818
    assert r.expected.speed_m_per_s == pytest.approx(1540 + 5 * (14.9 - 10.7))
    with pytest.raises(ValueError):
        get("agar").with_params(n_propanol_pct=30)


def test_pva_cycles_and_enamel_paint():
    p = get("pva")
    # attenuation after cycles 1-4 (thesis 3.7), with and without 0.8 % enamel paint
    plain = [p.with_params(cycles=n).expected.attenuation_db_per_cm_mhz for n in (1, 2, 3, 4)]
    paint = [p.with_additive("enamel paint").with_params(cycles=n).expected.attenuation_db_per_cm_mhz
             for n in (1, 2, 3, 4)]
    assert plain == [0.075, 0.12, 0.21, 0.22] and paint == [0.11, 0.18, 0.25, 0.28]
    assert p.expected.speed_m_per_s == (1520, 1610)
    with pytest.raises(ValueError):
        p.with_params(cycles=5)
    with pytest.raises(ValueError, match="whole number"):
        p.with_params(cycles=2.5)
    pva = p.ingredient("pva")
    assert not pva.from_source and "not from the source" in pva.note.lower()
    assert "not from the source" in p.shopping_list()


# ------------------------------------------------------------- water(-ethanol)
def test_water_expected_speed_published_values():
    # errata E6: 1482.35, 1496.70, 1523.66 m/s at 20, 25, 37 C (within 0.05 m/s)
    assert get("water").expected.speed_m_per_s == pytest.approx(1496.70, abs=0.05)
    assert get("water").with_params(temp_c=20).expected.speed_m_per_s == pytest.approx(1482.35, abs=0.05)
    assert get("water").with_params(temp_c=37).expected.speed_m_per_s == pytest.approx(1523.66, abs=0.05)
    assert get("water").expected.attenuation_db_per_cm_mhz == 0.0022
    assert any("0.022" in e and "errata E6" in e for e in get("water").errata)
    assert any(s.duration_min == (480, 600) for s in get("water").steps)  # rest 8-10 h


def test_water_ethanol_default_1560_at_25():
    r = get("water-ethanol")
    assert r is not None and r.params["speed_m_per_s"] == 1560 and r.params["temp_c"] == 25
    f = float(r.quantity("ethanol_fraction"))
    assert f == pytest.approx(0.1269, abs=5e-4)  # corrected model (phantomkit.ethanol docs)
    assert ethanol.sound_speed(f, 25.0) == pytest.approx(1560.0, abs=1e-6)
    e, w = amt(r, "ethanol"), amt(r, "water")
    assert float(e + w) == pytest.approx(1000.0) and float(e) / 1000 == pytest.approx(f, rel=1e-12)
    assert r.expected.speed_m_per_s == pytest.approx(1560.0, abs=1e-6)
    # errata E5 stated
    err = " ".join(r.errata)
    assert "7.2 ml" in err and "72 ml" in err and "errata E5" in err
    assert recipes.water_ethanol(1560, temp_c=25) == r
    big = recipes.water_ethanol(1540, temp_c=20, volume_l=2)
    assert float(big.quantity("speed_m_per_s")) == pytest.approx(1540.0, abs=1e-6)
    assert float(amt(big, "ethanol") + amt(big, "water")) == pytest.approx(2000.0)


def test_water_ethanol_fraction_instead_of_speed():
    r = get("water-ethanol").with_params(ethanol_fraction=0.072)
    assert amt(r, "ethanol") == pytest.approx(72.0) and amt(r, "water") == pytest.approx(928.0)
    assert r.params["speed_m_per_s"] is None
    assert r.expected.speed_m_per_s == pytest.approx(ethanol.sound_speed(0.072, 25.0))
    with pytest.raises(ValueError, match="either"):
        get("water-ethanol").with_params(ethanol_fraction=0.1, speed_m_per_s=1550)
    with pytest.raises(ValueError, match="cannot be reached"):
        get("water-ethanol").with_params(speed_m_per_s=1700)
    with pytest.raises(ValueError):
        get("water-ethanol").with_params(temp_c=90)  # ethanol boils at 78 C


# ---------------------------------------------------------------- the rest
def test_silicone_is_a_documented_non_recommendation():
    s = get("silicone")
    assert s.recommended is False
    assert "NOT RECOMMENDED" in s.recommendation and "1059-1142" in s.recommendation
    assert "NOT RECOMMENDED" in str(s)
    assert s.expected.speed_m_per_s == (1059, 1142) and s.expected.attenuation_db_per_cm_mhz == (0.84, 1.72)
    gl = s.with_additive("glycerol")
    assert gl.expected.speed_m_per_s == 1180 and gl.expected.attenuation_db_per_cm_mhz == 1.72
    assert s.with_additive("silicone oil").expected.attenuation_db_per_cm_mhz == 0.84
    assert [r.name for r in recipes.all_recipes() if not r.recommended] == ["silicone"]


def test_missing_amounts_are_said_not_invented():
    for name in ("paraffin", "magnesium-silicate", "silicone"):
        r = get(name)
        assert all(i.amount is None for i in r.ingredients if i.key in ("paraffin", "magnesium_silicate", "silicone"))
        assert "not given by the source" in r.shopping_list()
        assert "no" in r.basis.lower() and "source" in r.basis.lower()
    assert "NOT FROM THE SOURCE" in get("paraffin").basis


def test_paraffin_attenuation_unit_correction():
    # Vieira et al. 2013 [48]: 0.32-2.04 dB/cm at 7.5 MHz -> / 7.5 MHz
    lo, hi = get("paraffin").expected.attenuation_db_per_cm_mhz
    assert lo == pytest.approx(0.32 / 7.5, abs=1e-4) and hi == pytest.approx(2.04 / 7.5, abs=1e-3)
    assert get("paraffin").expected.speed_m_per_s == (1425, 1480)
    assert any("7.5 MHz" in e for e in get("paraffin").errata)


def test_magnesium_silicate_additives():
    m = get("magnesium-silicate")
    assert m.expected.speed_m_per_s == 1458 and m.expected.attenuation_db_per_cm_mhz == 0.04
    for add in ("n-propanol", "magnesium", "tetrasodium pyrophosphate"):
        assert m.with_additive(add).expected.speed_m_per_s == pytest.approx(1520)
    assert m.with_additive("graphite").expected.attenuation_db_per_cm_mhz == pytest.approx(0.52)
    with pytest.warns(ValidityWarning, match="graphite 9.4 g per 100 g lies outside"):
        assert m.with_additive("graphite", 9.375).expected.attenuation_db_per_cm_mhz == pytest.approx(0.94)
    with pytest.raises(ValueError, match="alternatives"):
        m.with_additive("n-propanol").with_additive("tspp")
    assert m.with_additive("graphite").ingredient("graphite").unit == "g per 100 g magnesium silicate"


def test_speed_ranges_agree_with_tables_materials():
    # second source of the same thesis numbers: phantomkit.tables.materials()
    mat = tables.materials().set_index("material")
    for name, row in (("pva", "PVA"), ("paraffin", "paraffin"), ("silicone", "silicone")):
        assert get(name).expected.speed_m_per_s == (mat.loc[row, "speed_min_m_per_s"],
                                                     mat.loc[row, "speed_max_m_per_s"])
    assert get("gelatin").expected.speed_m_per_s == mat.loc["gelatin", "speed_min_m_per_s"]
    assert get("magnesium-silicate").expected.speed_m_per_s == mat.loc["magnesium silicate", "speed_min_m_per_s"]
    assert bool(mat.loc["silicone", "recommended"]) == get("silicone").recommended


# ------------------------------------------------------------------ Table 2
def test_table2_modulus_and_compositions():
    assert recipes.table2_modulus(5, 2) == 33
    assert recipes.table2_modulus(15, 5) == 117
    assert recipes.table2_modulus(3.5, 1.5) == pytest.approx((36 + 33) / 2)  # half way between rows 2 and 3
    assert recipes.table2_modulus(11, 2) is None  # the source's recipe is not on the table
    comps = recipes.table2_compositions(33)
    assert (Fraction(5), Fraction(2), Fraction(0)) in comps
    # 50 kPa lies only between 5/2 (33) and 12/4 (73): t = 17/40
    (g, a, off), = recipes.table2_compositions(50)
    assert (g, a) == (5 + 7 * Fraction(17, 40), 2 + 2 * Fraction(17, 40)) and off == Fraction(17, 40)
    assert recipes.table2_compositions(500) == [(Fraction(15), Fraction(5), Fraction(0))]
    assert recipes.table2_compositions(1) == [(Fraction(1), Fraction(1, 2), Fraction(0))]
    with pytest.raises(ValueError):
        recipes.table2_compositions(-3)


def test_inclusion_recipe():
    r = get("agar-gelatin-inclusion")
    # 15 % w/w of a 1000 g beaker = 150 g gelatin + 850 ml; 5 % = 50 g agar + 950 ml
    assert [amt(r, k) for k in ("gelatin", "water_a", "agar", "water_b")] == [150, 850, 50, 950]
    assert r.expected.elasticity_kpa == 117
    texts = " ".join(s.text for s in r.steps)
    assert "delrin" in texts and "stretch film" in texts and "30 °C" in texts
    assert any(s.duration_min == 300 for s in r.steps)  # fridge >= 5 h
    assert "the source gives only the percentages" in r.basis.lower()


def test_to_frame_columns_and_values():
    f = get("agar-gelatin").scale(4).to_frame()
    assert {"group", "ingredient", "amount", "unit", "basis", "from_source"} <= set(f.columns)
    row = f.set_index("key").loc["gelatin"]
    assert row["amount"] == 220.0 and row["unit"] == "g" and row["group"] == "beaker A (gelatin)"
    assert math.isnan(get("paraffin").to_frame()["amount"].iloc[0])


def test_water_model_is_the_water_module():
    # the water recipe's expected speed is phantomkit.water's, at any temperature
    for t in (10.0, 22.5, 30.0):
        assert get("water").with_params(temp_c=t).expected.speed_m_per_s == water.sound_speed(t)
