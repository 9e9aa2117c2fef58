"""The import graph of netcatch's Python packages, read from the source (every import statement, function-local
ones included, since they run as soon as that function does): no cycle, and training/ never imports export/
(export/ builds on training/; netcatch/policy_specs.py, above both, reads all three kinds of policy)."""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def modules() -> dict[str, Path]:
    """Module name -> file, for every package pyproject.toml installs (its folder: package-dir's longest prefix)."""
    setup = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = setup["package-dir"]
    found = {}
    for package in setup["packages"]:
        prefix = max((p for p in folders if package == p or package.startswith(p + ".")), key=len)
        folder = Path(folders[prefix], *package[len(prefix):].split(".")[1:])
        for path in (REPO / folder).glob("*.py"):
            found[package if path.stem == "__init__" else f"{package}.{path.stem}"] = path
    assert len(found) > 50, "the packages were not found"
    return found


def imports(name: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The netcatch modules `name` imports (a package import counts as its __init__)."""
    package = name if path.stem == "__init__" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join([*parts, base] if base else parts)
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in known else base for alias in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != name:
                out.add(target)
    return out


def graph() -> dict[str, set[str]]:
    known = modules()
    return {name: imports(name, path, known) for name, path in known.items()}


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the directed graph (its modules in order, the first repeated at the end), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(edges[node]):
            if state.get(nxt) == 1:
                return [*path[path.index(nxt):], nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(edges):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_finder_finds_a_cycle_where_there_is_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set(), "d": {"a", "c"}}) is None


def test_the_graph_sees_function_local_and_package_imports():
    edges = graph()
    assert "netcatch.training.train" in edges["netcatch.cli"]  # a function-local import in main()
    assert "netcatch.training.quadrotor" in edges["netcatch.training.task"]
    assert "netcatch.params" in edges["netcatch.training.evaluate"]  # `from netcatch import params as ...`


def test_the_python_packages_import_each_other_without_a_cycle():
    cycle = find_cycle(graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_training_never_imports_export():
    edges = graph()
    upward = {(m, t) for m, ts in edges.items() if m.startswith("netcatch.training.") for t in ts
              if t.startswith("netcatch.export") or t == "netcatch.policy_specs"}
    assert not upward, sorted(upward)
