"""The layers import downward only (docs/architecture.md, 'Layers import downward
only'), the rooms of ``flight/`` too (each room's ``__init__.py`` says what it may import), and
no module imports itself round a cycle: read every module's imports (AST, no import)."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "src" / "chua_mission"

# package -> packages of the project it must never import
FORBIDDEN = {
    "model": {"mavlink", "emulator", "flight", "check", "report", "cli", "demo"},
    "mavlink": {"emulator", "flight", "check", "report", "cli", "demo"},
    "check": {"emulator", "flight", "report", "cli", "demo"},
    "emulator": {"flight", "check", "report", "cli", "demo"},
    "flight": {"emulator", "report", "cli", "demo"},
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        for name in names:
            parts = name.split(".")
            if parts[0] == "chua_mission" and len(parts) > 1:
                out.add(parts[1])
    return out


# room of flight/ -> rooms (or modules) of flight/ it must never import
ROOMS = ("vehicle", "control", "swarm", "ground", "onboard")
FLIGHT_FORBIDDEN = {
    "settings": set(ROOMS),
    "log": set(ROOMS),
    "collector": set(ROOMS),
    "vehicle": {"log", "control", "swarm", "ground", "onboard"},
    "control": {"swarm", "ground", "onboard"},
    "swarm": {"ground", "onboard"},
    "ground": {"onboard"},
    "onboard": {"ground"},
}


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_layer_imports_point_downward(layer: str) -> None:
    bad = []
    for path in sorted((PKG / layer).rglob("*.py")):
        hit = _imports(path) & FORBIDDEN[layer]
        if hit:
            bad.append(f"{path.relative_to(PKG)} imports {sorted(hit)}")
    assert not bad, "\n".join(bad)


def _modules(root: Path, package: str) -> dict[str, Path]:
    """Dotted module name -> file, for every module under ``root`` (the package ``package``)."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = [package, *path.relative_to(root).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _imported(name: str, path: Path) -> set[str]:
    """Every module ``path`` (the module ``name``) names in an import, at any depth (inside a
    function or ``if TYPE_CHECKING`` too): ``from a.b import c`` names ``a.b`` and ``a.b.c``."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(up + ([node.module] if node.module else []))
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


def import_graph(root: Path, package: str) -> dict[str, set[str]]:
    """Module -> the modules of the same package it imports."""
    mods = _modules(root, package)
    return {m: {n for n in _imported(m, p) if n in mods and n != m} for m, p in mods.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The import cycles of ``graph``: its strongly connected parts of more than one module
    (Tarjan's algorithm, iterative), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found = []
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on.add(start)
        while work:
            v, nxt = work[-1]
            w = next(nxt, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                part = []
                while True:
                    w = stack.pop()
                    on.discard(w)
                    part.append(w)
                    if w == v:
                        break
                if len(part) > 1:
                    found.append(sorted(part))
    return sorted(found)


@functools.cache
def package_graph() -> dict[str, set[str]]:
    """The import graph of the whole package (read once)."""
    return import_graph(PKG, "chua_mission")


def _room(module: str) -> str | None:
    parts = module.split(".")
    return parts[2] if len(parts) > 2 and parts[1] == "flight" else None


@pytest.mark.parametrize("room", sorted(FLIGHT_FORBIDDEN))
def test_flight_rooms_import_downward(room: str) -> None:
    graph = package_graph()
    bad = [f"{m} imports {n}" for m in sorted(graph) if _room(m) == room
           for n in sorted(graph[m]) if _room(n) in FLIGHT_FORBIDDEN[room]]
    assert not bad, "\n".join(bad)


def test_no_import_cycle_in_flight() -> None:
    found = [c for c in cycles(package_graph())
             if any(_room(m) is not None for m in c)]
    assert not found, "\n".join(" <-> ".join(c) for c in found)


def test_no_import_cycle_in_the_package() -> None:
    found = cycles(package_graph())
    assert not found, "\n".join(" <-> ".join(c) for c in found)


def test_the_cycle_finder_sees_a_cycle(tmp_path: Path) -> None:
    pkg = tmp_path / "p"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from p.sub import b\n")
    (pkg / "sub" / "b.py").write_text("def f():\n    from ..c import x\n")
    (pkg / "c.py").write_text("import p.a\n")
    (pkg / "d.py").write_text("from p import a\n")
    assert cycles(import_graph(pkg, "p")) == [["p.a", "p.c", "p.sub.b"]]


def test_the_checker_sees_a_forbidden_import(tmp_path: Path) -> None:
    f = tmp_path / "x.py"
    f.write_text("from chua_mission.emulator.fleet import Fleet\nimport chua_mission.cli\n")
    assert _imports(f) == {"emulator", "cli"}


# the house's sizes (docs/architecture.md, 'Layout'): a file a reader can hold, a function that
# fits a screen; the model's two integrators are one loop each over the paper's equations
MAX_FILE_LINES = 450
MAX_FUNCTION_LINES = 60
LONG_FUNCTIONS_ALLOWED = {("model/simulation.py", "simulate"),
                          ("model/sampled.py", "simulate_sampled")}


def _too_long(root: Path) -> tuple[list[str], list[str]]:
    files, functions = [], []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        text = path.read_text()
        if text.count("\n") > MAX_FILE_LINES:
            files.append(f"{rel}: {text.count(chr(10))} lines")
        for node in ast.walk(ast.parse(text, filename=str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES and (rel, node.name) not in LONG_FUNCTIONS_ALLOWED:
                    functions.append(f"{rel}:{node.lineno} {node.name}: {n} lines")
    return files, functions


def test_no_file_or_function_is_longer_than_the_house_allows() -> None:
    files, functions = _too_long(PKG)
    assert not files, "\n".join(files)
    assert not functions, "\n".join(functions)


def test_the_size_check_sees_a_long_function(tmp_path: Path) -> None:
    body = "".join(f"    x{i} = {i}\n" for i in range(MAX_FUNCTION_LINES))
    (tmp_path / "m.py").write_text("def f():\n" + body)
    assert _too_long(tmp_path) == ([], [f"m.py:1 f: {MAX_FUNCTION_LINES + 1} lines"])
