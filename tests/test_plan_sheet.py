"""Issue 11: the fabrication sheet (phantomkit.fabrication) and the recipes' safety notes.

Amounts are worked by hand from thesis chapter III (section 3.3: 920 ml water
+ 80 g gelatin + 5 ml benzalkonium chloride per litre; n-propanol replaces
the same volume of water; Metamucil 4 % w/v); times from the recipes' steps.
"""

from __future__ import annotations

import json
import warnings

import pytest

from phantomkit import ValidityWarning, fabrication, recipes
from phantomkit.cli import main
from phantomkit.fabrication import FabricationSheet, fabrication_sheet
from phantomkit.planner import plan


def item(sheet: FabricationSheet, name: str):
    hits = [i for i in sheet.items if i.name == name]
    assert len(hits) == 1, [i.name for i in sheet.items]
    return hits[0]


def quiet_plan(*args, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return plan(*args, **kw)


def test_gelatin_sheet_amounts_by_hand():
    r = recipes.get("gelatin").with_additive("metamucil").with_additive("n-propanol", 8.2).scale(2)
    s = r.sheet(use_temp_c=22)
    # 2 l: n-propanol 8.2 % v/v = 164 ml, water 2 x 920 - 164 = 1676 ml, gelatin 160 g, Metamucil 80 g,
    # benzalkonium chloride 10 ml
    assert item(s, "n-propanol").volume_ml == pytest.approx(164)
    assert item(s, "n-propanol").mass_g == pytest.approx(164 * 0.803)  # 20 C density, for weighing
    assert item(s, "distilled water").volume_ml == pytest.approx(1676)
    assert item(s, "gelatin").mass_g == 160 and item(s, "gelatin").volume_ml is None
    assert item(s, "Metamucil (psyllium husk powder)").mass_g == 80
    assert item(s, "benzalkonium chloride").volume_ml == 10
    # what the source leaves open is said where it is bought
    assert "Bloom" in item(s, "gelatin").buy and "concentration" in item(s, "benzalkonium chloride").buy
    assert s.fabrication_ready and not s.missing and s.volume_l == 2 and s.use_temp_c == 22


@pytest.mark.parametrize("name", [n for n in recipes.names() if recipes.get(n).fabrication_ready])
def test_every_solid_has_a_mass_and_every_liquid_a_volume(name):
    s = recipes.get(name).sheet()
    for it in s.items:
        if it.unit == "g":
            assert it.mass_g == it.amount
        elif it.unit == "ml":
            assert it.volume_ml == it.amount
        else:  # per bath or per 100 g of base: stated as such
            assert "per" in it.unit or "%" in it.unit


def test_steps_order_temperatures_degassing_use_and_check():
    s = recipes.get("gelatin").with_additive("n-propanol", 8.2).sheet(use_temp_c=22)
    stages = [st.stage for st in s.steps]
    assert stages[0] == "mould" and stages[-2:] == ["use", "check"]
    n_prop = [st for st in s.steps if "n-propanol" in st.text and st.stage == "make"][0]
    # never on the hot plate: added at 40 C, off the heat, with the flammability note
    assert n_prop.temp_c == 40 and "off the hot plate" in n_prop.text
    assert any("flammable" in x for x in n_prop.safety)
    assert not any(st.temp_c is not None and st.temp_c >= 60 and "n-propanol" in st.text for st in s.steps)
    temps = [st.temp_c for st in s.steps if st.stage == "make" and st.temp_c is not None]
    assert temps == [60, 60, 40, 25, 25]
    degas = [st for st in s.steps if st.stage == "degas"][0]
    pour = [k for k, st in enumerate(s.steps) if st.text.startswith("Pour")][0]
    assert s.steps.index(degas) == pour - 1
    assert "Do not degas under vacuum" in degas.text  # alcohol boils off under vacuum
    ag = recipes.get("agar-gelatin").sheet()
    assert "vacuum desiccator" in [st for st in ag.steps if st.stage == "degas"][0].text
    assert any("vacuum" in e for e in ag.equipment)
    check = s.steps[-1]
    assert "phantomkit tank speed" in check.text and "--water-temp-c 22" in check.text
    assert [st.number for st in s.steps] == list(range(1, len(s.steps) + 1))


def test_ready_after_and_keeps():
    # agar-gelatin: degas 10 min + rest 15 min (of 15-30) + refrigerator 10 h = 625 min
    ag = recipes.get("agar-gelatin").sheet()
    assert ag.ready_after_h == pytest.approx(625 / 60)
    # PVA, 3 cycles: degas 10 min + (12 h + 12 h) x 3
    pva = recipes.get("pva").with_params(cycles=3).sheet()
    assert pva.ready_after_h == pytest.approx((10 + 3 * 1440) / 60)
    assert recipes.get("agar").sheet().keeps_days == 180
    assert "6 months" in recipes.get("agar").sheet().keeps
    assert recipes.get("evaporated-milk-solid").sheet().keeps_days == 913
    assert "refrigerator" in ag.storage


def test_safety_notes_of_the_sources_chemicals():
    keys = {n.key: n for n in recipes.chemicals()}
    assert "flammable" in keys["n-propanol"].hazard and "flammable" in keys["ethanol"].hazard
    assert "cancer" in keys["formalin"].hazard and "fume hood" in keys["formalin"].handling
    assert "mercury" in keys["thimerosal"].hazard and "hazardous waste" in keys["thimerosal"].handling
    f = recipes.get("gelatin").with_additive("formalin").sheet()
    assert any(x.startswith("formalin") for x in f.safety)
    assert any("formalin" in x for st in f.steps for x in st.safety)
    milk = recipes.get("evaporated-milk-liquid").sheet()
    assert any("thimerosal" in x for x in milk.safety) and any("n-propanol" in x for x in milk.safety)
    assert any("ethanol" in x for x in recipes.get("water-ethanol").sheet().safety)
    assert any("gloves" in x for x in recipes.general_safety())
    # the recipe printout carries them too
    assert "Safety (this toolkit's advice" in recipes.get("agar").describe()


def test_sheet_formats():
    p = quiet_plan("soft tissue", volume_l=2.5)
    s = p.sheet()
    md = s.to_markdown()
    assert md.startswith("# Fabrication sheet: ") and "(2.5 l)" in md.splitlines()[0]
    for head in ("## Shopping list", "## Steps", "## Safety", "## Use and storage", "## Expected properties"):
        assert head in md
    html = s.to_html()
    assert html.startswith("<!DOCTYPE html>") and "<ol>" in html and "&#9888;" in html
    assert "<script" not in html
    d = s.to_dict()
    assert json.loads(json.dumps(d)) == d
    assert d["recipe"] == p.best.name and d["steps"][0]["stage"] == "mould"
    assert str(s).startswith("Fabrication sheet: ") and "feasible: " in str(s)
    assert s._repr_html_().startswith("<h1>")


def test_sheet_of_a_recipe_without_amounts():
    s = recipes.get("paraffin").sheet()
    assert not s.fabrication_ready and "paraffin(-gel) wax, base" in s.missing
    assert "NOT FABRICATION-READY" in str(s) and "NOT FABRICATION-READY" in s.to_markdown()
    assert any("open flame" in x for x in s.safety)  # hot wax


def test_plan_sheet_uses_the_candidate_and_rejects_bad_input():
    p = quiet_plan("muscle")
    ext = [c for c in p.candidates if c.limit == "extrapolated"][0]
    s = p.sheet(ext.rank)
    assert s.warnings == ext.warnings and any("extrapolated" in x for x in s.predictions)
    with pytest.raises(ValueError, match="rank"):
        p.sheet(0)
    with pytest.raises(TypeError, match="rank"):
        p.sheet(True)
    with pytest.raises(TypeError, match="Recipe"):
        fabrication_sheet("agar")
    with pytest.raises(ValueError, match="use_temp_c"):
        fabrication_sheet(recipes.get("agar"), use_temp_c=120)
    with pytest.raises(TypeError, match="use_temp_c"):
        fabrication_sheet(recipes.get("agar"), use_temp_c="warm")
    assert fabrication.__all__ == ["SheetItem", "SheetStep", "FabricationSheet", "fabrication_sheet"]


def test_recipe_text_advertises_what_the_cli_can_do():
    text = recipes.get("gelatin").describe()
    assert "default no default" not in text and "no default: give the amount" in text
    assert "--additive NAME[=AMOUNT]" in text
    assert "--param NAME=VALUE" in recipes.get("agar-gelatin").describe()


def test_provenance_of_the_expected_values():
    g = recipes.get("gelatin")
    assert g.with_additive("metamucil").expected.basis("attenuation_db_per_cm_mhz") == "source"
    assert g.with_additive("metamucil", 2).expected.basis("attenuation_db_per_cm_mhz") == "interpolated"
    with pytest.warns(ValidityWarning, match="graphite 0.1 g/cm³"):
        assert g.with_additive("graphite", 0.1).expected.basis("attenuation_db_per_cm_mhz") == "extrapolated"
    assert g.expected.basis("speed_m_per_s") == "source"
    assert g.with_additive("n-propanol", 8).expected.basis("speed_m_per_s") == "interpolated"
    assert recipes.get("water").expected.basis("speed_m_per_s") == "model"
    assert recipes.get("water").expected.basis("elasticity_kpa") == "physics"
    assert recipes.get("pva").expected.basis("speed_m_per_s") == "range"
    assert recipes.get("evaporated-milk-solid").expected.basis("speed_m_per_s") == "design target"
    ag = recipes.get("agar-gelatin").with_params(gelatin_pct=12, agar_pct=4)
    assert ag.expected.basis("elasticity_kpa") == "source" and ag.expected.uncertainty_of("elasticity_kpa") == 9.0
    assert ag.expected.basis("speed_m_per_s") is None


def test_an_additive_beyond_the_sources_data_warns_outside_the_planner_too(capsys):
    # graphite in gelatin: the source's only data point is 0.073 g/cm^3 (0.54 dB/(cm MHz));
    # 0.2 g/cm^3 is 0.2 / 0.073 = 2.7 times it, on the straight line 0.12 + 0.2 (0.54 - 0.12) / 0.073 = 1.271
    g = recipes.get("gelatin")
    with pytest.warns(ValidityWarning, match=r"graphite 0\.2 g/cm³ lies outside .* \(2\.7x the largest\)"):
        r = g.with_additive("graphite", 0.2)
    assert r.expected.attenuation_db_per_cm_mhz == pytest.approx(0.12 + 0.2 * 0.42 / 0.073)
    assert r.expected.basis("attenuation_db_per_cm_mhz") == "extrapolated"
    with warnings.catch_warnings():
        warnings.simplefilter("error", ValidityWarning)
        g.with_additive("graphite", 0.073)  # at the source's amount: quiet
        g.with_additive("metamucil")
    # the command line prints it
    assert main(["recipe", "gelatin", "--additive", "graphite=0.2"]) == 0
    assert "phantomkit recipe: warning: graphite 0.2 g/cm³ lies outside" in capsys.readouterr().err
