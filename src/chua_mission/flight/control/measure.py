"""Swarm layout and the measurement provider: each agent gets only its allowed relations.

The runner sees every vehicle's state (it talks to every autopilot), but an agent must not (Table
info; docs/architecture.md, 'Information allocation is structural'). :class:`MeasurementProvider`
is the one place that turns the fleet's states into per-agent relative measurements:

- a leader gets relative positions p_i - p_j of its leader neighbours j, nothing else (no
  velocities, no follower state: nothing flows from followers to leaders);
- a follower gets q_l - q_m and qdot_l - qdot_m for its follower neighbours m in its own
  cluster, and q_l - p_i, qdot_l - pdot_i to its own leader only if it is anchored;
- the generating leader additionally measures its own position in the waypoint frame.

Agent ids: leaders ``L1`` .. ``L{N_L}`` (``L1`` generates the rate), followers ``F{i}.{l}`` for
follower l = 1 .. n-1 of cluster i. Positions are mission-plane metres, velocities m/s.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from chua_mission.flight.control.records import FollowerRelations, LeaderRelations
from chua_mission.model.layout import SwarmLayout, follower_id, leader_id

__all__ = ["MeasurementProvider", "SwarmLayout", "follower_id", "leader_id", "mission_layout"]


def mission_layout(mission, fleet) -> tuple[SwarmLayout, MeasurementProvider, dict]:
    """The swarm of a mission flown by a fleet (which must match it: ConfigError otherwise):
    its layout, the measurement provider over it, and the fleet's agents by id."""
    fleet.check_matches(mission.n_clusters, mission.n_followers)
    layout = SwarmLayout.from_matrices(mission.leader_graph.adjacency(),
                                       mission.follower_graph.adjacency(),
                                       mission.gamma_array)
    return layout, MeasurementProvider(layout), fleet.by_id()


class MeasurementProvider:
    """Builds each agent's relative measurements from the fleet's mission-plane states.

    ``positions`` and ``velocities`` map agent id -> (2,) arrays. The provider copies into each
    record only the relations Table info allows for that agent.
    """

    __slots__ = ("layout", "dropped")

    def __init__(self, layout: SwarmLayout):
        self.layout = layout
        self.dropped: frozenset[str] = frozenset()  # failed agents the others no longer see

    def drop(self, agent: str) -> None:
        """``agent`` failed and left the formation: nobody measures it any more."""
        self.dropped = self.dropped | {agent}

    def leader_relations(self, agent: str, positions: Mapping[str, np.ndarray]
                         ) -> LeaderRelations:
        """p_i - p_j for the leader neighbours j of leader ``agent``."""
        p_i = positions[agent]
        return LeaderRelations({j: p_i - positions[j]
                                for j in self.layout.leader_weights[agent]
                                if j not in self.dropped})

    def own_position(self, agent: str, positions: Mapping[str, np.ndarray]) -> np.ndarray:
        """The generating leader's own position in the waypoint frame (Table info, L1 only)."""
        if agent != self.layout.generating_leader:
            raise PermissionError(f"{agent} does not measure its position in the waypoint frame")
        return np.array(positions[agent], dtype=float)

    def follower_relations(self, agent: str, positions: Mapping[str, np.ndarray],
                           velocities: Mapping[str, np.ndarray]) -> FollowerRelations:
        """Relations of follower ``agent`` to its follower neighbours and (if anchored) leader."""
        q, w = positions[agent], velocities[agent]
        nbrs = [m for m in self.layout.follower_weights[agent] if m not in self.dropped]
        lead = self.layout.anchor_of[agent]
        return FollowerRelations(
            {m: q - positions[m] for m in nbrs},
            {m: w - velocities[m] for m in nbrs},
            None if lead is None else q - positions[lead],
            None if lead is None else w - velocities[lead],
        )
