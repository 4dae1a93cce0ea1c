"""Agent inputs and outputs: the small records through which an agent meets the world.

An agent reads only these (its relative measurements and the rate it received) and returns
only these (its command), so a deployment with one agent process per vehicle can fill them
from the swarm network instead of from the runner (Table info; docs/architecture.md,
'Information allocation is structural').
Units: metres, seconds, mission plane (ENU, x east, y north).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

Vec = np.ndarray  # (2,) mission-plane vector, metres or metres per second


@dataclass(frozen=True, slots=True)
class LeaderRelations:
    """What a leader measures: relative positions p_i - p_j of its leader neighbours j (m)."""

    rel_pos: Mapping[str, Vec]  # neighbour id -> p_i - p_j, (2,)


@dataclass(frozen=True, slots=True)
class FollowerRelations:
    """What a follower measures (Table info): relations to follower neighbours and own leader.

    ``rel_pos[m] = q_l - q_m`` and ``rel_vel[m] = qdot_l - qdot_m`` for follower neighbours m;
    ``leader_rel_pos = q_l - p_i`` and ``leader_rel_vel = qdot_l - pdot_i`` only for an
    anchored follower (None otherwise).
    """

    rel_pos: Mapping[str, Vec]
    rel_vel: Mapping[str, Vec]
    leader_rel_pos: Vec | None = None
    leader_rel_vel: Vec | None = None


@dataclass(frozen=True, slots=True)
class ReceivedRate:
    """One verified CHUA_RATE sample as a leader received it from the swarm network."""

    sdot: float  # m/s, eq:schedule
    seq: int  # sender's sequence number
    sent_time: float  # s, mission time at the sender
    received_at: float  # s, receiver's clock when it arrived
    arrived: bool = False  # CHUA_RATE_FLAGS_ARRIVED
    hold: bool = False  # CHUA_RATE_FLAGS_HOLD


@dataclass(frozen=True, slots=True)
class LeaderCommand:
    """A leader's velocity command (eq:leader) and what went into it."""

    velocity: Vec  # (2,) m/s, mission plane
    sdot_applied: float  # m/s, rate used as feedforward (0 when stale or held)
    rate_stale: bool  # True when the feedforward was dropped because the rate is stale
    error: Vec | None = None  # (2,) tilde p_1 for the generating leader (only it knows r)


@dataclass(frozen=True, slots=True)
class RateSample:
    """The rate the generating leader broadcasts this period (the CHUA_RATE payload)."""

    time: float  # s, mission time of the sample
    seq: int
    sdot: float  # m/s, rate broadcast for the coming control period
    arrived: bool  # s has reached D (t >= T_g)


@dataclass(frozen=True, slots=True)
class FollowerCommand:
    """A follower's acceleration command (eq:follower_law)."""

    acceleration: Vec  # (2,) m/s^2, mission plane
