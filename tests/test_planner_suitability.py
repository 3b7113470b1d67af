"""Issue 11: the planner asks what the phantom is for, ranks data before guesses and says when nothing fits.

Reference values are hand calculations from thesis chapter III written out
here (the levers of sections 3.3-3.5, Table 1 targets, Table 2), the
documented scales (10 m/s, 0.1 dB/(cm MHz)) and tolerances (15 m/s, 20 %),
and the thesis's statements on form and use (3.2-3.10).
"""

from __future__ import annotations

import math
import warnings
from fractions import Fraction

import pytest

from phantomkit import recipes, tables
from phantomkit.planner import TOLERANCE, USES, Candidate, Plan, plan

NEEDLE_OK = {"gelatin", "agar", "agar-gelatin", "evaporated-milk-solid", "pva", "paraffin", "silicone"}
LIQUIDS = {"water", "water-ethanol", "evaporated-milk-liquid"}


def quiet_plan(*args, **kw) -> Plan:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return plan(*args, **kw)


def by_name(p: Plan, name: str) -> list[Candidate]:
    return [c for c in p.candidates if c.name == name]


# ----------------------------------------------------------------- forms
def test_forms_follow_chapter_iii():
    f = {r.name: r.form for r in recipes.all_recipes()}
    # 3.10: thixotropic, "not suitable for mold applications"
    assert f["magnesium-silicate"].state == "paste" and not f["magnesium-silicate"].mouldable
    # 3.8, 3.9: "a very suitable material for mold applications"
    assert f["paraffin"].mouldable and f["silicone"].mouldable
    # 3.2: water and water-ethanol are liquid test media; 3.6: liquid and solid evaporated milk
    for name in LIQUIDS:
        assert f[name].state == "liquid" and f[name].uses == ("liquid-bath",) and not f[name].holds_needle
    assert f["evaporated-milk-solid"].mouldable and f["evaporated-milk"].uses == ()
    # shelf lives the source gives: agar up to 6 months (3.4), evaporated milk 2.5 years (3.6)
    assert f["agar"].shelf_life_days == 180
    assert f["evaporated-milk-liquid"].shelf_life_days == f["evaporated-milk-solid"].shelf_life_days == 913
    assert {n for n, x in f.items() if "needle" in x.uses} == NEEDLE_OK | {"agar-gelatin-inclusion"}
    for x in f.values():
        assert set(x.uses) <= {"needle", "liquid-bath"} and x.stability and x.source
    assert USES == ("needle", "liquid-bath", "any")


def test_use_filters_before_ranking_and_says_why():
    p = quiet_plan("soft tissue")  # default use: a needle phantom
    assert p.use == "needle"
    assert {c.name for c in p.candidates} <= NEEDLE_OK
    why = dict(p.excluded)
    assert set(why) == LIQUIDS | {"magnesium-silicate"}
    assert "liquid" in why["water"] and "not mouldable" in why["magnesium-silicate"]
    liquid = quiet_plan("soft tissue", use="liquid-bath")
    assert {c.name for c in liquid.candidates} <= LIQUIDS
    anything = quiet_plan("soft tissue", use="any")
    assert not anything.excluded and {c.name for c in anything.candidates} >= NEEDLE_OK | LIQUIDS
    with pytest.raises(ValueError, match="use"):
        plan("soft tissue", use="biopsy")
    with pytest.raises(TypeError, match="use"):
        plan("soft tissue", use=3)


# ------------------------------------------------ the examples
@pytest.mark.parametrize("tissue", tables.tissue_names())
def test_every_tissue_first_candidate_is_a_mouldable_solid_with_data(tissue):
    p = quiet_plan(tissue)
    best = p.best
    assert best.form.mouldable and best.form.holds_needle and best.form.state in ("gel", "solid")
    assert best.tier == 0 and not best.unknown and not best.extrapolated and best.recipe.fabrication_ready
    assert all(pr.known for pr in best.predictions)
    # the verdict says plainly whether something fits
    assert p.feasible == any(c.fits for c in p.candidates)
    if p.feasible:
        assert "reach" in p.verdict and not p.verdict.startswith("No")
    else:
        assert p.verdict.startswith("No ")
    assert ("FEASIBLE: " if p.feasible else "NOT FEASIBLE: ") + p.verdict in str(p)


def test_breast_agar_first_and_not_feasible():
    p = quiet_plan("breast")  # 1510 m/s, 0.75 dB/(cm MHz)
    assert "magnesium-silicate" in dict(p.excluded)
    best = p.best
    # by hand: agar 10.7 % + (1510 - 1540) / 5 = 4.7 % v/v n-propanol -> 1510 m/s; attenuation 0.54
    assert best.name == "agar" and best.recipe.params["n_propanol_pct"] == Fraction("4.7")
    assert best.distance == pytest.approx(math.hypot(0, (0.54 - 0.75) / 0.1))  # 2.10
    # gelatin cannot be slower than 1520 m/s: sqrt(1^2 + 2.1^2) = 2.33, second
    assert p.candidates[1].name == "gelatin" and p.candidates[1].distance == pytest.approx(math.hypot(1, 2.1))
    assert not p.feasible
    assert p.verdict.startswith("No recipe of the source reaches attenuation 0.75 dB/(cm MHz)")
    assert "agar" in p.verdict and "extrapolating" in p.verdict  # gelatin with more graphite, by extrapolation


def test_breast_with_33_kpa_puts_the_table2_row_first():
    p = quiet_plan("breast", elasticity_kpa=33)
    best = p.best
    # Table 2: gelatin 5 % / agar 2 % is 33 +- 1 kPa; the only recipe with data for the explicit quantity
    assert best.name == "agar-gelatin" and best.recipe.params == {"gelatin_pct": 5, "agar_pct": 2}
    assert best.elasticity_kpa == 33 and best.prediction("elasticity_kpa").uncertainty == 1.0
    assert best.tier == 1 and best.unknown == ("speed", "attenuation") and "UNKNOWN speed+attenuation" in best.flags
    assert not p.feasible and p.verdict.startswith("No recipe of the source has data for speed and attenuation "
                                                   "and elasticity")
    assert "magnesium-silicate" not in {c.name for c in p.candidates}


@pytest.mark.parametrize("tissue, speed", [("Bone, Cortical", 3476), ("Bone, Trabecular", 1886), ("Air", 330)])
def test_nothing_fits_for_bone_and_air_and_unknowns_do_not_win(tissue, speed):
    p = quiet_plan(tissue)
    assert not p.feasible
    assert p.verdict.startswith(f"No recipe of the source reaches speed {speed} m/s")
    assert p.best.name != "agar-gelatin" and p.best.tier == 0
    ag = by_name(p, "agar-gelatin")[0]
    assert ag.tier == 1 and ag.rank > max(c.rank for c in p.candidates if c.tier == 0)


def test_fat_water_is_listed_once():
    p = quiet_plan("fat", use="any")  # 1478 m/s is slower than pure water at 25 C (1496.7 m/s)
    names = [c.name for c in p.candidates]
    assert names.count("water") == 1 and "water-ethanol" not in names
    assert any("listed once" in n for n in p.notes)


def test_muscle_data_before_extrapolation_and_bounded_alternative():
    p = quiet_plan("muscle")  # 1547 m/s, 1.09 dB/(cm MHz)
    assert not p.feasible and "1.09 dB/(cm MHz)" in p.verdict
    top = p.best
    assert top.name == "gelatin" and top.tier == 0 and top.attenuation_db_per_cm_mhz == pytest.approx(0.54)
    ext = [c for c in p.candidates if c.limit == "extrapolated"]
    assert ext and all(c.tier == 1 and c.warnings and "EXTRAPOLATED attenuation" in c.flags for c in ext)
    assert all(c.prediction("attenuation_db_per_cm_mhz").uncertainty is None for c in ext)
    data_ranks = [c.rank for c in p.candidates if c.tier == 0]
    assert min(c.rank for c in ext) > max(data_ranks)
    # with use="any" water-ethanol (attenuation unknown) comes after every candidate with data
    anything = quiet_plan("muscle", use="any")
    we = by_name(anything, "water-ethanol")[0]
    assert we.tier == 1 and we.rank > max(c.rank for c in anything.candidates if c.tier == 0)


def test_liver_at_22_c_says_the_gel_prediction_is_for_room_temperature():
    p = quiet_plan("liver", volume_l=2, temp_c=22)
    assert p.feasible and p.best.name == "gelatin"
    assert p.best.speed_m_per_s == pytest.approx(1595)  # the source's value, not adjusted
    assert "22 °C does not change their predictions" in p.notes[0]
    assert any("not adjusted to 22 °C" in x for x in p.best.caveats)
    sheet = p.sheet()
    use = [s for s in sheet.steps if s.stage == "use"][0]
    assert use.temp_c == 22 and "22 °C" in use.text
    check = [s for s in sheet.steps if s.stage == "check"][0]
    assert "--water-temp-c 22" in check.text
    # processing temperatures stay the source's (cool the solution to 25 °C before the preservative)
    assert any(s.text.startswith("Cool to 25 °C") and s.from_source for s in sheet.steps)
    hot = quiet_plan("liver", temp_c=37)
    assert "outside room temperature" in hot.notes[0]


# ------------------------------------------------- tolerance, uncertainty
def test_tolerance_and_fits_by_hand():
    p = quiet_plan("soft tissue")
    assert p.tolerance == {"speed_m_per_s": 15.0, "attenuation_db_per_cm_mhz": pytest.approx(0.108)}
    assert TOLERANCE["speed_m_per_s"] == (15.0, 0.0, 0.0)
    solid = by_name(p, "evaporated-milk-solid")[0]  # design target 1540 m/s: 21 m/s off > 15
    assert not solid.fits and not solid.prediction("speed_m_per_s").within_tolerance
    wider = quiet_plan("soft tissue", tolerance={"speed_m_per_s": 25})
    assert by_name(wider, "evaporated-milk-solid")[0].fits
    pva = by_name(p, "pva")[0]  # a range (1520-1610 m/s) is within tolerance only as a whole
    assert not pva.prediction("speed_m_per_s").within_tolerance
    for bad in ({"speed": 10}, {"speed_m_per_s": -1}, {"speed_m_per_s": float("nan")}):
        with pytest.raises(ValueError):
            plan("soft tissue", tolerance=bad)
    with pytest.raises(TypeError):
        plan("soft tissue", tolerance=15)


def test_uncertainty_by_basis():
    p = quiet_plan(attenuation_db_per_cm_mhz=0.54)
    met = [c for c in by_name(p, "gelatin") if "metamucil" in dict(c.recipe.additives)][0]
    a = met.prediction("attenuation_db_per_cm_mhz")
    assert a.basis == "source" and a.uncertainty == pytest.approx(0.2 * 0.54)  # the source's 4 % point
    p = quiet_plan(attenuation_db_per_cm_mhz=0.3)
    met = [c for c in by_name(p, "gelatin") if "metamucil" in dict(c.recipe.additives)][0]
    a = met.prediction("attenuation_db_per_cm_mhz")
    assert a.basis == "interpolated" and a.uncertainty == pytest.approx(0.3 * 0.3)
    # water at 25 C: +-0.5 C of the Marczak polynomial, written out here
    coeffs = (1.402385e3, 5.038813, -5.799136e-2, 3.287156e-4, -1.398845e-6, 2.787860e-9)

    def marczak(t):
        return sum(k * t ** i for i, k in enumerate(coeffs))

    w = by_name(quiet_plan(speed_m_per_s=1497, use="liquid-bath"), "water")[0].prediction("speed_m_per_s")
    assert w.basis == "model" and w.uncertainty == pytest.approx((marczak(25.5) - marczak(24.5)) / 2, rel=1e-6)
    we = by_name(quiet_plan(speed_m_per_s=1540, use="liquid-bath"), "water-ethanol")[0]
    assert we.prediction("speed_m_per_s").uncertainty == 10.0


def test_additive_limit_warning_and_bounded_alternative():
    p = quiet_plan(attenuation_db_per_cm_mhz=1.0)
    g = [c for c in by_name(p, "gelatin") if "graphite" in dict(c.recipe.additives)]
    ext = [c for c in g if c.limit == "extrapolated"][0]
    bounded = [c for c in g if c.limit == "bounded"][0]
    # by hand: 0.073 * (1.0 - 0.12) / (0.54 - 0.12) = 0.15295 g/cm^3 = 2.1 x 0.073
    level = float(dict(ext.recipe.additives)["graphite"])
    assert level == pytest.approx(0.073 * 0.88 / 0.42)
    assert "2.1x the largest amount the source measured" in ext.warnings[0]
    assert dict(bounded.recipe.additives)["graphite"] == Fraction("0.073") and not bounded.warnings
    assert bounded.rank < ext.rank and bounded.tier == 0 and ext.tier == 1
    assert any("held at the largest amount" in x for x in bounded.caveats)


def test_frame_and_text_carry_the_new_columns():
    p = quiet_plan("breast")
    f = p.to_frame()
    for col in ("tier", "status", "fits", "flags", "warnings", "speed_unc_m_per_s", "attenuation_basis", "state",
                "mouldable", "holds_needle", "fabrication_ready"):
        assert col in f.columns
    assert f["tier"].is_monotonic_increasing
    text = p.to_text(top=3)
    assert "NOT FEASIBLE" in text and "9 more candidate(s)" in text
    assert "Safety for #1 (agar" in text and "flammable" in text
    with pytest.raises(ValueError, match="top"):
        p.to_text(top=-1)
