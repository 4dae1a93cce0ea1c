"""The emulated ArduCopter fleets that `fly` flies exactly as the SITL fleet launcher's
instances (missions/fleets/arducopter-sitl-emulated-*.toml): the same homes, the agents of
the SITL wind missions, the `arducopter-sitl` profile, so that the emulator's prediction and
the SITL flight share the route (docs/vehicle-models.md, wind)."""

from __future__ import annotations

from pathlib import Path

import pytest

from chua_mission.emulator.fleet_file import load_fleet as load_emulated
from chua_mission.fleet import load_fleet
from chua_mission.sitl.instances import home_of

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("count, mission", [(3, "1L2F-40m-margin"), (10, "1L9F-40m")])
def test_emulated_fleet_puts_each_vehicle_at_its_sitl_instance_home(count, mission):
    path = ROOT / "missions" / "fleets" / f"arducopter-sitl-emulated-{count}.toml"
    assert mission in path.read_text()
    configs = load_emulated(path)
    assert [c.system_id for c in configs] == list(range(1, count + 1))
    for i, c in enumerate(configs):
        assert c.home == pytest.approx(home_of(i), abs=1e-9), (i, c.home)
        assert c.profile.name == "arducopter-sitl"
    fleet = load_fleet(path)
    roles = [(a.role, a.cluster, a.follower) for a in fleet.agents]
    assert roles[0][0] == "generating-leader"
    assert [r[2] for r in roles[1:]] == list(range(1, count))
