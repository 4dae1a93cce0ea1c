"""Swarm layout and the measurement provider: each agent gets only its allowed relations.

The runner sees every vehicle's state (it talks to every autopilot), but an agent must not
(DESIGN rule 2, Table info). :class:`MeasurementProvider` is the one place that turns the
fleet's states into per-agent relative measurements:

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
from dataclasses import dataclass

import numpy as np

from chua_mission.flight.inputs import FollowerRelations, LeaderRelations


def leader_id(i: int) -> str:
    return f"L{i}"


def follower_id(i: int, l: int) -> str:  # noqa: E741 - the paper's follower index
    return f"F{i}.{l}"


@dataclass(frozen=True)
class SwarmLayout:
    """Who is coupled to whom: the leader graph, the follower graphs and the anchors."""

    leaders: tuple[str, ...]  # L1 first
    leader_weights: Mapping[str, Mapping[str, float]]  # i -> {j: a_ij > 0}
    followers: tuple[str, ...]
    cluster_of: Mapping[str, int]  # every agent -> 1-based cluster
    index_of: Mapping[str, int]  # follower -> l (1-based); leader -> i
    follower_weights: Mapping[str, Mapping[str, float]]  # F -> {F': a_lm > 0}, same cluster
    anchor_of: Mapping[str, str | None]  # follower -> its leader id if gamma_l > 0
    gamma: Mapping[str, float]  # follower -> gamma_l

    @classmethod
    def from_matrices(cls, A_L: np.ndarray, A_F: np.ndarray, gamma: np.ndarray) -> SwarmLayout:
        """Layout from the leader adjacency A_L (N_L, N_L), the follower adjacency A_F
        (n-1, n-1) shared by every cluster, and the anchoring gains gamma (n-1,)."""
        A_L = np.asarray(A_L, dtype=float)
        A_F = np.asarray(A_F, dtype=float)
        g = np.asarray(gamma, dtype=float).reshape(-1)
        n_l, n_f = A_L.shape[0], A_F.shape[0]
        leaders = tuple(leader_id(i + 1) for i in range(n_l))
        lw = {leaders[i]: {leaders[j]: float(A_L[i, j]) for j in range(n_l)
                           if j != i and A_L[i, j] > 0} for i in range(n_l)}
        followers, fw, anchor, gam, cluster, index = [], {}, {}, {}, {}, {}
        for i in range(n_l):
            cluster[leaders[i]] = i + 1
            index[leaders[i]] = i + 1
            for l in range(n_f):  # noqa: E741
                fid = follower_id(i + 1, l + 1)
                followers.append(fid)
                cluster[fid] = i + 1
                index[fid] = l + 1
                fw[fid] = {follower_id(i + 1, m + 1): float(A_F[l, m]) for m in range(n_f)
                           if m != l and A_F[l, m] > 0}
                anchor[fid] = leaders[i] if g[l] > 0 else None
                gam[fid] = float(g[l])
        return cls(leaders, lw, tuple(followers), cluster, index, fw, anchor, gam)

    @property
    def agents(self) -> tuple[str, ...]:
        return self.leaders + self.followers

    @property
    def generating_leader(self) -> str:
        return self.leaders[0]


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
