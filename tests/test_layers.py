"""The layers import downward only (docs/architecture.md, 'Layers import downward
only'): read every module's imports (AST, no import)."""

from __future__ import annotations

import ast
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


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_layer_imports_point_downward(layer: str) -> None:
    bad = []
    for path in sorted((PKG / layer).rglob("*.py")):
        hit = _imports(path) & FORBIDDEN[layer]
        if hit:
            bad.append(f"{path.relative_to(PKG)} imports {sorted(hit)}")
    assert not bad, "\n".join(bad)


def test_the_checker_sees_a_forbidden_import(tmp_path: Path) -> None:
    f = tmp_path / "x.py"
    f.write_text("from chua_mission.emulator.fleet import Fleet\nimport chua_mission.cli\n")
    assert _imports(f) == {"emulator", "cli"}
