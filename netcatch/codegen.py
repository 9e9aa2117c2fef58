"""Generators that carry params.toml into C (a header) and into the docs (a Markdown table).

Floats are written as C99 hexadecimal literals (float.hex), so the header holds exactly the same
IEEE-754 double as Python: no decimal round trip, no "close enough".
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

from netcatch import contracts
from netcatch import params as params_mod
from netcatch.layout import write_atomic

HEADER_GUARD = "NETCATCH_PARAMS_H"
MACRO_PREFIX = "NC_"


def _c_scalar(value: object) -> str:
    if isinstance(value, bool):
        return "1" if value else "0"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return value.hex()
    raise TypeError(f"cannot write {value!r} to C")


def macro_name(section: str, key: str, index: int | None = None) -> str:
    name = f"{MACRO_PREFIX}{section}_{key}".upper()
    return name if index is None else f"{name}_{index}"


def header_entries(p: params_mod.Params) -> list[tuple[str, object]]:
    """(macro name, value) for every scalar, arrays flattened to NAME_0, NAME_1, ..."""
    entries: list[tuple[str, object]] = []
    for section, key, value, _doc in params_mod.iter_values(p):
        if isinstance(value, tuple):
            entries.extend((macro_name(section, key, i), item) for i, item in enumerate(value))
        else:
            entries.append((macro_name(section, key), value))
    return entries


def params_fingerprint(p: params_mod.Params) -> str:
    """A short hash over every value, so C and Python can check they were built from one file."""
    text = "\n".join(f"{name}={_c_scalar(value)}" for name, value in header_entries(p))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def render_header(p: params_mod.Params, source: str) -> str:
    lines = [
        f"/* Generated from {source} by `netcatch params header`. Do not edit: change params.toml. */",
        f"#ifndef {HEADER_GUARD}",
        f"#define {HEADER_GUARD}",
        "",
        f'#define {MACRO_PREFIX}PARAMS_FINGERPRINT "{params_fingerprint(p)}"',
        "",
    ]
    for section, key, value, doc in params_mod.iter_values(p):
        lines.append(f"/* [{section}] {key}: {doc} */")
        if isinstance(value, tuple):
            for i, item in enumerate(value):
                lines.append(f"#define {macro_name(section, key, i)} ({_c_scalar(item)})")
            items = ", ".join(macro_name(section, key, i) for i in range(len(value)))
            lines.append(f"#define {macro_name(section, key)}_INIT {{{items}}}")
        else:
            lines.append(f"#define {macro_name(section, key)} ({_c_scalar(value)})")
    lines += ["", "/* Derived values (netcatch/params.py), so that C never recomputes them differently. */"]
    lines += [f"#define {name} ({_c_scalar(value)})" for name, value in derived_entries(p)]
    lines += ["", *contracts.render_c()]
    lines += ["", f"#endif /* {HEADER_GUARD} */", ""]
    return "\n".join(lines)


def derived_entries(p: params_mod.Params) -> list[tuple[str, object]]:
    mixer_inverse = p.mixer_inverse()
    entries: list[tuple[str, object]] = [
        (f"{MACRO_PREFIX}DERIVED_MIXER_INVERSE_{r}_{c}", float(mixer_inverse[r, c])) for r in range(4) for c in range(4)
    ]
    entries += [
        (f"{MACRO_PREFIX}DERIVED_THRUST_MIN_PER_ROTOR_N", p.thrust_min_per_rotor_n),
        (f"{MACRO_PREFIX}DERIVED_HOVER_MOTOR_SPEED_RAD_S", p.hover_motor_speed_rad_s),
        *((f"{MACRO_PREFIX}DERIVED_DRAG_COEFF_N_S2_PER_M2_{i}", c) for i, c in enumerate(p.drag_coeff_n_s2_per_m2)),
        (f"{MACRO_PREFIX}DERIVED_MOTOR_LAG_DECAY", p.motor_lag_decay),
        (f"{MACRO_PREFIX}DERIVED_COMMAND_DELAY_STEPS", p.command_delay_steps),
        (f"{MACRO_PREFIX}DERIVED_MAX_COMMAND_DELAY_STEPS", p.max_command_delay_steps),
        (f"{MACRO_PREFIX}DERIVED_DT_ENV_S", p.dt_env_s),
        (f"{MACRO_PREFIX}DERIVED_EPISODE_STEPS", p.episode_steps),
    ]
    return entries


def render_docs(p: params_mod.Params, source: str) -> str:
    lines = [
        "# Parameters",
        "",
        f"Generated from `{source}` by `make docs` (`netcatch params docs`); do not edit by hand.",
        "The same values reach C through `build/include/netcatch_params.h` (`make header`).",
        "Section numbers refer to `../shared/spec/vehicle.md` (vehicle tables) and `interception.md` (task tables).",
        "",
        "| key | value | meaning |",
        "|---|---|---|",
    ]
    for section, key, value, doc in params_mod.iter_values(p):
        shown = "[" + ", ".join(repr(v) for v in value) + "]" if isinstance(value, tuple) else repr(value)
        lines.append(f"| `{section}.{key}` | {shown} | {doc} |")
    lines += [
        "",
        "Derived (computed from the values above, not stored):",
        "",
        f"- hover motor speed: {p.hover_motor_speed_rad_s:.1f} rad/s",
        f"- maximum collective thrust: {p.max_collective_thrust_n:.2f} N, "
        f"thrust-to-weight {p.thrust_to_weight:.2f}",
        f"- minimum rotor thrust k_f W_min^2: {p.thrust_min_per_rotor_n:.3e} N",
        "- body drag coefficients 0.5 rho C_d A_ref (x, y, z): "
        + ", ".join(f"{c:.3e}" for c in p.drag_coeff_n_s2_per_m2) + " N s^2/m^2",
        f"- motor-lag decay per inner step exp(-dt / tau_m): {p.motor_lag_decay:.6f}",
        f"- command delay: {p.command_delay_steps} inner steps "
        f"(delay line capacity {p.max_command_delay_steps})",
        f"- parameter fingerprint: `{params_fingerprint(p)}`",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="netcatch params",
        description="Check params.toml and generate the C header or the Markdown table from it.",
    )
    sub = parser.add_subparsers(dest="what", required=True)
    for name, help_text in (
        ("header", "write the C header (hex-float literals, bit-exact)"),
        ("docs", "write docs/parameters.md"),
        ("check", "validate the parameter file and print its fingerprint"),
    ):
        cmd = sub.add_parser(name, help=help_text, description=help_text)
        cmd.add_argument("--params", type=Path, default=None, help="parameter file (default: params.toml)")
        if name != "check":
            cmd.add_argument("--out", type=Path, required=True, help="file to write")
    args = parser.parse_args(argv)
    try:
        p = params_mod.load(args.params)
    except params_mod.ParamsError as err:
        print(f"netcatch params: error: {err}", file=sys.stderr)
        return 2
    source = (args.params or params_mod.DEFAULT_PARAMS_PATH).name
    if args.what == "check":
        print(f"ok: fingerprint {params_fingerprint(p)}")
        return 0
    text = render_header(p, source) if args.what == "header" else render_docs(p, source)
    write_atomic(args.out, text)
    print(f"wrote {args.out}")
    return 0
