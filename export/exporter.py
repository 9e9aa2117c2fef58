"""`netcatch export`: a trained checkpoint's actor as portable C, float32 or integer-only (export.md).

DIR receives nc_model.h (every constant: weights as hex floats or integers, scales, shapes, the model
fingerprint, the source config, self-test vectors, flash and RAM bytes), the policy kernel of the
variant with its interface (copied from firmware/policy/, the one source of that code), model.json
(the same numbers for the Python twin and `netcatch eval --pursuer DIR`), calibration.json (where
the int8 scales came from) and manifest.json (every other file with its sha256). The same checkpoint gives
byte-identical files.

DIR is written as a whole: the files go to a temporary sibling folder, which then replaces DIR in one rename, so
a failure (a full disk) leaves DIR as it was. An existing DIR is replaced only when it is an export folder (or
empty); a folder holding anything else needs --force, and a file at DIR is refused. Readers of an export
(netcatch sil, eval, gs run / replay) check every file against the manifest.
"""

from __future__ import annotations

# JAX (training.quadrotor) is imported inside the functions that build an export: the ground station's processes
# check export folders at start-up (through sim_c/sil.py) without loading it.
import argparse
import ctypes
import errno
import hashlib
import json
import os
import re
import shutil
import sys
import tempfile
import typing
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from netcatch import params as params_mod
from netcatch.export import calibration as calibration_mod
from netcatch.export import fixed_point
from netcatch.export.float_actor import (
    ExportError,
    FloatActor,
    float_reference,
    load_actor,
    min_safe_input,
)
from netcatch.layout import REPO, OutputPathError, check_writable_folder

KERNEL_DIR = REPO / "firmware" / "policy"
# The int8 kernel's headers: the dense layer's choice and the optimised layers nc_policy_int8.c includes.
KERNEL_EXTRA_FILES = {"int8": ("nc_policy_int8.h", "nc_policy_int8_arm_dsp.h", "nc_policy_int8_avx2.h")}
VARIANTS = ("float", "int8")
SELFTEST_N = 8
MANIFEST = "manifest.json"
MANIFEST_FORMAT = "netcatch export manifest 1"
# The files an export folder written before manifests held (a folder of only these is an export to replace).
LEGACY_FILES = frozenset({"nc_model.h", "model.json", "calibration.json", "nc_policy.h", "nc_policy_float.c",
                          "nc_policy_int8.c", "nc_crc32.c"})


# ----------------------------------------------------------------------------------------------
# C emission
# ----------------------------------------------------------------------------------------------


def _hex_floats(values: np.ndarray) -> list[str]:
    return [f"{float(v).hex()}f" if v != 0 or not np.signbit(v) else "-0x0p+0f" for v in
            np.asarray(values, np.float32).reshape(-1)]


def _ints(values: np.ndarray) -> list[str]:
    return [str(int(v)) for v in np.asarray(values).reshape(-1)]


def _array(ctype: str, name: str, items: list[str], row: int | None = None) -> str:
    """A static const C array; with `row`, two-dimensional [len / row][row], one braced row per line."""
    if row is not None:
        rows = [items[i:i + row] for i in range(0, len(items), row)]
        text = ",\n".join("    {" + ", ".join(r) + "}" for r in rows)
        return f"static const {ctype} {name}[{len(rows)}][{row}] = {{\n{text}\n}};\n"
    lines, line = [], "   "
    for item in items:
        if len(line) + len(item) + 2 > 110:
            lines.append(line)
            line = "   "
        line += f" {item},"
    lines.append(line)
    return f"static const {ctype} {name}[{len(items)}] = {{\n" + "\n".join(lines) + "\n};\n"


def _blob_bytes(arrays: list[np.ndarray]) -> bytes:
    return b"".join(np.ascontiguousarray(a).astype(a.dtype.newbyteorder("<")).tobytes() for a in arrays)


def _c_string(text: str) -> str:
    return json.dumps(text)  # a JSON string literal is a valid C string literal for ASCII text


@dataclass(frozen=True)
class Export:
    files: dict[str, str]  # name -> content
    flash_bytes: int
    ram_bytes: int
    fingerprint: str


def build_float(actor: FloatActor, p: params_mod.Params, selftest_obs: np.ndarray) -> Export:
    from netcatch.training import quadrotor

    low, high = (np.asarray(v, np.float32) for v in quadrotor.action_low_high(p))
    span = (high - low).astype(np.float32)  # float32 subtraction, as jnp does on the constants
    weights = [np.ascontiguousarray(k.T) for k in actor.kernels]  # (n_out, n_in)
    weights[-1], biases = weights[-1][:4], [*actor.biases[:-1], actor.biases[-1][:4]]
    reference = float_reference(actor, p)
    selftest_cmd = np.stack([reference(o) for o in selftest_obs]).astype(np.float32)
    blobs = [a for w, b in zip(weights, biases, strict=True) for a in (w.astype(np.float32), b.astype(np.float32))]
    blobs += [low, span, high]
    body = []
    layer_entries = []
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        body.append(_array("float", f"nc_model_w{i}", _hex_floats(w)))
        body.append(_array("float", f"nc_model_b{i}", _hex_floats(b)))
        relu = int(i < len(weights) - 1)
        layer_entries.append(f"    {{{w.shape[1]}, {w.shape[0]}, {relu}, nc_model_w{i}, nc_model_b{i}, "
                             f"{_hex_floats(min_safe_input(w))[0]}}},")
    body.append(_array("float", "nc_model_command_low", _hex_floats(low)))
    body.append(_array("float", "nc_model_command_span", _hex_floats(span)))
    body.append(_array("float", "nc_model_command_high", _hex_floats(high)))
    body.append(_array("float", "nc_model_selftest_obs", _hex_floats(selftest_obs), 24))
    body.append(_array("float", "nc_model_selftest_command", _hex_floats(selftest_cmd), 4))
    body.append("static const nc_dense_f32 nc_model_layers[NC_MODEL_N_LAYERS] = {\n" + "\n".join(layer_entries)
                + "\n};\n")
    names = [f"nc_model_{k}{i}" for i in range(len(weights)) for k in ("w", "b")]
    names += ["nc_model_command_low", "nc_model_command_span", "nc_model_command_high"]
    shapes, safe = layer_shapes(weights), np.array([min_safe_input(w) for w in weights], np.float32)
    body.append(_array("int32_t", "nc_model_layer_shape", _ints(shapes), 3))
    body.append(_array("float", "nc_model_layer_min_safe_input", _hex_floats(safe)))
    descriptors = [(shapes, "nc_model_layer_shape"), (safe, "nc_model_layer_min_safe_input")]
    return _assemble("float", actor, weights, blobs, names, body, selftest_obs, selftest_cmd, {}, 4,
                     descriptors=descriptors)


def build_int8(actor: FloatActor, p: params_mod.Params, model: fixed_point.Int8Model, selftest_obs: np.ndarray,
               calibration: dict[str, typing.Any]) -> Export:
    selftest_q16 = fixed_point.obs_to_q16(selftest_obs)
    selftest_cmd = fixed_point.forward(model, selftest_q16)
    span = model.command_span_q16.astype(np.int32)
    blobs = [model.input_m0, model.input_shift]
    names = ["nc_model_input_m0", "nc_model_input_shift"]
    body = [_array("int32_t", "nc_model_input_m0", _ints(model.input_m0)),
            _array("int32_t", "nc_model_input_shift", _ints(model.input_shift))]
    layer_entries = []
    n_layers = len(model.weights)
    for i in range(n_layers):
        tables = {"w": ("int8_t", model.weights[i]), "b": ("int32_t", model.biases[i]),
                  "m0": ("int32_t", model.m0[i]), "shift": ("int32_t", model.shift[i])}
        for key, (ctype, values) in tables.items():
            body.append(_array(ctype, f"nc_model_{key}{i}", _ints(values)))
            blobs.append(values)
            names.append(f"nc_model_{key}{i}")
        relu = int(i < n_layers - 1)
        out_zero = model.output_zero[i] if relu else 0
        w = model.weights[i]
        layer_entries.append(f"    {{{w.shape[1]}, {w.shape[0]}, {relu}, {model.input_zero[i]}, {out_zero}, "
                             f"nc_model_w{i}, nc_model_b{i}, nc_model_m0{i}, nc_model_shift{i}}},")
    extra = {"tanh_q15": model.tanh_table, "command_low_q16": model.command_low_q16,
             "command_span_q16": span, "command_high_q16": model.command_high_q16}
    for key, values in extra.items():
        body.append(_array("int32_t", f"nc_model_{key}", _ints(values)))
        blobs.append(values.astype(np.int32))
        names.append(f"nc_model_{key}")
    body.append(_array("int32_t", "nc_model_selftest_obs_q16", _ints(selftest_q16), 24))
    body.append(_array("int32_t", "nc_model_selftest_command_q16", _ints(selftest_cmd), 4))
    body.append("static const nc_dense_i8 nc_model_layers[NC_MODEL_N_LAYERS] = {\n" + "\n".join(layer_entries)
                + "\n};\n")
    defines = {"NC_MODEL_TANH_TABLE_SIZE": fixed_point.TANH_TABLE_SIZE}
    zeros = np.array([[model.input_zero[i], model.output_zero[i] if i < n_layers - 1 else 0] for i in range(n_layers)],
                     np.int32)
    shapes = layer_shapes(list(model.weights))
    body.append(_array("int32_t", "nc_model_layer_shape", _ints(shapes), 3))
    body.append(_array("int32_t", "nc_model_layer_zero", _ints(zeros), 2))
    descriptors = [(shapes, "nc_model_layer_shape"), (zeros, "nc_model_layer_zero")]
    return _assemble("int8", actor, list(model.weights), blobs, names, body, selftest_obs, selftest_cmd, defines, 4,
                     model=model, calibration=calibration, descriptors=descriptors)


def layer_shapes(weights: list[np.ndarray]) -> np.ndarray:
    """(n_in, n_out, relu) of every layer of (n_out, n_in) weights: the checksummed copy of nc_model_layers' shape
    fields that the self-test compares them with."""
    return np.array([[w.shape[1], w.shape[0], int(i < len(weights) - 1)] for i, w in enumerate(weights)], np.int32)


def _assemble(variant: str, actor: FloatActor, weights: list[np.ndarray], blobs: list[np.ndarray], names: list[str],
              body: list[str], selftest_obs: np.ndarray, selftest_cmd: np.ndarray, defines: dict[str, int],
              activation_bytes: int, model: fixed_point.Int8Model | None = None,
              calibration: dict[str, typing.Any] | None = None,
              descriptors: typing.Sequence[tuple[np.ndarray, str]] = ()) -> Export:
    """`descriptors`: (values, C name) of the layer descriptors' scalars (shapes, zero points, flush bounds), which
    the CRC covers beside the tables but the fingerprint, the tables' identity, leaves out (the tables imply them)."""
    blob = _blob_bytes(blobs)
    fingerprint = hashlib.sha256(variant.encode() + blob).hexdigest()[:16]
    names = [*names, *(n for _, n in descriptors)]
    checked = blob + _blob_bytes([v for v, _ in descriptors])
    crc = zlib.crc32(checked)
    max_width = max(max(w.shape) for w in weights)
    macs = sum(int(w.size) for w in weights)
    flash = len(checked) + selftest_obs.nbytes + selftest_cmd.nbytes
    ram = 2 * max_width * activation_bytes
    source = json.dumps(actor.source, sort_keys=True)
    widths = " ".join(str(w.shape[1]) for w in weights) + f" {weights[-1].shape[0]}"
    head = [
        f"/* Generated by `netcatch export --variant {variant}` from {actor.source['checkpoint']}: do not edit. */",
        "#ifndef NC_MODEL_H", "#define NC_MODEL_H", "", '#include "nc_policy.h"', "",
        f"#define NC_MODEL_VARIANT_INT8 {int(variant == 'int8')}",
        f"#define NC_MODEL_FINGERPRINT {_c_string(fingerprint)}",
        f"#define NC_MODEL_SOURCE {_c_string(source)}",
        f"#define NC_MODEL_PARAMS_FINGERPRINT {_c_string(actor.source['export_params_fingerprint'])}",
        f"#define NC_MODEL_ARENA_LARGE {int(actor.source['arena'] == 'large')}",
        f"#define NC_MODEL_N_LAYERS {len(weights)}",
        f"#define NC_MODEL_LAYER_WIDTHS {_c_string(widths)}",
        f"#define NC_MODEL_MAX_WIDTH {max_width}",
        f"#define NC_MODEL_MACS {macs}",
        f"#define NC_MODEL_FLASH_BYTES {flash} /* constant tables incl. self-test vectors; code not counted */",
        f"#define NC_MODEL_RAM_BYTES {ram} /* two activation buffers */",
        f"#define NC_MODEL_CRC32 0x{crc:08X}u",
        f"#define NC_MODEL_SELFTEST_N {SELFTEST_N}",
        *(f"#define {k} {v}" for k, v in defines.items()), "",
    ]
    blob_table = ("static const nc_blob nc_model_blobs[] = {\n"
                  + "\n".join(f"    {{{n}, sizeof {n}}}," for n in names) + "\n};\n")
    header = "\n".join(head) + "\n".join(body) + blob_table + "\n#endif\n"
    model_json: dict[str, typing.Any] = {"variant": variant, "fingerprint": fingerprint, "source": actor.source,
                                         "hidden": list(actor.hidden), "crc32": crc, "macs": macs,
                                         "flash_bytes": flash, "ram_bytes": ram}
    if model is not None:
        model_json["int8"] = {
            "input_m0": model.input_m0.tolist(), "input_shift": model.input_shift.tolist(),
            "weights": [w.tolist() for w in model.weights], "biases": [b.tolist() for b in model.biases],
            "m0": [m.tolist() for m in model.m0], "shift": [s.tolist() for s in model.shift],
            "input_zero": list(model.input_zero), "output_zero": list(model.output_zero),
            "tanh_table": model.tanh_table.tolist(), "command_low_q16": model.command_low_q16.tolist(),
            "command_span_q16": model.command_span_q16.tolist(), "command_high_q16": model.command_high_q16.tolist(),
            "scales": model.scales,
        }
    else:
        model_json["float"] = {"kernels": [[[float(v).hex() for v in row] for row in k] for k in actor.kernels],
                               "biases": [[float(v).hex() for v in b] for b in actor.biases]}
    files = {"nc_model.h": header, "model.json": json.dumps(model_json, indent=1, sort_keys=True) + "\n"}
    if calibration is not None:
        files["calibration.json"] = json.dumps(calibration, indent=1, sort_keys=True) + "\n"
    for name in ("nc_policy.h", f"nc_policy_{variant}.c", "nc_crc32.c", *KERNEL_EXTRA_FILES.get(variant, ())):
        files[name] = (KERNEL_DIR / name).read_text()
    return Export(files, flash, ram, fingerprint)


# ----------------------------------------------------------------------------------------------
# The export folder: written as a whole, checked against its manifest when read
# ----------------------------------------------------------------------------------------------


def manifest_text(files: dict[str, str]) -> str:
    """manifest.json of an export's files (name -> content): each file's sha256 of its UTF-8 bytes."""
    digests = {name: hashlib.sha256(text.encode()).hexdigest() for name, text in sorted(files.items())}
    return json.dumps({"format": MANIFEST_FORMAT, "files": digests}, indent=1, sort_keys=True) + "\n"


def _is_legacy_export(names: set[str]) -> bool:
    """A folder an older netcatch exported (no manifest): model.json and nc_model.h and only export files (or the
    temporary files its per-file atomic writes could leave)."""
    leftover = re.compile(r"^\.(" + "|".join(re.escape(n) for n in LEGACY_FILES) + r")\..*\.tmp$")
    return {"model.json", "nc_model.h"} <= names and all(n in LEGACY_FILES or leftover.match(n) for n in names)


def _export_folder_problem(directory: Path) -> str | None:
    """None when `directory` is an export folder that may be replaced as a whole, else what else it holds."""
    names = {p.name for p in directory.iterdir()}
    if not names:
        return None
    def listing(items: typing.Iterable[str]) -> str:
        items = sorted(items)
        return ", ".join(items[:5]) + (f" and {len(items) - 5} more" if len(items) > 5 else "")

    if MANIFEST in names:
        try:
            listed = set(json.loads((directory / MANIFEST).read_text())["files"])
        except (OSError, ValueError, KeyError, TypeError):
            return f"has an unreadable {MANIFEST}"
        extra = names - listed - {MANIFEST}
        return f"holds an export and files it did not write ({listing(extra)})" if extra else None
    if _is_legacy_export(names):
        return None
    return f"is not an export folder: it holds {listing(names)}"


def check_destination(out: Path, force: bool = False, checkpoint_path: Path | None = None) -> None:
    """Refuse, before any work, an --out that cannot receive an export: a file (or anything not a folder), a
    folder holding files that are not an export (unless force), a place that cannot be written."""
    try:
        _check_destination(out, force, checkpoint_path)
    except OSError as err:
        raise ExportError(f"--out {out}: cannot reach {err.filename or out} ({err.strerror or err})") from None


def _check_destination(out: Path, force: bool, checkpoint_path: Path | None) -> None:
    target = Path(os.path.abspath(out))
    if os.path.lexists(out) and not out.is_dir():
        raise ExportError(f"--out {out}: exists and is not a folder (an export is a folder; it is left alone)")
    if target == target.parent:
        raise ExportError(f"--out {out}: the root folder cannot be an export folder")
    if out.is_dir():
        problem = _export_folder_problem(out)
        real = out.resolve()
        if problem is not None and not force:
            raise ExportError(f"--out {out}: {problem}; nothing was changed: choose another --out, or --force to "
                              "replace the folder and everything in it")
        if Path.cwd().resolve().is_relative_to(real) or (checkpoint_path is not None and
                                                          checkpoint_path.resolve().is_relative_to(real)):
            raise ExportError(f"--out {out}: holds the current folder or the checkpoint; it cannot be replaced")
        target = real
    try:
        check_writable_folder(target.parent, out, "--out")
    except OutputPathError as err:
        raise ExportError(str(err)) from None


def _rename_exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step (Linux renameat2 RENAME_EXCHANGE); False where the system cannot."""
    fn = getattr(ctypes.CDLL(None, use_errno=True), "renameat2", None)
    if fn is None:
        return False
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def write_folder(out: Path, files: dict[str, str]) -> None:
    """Write `files` (and their manifest) as the folder `out`, all or nothing: into a temporary sibling, then one
    rename (an existing `out` swapped out in the same step and removed after). On any error `out` is unchanged and
    the temporary folder is gone. The caller has checked the destination (check_destination)."""
    target = out.resolve() if out.is_dir() else Path(os.path.abspath(out))
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".export-tmp", dir=target.parent))
    try:
        os.chmod(tmp, 0o755)  # mkdtemp makes it 0700; an export is an ordinary folder
        for name, text in sorted({**files, MANIFEST: manifest_text(files)}.items()):
            with open(tmp / name, "w", encoding="utf-8") as fh:
                fh.write(text)
                fh.flush()
                os.fsync(fh.fileno())
        if not target.exists():
            os.rename(tmp, target)
        elif _rename_exchange(tmp, target):
            shutil.rmtree(tmp)  # now the previous folder
        else:
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".export-old", dir=target.parent))
            os.rename(target, old / "previous")  # without renameat2: a moment with no folder at `out`
            try:
                os.rename(tmp, target)
            except OSError:
                os.rename(old / "previous", target)
                old.rmdir()
                raise
            shutil.rmtree(old)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def is_export_dir(path: Path) -> bool:
    """Whether a folder holds an export (model.json and nc_model.h); verify_export checks it is a whole one. Here,
    not beside ExportedPolicy: the ground station's processes check their export folders at start-up, where
    importing JAX would cost seconds."""
    return path.is_dir() and (path / "model.json").exists() and (path / "nc_model.h").exists()


def verify_export(directory: Path) -> dict[str, str]:
    """Check an export folder against its manifest: every file listed is there with its sha256, and nothing else
    is. Returns name -> sha256; raises ExportError naming the first problem."""
    path = directory / MANIFEST
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ExportError(f"{directory}: no {MANIFEST} (exported by an older netcatch, or not an export): run "
                          "netcatch export again") from None
    except (OSError, ValueError) as err:
        raise ExportError(f"{path}: unreadable manifest ({err})") from None
    files = manifest.get("files") if isinstance(manifest, dict) else None
    if (not isinstance(files, dict) or manifest.get("format") != MANIFEST_FORMAT
            or not all(isinstance(k, str) and isinstance(v, str) for k, v in files.items())):
        raise ExportError(f"{path}: not a {MANIFEST_FORMAT!r} (a 'files' table of name -> sha256)")
    if any(Path(name).name != name or name in ("", ".", "..", MANIFEST) for name in files):
        raise ExportError(f"{path}: lists a name that is not a plain file name of the folder")
    for required in ("model.json", "nc_model.h"):
        if required not in files:
            raise ExportError(f"{path}: does not list {required}")
    present = {p.name for p in directory.iterdir()} - {MANIFEST}
    missing, extra = sorted(set(files) - present), sorted(present - set(files))
    if missing:
        raise ExportError(f"{directory}: {', '.join(missing)} missing (listed in its {MANIFEST}): an incomplete "
                          "export; run netcatch export again")
    if extra:
        raise ExportError(f"{directory}: holds {', '.join(extra)}, which its {MANIFEST} does not list: not one "
                          "export as written (files of another export or added later)")
    for name, digest in sorted(files.items()):
        try:
            actual = hashlib.sha256((directory / name).read_bytes()).hexdigest()
        except OSError as err:
            raise ExportError(f"{directory / name}: cannot read ({err.strerror or err})") from None
        if actual != digest:
            raise ExportError(f"{directory / name}: sha256 {actual[:16]} is not the {digest[:16]} its {MANIFEST} "
                              "lists: changed since the export (or from another export)")
    return files


def export(checkpoint_path: Path, variant: str, out: Path, p: params_mod.Params, role: str = "pursuer",
           calibration_episodes: int = 64, seed: int = 0, weight_rounding: str = "gptq", force: bool = False) -> Export:
    if variant not in VARIANTS:
        raise ExportError(f"variant {variant!r} is not one of {VARIANTS}")
    check_destination(out, force, checkpoint_path)
    actor = load_actor(checkpoint_path, role, p)
    arena = actor.source["arena"]
    # The stored set where one was recorded for this checkpoint: rollouts are not the same bits on every machine.
    obs, provenance = calibration_mod.observations(checkpoint_path, actor.source["sha256"], role, p, arena,
                                                   calibration_episodes, seed)
    selftest_obs = obs[np.linspace(0, len(obs) - 1, SELFTEST_N).astype(int)]
    if variant == "float":
        result = build_float(actor, p, selftest_obs)
    else:
        from netcatch.training import quadrotor

        low, high = quadrotor.action_low_high(p)
        model = fixed_point.quantise(list(actor.kernels), list(actor.biases), obs, low, high, weight_rounding)
        result = build_int8(actor, p, model, selftest_obs, {**provenance, "weight_rounding": weight_rounding})
    check_destination(out, force, checkpoint_path)  # again: the folder may have changed during the work
    try:
        write_folder(out, result.files)
    except OSError as err:
        raise ExportError(f"writing the export to {out} failed ({err.strerror or err}); {out} is as it was"
                          ) from None
    return result


def _read_model_json(directory: Path, variant: str) -> dict[str, typing.Any]:
    verify_export(directory)
    path = directory / "model.json"
    try:
        m = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ExportError(f"{path}: cannot read an export's model.json ({err})") from None
    if m.get("variant") != variant:
        raise ExportError(f"{path}: a {m.get('variant')!r} export, not {variant}")
    return m


def load_float(directory: Path) -> FloatActor:
    """The float actor of a float export directory, exactly the weights its C kernel holds."""
    m = _read_model_json(directory, "float")
    kernels = tuple(np.array([[float.fromhex(v) for v in row] for row in k], np.float32) for k in m["float"]["kernels"])
    biases = tuple(np.array([float.fromhex(v) for v in b], np.float32) for b in m["float"]["biases"])
    return FloatActor(kernels, biases, tuple(m["hidden"]), m["source"])


def load_int8(directory: Path) -> fixed_point.Int8Model:
    """The integer model of an int8 export directory (for the Python twin and closed-loop evaluation)."""
    q = _read_model_json(directory, "int8")["int8"]
    return fixed_point.Int8Model(
        input_m0=np.array(q["input_m0"], np.int32), input_shift=np.array(q["input_shift"], np.int32),
        weights=tuple(np.array(w, np.int8) for w in q["weights"]),
        biases=tuple(np.array(b, np.int32) for b in q["biases"]),
        m0=tuple(np.array(x, np.int32) for x in q["m0"]), shift=tuple(np.array(x, np.int32) for x in q["shift"]),
        input_zero=tuple(q["input_zero"]), output_zero=tuple(q["output_zero"]),
        tanh_table=np.array(q["tanh_table"], np.int32), command_low_q16=np.array(q["command_low_q16"], np.int32),
        command_span_q16=np.array(q["command_span_q16"], np.int64),
        command_high_q16=np.array(q["command_high_q16"], np.int32), scales=q["scales"],
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="netcatch export", description=__doc__.split("\n\n")[0],
                                     epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", type=Path, required=True, help="training checkpoint (netcatch train)")
    parser.add_argument("--variant", choices=VARIANTS, required=True)
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--role", choices=("pursuer", "evader"), default="pursuer")
    parser.add_argument("--calibration-episodes", type=int, default=64,
                        help="evaluation episodes per heuristic opponent for calibration and self-test vectors "
                             "(a stored set recorded for the checkpoint, episodes and seed is used instead of "
                             "rolling out: export/calibration.py)")
    parser.add_argument("--weight-rounding", choices=fixed_point.WEIGHT_ROUNDINGS, default="gptq",
                        help="int8 weights: gptq (error-compensating, on the calibration set; default) or nearest "
                             "(each weight on its own, as TFLite's converter)")
    parser.add_argument("--params", type=Path, default=None, help="parameter file (default: params.toml)")
    parser.add_argument("--force", action="store_true",
                        help="replace --out even when it is a folder holding files that are not an export")
    args = parser.parse_args(argv)
    if args.calibration_episodes < 1:
        parser.error("--calibration-episodes must be positive")
    try:
        check_destination(args.out, args.force, args.checkpoint)
        p = params_mod.load(args.params)
        result = export(args.checkpoint, args.variant, args.out, p, args.role, args.calibration_episodes,
                        weight_rounding=args.weight_rounding, force=args.force)
    except (params_mod.ParamsError, ExportError) as err:
        print(f"netcatch export: error: {err}", file=sys.stderr)
        return 2
    for name in sorted({*result.files, MANIFEST}):
        print(f"wrote {args.out / name}")
    print(f"{args.variant} policy {result.fingerprint}: flash {result.flash_bytes:,} bytes (constants), "
          f"RAM {result.ram_bytes:,} bytes (activations)")
    return 0

