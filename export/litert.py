"""The int8 export's integers as a fully-integer LiteRT (TensorFlow Lite) model, for `netcatch bench policy`.

The .tflite flatbuffer is written from the int8 export's own numbers (`exporter.load_int8`: the same int8
weights, int32 biases and float32 scales the C kernel's multipliers came from), not converted from the float
network: LiteRT runs the same quantised network. Built with `flatbuffers` and the schema bindings that ship with
the interpreter (`ai_edge_litert.schema_py_generated`, the schema of the runtime that reads it); no TensorFlow.

The graph, one subgraph, batch 1:

    int8 x0 [1, 24] (scale 1, zero 0)
      -> FULLY_CONNECTED + RELU -> int8 [1, 64] (scale S_l, zero -128)          one per hidden layer
      -> QUANTIZE               -> int16 [1, 64] (scale S_last / 2^7, zero 0)   exact: (q + 128) 2^7
      -> FULLY_CONNECTED        -> int16 [1, 4] (scale 2^-12, zero 0)           the mean head, Q12 (int64 bias)
      -> TANH                   -> int16 [1, 4] (scale 2^-15, zero 0)           Q15 action

How our scheme (export/fixed_point.py) maps onto TFLite's (real = scale * (q - zero_point)):
- observation: ours takes Q16 int32 and requantises each feature with its own scale S_in[k], folded into the
  first layer's weights, so the first layer's input is an int8 vector of scale 1. TFLite has one scale per
  activation tensor, so that per-feature step stays in front of the model (`input_int8`, the twin's own first
  step, 24 multiply-shifts) and the model's input is that int8 vector, scale 1.0, zero point 0;
- weights: int8 in [-127, 127] with one scale per output channel (the float32 `scales["weights"]`) is
  TFLite's per-channel symmetric quantisation (zero points 0, quantized_dimension 0 of the [n_out, n_in]
  filter), the same integers; biases int32 at S_x S_w[c], the same integers;
- hidden activations: int8, scale S_y (float32 `scales["activations"]`) and zero point -128; our ReLU, a clamp
  at the zero point, is TFLite's fused RELU on that tensor. TFLite derives each channel's multiplier
  S_x S_w[c] / S_y in double from the same float32 scales and rounds it to (M0, shift) as we do, so the
  multipliers are ours too;
- the mean head: ours keeps the pre-activation in Q12 int32. LiteRT's FULLY_CONNECTED has no int8-input,
  int16-output form (it writes zeros), so the last hidden layer is widened to int16 first (QUANTIZE, exact: the
  multiplier is 2^7) and the head is TFLite's 16x8 FULLY_CONNECTED (int16 input, int8 weights, int64 bias
  2^7 q_b): its accumulator is 2^7 ours and its multiplier 2^-7 ours, the same M0, so the same rounding. The
  output is int16 at scale 2^-12: our Q12 values saturated to [-8, 8), where tanh is saturated anyway (our table
  covers [0, 8] and clamps beyond);
- tanh: ours is a 257-entry Q15 table over [0, 8] with linear interpolation; TFLite's int16 TANH (Q12 input
  here, output Q15: scale 2^-15, zero 0) is its own table and interpolation;
- the action box: Q16 commands from the Q15 action by our integer formula (`fixed_point.action_to_command_q16`),
  behind the model's output as the per-feature input step is in front of it.

Where they differ, so LiteRT's commands are not bit-exact with ours (measured on the small pursuer's 24,862
stored calibration observations unless said, LiteRT 2.4.1 on x86-64):
- requantisation: ours rounds once, (acc M0 + 2^(s-1)) >> s with a floor shift. LiteRT's reference kernels give
  every hidden activation and the Q12 head bit for bit (the large pursuer's 51,667 observations too), and so does
  the XNNPACK delegate (which the default interpreter applies to the int8 FULLY_CONNECTED layers) on the small
  pursuer; on the large one XNNPACK is one step off on 9 of 6.6 M first-layer and 7 of 6.6 M second-layer outputs
  (near-ties, as its float32 requantisation would round them), which moves those rows' commands by up to
  0.8 m/s^2 while the p99 stays the tanh tables' 0.013. Its builtin optimised kernels (no delegate) round twice
  (gemmlowp's SaturatingRoundingDoublingHighMul, then a rounding shift) and differ by one step on 0.2 % of the
  first layer's and 1.1 % of the second layer's outputs, the rate double rounding predicts for our shifts
  (shifts 37 to 39: 6 to 8 bits rounded off first); one step of the second layer moves the head by up to 0.13
  (543 Q12 steps), so their commands differ far more (up to 1.2 m/s^2 of thrust, p99 0.38);
- tanh: on the same Q12 head, TFLite's int16 TANH differs from our table by up to 5 Q15 steps (reference kernel)
  or 14 (the kernel the default and the builtin interpreters run), i.e. up to 14 / 2^16 of a command's range
  (0.015 m/s^2 of thrust, 0.003 rad/s of a rate): with XNNPACK, the whole difference.
tests/test_litert.py pins these; `netcatch bench policy` reports the differences in command units.
"""

from __future__ import annotations

# ai_edge_litert (a dev extra; its schema and interpreter take 0.3 s to import) is imported inside the functions
# that use it: `netcatch bench policy` imports this module, and answers `--help` or runs --skip-litert without it.
import re
import time
import typing
from importlib import metadata
from pathlib import Path

import flatbuffers
import numpy as np

from netcatch.export import exporter, fixed_point

HEAD_SCALE = 2.0 ** -fixed_point.HEAD_FRAC_BITS  # the mean head's Q12
TANH_SCALE = 2.0 ** -15  # TFLite's int16 tanh output, Q15
TFLITE_IDENTIFIER = b"TFL3"
HEAD_WIDEN = 1 << 7  # the last hidden layer's int8 -> int16 step in front of the head


def _schema() -> typing.Any:
    """LiteRT's generated flatbuffer bindings of the .tflite schema (imported late: the interpreter is a dev
    dependency)."""
    from ai_edge_litert import schema_py_generated

    return schema_py_generated


def build_model(model: fixed_point.Int8Model) -> bytes:
    """The .tflite flatbuffer of an int8 export's integers (the graph in the module's docstring)."""
    fb = _schema()
    buffers = [fb.BufferT()]  # buffer 0: the empty buffer every tensor without data points at
    tensors: list = []

    def quant(scale: np.ndarray | float, zero: int, dim: int = 0) -> typing.Any:
        q = fb.QuantizationParametersT()
        q.scale = [float(s) for s in np.atleast_1d(np.asarray(scale, np.float32))]
        q.zeroPoint = [int(zero)] * len(q.scale)
        q.quantizedDimension = dim
        return q

    def tensor(name: str, shape: tuple[int, ...], dtype: int, q: typing.Any, data: np.ndarray | None = None) -> int:
        t = fb.TensorT()
        t.name, t.shape, t.type, t.quantization = name, list(shape), dtype, q
        t.buffer = 0
        if data is not None:
            b = fb.BufferT()
            b.data = np.frombuffer(np.ascontiguousarray(data).tobytes(), np.uint8)
            buffers.append(b)
            t.buffer = len(buffers) - 1
        tensors.append(t)
        return len(tensors) - 1

    codes = []
    for builtin in (fb.BuiltinOperator.FULLY_CONNECTED, fb.BuiltinOperator.QUANTIZE, fb.BuiltinOperator.TANH):
        c = fb.OperatorCodeT()
        c.builtinCode = builtin
        c.deprecatedBuiltinCode = builtin
        c.version = 1
        codes.append(c)
    fc_code, quantize_code, tanh_code = range(3)
    operators = []

    def operator(code: int, inputs: list[int], outputs: list[int], options: typing.Any = None) -> None:
        op = fb.OperatorT()
        op.opcodeIndex, op.inputs, op.outputs = code, inputs, outputs
        if options is not None:
            op.builtinOptionsType, op.builtinOptions = fb.BuiltinOptions.FullyConnectedOptions, options
        operators.append(op)

    scales = model.scales
    n_layers = len(model.weights)
    x_scale, x_zero = 1.0, 0
    x = tensor("x0", (1, model.weights[0].shape[1]), fb.TensorType.INT8, quant(x_scale, x_zero))
    graph_input = x
    for layer in range(n_layers):
        w = np.asarray(model.weights[layer], np.int8)  # (n_out, n_in): TFLite's filter layout
        w_scale = np.asarray(scales["weights"][layer], np.float32)
        if int(model.input_zero[layer]) != x_zero:
            raise ValueError(f"layer {layer}: input zero point {model.input_zero[layer]}, the chain has {x_zero}")
        bias_q = np.asarray(model.biases[layer], np.int64)
        last = layer == n_layers - 1
        if last:
            # int8 (S, Z) -> int16 (S / 2^7, 0): q16 = (q - Z) 2^7 exactly (|q - Z| <= 255); the head's
            # accumulator is then 2^7 times ours, and so are its bias and its multiplier's shift.
            wide = tensor(f"h{layer - 1}_int16", (1, w.shape[1]), fb.TensorType.INT16,
                          quant(np.float32(x_scale) / np.float32(HEAD_WIDEN), 0))
            operator(quantize_code, [x], [wide])
            x, x_scale, x_zero = wide, float(np.float32(x_scale) / np.float32(HEAD_WIDEN)), 0
            bias_q = bias_q * HEAD_WIDEN
        weights = tensor(f"w{layer}", w.shape, fb.TensorType.INT8, quant(w_scale, 0), w)
        bias_scale = (np.float32(x_scale) * w_scale).astype(np.float32)  # as TFLite's converter writes it
        bias = tensor(f"b{layer}", (w.shape[0],), fb.TensorType.INT64 if last else fb.TensorType.INT32,
                      quant(bias_scale, 0), bias_q.astype("<i8" if last else "<i4"))
        options = fb.FullyConnectedOptionsT()
        if not last:
            y_scale, y_zero = float(np.float32(scales["activations"][layer])), int(model.output_zero[layer])
            out = tensor(f"h{layer}", (1, w.shape[0]), fb.TensorType.INT8, quant(y_scale, y_zero))
            options.fusedActivationFunction = fb.ActivationFunctionType.RELU
        else:
            y_scale, y_zero = HEAD_SCALE, 0
            out = tensor("mean_q12", (1, w.shape[0]), fb.TensorType.INT16, quant(y_scale, y_zero))
            options.fusedActivationFunction = fb.ActivationFunctionType.NONE
        operator(fc_code, [x, weights, bias], [out], options)
        x, x_scale, x_zero = out, y_scale, y_zero
    action = tensor("action_q15", (1, model.weights[-1].shape[0]), fb.TensorType.INT16, quant(TANH_SCALE, 0))
    operator(tanh_code, [x], [action])

    subgraph = fb.SubGraphT()
    subgraph.tensors, subgraph.inputs, subgraph.outputs = tensors, [graph_input], [action]
    subgraph.operators, subgraph.name = operators, "netcatch_policy_int8"
    tflite = fb.ModelT()
    tflite.version, tflite.operatorCodes, tflite.subgraphs, tflite.buffers = 3, codes, [subgraph], buffers
    tflite.description = "netcatch int8 policy (export/litert.py)"
    builder = flatbuffers.Builder(16384)
    builder.Finish(tflite.Pack(builder), file_identifier=TFLITE_IDENTIFIER)
    return bytes(builder.Output())


def build_empty_model() -> bytes:
    """A model with one int8 [1, 24] tensor as both input and output and no operator: an invoke of it is the
    interpreter's per-call overhead (Python binding, the graph walk), which `invoke_latency` subtracts."""
    fb = _schema()
    t = fb.TensorT()
    t.name, t.shape, t.type, t.buffer = "x0", [1, 24], fb.TensorType.INT8, 0
    subgraph = fb.SubGraphT()
    subgraph.tensors, subgraph.inputs, subgraph.outputs, subgraph.operators = [t], [0], [0], []
    tflite = fb.ModelT()
    tflite.version, tflite.operatorCodes, tflite.subgraphs, tflite.buffers = 3, [], [subgraph], [fb.BufferT()]
    builder = flatbuffers.Builder(1024)
    builder.Finish(tflite.Pack(builder), file_identifier=TFLITE_IDENTIFIER)
    return bytes(builder.Output())


def input_int8(model: fixed_point.Int8Model, obs_q16: np.ndarray) -> np.ndarray:
    """(..., 24) Q16 observations -> the model's int8 input: our kernel's per-feature first step."""
    x = fixed_point.requantise(obs_q16, model.input_m0, model.input_shift)
    return np.clip(x, -fixed_point.INT8_MAX, fixed_point.INT8_MAX).astype(np.int8)


KERNELS = ("default", "builtin", "reference")


def interpreter(content: bytes, kernels: str = "default", preserve_tensors: bool = False) -> typing.Any:
    """A one-thread LiteRT interpreter of a .tflite flatbuffer, tensors allocated. kernels: "default" (what
    ai_edge_litert picks: its builtin kernels with the XNNPACK delegate applied, which takes the int8 layers),
    "builtin" (the builtin optimised kernels alone, no delegate) or "reference" (the builtin reference kernels)."""
    from ai_edge_litert.interpreter import Interpreter, OpResolverType

    resolver = {"default": OpResolverType.AUTO, "builtin": OpResolverType.BUILTIN_WITHOUT_DEFAULT_DELEGATES,
                "reference": OpResolverType.BUILTIN_REF}[kernels]
    it = Interpreter(model_content=content, num_threads=1, experimental_op_resolver_type=resolver,
                     experimental_preserve_all_tensors=preserve_tensors)
    it.allocate_tensors()
    return it


def run_actions_q15(model: fixed_point.Int8Model, obs_q16: np.ndarray, content: bytes | None = None,
                    kernels: str = "default") -> np.ndarray:
    """(N, 24) Q16 observations -> (N, 4) Q15 actions (LiteRT's tanh output), one invoke per row."""
    it = interpreter(build_model(model) if content is None else content, kernels)
    inp, out = it.get_input_details()[0]["index"], it.get_output_details()[0]["index"]
    x = input_int8(model, np.atleast_2d(obs_q16))
    actions = np.empty((len(x), model.weights[-1].shape[0]), np.int16)
    for i, row in enumerate(x):
        it.set_tensor(inp, row[None])
        it.invoke()
        actions[i] = it.get_tensor(out)[0]
    return actions


def run_q16(model: fixed_point.Int8Model, obs_q16: np.ndarray, content: bytes | None = None,
            kernels: str = "default") -> np.ndarray:
    """(N, 24) Q16 observations -> (N, 4) Q16 commands through LiteRT and our box mapping."""
    return fixed_point.action_to_command_q16(model, run_actions_q15(model, obs_q16, content, kernels))


def _invoke_ns(it: typing.Any, rows: np.ndarray, calls: int, repeats: int) -> float:
    """Median over repeats of ns per interpreter.invoke(), each repeat cycling the rows: each row is set once
    (set_tensor outside the timed loop) and invoked calls // (repeats * len(rows)) times back to back."""
    inp = it.get_input_details()[0]["index"]
    per_row = max(calls // (repeats * len(rows)), 1)
    it.set_tensor(inp, rows[:1])
    it.invoke()
    samples = []
    for _ in range(repeats):
        elapsed = 0
        for row in rows:
            it.set_tensor(inp, row[None])
            invoke = it.invoke
            t0 = time.perf_counter_ns()
            for _ in range(per_row):
                invoke()
            elapsed += time.perf_counter_ns() - t0
        samples.append(elapsed / (per_row * len(rows)))
    return float(np.median(samples))


def invoke_latency(model: fixed_point.Int8Model, obs_q16: np.ndarray, calls: int = 100_000, repeats: int = 11,
                   kernels: str = "default") -> dict[str, float]:
    """LiteRT's time per inference on one thread: the median ns of an interpreter.invoke() of the int8 model in a
    tight Python loop on the given inputs (`raw_ns`), the same loop on the operator-free model (`empty_ns`, the
    per-call overhead of the binding and interpreter), and their difference (`net_ns`)."""
    rows = input_int8(model, np.atleast_2d(obs_q16))
    raw = _invoke_ns(interpreter(build_model(model), kernels), rows, calls, repeats)
    empty = _invoke_ns(interpreter(build_empty_model(), kernels), rows, calls, repeats)
    return {"raw_ns": raw, "empty_ns": empty, "net_ns": raw - empty}


def agreement(ours_q16: np.ndarray, theirs_q16: np.ndarray) -> dict[str, np.ndarray]:
    """Per command, the max and the 99th percentile of |ours - LiteRT| in command units (Q16 / 2^16: m/s^2 for
    the thrust, rad/s for the rates), and the fraction of rows that differ at all."""
    diff = np.abs(np.asarray(ours_q16, np.int64) - np.asarray(theirs_q16, np.int64)) / fixed_point.Q16
    return {"max": diff.max(axis=0), "p99": np.percentile(diff, 99, axis=0),
            "differ": (diff > 0).mean(axis=0)}


def bench_inputs_q16(export_dir: Path) -> np.ndarray:
    """The Q16 observations nc_bench cycles through: the export's self-test vectors, read from its nc_model.h."""
    exporter.verify_export(export_dir)
    text = (export_dir / "nc_model.h").read_text()
    m = re.search(r"nc_model_selftest_obs_q16\[(\d+)\]\[(\d+)\] = \{(.*?)\};", text, re.S)
    if not m:
        raise ValueError(f"{export_dir / 'nc_model.h'}: no nc_model_selftest_obs_q16 table")
    values = [int(v) for v in re.findall(r"-?\d+", m.group(3))]
    return np.array(values, np.int32).reshape(int(m.group(1)), int(m.group(2)))


def version() -> str:
    """The installed ai-edge-litert's version."""
    return metadata.version("ai-edge-litert")


def write(export_dir: Path, out: Path) -> Path:
    """The .tflite of an int8 export folder, written to out (for inspection with other tools)."""
    out.write_bytes(build_model(exporter.load_int8(export_dir)))
    return out
