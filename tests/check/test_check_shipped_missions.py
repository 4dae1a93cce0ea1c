"""Every shipped mission says in its header comment on which shipped vehicle profiles it is
FLYABLE, and `chua-mission check` (its Python API, the mission's own ensemble) passes it on
each of them.

The header names every profile of vehicles/ once, on one of two lines::

    # FLYABLE on: emulated-ideal, px4-multicopter (`chua-mission check` passes).
    # NOT FLYABLE on: px4-sih (the follower loop diverges behind its identified loop).

The NOT FLYABLE line is what the check said when the header was written; it is not re-run here
(a failing check spends most of its time searching for gains that would fly).
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import pytest

from chua_mission.check import run_check
from chua_mission.mission import load_mission
from chua_mission.profiles import resolve_profile

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = sorted([*(ROOT / "missions").glob("*.toml"),
                   *(ROOT / "missions" / "sitl").glob("*.toml")])
PROFILES = sorted(p.stem for p in (ROOT / "vehicles").glob("*.toml"))
LINE = re.compile(r"^# (NOT )?FLYABLE on: ([a-z0-9, -]+?)(?:\.| \(|$)", re.M)


def header(path: Path) -> str:
    """The comment lines before the first table."""
    text = path.read_text()
    return text[:text.index("\n[")]


def claims(path: Path) -> tuple[list[str], list[str]]:
    """(FLYABLE profiles, NOT FLYABLE profiles) the header names."""
    found: dict[bool, list[str]] = {}
    for m in LINE.finditer(header(path)):
        names = [n.strip() for n in m.group(2).split(",")]
        assert not_flyable(m) not in found, f"{path.name}: two {m.group(0)!r} lines"
        found[not_flyable(m)] = [] if names == ["none"] else names
    assert set(found) == {False, True}, f"{path.name}: needs a FLYABLE and a NOT FLYABLE line"
    return found[False], found[True]


def not_flyable(m: re.Match) -> bool:
    return m.group(1) is not None


def test_every_shipped_mission_names_every_profile_once():
    assert len(MISSIONS) >= 9 and "px4-sih" in PROFILES
    for path in MISSIONS:
        yes, no = claims(path)
        assert sorted(yes + no) == PROFILES, (path.name, yes, no)


CASES = [(path, name) for path in MISSIONS for name in claims(path)[0]]


@pytest.mark.slow
@pytest.mark.parametrize("path, profile", CASES,
                         ids=[f"{p.relative_to(ROOT / 'missions')}-{n}" for p, n in CASES])
def test_the_check_passes_where_the_header_says_flyable(path, profile):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # eq:geom is reported as a check
        mission = load_mission(path)
    rep = run_check(mission, resolve_profile(profile))
    assert rep.ok, [(r.name, r.run, r.value, r.where.text()) for r in rep.failures]


def test_the_header_parser_reads_both_lines(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text("# A mission.\n# FLYABLE on: a-1, b (`chua-mission check` passes).\n"
                 "# NOT FLYABLE on: none.\n[mission]\n")
    assert claims(p) == (["a-1", "b"], [])
    p.write_text("# FLYABLE on: a\n[mission]\n")
    with pytest.raises(AssertionError):
        claims(p)
