"""Stepping the agents one period (flight/control/stepping.py): the ground station's whole
swarm (SwarmLaws) gives each agent what that agent alone, stepped as an onboard agent steps
it (step_agent), computes: bit for bit, with every neighbourhood whole and after a drop."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from chua_mission.flight.control.agents import drop_neighbour
from chua_mission.flight.control.measure import MeasurementProvider
from chua_mission.flight.control.records import FollowerCommand, LeaderCommand, ReceivedRate
from chua_mission.flight.control.stepping import SwarmLaws, step_agent

from .test_agents import random_state, swarm


async def _delivered() -> None:
    return None


def _one_by_one(layout, agents, prov, pos, vel, sdot, t):
    """Each agent's command as an onboard agent computes its own."""
    out = {}
    for aid in layout.agents:
        law = step_agent(prov, aid, agents[aid], pos, vel if aid in layout.followers else None,
                         t, sdot if aid == layout.generating_leader else None)
        out[aid] = law.acceleration if isinstance(law, FollowerCommand) else law.velocity
    return out


@pytest.mark.parametrize(("seed", "drop"), [(0, None), (1, None), (2, "F1.4")])
async def test_the_whole_swarm_steps_as_each_agent_steps_alone(seed, drop):
    rng = np.random.default_rng(seed)
    (layout, agents, ref), (_, alone, ref_alone) = swarm(10.0), swarm(10.0)
    provs = MeasurementProvider(layout), MeasurementProvider(layout)
    for _ in range(int(rng.integers(0, 100))):
        ref.advance()
        ref_alone.advance()
    pos, vel = random_state(rng, layout)
    sdot = ref.period_rate()
    for group in (agents, alone):
        for lid in layout.leaders[1:]:
            group[lid].receive(ReceivedRate(sdot, 1, 0.0, 0.0))
    if drop is not None:  # a failed vehicle left its neighbours' laws
        for group, prov in zip((agents, alone), provs, strict=True):
            for fid in layout.followers:
                if drop in getattr(group[fid], "neighbours", ()):
                    drop_neighbour(group[fid], drop)
            prov.drop(drop)
    ids = list(layout.agents)
    P = np.array([[*pos[a], 5.0] for a in ids])
    V = np.array([[*vel[a], 0.0] for a in ids])
    laws = SwarmLaws(layout, agents, provs[0], _delivered)
    CMD, leader_cmds, V2 = await laws.step(P, V, SimpleNamespace(sdot=sdot), 0.0, None)
    want = _one_by_one(layout, alone, provs[1], pos, vel, sdot, 0.0)
    assert CMD.tobytes() == np.array([want[a] for a in ids]).tobytes()
    assert all(isinstance(c, LeaderCommand) for c in leader_cmds)
    assert len(leader_cmds) == len(layout.leaders)
    assert V2.tobytes() == V[:, :2].tobytes()
