"""Stepping the agents, one control period: which law an agent applies and on what.

:func:`step_agent` is one agent's period: the generating leader on its own position, its
leader neighbours and the rate it broadcast for the period; another leader on its leader
neighbours and the rate delivered to it; a follower on its follower relations. The onboard
agent steps its own agent with it (:mod:`chua_mission.flight.onboard.transit`); the ground
station's centralised transit steps every agent of the swarm with :class:`SwarmLaws`, which
uses it for each leader (and each follower once a failed vehicle left some neighbourhoods).
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Mapping
from typing import Any

import numpy as np

from chua_mission.flight.control.agents import FollowerGroups, GeneratingLeader, Leader
from chua_mission.flight.control.measure import MeasurementProvider
from chua_mission.flight.control.records import FollowerCommand, LeaderCommand


def step_agent(provider: MeasurementProvider, aid: str, agent: Any,
               pos: Mapping[str, np.ndarray], vel: Mapping[str, np.ndarray] | None, t: float,
               sdot: float | None = None) -> LeaderCommand | FollowerCommand:
    """``aid``'s law for the period, on the plane positions ``pos`` (and velocities ``vel``,
    a follower's) of what it measures: a leader's velocity command, a follower's acceleration.
    ``t``: the period's time (a leader's rate timeout); ``sdot``: the rate the generating
    leader broadcast for the period (that leader only)."""
    if isinstance(agent, GeneratingLeader):
        return agent.step(provider.own_position(aid, pos), provider.leader_relations(aid, pos),
                          sdot)
    if isinstance(agent, Leader):
        return agent.step(t, provider.leader_relations(aid, pos))
    return agent.step(provider.follower_relations(aid, pos, vel))


class SwarmLaws:
    """Every agent's law, one period at a time: the centralised runner evaluates them all.
    ``agents``: agent id -> agent; ``layout``: the swarm's; ``delivered``: waits until the
    swarm network has delivered leader 1's rate of the period to the other leaders; ``look``:
    the delay compensation's predictor of every vehicle (None: without)."""

    def __init__(self, layout: Any, agents: Mapping[str, Any], provider: MeasurementProvider,
                 delivered: Callable[[], Awaitable[None]], look: Any = None) -> None:
        self.ids, self.nl, self.provider = layout.agents, len(layout.leaders), provider
        self.leader1_id = layout.generating_leader
        self.leader1: GeneratingLeader = agents[self.leader1_id]
        self.others = [(lid, agents[lid]) for lid in layout.leaders[1:]]
        self.followers = [(fid, agents[fid]) for fid in layout.followers]
        self.groups = FollowerGroups(layout, [a for _, a in self.followers], list(self.ids))
        self.delivered, self.look = delivered, look

    async def step(self, P: np.ndarray, V: np.ndarray, sample: Any, t: float,
                   now: float | None) -> tuple[np.ndarray, list[LeaderCommand], np.ndarray]:
        """The laws' commands (n, 2), leaders then followers, on the mission-frame states P, V
        (n, 3) at the period's time ``t``: leader 1 applies the rate it broadcast for this
        period (``sample``), every other leader the rate delivered to it. ``now``: the time
        the commands act from (real time; None in lockstep). Also the leaders' commands and
        the horizontal velocities the laws got (predicted over the delay with
        compensation)."""
        ids, nl, look, provider = self.ids, self.nl, self.look, self.provider
        P2, V2 = P[:, :2], V[:, :2]
        if look is not None:  # the laws get the states predicted over the delay
            P2, V2 = look.predict(P2, V2, now)
        pos = dict(zip(ids, P2, strict=True))  # what the leaders' laws get
        leader1_cmd = step_agent(provider, self.leader1_id, self.leader1, pos, None, t,
                                 sample.sdot)
        await self.delivered()
        leader_cmds = [leader1_cmd] + [step_agent(provider, lid, a, pos, None, t)
                                       for lid, a in self.others]
        CMD = np.empty((len(ids), 2))  # the laws' commands, leaders then followers
        CMD[:nl] = [c.velocity for c in leader_cmds]
        if provider.dropped:  # a failed vehicle left some neighbourhoods: one by one
            vel2 = dict(zip(ids, V2, strict=True))
            CMD[nl:] = [step_agent(provider, fid, a, pos, vel2, t).acceleration
                        for fid, a in self.followers] or np.empty((0, 2))
        else:  # every follower's own law, grouped (bit for bit each Follower.step)
            self.groups.step(P2, V2, CMD[nl:])
        if look is not None:
            # as CHUA_STATE carries them (float32: a distributed flight's agents predict the
            # same); in real time a late tick's commands act from when they are sent
            look.sent(CMD.astype(np.float32), now)
        return CMD, leader_cmds, V2


__all__ = ["SwarmLaws", "step_agent"]
