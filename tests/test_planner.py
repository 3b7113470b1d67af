"""Tests of phantomkit.planner.plan: ranking recipes against a target tissue.

Reference values: thesis Table 1 (soft tissue 1561 m/s, 0.54 dB/(cm MHz)),
Table 2 (gelatin 5 % / agar 2 % -> 33 kPa), the gelatin levers of section 3.3
worked by hand, and phantomkit.ethanol.sound_speed as the second method for
the water-ethanol fraction.
"""

from __future__ import annotations

import math
import warnings
from fractions import Fraction

import pandas as pd
import pytest

from phantomkit import ethanol, water
from phantomkit.planner import SCALES, UNKNOWN_PENALTY, Candidate, Plan, plan


def by_name(p: Plan, name: str) -> list[Candidate]:
    return [c for c in p.candidates if c.name == name]


def test_soft_tissue_gel_hits_1561_and_054_near_the_top():
    p = plan("soft tissue")
    assert p.target.tissue == "Soft Tissue"
    assert (p.target.speed_m_per_s, p.target.attenuation_db_per_cm_mhz) == (1561.0, 0.54)
    top = p.candidates[:3]
    assert {c.name for c in top} <= {"gelatin", "agar"}
    for c in top:
        assert c.speed_m_per_s == pytest.approx(1561, abs=0.5)
        assert c.attenuation_db_per_cm_mhz == pytest.approx(0.54, abs=0.005)
        assert c.distance < 0.1 and c.off == ()
    # by hand: gelatin needs (1561 - 1520) / 5 = 8.2 % v/v n-propanol and 4 % Metamucil
    gel = [c for c in by_name(p, "gelatin") if "metamucil" in dict(c.recipe.additives)][0]
    adds = dict(gel.recipe.additives)
    assert adds["n-propanol"] == Fraction(41, 5) and adds["metamucil"] == 4
    assert gel.recipe.expected.speed_m_per_s == pytest.approx(1561)
    # agar: 10.7 + (1561 - 1540) / 5 = 14.9 % v/v n-propanol
    agar = by_name(p, "agar")[0]
    assert agar.recipe.params["n_propanol_pct"] == Fraction("14.9")
    assert [c.rank for c in p.candidates] == list(range(1, len(p.candidates) + 1))
    assert p.best is p.candidates[0]


def test_distance_is_the_documented_normalised_distance():
    p = plan("soft tissue", use="any")
    for c in p.candidates:
        sq, n_penalised = 0.0, 0
        for q, t in (("speed_m_per_s", 1561.0), ("attenuation_db_per_cm_mhz", 0.54)):
            v = getattr(c, q)
            if v is None:
                n_penalised += 1
                continue
            if isinstance(v, tuple):
                err = 0.0 if v[0] <= t <= v[1] else min(abs(v[0] - t), abs(v[1] - t))
            else:
                err = v - t
            sq += (err / SCALES[q]) ** 2
            n_penalised += c.prediction(q).basis == "extrapolated"
        assert c.distance == pytest.approx(math.sqrt(sq + n_penalised * UNKNOWN_PENALTY ** 2))
    # sorted by distance within each tier (data first, then unknown/extrapolated, then no amounts)
    tiers = [c.tier for c in p.candidates]
    assert tiers == sorted(tiers)
    for tier in set(tiers):  # fewer unknown or extrapolated quantities first, then by distance
        d = [(len(c.unknown) + len(c.extrapolated), c.distance) for c in p.candidates if c.tier == tier]
        assert d == sorted(d)
    # hand check: the evaporated-milk phantoms (1540, 0.54) are 21 m/s off -> 2.1
    liq = by_name(p, "evaporated-milk-liquid")[0]
    assert liq.distance == pytest.approx(2.1)
    assert liq.off == ("speed 21 m/s below target (1540 vs 1561 m/s)",)
    assert any("design target" in x for x in liq.caveats)
    # hand check with the documented scales (10 m/s, 0.1 dB/(cm MHz)): water at 25 C (use="any": a liquid)
    # (1496.70 m/s, errata E6; 0.0022 dB/(cm MHz), Table 1) against 1561 / 0.54
    w = by_name(p, "water")[0]
    expected = math.hypot((1496.70 - 1561) / 10, (0.0022 - 0.54) / 0.1)  # = 8.38
    assert w.distance == pytest.approx(expected, abs=0.01)
    assert SCALES == {"speed_m_per_s": 10.0, "attenuation_db_per_cm_mhz": 0.1, "elasticity_kpa": 10.0}
    assert UNKNOWN_PENALTY == 3.0


def test_off_says_what_and_which_direction():
    p = plan("soft tissue", use="any")
    w = by_name(p, "water")[0]
    assert "speed 64 m/s below target" in w.off[0]
    assert "attenuation 0.54 dB/(cm MHz) below target" in w.off[1]
    par = by_name(p, "paraffin")[0]
    assert any("at most 1480" in x for x in par.off)
    ag = by_name(p, "agar-gelatin")[0]
    assert ag.unknown == ("speed", "attenuation") and ag.distance == pytest.approx(math.sqrt(2) * 3)


def test_speed_target_water_ethanol_reproduces_it():
    p = plan(speed_m_per_s=1560, use="liquid-bath")
    we = by_name(p, "water-ethanol")[0]
    f = float(we.recipe.quantity("ethanol_fraction"))
    # second method: the ethanol module's forward model gives the target back
    assert ethanol.sound_speed(f, 25.0) == pytest.approx(1560.0, abs=1e-6)
    assert f == pytest.approx(0.1269, abs=5e-4)
    e, wml = float(we.recipe.ingredient("ethanol").amount), float(we.recipe.ingredient("water").amount)
    assert e / (e + wml) == pytest.approx(f) and e + wml == pytest.approx(1000.0)
    assert we.distance == pytest.approx(0.0, abs=1e-6) and we.off == ()
    assert p.best is we and p.feasible


def test_water_ethanol_follows_temp_c_and_unreachable_speeds():
    p = plan(speed_m_per_s=1550, temp_c=20, use="liquid-bath")
    we = by_name(p, "water-ethanol")[0]
    assert ethanol.sound_speed(float(we.recipe.quantity("ethanol_fraction")), 20.0) == pytest.approx(1550, abs=1e-6)
    w = by_name(p, "water")[0]
    assert w.speed_m_per_s == pytest.approx(water.sound_speed(20.0))
    # below pure water's speed: 0 % ethanol is pure water, listed once (as water), with a note;
    # far above the maximum: the maximum, with a warning noted
    low = plan(speed_m_per_s=1450, use="liquid-bath")
    assert not by_name(low, "water-ethanol") and len(by_name(low, "water")) == 1
    assert any("listed once" in n for n in low.notes)
    high = by_name(plan(speed_m_per_s=1700, use="liquid-bath"), "water-ethanol")[0]
    assert float(high.recipe.quantity("ethanol_fraction")) == pytest.approx(ethanol.peak_fraction(25.0))
    assert any("below target" in x for x in high.off)
    assert any("model warning" in x for x in high.caveats)


def test_elasticity_33_kpa_picks_gelatin_5_agar_2():
    p = plan(elasticity_kpa=33)
    best = p.best
    assert best.name == "agar-gelatin"
    assert best.recipe.params == {"gelatin_pct": 5, "agar_pct": 2}  # Table 2 row: 33 +- 1 kPa
    assert best.elasticity_kpa == 33 and best.distance == 0
    # per beaker (1000 g each for 2 l, here 1 l -> 500 g): 25 g gelatin in 475 ml, 10 g agar in 490 ml
    r = best.recipe
    assert r.volume_l == 1
    assert [float(r.ingredient(k).amount) for k in ("gelatin", "water_a", "agar", "water_b")] == [25, 475, 10, 490]
    assert "gelatin (beaker A) 5 % w/w" in best.settings and "agar (beaker B) 2 % w/w" in best.settings


def test_elasticity_between_rows_is_interpolated_and_flagged():
    best = plan(elasticity_kpa=50).best
    # only segment 5/2 (33 kPa) -> 12/4 (73 kPa): t = 17/40
    assert best.recipe.params["gelatin_pct"] == 5 + 7 * Fraction(17, 40)
    assert best.recipe.params["agar_pct"] == 2 + 2 * Fraction(17, 40)
    assert best.elasticity_kpa == pytest.approx(50)
    assert any("interpolated" in x for x in best.caveats)
    p = plan(elasticity_kpa=200, use="any")  # beyond the table: its stiffest row, 83 kPa short
    top = by_name(p, "agar-gelatin")[0]
    assert top.recipe.params == {"gelatin_pct": 15, "agar_pct": 5}
    assert top.off == ("elasticity 83 kPa below target (117 vs 200 kPa)",)
    # liquids have no stiffness (Young's modulus 0): 200 kPa off, ranked below the agar-gelatin gel
    liquid = by_name(p, "water")[0]
    assert liquid.elasticity_kpa == 0 and liquid.distance == pytest.approx(20.0) and liquid.rank > top.rank


def test_explicit_values_override_the_tissue():
    p = plan("soft tissue", attenuation_db_per_cm_mhz=0.3, volume_l=2.5)
    assert p.target.speed_m_per_s == 1561 and p.target.attenuation_db_per_cm_mhz == 0.3
    assert "given explicitly" in p.target.note
    gel = [c for c in by_name(p, "gelatin") if "metamucil" in dict(c.recipe.additives)][0]
    # 0.3 = 0.12 + 0.42 * m / 4 -> m = 0.18 * 4 / 0.42 = 12/7 %
    assert dict(gel.recipe.additives)["metamucil"] == Fraction(12, 7)
    assert all(c.recipe.volume_l == Fraction("2.5") for c in p.candidates)
    # 12/7 % w/v of 2.5 l = 2500 * 12 / 700 g
    assert gel.recipe.ingredient("metamucil").amount == Fraction(2500 * 12, 700)


def test_unknown_tissue_and_no_target():
    with pytest.raises(ValueError, match="Soft Tissue"):
        plan("soft tisue")
    with pytest.raises(ValueError, match="no target"):
        plan()
    with pytest.raises(TypeError):
        plan(42)
    for bad in ({"speed_m_per_s": -1}, {"attenuation_db_per_cm_mhz": float("nan")}, {"elasticity_kpa": 0},
                {"speed_m_per_s": 1540, "volume_l": 0}, {"speed_m_per_s": 1540, "temp_c": 120}):
        with pytest.raises(ValueError):
            plan(**bad)


def test_silicone_is_ranked_but_flagged():
    p = plan("soft tissue")
    sil = by_name(p, "silicone")
    assert sil and all(not c.recommended for c in sil)
    assert all(any("NOT RECOMMENDED" in x for x in c.caveats) for c in sil)
    # no amounts in the source (tier 2) and not recommended: after every other candidate
    assert all(c.tier == 2 and "NOT RECOMMENDED" in c.flags for c in sil)
    others = [c.rank for c in p.candidates if c.name != "silicone"]
    assert min(c.rank for c in sil) > max(others)
    assert "NOT RECOMMENDED" in str(p)


def test_extrapolation_is_flagged():
    p = plan("muscle")  # 1.09 dB/(cm MHz): graphite beyond the source's 0.073 g/cm^3
    graphite = [c for c in by_name(p, "gelatin") if "graphite" in dict(c.recipe.additives)]
    gel = [c for c in graphite if c.limit == "extrapolated"][0]
    assert gel.attenuation_db_per_cm_mhz == pytest.approx(1.09)
    assert any(x.startswith("extrapolated") for x in gel.caveats)
    # by hand: 0.073 * (1.09 - 0.12) / (0.54 - 0.12) = 0.1686 g/cm^3, 2.3x the source's amount
    assert float(dict(gel.recipe.additives)["graphite"]) == pytest.approx(0.073 * 0.97 / 0.42)
    assert gel.tier == 1 and "2.3x" in gel.warnings[0]
    bounded = [c for c in graphite if c.limit == "bounded"][0]
    assert dict(bounded.recipe.additives)["graphite"] == Fraction("0.073")
    assert bounded.attenuation_db_per_cm_mhz == pytest.approx(0.54) and bounded.rank < gel.rank
    # the Metamucil variant cannot go beyond 0.54: 0.55 below target
    met = [c for c in by_name(p, "gelatin") if "metamucil" in dict(c.recipe.additives)][0]
    assert met.off == ("attenuation 0.55 dB/(cm MHz) below target (0.54 vs 1.09 dB/(cm MHz))",)


def test_pva_picks_cycles_and_paint():
    p = plan(attenuation_db_per_cm_mhz=0.25)
    pv = by_name(p, "pva")
    paint = [c for c in pv if c.recipe.additives][0]
    plain = [c for c in pv if not c.recipe.additives][0]
    assert paint.recipe.params["cycles"] == 3 and paint.attenuation_db_per_cm_mhz == 0.25
    assert plain.recipe.params["cycles"] == 4 and plain.attenuation_db_per_cm_mhz == 0.22


def test_plan_frame_and_printout():
    p = plan("soft tissue", volume_l=2)
    f = p.to_frame()
    assert isinstance(f, pd.DataFrame) and len(f) == len(p.candidates)
    for col in ("rank", "recipe", "settings", "speed_min_m_per_s", "speed_max_m_per_s",
                "attenuation_min_db_per_cm_mhz", "elasticity_max_kpa", "distance", "off", "recommended"):
        assert col in f.columns
    assert f["rank"].tolist() == list(range(1, len(f) + 1))
    pva = f[f["recipe"] == "pva"].iloc[0]
    assert (pva["speed_min_m_per_s"], pva["speed_max_m_per_s"]) == (1520, 1610)
    text = str(p)
    assert "Soft Tissue" in text and "distance" in text and "Still off" in text
    assert p.best.recipe.describe().startswith(p.best.recipe.title)


def test_plan_is_fast_and_quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        p = plan("liver")
    assert p.best.distance < 0.1
