"""Export and firmware: the three bit-exactness tiers (export.md section 4), the self-test, the failsafe
runtime in C (plain and under ASan/UBSan), the Cortex-M4F build under QEMU, and the exporter's contract.

The shipped policy's exports and firmware builds come from `make firmware` (run here if needed).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import typing
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from netcatch import layout, policy_specs
from netcatch.export import calibration, exporter, fixed_point, float_actor, goldens, target
from netcatch.machine import cpu_info
from netcatch.training import quadrotor, task

from .conftest import NETCATCH, REPO

POLICY = REPO / "policies" / "small.ckpt"
EXPORT = REPO / "build" / "export"
FIRMWARE = REPO / "build" / "firmware"
VARIANTS = ("float", "int8")
# The shipped pursuers, each pinned by its goldens (tests/goldens): the small arena's and the large arena's
# (make firmware-large).
ARENAS = ("small", "large")


@pytest.fixture(scope="module")
def built() -> None:
    subprocess.run(["make", "-s", "firmware", "firmware-large"], cwd=REPO, check=True, capture_output=True, timeout=900)


@pytest.fixture(scope="module")
def obs(params) -> np.ndarray:
    return goldens.regression_obs(clip=params.task.observation_clip)


@functools.cache
def arena_obs(arena: str, clip: float) -> np.ndarray:
    """The regression inputs with the observations recorded in that arena (for its shipped pursuer)."""
    return goldens.regression_obs(clip=clip, arena=arena)


def arena_golden(arena: str) -> dict:
    golden = json.loads((goldens.GOLDEN_DIR / goldens.golden_name(arena)).read_text())
    assert golden["arena"] == arena, f"{goldens.golden_name(arena)} holds the goldens of another arena"
    return golden


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a).view(np.uint32)


# ----------------------------------------------------------------------------------------------
# Tier 1: integer exact, host C == QEMU C == numpy twin, >= 100,000 inputs
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("arena", ARENAS)
def test_int8_exact_host_qemu_twin(built, params, arena):
    folder = layout.shipped_export_folder(arena, "int8")
    golden = arena_golden(arena)
    inputs = goldens.int8_inputs(arena_obs(arena, params.task.observation_clip))
    assert len(inputs) >= 100_000
    twin = goldens.int8_outputs(EXPORT / folder, inputs)
    host = target.run_host(FIRMWARE / folder / "host" / "nc_policy", "int8", inputs)
    qemu = target.run_qemu(FIRMWARE / folder / "m4f" / "nc_firmware.elf", "int8", inputs)
    assert qemu.selftest_ok, qemu.stdout
    assert "kernel arm-dsp" in qemu.stdout  # the optimised SMLAD layer is what meets the twin here
    np.testing.assert_array_equal(host, twin)
    np.testing.assert_array_equal(qemu.outputs, twin)
    assert goldens.sha256(twin) == golden["int8_outputs_sha256"], "int8 outputs changed: `make goldens` if meant"
    # The outputs span the action box (the test would pass vacuously on a constant policy otherwise).
    assert len(np.unique(twin[:, 0])) > 1000


# ----------------------------------------------------------------------------------------------
# Tier 2: float strict, host C == batch-1 jax.jit bit for bit (pinned jax, x86-64 with FMA)
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("arena", ARENAS)
def test_float_strict_host_equals_jax_batch1(built, params, arena):
    golden, obs = arena_golden(arena), arena_obs(arena, params.task.observation_clip)
    assert golden["jax_version"] == jax.__version__, "goldens come from another jax: `make goldens` deliberately"
    folder = layout.shipped_export_folder(arena, "float")
    reference = goldens.float_outputs(EXPORT / folder, obs, params)
    host = target.run_host(FIRMWARE / folder / "host" / "nc_policy", "float", obs)
    mismatched = np.flatnonzero(np.any(bits(host) != bits(reference), axis=1))
    assert mismatched.size == 0, f"{mismatched.size} of {len(obs)} inputs differ, first {mismatched[:5]}"
    assert goldens.sha256(reference) == golden["float_outputs_sha256"], "float outputs changed: `make goldens`"


# ----------------------------------------------------------------------------------------------
# Tier 3: float portable, Cortex-M4F under QEMU against the host reference, measured ulp bound
# ----------------------------------------------------------------------------------------------

FLOAT_PORTABLE_MAX_ULP = 4


@pytest.mark.parametrize("arena", ARENAS)
def test_float_portable_qemu_ulp_bound(built, params, arena):
    obs = arena_obs(arena, params.task.observation_clip)
    folder = layout.shipped_export_folder(arena, "float")
    host = target.run_host(FIRMWARE / folder / "host" / "nc_policy", "float", obs)
    qemu = target.run_qemu(FIRMWARE / folder / "m4f" / "nc_firmware.elf", "float", obs)
    assert qemu.selftest_ok, qemu.stdout
    assert qemu.outputs.shape == host.shape
    ordered = [np.where(bits(a).astype(np.int64) >= 2**31, 2**31 - bits(a).astype(np.int64), bits(a).astype(np.int64))
               for a in (host, qemu.outputs)]
    worst = int(np.max(np.abs(ordered[0] - ordered[1])))
    print(f"float portable tier, {arena} arena: worst difference Cortex-M4F (QEMU) vs x86-64 = {worst} ulp over "
          f"{len(obs)} inputs")
    assert worst <= FLOAT_PORTABLE_MAX_ULP


# ----------------------------------------------------------------------------------------------
# The float kernel where XLA:CPU's flush-to-zero decides, and beyond the range that overflows
# ----------------------------------------------------------------------------------------------


def test_float_flush_at_the_tininess_boundary_host_and_qemu_equal_jax(built, params, tmp_path):
    """A crafted 24 -> 8 -> 8 -> 4 network whose first unit sums FLT_MIN - d (d = 2^-152 * {3, 1, 2}): gradual
    underflow rounds all three to FLT_MIN; x86's flush-to-zero (tininess after rounding, as XLA:CPU computes) flushes
    the first only; Cortex-M4's own flush-to-zero mode (tininess before rounding) would flush all three. The second
    layer scales the unit's FLT_MIN by 2^120 into the outputs. Rows are mirrored in sign through a second unit."""
    k0, k1, k2 = np.zeros((24, 8), np.float32), np.zeros((8, 8), np.float32), np.zeros((8, 4), np.float32)
    k0[:2, 0], k0[:2, 1] = (1.0, -2.0**-76), (-1.0, 2.0**-76)
    k1[0, 0] = k1[1, 1] = 2.0**120
    k2[0, 0] = k2[1, 1] = 1.0
    shipped = exporter.load_float(EXPORT / "float")
    actor = dataclasses.replace(shipped, kernels=(k0, k1, k2), hidden=(8, 8),
                                biases=tuple(np.zeros(k.shape[1], np.float32) for k in (k0, k1, k2)))
    obs = np.zeros((8, 24), np.float32)
    for row, (sign, x1) in enumerate((s, x) for s in (1, -1) for x in (3 * 2.0**-76, 2.0**-76, 2.0**-75)):
        obs[row, :2] = sign * 2.0**-126, sign * x1
    reference = float_actor.float_reference(actor, params)
    expected = np.stack([reference(o) for o in obs])
    flushed = reference(np.zeros(24, np.float32))
    # XLA flushes the sum that rounds below FLT_MIN at full precision, and only that one (the rows are not vacuous).
    assert [bool(np.array_equal(bits(expected[r]), bits(flushed))) for r in range(6)] == [True, False, False] * 2
    model = tmp_path / "model"
    model.mkdir()
    for name, text in exporter.build_float(actor, params, obs).files.items():
        (model / name).write_text(text)
    fw = tmp_path / "fw"
    build = subprocess.run(["make", "-s", "-C", REPO / "firmware", f"MODEL_DIR={model}", f"OUT={fw}",
                            f"{fw}/host/nc_policy", f"{fw}/m4f/nc_firmware.elf"], capture_output=True, text=True,
                           timeout=300)
    assert build.returncode == 0, build.stderr
    host = target.run_host(fw / "host" / "nc_policy", "float", obs)
    qemu = target.run_qemu(fw / "m4f" / "nc_firmware.elf", "float", obs)
    assert qemu.selftest_ok, qemu.stdout
    np.testing.assert_array_equal(bits(host), bits(expected))
    np.testing.assert_array_equal(bits(qemu.outputs), bits(expected))


@pytest.mark.parametrize("arena", ARENAS)
def test_float_kernel_never_writes_nan_on_huge_finite_inputs(built, params, arena):
    """+-3.4e38 overflows the sums to inf - inf: jax.jit's output is NaN, the kernel's a number in the box (the box
    centre where its own mean is NaN); every output jax.jit gives as a number is equal bit for bit. (The firmware
    clamps its observations to the observation clip before the policy, nc_fc.c, so it never gets here.)"""
    rng = np.random.default_rng(11)
    big = np.float32(3.4e38)
    obs = np.concatenate([np.full((1, 24), big), np.full((1, 24), -big), np.diag(np.full(24, big)),
                          np.diag(np.full(24, -big)),
                          rng.choice([-1, 1], (64, 24)) * big * rng.uniform(0, 1, (64, 24)) ** 8]).astype(np.float32)
    folder = layout.shipped_export_folder(arena, "float")
    reference = goldens.float_outputs(EXPORT / folder, obs, params)
    low, high = (np.asarray(v, np.float32) for v in quadrotor.action_low_high(params))
    assert np.isnan(reference).any(axis=1).sum() > len(obs) // 4  # jax.jit's NaN: the case is not vacuous
    for build in ("host", "host-sanitize"):
        out = target.run_host(FIRMWARE / folder / build / "nc_policy", "float", obs)
        assert not np.isnan(out).any(), f"{build}: NaN in {np.isnan(out).any(axis=1).sum()} of {len(obs)} rows"
        assert np.all((out >= low) & (out <= high))
        number = ~np.isnan(reference)
        np.testing.assert_array_equal(bits(out)[number], bits(reference)[number])


# ----------------------------------------------------------------------------------------------
# The full observation -> action step beyond the network
# ----------------------------------------------------------------------------------------------


def test_firmware_observation_matches_training(built, params, tmp_path):
    """nc_fc_observe (C) against task.observe (JAX) on random states, pursuer's view."""
    rng = np.random.default_rng(3)
    n = 5000
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    states = np.concatenate([rng.uniform(-4, 4, (n, 3)), rng.normal(0, 3, (n, 3)), q,
                             rng.uniform(-4, 4, (n, 3)), rng.normal(0, 3, (n, 3))], axis=1).astype(np.float32)
    states[:, 2] += 2.5
    states.tofile(tmp_path / "states.bin")
    subprocess.run([FIRMWARE / "float" / "host" / "nc_fc_test", "observe", tmp_path / "states.bin",
                    tmp_path / "obs.bin"], check=True, timeout=60)
    c_obs = np.fromfile(tmp_path / "obs.bin", np.float32).reshape(n, 24)

    def jax_obs(s):
        drones = quadrotor.make_state(params, position_m=jnp.stack([s[0:3], s[10:13]]),
                                      velocity_m_s=jnp.stack([s[3:6], s[13:16]]),
                                      quaternion_wxyz=jnp.stack([s[6:10], jnp.asarray([1.0, 0, 0, 0])]))
        return task.observe(params, params.arena_small, drones)[task.PURSUER]

    j_obs = np.asarray(jax.jit(jax.vmap(jax_obs))(jnp.asarray(states)))
    differ = np.flatnonzero(np.any(bits(c_obs) != bits(j_obs), axis=1))
    assert differ.size == 0, f"{differ.size} of {n} observations differ, e.g. state {differ[:3]}"


# ----------------------------------------------------------------------------------------------
# Self-test, failsafe runtime, builds
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("variant", VARIANTS)
def test_runtime_failsafe_plain_and_sanitised(built, variant):
    for build in ("host", "host-sanitize"):
        out = subprocess.run([FIRMWARE / variant / build / "nc_fc_test"], capture_output=True, text=True, timeout=120)
        assert out.returncode == 0 and "ok (0 failures)" in out.stdout, out.stdout + out.stderr
        out = subprocess.run([FIRMWARE / variant / build / "nc_policy", "selftest"], capture_output=True, text=True,
                             timeout=60)
        assert out.returncode == 0 and "selftest ok" in out.stdout, out.stdout + out.stderr


def _build_host_policy(model_dir, out_dir, opt="-O2"):
    return subprocess.run(["make", "-s", "-C", REPO / "firmware", f"MODEL_DIR={model_dir}", f"OUT={out_dir}",
                           f"HOST_OPT={opt}", f"{out_dir}/host/nc_policy"], capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("variant", VARIANTS)
def test_selftest_fails_when_one_weight_flips(built, variant, tmp_path):
    model = tmp_path / "model"
    shutil.copytree(EXPORT / variant, model)
    header = (model / "nc_model.h").read_text()
    # Flip the sign of the first nonzero entry of the mean head (last layer weights).
    last = max(int(m) for m in re.findall(r"nc_model_w(\d+)\[", header))
    start = header.index(f"nc_model_w{last}[")
    body_start = header.index("{", start) + 1
    token = re.compile(r"-?(0x[0-9a-f.]+p[+-]\d+f|\d+)")
    for m in token.finditer(header, body_start):
        if m.group(0).lstrip("-") not in ("0", "0x0.0p+0f"):
            flipped = m.group(0)[1:] if m.group(0).startswith("-") else "-" + m.group(0)
            header = header[:m.start()] + flipped + header[m.end():]
            break
    (model / "nc_model.h").write_text(header)
    build = _build_host_policy(model, tmp_path / "fw")
    assert build.returncode == 0, build.stderr
    out = subprocess.run([tmp_path / "fw" / "host" / "nc_policy", "selftest"], capture_output=True, text=True)
    assert out.returncode == 1 and "FAILED: result 1" in out.stdout  # checksum mismatch
    # The embedded vectors are checked too: a wrong expected output (tables intact) fails as a mismatch.
    original = (EXPORT / variant / "nc_model.h").read_text()
    name = "nc_model_selftest_command_q16" if variant == "int8" else "nc_model_selftest_command"
    row_start = original.index("{", original.index("{", original.index(f"{name}[")) + 1) + 1
    first = token.match(original, row_start)
    assert first
    value = first.group(0)
    wrong = str(int(value) + 1) if variant == "int8" else ("-" + value if not value.startswith("-") else value[1:])
    (model / "nc_model.h").write_text(original[:first.start()] + wrong + original[first.end():])
    build = _build_host_policy(model, tmp_path / "fw2")
    assert build.returncode == 0, build.stderr
    out = subprocess.run([tmp_path / "fw2" / "host" / "nc_policy", "selftest"], capture_output=True, text=True)
    assert out.returncode == 1 and "FAILED: result 2" in out.stdout, out.stdout


@pytest.mark.parametrize("variant", VARIANTS)
def test_selftest_fails_when_a_layer_descriptor_changes(built, variant, tmp_path):
    """The descriptors' scalars (widths, ReLU, zero points, flush bound) are checked against their checksummed copy
    before any vector runs (under ASan: a first layer 40 inputs wider would read past its weights otherwise)."""
    original = (EXPORT / variant / "nc_model.h").read_text()
    open_brace = original.index("{\n    {", original.index("nc_model_layers[NC_MODEL_N_LAYERS] = {")) + 6
    close_brace = original.index("}", open_brace)
    fields = original[open_brace + 1:close_brace].split(", ")
    # (field, value): n_in, n_out, relu, then int8's zero points or float's flush bound (the entry's last field)
    changes = [(0, str(int(fields[0]) + 40)), (1, str(int(fields[1]) + 1)), (2, "0")]
    changes += [(3, str(int(fields[3]) + 1)), (4, str(int(fields[4]) + 1))] if variant == "int8" else \
        [(len(fields) - 1, "0x1p-60f")]
    for index, value in changes:
        changed = fields.copy()
        changed[index] = value
        model, fw = tmp_path / f"model_{index}", tmp_path / f"fw_{index}"
        shutil.copytree(EXPORT / variant, model)
        (model / "nc_model.h").write_text(original[:open_brace + 1] + ", ".join(changed) + original[close_brace:])
        build = _build_host_policy(model, fw, "-O1 -fsanitize=address,undefined -fno-sanitize-recover=all")
        assert build.returncode == 0, build.stderr
        out = subprocess.run([fw / "host" / "nc_policy", "selftest"], capture_output=True, text=True, timeout=60)
        assert out.returncode == 1 and "FAILED: result 1" in out.stdout, (index, value, out.stdout, out.stderr)


@pytest.mark.parametrize("opt", ["-O0", "-O2"])
def test_host_builds_warning_free_at_each_optimisation(built, opt, tmp_path):
    for variant in VARIANTS:
        build = _build_host_policy(EXPORT / variant, tmp_path / variant, opt)
        assert build.returncode == 0, build.stderr
        out = subprocess.run([tmp_path / variant / "host" / "nc_policy", "selftest"], capture_output=True, text=True)
        assert out.returncode == 0, out.stdout


@pytest.mark.parametrize("arena", ARENAS)
@pytest.mark.parametrize("variant", VARIANTS)
def test_m4f_build_reports_size_and_boots(built, variant, arena):
    folder = layout.shipped_export_folder(arena, variant)
    size = (FIRMWARE / folder / "m4f" / "size.txt").read_text()
    text, _data, bss = (int(v) for v in size.splitlines()[1].split()[:3])
    assert 0 < text < 1 << 20 and bss < 1 << 20
    run = target.run_qemu(FIRMWARE / folder / "m4f" / "nc_firmware.elf", variant, np.zeros((1, 24)))
    assert run.selftest_ok and f"variant {variant}" in run.stdout
    assert run.instructions_per_inference and 1_000 < run.instructions_per_inference < 1_000_000


# ----------------------------------------------------------------------------------------------
# The optimised int8 layers against the reference; the FPU-free Cortex-M3 image
# ----------------------------------------------------------------------------------------------


def _kernel_of(binary: Path) -> str:
    info = subprocess.run([binary, "info"], capture_output=True, text=True, check=True, timeout=30).stdout
    m = re.search(r"^kernel (\S+)$", info, re.M)
    assert m, info
    return m.group(1)


@pytest.mark.parametrize("arena", ARENAS)
def test_int8_optimised_layer_equals_the_reference_layer(built, params, arena):
    """The host build (the AVX2 layer where this machine has AVX2) and the host-reference build (-DNC_KERNEL_REFERENCE)
    of the same export on the same inputs: equal outputs. (The Cortex-M4F's SMLAD layer meets the twin, and so
    the reference, in test_int8_exact_host_qemu_twin.)"""
    folder = layout.shipped_export_folder(arena, "int8")
    optimised, reference = (FIRMWARE / folder / build / "nc_policy" for build in ("host", "host-reference"))
    assert _kernel_of(optimised) == ("avx2" if "avx2" in cpu_info().flags else "reference")
    assert _kernel_of(reference) == "reference"
    inputs = goldens.int8_inputs(arena_obs(arena, params.task.observation_clip))
    outputs = [target.run_host(binary, "int8", inputs) for binary in (optimised, reference)]
    np.testing.assert_array_equal(*outputs)


# Soft-float routines: the ARM run-time ABI's (__aeabi_fadd, __aeabi_d2iz, __aeabi_i2f, __aeabi_cfcmple ...) and
# libgcc's names for them, which the disassembly may show instead (__addsf3, __floatsidf, __fixdfsi, __ltsf2 ...).
SOFT_FLOAT = re.compile(r"^__aeabi_(?:[fd]|c[fd]|u?l?[il]2[fd])|^__(?:(?:add|sub|mul|div|neg)[sd]f[23]|extendsfdf2|"
                        r"truncdfsf2|float(?:un)?[sd]i[sd]f|fix(?:uns)?[sd]f[sd]i|(?:eq|ne|lt|le|gt|ge|unord|cmp)[sd]f2)$")


def _disassembly(elf: Path) -> dict[str, list[tuple[str, str]]]:
    """Function -> its (mnemonic, operands), from arm-none-eabi-objdump (literal pools left out)."""
    text = subprocess.run(["arm-none-eabi-objdump", "-d", "--no-show-raw-insn", elf], capture_output=True, text=True,
                          check=True, timeout=60).stdout
    functions: dict[str, list[tuple[str, str]]] = {}
    current: list[tuple[str, str]] = []
    for line in text.splitlines():
        if head := re.match(r"^[0-9a-f]+ <([^>]+)>:$", line):
            current = functions.setdefault(head.group(1), [])
        elif (ins := re.match(r"^\s+[0-9a-f]+:\s+(\S+)\s*(.*)$", line)) and not ins.group(1).startswith("."):
            current.append((ins.group(1), ins.group(2)))
    return functions


def _call_graph_from(functions: dict[str, list[tuple[str, str]]], root: str) -> tuple[set[str], list[str]]:
    """Every function `root` reaches by calls and branches to other functions, and the indirect branches on the way
    (whose targets the disassembly does not name)."""
    reached, indirect, todo = set(), [], [root]
    while todo:
        name = todo.pop()
        if name in reached:
            continue
        reached.add(name)
        for mnemonic, operands in functions[name]:
            register_branch = mnemonic.startswith(("blx", "bx")) and operands != "lr"
            pc_written = re.match(r"(ldr|mov)\S*$", mnemonic) and operands.startswith("pc,")
            if register_branch or pc_written:
                indirect.append(f"{name}: {mnemonic} {operands}")
            elif mnemonic.startswith("b") and (target_name := re.search(r"<([^>+]+)>$", operands)):
                todo.append(target_name.group(1))
    return reached, indirect


def _float_use(functions: dict[str, list[tuple[str, str]]], names: set[str]) -> list[str]:
    """The FPU instructions (VFP: v...) in `names` and the soft-float routines among them."""
    return ([f"{n}: {m} {o}" for n in sorted(names) for m, o in functions[n] if m.startswith("v")]
            + sorted(n for n in names if SOFT_FLOAT.match(n)))


@pytest.mark.parametrize("arena", ARENAS)
def test_m3_int8_image_is_fpu_free_on_the_inference_path_and_exact(built, params, arena):
    """The int8 image for Cortex-M3 (no FPU, soft-float ABI): nc_policy_command_q16 and every function it reaches
    hold no FPU instruction and call no soft-float routine (the same holds for the Cortex-M4F image's SMLAD path),
    while the test runner's printf does reach soft-float routines and the M4F's main FPU instructions (the check
    sees them where they are). Under QEMU mps2-an385 its self-test passes and inputs meet the twin."""
    folder = layout.shipped_export_folder(arena, "int8")
    for core in ("m3", "m4f"):
        functions = _disassembly(FIRMWARE / folder / core / "nc_firmware.elf")
        inference, indirect = _call_graph_from(functions, "nc_policy_command_q16")
        assert not indirect, f"{core}: the inference path's call graph is not closed: {indirect}"
        assert not _float_use(functions, inference), f"{core}: {_float_use(functions, inference)}"
        assert _float_use(functions, _call_graph_from(functions, "main")[0]), f"{core}: the check finds nothing"
    size = (FIRMWARE / folder / "m3" / "size.txt").read_text()
    text, _data, bss = (int(v) for v in size.splitlines()[1].split()[:3])
    assert 0 < text < 1 << 20 and bss < 1 << 20
    inputs = goldens.int8_inputs(arena_obs(arena, params.task.observation_clip))[::50]
    run = target.run_qemu(FIRMWARE / folder / "m3" / "nc_firmware.elf", "int8", inputs, core="m3")
    assert run.selftest_ok and "kernel reference" in run.stdout, run.stdout
    np.testing.assert_array_equal(run.outputs, goldens.int8_outputs(EXPORT / folder, inputs))
    assert run.instructions_per_inference and 1_000 < run.instructions_per_inference < 1_000_000


def test_int8_layers_agree_on_odd_widths_and_every_shift(built, params, tmp_path):
    """A synthetic int8 network 24 -> 37 -> 13 -> 4 (widths no multiple of 4 or 8: the column tails and partial row
    blocks of both optimised layers) with its requantisation shifts moved per channel over 25..62 (hidden layers
    then mix both finishing paths in one row block, the head takes the 32-bit one too): the host's optimised and
    reference builds and the Cortex-M4F's SMLAD build under QEMU meet the twin on random inputs."""
    rng = np.random.default_rng(21)
    shapes = ((24, 37), (37, 13), (13, 4))
    kernels = [rng.normal(0, 1 / math.sqrt(n), (n, m)).astype(np.float32) for n, m in shapes]
    biases = [rng.normal(0, 0.1, m).astype(np.float32) for _, m in shapes]
    model = fixed_point.quantise(kernels, biases, rng.normal(0, 2, (2000, 24)), (-1.0,) * 4, (1.0,) * 4, "nearest")
    shifts = [np.clip(s + rng.integers(-8, 9, s.shape), 25, 62).astype(np.int32) for s in model.shift]
    shifts[0][:3], shifts[1][:3], shifts[2][:2] = (33, 62, 32), (33, 62, 32), (33, 32)
    model = dataclasses.replace(model, shift=tuple(shifts))
    assert all((s <= 32).any() and (s > 32).any() for s in shifts)
    actor = float_actor.FloatActor(tuple(kernels), tuple(biases), (37, 13),
                                {"checkpoint": "synthetic", "arena": "small", "export_params_fingerprint": "none"})
    export = exporter.build_int8(actor, params, model, rng.normal(0, 2, (exporter.SELFTEST_N, 24)), {})
    (tmp_path / "model").mkdir()
    for name, text in export.files.items():
        (tmp_path / "model" / name).write_text(text)
    fw = tmp_path / "fw"
    binaries = [fw / "host" / "nc_policy", fw / "host-reference" / "nc_policy", fw / "m4f" / "nc_firmware.elf"]
    build = subprocess.run(["make", "-s", "-C", REPO / "firmware", f"MODEL_DIR={tmp_path / 'model'}", f"OUT={fw}",
                            *binaries], capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stderr
    inputs = goldens.int8_inputs(rng.normal(0, 3, (3000, 24)).astype(np.float32))
    twin = fixed_point.forward(model, inputs)
    assert len(np.unique(twin[:, 0])) > 100
    for build_dir in ("host", "host-reference"):
        np.testing.assert_array_equal(target.run_host(fw / build_dir / "nc_policy", "int8", inputs), twin)
    qemu = target.run_qemu(fw / "m4f" / "nc_firmware.elf", "int8", inputs)
    assert qemu.selftest_ok and "kernel arm-dsp" in qemu.stdout, qemu.stdout
    np.testing.assert_array_equal(qemu.outputs, twin)


# ----------------------------------------------------------------------------------------------
# The exporter
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("variant", VARIANTS)
def test_export_is_deterministic(params, variant, tmp_path):
    for name in ("a", "b"):
        exporter.export(POLICY, variant, tmp_path / name, params, calibration_episodes=4)
    files = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert "nc_model.h" in files and f"nc_policy_{variant}.c" in files
    for f in files:
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f


def test_export_cli_reports_sizes_and_rejects_bad_input(tmp_path):
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(POLICY.read_bytes()[:5000])
    out = subprocess.run([*NETCATCH, "export", "--checkpoint", str(bad), "--variant", "int8", "--out",
                          str(tmp_path / "x")], capture_output=True, text=True, timeout=300)
    assert out.returncode == 2 and "truncated" in out.stderr and not (tmp_path / "x").exists()
    out = subprocess.run([*NETCATCH, "export", "--checkpoint", str(POLICY), "--variant", "int4", "--out",
                          str(tmp_path / "x")], capture_output=True, text=True, timeout=300)
    assert out.returncode == 2 and "int4" in out.stderr
    out = subprocess.run([*NETCATCH, "export", "--checkpoint", str(POLICY), "--variant", "int8", "--out",
                          str(tmp_path / "ok"), "--calibration-episodes", "4"], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0 and re.search(r"flash [\d,]+ bytes .* RAM [\d,]+ bytes", out.stdout), out.stdout


def test_wrong_kind_of_file_is_a_clear_error(params, tmp_path):
    not_ckpt = tmp_path / "x.ckpt"
    not_ckpt.write_text("hello\n")
    with pytest.raises(exporter.ExportError, match="not a netcatch checkpoint"):
        exporter.export(not_ckpt, "float", tmp_path / "o", params)


# ----------------------------------------------------------------------------------------------
# Fixed-point helpers
# ----------------------------------------------------------------------------------------------


def test_rounding_helpers_differ_from_numpy_round_where_they_should():
    x = np.array([0.5, 1.5, 2.5, -0.5, -1.5, -2.5, 0.49999997])
    np.testing.assert_array_equal(fixed_point.round_half_away(x), [1, 2, 3, -1, -2, -3, 0])
    assert not np.array_equal(np.round(x), fixed_point.round_half_away(x))  # numpy rounds half to even


def test_requantise_single_rounding_and_floor_shift():
    m0, shift = fixed_point.quantise_multiplier(0.25)
    assert m0 == 1 << 30 and shift == 32  # 0.25 = 2^30 / 2^32
    acc = np.array([2, 6, -2, -6, -7, 7])
    # acc * 0.25 rounded half up (towards +inf): 0.5 -> 1, 1.5 -> 2, -0.5 -> 0, -1.5 -> -1, -1.75 -> -2
    np.testing.assert_array_equal(fixed_point.requantise(acc, m0, shift), [1, 2, 0, -1, -2, 2])
    m0, shift = fixed_point.quantise_multiplier(0.3)
    assert abs(m0 / 2.0**shift - 0.3) < 1e-9


def test_int8_policy_tracks_the_float_policy(built, obs, params):
    """Quantisation error on recorded observations: small against the action box."""
    reference = goldens.float_outputs(EXPORT / "float", obs[:2000], params)
    quant = goldens.int8_outputs(EXPORT / "int8", fixed_point.obs_to_q16(obs[:2000])) / fixed_point.Q16
    low, high = (np.asarray(v) for v in quadrotor.action_low_high(params))
    err = np.abs(quant - reference) / (high - low)
    recorded = slice(len(goldens.edge_cases(params.task.observation_clip)), 2000)
    assert np.median(err[recorded]) < 0.01 and np.percentile(err[recorded], 99) < 0.1


def test_gptq_rounding_stays_on_the_grid_and_lowers_the_layers_output_error():
    """Correlated integer inputs: gptq's weights are int8 on the same per-channel grid as nearest rounding,
    give a smaller squared output error on those inputs, and an input never excited keeps nearest rounding."""
    rng = np.random.default_rng(3)
    n, n_in, n_out = 4000, 24, 16
    latent = rng.normal(size=(n, 4))
    x = np.clip(np.round(latent @ rng.normal(size=(4, n_in)) * 20 + rng.normal(size=(n, n_in)) * 3), -127, 127)
    x[:, 5] = 0  # never excited on this calibration set
    w = rng.normal(size=(n_in, n_out)) * 0.05
    scale = (np.abs(w).max(axis=0) / fixed_point.INT8_MAX).astype(np.float32).astype(np.float64)
    nearest = np.clip(fixed_point.round_half_away(w / scale), -127, 127)
    gptq = fixed_point.round_weights_gptq(w, scale, x)
    assert gptq.dtype == np.int64 and np.abs(gptq).max() <= fixed_point.INT8_MAX
    assert not np.array_equal(gptq, nearest)
    np.testing.assert_array_equal(gptq[5], nearest[5])
    error = {name: float(np.sum((x @ w - x @ (q * scale)) ** 2)) for name, q in (("nearest", nearest), ("gptq", gptq))}
    assert error["gptq"] < 0.5 * error["nearest"], error
    with pytest.raises(ValueError, match="weight rounding 'stochastic'"):
        fixed_point.quantise([w, w[:16, :4]], [np.zeros(n_out), np.zeros(4)], x, (0,) * 4, (1,) * 4, "stochastic")


def test_gptq_export_tracks_the_float_policy_closer_than_nearest_rounding(params):
    """The shipped pursuer, both roundings on the same calibration set: gptq's commands are nearer the float
    policy's, in every action, on held-out observations (another seed's episodes)."""
    actor = float_actor.load_actor(POLICY, "pursuer", params)
    calibration, _ = float_actor.calibration_observations(POLICY, "pursuer", params, "small", 16, 0)
    held_out, _ = float_actor.calibration_observations(POLICY, "pursuer", params, "small", 16, 100)
    low, high = (np.asarray(v) for v in quadrotor.action_low_high(params))
    x = held_out.astype(np.float64)
    for k, b in zip(actor.kernels[:-1], actor.biases[:-1], strict=True):
        x = np.maximum(x @ k + b, 0.0)
    reference = low + (np.tanh(x @ actor.kernels[-1][:, :4] + actor.biases[-1][:4]) + 1) / 2 * (high - low)
    rms = {}
    for rounding in fixed_point.WEIGHT_ROUNDINGS:
        model = fixed_point.quantise(list(actor.kernels), list(actor.biases), calibration, low, high, rounding)
        command = fixed_point.forward(model, fixed_point.obs_to_q16(held_out)) / fixed_point.Q16
        rms[rounding] = np.sqrt(np.mean(((command - reference) / (high - low)) ** 2, axis=0))
    assert np.all(rms["gptq"] < rms["nearest"]), rms


def test_fixed_order_float64_steps_are_their_written_order_and_agree_with_blas_and_lapack():
    """The float64 steps the int8 rounding decisions rest on, done without BLAS/LAPACK: ordered_matmul is each
    output's sum in input order (Python floats are IEEE doubles), column_means the pairwise mean, and the Cholesky
    factor of H^-1 is upper triangular and LAPACK's to rounding."""
    rng = np.random.default_rng(11)
    x, w = rng.normal(size=(300, 7)), rng.normal(size=(7, 5))
    got = fixed_point.ordered_matmul(x, w, block_rows=64)
    for i, j in [(0, 0), (63, 4), (64, 2), (299, 3)]:
        total = 0.0
        for k in range(7):
            total = total + float(x[i, k]) * float(w[k, j])
        assert got[i, j] == total, (i, j)
    np.testing.assert_allclose(got, x @ w, rtol=1e-13, atol=1e-13)
    a = rng.normal(size=(1001, 6))
    np.testing.assert_allclose(fixed_point.column_means(a), [math.fsum(c) / 1001 for c in a.T], rtol=1e-14, atol=1e-16)
    np.testing.assert_array_equal(fixed_point.column_means(np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 9.0]])), [3.0, 5.0])
    z = np.round(rng.normal(size=(2000, 40)) @ rng.normal(size=(40, 40)) * 5)
    h = z.T @ z + 10.0 * np.eye(40)
    upper = fixed_point.upper_cholesky_of_inverse(h)
    assert np.array_equal(upper, np.triu(upper)) and np.all(np.diag(upper) > 0)
    np.testing.assert_allclose(upper.T @ upper @ h, np.eye(40), atol=1e-9)
    np.testing.assert_allclose(upper, np.linalg.cholesky(np.linalg.inv(h)).T, rtol=1e-9, atol=1e-15)
    with pytest.raises(ValueError, match="positive definite"):
        fixed_point.upper_cholesky_of_inverse(-h)
    with pytest.raises(ValueError, match="integer layer inputs"):
        fixed_point.round_weights_gptq(w[:5], np.ones(5), x[:, :5])


def _export_int8_in_subprocess(out: Path, env: dict[str, str | None]) -> dict[str, bytes]:
    full = {k: v for k, v in os.environ.items() if k not in env}
    full.update({k: v for k, v in env.items() if v is not None})
    run = subprocess.run([*NETCATCH, "export", "--checkpoint", str(POLICY), "--variant", "int8", "--out", str(out)],
                         capture_output=True, text=True, env=full, cwd=REPO, timeout=600)
    assert run.returncode == 0, run.stderr
    return {p.name: p.read_bytes() for p in sorted(out.iterdir())}


def test_int8_export_is_the_same_under_other_blas_kernels_and_xla_instruction_sets(tmp_path):
    """The shipped small pursuer's int8 export in two processes that compute differently: OpenBLAS's Haswell
    kernels (what an AMD Zen gets) with XLA:CPU held to AVX (no FMA: its rollouts drift from the first steps)
    against OpenBLAS's Sandybridge kernels with XLA on this CPU's full instruction set. Every file is the same
    bytes, and the fingerprint is the one pinned in tests/goldens (made on this or any other machine)."""
    first = _export_int8_in_subprocess(tmp_path / "a", {"OPENBLAS_CORETYPE": "Haswell",
                                                         "XLA_FLAGS": "--xla_cpu_max_isa=AVX"})
    second = _export_int8_in_subprocess(tmp_path / "b", {"OPENBLAS_CORETYPE": "Sandybridge", "XLA_FLAGS": None})
    assert sorted(first) == sorted(second) and "calibration.json" in first
    for name in first:
        assert first[name] == second[name], f"{name} differs between the two settings"
    fingerprint = json.loads(first["model.json"])["fingerprint"]
    assert fingerprint == arena_golden("small")["export_fingerprints"]["int8"]
    assert json.loads(first["calibration.json"])["source"].startswith("stored calibration set")


def test_stored_calibration_set_round_trip_and_refusals(params, tmp_path, monkeypatch):
    """A set recorded by `python -m netcatch.export.calibration` (and reproduced by its --check) is what the export
    calibrates on when the checkpoint, role, episodes and seed match (the same observations, its sha256 in
    calibration.json); a changed or truncated set is refused, naming the file."""
    store = tmp_path / "store"
    command = [sys.executable, "-m", "netcatch.export.calibration", "--checkpoint", str(POLICY), "--episodes", "2",
               "--seed", "7", "--store", str(store)]
    for extra, expect in (([], "wrote"), (["--check"], "reproduces small_pursuer.f32 bit for bit")):
        run = subprocess.run(command + extra, capture_output=True, text=True, cwd=REPO, timeout=600)
        assert run.returncode == 0 and expect in run.stdout, run.stdout + run.stderr
    meta_path = store / "small_pursuer.json"
    meta = json.loads(meta_path.read_text())
    assert meta["recorded"]["xla_flags"].endswith(calibration.RECORD_XLA_FLAG)
    recorded = np.fromfile(meta_path.with_suffix(".f32"), "<f4").reshape(-1, 24)
    sha = meta["checkpoint_sha256"]
    obs, provenance = calibration.observations(POLICY, sha, "pursuer", params, "small", 2, 7, store)
    np.testing.assert_array_equal(obs.view(np.uint32), recorded.view(np.uint32))
    assert provenance["source"].startswith("stored calibration set") and provenance["samples"] == len(recorded)
    assert calibration.find(sha, "pursuer", 2, 8, store) is None
    assert calibration.find(sha, "evader", 2, 7, store) is None
    monkeypatch.setattr(calibration, "STORE", store)
    exporter.export(POLICY, "int8", tmp_path / "int8", params, calibration_episodes=2, seed=7)
    written = json.loads((tmp_path / "int8" / "calibration.json").read_text())
    assert written["sha256"] == meta["sha256"] and written["samples"] == len(recorded)
    input_scales = json.loads((tmp_path / "int8" / "model.json").read_text())["int8"]["scales"]["input"]
    expected = (np.maximum(np.abs(recorded.astype(np.float64)).max(axis=0), 1e-3) / 127).astype(np.float32)
    np.testing.assert_array_equal(np.array(input_scales, np.float32), expected)  # calibrated on the stored set
    data = meta_path.with_suffix(".f32")
    raw = bytearray(data.read_bytes())
    raw[100] ^= 1
    data.write_bytes(bytes(raw))
    with pytest.raises(calibration.CalibrationError, match=r"f32: sha256 .* changed since it was recorded"):
        exporter.export(POLICY, "int8", tmp_path / "x", params, calibration_episodes=2, seed=7)
    data.write_bytes(bytes(raw[:-8]))
    with pytest.raises(calibration.CalibrationError, match=r"f32: \d+ bytes, not the"):
        calibration.observations(POLICY, sha, "pursuer", params, "small", 2, 7)
    assert not (tmp_path / "x").exists()


# ----------------------------------------------------------------------------------------------
# The export folder as a whole: written atomically, refused destinations, checked against its manifest
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_exports(params, tmp_path_factory) -> dict[str, Path]:
    """The shipped pursuer exported both ways (4 calibration episodes: quick, and a real export all the same)."""
    base = tmp_path_factory.mktemp("exports")
    for variant in VARIANTS:
        exporter.export(POLICY, variant, base / variant, params, calibration_episodes=4)
    return {v: base / v for v in VARIANTS}


def test_re_export_replaces_the_whole_folder(small_exports, params, tmp_path):
    """A float export into an int8 export folder leaves the float export and nothing of the int8 one (no
    calibration.json, no nc_policy_int8.c), listed in full by its manifest, and no temporary folder beside it."""
    out = tmp_path / "out"
    shutil.copytree(small_exports["int8"], out)
    exporter.export(POLICY, "float", out, params, calibration_episodes=4)
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(p.name for p in small_exports["float"].iterdir())
    assert "calibration.json" not in names and "nc_policy_int8.c" not in names
    for name in names:
        assert (out / name).read_bytes() == (small_exports["float"] / name).read_bytes(), name
    assert set(exporter.verify_export(out)) == set(names) - {exporter.MANIFEST}
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_export_refuses_a_destination_before_any_work(small_exports, tmp_path):
    """--out a file, a folder holding other things, or inside a file: refused with a message before the checkpoint is
    even read (the checkpoint here does not exist), and nothing is touched. --force replaces a non-export folder;
    an export folder, and one written before manifests, are replaced without it (the Makefile re-exports so)."""
    def export_cli(out: Path, *extra: str, checkpoint: Path = tmp_path / "absent.ckpt") -> subprocess.CompletedProcess:
        return subprocess.run([*NETCATCH, "export", "--checkpoint", str(checkpoint), "--variant", "int8", "--out",
                               str(out), "--calibration-episodes", "2", *extra], capture_output=True, text=True,
                              timeout=300)

    a_file = tmp_path / "model.bin"
    a_file.write_bytes(b"precious")
    result = export_cli(a_file)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert f"--out {a_file}: exists and is not a folder (an export is a folder; it is left alone)" in result.stderr
    assert a_file.read_bytes() == b"precious"
    result = export_cli(a_file / "sub")
    assert result.returncode == 2 and f"{a_file} is a file, not a folder" in result.stderr
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    result = export_cli(mine)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert (f"--out {mine}: is not an export folder: it holds notes.txt; nothing was changed: choose another --out, "
            "or --force to replace the folder and everything in it") in result.stderr
    assert (mine / "notes.txt").read_text() == "keep me"
    mixed = tmp_path / "mixed"
    shutil.copytree(small_exports["int8"], mixed)
    (mixed / "notes.txt").write_text("keep me too")
    result = export_cli(mixed)
    assert result.returncode == 2 and "holds an export and files it did not write (notes.txt)" in result.stderr
    legacy = tmp_path / "legacy"
    shutil.copytree(small_exports["float"], legacy)
    (legacy / exporter.MANIFEST).unlink()
    for folder in (small_exports["float"], legacy, tmp_path / "new" / "deeper"):
        exporter.check_destination(folder)  # replaced (or created) without --force
    with pytest.raises(exporter.ExportError, match="not an export folder"):
        exporter.check_destination(mine)
    result = export_cli(mine, "--force", checkpoint=POLICY)
    assert result.returncode == 0, result.stderr
    assert not (mine / "notes.txt").exists() and "nc_policy_int8.c" in {p.name for p in mine.iterdir()}
    exporter.verify_export(mine)


def test_export_refuses_a_read_only_parent(tmp_path):
    base = Path(tempfile.mkdtemp(prefix="netcatch-read-only-"))  # pytest's tmp folders are root's alone
    try:
        base.chmod(0o755)
        locked = base / "locked"
        locked.mkdir(mode=0o555)
        locked.chmod(0o555)
        home = base / "home"
        home.mkdir(mode=0o777)
        home.chmod(0o777)
        who = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"] if os.geteuid() == 0 else []
        result = subprocess.run([*who, *NETCATCH, "export", "--checkpoint", str(POLICY), "--variant", "float", "--out",
                                 str(locked / "export")], capture_output=True, text=True, timeout=300, cwd=REPO,
                                env={**os.environ, "HOME": str(home)})
        assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
        assert (f"--out {locked / 'export'}: cannot write in {locked} (no write permission, or a read-only file "
                "system)") in result.stderr
        assert list(locked.iterdir()) == []
    finally:
        shutil.rmtree(base)


def test_check_export_verifies_every_file_against_the_manifest(small_exports, params, tmp_path):
    """What sil, eval, gs run and replay use: a folder mixing two exports (model.json of one, nc_model.h of the
    other: the firmware would build and self-test it), a missing or extra file, an edited file, no manifest: each
    refused with a message naming the file."""
    from netcatch.sim_c import sil
    from netcatch.training import policies

    good = small_exports["int8"]
    sil.check_export(good, "pursuer", "small")

    def broken(name: str, change: typing.Callable[[Path], None]) -> Path:
        folder = tmp_path / name
        shutil.copytree(good, folder)
        change(folder)
        return folder

    other = small_exports["float"]
    cases = {
        "header_of_another": (lambda d: shutil.copy(other / "nc_model.h", d / "nc_model.h"),
                              r"nc_model\.h: sha256 [0-9a-f]{16} is not the [0-9a-f]{16} its manifest\.json lists"),
        "model_of_another": (lambda d: shutil.copy(other / "model.json", d / "model.json"),
                             r"model\.json: sha256 .* changed since the export"),
        "extra": (lambda d: shutil.copy(other / "nc_policy_float.c", d / "nc_policy_float.c"),
                  r"holds nc_policy_float\.c, which its manifest\.json does not list"),
        "missing": (lambda d: (d / "calibration.json").unlink(),
                    r"calibration\.json missing \(listed in its manifest\.json\): an incomplete export"),
        "edited": (lambda d: (d / "nc_policy.h").write_text((d / "nc_policy.h").read_text() + "\n"),
                   r"nc_policy\.h: sha256"),
        "no_manifest": (lambda d: (d / exporter.MANIFEST).unlink(),
                        r"no manifest\.json \(exported by an older netcatch, or not an export\): run netcatch export"),
        "bad_manifest": (lambda d: (d / exporter.MANIFEST).write_text('{"files": {"../x": "0"}}'),
                         r"manifest\.json: not a 'netcatch export manifest 1'"),
    }
    for name, (change, message) in cases.items():
        folder = broken(name, change)
        with pytest.raises(sil.SilError, match=message):
            sil.check_export(folder, "pursuer", "small")
        with pytest.raises(policies.PolicyLoadError, match=message):  # netcatch eval --pursuer DIR
            policy_specs.load_policy(str(folder), "pursuer", params, "small")
    result = subprocess.run([*NETCATCH, "sil", "--pursuer", str(tmp_path / "header_of_another"), "--episodes", "1"],
                            capture_output=True, text=True, timeout=300, cwd=REPO)
    assert result.returncode == 2 and "Traceback" not in result.stderr and "nc_model.h: sha256" in result.stderr


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("unshare") is None, reason="needs root to mount a small tmpfs")
def test_a_full_disk_during_re_export_leaves_the_previous_export(small_exports, tmp_path):
    """The large arena's int8 pursuer exported into a folder holding the small one, on a file system with room for
    only one of them: the export fails with a message, the folder still holds the small export byte for byte (and
    passes check_export), and no temporary folder is left."""
    disk, after = tmp_path / "disk", tmp_path / "after"
    disk.mkdir()
    script = f"""
set -e
mount -t tmpfs -o size=300k tmpfs {disk}
cp -a {small_exports['int8']} {disk}/out
set +e
{' '.join(NETCATCH)} export --checkpoint {REPO / 'policies' / 'large.ckpt'} --variant int8 --out {disk}/out \
    --calibration-episodes 4
echo "export exit $?"
ls -A {disk} > {tmp_path}/listing
cp -a {disk}/out {after}
"""
    result = subprocess.run(["unshare", "-m", "--propagation", "private", "bash", "-c", script], capture_output=True,
                            text=True, timeout=600, cwd=REPO)
    assert "export exit 2" in result.stdout, result.stdout + result.stderr
    assert "Traceback" not in result.stderr and "No space left on device" in result.stderr, result.stderr
    assert f"{disk}/out is as it was" in result.stderr
    assert (tmp_path / "listing").read_text().split() == ["out"]
    assert sorted(p.name for p in after.iterdir()) == sorted(p.name for p in small_exports["int8"].iterdir())
    for path in small_exports["int8"].iterdir():
        assert (after / path.name).read_bytes() == path.read_bytes(), path.name
    from netcatch.sim_c import sil

    sil.check_export(after, "pursuer", "small")
