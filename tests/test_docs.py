"""The README and docs/ pages: every documented command parses with the real argument parser,
every repository path and link they mention exists, the cheap commands run and exit as the
page says, and every field a loader accepts is documented in docs/formats.md."""

from __future__ import annotations

import ast
import re
import shlex
from pathlib import Path

import pytest

from chua_mission.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SHELL_LANGS = {"sh", "console", "bash"}
REPO_PATH = re.compile(r"^(missions|vehicles|docs|tests|benchmarks|src|\.ci)/[\w./-]*$")
OUTPUT_OPTIONS = {"--json", "--save", "--figures", "--log-dir", "--fleet-out", "--profile-out"}
PLACEHOLDER = re.compile(r"^[A-Z][A-Z0-9_.]*$")  # MISSION, FLEET, PROFILE, PATH.npz ...


def blocks(page: Path) -> list[tuple[str, list[str]]]:
    """Fenced code blocks of a page: (language, lines)."""
    out, lang, body = [], None, []
    for line in page.read_text().splitlines():
        stripped = line.strip()
        if stripped.startswith("```"):
            if lang is None:
                lang, body = stripped[3:].strip() or "text", []
            else:
                out.append((lang, body))
                lang = None
            continue
        if lang is not None:
            body.append(line.strip())
    assert lang is None, f"{page.name}: unclosed code fence"
    return out


def shell_lines(lang: str, body: list[str]) -> list[str]:
    """Logical command lines: continuations joined, prompts and comments dropped."""
    lines, cur = [], ""
    for raw in body:
        if lang == "console":
            if not raw.startswith("$ ") and not cur:
                continue  # output
            raw = raw[2:] if raw.startswith("$ ") else raw
        if raw.endswith("\\"):
            cur += raw[:-1] + " "
            continue
        cur += raw
        if cur.strip() and not cur.strip().startswith("#"):
            lines.append(cur.strip())
        cur = ""
    return lines


def commands(page: Path) -> list[list[str]]:
    """Every documented `chua-mission ...` invocation of a page, as argv after the program."""
    out = []
    for lang, body in blocks(page):
        if lang not in SHELL_LANGS:
            continue
        for line in shell_lines(lang, body):
            for part in re.split(r"&&|;|\|\|", line):
                try:
                    words = shlex.split(part, comments=True)
                except ValueError:
                    continue
                while words and re.match(r"^[A-Z_]+=", words[0]):
                    words = words[1:]  # VAR=value prefixes
                if words and words[0].rsplit("/", 1)[-1] == "chua-mission":
                    out.append(words[1:])
    return out


def all_commands() -> list[tuple[str, list[str]]]:
    return [(p.name, argv) for p in PAGES for argv in commands(p)]


def test_the_pages_document_commands_at_all():
    found = {name for name, _ in all_commands()}
    assert {"README.md", "fly.md", "flying-sitl.md", "first-flight.md", "paper.md",
            "check.md", "emulator.md"} <= found
    assert (ROOT / "README.md").stat().st_size <= 12 * 1024


@pytest.mark.parametrize("page, argv", all_commands(), ids=lambda x: x if isinstance(x, str)
                         else " ".join(x)[:60])
def test_documented_command_parses_and_its_files_exist(page, argv):
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        pytest.fail(f"{page}: `chua-mission {' '.join(argv)}` does not parse (exit {exc.code})")
    assert getattr(args, "func", None) or "--version" in argv or "--help" in argv
    # files a command of the same page writes (`sitl start --fleet-out F`, then `fly --fleet F`)
    made = {a[j + 1] for pg, a in all_commands() if pg == page
            for j in range(len(a) - 1) if a[j] in OUTPUT_OPTIONS}
    for i, word in enumerate(argv):
        if i and argv[i - 1] in OUTPUT_OPTIONS or PLACEHOLDER.match(word) or word in made:
            continue
        if word.startswith("~/"):  # the user's own builds (PX4, ArduPilot)
            continue
        if REPO_PATH.match(word) or word.endswith(".toml"):
            assert (ROOT / word).exists(), f"{page}: `{word}` does not exist"


def test_repository_paths_and_links_in_the_pages_exist():
    missing = []
    for page in PAGES:
        text = page.read_text()
        for m in re.finditer(r"`((?:missions|vehicles|docs|tests|benchmarks|\.ci)/[^`\s]*)`",
                             text):
            path = m.group(1).split("::")[0].rstrip(".,")
            if "<" not in path and "*" not in path and not (ROOT / path).exists():
                missing.append(f"{page.name}: {path}")
        for m in re.finditer(r"\]\(([^)#\s]+)(#[^)]*)?\)", text):
            target = m.group(1)
            if "://" not in target and not (page.parent / target).exists():
                missing.append(f"{page.name}: link {target}")
    assert not missing, "\n".join(missing)


def cheap(argv: list[str]) -> bool:
    """check runs take seconds; simulate/emulate/fly/demo are parsed only."""
    return bool(argv) and argv[0] == "check" and not any(PLACEHOLDER.match(w) for w in argv)


def expected_exit(page: Path, argv: list[str]) -> int | None:
    """`# exit N` written after the command on its page, if any."""
    for line in page.read_text().splitlines():
        if "chua-mission " + " ".join(argv[:3]) in " ".join(line.split()):
            m = re.search(r"#\s*exit (\d)", line)
            if m:
                return int(m.group(1))
    return None


CHEAP = sorted({tuple(a): p.name for p in reversed(PAGES) for a in commands(p)
                if cheap(a)}.items())
CHEAP = [(page, argv) for argv, page in CHEAP]  # each distinct command once


@pytest.mark.parametrize("page, argv", CHEAP, ids=lambda x: x if isinstance(x, str)
                         else " ".join(x)[:60])
def test_cheap_documented_commands_run(page, argv, tmp_path, capsys):
    argv = list(argv)
    for i in range(1, len(argv)):
        if argv[i - 1] in OUTPUT_OPTIONS and argv[i] != "-":
            argv[i] = str(tmp_path / Path(argv[i]).name)
    rc = main(argv + ["--progress", "off"] if argv[0] == "check" else argv)
    out = capsys.readouterr()
    assert rc in (0, 1), out.err
    want = expected_exit(next(p for p in PAGES if p.name == page), list(argv))
    if want is not None:
        assert rc == want, out.out[-2000:]


# ------------------------------------------------------------------ formats.md coverage
LOADERS = ["mission.py", "fleet.py", "profiles.py", "flight/world.py", "emulator/config.py"]
READERS = {"float", "int", "str", "floats", "bool", "table", "tables", "raw", "has"}


def accepted_keys() -> set[str]:
    """Every key the file loaders read or allow (AST: Table reads and key sets)."""
    keys: set[str] = set()
    for rel in LOADERS:
        tree = ast.parse((ROOT / "src" / "chua_mission" / rel).read_text())
        for node in ast.walk(tree):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr in READERS and node.args
                    and isinstance(node.args[0], ast.Constant)
                    and isinstance(node.args[0].value, str)):
                keys.add(node.args[0].value)
            if isinstance(node, ast.Set):
                keys |= {e.value for e in node.elts if isinstance(e, ast.Constant)
                         and isinstance(e.value, str)}
    from chua_mission.flight.world import FlightSettings

    keys |= set(FlightSettings.__dataclass_fields__)
    return keys


def documented(text: str, key: str) -> bool:
    return re.search(r"`[^`\n]*(?<![\w])" + re.escape(key) + r"(?![\w])[^`\n]*`", text) is not None


def test_every_field_the_loaders_accept_is_in_formats_md():
    text = (ROOT / "docs" / "formats.md").read_text()
    keys = accepted_keys()
    assert {"k_c", "port_offset", "initial_position_ned", "velocity_loop_gain",
            "rate_timeout_s", "origin"} <= keys  # the scan sees every loader
    missing = sorted(k for k in keys if not documented(text, k))
    assert not missing, f"docs/formats.md does not document: {missing}"


def test_every_log_column_and_summary_key_is_in_formats_md(tmp_path, capsys):
    import json

    from chua_mission.flight.log import TRAJECTORY_COLUMNS

    text = (ROOT / "docs" / "formats.md").read_text()
    main(["demo", str(ROOT / "tests" / "flight" / "small.toml"), "--duration", "1",
          "--log-dir", str(tmp_path / "log")])
    capsys.readouterr()
    summary = json.loads((tmp_path / "log" / "summary.json").read_text())
    keys = set(TRAJECTORY_COLUMNS) | set(summary) | {f.name for f in (tmp_path / "log").iterdir()}
    missing = sorted(k for k in keys if not documented(text, k))
    assert not missing, f"docs/formats.md does not document: {missing}"


def test_the_scanners_catch_what_they_should(tmp_path):
    page = tmp_path / "p.md"
    page.write_text("```sh\nchua-mission check missions/nope.toml --vehicle x  # exit 1\n"
                    "FOO=1 .venv/bin/chua-mission fly M --fleet F \\\n  --lockstep\n```\n"
                    "```console\n$ chua-mission emulate --count 3\nvehicle 1: sysid 1\n```\n")
    assert commands(page) == [["check", "missions/nope.toml", "--vehicle", "x"],
                              ["fly", "M", "--fleet", "F", "--lockstep"],
                              ["emulate", "--count", "3"]]
    assert documented("`limits.xy_vel_max`", "xy_vel_max")
    assert not documented("`xy_vel_max_x`", "xy_vel_max")
