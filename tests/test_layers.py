"""The import contract: envs at the bottom, perception and worldmodel on it, policy on the world model,
pipelines on everything, and no module that imports itself back through others.

Read from the source with ``ast`` (imports inside functions count too), so a late import cannot hide
a layer violation or a circle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("envs", "perception", "worldmodel", "policy", "pipelines")
#: which packages each package may import (its own always)
ALLOWED: dict[str, set[str]] = {
    "envs": set(),
    "perception": {"envs"},
    "worldmodel": {"envs"},
    "policy": {"envs", "worldmodel"},
    "pipelines": {"envs", "perception", "worldmodel", "policy"},
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """Project modules that ``name`` imports, anywhere in its body."""
    is_package = path.name == "__init__.py"
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = name.split(".")
                anchor = anchor[: len(anchor) - node.level + (1 if is_package else 0)]
                base = ".".join([*anchor, base] if base else anchor)
            # `from pkg import mod` names a module when pkg.mod is one
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name:
                out.add(t)
    return out


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    known = set(mods)
    return {name: _imports(name, path, known) for name, path in mods.items()}


def test_every_package_is_scanned():
    graph = _graph()
    assert {m.split(".")[0] for m in graph} == set(PACKAGES)
    assert "worldmodel.daft" in graph and "pipelines.cli" in graph
    # the scanner sees imports: the policy stage uses the world model
    assert "worldmodel.base" in graph["pipelines.policy"]


@pytest.mark.parametrize("package", PACKAGES)
def test_layers(package: str):
    bad = [
        f"{m} imports {t}"
        for m, targets in _graph().items()
        if m.split(".")[0] == package
        for t in sorted(targets)
        if t.split(".")[0] not in ALLOWED[package] | {package}
    ]
    assert not bad, f"{package} may import only {sorted(ALLOWED[package])}: " + "; ".join(bad)


def test_no_import_cycles():
    graph = _graph()
    cycles: list[list[str]] = []
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                cycles.append([*stack[stack.index(t) :], t])
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not cycles, "import cycles: " + "; ".join(" → ".join(c) for c in cycles)
