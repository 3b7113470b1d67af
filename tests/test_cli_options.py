"""Issue 11: the command line's rough edges -- length units, choices, --top, usage, start-up, warnings.

Reference values are the thesis equations worked by hand (eq. 1: c = c_w /
(1 + c_w dt / d); eq. 2 for amplitudes: -(20 / d) log10(A / A0); eq. 6
corrected: N = D^2 / (4 lambda)).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys

import pytest

from phantomkit import cli
from phantomkit.cli import build_parser, main

CW = 1482.346


def run_json(capsys, *argv):
    assert main([*argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def usage_error(capsys, *argv) -> str:
    with pytest.raises(SystemExit) as exc:
        main(list(argv))
    assert exc.value.code == 2
    return capsys.readouterr().err


def subparsers() -> dict[str, argparse.ArgumentParser]:
    p = build_parser()
    action = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)][0]
    return dict(action.choices)


# ------------------------------------------------------------- lengths
def test_every_length_flag_comes_in_mm_and_cm():
    for name, sp in subparsers().items():
        flags = {o for a in sp._actions for o in a.option_strings}
        for f in flags:
            for a, b in (("-mm", "-cm"), ("-cm", "-mm")):
                if f.endswith(a):
                    assert f[: -len(a)] + b in flags, f"{name}: {f} has no {b} twin"


def test_tank_attenuation_takes_millimetres(capsys):
    # the issue: `tank attenuation --thickness-mm 20` failed with "needs --thickness-cm"
    # by hand: -(20 / 2 cm) log10(0.5) = 3.0103 dB/cm; at 2 MHz 1.5051 dB/(cm MHz)
    mm = run_json(capsys, "tank", "attenuation", "--ratio", "0.5", "--thickness-mm", "20", "--kind", "amplitude",
                  "--frequency-mhz", "2")
    cm = run_json(capsys, "tank", "attenuation", "--ratio", "0.5", "--thickness-cm", "2", "--kind", "amplitude",
                  "--frequency-mhz", "2")
    assert mm["attenuation_db_per_cm"] == pytest.approx(20 / 2 * math.log10(2)) == cm["attenuation_db_per_cm"]
    assert mm["attenuation_db_per_cm_mhz"] == pytest.approx(10 * math.log10(2) / 2)
    assert mm["thickness_cm"] == pytest.approx(2.0)


@pytest.mark.parametrize("quantity, extra", [("speed", ["--delay-us", "-0.25256"]), ("delay", ["--speed", "1540"])])
def test_tank_speed_and_delay_take_centimetres(capsys, quantity, extra):
    a = run_json(capsys, "tank", quantity, *extra, "--thickness-cm", "1", "--water-speed", str(CW))
    b = run_json(capsys, "tank", quantity, *extra, "--thickness-mm", "10", "--water-speed", str(CW))
    assert a == b
    if quantity == "speed":  # eq. 1 by hand: 1482.346 / (1 + 1482.346 * -0.25256e-6 / 0.01) = 1540.00
        assert a["speed_m_per_s"] == pytest.approx(CW / (1 + CW * -0.25256e-6 / 0.01))
    else:  # 0.01 (1/1540 - 1/1482.346) = -0.25256 us
        assert a["delay_s"] == pytest.approx(0.01 * (1 / 1540 - 1 / CW))


def test_nearfield_diameter_in_cm(capsys):
    # N = D^2 f / (4 c) = 0.01^2 * 5e6 / (4 * 1540) = 0.0811688 m
    out = run_json(capsys, "tank", "nearfield", "--diameter-cm", "1", "--frequency-mhz", "5", "--speed", "1540")
    assert out["near_field_m"] == pytest.approx(0.01 ** 2 * 5e6 / (4 * 1540))


def test_both_units_or_none_is_a_usage_error(capsys):
    err = usage_error(capsys, "tank", "attenuation", "--ratio", "0.5", "--kind", "power", "--thickness-mm", "20",
                      "--thickness-cm", "2")
    assert "not both" in err and err.startswith("usage: phantomkit tank")
    err = usage_error(capsys, "tank", "attenuation", "--ratio", "0.5", "--kind", "power")
    assert "--thickness-mm or --thickness-cm" in err


# ------------------------------------------------------------- choices
def test_every_enumerated_option_lists_its_choices_in_help():
    n = 0
    for name, sp in subparsers().items():
        text = sp.format_help()
        for a in sp._actions:
            if a.choices and not isinstance(a, argparse._SubParsersAction):
                n += 1
                help_text = " ".join((a.help or "").split())
                for c in a.choices:
                    assert c in help_text, f"{name} {a.dest}: {c!r} not listed in its help"
                    assert c in text
    assert n >= 9  # water --model, ethanol --basis/--model, recipe --sheet, table, plan --use/--sheet, tank x3


def test_model_and_setup_reject_free_text(capsys):
    assert "invalid choice" in usage_error(capsys, "water", "25", "--model", "marzcak")
    assert "invalid choice" in usage_error(capsys, "tank", "speed", "--delay-us", "-0.2", "--thickness-mm", "10",
                                           "--setup", "echo")


def test_cli_choices_are_the_librarys():
    from phantomkit import ethanol, planner, tank, water

    assert cli.WATER_MODELS == water.MODELS
    assert cli.ETHANOL_MODELS == ethanol.MODELS and cli.BASES == ethanol.BASES
    assert cli.USES == planner.USES
    assert cli.SETUPS == tank._SETUPS and cli.ATTENUATION_KINDS == tank._ATTENUATION_KINDS


# ------------------------------------------------------------- usage
def test_errors_print_the_subcommands_usage(capsys):
    # the issue: "needs --thickness-cm, --kind" with the top-level usage
    err = usage_error(capsys, "tank", "attenuation", "--thickness-mm", "20")
    assert err.startswith("usage: phantomkit tank") and "tank attenuation needs --ratio, --kind" in err
    assert "thickness" not in err.splitlines()[-1]
    err = usage_error(capsys, "plan", "soft tissue", "--top", "-1")
    assert err.startswith("usage: phantomkit plan") and "--top" in err.splitlines()[-1]
    err = usage_error(capsys, "plan", "soft tissue", "--rank", "99")
    assert "--rank must lie in [1, " in err


# ------------------------------------------------------------- --top
def test_top_is_honoured_in_text_output(capsys):
    from phantomkit.planner import plan

    n_all = len(plan("soft tissue").candidates)
    assert n_all > 3
    assert main(["plan", "soft tissue", "--top", "3"]) == 0
    lines = capsys.readouterr().out.splitlines()
    table = lines[lines.index(next(x for x in lines if x.startswith("#  recipe"))) + 2:]
    rows = [x for x in table[: table.index("")] if x[:1].isdigit()]
    assert [r.split()[0] for r in rows] == ["1", "2", "3"]
    assert f"... {n_all - 3} more candidate(s)" in "\n".join(lines)
    still_off = lines[lines.index(next(x for x in lines if x.startswith("Still off"))) + 1:]
    assert [x.split(".")[0].strip() for x in still_off if x.startswith("   ")][:4] == ["1", "2", "3"]
    assert main(["plan", "soft tissue", "--top", "0"]) == 0
    assert "more candidate(s)" not in capsys.readouterr().out


# ------------------------------------------------------------- feasible
def test_plan_says_first_whether_anything_fits(capsys):
    assert main(["plan", "muscle"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("Plan for Muscle")
    assert lines[1].startswith("NOT FEASIBLE: No recipe of the source reaches attenuation 1.09 dB/(cm MHz)")
    out = run_json(capsys, "plan", "muscle")
    assert out["feasible"] is False and out["verdict"].startswith("No recipe of the source reaches")
    assert out["use"] == "needle" and {"recipe": "water", "why": "a liquid: no shape, no needle track"} in out[
        "excluded"]
    assert run_json(capsys, "plan", "soft tissue")["feasible"] is True


def test_plan_temperature_and_sheet_formats(capsys):
    # the issue: "(22 °C, 2 l)" but the gel prediction silently at the source's temperature
    assert main(["plan", "liver", "--volume", "2", "--temp-c", "22", "--show-best"]) == 0
    text = capsys.readouterr().out
    assert "(22 °C, 2 l)" in text and "does not change their predictions" in text
    assert main(["plan", "liver", "--volume", "2", "--temp-c", "22", "--sheet", "markdown"]) == 0
    md = capsys.readouterr().out
    assert md.startswith("# Fabrication sheet: ") and "22 °C" in md and "## Safety" in md
    assert main(["plan", "liver", "--sheet", "html"]) == 0
    assert capsys.readouterr().out.startswith("<!DOCTYPE html>")
    sheet = run_json(capsys, "plan", "liver", "--volume", "2")["sheet"]
    assert sheet["recipe"] == "gelatin" and sheet["steps"] and sheet["safety"]


# ------------------------------------------------------------- warnings
def test_cli_prints_the_plausibility_warning(capsys):
    # the issue: a 1 ms tank delay gave 9.9 m/s without a word; eq. 1 by hand: 9.933 m/s
    assert main(["tank", "speed", "--delay-us", "1000", "--thickness-mm", "10", "--water-speed", str(CW),
                 "--json"]) == 0
    res = capsys.readouterr()
    assert json.loads(res.out)["speed_m_per_s"] == pytest.approx(CW / (1 + CW * 1e-3 / 0.01))
    err = res.err
    assert "phantomkit tank: warning: speed_of_sound: delay_s = 0.001 s" in err


def test_negative_frequency_is_an_error_and_the_ratio_warning_still_shows(capsys):
    assert main(["tank", "attenuation", "--ratio", "1.5", "--thickness-mm", "20", "--kind", "amplitude",
                 "--frequency-mhz", "-5"]) == 2
    err = capsys.readouterr().err
    assert "error: --frequency-mhz must be positive" in err
    assert "warning: attenuation: ratio = 1.5 is above 1" in err
    assert main(["tank", "wavelength", "--speed", "1540", "--frequency-mhz", "-5"]) == 2
    assert "frequency_hz must be positive" in capsys.readouterr().err


# ------------------------------------------------------------- start-up
def test_help_imports_nothing_heavy():
    # `phantomkit --help` answers without numpy, scipy, pandas or matplotlib (lazy imports)
    code = ("import sys\n"
            "from phantomkit import cli\n"
            "try:\n    cli.main(['--help'])\nexcept SystemExit:\n    pass\n"
            "heavy = [m for m in ('numpy', 'scipy', 'pandas', 'matplotlib') if m in sys.modules]\n"
            "print(repr(heavy), file=sys.stderr)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stderr.strip().splitlines()[-1] == "[]"
    assert "usage: phantomkit" in res.stdout and "plan" in res.stdout
