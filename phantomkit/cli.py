"""Command-line interface: ``phantomkit water|ethanol|recipe|table|plan|tank``.

Human-readable tables by default, ``--json`` for machines. Command-line
values are given in the units lab staff use (mm or cm, us, MHz, C); they
are converted to SI before the library is called. Every length flag comes
in both units (``--thickness-mm`` or ``--thickness-cm``, ``--diameter-mm``
or ``--diameter-cm``); every enumerated option lists its choices in
``--help``. Errors in the input are reported in one line on stderr with
exit code 2 (usage errors with the subcommand's usage); warnings
(:class:`phantomkit.ValidityWarning`, :class:`phantomkit.PlausibilityWarning`)
are printed on stderr.

The library is imported only when a command runs, so ``phantomkit --help``
answers at once.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings

# Choices of the enumerated options. They are the library's own constants
# (water.MODELS, ethanol.MODELS, ethanol.BASES, planner.USES, ...), repeated
# here so that building the parser imports nothing heavy; a test checks that
# they agree.
WATER_MODELS = ("marczak", "bilaniuk-wong", "del-grosso")
ETHANOL_MODELS = ("corrected", "thesis-eq7")
BASES = ("volume", "mass")
SETUPS = ("through", "through-transmission", "pulse-echo")
ATTENUATION_KINDS = ("amplitude", "power", "intensity")
USES = ("needle", "liquid-bath", "any")
SHEET_FORMATS = ("text", "markdown", "html")
TABLES = ("agar-gelatin", "materials", "tissues")
TANK_QUANTITIES = ("speed", "delay", "attenuation", "impedance", "reflection", "wavelength", "nearfield",
                   "backscatter")


class _UsageError(Exception):
    """A missing or conflicting option: reported with the subcommand's usage."""


def _jsonable(obj):
    import numpy as np
    from dataclasses import asdict, is_dataclass

    if is_dataclass(obj) and not isinstance(obj, type):
        return _jsonable(asdict(obj))
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return None if not np.isfinite(v) else v
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if hasattr(obj, "numerator") and hasattr(obj, "denominator"):  # Fraction
        return float(obj)
    return obj


def _emit(args, payload, text: str) -> None:
    if args.json:
        print(json.dumps(_jsonable(payload), indent=None))
    else:
        print(text)


def _table(rows: list[dict], columns: list[tuple[str, str, str]]) -> str:
    """Format rows as an aligned text table; columns are (key, header, fmt)."""
    cells = [[h for _, h, _ in columns]]
    for r in rows:
        cells.append([("" if r[k] is None else format(r[k], f)) for k, _, f in columns])
    widths = [max(len(row[i]) for row in cells) for i in range(len(columns))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(row, widths)) for row in cells]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _length(args, base: str, to: str) -> float:
    """A length from ``--BASE-mm`` or ``--BASE-cm`` (exactly one), in ``to`` ("m" or "cm")."""
    mm, cm = getattr(args, f"{base}_mm", None), getattr(args, f"{base}_cm", None)
    flag = base.replace("_", "-")
    if mm is not None and cm is not None:
        raise _UsageError(f"give --{flag}-mm or --{flag}-cm, not both")
    if mm is None and cm is None:
        raise _UsageError(f"{args.command} {getattr(args, 'quantity', '')}".strip()
                          + f" needs --{flag}-mm or --{flag}-cm")
    if to == "cm":
        return mm / 10.0 if mm is not None else cm
    return mm * 1e-3 if mm is not None else cm * 1e-2


# ---------------------------------------------------------------- water
def cmd_water(args) -> None:
    from phantomkit import water

    temps = args.temp_c or [20.0, 25.0, 37.0]
    rows = []
    for t in temps:
        rows.append(
            {
                "temp_c": float(t),
                "speed_m_per_s": water.sound_speed(t, model=args.model),
                "density_kg_per_m3": water.density(t),
                "impedance_mrayl": water.impedance(t, model=args.model) / 1e6,
            }
        )
    text = f"Pure water, speed of sound model: {args.model}\n" + _table(
        rows,
        [
            ("temp_c", "T (C)", ".2f"),
            ("speed_m_per_s", "c (m/s)", ".2f"),
            ("density_kg_per_m3", "rho (kg/m^3)", ".3f"),
            ("impedance_mrayl", "Z (MRayl)", ".4f"),
        ],
    )
    _emit(args, {"model": args.model, "rows": rows}, text)


# -------------------------------------------------------------- ethanol
def cmd_ethanol(args) -> None:
    from phantomkit import ethanol

    if (args.fraction is None) == (args.speed is None):
        raise _UsageError("give exactly one of --fraction or --speed")
    if args.speed is not None:  # solved on the asked basis, densities at --temp-c
        frac = ethanol.fraction_for_speed(args.speed, args.temp_c, model=args.model, basis=args.basis)
    else:
        frac = args.fraction
    speed = ethanol.sound_speed(frac, args.temp_c, model=args.model, basis=args.basis)
    m = ethanol.mix(args.volume_l, frac, basis=args.basis, temp_c=args.temp_c)
    payload = {
        "temp_c": args.temp_c,
        "model": args.model,
        "ethanol_fraction": frac,
        "basis": args.basis,
        "ethanol_volume_fraction": m.ethanol_volume_fraction,
        "ethanol_mass_fraction": m.ethanol_mass_fraction,
        "speed_m_per_s": speed,
        "volume_l": args.volume_l,
        "mix": m,
    }
    text = (
        f"Water-ethanol at {args.temp_c:g} C (model {args.model!r}):\n"
        f"  ethanol fraction ({args.basis}): {frac:.4f}  ({100 * frac:.2f} %)\n"
        f"  by volume {100 * m.ethanol_volume_fraction:.2f} %, by mass {100 * m.ethanol_mass_fraction:.2f} % "
        f"(densities at {args.temp_c:g} C)\n"
        f"  speed of sound: {speed:.2f} m/s\n"
        f"  for {args.volume_l:g} l: {m.ethanol_ml:.1f} ml ethanol ({m.ethanol_g:.1f} g) + {m.water_ml:.1f} ml "
        f"distilled water ({m.water_g:.1f} g)\n"
        f"  note: {m.note}"
    )
    _emit(args, payload, text)


# --------------------------------------------------------------- recipe
def _pairs(values, flag: str) -> list[tuple[str, str | None]]:
    out = []
    for v in values or []:
        name, sep, val = v.partition("=")
        if not name.strip():
            raise _UsageError(f"{flag} needs NAME or NAME=VALUE, got {v!r}")
        out.append((name.strip(), val.strip() if sep else None))
    return out


def _number(text: str, what: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"{what} must be a number, got {text!r}") from None


def _print_sheet(sheet, fmt: str) -> None:
    print({"text": str, "markdown": lambda s: s.to_markdown(), "html": lambda s: s.to_html()}[fmt](sheet))


def cmd_recipe(args) -> None:
    from phantomkit import recipes

    if args.list or not args.name:
        rows = [{"name": r.name, "title": r.title, "volume_l": float(r.volume_l), "recommended": r.recommended,
                 "form": r.form.state if r.form else "", "uses": ", ".join(r.form.uses) if r.form else ""}
                for r in recipes.all_recipes()]
        text = "Recipes (phantomkit recipe NAME --volume LITRES):\n" + _table(
            rows, [("name", "name", ""), ("volume_l", "base volume (l)", ".2f"), ("form", "form", ""),
                   ("uses", "uses", ""), ("recommended", "recommended", ""), ("title", "title", "")])
        _emit(args, rows, text)
        return
    r = recipes.get(args.name)
    params = {}
    for name, val in _pairs(args.param, "--param"):
        if val is None:
            raise _UsageError(f"--param needs NAME=VALUE, got {name!r}")
        params[name] = _number(val, f"--param {name}")
    if params:
        r = r.with_params(**params)
    for name, val in _pairs(args.additive, "--additive"):
        r = r.with_additive(name, None if val is None else _number(val, f"--additive {name}"))
    if args.volume is not None:
        r = r.scale(args.volume)
    if args.sheet and not args.json:
        _print_sheet(r.sheet(use_temp_c=args.use_temp_c), args.sheet)
        return
    if args.json:
        frame = r.to_frame()
        payload = {
            "name": r.name,
            "title": r.title,
            "volume_l": float(r.volume_l),
            "recommended": r.recommended,
            "settings": list(r.settings()),
            "form": r.form,
            "fabrication_ready": r.fabrication_ready,
            "ingredients": json.loads(frame.to_json(orient="records")),
            "steps": [s.text for s in r.steps],
            "step_details": list(r.steps),
            "expected": r.expected,
            "shelf_life": r.shelf_life,
            "basis": r.basis,
            "source": r.source,
            "safety": [n for n in r.safety() if n.hazardous],
            "sheet": r.sheet(use_temp_c=args.use_temp_c).to_dict(),
        }
        print(json.dumps(_jsonable(payload)))
    else:
        print(r.describe())


# ---------------------------------------------------------------- table
def cmd_table(args) -> None:
    from phantomkit import tables

    frame = {"tissues": tables.tissues, "materials": tables.materials, "agar-gelatin": tables.agar_gelatin}[
        args.name]()
    if args.json:
        print(frame.to_json(orient="records"))
    else:
        import pandas as pd

        with pd.option_context("display.max_rows", None, "display.max_columns", None,
                               "display.width", 200, "display.max_colwidth", 40):
            print(frame.to_string(index=False))


# ----------------------------------------------------------------- plan
def cmd_plan(args) -> None:
    from phantomkit.planner import plan as make_plan

    if args.top < 0:
        raise _UsageError(f"--top must be >= 0 (0: all candidates), got {args.top}")
    p = make_plan(
        args.target,
        speed_m_per_s=args.speed,
        attenuation_db_per_cm_mhz=args.attenuation,
        elasticity_kpa=args.elasticity,
        temp_c=args.temp_c,
        volume_l=args.volume,
        use=args.use,
    )
    top = args.top or None
    if p.candidates and not 1 <= args.rank <= len(p.candidates):
        raise _UsageError(f"--rank must lie in [1, {len(p.candidates)}], got {args.rank}")
    sheet = p.sheet(args.rank) if p.candidates else None
    if args.json:
        frame = p.to_frame()
        if top:
            frame = frame.head(top)
        print(json.dumps(_jsonable({"target": p.target, "use": p.use, "feasible": p.feasible, "verdict": p.verdict,
                                    "notes": list(p.notes), "tolerance": p.tolerance,
                                    "excluded": [{"recipe": n, "why": w} for n, w in p.excluded],
                                    "candidates": json.loads(frame.to_json(orient="records")),
                                    "sheet": None if sheet is None else sheet.to_dict()})))
        return
    if args.sheet:
        if sheet is None:
            raise ValueError(p.verdict)
        _print_sheet(sheet, args.sheet)
        return
    text = p.to_text(top=top)
    if args.show_best and p.candidates:
        text += "\n\nBest candidate, scaled:\n\n" + p.best.recipe.describe()
        text += "\n\n(fabrication sheet: add --sheet text, --sheet markdown or --sheet html)"
    print(text)


# ----------------------------------------------------------------- tank
def _water_speed(args) -> float:
    from phantomkit import water

    if args.water_speed is not None:
        return args.water_speed
    return water.sound_speed(args.water_temp_c)


def _need(args, *names: str) -> None:
    missing = [n for n in names if getattr(args, n) is None]
    if missing:
        raise _UsageError(f"tank {args.quantity} needs " + ", ".join("--" + m.replace("_", "-") for m in missing))


def cmd_tank(args) -> None:
    from phantomkit import tank
    from phantomkit._validate import positive

    kind = args.quantity
    if kind == "speed":
        _need(args, "delay_us")
        d = _length(args, "thickness", "m")
        cw = _water_speed(args)
        c = tank.speed_of_sound(args.delay_us * 1e-6, d, cw, setup=args.setup)
        payload = {"speed_m_per_s": c, "water_speed_m_per_s": cw, "setup": args.setup, "thickness_m": d}
        text = f"speed of sound in the sample (eq. 1, {args.setup}): {c:.2f} m/s  (water {cw:.2f} m/s)"
    elif kind == "delay":
        _need(args, "speed")
        d = _length(args, "thickness", "m")
        cw = _water_speed(args)
        dt = tank.expected_delay(args.speed, d, cw, setup=args.setup)
        payload = {"delay_s": dt, "water_speed_m_per_s": cw, "setup": args.setup, "thickness_m": d}
        text = f"expected delay t_sample - t_water ({args.setup}): {dt * 1e6:.5f} us  (water {cw:.2f} m/s)"
    elif kind == "attenuation":
        _need(args, "ratio", "kind")
        d_cm = _length(args, "thickness", "cm")
        a = tank.attenuation(args.ratio, d_cm, kind=args.kind)
        payload = {"attenuation_db_per_cm": a, "kind": args.kind, "thickness_cm": d_cm}
        text = f"attenuation (eq. 2, {args.kind} ratio): {a:.4f} dB/cm"
        if args.frequency_mhz is not None:
            f = float(positive(args.frequency_mhz, "--frequency-mhz", "MHz"))
            tank._check_frequency(f * 1e6, "--frequency-mhz (as Hz)")
            payload["attenuation_db_per_cm_mhz"] = a / f
            text += f" = {a / f:.4f} dB/(cm MHz) at {f:g} MHz"
    elif kind == "impedance":
        _need(args, "density", "speed")
        z = tank.impedance(args.density, args.speed)
        payload = {"impedance_pa_s_per_m": z}
        text = f"acoustic impedance (eq. 3): {z:.4g} Pa*s/m = {z / 1e6:.4f} MRayl"
    elif kind == "reflection":
        _need(args, "z1_mrayl", "z2_mrayl")
        z1, z2 = args.z1_mrayl * 1e6, args.z2_mrayl * 1e6
        payload = {
            "pressure_reflection": tank.reflection_coefficient(z1, z2),
            "pressure_transmission": tank.transmission_coefficient(z1, z2),
            "intensity_reflection": tank.reflection_coefficient(z1, z2, kind="intensity"),
            "intensity_transmission": tank.transmission_coefficient(z1, z2, kind="intensity"),
        }
        text = "\n".join(f"{k.replace('_', ' ')}: {v:.6f}" for k, v in payload.items())
    elif kind == "wavelength":
        _need(args, "speed", "frequency_mhz")
        lam = tank.wavelength(args.speed, args.frequency_mhz * 1e6)
        payload = {"wavelength_m": lam}
        text = f"wavelength (eq. 5): {lam * 1e3:.4f} mm"
    elif kind == "nearfield":
        _need(args, "frequency_mhz", "speed")
        dia = _length(args, "diameter", "m")
        n = tank.near_field_distance(dia, args.frequency_mhz * 1e6, args.speed)
        payload = {"near_field_m": n}
        text = f"near-field distance N = D^2/(4 lambda) (eq. 6 corrected): {n * 1e3:.2f} mm"
    elif kind == "backscatter":
        _need(args, "ratio")
        mu = tank.backscatter(args.ratio)
        payload = {"backscatter_db": mu}
        text = f"backscatter (eq. 4): {mu:.3f} dB"
    else:  # pragma: no cover - argparse restricts the choices
        raise ValueError(f"unknown tank quantity {kind!r}")
    _emit(args, payload, text)


# --------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="phantomkit",
        description="Acoustics of tissue-mimicking ultrasound phantoms: water and water-ethanol "
        "sound speed, water-tank calculations, the recipes of the source thesis scaled to any "
        "volume, and a planner that proposes a recipe for a target tissue and a use, with a "
        "fabrication sheet.",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add(name, help_, func):
        sp = sub.add_parser(name, help=help_, description=help_)
        sp.add_argument("--json", action="store_true", help="machine-readable JSON output")
        sp.set_defaults(func=func, _parser=sp)
        return sp

    def choices_help(text: str, choices, default=None) -> str:
        listed = ", ".join(choices)
        return f"{text}: {listed}" + (f" (default {default})" if default is not None else "")

    sp = add("water", "Speed of sound, density and impedance of pure water vs temperature.", cmd_water)
    sp.add_argument("temp_c", nargs="*", type=float, help="temperatures in C (default 20 25 37)")
    sp.add_argument("--model", default="marczak", choices=WATER_MODELS,
                    help=choices_help("speed-of-sound model", WATER_MODELS, "marczak"))

    sp = add("ethanol", "Water-ethanol mixture: speed for a fraction, or the fraction and amounts for a speed.",
             cmd_ethanol)
    sp.add_argument("--fraction", type=float, help="ethanol fraction in [0, 1], on --basis")
    sp.add_argument("--speed", type=float, help="target speed of sound in m/s")
    sp.add_argument("--temp-c", type=float, default=25.0,
                    help="mixture temperature in C, for the speed and the densities (default 25)")
    sp.add_argument("--volume-l", "--volume", type=float, default=1.0, dest="volume_l",
                    help="litres to mix (default 1)")
    sp.add_argument("--basis", default="volume", choices=BASES,
                    help=choices_help("what the fraction is a fraction of (unmixed liquids)", BASES, "volume"))
    sp.add_argument("--model", default="corrected", choices=ETHANOL_MODELS,
                    help=choices_help("speed model", ETHANOL_MODELS, "corrected"))

    sp = add("recipe", "Print a phantom recipe (shopping list, steps, expected properties, safety), scaled; "
             "or its fabrication sheet.", cmd_recipe)
    sp.add_argument("name", nargs="?", help="recipe name, e.g. agar-gelatin; omit to list them")
    sp.add_argument("--volume", type=float, help="final volume in litres (default: the source's)")
    sp.add_argument("--additive", action="append", metavar="NAME[=AMOUNT]",
                    help="switch on an additive, at the source's amount or AMOUNT in the additive's unit "
                         "(repeatable), e.g. --additive metamucil --additive n-propanol=8.2")
    sp.add_argument("--param", action="append", metavar="NAME=VALUE",
                    help="set a parameter (repeatable), e.g. --param gelatin_pct=5 --param agar_pct=2")
    sp.add_argument("--sheet", choices=SHEET_FORMATS,
                    help=choices_help("print the fabrication sheet instead", SHEET_FORMATS))
    sp.add_argument("--use-temp-c", type=float, default=25.0,
                    help="temperature the phantom is used at, for the sheet, in C (default 25)")
    sp.add_argument("--list", action="store_true", help="list the recipes")

    sp = add("table", "Print a property table: tissues (Table 1), materials (chapter III), "
             "agar-gelatin (Table 2).", cmd_table)
    sp.add_argument("name", choices=TABLES, help=choices_help("which table", TABLES))

    sp = add("plan", "Rank the recipes for a target tissue (Table 1 name) or explicit properties, for a use; "
             "say whether anything fits; print the fabrication sheet.", cmd_plan)
    sp.add_argument("target", nargs="?", help="tissue name from Table 1, e.g. 'soft tissue'")
    sp.add_argument("--speed", type=float, help="target speed of sound in m/s")
    sp.add_argument("--attenuation", type=float, help="target attenuation in dB/(cm MHz)")
    sp.add_argument("--elasticity", type=float, help="target Young's modulus in kPa")
    sp.add_argument("--use", default="needle", choices=USES,
                    help=choices_help("what the phantom is for (needle: a mouldable gel or solid that holds a "
                                      "needle track; liquid-bath: a liquid test medium)", USES, "needle"))
    sp.add_argument("--temp-c", type=float, default=25.0,
                    help="phantom temperature in C (default 25): water models and the sheet's use steps")
    sp.add_argument("--volume", type=float, default=1.0, help="volume to make (the mould), litres (default 1)")
    sp.add_argument("--top", type=int, default=10, help="candidates to print or return (default 10; 0: all)")
    sp.add_argument("--sheet", choices=SHEET_FORMATS,
                    help=choices_help("print the fabrication sheet of candidate --rank", SHEET_FORMATS))
    sp.add_argument("--rank", type=int, default=1, help="candidate for --sheet and the JSON sheet (default 1)")
    sp.add_argument("--show-best", action="store_true", help="also print the best recipe, scaled")

    sp = add("tank", "Water-tank calculations (thesis eqs. 1-6, reflection/transmission).", cmd_tank)
    sp.add_argument("quantity", choices=TANK_QUANTITIES, help=choices_help("what to compute", TANK_QUANTITIES))
    sp.add_argument("--delay-us", type=float, help="t_sample - t_water in microseconds (speed)")
    sp.add_argument("--thickness-mm", type=float, help="sample thickness in mm (speed, delay, attenuation)")
    sp.add_argument("--thickness-cm", type=float, help="sample thickness in cm (speed, delay, attenuation)")
    sp.add_argument("--setup", default="through", choices=SETUPS,
                    help=choices_help("measurement set-up", SETUPS, "through"))
    sp.add_argument("--water-temp-c", type=float, default=20.0, help="water temperature in C (default 20)")
    sp.add_argument("--water-speed", type=float, help="water speed in m/s (overrides --water-temp-c)")
    sp.add_argument("--speed", type=float, help="speed of sound in m/s")
    sp.add_argument("--density", type=float, help="density in kg/m^3 (impedance)")
    sp.add_argument("--ratio", type=float, help="A/A0 (attenuation) or I/I0 (backscatter)")
    sp.add_argument("--kind", choices=ATTENUATION_KINDS,
                    help=choices_help("what --ratio compares (attenuation)", ATTENUATION_KINDS))
    sp.add_argument("--frequency-mhz", type=float, help="frequency in MHz")
    sp.add_argument("--diameter-mm", type=float, help="aperture diameter in mm (nearfield)")
    sp.add_argument("--diameter-cm", type=float, help="aperture diameter in cm (nearfield)")
    sp.add_argument("--z1-mrayl", type=float, help="impedance of medium 1 in MRayl (reflection)")
    sp.add_argument("--z2-mrayl", type=float, help="impedance of medium 2 in MRayl (reflection)")
    return p


def _print_warnings(command: str, caught) -> None:
    """Print each recorded UserWarning once, on stderr (also when the command then failed)."""
    seen = set()
    for w in caught:
        if issubclass(w.category, UserWarning) and str(w.message) not in seen:
            seen.add(str(w.message))
            print(f"phantomkit {command}: warning: {w.message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from phantomkit._warnings import PlausibilityWarning, ValidityWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ValidityWarning)
        warnings.simplefilter("always", PlausibilityWarning)
        try:
            args.func(args)
        except _UsageError as exc:
            _print_warnings(args.command, caught)
            args._parser.error(str(exc))  # the subcommand's usage, exit code 2
        except BrokenPipeError:  # output piped into head & co.
            sys.stderr.close()
            return 0
        except (ValueError, TypeError) as exc:
            _print_warnings(args.command, caught)
            print(f"phantomkit {args.command}: error: {exc}", file=sys.stderr)
            return 2
    _print_warnings(args.command, caught)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
