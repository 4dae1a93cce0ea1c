"""The README and docs/ pages: every documented command parses with the real argument parser,
every repository path and link they mention exists, the cheap commands run and exit as the
page says, and every field a loader accepts is documented in docs/formats.md."""

from __future__ import annotations

import argparse
import ast
import functools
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


# paths the pages name that are not the repository's: inside a flight log directory
# (docs/formats.md, "Flight logs") and inside the installed pymavlink
NOT_REPO = ("links/", "dialects/")
PLACEHOLDER = re.compile(r"[A-Z][A-Z_]*/")  # LOGDIR/ideal.npz: a folder the reader names
PATHLIKE = re.compile(r"[\w.-]+(?:/[\w.-]+)+/?")  # a/b, a/b.py, a/b/ (no spaces, no <...>)


def repo_file(word: str) -> Path | None:
    """The file a page's ``word`` names: repository-relative, or relative to src/ or to the
    package (``flight/settings.py``); ``module/file.Name`` names ``Name`` in module/file.py."""
    for base in (ROOT, ROOT / "src", ROOT / "src" / "chua_mission"):
        if (base / word).exists():
            return base / word
        stem, _, name = word.rpartition(".")
        f = base / (stem + ".py")
        if stem and f.is_file() and re.search(rf"^(class|def) {re.escape(name)}\b",
                                              f.read_text(), re.M):
            return f
    return None


def test_repository_paths_and_links_in_the_pages_exist():
    missing = []
    for page in PAGES:
        text = page.read_text()
        for m in re.finditer(r"`([^`\n]+)`", text):
            path, _, test = m.group(1).partition("::")
            path = path.rstrip(".,:")
            if not PATHLIKE.fullmatch(path) or path.startswith(NOT_REPO) or \
                    PLACEHOLDER.match(path) or path.startswith("../"):  # beside the clone
                continue
            f = repo_file(path)
            if f is None:
                missing.append(f"{page.name}: {path}")
            elif test and not re.search(rf"def {re.escape(test.split('[')[0])}\b",
                                        f.read_text()):
                missing.append(f"{page.name}: {path}::{test}")
        for m in re.finditer(r"\]\(([^)#\s]+)(#[^)]*)?\)", text):
            target = m.group(1)
            if "://" not in target and not (page.parent / target).exists():
                missing.append(f"{page.name}: link {target}")
    assert not missing, "\n".join(missing)


@functools.cache
def parsers() -> dict[str, argparse.ArgumentParser]:
    """Every (sub)command's parser by its words: ``fly``, ``sitl start``, ..."""
    out = {}

    def walk(words: str, p: argparse.ArgumentParser) -> None:
        out[words] = p
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sp in a.choices.items():
                    walk(f"{words} {name}".strip(), sp)

    walk("", build_parser())
    return out


def options(p: argparse.ArgumentParser) -> set[str]:
    return {o for a in p._actions for o in a.option_strings}


def named_options(words: list[str]) -> tuple[str, list[str]] | None:
    """(command words, the ``--options`` written) of a ``chua-mission ...`` or a bare
    ``fly --x`` text, or None when it is no chua-mission command."""
    if any(w.rsplit("/", 1)[-1] == "chua-mission" for w in words):
        words = words[[w.rsplit("/", 1)[-1] for w in words].index("chua-mission") + 1:]
    cmds = parsers()
    cmd = ""
    for w in words:
        if f"{cmd} {w}".strip() not in cmds:
            break
        cmd = f"{cmd} {w}".strip()
    if not cmd and not (words and words[0].startswith("--")):
        return None
    return cmd, [w.split("=")[0] for w in words if re.fullmatch(r"--[a-z][\w-]*(=.*)?", w)]


def benchmark_options(words: list[str]) -> tuple[Path, list[str]] | None:
    """(script, its ``--options``) of a ``python benchmarks/x.py --opt`` text."""
    for i, w in enumerate(words):
        if re.fullmatch(r"benchmarks/\w+\.py", w):
            return ROOT / w, [x.split("=")[0] for x in words[i + 1:] if x.startswith("--")]
    return None


# options of other tools the pages name on their own (MAVProxy, mavlogdump, pytest)
FOREIGN_OPTIONS = {"--master", "--out", "--dialect", "--types", "--format"}


def named_anywhere() -> list[tuple[str, list[str]]]:
    """(page, words) of every inline code span and every command line of the pages."""
    out = []
    for page in PAGES:
        for m in re.finditer(r"`([^`\n]+)`", page.read_text()):
            out.append((page.name, m.group(1).split()))
        for lang, body in blocks(page):
            if lang in SHELL_LANGS:
                out += [(page.name, line.split()) for line in shell_lines(lang, body)]
    return out


def test_every_option_the_pages_name_exists():
    """Each ``--option`` a page names (in a command line or inline: `fly --keep-streams`,
    `--port-offset N`) is exactly an option of that command (argparse would accept a
    prefix), of some command when the text names none, or of the benchmark named."""
    cmds = parsers()
    anywhere = set().union(*(options(p) for p in cmds.values()))
    bad, seen = [], 0
    for page, words in named_anywhere():
        bench = benchmark_options(words)
        if bench:
            script, opts = bench
            bad += [f"{page}: {script.name} {o}" for o in opts if o not in script.read_text()]
            seen += len(opts)
            continue
        named = named_options(words)
        if named is None:
            continue
        cmd, opts = named
        seen += len(opts)
        have = options(cmds[cmd]) if cmd else anywhere | FOREIGN_OPTIONS
        bad += [f"{page}: `{' '.join(words)}`: {o} is no option of "
                f"{'chua-mission ' + cmd if cmd else 'any chua-mission command'}"
                for o in opts if o not in have]
    assert seen > 100, seen  # the scan sees the pages' options
    assert not bad, "\n".join(bad)


def test_every_option_of_every_command_has_a_help_text():
    missing = [f"chua-mission {cmd} {a.option_strings[-1]}" for cmd, p in parsers().items()
               for a in p._actions if a.option_strings and not a.help]
    assert not missing, missing


def test_the_log_directory_defaults_the_help_gives_are_the_docs():
    text = "".join(p.read_text() for p in PAGES)
    for cmd in ("fly", "demo", "agent"):
        action = next(a for a in parsers()[cmd]._actions if "--log-dir" in a.option_strings)
        default = re.search(r"default (flight-logs/\S+?)\)?$", action.help).group(1)
        assert f"`{default}`" in text, (cmd, default)


def test_the_sitl_guide_counts_the_sitl_tests():
    text = (ROOT / "docs" / "flying-sitl.md").read_text()
    n = int(re.search(r"python -m pytest tests/sitl`,\s+(\d+) tests", text).group(1))
    have = sum(len(re.findall(r"^def test_", f.read_text(), re.M))
               for f in (ROOT / "tests" / "sitl").glob("test_*.py"))
    assert n == have


def test_the_option_scan_catches_a_wrong_or_abbreviated_option():
    cmds = parsers()
    assert "sitl start" in cmds and "--px4-profile" in options(cmds["sitl start"])
    assert named_options("chua-mission fly M --fleet F --lock".split()) == \
        ("fly", ["--fleet", "--lock"])
    assert named_options("sitl start --distributed".split()) == ("sitl start", ["--distributed"])
    assert named_options("--port-offset N".split()) == ("", ["--port-offset"])
    assert named_options("mavproxy.py --master=udp:x".split()) is None
    assert "--lock" not in options(cmds["fly"])
    assert repo_file("flight/control/agents.py") and repo_file("emulator/dynamics.InnerLoop")
    assert repo_file("emulator/dynamics.NoSuchThing") is None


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


@pytest.mark.slow  # a real check each, 2-11 s on a loaded 2-core machine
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
LOADERS = ["mission.py", "fleet.py", "profiles.py", "flight/settings.py", "emulator/fleet_file.py"]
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
    from chua_mission.flight.settings import FlightSettings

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
