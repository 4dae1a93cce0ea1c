"""Delay-compensated law inputs in a flight: the runner's and each agent's predictor.

With ``[flight] delay_compensation = true`` the laws get, instead of the sampled states, the
states predicted over the delay from a sample to its command's effect (telemetry age + link +
vehicle dead time, :func:`chua_mission.check.inner.delay`, the delay the check models), by
:mod:`chua_mission.model.lookahead` from each vehicle's identified inner loop and the commands
already sent: the centralised runner holds every vehicle's; an agent of a distributed flight
its own, and its neighbours' from their CHUA_STATE (each carries the command the neighbour
applied in the previous period). Followers' setpoints then carry their predicted velocity
and their identified drag at it (:class:`~chua_mission.flight.control.setpoints.Outputs`
``compensated``), and the predictor models them so (``axis_model``'s ``compensated``).
Only the laws' inputs change (the laws are :mod:`chua_mission.model.laws`); logs, errors and
setpoints use the measured states.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from chua_mission.check.inner import delay
from chua_mission.model.lookahead import AxisModel, Lookahead, profile_axis_model, profile_lag


def horizon_s(profile: Any, rate_hz: float) -> float:
    """The delay one agent's state is predicted over, s (the check's)."""
    return delay(profile, rate_hz, profile.latency_s).total


def lookahead(ids: Sequence[str], leaders: set[str] | Sequence[str], spec: Mapping[str, Any],
              rate_hz: float) -> Lookahead:
    """A predictor over agents ``ids`` (``spec``: id -> fleet agent with its ``profile``);
    of each delay the link and the dead time lie after the tick that sends the command."""
    period = 1.0 / rate_hz
    model = AxisModel.of([profile_axis_model(spec[a].profile, a in leaders, period, True)
                          for a in ids])
    dl = [delay(spec[a].profile, rate_hz, spec[a].profile.latency_s) for a in ids]
    return Lookahead(model, np.array([d.total for d in dl]), period,
                     np.array([d.link_s + d.dead_time_s for d in dl]),
                     np.array([profile_lag(spec[a].profile, a in leaders) for a in ids]))


class AgentLookahead:
    """The predictor of one agent of a distributed flight: its own state from its own
    commands, each neighbour's from the commands its CHUA_STATE carried
    (:meth:`~chua_mission.flight.swarm.neighbours.Neighbourhood.commands`)."""

    def __init__(self, aid: str, nbrs: Sequence[str], leaders: set[str] | Sequence[str],
                 spec: Mapping[str, Any], rate_hz: float) -> None:
        self.ids = [aid, *nbrs]
        self.look = lookahead(self.ids, leaders, spec, rate_hz)

    def predict(self, pos: Mapping[str, np.ndarray], vel: Mapping[str, np.ndarray],
                hood: Any, seq: Mapping[str, int]) -> tuple[dict[str, np.ndarray],
                                                            dict[str, np.ndarray]]:
        """The measured ``pos``, ``vel`` (this agent's and its live neighbours') predicted
        over each one's delay; ``seq``: the period of each neighbour's state used."""
        J = self.look.past.shape[0]  # every period one command (the agent's own pace)
        X, V = np.zeros((len(self.ids), 2)), np.zeros((len(self.ids), 2))
        for c, j in enumerate(self.ids):
            if j in pos:
                X[c], V[c] = pos[j], vel[j]
            if c and j in seq:
                self.look.past[:, c], self.look.past_v[:, c] = hood.commands(j, seq[j], J)
        Xp, Vp = self.look.predict(X, V)
        return ({j: Xp[c] for c, j in enumerate(self.ids) if j in pos},
                {j: Vp[c] for c, j in enumerate(self.ids) if j in pos})

    def sent(self, command: np.ndarray) -> None:
        """This agent's command of the period (the neighbours' come with their states), as its
        CHUA_STATE carries it (float32: the centralised runner predicts the same)."""
        u = np.zeros((len(self.ids), 2))
        u[0] = np.asarray(command, dtype=np.float32)
        self.look.sent(u)
