"""The package's layout stays as the README's "The pieces" draws it: imports point down (no import
circle, counting imports inside functions too), the learned agent and the shield sit below both
their users (the policies and training), and no module or function grows past the size a reader
can hold."""

import ast
from pathlib import Path

import pytest

import lrcam

SRC = Path(lrcam.__file__).resolve().parent
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 90


def _modules() -> dict[str, Path]:
    out = {}
    for p in SRC.rglob("*.py"):
        parts = ["lrcam", *p.relative_to(SRC).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(name: str, path: Path, mods: dict[str, Path]) -> set[str]:
    """The lrcam modules ``name`` imports anywhere in its file (a package's own submodules and
    its parent package excluded: importing a sibling runs the parent, not a circle of ideas)."""
    pkg = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        for n in names:
            while n and n not in mods:
                n = n.rpartition(".")[0]
            if n and n != name and not name.startswith(n + ".") and n != pkg:
                found.add(n)
    return found


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    state: dict[str, int] = {}  # 1 = on the current path, 2 = done
    path: list[str] = []
    cycles = []

    def visit(u: str) -> None:
        state[u] = 1
        path.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == 1:
                cycles.append(path[path.index(v):] + [v])
            elif v not in state:
                visit(v)
        path.pop()
        state[u] = 2

    for u in sorted(graph):
        if u not in state:
            visit(u)
    return cycles


def test_no_import_circle_anywhere():
    mods = _modules()
    graph = {m: _imports(m, p, mods) for m, p in mods.items()}
    assert "lrcam.learned.agent" in graph
    assert _cycles(graph) == []


def test_the_circle_finder_finds_a_circle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == [["a", "b", "c", "a"]]


@pytest.mark.parametrize("package", ["lrcam.learned", "lrcam.shield"])
def test_the_learned_agent_and_the_shield_import_neither_policies_nor_training(package):
    mods = _modules()
    assert any(m.startswith(package + ".") for m in mods)
    for m, p in mods.items():
        if m.startswith(package):
            bad = {i for i in _imports(m, p, mods)
                   if i.startswith(("lrcam.policies", "lrcam.training", "lrcam.cli",
                                    "lrcam.policy_options"))}
            assert not bad, f"{m} imports {sorted(bad)}"


def test_modules_and_functions_stay_small():
    too_big = []
    for p in SRC.rglob("*.py"):
        text = p.read_text()
        if len(text.splitlines()) > MAX_MODULE_LINES:
            too_big.append(f"{p.relative_to(SRC)}: {len(text.splitlines())} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    too_big.append(f"{p.relative_to(SRC)}:{node.name}: {n} lines")
    assert too_big == []
