"""`chua-mission sitl start`'s readiness (sitl.prepare) against emulated vehicles over UDP on
127.0.0.1: ready means `fly` takes the vehicle, so it waits for every sensor to report
healthy (PX4 SIH reports xy position control unhealthy for a few seconds after boot, and
`fly` then refused: "unhealthy sensors (SYS_STATUS bits 0x4000)")."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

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
    connection_port: int | None = None


def _config(until_s: float, from_s: float = 0.0) -> VehicleConfig:
    return VehicleConfig(system_id=1, profile=AP, start_mode="landed",
                         faults=replace(NO_FAULTS, unhealthy=(XY_CONTROL, from_s, until_s)))


@pytest.mark.slow
async def test_ready_waits_until_every_sensor_is_healthy():
    async with EmulatedFleet([_config(1.5)], clock="realtime") as emu:
        said: list[str] = []
        await sitl.prepare([Inst("ardupilot", 0, 1, emu.connection_strings[0])], timeout_s=20.0,
                           say=said.append, tuning={"ardupilot": {"PSC_POSXY_P": 1.8}})
        v = emu.vehicle(1).vehicle
        assert v.t >= 1.5 + sitl.HEALTHY_HOLD_S  # healthy, and for HEALTHY_HOLD_S on end
        assert v.params.values["PSC_POSXY_P"] == pytest.approx(1.8)
        assert said[-1].startswith("ardupilot instance 0 (system 1) ready after")


@pytest.mark.slow
async def test_a_vehicle_that_stays_unhealthy_is_named_with_its_bits():
    async with EmulatedFleet([_config(1e9)], clock="realtime") as emu:
        with pytest.raises(sitl.NotReady) as exc:  # not bad input: `sitl start` exits 1
            await sitl.prepare([Inst("ardupilot", 0, 1, emu.connection_strings[0])], timeout_s=3.0)
    msg = str(exc.value)
    assert "ardupilot instance 0" in msg and "SYS_STATUS unhealthy bits 0x4000" in msg, msg


@pytest.mark.slow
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


def _fake_instances(kinds):
    counts = {"px4": 0, "ardupilot": 0}
    n_px4 = kinds.count("px4")
    out = []
    for k, kind in enumerate(kinds):
        i = counts[kind]
        counts[kind] += 1
        sid = i + 1 if kind == "px4" else n_px4 + i + 1
        out.append(sitl.Instance(kind, i, sid, 0, sitl.home_of(k), "/nonexistent"))
    return out


@pytest.mark.parametrize("distributed", [False, True])
@pytest.mark.parametrize("kinds", [["px4"] * 30, ["px4", "ardupilot"] * 15])
def test_thirty_instance_fleets_have_distinct_ports_clear_of_px4s_gcs_ports(
        tmp_path, kinds, distributed):
    # PX4's px4-rc.mavlink sends instances 10 and up to 14549 (14540+I would reach 14550,
    # where every instance's GCS link sends): `sitl start` used to refuse more than 10
    from chua_mission.fleet import load_fleet
    from chua_mission.mission import load_mission

    mission = load_mission("missions/paper-30-flyable.toml")
    agents = sitl.mission_agents(mission)
    insts = _fake_instances(kinds)
    path = tmp_path / "fleet.toml"
    path.write_text(sitl.fleet_toml("t", agents, insts,
                                    {"px4": "px4-sih", "ardupilot": "arducopter-sitl"},
                                    distributed=distributed))
    fleet = load_fleet(path)
    fleet.check_matches(mission.n_clusters, mission.n_followers)
    links = [x for a in fleet.agents for x in (a.connection, a.companion)]
    assert len(set(links)) == len(links) == 60  # every link its own port
    remote = [int(x.rsplit(":", 1)[1]) for x in links if x.startswith("udp")]
    local = [p for a in fleet.agents for p in (a.connection_port, a.companion_port) if p]
    assert len(set(local)) == len(local)
    px4_gcs = set(range(14549, 14560))  # 14549: instances >= 10; 14550+: GCS links
    assert not px4_gcs & set(remote + local)
    for a, inst in zip(fleet.agents, insts, strict=True):
        if inst.kind == "px4" and inst.index >= 9:  # 14540+9 = 14549: shared from 10 up
            link = a.companion if distributed else a.connection
            assert link == f"udpout:127.0.0.1:{14580 + inst.index}"
            port = a.companion_port if distributed else a.connection_port
            assert port == sitl.OFFBOARD_LINK_BASE_PORT + inst.index


def test_more_px4_instances_than_the_ports_allow_are_refused(tmp_path):
    with pytest.raises(ConfigError, match="at most 40"):
        sitl.start(["px4"] * 41, tmp_path)



def test_a_fleet_started_at_another_speed_runs_every_instance_at_it_and_says_so(tmp_path):
    # stand-in binaries that record how they were started (and stay up, as an instance does)
    fake = "#!/bin/sh\necho \"$@ factor=$PX4_SIM_SPEED_FACTOR\" > started.txt\nexec sleep 30\n"
    for name in ("px4", "arducopter"):
        (tmp_path / name).write_text(fake)
        (tmp_path / name).chmod(0o755)
    (tmp_path / "etc" / "init.d-posix").mkdir(parents=True)
    (tmp_path / "etc" / "init.d-posix" / "rcS").write_text("")
    (tmp_path / "copter.parm").write_text("")
    run = tmp_path / "run"
    insts = sitl.start(["px4", "ardupilot"], run, px4=str(tmp_path / "px4"),
                       px4_rootfs=str(tmp_path / "etc"),
                       arducopter=str(tmp_path / "arducopter"), speed=0.5)
    try:
        started = {i.kind: (Path(i.directory) / "started.txt").read_text() for i in insts}
    finally:
        assert sitl.stop(run) == 2
    assert "factor=0.5" in started["px4"]
    assert "--speedup 0.5 " in started["ardupilot"]
    from chua_mission.fleet import load_fleet

    path = tmp_path / "fleet.toml"
    path.write_text(sitl.fleet_toml("t", [("generating-leader", 1, None), ("leader", 2, None)],
                                    insts, {"px4": "px4-sih", "ardupilot": "arducopter-sitl"},
                                    speed=0.5))
    fleet = load_fleet(path)
    assert (fleet.speed, fleet.clock) == (0.5, "vehicle")  # `fly` flies on their clock
    with pytest.raises(ConfigError, match="--speed = 0: must be in 0.01..100"):
        sitl.start(["px4"], run, px4=str(tmp_path / "px4"), speed=0)


def test_sitl_start_exits_1_when_the_instances_do_not_become_ready(tmp_path, monkeypatch,
                                                                    capsys):
    # a fleet that started but did not get ready (two PX4 SIH of a mixed 30 sent no
    # PARAM_VALUE echo at a loaded machine) is a failed start, not bad input: exit 1, stopped
    from chua_mission.cli import main

    fake = tmp_path / "arducopter"
    fake.write_text("#!/bin/sh\nexec sleep 30\n")
    fake.chmod(0o755)
    (tmp_path / "copter.parm").write_text("")

    async def not_ready(insts, **_kw):
        raise sitl.NotReady("ardupilot instance 0: PARAM_SET SYSID_THISMAV: no echo")

    monkeypatch.setattr(sitl, "prepare", not_ready)
    run = tmp_path / "run"
    root = Path(__file__).resolve().parents[1]
    rc = main(["sitl", "start", str(root / "missions" / "first-flight-1.toml"),
               "--autopilot", "ardupilot", "--arducopter", str(fake),
               "--ardupilot-defaults", str(tmp_path / "copter.parm"),
               "--fleet-out", str(tmp_path / "f.toml"), "--run-dir", str(run), "--speed", "1"])
    err = capsys.readouterr().err
    assert rc == 1, err
    assert "did not become ready" in err and "no echo" in err, err
    assert sitl.stop(run) == 0  # already stopped
