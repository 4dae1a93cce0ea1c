"""`chua-mission sitl start`'s readiness (sitl.prepare) against emulated vehicles over UDP on
127.0.0.1: ready means `fly` takes the vehicle, so it waits for every sensor to report
healthy (PX4 SIH reports xy position control unhealthy for a few seconds after boot, and
`fly` then refused: "unhealthy sensors (SYS_STATUS bits 0x4000)")."""

from __future__ import annotations

from dataclasses import dataclass, replace

import pytest

from chua_mission import sitl
from chua_mission.emulator.config import NO_FAULTS, VehicleConfig
from chua_mission.emulator.fleet import Fleet as EmulatedFleet
from chua_mission.errors import ConfigError
from chua_mission.profiles import builtin_profile_path, load_profile

AP = load_profile(builtin_profile_path("ardupilot-copter"))  # prepare sets PX4 no-RC parameters
# the emulator does not have; the readiness rule is the same for both kinds
XY_CONTROL = 0x4000


@dataclass
class Inst:  # what prepare reads of a sitl.Instance, with the emulator's OS-chosen port
    kind: str
    index: int
    system_id: int
    connection: str


def _config(until_s: float, from_s: float = 0.0) -> VehicleConfig:
    return VehicleConfig(system_id=1, profile=AP, start_mode="landed",
                         faults=replace(NO_FAULTS, unhealthy=(XY_CONTROL, from_s, until_s)))


async def test_ready_waits_until_every_sensor_is_healthy():
    async with EmulatedFleet([_config(1.5)], clock="realtime") as emu:
        said: list[str] = []
        await sitl.prepare([Inst("ardupilot", 0, 1, emu.connection_strings[0])], timeout_s=20.0,
                           say=said.append, tuning={"ardupilot": {"PSC_POSXY_P": 1.8}})
        v = emu.vehicle(1).vehicle
        assert v.t >= 1.5 + sitl.HEALTHY_HOLD_S  # healthy, and for HEALTHY_HOLD_S on end
        assert v.params.values["PSC_POSXY_P"] == pytest.approx(1.8)
        assert said[-1].startswith("ardupilot instance 0 (system 1) ready after")


async def test_a_vehicle_that_stays_unhealthy_is_named_with_its_bits():
    async with EmulatedFleet([_config(1e9)], clock="realtime") as emu:
        with pytest.raises(ConfigError) as exc:
            await sitl.prepare([Inst("ardupilot", 0, 1, emu.connection_strings[0])], timeout_s=3.0)
    msg = str(exc.value)
    assert "ardupilot instance 0" in msg and "SYS_STATUS unhealthy bits 0x4000" in msg, msg


async def test_a_moment_of_health_before_the_unhealthy_spell_is_not_ready():
    """PX4 SIH, fresh: healthy 0.5 s after boot, then xy control unhealthy for a while (the
    agents started then were refused: "unhealthy sensors (SYS_STATUS bits 0x4000)")."""
    async with EmulatedFleet([_config(3.0, from_s=1.0)], clock="realtime") as emu:
        said: list[str] = []
        await sitl.prepare([Inst("ardupilot", 0, 1, emu.connection_strings[0])], timeout_s=20.0,
                           say=said.append)
        assert emu.vehicle(1).vehicle.t >= 3.0 + sitl.HEALTHY_HOLD_S
        assert said[-1].startswith("ardupilot instance 0 (system 1) ready after")


def test_the_unhealthy_fault_takes_a_window():
    from chua_mission.emulator.config import parse_fault

    assert parse_fault("unhealthy=0x4000:2.5").unhealthy == (0x4000, 0.0, 2.5)
    assert parse_fault("unhealthy=16384:1:4").unhealthy == (0x4000, 1.0, 4.0)
    with pytest.raises(ConfigError, match="0 <= FROM_S <= UNTIL_S"):
        parse_fault("unhealthy=0x4000:5:4")
