"""Teaching modules of notebooks 1 and 2: render callbacks, explorers and exercise checkers.

Reference values are hand calculations or published numbers (Marczak 1997 for
water, thesis Tables 1 and 2, eq. 7 as printed), not the code under test.
"""

import math

import numpy as np
import pytest

from coursework import Check, Explorer
from coursework import acoustics as ac
from coursework import phantoms as ph


def _marczak(t):
    """Marczak (1997) polynomial, written out from the paper's coefficients."""
    return (1.402385e3 + 5.038813 * t - 5.799136e-2 * t ** 2 + 3.287156e-4 * t ** 3
            - 1.398845e-6 * t ** 4 + 2.787860e-9 * t ** 5)


def _eq7(e, t):
    """Thesis eq. (7) as printed, W = 1 - E."""
    w = 1 - e
    return (1606.9 - 121.7 * e + 121.7 * w - 4.7 * t + 245.5 * e * w - 1.1 * e * t + 1.1 * w * t
            - 245.5 * e ** 2 - 245.5 * w ** 2 - 0.01 * t ** 2 + 521.8 * e * w ** 2 - 521.8 * w * e ** 2
            + 0.003 * e * t ** 2 + 2.9 * e * t - 0.003 * w * t ** 2 + 5.6 * w ** 2 * t)


def _explorer_reacts(ex: Explorer, name, value):
    sig, calls = ex.last_signature, ex.calls
    ex.controls[name].value = value
    assert ex.calls == calls + 1
    assert ex.last_signature != sig
    return ex.last


# ============================================================ notebook 1: acoustics

def test_water_speed_table_matches_published_values():
    df = ac.water_speed_table((20, 25, 37)).set_index("temp_c")
    for t, c in ((20, 1482.35), (25, 1496.70), (37, 1523.66)):           # errata E6
        for col in ("c_marczak_m_per_s", "c_bilaniuk_wong_m_per_s", "c_del_grosso_m_per_s"):
            assert df.loc[t, col] == pytest.approx(c, abs=0.05)
    assert df.loc[20, "density_kg_per_m3"] == pytest.approx(998.207, abs=0.002)   # Tanaka 2001
    assert df.loc[25, "impedance_mrayl"] == pytest.approx(997.047 * 1496.73 / 1e6, rel=1e-4)


def test_table1_impedance_eq3_and_bone_discrepancies():
    df = ac.table1_impedance().set_index("tissue")
    assert len(df) == 13
    assert df.loc["Soft Tissue", "impedance_eq3_mrayl"] == pytest.approx(1043 * 1561 / 1e6)
    assert df.loc["Bone, Cortical", "difference_pct"] == pytest.approx(100 * (6.8651 / 7.38 - 1), abs=0.01)
    assert df.loc["Bone, Trabecular", "difference_pct"] == pytest.approx(100 * (1.98973 / 1.45 - 1), abs=0.01)
    assert np.isnan(df.loc["Marrow", "impedance_eq3_mrayl"])
    others = df.drop(["Bone, Cortical", "Bone, Trabecular", "Marrow", "Air"])
    assert (others["difference_pct"].abs() < 1).all()


def test_interface_table_hand_values():
    df = ac.interface_table().set_index(["from", "to"])
    r = (1.63 - 1.48) / (1.63 + 1.48)
    assert df.loc[("Water", "Soft Tissue"), "R_intensity_pct"] == pytest.approx(100 * r ** 2)
    r_air = (0.0004 - 1.63) / (0.0004 + 1.63)
    assert df.loc[("Soft Tissue", "Air"), "R_pressure"] == pytest.approx(r_air)
    assert (df["R_intensity_pct"] + df["T_intensity_pct"]).to_numpy() == pytest.approx(100.0)
    fig = ac.plot_interfaces()
    assert len(fig.axes) == 1 and len(fig.axes[0].patches) == len(df)


def test_thesis_examples_table():
    df = ac.thesis_examples().set_index("quantity")
    assert df.loc["eq. (5) wavelength at 1484 m/s", "corrected"] == "0.1855 mm"      # 1484 / 8e6
    assert df.loc["eq. (6) aperture for N = 26.4 mm", "corrected"] == \
        f"{math.sqrt(4 * 1484 / 8e6 * 26.4e-3) * 1e3:.2f} mm"
    assert df.loc["eq. (6) (70 mm)^2 / 0.1855 mm", "corrected"] == f"{0.07 ** 2 / (1484 / 8e6):.1f} m"


def test_render_water():
    fig = ac.render_water(temp_c=20.0, frequency_mhz=5.0)
    assert len(fig.axes) == 2
    lam_mm = _marczak(20.0) / 5e6 * 1e3
    assert f"{lam_mm:.4f} mm" in fig.axes[1].get_title()
    x, y = fig.axes[0].lines[0].get_data()
    assert x[0] == 0 and x[-1] == 60
    assert y[0] == pytest.approx(1402.385, abs=0.01) and y.max() < 1560
    with pytest.raises(ValueError):
        ac.render_water(frequency_mhz=0)


def test_on_axis_pressure_last_maximum():
    d, f, c = 0.010, 5e6, 1540.0
    lam = c / f
    a = d / 2
    z_last = a ** 2 / lam - lam / 4                                   # exact last maximum
    assert ac.on_axis_pressure(z_last, d, f, c) == pytest.approx(2.0)
    z = np.linspace(0.5 * z_last, 3 * z_last, 20001)
    p = ac.on_axis_pressure(z, d, f, c)
    assert z[np.argmax(p)] == pytest.approx(z_last, rel=1e-3)
    assert abs(z_last - d ** 2 / (4 * lam)) < lam                      # eq. (6) rounds it


def test_render_near_field_marks_eq6():
    fig = ac.render_near_field(diameter_mm=10.0, frequency_mhz=5.0, temp_c=25.0)
    ax = fig.axes[0]
    n_mm = 0.010 ** 2 * 5e6 / (4 * _marczak(25.0)) * 1e3             # 83.52 mm
    vline = [ln for ln in ax.lines if ln.get_linestyle() == "--"][0]
    assert vline.get_xdata()[0] == pytest.approx(n_mm, rel=1e-4)
    x, y = ax.lines[0].get_data()
    assert x[-1] == pytest.approx(2.5 * n_mm, rel=1e-4) and y.max() <= 2.0 + 1e-9
    with pytest.raises(ValueError):
        ac.render_near_field(diameter_mm=-1)


@pytest.mark.parametrize("spectrum,formula,factor", [("amplitude", "20/d", 1.0), ("power", "10/d", 1.0),
                                                      ("amplitude", "10/d", 0.5), ("power", "20/d", 2.0)])
def test_attenuation_demo_factor_two(spectrum, formula, factor):
    r = ac.attenuation_demo(0.54, 2.0, spectrum, formula)
    assert r["slope_db_per_cm_mhz"] == pytest.approx(0.54 * factor)
    assert r["factor"] == pytest.approx(factor)
    assert ("right" in r["verdict"]) == (factor == 1.0)


def test_attenuation_demo_spec_check_and_errors():
    r = ac.attenuation_demo(0.54, 2.0, frequency_mhz=[1.0])
    assert r["ratio"][0] == pytest.approx(10 ** (-0.54 * 2 / 20))
    with pytest.raises(ValueError):
        ac.attenuation_demo(spectrum="intensity?")
    with pytest.raises(ValueError):
        ac.attenuation_demo(formula="5/d")
    with pytest.raises(ValueError):
        ac.attenuation_demo(thickness_cm=0)
    fig = ac.render_attenuation(spectrum="amplitude", formula="10/d")
    assert len(fig.axes) == 2 and "wrong" in fig.axes[1].get_title()


def test_simulate_and_analyse_tank_recovers_truth():
    cw = _marczak(25.0)
    rec = ac.simulate_tank(1540.0, 0.54, 1.0, temp_c=25.0, noise=0.0)
    assert rec.delay_s == pytest.approx(0.01 * (1 / 1540 - 1 / cw))
    res = ac.analyse_tank(rec)
    assert res["speed"].speed_m_per_s == pytest.approx(1540.0, abs=0.2)
    assert res["attenuation"].slope_db_per_cm_mhz == pytest.approx(0.54, rel=0.01)
    pe = ac.simulate_tank(1540.0, 0.54, 1.0, temp_c=25.0, setup="pulse-echo", noise=0.0)
    assert pe.delay_s == pytest.approx(2 * rec.delay_s) and pe.path_cm == 2.0
    assert ac.analyse_tank(pe)["speed"].speed_m_per_s == pytest.approx(1540.0, abs=0.2)
    noisy = ac.analyse_tank(ac.simulate_tank(noise=0.005, rng=0))["summary"].set_index("quantity")
    assert noisy.loc["speed of sound (m/s)", "measured"] == pytest.approx(1540.0, abs=1.0)
    assert 0.45 < noisy.loc["attenuation (dB/(cm MHz))", "measured"] < 0.56
    with pytest.raises(ValueError):
        ac.simulate_tank(setup="sideways")


def test_plot_tank_recording_panels():
    fig = ac.render_tank()
    assert len(fig.axes) == 3
    assert "1540" in fig.axes[0].get_title()
    assert "Eq. (2)" in fig.axes[2].get_title()


def test_backscatter_doubling_amplitude_is_minus_6_db():
    from phantomkit import signals

    b1 = ac.simulate_backscatter(amplitude=0.1, rng=0)
    b2 = ac.simulate_backscatter(amplitude=0.2, rng=0)
    m1 = signals.measure_backscatter(b1.reference, b1.sample, b1.fs).mean_db
    m2 = signals.measure_backscatter(b2.reference, b2.sample, b2.fs).mean_db
    assert m1 - m2 == pytest.approx(20 * math.log10(2), abs=1e-6)     # same scatterers, twice the amplitude
    fig = ac.plot_backscatter(b1)
    assert len(fig.axes) == 3 and "Eq. (4)" in fig.axes[2].get_title()


def test_acoustics_explorers_react():
    ex = ac.make_water_explorer()
    assert ex.calls == 1
    _explorer_reacts(ex, "temp_c", 37.0)
    _explorer_reacts(ex, "frequency_mhz", 10.0)
    ex = ac.make_near_field_explorer()
    fig = _explorer_reacts(ex, "diameter_mm", 20.0)
    assert "D = 20 mm" in fig.axes[0].get_title()
    _explorer_reacts(ex, "frequency_mhz", 3.0)
    ex = ac.make_attenuation_explorer()
    fig = _explorer_reacts(ex, "formula", "10/d")
    assert "wrong" in fig.axes[1].get_title()
    fig = _explorer_reacts(ex, "spectrum", "power")
    assert "right" in fig.axes[1].get_title()
    ex = ac.make_tank_explorer()
    _explorer_reacts(ex, "speed_m_per_s", 1600.0)
    _explorer_reacts(ex, "setup", "pulse-echo")


def test_check_01_1():
    right = -(20 / 2.5) * math.log10(0.21 / 0.80)                     # 4.647 dB/cm
    assert check_ok(ac.check_01_1(right))
    assert check_ok(ac.check_01_1(4.65))
    assert "10/d" in ac.check_01_1(right / 2).message                  # the power-form mistake
    assert "thickness" in ac.check_01_1(right * 2.5).message
    assert "dB/(cm MHz)" in ac.check_01_1(right / 5).message
    assert "sign" in ac.check_01_1(-right).message
    assert not ac.check_01_1(1.0).ok
    assert_unanswered(ac.check_01_1)


def test_check_01_2():
    lam = 1482.38 / 3.5e6
    right = 0.013 ** 2 / (4 * lam) * 1e3                               # 99.76 mm
    assert check_ok(ac.check_01_2(right))
    assert check_ok(ac.check_01_2(0.013 ** 2 / (4 * 1480 / 3.5e6) * 1e3))   # 1480 m/s is within 1 %
    assert "diameter" in ac.check_01_2(4 * right).message
    assert "metres" in ac.check_01_2(right / 1000).message
    assert "1540" in ac.check_01_2(0.013 ** 2 * 3.5e6 / (4 * 1540) * 1e3).message
    assert_unanswered(ac.check_01_2)


def test_check_01_3():
    z1, z2 = 997.047 * 1496.73, 1020 * 1540
    r = (z2 - z1) / (z2 + z1)
    assert check_ok(ac.check_01_3(r ** 2))
    assert "R²" in ac.check_01_3(r).message
    assert "percentage" in ac.check_01_3(100 * r ** 2).message
    assert "transmitted" in ac.check_01_3(1 - r ** 2).message
    r_t1 = (z2 - 1.48e6) / (z2 + 1.48e6)
    assert "Table 1" in ac.check_01_3(r_t1 ** 2).message
    assert "between 0 and 1" in ac.check_01_3(3.0).message
    assert_unanswered(ac.check_01_3)


# ============================================================ notebook 2: phantoms

def test_tissue_and_materials_tables_sort():
    t = ph.tissue_table()
    assert list(t["tissue"][:3]) == ["Soft Tissue", "Liver", "Breast"] and len(t) == 13
    s = ph.tissue_table(sort_by="speed_m_per_s")
    assert s["tissue"].iloc[0] == "Air" and s["tissue"].iloc[-1] == "Bone, Cortical"
    assert s["speed_m_per_s"].is_monotonic_increasing
    with pytest.raises(ValueError):
        ph.tissue_table(sort_by="colour")
    m = ph.materials_table(sort_by="speed_min_m_per_s")
    assert len(m) == 10 and m["material"].iloc[0] == "silicone"       # 1059 m/s
    assert not m.set_index("material").loc["silicone", "recommended"]


def test_table2_as_printed():
    t = ph.agar_gelatin_table()
    assert list(t["modulus_kpa"]) == [22, 36, 33, 73, 117]
    assert list(t["gelatin_pct"]) == [1, 2, 5, 12, 15] and list(t["agar_pct"]) == [0.5, 1, 2, 4, 5]
    fig = ph.plot_table2()
    ax = fig.axes[0]
    assert "Table 2" in ax.get_title()
    assert list(ax.lines[0].get_ydata()) == [22, 36, 33, 73, 117]


def test_recipe_table_and_scaling():
    rt = ph.recipe_table()
    assert len(rt) == 13
    assert rt.set_index("recipe").loc["agar-gelatin", "volume_l"] == 2.0
    df = ph.scaled_recipe("agar-gelatin", 1.0).set_index("ingredient")
    assert df.loc["gelatin", "amount"] == pytest.approx(55.0)         # 110 g per 2 l
    assert df.loc["agar", "amount"] == pytest.approx(10.0)            # 20 g per 2 l


def test_mould_volume():
    assert ph.mould_volume_l("cylinder", diameter=10, height=15) == pytest.approx(math.pi * 25 * 15 / 1000)
    assert ph.mould_volume_l("box", length=12, width=8, height=6) == pytest.approx(0.576)
    assert ph.mould_volume_l("sphere", diameter=2) == pytest.approx(4 / 3 * math.pi / 1000)
    for bad in (dict(shape="cone", diameter=1), dict(shape="box", length=1, width=2),
                dict(shape="cylinder", diameter=0, height=2)):
        with pytest.raises(ValueError):
            ph.mould_volume_l(**bad)


def test_plot_speed_attenuation():
    fig = ph.plot_speed_attenuation()
    ax = fig.axes[0]
    dots = [ln for ln in ax.lines if ln.get_label() == "tissues (Table 1)"][0]
    assert len(dots.get_xdata()) == 13 - len(ph.OFF_AXIS)
    assert ax.get_xlim() == (1040, 1700)
    fig = ph.plot_speed_attenuation(highlight="liver")
    target = [ln for ln in fig.axes[0].lines if ln.get_label().startswith("target")][0]
    assert target.get_xdata()[0] == 1595 and target.get_ydata()[0] == 0.5
    fig = ph.plot_speed_attenuation(highlight="cortical bone")
    assert any("off the axes" in t.get_text() and "Bone" in t.get_text() for t in fig.axes[0].texts)


def test_ethanol_curves_and_render():
    df = ph.ethanol_curves(25.0)
    assert df["corrected_m_per_s"].iloc[0] == pytest.approx(_marczak(25.0), abs=1e-6)
    assert df["thesis_eq7_m_per_s"].iloc[0] == pytest.approx(1524.975, abs=1e-9)
    e = df["ethanol_fraction"].to_numpy()
    assert df["thesis_eq7_m_per_s"].to_numpy() == pytest.approx(_eq7(e, 25.0))
    corrected = _marczak(25.0) + _eq7(e, 25.0) - _eq7(0.0, 25.0)
    assert df["corrected_m_per_s"].to_numpy() == pytest.approx(corrected)
    fig = ph.render_ethanol(7.2, 25.0, 1.0)
    title = fig.axes[0].get_title()
    assert "72.0 ml ethanol + 928.0 ml water" in title
    assert f"{_marczak(25.0) + _eq7(0.072, 25.0) - _eq7(0.0, 25.0):.1f} m/s" in title
    with pytest.raises(ValueError):
        ph.render_ethanol(ethanol_pct=120)


def test_plan_table_and_render_plan():
    df = ph.plan_table("soft tissue", top=3)
    assert len(df) == 3 and (df["distance"] == 0).all() and df["fits"].all()
    assert df["recipe"].iloc[0] in ("gelatin", "agar")
    rep = ph.render_plan("Liver", volume_l=0.5)
    assert isinstance(rep, ph.Report)
    assert "Plan for Liver" in rep and "Shopping list" in rep and "(0.5 l)" in rep
    assert "FEASIBLE:" in rep and "NOT FEASIBLE" not in rep
    # what the CLI prints and the widget used to hide: the straight-line caveat, the flammable note
    assert "straight line is an assumption" in rep and "flammable" in rep
    assert "room-temperature values" in rep                           # the temperature note
    bone = ph.render_plan("Bone, Cortical")                            # no recipe comes close
    assert "NOT FEASIBLE: No recipe of the source reaches speed 3476 m/s" in bone
    assert "Not suitable for needle: water" in bone and "magnesium-silicate" in bone
    liquid = ph.render_plan("Soft Tissue", use="liquid-bath")
    assert "Use: liquid-bath" in liquid and "evaporated-milk-liquid" in liquid
    assert repr(rep) == str(rep) and rep._repr_html_().startswith("<pre")


def test_phantoms_explorers_react():
    ex = ph.make_ethanol_explorer()
    fig = _explorer_reacts(ex, "ethanol_pct", 12.0)
    assert "12 %" in fig.axes[0].get_title()
    _explorer_reacts(ex, "temp_c", 30.0)
    _explorer_reacts(ex, "volume_l", 2.0)
    ex = ph.make_planner_explorer()
    assert "Soft Tissue" in ex.last
    rep = _explorer_reacts(ex, "tissue", "Breast")
    assert "Plan for Breast" in rep
    rep = _explorer_reacts(ex, "volume_l", 3.0)
    assert "(3 l)" in rep
    rep = _explorer_reacts(ex, "use", "any")
    assert "Use: any" in rep


def test_check_02_1():
    # independent reference: bisection on the corrected model written out by hand
    t, target = 22.0, 1550.0
    lo, hi = 0.0, 0.2
    for _ in range(60):
        mid = (lo + hi) / 2
        c = _marczak(t) + _eq7(mid, t) - _eq7(0.0, t)
        lo, hi = (mid, hi) if c < target else (lo, mid)
    ml = lo * 750
    assert ml == pytest.approx(82.6, abs=0.1)
    assert check_ok(ph.check_02_1(ml))
    lo7, hi7 = 0.0, 0.2
    for _ in range(60):
        mid = (lo7 + hi7) / 2
        lo7, hi7 = (mid, hi7) if _eq7(mid, t) < target else (lo7, mid)
    assert "thesis-eq7" in ph.check_02_1(lo7 * 750).message
    assert "fraction" in ph.check_02_1(lo).message
    assert "1 l" in ph.check_02_1(lo * 1000).message
    assert "7.2 ml" in ph.check_02_1(ml / 10).message
    assert_unanswered(ph.check_02_1)


def test_check_02_2():
    v = math.pi * 5 ** 2 * 15 / 1000
    right = 20 * v / 2                                                 # 11.78 g
    assert check_ok(ph.check_02_2(right))
    assert "2 l" in ph.check_02_2(2 * right).message
    assert "gelatin" in ph.check_02_2(110 * v / 2).message
    assert "radius" in ph.check_02_2(20 * math.pi * 100 * 15 / 1000 / 2).message
    assert_unanswered(ph.check_02_2)


def test_check_02_3():
    # by hand: agar's n-propanol lever reaches breast's 1510 m/s at 10.7 + (1510 - 1540) / 5 = 4.7 % v/v
    # (attenuation 0.54, 0.21 short: distance 2.1); gelatin cannot go below 1520 m/s (distance
    # sqrt(1^2 + 2.1^2) = 2.33), so agar is the first needle-phantom candidate
    c = ph.check_02_3("agar")
    assert check_ok(c) and "4.7 % v/v" in c.message and "NOT feasible" in c.message
    assert check_ok(ph.check_02_3("Agar phantom"))                   # alias
    assert "thixotropic" in ph.check_02_3("magnesium silicate").message
    assert "ranks 2" in ph.check_02_3("gelatin").message and "10 m/s above" in ph.check_02_3("gelatine").message
    assert "not suitable for a needle phantom" in ph.check_02_3("water").message
    assert "no speed or attenuation" in ph.check_02_3("agar-gelatin").message
    assert "NOT RECOMMENDED" in ph.check_02_3("silicone").message
    assert "not a recipe" in ph.check_02_3("jelly").message
    assert not ph.check_02_3(42).ok
    assert_unanswered(ph.check_02_3)


# ------------------------------------------------------------ helpers

def check_ok(c: Check) -> bool:
    assert isinstance(c, Check)
    return c.ok


def assert_unanswered(checker):
    for placeholder in (None, ...):
        c = checker(placeholder)
        assert isinstance(c, Check) and not c.ok and "no answer yet" in c.message
    c = checker("not a number" if checker is not ph.check_02_3 else 3.5)
    assert isinstance(c, Check) and not c.ok
