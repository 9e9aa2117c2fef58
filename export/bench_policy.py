"""`netcatch bench policy`: latency of one policy call (batch 1) on this host, float and int8 C (the int8 kernel's
optimised dense layer and its portable reference), beside onnxruntime running the same float network
single-sample and LiteRT running the same int8 network (export/litert.py; with its agreement with our int8
commands); the multiply-accumulates per second against a roof; and the QEMU instruction count per inference
of the Cortex-M4F build with a 168 MHz estimate, and of the int8 export's FPU-free Cortex-M3 build.

The C figures are nc_bench's own C loop. The two runtimes are timed from Python on the same inputs (the export's
self-test vectors, which nc_bench cycles through), one thread: their call in a tight loop, less the same loop on
an empty graph (onnxruntime: one Identity; LiteRT: no operator), which is the binding's per-call overhead.

Uses the shipped policy's firmware builds (`make firmware`; `--arena large`: `make firmware-large`). The
QEMU figure is an instruction count from SysTick under -icount (calibrated on a loop of known length), not
a cycle measurement: the 168 MHz time assumes one instruction per cycle and is labelled an estimate.
"""

from __future__ import annotations

# onnx and onnxruntime (dev extras, about 1 s to import) are imported inside the functions that time them:
# `--help`, argument errors and --skip-onnx runs go without them.
import argparse
import os
import re
import subprocess
import sys
import time
import typing
from pathlib import Path

import numpy as np

from netcatch import layout
from netcatch.export import calibration, exporter, fixed_point, litert, target
from netcatch.layout import REPO
from netcatch.machine import cpu_info, cpu_name

M4F_HZ = 168e6
COMMAND_UNITS = ("thrust (m/s^2)", "roll rate (rad/s)", "pitch rate (rad/s)", "yaw rate (rad/s)")


def host_latency(export_name: str, build: str = "host") -> dict[str, float]:
    """Median and minimum ns per call of `build`'s nc_bench (host, or host-reference: the int8 reference layer)."""
    out = subprocess.run([str(layout.firmware_dir(export_name, build) / "nc_bench"), "20000", "21"],
                         check=True, capture_output=True, text=True, timeout=300).stdout
    m = re.search(r"macs (\d+) ns_per_call_median ([\d.]+) ns_per_call_min ([\d.]+)", out)
    if not m:
        raise RuntimeError(f"unexpected nc_bench output: {out}")
    return {"macs": int(m.group(1)), "median_ns": float(m.group(2)), "min_ns": float(m.group(3))}


def kernel_of(output: str) -> str:
    """The int8 dense layer a build runs, from its `kernel NAME` line (nc_policy info, the QEMU runner)."""
    m = re.search(r"^kernel (\S+)$", output, re.M)
    return m.group(1) if m else "float"


def _ort_session(model: typing.Any) -> typing.Any:
    """A one-thread onnxruntime InferenceSession of an onnx ModelProto."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    return ort.InferenceSession(model.SerializeToString(), options, providers=["CPUExecutionProvider"])


def _ort_run_ns(session: typing.Any, inputs: np.ndarray, calls: int, repeats: int) -> float:
    """Median over repeats of ns per session.run, each repeat cycling the inputs (a feed dict made once per input)."""
    feeds = [{"obs": row[None]} for row in np.asarray(inputs, np.float32)]
    per_feed = max(calls // (repeats * len(feeds)), 1)
    run = session.run
    run(None, feeds[0])
    per_call = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        for feed in feeds:
            for _ in range(per_feed):
                run(None, feed)
        per_call.append((time.perf_counter_ns() - t0) / (per_feed * len(feeds)))
    return float(np.median(per_call))


def onnx_latency(export_dir: Path, inputs: np.ndarray, calls: int = 20000, repeats: int = 11) -> dict[str, float]:
    """onnxruntime on the float network, one thread, single-sample: the median ns per InferenceSession.run from
    Python on the inputs (`raw_ns`), the same loop on a one-Identity graph of the same input (`empty_ns`: the
    binding's and session's per-call overhead) and their difference (`net_ns`)."""
    from onnx import TensorProto, helper, numpy_helper

    actor = exporter.load_float(export_dir)
    kernels, biases = list(actor.kernels), list(actor.biases)
    kernels[-1], biases[-1] = kernels[-1][:, :4], biases[-1][:4]
    nodes, inits, x = [], [], "obs"
    for i, (k, b) in enumerate(zip(kernels, biases, strict=True)):
        inits += [numpy_helper.from_array(k, f"w{i}"), numpy_helper.from_array(b, f"b{i}")]
        nodes.append(helper.make_node("Gemm", [x, f"w{i}", f"b{i}"], [f"z{i}"]))
        x = f"z{i}"
        if i < len(kernels) - 1:
            nodes.append(helper.make_node("Relu", [x], [f"h{i}"]))
            x = f"h{i}"
    nodes.append(helper.make_node("Tanh", [x], ["action"]))
    obs_info = helper.make_tensor_value_info("obs", TensorProto.FLOAT, [1, 24])

    def model(graph_nodes: list, out_width: int, initialisers: list) -> typing.Any:
        graph = helper.make_graph(graph_nodes, "netcatch_policy", [obs_info],
                                  [helper.make_tensor_value_info("action", TensorProto.FLOAT, [1, out_width])],
                                  initialisers)
        return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])

    raw = _ort_run_ns(_ort_session(model(nodes, 4, inits)), inputs, calls, repeats)
    empty = _ort_run_ns(_ort_session(model([helper.make_node("Identity", ["obs"], ["action"])], 24, [])), inputs,
                        calls, repeats)
    return {"raw_ns": raw, "empty_ns": empty, "net_ns": raw - empty}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="netcatch bench policy", description=__doc__.split("\n\n")[0])
    parser.add_argument("--skip-onnx", action="store_true", help="do not run the onnxruntime comparison")
    parser.add_argument("--skip-litert", action="store_true", help="do not run the LiteRT int8 comparison")
    parser.add_argument("--arena", choices=("small", "large"), default="small",
                        help="whose shipped pursuer: policies/small.ckpt (default) or policies/large.ckpt")
    args = parser.parse_args(argv)
    make_target = "firmware" if args.arena == "small" else f"firmware-{args.arena}"
    build = subprocess.run(["make", "-s", make_target], cwd=REPO, capture_output=True, text=True)
    if build.returncode != 0:
        print(f"netcatch bench policy: error: make {make_target} failed:\n{build.stderr}", file=sys.stderr)
        return 2
    print(f"machine: {cpu_name()}, {os.cpu_count()} cores; compiler: gcc -O2 -march=native -ffp-contract=off")
    print(f"policy: policies/{args.arena}.ckpt's pursuer")
    rows = {}
    for variant in ("float", "int8"):
        folder = layout.shipped_export_folder(args.arena, variant)
        rows[variant] = host_latency(folder)
        elf = layout.firmware_dir(folder, "m4f") / "nc_firmware.elf"
        inputs = np.zeros((1, 24), np.int32 if variant == "int8" else np.float32)
        run = target.run_qemu(elf, variant, inputs)
        rows[variant]["m4f_instructions"] = run.instructions_per_inference
        m4f_kernel = kernel_of(run.stdout)  # the loop ends with the int8 run
    int8_folder = layout.shipped_export_folder(args.arena, "int8")
    int8_reference = host_latency(int8_folder, "host-reference")
    m3 = target.run_qemu(layout.firmware_dir(int8_folder, "m3") / "nc_firmware.elf", "int8",
                         np.zeros((1, 24), np.int32), core="m3")
    kernel = kernel_of(subprocess.run([str(layout.firmware_dir(int8_folder, "host") / "nc_policy"), "info"],
                                      check=True, capture_output=True, text=True).stdout)
    int8_export = layout.export_dir(int8_folder)
    bench_q16 = litert.bench_inputs_q16(int8_export)  # what nc_bench cycles through: the self-test observations
    ort = None if args.skip_onnx else onnx_latency(
        layout.export_dir(layout.shipped_export_folder(args.arena, "float")), bench_q16 / fixed_point.Q16)
    ort_ns = ort["net_ns"] if ort else None
    lite = None if args.skip_litert else litert_comparison(int8_export, bench_q16, args.arena)
    lite_ns = lite["latency"]["net_ns"] if lite else None
    macs = rows["float"]["macs"]
    print(f"policy: {macs:,} multiply-accumulates per call (batch 1)")
    int8_name = f"int8 {kernel}"
    print(f"{'':34s}{'float C':>12s}{int8_name:>14s}{'int8 reference':>16s}{'onnxruntime*':>14s}"
          f"{'LiteRT int8*':>14s}")

    def cell(value: float | None) -> str:
        return f"{value:13.2f}" if value is not None else f"{'-':>13s}"

    print(f"{'host latency median (us)':34s}{rows['float']['median_ns'] / 1000:12.2f}"
          f"{rows['int8']['median_ns'] / 1000:14.2f}{int8_reference['median_ns'] / 1000:16.2f} "
          f"{cell(ort_ns / 1000 if ort_ns else None)} {cell(lite_ns / 1000 if lite_ns else None)}")
    print(f"{'host MAC/s (G)':34s}{macs / rows['float']['median_ns']:12.2f}{macs / rows['int8']['median_ns']:14.2f}"
          f"{macs / int8_reference['median_ns']:16.2f} {cell(macs / ort_ns if ort_ns else None)} "
          f"{cell(macs / lite_ns if lite_ns else None)}")
    if ort or lite:
        print("* the runtime's Python call in a tight loop on the same inputs, one thread, less the same loop's time "
              "on an empty graph (the binding's per-call overhead); the C columns are nc_bench's own C loop")
    print(f"host int8 {kernel} / float: {rows['int8']['median_ns'] / rows['float']['median_ns']:.2f} of the latency")
    mhz = cpu_info().mhz
    if mhz:
        roof = 2 * 8 * mhz / 1e3  # GMAC/s: two 8-wide FP32 FMA pipes per cycle (AVX2), one core
        print(f"roof: one core's FP32 FMA peak ~{roof:.0f} GMAC/s (2 x 8-wide FMA at {mhz:.0f} MHz); float C reaches "
              f"{100 * macs / rows['float']['median_ns'] / roof:.1f} % (batch 1: one pass over the weights, "
              "4 B per MAC from L1, each output a serial sum in a fixed order for bit-exactness)")
        int_roof = 2 * 16 * mhz / 1e3  # GMAC/s: two 16-wide int16 multiply-adds (vpmaddwd) per cycle, one core
        print(f"roof: ~{int_roof:.0f} GMAC/s of int16 multiply-adds (2 x 16-wide vpmaddwd per cycle assumed); "
              f"int8 {kernel} reaches {100 * macs / rows['int8']['median_ns'] / int_roof:.1f} % (requantisation, "
              "tanh and the observation's scaling are a fixed cost beside the MACs)")
    # MACs per instruction against the most a core's multiply-accumulate instruction does: SMLAD 2, MLA 1.
    targets = [("Cortex-M4F", "float", rows["float"]["m4f_instructions"], 1),
               ("Cortex-M4F", f"int8 {m4f_kernel}", rows["int8"]["m4f_instructions"], 2),
               ("Cortex-M3", f"int8 {kernel_of(m3.stdout)} (no FPU)", m3.instructions_per_inference, 1)]
    for core, what, n, macs_per_instruction in targets:
        if n:
            print(f"{core} {what}: {n:,.0f} instructions per inference (QEMU -icount), {macs / n:.2f} MAC per "
                  f"instruction ({100 * macs / n / macs_per_instruction:.0f} % of {macs_per_instruction} per "
                  f"instruction); ESTIMATE at {M4F_HZ / 1e6:.0f} MHz, 1 instruction/cycle: {n / M4F_HZ * 1e3:.3f} ms")
    if rows["float"]["m4f_instructions"] and rows["int8"]["m4f_instructions"]:
        print(f"Cortex-M4F int8 / float: {rows['int8']['m4f_instructions'] / rows['float']['m4f_instructions']:.3f} "
              "of the instructions")
    if ort:
        print(f"onnxruntime (float network): InferenceSession.run from Python, 1 thread, {ort['raw_ns'] / 1000:.2f} us "
              f"per call, of which {ort['empty_ns'] / 1000:.2f} us is the empty-call overhead (the same loop on a "
              f"one-Identity graph), subtracted: {ort['net_ns'] / 1000:.2f} us")
    if lite:
        print_litert(lite, rows["int8"]["median_ns"], kernel)
    return 0


def litert_comparison(int8_export: Path, bench_q16: np.ndarray, arena: str) -> dict[str, typing.Any]:
    """LiteRT on the int8 export's integers (export/litert.py): its one-thread latency with the default delegate
    (XNNPACK) and with the builtin kernels alone, and its commands' agreement with ours (the twin, bit-exact with
    the C kernel) on the bench inputs and on the stored calibration set."""
    model = exporter.load_int8(int8_export)
    sets = {f"the {len(bench_q16)} bench inputs": bench_q16}
    stored = calibration.STORE / f"{arena}_pursuer.json"
    if stored.is_file():
        obs, _ = calibration.load(stored)
        sets[f"the {len(obs):,} calibration observations"] = fixed_point.obs_to_q16(obs)
    content = litert.build_model(model)
    result: dict[str, typing.Any] = {"version": litert.version(), "modes": {}}
    for name, kernels in (("XNNPACK delegate (default)", "default"), ("builtin kernels, no delegate", "builtin")):
        mode = {"latency": litert.invoke_latency(model, bench_q16, kernels=kernels), "agreement": {}}
        for what, q16 in sets.items():
            mode["agreement"][what] = litert.agreement(fixed_point.forward(model, q16),
                                                       litert.run_q16(model, q16, content, kernels))
        result["modes"][name] = mode
    result["latency"] = result["modes"]["XNNPACK delegate (default)"]["latency"]
    return result


def print_litert(lite: dict[str, typing.Any], ours_ns: float, kernel: str) -> None:
    """LiteRT's timing method, both resolvers' latencies and their agreement with our int8 commands."""
    print(f"LiteRT {lite['version']} int8 (the int8 export's integers as a .tflite, export/litert.py): "
          "interpreter.invoke() in a tight Python loop, set_tensor outside it, 1 thread, less the same loop on an "
          "operator-free model (the per-call overhead); the per-feature input step and the box mapping run outside")
    for name, mode in lite["modes"].items():
        lat = mode["latency"]
        print(f"  {name}: {lat['raw_ns'] / 1000:.2f} us per invoke, {lat['empty_ns'] / 1000:.2f} us of it overhead: "
              f"{lat['net_ns'] / 1000:.2f} us; our int8 {kernel} C {ours_ns / 1000:.2f} us "
              f"({ours_ns / lat['net_ns']:.2f} of it)")
        for what, agree in mode["agreement"].items():
            text = ", ".join(f"{unit} max {mx:.4f} p99 {p99:.4f}" for unit, mx, p99 in
                             zip(COMMAND_UNITS, agree["max"], agree["p99"], strict=True))
            print(f"    |LiteRT - ours| on {what}: {text} "
                  f"(commands that differ at all: {100 * float(np.mean(agree['differ'])):.1f} %)")
