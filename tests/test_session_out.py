"""`netcatch gs run --out`: what a session may replace. Nothing the user did not ask to delete is deleted: a
non-empty folder that is not an earlier session folder is refused (unless --force), and the repository, a folder
holding it, the home folder, / and the temporary folder are refused always; the refusal comes before anything is
built or started, names the problem and exits 1."""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from netcatch.groundstation import session_folder
from netcatch.layout import OutputPathError

REPO = Path(__file__).resolve().parents[1]


def gs_run(*args: str, cwd: Path = REPO) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "netcatch.cli", "gs", "run", "--episodes", "1", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def test_a_folder_with_the_users_files_is_refused_and_kept(tmp_path):
    target = tmp_path / "X"
    target.mkdir()
    (target / "keep.txt").write_text("x")
    r = gs_run("--out", str(target))
    assert r.returncode == 1 and "not empty and not an earlier session folder" in r.stderr and "--force" in r.stderr
    assert (target / "keep.txt").read_text() == "x"
    assert "building" not in r.stdout  # refused before any work


@pytest.mark.parametrize("out", [".", "", str(REPO), str(REPO.parent), "/", tempfile.gettempdir(), "~"])
def test_the_repository_home_root_and_tmp_are_never_a_session_folder(out):
    r = gs_run("--out", out, "--force")
    assert r.returncode == 1, r.stdout + r.stderr
    assert "--out" in r.stderr and "Traceback" not in r.stderr


def test_a_file_is_refused(tmp_path):
    target = tmp_path / "f"
    target.write_text("data")
    r = gs_run("--out", str(target))
    assert r.returncode == 1 and "is a file" in r.stderr and target.read_text() == "data"


def test_relative_out_is_relative_to_the_current_folder(tmp_path):
    assert session_folder.resolve_out("a/b") == Path.cwd().resolve() / "a" / "b"
    assert session_folder.resolve_out(session_folder.DEFAULT_OUT) == REPO / "runs" / "gs" / "latest"


def test_what_counts_as_an_earlier_session_folder(tmp_path):
    earlier = tmp_path / "s"
    (earlier / "processes").mkdir(parents=True)
    for name in ("spawns.json", "summary.json", "episode_000.csv", session_folder.SESSION_MARKER):
        (earlier / name).write_text("{}")
    assert session_folder.is_session_folder(earlier)
    session_folder.check_out(earlier, force=False)  # replaceable
    (earlier / "notes.txt").write_text("mine")
    assert not session_folder.is_session_folder(earlier)
    with pytest.raises(OutputPathError):
        session_folder.check_out(earlier, force=False)
    session_folder.check_out(earlier, force=True)


def test_publish_replaces_only_once_the_new_folder_is_complete(tmp_path):
    out, partial = tmp_path / "out", tmp_path / ".out.partial-1"
    out.mkdir()
    (out / "summary.json").write_text("old")
    partial.mkdir()
    (partial / "summary.json").write_text("new")
    session_folder.publish_folder(partial, out)
    assert (out / "summary.json").read_text() == "new" and not partial.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
