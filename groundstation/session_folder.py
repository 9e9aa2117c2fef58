"""The session folder (`netcatch gs run --out`; the rules are in its --help): where it is, whether an existing folder
may be replaced, and how a finished session is put in place."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from netcatch.layout import REPO, OutputPathError

DEFAULT_OUT = "runs/gs/latest"
# What a session writes into its folder: a folder holding nothing else is an earlier session's (replaceable).
SESSION_MARKER = ".netcatch-session"

SESSION_ENTRIES = (SESSION_MARKER, "session.lcmlog", "summary.json", "report.md", "spawns.json", "processes",
                   "render", "betaflight")


def resolve_out(text: str) -> Path:
    """--out as an absolute path: relative to the current directory (the default, runs/gs/latest, to the
    repository). Refuses an empty path."""
    if not text.strip():
        raise OutputPathError("--out is empty: name the session folder")
    path = Path(text).expanduser()
    base = REPO if text == DEFAULT_OUT else Path.cwd()
    return (path if path.is_absolute() else base / path).resolve()


def is_session_folder(path: Path) -> bool:
    entries = {e.name for e in path.iterdir()}
    return bool(entries) and entries <= set(SESSION_ENTRIES) | {
        e for e in entries if e.startswith("episode_") and e.endswith(".csv")} and (
        SESSION_MARKER in entries or "spawns.json" in entries)


def check_out(out: Path, force: bool) -> None:
    """Refuse an --out whose replacement would delete what the user did not ask to delete."""
    protected = {Path("/"), Path.home().resolve(), REPO, Path(tempfile.gettempdir()).resolve(), *REPO.parents}
    if out in protected:
        raise OutputPathError(f"--out {out}: refusing to use the repository, a folder holding it, the home folder, / "
                              "or the temporary folder as a session folder (it would be replaced whole)")
    if out.exists() and not out.is_dir():
        raise OutputPathError(f"--out {out} is a file, not a folder; nothing was changed")
    if out.exists() and any(out.iterdir()) and not is_session_folder(out) and not force:
        raise OutputPathError(f"--out {out} is not empty and not an earlier session folder; nothing was changed (pass "
                              "--force to replace it whole, or name another folder)")


def publish_folder(partial: Path, out: Path) -> None:
    """Rename the finished session folder into place; a folder already at --out (checked by check_out) is moved
    aside first and deleted only once the new one is in place."""
    old = out.parent / f".{out.name}.old-{os.getpid()}"
    if out.exists():
        out.rename(old)
    partial.rename(out)
    if old.exists():
        shutil.rmtree(old)
