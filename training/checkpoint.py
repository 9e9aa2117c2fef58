"""Checkpoint files: the whole PPO TrainState plus metadata, written atomically, checked on load.

Layout: one text line `NETCATCH-CHECKPOINT 1`, one JSON line (format, sha256 and length of the
payload, metadata: config, arena, git commit, jax version, iteration, environment steps), then the
msgpack payload (flax.serialization state dict). Loading checks each part and names what is wrong:
not a checkpoint, truncated, corrupted (hash), or a different configuration (tree or shapes).
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import typing
from pathlib import Path

import jax
import numpy as np
from flax import serialization

from netcatch.layout import write_atomic

MAGIC = b"NETCATCH-CHECKPOINT 1\n"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message names the file and the problem."""


def git_commit(repo: Path | None = None) -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                             cwd=repo or Path(__file__).resolve().parents[1])
        return out.stdout.strip() if out.returncode == 0 else "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def save(path: Path, tree: typing.Any, meta: dict[str, typing.Any]) -> None:
    """Write atomically (temporary file in the same folder, fsync, rename)."""
    state = serialization.to_state_dict(jax.device_get(tree))
    payload = serialization.msgpack_serialize(state)
    header = {"format": 1, "sha256": hashlib.sha256(payload).hexdigest(), "payload_bytes": len(payload),
              "meta": meta}
    write_atomic(path, MAGIC + json.dumps(header, sort_keys=True).encode() + b"\n" + payload, durable=True)


def copy(source: Path, path: Path) -> dict[str, typing.Any]:
    """Copy a checkpoint byte for byte, atomically, after checking it as `read` does; returns its metadata."""
    meta, _ = read(source)
    write_atomic(path, Path(source).read_bytes(), durable=True)
    return meta


def read(path: Path) -> tuple[dict[str, typing.Any], dict[str, typing.Any]]:
    """(metadata, raw state dict) after checking magic, length and hash."""
    try:
        data = Path(path).read_bytes()
    except OSError as err:
        raise CheckpointError(f"{path}: cannot read: {err.strerror}") from None
    if not data.startswith(MAGIC):
        raise CheckpointError(f"{path}: not a netcatch checkpoint (bad magic line)")
    rest = data[len(MAGIC):]
    line_end = rest.find(b"\n")
    if line_end < 0:
        raise CheckpointError(f"{path}: truncated (no header line)")
    try:
        header = json.loads(rest[:line_end])
    except json.JSONDecodeError:
        raise CheckpointError(f"{path}: corrupted header") from None
    payload = rest[line_end + 1:]
    if header.get("format") != 1:
        raise CheckpointError(f"{path}: unsupported checkpoint format {header.get('format')!r}")
    if len(payload) != header["payload_bytes"]:
        raise CheckpointError(f"{path}: truncated: payload has {len(payload)} of {header['payload_bytes']} bytes")
    if hashlib.sha256(payload).hexdigest() != header["sha256"]:
        raise CheckpointError(f"{path}: corrupted: payload hash does not match its header")
    try:
        state = serialization.msgpack_restore(payload)
    except Exception as err:  # msgpack raises several unrelated types on bad input
        raise CheckpointError(f"{path}: corrupted payload ({type(err).__name__})") from None
    return header["meta"], state


def restore(path: Path, template: typing.Any) -> tuple[dict[str, typing.Any], typing.Any]:
    """(metadata, tree shaped like `template`); a mismatched tree or shape is named."""
    meta, state = read(path)
    expected = serialization.to_state_dict(jax.device_get(template))
    _compare(path, expected, state, "")
    return meta, serialization.from_state_dict(template, state)


def _compare(path: Path, expected: typing.Any, got: typing.Any, where: str) -> None:
    if isinstance(expected, dict) and isinstance(got, dict):
        for k, v in expected.items():  # an optional part this configuration leaves empty (None)
            if v is None and k not in got:
                got[k] = None
    if isinstance(expected, dict):
        if not isinstance(got, dict) or set(expected) != set(got):
            missing = sorted(set(expected) - set(got or {}))
            extra = sorted(set(got or {}) - set(expected)) if isinstance(got, dict) else []
            raise CheckpointError(f"{path}: does not match this configuration at '{where or '/'}' "
                                  f"(missing {missing}, unexpected {extra})")
        for k in expected:
            _compare(path, expected[k], got[k], f"{where}/{k}")
        return
    exp_shape, got_shape = np.shape(expected), np.shape(got)
    if exp_shape != got_shape:
        raise CheckpointError(f"{path}: does not match this configuration: '{where}' has shape {got_shape}, "
                              f"expected {exp_shape}")
