"""The parameter file: strict loading, derived values, and bit-exact C header and docs."""

from __future__ import annotations

import math
import struct
import subprocess
import tomllib

import numpy as np
import pytest

from netcatch import codegen
from netcatch import params as params_mod
from tests.conftest import REPO, run_cli


def raw() -> dict:
    return tomllib.loads((REPO / "params.toml").read_text())


def test_derived_values_match_the_spec(params):
    assert params.hover_motor_speed_rad_s == pytest.approx(1566.0, abs=0.1)
    assert params.max_collective_thrust_n == pytest.approx(14.0)
    assert params.thrust_to_weight == pytest.approx(7.1, abs=0.05)
    assert params.thrust_min_per_rotor_n == pytest.approx(4.5e-3)
    assert params.command_delay_steps == 20
    drag = [0.5 * params.vehicle.air_density_kg_m3 * params.vehicle.drag_coeff * a
            for a in params.vehicle.drag_ref_area_m2]
    assert drag == pytest.approx([6.24e-4, 6.24e-4, 6.24e-3])


def test_plant_values_scale_the_derived_nominal_plant(params):
    """One plant builder for the JAX model, the ground station and (its derived values in the header) C."""
    dt, tau = params.sim.dt_inner_s, params.motor.time_constant_s
    nominal = params_mod.plant_values(params, 1.0, (1.0, 1.0, 1.0), 1.0, 1.0, math)
    assert nominal.drag_coeff_n_s2_per_m2 == params.drag_coeff_n_s2_per_m2
    assert nominal.motor_lag_decay == params.motor_lag_decay == math.exp(-dt / tau)
    drag_scale = [0.5, 1.0, 1.5]
    scaled = params_mod.plant_values(params, 1.05, np.array(drag_scale), 0.9, 1.2, np)
    assert scaled.thrust_coeff_n_per_rad_s2 == pytest.approx(1.05 * params.vehicle.thrust_coeff_n_per_rad_s2)
    assert scaled.drag_coeff_n_s2_per_m2 == pytest.approx(
        [k * c for k, c in zip(drag_scale, params.drag_coeff_n_s2_per_m2, strict=True)])
    assert scaled.mass_kg == pytest.approx(0.9 * params.vehicle.mass_kg)
    assert scaled.motor_time_constant_s == pytest.approx(1.2 * tau)
    assert scaled.motor_lag_decay == pytest.approx(math.exp(-dt / (1.2 * tau)), rel=1e-15)


def test_params_object_is_immutable_and_hashable(params):
    with pytest.raises(AttributeError):
        params.vehicle.mass_kg = 1.0  # type: ignore[misc]
    assert hash(params) == hash(params_mod.load())
    heavier = params.replace(vehicle__mass_kg=0.3)
    assert heavier.vehicle.mass_kg == 0.3 and params.vehicle.mass_kg == 0.2


def test_missing_key_is_named():
    data = raw()
    del data["vehicle"]["mass_kg"]
    with pytest.raises(params_mod.ParamsError, match=r"missing key 'vehicle\.mass_kg'"):
        params_mod.from_dict(data)


def test_misspelled_key_is_named_with_a_suggestion():
    data = raw()
    data["motor"]["time_constnt_s"] = data["motor"].pop("time_constant_s")
    with pytest.raises(params_mod.ParamsError, match=r"unknown key 'motor\.time_constnt_s'.*'time_constant_s'"):
        params_mod.from_dict(data)


def test_missing_and_unknown_tables():
    data = raw()
    del data["se3"]
    with pytest.raises(params_mod.ParamsError, match=r"missing table \[se3\]"):
        params_mod.from_dict(data)
    data = raw()
    data["vehicel"] = {}
    with pytest.raises(params_mod.ParamsError, match="unknown key 'vehicel'"):
        params_mod.from_dict(data)


@pytest.mark.parametrize(
    ("section", "key", "value", "message"),
    [
        ("vehicle", "mass_kg", "heavy", "must be a number"),
        ("vehicle", "mass_kg", -0.2, "must be positive"),
        ("vehicle", "inertia_diag_kg_m2", [1e-4, 1e-4], "list of 3 numbers"),
        ("randomisation", "enabled", 1, "true or false"),
        ("sim", "inner_steps_per_env_step", 10.0, "must be an integer"),
        ("randomisation", "drag_scale_range", [1.5, 0.5], "lo <= hi"),
        ("delay", "command_delay_s", 0.5, "exceeds 'delay.max_command_delay_s'"),
    ],
)
def test_bad_values_are_rejected(section, key, value, message):
    data = raw()
    data[section][key] = value
    with pytest.raises(params_mod.ParamsError, match=message):
        params_mod.from_dict(data)


@pytest.mark.parametrize(
    ("section", "key", "value", "message"),
    [
        ("vehicle", "mass_kg", 1e300, r"'vehicle\.mass_kg' = 1e\+300 kg is outside the physically plausible range"),
        ("vehicle", "mass_kg", 1e-6, r"'vehicle\.mass_kg' = 1e-06 kg is outside"),
        # 14 N of rotors against 5 kg: thrust-to-weight 0.29
        ("vehicle", "mass_kg", 5.0, r"thrust-to-weight 0\.285 is below 1\.2"),
        # just under 1.2: 4 x 0.55 N / (0.2 kg x g) = 1.12
        ("motor", "thrust_max_per_rotor_n", 0.55, r"thrust-to-weight 1\.12 is below 1\.2"),
        # the ceiling unreachable: k_f W_max^2 = 2e-7 x 1000^2 = 0.2 N per rotor, T/W 0.41
        ("motor", "speed_max_rad_s", 1000.0, r"thrust-to-weight 0\.408 .*k_f \* speed_max\^2"),
        ("groundstation", "mocap_dropout_probability", 2.0, "is not a probability"),
        ("vehicle", "inertia_diag_kg_m2", [1e-4, 1e-4, 5e-4], "triangle inequality"),
        ("vehicle", "inertia_diag_kg_m2", [1e-4, 1e-4, 1e6], r"inertia_diag_kg_m2\[2\]' = 1e\+06 kg m\^2 is outside"),
        ("vehicle", "air_density_kg_m3", 1000.0, r"air_density_kg_m3' = 1000 kg/m\^3"),
        ("sim", "gravity_m_s2", 981.0, r"'sim\.gravity_m_s2' = 981"),
        ("delay", "command_delay_s", 0.0195, r"not a whole number of 'sim\.dt_inner_s'"),
        ("arena_small", "evader_zone_xy_m", 9.0, "evader zone .* does not fit in the arena"),
        ("firmware", "position_limit_m", 20.0, "inside the large arena"),
        # Betaflight's own ranges and steps, and rates that reach what the policy commands (343.8 deg/s)
        ("betaflight", "rate_max_deg_s", [355, 350, 230], r"rate_max_deg_s\[0\]' = 355: .* steps of 10"),
        ("betaflight", "rate_max_deg_s", [340, 350, 230], r"must reach the policy's 343\.8 deg/s"),
        ("betaflight", "rate_limit_deg_s", [1998, 300, 1998], r"must reach the policy's 343\.8 deg/s"),
        ("betaflight", "rate_limit_deg_s", [1998, 1998, 2500], r"rate_limit_deg_s\[2\]' = 2500: Betaflight takes 200"),
        ("betaflight", "arm_range_us", [1710, 2100], "in steps of 25"),
        ("betaflight", "arm_aux_channel", 15, "AUX1 to AUX14"),
        ("betaflight", "failsafe_delay_s", 0.25, "in steps of 0.1"),
    ],
)
def test_physically_impossible_values_are_rejected(section, key, value, message):
    data = raw()
    data[section][key] = value
    with pytest.raises(params_mod.ParamsError, match=message):
        params_mod.from_dict(data)


def test_sanity_bounds_leave_room_around_the_shipped_values():
    """The shipped file passes, and so do values a real lab might set (a heavier 1 kg airframe with thrust to
    weight 1.4, certain mocap dropout, a 0 ms delay): the bounds refuse the impossible, not the unusual."""
    params_mod.from_dict(raw())
    unusual = [("vehicle", "mass_kg", 1.0), ("groundstation", "mocap_dropout_probability", 1.0),
               ("delay", "command_delay_s", 0.0), ("vehicle", "inertia_diag_kg_m2", [1e-3, 1e-3, 2e-3])]
    for section, key, value in unusual:
        data = raw()
        data[section][key] = value
        params_mod.from_dict(data)


def test_params_check_refuses_an_impossible_file_with_a_message(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((REPO / "params.toml").read_text().replace("mocap_dropout_probability = 0.0",
                                                              "mocap_dropout_probability = 2.0"))
    result = run_cli("params", "check", "--params", str(bad))
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "'groundstation.mocap_dropout_probability' = 2 is not a probability" in result.stderr


def test_broken_file_exits_nonzero_naming_the_problem(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((REPO / "params.toml").read_text().replace("mass_kg", "mas_kg"))
    result = run_cli("params", "check", "--params", str(bad))
    assert result.returncode == 2
    assert "unknown key 'vehicle.mas_kg'" in result.stderr and "mass_kg" in result.stderr
    result = run_cli("params", "check", "--params", str(tmp_path / "absent.toml"))
    assert result.returncode == 2 and "cannot read parameter file" in result.stderr
    bad.write_text("[vehicle\nmass_kg = 1")
    result = run_cli("params", "check", "--params", str(bad))
    assert result.returncode == 2 and "not valid TOML" in result.stderr


def test_c_header_carries_the_contracts(params, tmp_path):
    """The done reasons, the flight computer's modes and the policy's sizes reach C from netcatch/contracts.py (the
    enums sim_c/nc_task.h and firmware/core/nc_fc.h use)."""
    from netcatch import contracts

    (tmp_path / "netcatch_params.h").write_text(codegen.render_header(params, "params.toml"))
    names = [f"NC_{n.upper()}" for n in contracts.DONE_REASONS] + [f"NC_FC_{n.upper()}" for n in contracts.FC_MODES]
    names += ["NC_CONTRACT_OBS_SIZE", "NC_CONTRACT_CMD_SIZE"]
    body = "".join(f'  printf("{n} %d\\n", (int){n});\n' for n in names)
    source = tmp_path / "contracts.c"
    source.write_text('#include <stdio.h>\n#include "netcatch_params.h"\nint main(void) {\n'
                      f'  nc_fc_mode m = NC_FC_KILLED;\n  (void)m;\n{body}  return 0;\n}}\n')
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", f"-I{tmp_path}", str(source), "-o",
                    str(tmp_path / "contracts")], check=True)
    out = subprocess.run([str(tmp_path / "contracts")], capture_output=True, text=True, check=True).stdout.split()
    got = dict(zip(out[::2], map(int, out[1::2]), strict=True))
    assert [got[f"NC_{n.upper()}"] for n in contracts.DONE_REASONS] == list(range(len(contracts.DONE_REASONS)))
    assert [got[f"NC_FC_{n.upper()}"] for n in contracts.FC_MODES] == list(range(len(contracts.FC_MODES)))
    assert (got["NC_CONTRACT_OBS_SIZE"], got["NC_CONTRACT_CMD_SIZE"]) == (contracts.OBS_SIZE, contracts.CMD_SIZE)


def test_c_header_round_trips_every_value_bit_for_bit(params, tmp_path):
    header = tmp_path / "netcatch_params.h"
    header.write_text(codegen.render_header(params, "params.toml"))
    entries = codegen.header_entries(params)
    lines = ['#include <stdio.h>', '#include <string.h>', '#include <stdint.h>', '#include "netcatch_params.h"',
             "static void f(const char *n, double v) { uint64_t b; memcpy(&b, &v, sizeof b);",
             '  printf("%s f %016llx\\n", n, (unsigned long long)b); }',
             'static void i(const char *n, long long v) { printf("%s i %lld\\n", n, v); }',
             "int main(void) {", '  printf("FP %s\\n", NC_PARAMS_FINGERPRINT);']
    for name, value in entries:
        kind = "f" if isinstance(value, float) else "i"
        lines.append(f'  {kind}("{name}", {name});')
    lines.append("  { const double init[3] = NC_VEHICLE_INERTIA_DIAG_KG_M2_INIT; f(\"INIT2\", init[2]); }")
    lines += ["  return 0;", "}"]
    source = tmp_path / "roundtrip.c"
    source.write_text("\n".join(lines) + "\n")
    exe = tmp_path / "roundtrip"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", f"-I{tmp_path}",
                    str(source), "-o", str(exe)], check=True)
    out = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.splitlines()
    assert out[0] == f"FP {codegen.params_fingerprint(params)}"
    got = {line.split()[0]: line.split()[2] for line in out[1:]}
    assert len(got) == len(entries) + 1
    for name, value in entries:
        if isinstance(value, float):
            assert got[name] == struct.pack(">d", value).hex(), name
        else:
            assert int(got[name]) == int(value), name
    assert got["INIT2"] == struct.pack(">d", params.vehicle.inertia_diag_kg_m2[2]).hex()


def test_header_lists_every_parameter(params):
    n_values = sum(len(v) if isinstance(v, tuple) else 1 for _, _, v, _ in params_mod.iter_values(params))
    assert len(codegen.header_entries(params)) == n_values
    assert n_values == sum(len(v) if isinstance(v, list) else 1 for t in raw().values() for v in t.values())


def test_fingerprint_changes_with_any_value(params):
    moved = params.replace(motor__time_constant_s=math.nextafter(params.motor.time_constant_s, 1.0))
    assert codegen.params_fingerprint(moved) != codegen.params_fingerprint(params)


def test_docs_are_generated_from_the_file(params):
    committed = (REPO / "docs" / "parameters.md").read_text()
    assert committed == codegen.render_docs(params, "params.toml"), "run `make docs`"
