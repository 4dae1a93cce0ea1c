"""Who measures whom in a swarm: the agents' ids, the leader and follower graphs, the anchors.

:class:`SwarmLayout` is the mission's Table-info coupling by agent id (leaders ``L1`` ..
``L{N_L}``, ``L1`` generates the rate; followers ``F{i}.{l}``). :func:`neighbours` is an
agent's row (whose states it measures), :func:`keepers` its column (who measures it): the flight
layer routes swarm-network messages by them and the check budgets the swarm radio by them.
Pure data, no I/O.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np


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


def neighbours(layout: SwarmLayout, aid: str) -> tuple[str, ...]:
    """The agents whose states ``aid`` measures (its Table-info row)."""
    if aid in layout.leader_weights:
        return tuple(layout.leader_weights[aid])
    lead = layout.anchor_of[aid]
    return tuple(layout.follower_weights[aid]) + ((lead,) if lead else ())


def keepers(layout: SwarmLayout, aid: str) -> tuple[str, ...]:
    """The agents that measure ``aid`` (the receivers of its state)."""
    return tuple(a for a in layout.agents if a != aid and aid in neighbours(layout, a))
