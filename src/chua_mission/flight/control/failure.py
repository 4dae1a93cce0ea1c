"""The failure policy's rule ``continue``: may the swarm fly on without some of its agents?

Yes if the leader graph without them stays connected and every follower component keeps an
anchor (:func:`~chua_mission.model.graphs.reduce_graphs`). One rule for the ground station,
whose vehicles fail (:func:`chua_mission.flight.ground.safety.apply_failure_policy`), and the
onboard agent, whose neighbours go stale (``OnboardAgent.policy``).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from chua_mission.model.graphs import reduce_graphs
from chua_mission.model.layout import SwarmLayout


def cannot_continue(layout: SwarmLayout, mission: Any, gone: Iterable[str]) -> str | None:
    """Why the swarm cannot fly on without the agents ``gone``, or None if it can."""
    gone = list(gone)
    fl = [layout.index_of[a] - 1 for a in gone if a in layout.leaders]
    ff = [(layout.cluster_of[a] - 1, layout.index_of[a] - 1) for a in gone
          if a in layout.followers]
    red = reduce_graphs(mission.leader_graph, mission.follower_graph, mission.gamma_array, fl, ff)
    return None if red.ok else "; ".join(red.reasons)
