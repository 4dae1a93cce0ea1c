"""An agent beside its autopilot, against an emulated vehicle over UDP on 127.0.0.1.

Not ready yet (on PX4 SIH: agents started
right after `sitl start` were refused, "unhealthy sensors (SYS_STATUS bits 0x4000)", since a
fresh PX4 SIH reports its xy position control unhealthy for a while after boot): the agent
retries `fly`'s connect checks every second, for at most its start timeout.

Streams it does not read: PX4 SIH's companion instance streams five messages at 50 Hz beside
LOCAL_POSITION_NED (measured on the agent's tlog); the agent turns such streams off on its
own link."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from chua_mission.demo import emulated_fleet, trial_state
from chua_mission.emulator.config import NO_FAULTS
from chua_mission.emulator.fleet import Fleet as EmulatedFleet
from chua_mission.emulator.telemetry import PX4_COMPANION_STREAMS_HZ, STREAM_IDS
from chua_mission.fleet import Fleet, FleetAgent, SwarmPlan
from chua_mission.flight.log import FlightLog
from chua_mission.flight.onboard.agent import OnboardAgent
from chua_mission.flight.settings import load_flight_settings, load_world
from chua_mission.flight.vehicle.connection import FlightRefused
from chua_mission.mission import load_mission
from chua_mission.profiles import builtin_profile_path, load_profile
from chua_mission.swarmdemo import free_ports

SMALL = Path(__file__).resolve().parents[1] / "small.toml"
XY_CONTROL = 0x4000
ME = "F1.2"


async def _agent_beside(tmp_path, until_s: float, start_timeout_s: float, **kw):
    mission = load_mission(SMALL)
    world, settings = load_world(mission), load_flight_settings(mission)
    prof = load_profile(builtin_profile_path("emulated-ideal"))
    configs, roles = emulated_fleet(mission, trial_state(mission, 2), world, prof,
                                    settings.period)
    sick = replace(NO_FAULTS, unhealthy=(XY_CONTROL, 0.0, until_s))
    k = next(i for i, r in enumerate(roles) if r[0] == ME)
    # what PX4 SIH streams on the companion link (the demo's vehicles stream none of it)
    configs = [replace(c, faults=sick, stream_rates_hz={**c.stream_rates_hz,
                                                        **PX4_COMPANION_STREAMS_HZ})
               if i == k else c for i, c in enumerate(configs)]
    async with EmulatedFleet([configs[k]], clock="realtime") as emu:
        ports = free_ports(len(roles) + 1)
        agents = tuple(FleetAgent(a, r, c, fo, cfg.system_id, emu.connection_strings[0]
                                  if a == ME else "udpout:127.0.0.1:9", prof, swarm=p)
                       for (a, r, c, fo), cfg, p in zip(roles, configs, ports[1:], strict=True))
        fleet = Fleet("ready", agents, swarm=SwarmPlan(gcs=ports[0]))
        agent = OnboardAgent(mission, fleet, world, settings, FlightLog(tmp_path, SMALL), ME,
                             key=bytes(32), xi0=None, start_timeout_s=start_timeout_s, **kw)
        with pytest.raises(FlightRefused) as exc:
            await agent.run()
        agent.emulated = dict(emu.vehicles[0].vehicle.intervals)
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").open()]
    return str(exc.value), events, agent


@pytest.mark.slow
async def test_the_agent_waits_for_its_autopilots_sensors_then_connects(tmp_path):
    why, events, agent = await _agent_beside(tmp_path, until_s=2.0, start_timeout_s=6.0)
    kinds = [e["event"] for e in events]
    assert "not-ready" in kinds and "connected" in kinds, kinds
    assert kinds.index("not-ready") < kinds.index("connected")
    nr = next(e for e in events if e["event"] == "not-ready")
    assert "unhealthy sensors (SYS_STATUS bits 0x4000)" in nr["reason"]
    assert kinds.count("not-ready") == 1  # said once, not every second
    assert "no START from the ground station within 6 s" in why  # nobody else is flying


async def test_an_autopilot_that_never_gets_ready_is_named_at_the_start_timeout(tmp_path):
    why, events, agent = await _agent_beside(tmp_path, until_s=1e9, start_timeout_s=3.0)
    assert "its autopilot was not ready within 3 s (--start-timeout)" in why, why
    assert "unhealthy sensors (SYS_STATUS bits 0x4000)" in why
    assert "connected" not in [e["event"] for e in events]


@pytest.mark.slow
async def test_the_agent_turns_off_streams_it_does_not_read(tmp_path):
    why, events, agent = await _agent_beside(tmp_path, until_s=0.0, start_timeout_s=4.0)
    off = next(e for e in events if e["event"] == "streams-off")
    assert sorted(x.split()[0] for x in off["off"]) == sorted(PX4_COMPANION_STREAMS_HZ)
    assert all(45 <= float(x.split()[1]) <= 55 for x in off["off"]), off  # 50 Hz each
    assert off["refused"] == []
    for name in PX4_COMPANION_STREAMS_HZ:  # disabled on the vehicle
        assert agent.emulated[STREAM_IDS[name]] < 0, name
    # what it reads stays on: its 50 Hz local position among them
    assert agent.emulated[STREAM_IDS["LOCAL_POSITION_NED"]] > 0
    assert agent.emulated[STREAM_IDS["GLOBAL_POSITION_INT"]] > 0


@pytest.mark.slow
async def test_keep_streams_leaves_them(tmp_path):
    why, events, agent = await _agent_beside(tmp_path / "k", until_s=0.0, start_timeout_s=4.0,
                                             keep_streams=True)
    assert "streams-off" not in [e["event"] for e in events]
    assert all(agent.emulated[STREAM_IDS[n]] > 0 for n in PX4_COMPANION_STREAMS_HZ)


@pytest.mark.slow
async def test_fly_turns_off_the_streams_it_does_not_read_on_every_link(tmp_path):
    """The centralised runner too: PX4 SIH's offboard instance sent 373 messages/s on each of
    fly's links (ATTITUDE 100 Hz, HIGHRES_IMU, ODOMETRY, ...) beside LOCAL_POSITION_NED."""
    from chua_mission.demo import run_demo

    def px4_like(configs):
        return [replace(c, stream_rates_hz={**c.stream_rates_hz, **PX4_COMPANION_STREAMS_HZ})
                for c in configs]

    res = await run_demo(load_mission(SMALL), trial=2, lockstep=False, T=1.0, ideal=False,
                         log_dir=tmp_path / "fly", configure=px4_like)
    events = [json.loads(line) for line in (Path(res.log_dir) / "events.jsonl").open()]
    off = {e["agent"]: e for e in events if e["event"] == "streams-off"}
    assert set(off) == {"L1", "L2", "F1.1", "F1.2", "F2.1", "F2.2"}
    for e in off.values():
        assert sorted(x.split()[0] for x in e["off"]) == sorted(PX4_COMPANION_STREAMS_HZ)
    kept = await run_demo(load_mission(SMALL), trial=2, lockstep=False, T=1.0, ideal=False,
                          log_dir=tmp_path / "keep", configure=px4_like, keep_streams=True)
    events = [json.loads(line) for line in (Path(kept.log_dir) / "events.jsonl").open()]
    assert "streams-off" not in [e["event"] for e in events]
