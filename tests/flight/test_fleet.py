"""Fleet files: a valid file loads; each broken rule is named with field and value."""

from __future__ import annotations

from pathlib import Path

import pytest

from chua_mission.errors import ConfigError
from chua_mission.fleet import load_fleet

GOOD = """
[fleet]
name = "t"
profile = "px4-multicopter"

[[agent]]
role = "generating-leader"
cluster = 1
system_id = 1
connection = "udpin:0.0.0.0:14540"

[[agent]]
role = "leader"
cluster = 2
system_id = 2
connection = "udpout:127.0.0.1:14581"
profile = "ardupilot-copter"

[[agent]]
role = "follower"
cluster = 1
follower = 1
system_id = 3
connection = "tcp:127.0.0.1:5760"

[[agent]]
role = "follower"
cluster = 2
follower = 1
system_id = 4
connection = "serial:/dev/ttyACM0:921600"
"""


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "fleet.toml"
    p.write_text(text)
    return p


def test_good_fleet_loads(tmp_path):
    fleet = load_fleet(write(tmp_path, GOOD))
    ids = fleet.by_id()
    assert set(ids) == {"L1", "L2", "F1.1", "F2.1"}
    assert fleet.generating_leader.system_id == 1
    assert ids["L2"].profile.flavour == "ardupilot"
    assert ids["F1.1"].profile.flavour == "px4"
    fleet.check_matches(2, 1)
    with pytest.raises(ConfigError, match="F1.2"):
        fleet.check_matches(2, 2)


@pytest.mark.parametrize("old,new,field,rule", [
    ("system_id = 2", "system_id = 1", "agent[1].system_id", "duplicates agent[0]"),
    ("system_id = 2", "system_id = 300", "agent[1].system_id", "<= 255"),
    ('connection = "udpout:127.0.0.1:14581"', 'connection = "http://x"', "agent[1].connection",
     "udpin:HOST:PORT"),
    ('role = "leader"', 'role = "boss"', "agent[1].role", "must be one of"),
    ('role = "leader"\ncluster = 2', 'role = "leader"\ncluster = 1', "agent[1].role",
     "generating leader"),
    ('profile = "ardupilot-copter"', 'profile = "nope"', "agent[1].profile", "no such vehicle"),
    ('cluster = 2\nsystem_id = 2', 'cluster = 2\nsystem_id = 2\ncolour = "red"', "agent[1].colour",
     "not a known field"),
])
def test_bad_fleet_names_field_value_rule(tmp_path, old, new, field, rule):
    assert old in GOOD
    with pytest.raises(ConfigError) as ei:
        load_fleet(write(tmp_path, GOOD.replace(old, new, 1)))
    assert ei.value.field == field
    assert rule in ei.value.rule
    assert str(tmp_path / "fleet.toml") in str(ei.value)


def test_follower_number_required_and_generating_leader_required(tmp_path):
    with pytest.raises(ConfigError) as ei:
        load_fleet(write(tmp_path, GOOD.replace("follower = 1\nsystem_id = 3", "system_id = 3")))
    assert ei.value.field == "agent[2].follower"
    text = GOOD.replace('role = "generating-leader"\ncluster = 1',
                        'role = "follower"\ncluster = 1\nfollower = 2')
    with pytest.raises(ConfigError, match="generating-leader"):
        load_fleet(write(tmp_path, text))


def test_shipped_fleets_load():
    """Every shipped fleet loads and flies at least one shipped mission."""
    from chua_mission.mission import load_mission

    root = Path(__file__).resolve().parents[2] / "missions"
    files = sorted((root / "fleets").glob("*.toml"))
    assert files, "no example fleet files shipped"
    missions = [load_mission(m) for m in sorted(root.rglob("*.toml")) if "fleets" not in m.parts]
    for f in files:
        fleet = load_fleet(f)
        fits = []
        for m in missions:
            try:
                fleet.check_matches(m.n_clusters, m.n_followers)
            except ConfigError:
                continue
            fits.append(m.name)
        assert fits, f"{f.name} flies none of the shipped missions"

