"""An agent's HOLD to the agents that measure it, through a lossy late radio, over real UDP on
127.0.0.1, when the agent exits right after its hold mode (a companion's autopilot sets it in
milliseconds): the HOLD repeats for HOLD_REPEAT_S and what the radio holds for its delay goes
out before the agent's socket closes."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from chua_mission.demo import emulated_fleet, trial_state
from chua_mission.fleet import Fleet, FleetAgent, SwarmPlan
from chua_mission.flight.log import FlightLog
from chua_mission.flight.onboard.agent import OnboardAgent
from chua_mission.flight.onboard.network import HOLD_REPEAT_S
from chua_mission.flight.settings import load_flight_settings, load_world
from chua_mission.flight.swarm.sockets import SwarmSocket
from chua_mission.flight.swarm.wire import ReceivedState, SwarmFilter
from chua_mission.mavlink import dialect
from chua_mission.mavlink.impair import Impairment, parse_impair
from chua_mission.mission import load_mission
from chua_mission.profiles import builtin_profile_path, load_profile
from chua_mission.swarmdemo import free_ports

SMALL = Path(__file__).resolve().parents[1] / "small.toml"
KEY = bytes(range(32))
ME, TO = "F1.2", "F1.1"  # F1.1 measures F1.2
# on this seed F1.2's link to F1.1 loses its first 7 datagrams (the three HOLD copies and the
# first four repeats, in one burst), then delivers
BURST = "loss=10%,burst=4,delay=40ms,jitter=20ms,seed=115"
# no loss: every copy is held 20..60 ms, longer than the hold mode took
LATE = "delay=40ms,jitter=20ms"


def _first_losses(spec: str, n: int = 60) -> int:
    imp = Impairment(parse_impair(spec), f"swarm-{ME}>{TO}")  # the agent's path to F1.1
    for i in range(n):
        imp.offer(i, 0.0)
    got = sorted(imp.due(1.0))
    return got[0] if got else n


def test_the_seed_loses_the_first_seven_datagrams_to_f11():
    assert _first_losses(BURST) == 7
    assert _first_losses(LATE) == 0


class _Autopilot:
    """The own vehicle's connection as the hold reads it: its hold mode set at once."""

    flavour = "px4"

    def __init__(self) -> None:
        self.modes: list[str] = []
        self.link = SimpleNamespace(close=lambda: None)  # what the flight closes

    async def set_mode(self, mode: str) -> None:
        self.modes.append(mode)


@pytest.mark.parametrize("radio", [BURST, LATE])
async def test_a_held_agent_that_exits_gets_its_hold_to_its_neighbour(tmp_path, radio):
    mission = load_mission(SMALL)
    world, settings = load_world(mission), load_flight_settings(mission)
    prof = load_profile(builtin_profile_path("emulated-ideal"))
    configs, roles = emulated_fleet(mission, trial_state(mission, 2), world, prof,
                                    settings.period)
    ports = free_ports(len(roles) + 1)
    agents = tuple(FleetAgent(a, r, c, fo, cfg.system_id, "udpout:127.0.0.1:9", prof, swarm=p)
                   for (a, r, c, fo), cfg, p in zip(roles, configs, ports[1:], strict=True))
    fleet = Fleet("hold", agents, swarm=SwarmPlan(gcs=ports[0]))
    agent = OnboardAgent(mission, fleet, world, settings, FlightLog(tmp_path, SMALL), ME,
                         key=KEY, xi0=None, impair=parse_impair(radio))
    assert TO in agent.recipients
    # F1.1's side: its socket and a filter keeping F1.2's states
    t0 = time.monotonic()
    filt = SwarmFilter(KEY, {dialect.CHUA_STATE_ID: {agent.sid: ME}},
                       lambda: time.monotonic() - t0, flight_id=None,
                       max_rate_hz=settings.rate_hz)
    holds: list[ReceivedState] = []
    held = asyncio.Event()

    def arrived(data: bytes) -> None:
        for rec in filt.feed(data):
            if isinstance(rec, ReceivedState) and rec.hold:
                holds.append(rec)
                held.set()

    neighbour = SwarmSocket(fleet, TO, arrived)
    await neighbour.open()
    autopilot = _Autopilot()
    try:
        await agent._open_swarm()  # real UDP, impaired on the wall clock
        agent.f.conn = autopilot
        agent.last, agent.t = (np.array([1.0, 2.0, 10.0]), np.array([0.5, 0.0, 0.0])), 3.0
        t_hold = time.monotonic()
        await asyncio.wait_for(agent.hold("test"), 5.0)
        done = time.monotonic()
        c = agent.sock.impair_counts()[TO]
        agent.f.close()  # the agent's end as run() has it once the hold returns
        await asyncio.wait_for(held.wait(), 1.0)
    finally:
        agent.f.close()
        neighbour.close()
    assert autopilot.modes == ["hold"]
    assert done - t_hold >= HOLD_REPEAT_S  # the repeats ran their time
    assert c["offered"] == c["lost"] + c["delivered"]  # nothing left held at the close
    assert c["offered"] == 3 + round(HOLD_REPEAT_S / settings.period)  # copies, one a period
    assert filt.counters.accepted + filt.counters.replayed == c["delivered"]
    first = _first_losses(radio)
    assert c["lost"] >= first and min(r.seq for r in holds) >= first
