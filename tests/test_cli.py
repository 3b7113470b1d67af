"""The ``phantomkit`` command line: output schemas, units, errors."""

import json
import shutil
import subprocess
import sys

import pytest

from phantomkit.cli import main


def run_json(capsys, *argv):
    assert main([*argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_water_json_matches_published_values(capsys):
    out = run_json(capsys, "water", "20", "25", "37")
    speeds = [r["speed_m_per_s"] for r in out["rows"]]
    # errata E6 (Marczak 1997 / Bilaniuk & Wong 1993), within 0.05 m/s
    assert speeds == pytest.approx([1482.35, 1496.70, 1523.66], abs=0.05)
    assert {"temp_c", "speed_m_per_s", "density_kg_per_m3", "impedance_mrayl"} <= set(out["rows"][0])


def test_water_text_is_a_table(capsys):
    assert main(["water", "25"]) == 0
    text = capsys.readouterr().out
    assert "c (m/s)" in text and "1496.7" in text


def test_tank_speed_uses_microseconds_and_millimetres(capsys):
    # errata E2: c_w = 1482.346 m/s, d = 1 cm, dt = -0.25256 us -> 1540 m/s
    out = run_json(capsys, "tank", "speed", "--delay-us", "-0.25256", "--thickness-mm", "10",
                   "--water-speed", "1482.346")
    assert out["speed_m_per_s"] == pytest.approx(1540.0, abs=0.01)
    out = run_json(capsys, "tank", "speed", "--delay-us", "-0.50511", "--thickness-mm", "10",
                   "--water-speed", "1482.346", "--setup", "pulse-echo")
    assert out["speed_m_per_s"] == pytest.approx(1540.0, abs=0.01)


def test_tank_attenuation_amplitude_vs_power(capsys):
    amp = run_json(capsys, "tank", "attenuation", "--ratio", "0.5", "--thickness-cm", "2",
                   "--kind", "amplitude")
    pw = run_json(capsys, "tank", "attenuation", "--ratio", "0.5", "--thickness-cm", "2",
                  "--kind", "power")
    # 20 log10(2) / 2 = 3.0103 dB/cm ; 10 log10(2) / 2 = 1.50515 dB/cm
    assert amp["attenuation_db_per_cm"] == pytest.approx(3.0103, abs=1e-4)
    assert pw["attenuation_db_per_cm"] == pytest.approx(1.50515, abs=1e-5)


def test_tank_nearfield_and_reflection(capsys):
    out = run_json(capsys, "tank", "nearfield", "--diameter-mm", "10", "--frequency-mhz", "5",
                   "--speed", "1540")
    # D^2 f / (4 c) = (0.01^2 * 5e6) / (4 * 1540) = 0.081169 m
    assert out["near_field_m"] == pytest.approx(0.0811688, rel=1e-5)
    out = run_json(capsys, "tank", "reflection", "--z1-mrayl", "1.48", "--z2-mrayl", "1.63")
    r = (1.63 - 1.48) / (1.63 + 1.48)
    assert out["pressure_reflection"] == pytest.approx(r)
    assert out["intensity_reflection"] + out["intensity_transmission"] == pytest.approx(1.0)


def test_tank_missing_argument_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["tank", "speed", "--delay-us", "-0.2"])
    assert exc.value.code == 2
    assert "--thickness-mm" in capsys.readouterr().err


def test_ethanol_speed_round_trip(capsys):
    out = run_json(capsys, "ethanol", "--speed", "1560", "--temp-c", "25", "--volume", "2")
    assert out["speed_m_per_s"] == pytest.approx(1560.0, abs=1e-6)
    frac = out["ethanol_fraction"]
    assert out["mix"]["ethanol_ml"] == pytest.approx(2000 * frac, rel=1e-9)
    assert out["mix"]["ethanol_ml"] + out["mix"]["water_ml"] == pytest.approx(2000.0)


def test_ethanol_needs_exactly_one_target(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["ethanol"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "exactly one" in err and err.startswith("usage: phantomkit ethanol")


def test_recipe_scaled_json(capsys):
    out = run_json(capsys, "recipe", "agar-gelatin", "--volume", "4")
    assert out["volume_l"] == pytest.approx(4.0)
    assert out["recommended"] is True
    text = json.dumps(out).lower()
    # 2 l source recipe doubled: 220 g gelatin, 40 g agar, 20 ml benzalkonium chloride
    assert "gelatin" in text and "agar" in text
    gel = [r for r in out["ingredients"] if r["ingredient"].lower().startswith("gelatin")]
    assert gel and gel[0]["amount"] == pytest.approx(220.0)
    assert any("220" in s for s in out["steps"])


def test_recipe_list_and_text(capsys):
    assert main(["recipe", "--list"]) == 0
    listing = capsys.readouterr().out
    for name in ("agar-gelatin", "gelatin", "silicone", "pva", "paraffin"):
        assert name in listing
    assert main(["recipe", "gelatin", "--volume", "2.5"]) == 0
    text = capsys.readouterr().out
    assert "200 g" in text  # 80 g per litre x 2.5


def test_unknown_recipe_suggests(capsys):
    assert main(["recipe", "agar-gealtin"]) == 2
    err = capsys.readouterr().err
    assert "agar-gelatin" in err and "did you mean" in err


def test_plan_json_and_bad_tissue(capsys):
    out = run_json(capsys, "plan", "soft tissue", "--volume", "2", "--top", "3")
    assert len(out["candidates"]) == 3
    assert out["candidates"][0]["distance"] <= out["candidates"][1]["distance"]
    assert main(["plan", "livr"]) == 2
    assert "Liver" in capsys.readouterr().err


def test_negative_volume_is_rejected(capsys):
    assert main(["recipe", "agar", "--volume", "-1"]) == 2
    assert "volume" in capsys.readouterr().err


def test_table_tissues(capsys):
    rows = run_json(capsys, "table", "tissues")
    soft = [r for r in rows if r["tissue"] == "Soft Tissue"][0]
    assert soft["speed_m_per_s"] == 1561 and soft["density_kg_per_m3"] == 1043


def test_help_explains_each_subcommand(capsys):
    for cmd in ("water", "ethanol", "recipe", "plan", "tank", "table"):
        with pytest.raises(SystemExit) as exc:
            main([cmd, "--help"])
        assert exc.value.code == 0
        assert "--json" in capsys.readouterr().out


def test_installed_console_script():
    exe = shutil.which("phantomkit") or str(__import__("pathlib").Path(sys.executable).with_name("phantomkit"))
    res = subprocess.run([exe, "water", "25", "--json"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["rows"][0]["speed_m_per_s"] == pytest.approx(1496.70, abs=0.05)
