"""Where things live and how outputs are written: the repository root, atomic writes, and the checks that refuse an
output path before any work is done. JAX-free and dependency-free, so every layer (training, export, sim_c,
groundstation, the CLI) may import it.

Every output file is written to a temporary sibling and renamed (`write_atomic`, `atomic_path`): a reader, or a run
that is killed half-way, never sees half a file, and an existing file is only ever replaced whole.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import typing
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BUILD = REPO / "build"  # everything make generates (ignored by git)


def shipped_export_folder(arena: str, name: str) -> str:
    """The build/export (and build/firmware) folder of a shipped policy's export: `float`, `int8` or `evader_float`
    for the small arena (policies/small.ckpt), the same with `large_` before it for the large one (the Makefile's
    names)."""
    return name if arena == "small" else f"{arena}_{name}"


def export_dir(name: str) -> Path:
    """build/export/NAME: an export folder make writes (shipped_export_folder's names)."""
    return BUILD / "export" / name


def firmware_dir(export_name: str, target: str) -> Path:
    """build/firmware/EXPORT/TARGET: the firmware builds of an export (targets host, host-reference,
    host-sanitize, m4f, m3)."""
    return BUILD / "firmware" / export_name / target


@contextlib.contextmanager
def atomic_path(path: Path) -> typing.Iterator[Path]:
    """A temporary sibling of `path` (mode 0644, same suffix) for a writer that wants a file name (e.g. matplotlib's
    savefig); renamed onto `path` when the block ends without an exception, removed otherwise."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=f"{path.suffix}.tmp")
    os.fchmod(fd, 0o644)  # mkstemp creates 0600; these are ordinary output files
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)


def write_atomic(path: Path, data: str | bytes, durable: bool = False) -> None:
    """Write `data` (text as UTF-8) via a temporary sibling and a rename, so readers never see half a file;
    `durable`: fsync before the rename (checkpoints: the file survives a power cut once it is there)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data.encode("utf-8") if isinstance(data, str) else data)
        if durable:
            fh.flush()
            os.fsync(fh.fileno())


class OutputPathError(ValueError):
    """An output path that cannot be written; the message names the path and the problem."""


def nearest_existing(path: Path) -> Path:
    """`path` itself, or the closest folder above it that exists (what a later mkdir -p would start from)."""
    path = Path(os.path.abspath(path))
    while not os.path.lexists(path) and path != path.parent:
        path = path.parent
    return path


def check_writable_folder(folder: Path, path: Path, flag: str) -> None:
    """Refuse `path` unless `folder` (its parent, created if missing) can hold new files: every existing part of it
    must be a folder we may write in."""
    try:
        existing = nearest_existing(folder)
        if not existing.is_dir():
            raise OutputPathError(f"{flag} {path}: {existing} is a file, not a folder")
    except OSError as err:
        raise OutputPathError(f"{flag} {path}: cannot reach {err.filename or folder} ({err.strerror or err})"
                              ) from None
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputPathError(f"{flag} {path}: cannot write in {existing} (no write permission, or a read-only "
                              "file system)")


def check_output_file(path: Path, flag: str = "--out") -> None:
    """Refuse, before any work is done, an output file that cannot be written (atomically, by a temporary sibling and
    a rename): a folder, something other than a regular file (a device, a pipe), or a place we may not write in.
    An existing regular file is replaced, as the user asked."""
    try:
        if path.is_dir():
            raise OutputPathError(f"{flag} {path}: is a folder; give the name of a file to write")
        if os.path.lexists(path) and not path.is_file():
            raise OutputPathError(f"{flag} {path}: exists and is not a regular file (it is left alone)")
    except OSError as err:
        raise OutputPathError(f"{flag} {path}: cannot reach it ({err.strerror or err})") from None
    check_writable_folder(path.parent, path, flag)
