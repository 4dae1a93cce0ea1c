"""Comments, docstrings, docs and printed notes cite only what the repository holds.

The rule (docs/architecture.md, 'Design rules'): a reader of this repository must be able to
open whatever the text points to. So no design document kept elsewhere, no issue or pull
request numbers, no outside URLs, and every module (``chua_mission.a.b``) or file path
(``flight/log.py``, ``docs/fly.md``) cited exists here. Naming a standard or a program the code
speaks to (MAVLink's Mission Protocol, PX4, mavlink-router) is not a citation and is allowed.
A URL is allowed only where it is a user's own input: the fleet-file test's bad connection
string ``http://x``.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "src" / "chua_mission"
SUFFIXES = {".py", ".md", ".toml", ".xml", ".txt", ".cfg", ".sh", ""}

# written split so that this file does not match itself
DESIGN = re.compile("DESIGN" + r"(\.md| rule)")
ISSUE = re.compile(r"\b(issues?|PR|pull request)\s+#?\d+|#\d{3,}\b|\bthe issue\b", re.IGNORECASE)
URL = re.compile(r"(https?://|\bgithub\.com/)[^\s\"'`)>]+")
ALLOWED_URLS = {"http://x"}  # tests/flight/test_fleet.py: a user's bad connection string
MODULE = re.compile(r"\bchua_mission(?:\.\w+)+")
PATH = re.compile(r"(?<![\w./~<*-])((?:[\w-]+/)+[\w-]+\.(?:py|md|toml|xml|csv))\b")
PLACEHOLDERS = {"x", "a", "b", "nope", "module", "file"}
GENERATED = {"chua_mission.mavlink._chua_generated"}  # built from the dialect XML at import
COLOURS = re.compile(r"color: #\d{3}\b")  # CSS colours in the review page


def _files() -> list[Path]:
    out = [ROOT / "README.md", ROOT / "pyproject.toml"]
    for top in ("src", "tests", "docs", "missions", "benchmarks", "scripts", "vehicles"):
        for p in sorted((ROOT / top).rglob("*")):
            if p.is_file() and p.suffix in SUFFIXES and "__pycache__" not in p.parts \
                    and ".egg-info" not in str(p):
                out.append(p)
    return out


FILES = _files()
SELF = Path(__file__).resolve()


def _rel(p: Path) -> str:
    return str(p.relative_to(ROOT))


@pytest.mark.parametrize("pattern", [DESIGN, ISSUE, URL], ids=["design", "issue", "url"])
def test_no_citation_of_what_the_repository_does_not_hold(pattern: re.Pattern) -> None:
    bad = []
    for p in FILES:
        if p == SELF:
            continue
        for n, line in enumerate(p.read_text(errors="replace").splitlines(), 1):
            line = COLOURS.sub("", line)
            for m in pattern.finditer(line):
                if pattern is URL and m.group(0) in ALLOWED_URLS:
                    continue
                bad.append(f"{_rel(p)}:{n}: {m.group(0)}")
    assert not bad, "\n".join(bad)


def _defines(module: Path, name: str) -> bool:
    tree = ast.parse(module.read_text())
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            if node.name == name:
                return True
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if any(isinstance(t, ast.Name) and t.id == name for t in targets):
                return True
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            if any((a.asname or a.name.split(".")[0]) == name for a in node.names):
                return True
    return False


def module_exists(dotted: str) -> bool:
    """``chua_mission.a.b.C``: a package or module path, then at most one name it defines."""
    here = PKG
    for part in dotted.split(".")[1:]:
        if (here / f"{part}.py").is_file():
            here = here / f"{part}.py"
        elif (here / part / "__init__.py").is_file():
            here = here / part
        elif here.is_dir():
            return (here / "__init__.py").is_file() and _defines(here / "__init__.py", part)
        else:
            return _defines(here, part)
    return True


def path_exists(cited: str, where: Path) -> bool:
    """A path relative to the repository, the package, one of its packages or the citing file;
    a placeholder for the user's own file (``missions/x.toml``, ``vehicles/my-px4.toml``) is
    not a citation."""
    parts = Path(cited).with_suffix("").parts
    if any(part in PLACEHOLDERS or part.startswith("my-") for part in parts):
        return True
    bases = [ROOT, ROOT / "src", PKG, where.parent, *[d for d in PKG.iterdir() if d.is_dir()]]
    return any((b / cited).exists() for b in bases)


def test_cited_modules_and_paths_exist() -> None:
    bad = []
    for p in FILES:
        for n, line in enumerate(p.read_text(errors="replace").splitlines(), 1):
            for m in MODULE.finditer(line):
                if p == SELF or m.group(0) in GENERATED:
                    continue
                if not module_exists(m.group(0).rstrip(".")):
                    bad.append(f"{_rel(p)}:{n}: {m.group(0)}")
            for m in PATH.finditer(line):
                if p == SELF:
                    continue
                if not path_exists(m.group(1), p):
                    bad.append(f"{_rel(p)}:{n}: {m.group(1)}")
    assert not bad, "\n".join(bad)


def test_the_checks_see_what_they_forbid(tmp_path: Path) -> None:
    assert DESIGN.search("(" + "DESIGN rule 4)") and DESIGN.search("see " + "DESIGN.md")
    assert ISSUE.search("(issue 11, item 2)") and ISSUE.search("PX4 PR #14808")
    assert ISSUE.search("the issue's tolerances") and URL.search("(github.com/a/b, built)")
    assert ISSUE.search("PX4 issue 18033") and not ISSUE.search(COLOURS.sub("", "color: #222;"))
    assert URL.search("Spec: https://example.org/page.html").group(0) not in ALLOWED_URLS
    assert not module_exists("chua_mission.model.reference.Reference")
    assert not module_exists("chua_mission.flight.control.agents.NoSuchAgent")
    assert module_exists("chua_mission.mavlink.dialect.pack_message")
    assert module_exists("chua_mission.flight.control.reference.ReferenceGenerator")
    assert not path_exists("notes/check-readme.md", tmp_path / "x.py")
    assert path_exists("flight/log.py", tmp_path / "x.py")
    assert path_exists("docs/fly.md", tmp_path / "x.py")
