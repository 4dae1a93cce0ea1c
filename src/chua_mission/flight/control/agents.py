"""Flight agents: one object per vehicle, holding exactly what the paper's Table info allows.

docs/architecture.md, 'Information allocation is structural'. Each class is constructed with, and
can reach, only the data its row of Table info lists:

==================  =====================================  ==========================  ===========
agent               stores                                 measures                    receives
==================  =====================================  ==========================  ===========
GeneratingLeader    p_s, p_goal, sigma_1, sigma_1-sigma_j,  own position (waypoint      --
                    oscillator parameters, xi(0)            frame), rel. pos. of
                                                            leader neighbours
Leader (i >= 2)     u, sigma_i-sigma_j                      rel. pos. of leader         sdot
                                                            neighbours
Follower            rho_l (anchored only), rho_l-rho_m      rel. pos./vel. to follower  --
                                                            neighbours (and own leader
                                                            if anchored)
==================  =====================================  ==========================  ===========

Inputs reach an agent through small frozen records (:class:`LeaderRelations`,
:class:`FollowerRelations`, :class:`ReceivedRate`) built by a
:class:`~chua_mission.flight.control.measure.MeasurementProvider` that hands each agent its allowed
relations only, so the onboard agent (``flight/onboard/agent.py``, one process per vehicle)
feeds the same objects from the swarm network (``flight/swarm/neighbours.py``) as the runner
does. Every class uses ``__slots__``: no attribute can be attached to an agent after
construction.

The commands are the model's per-agent laws (docs/architecture.md, 'One law, two uses'):
:func:`chua_mission.model.laws.leader_velocity` (eq:leader) and
:func:`chua_mission.model.laws.follower_acceleration` (eq:follower_law). The generating leader
advances the reference with :class:`chua_mission.flight.control.reference.ReferenceGenerator`
(eq:reference, eq:schedule, eq:chua): the model's oscillator stepper and rate, the same code
the ideal simulation integrates.

Units: metres, seconds, the mission plane (local ENU about the mission origin, x east, y north).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from chua_mission.flight.control.records import (
    FollowerCommand,
    FollowerRelations,
    LeaderCommand,
    LeaderRelations,
    RateSample,
    ReceivedRate,
)
from chua_mission.model import laws

if TYPE_CHECKING:
    from chua_mission.flight.control.reference import ReferenceGenerator

Vec = np.ndarray  # (2,) mission-plane vector, metres or metres per second

__all__ = ["GeneratingLeader", "Leader", "Follower", "LeaderRelations", "FollowerRelations",
           "ReceivedRate", "LeaderCommand", "FollowerCommand", "RateSample", "build_agent",
           "build_agents", "FollowerGroups"]


def _wire(sdot: float) -> float:
    """The rate as CHUA_RATE carries it (float32): leader 1 applies the very value it sends,
    so every leader's feedforward is bit-identical."""
    return float(np.float32(sdot))


def _stack(ids: tuple[str, ...], values: Mapping[str, Vec], what: str) -> np.ndarray:
    """Neighbour values in the agent's neighbour order, (k, 2); a missing one is an error."""
    if set(values) != set(ids):
        raise ValueError(f"{what}: measurements for {sorted(values)}, neighbours are {list(ids)}")
    if not ids:
        return np.zeros((0, 2))
    return np.array([values[j] for j in ids], dtype=float).reshape(len(ids), 2)


class GeneratingLeader:
    """Leader 1: holds the endpoints and the oscillator, generates and broadcasts sdot.

    Constructed with p_s and p_goal as read back from its own autopilot's mission, its station
    offset sigma_1, the differences sigma_1 - sigma_j to its leader neighbours with their
    weights a_1j, the gains k_c, k_g, and a :class:`ReferenceGenerator` carrying the
    oscillator parameters and xi(0). Each control period :meth:`step` advances the reference by
    one period, computes u, s, sdot, r and the velocity command of eq:leader with the pinning
    term -k_g (p_1 - r - sigma_1), and returns the rate sample to broadcast.
    """

    __slots__ = ("agent_id", "p_s", "p_goal", "sigma", "_nbrs", "_sigma_diff", "_weights",
                 "k_c", "k_g", "_reference", "_seq")

    def __init__(self, agent_id: str, p_s: Vec, p_goal: Vec, sigma: Vec,
                 sigma_diff: Mapping[str, Vec], weights: Mapping[str, float], k_c: float,
                 k_g: float, reference: ReferenceGenerator):
        self.agent_id = agent_id
        self.p_s = np.asarray(p_s, dtype=float).reshape(2)
        self.p_goal = np.asarray(p_goal, dtype=float).reshape(2)
        self.sigma = np.asarray(sigma, dtype=float).reshape(2)
        self._nbrs = tuple(sorted(sigma_diff))
        self._sigma_diff = _stack(self._nbrs, sigma_diff, "sigma_diff")  # (k, 2)
        self._weights = np.array([float(weights[j]) for j in self._nbrs])  # (k,)
        self.k_c = float(k_c)
        self.k_g = float(k_g)
        if not np.allclose(reference.p_s, self.p_s) or not np.allclose(
                reference.p_goal, self.p_goal):
            raise ValueError("the reference generator must be built on this agent's endpoints")
        self._reference = reference
        self._seq = 0

    @property
    def neighbours(self) -> tuple[str, ...]:
        return self._nbrs

    @property
    def u(self) -> Vec:
        """Unit route direction (eq:reference)."""
        return self._reference.u

    @property
    def s(self) -> float:
        """Distance travelled along the route, m (eq:reference)."""
        return self._reference.s

    @property
    def reference_position(self) -> Vec:
        """r = p_s + u s (eq:reference), m."""
        return self._reference.r

    def point_rate(self) -> float:
        """sdot(t) at the current sample, m/s (for logs and metrics; the broadcast value is
        the period average, see :mod:`chua_mission.flight.control.reference`)."""
        return self._reference.point_rate()

    @property
    def T_g(self) -> float | None:
        """Goal time (first time s = D), s, once reached."""
        return self._reference.T_g

    def start_rate(self) -> RateSample:
        """The rate for the first control period, before any :meth:`step` (t = 0)."""
        return RateSample(0.0, self._seq, _wire(self._reference.period_rate()),
                          self._reference.arrived)

    def step(self, own_position: Vec, relations: LeaderRelations, sdot: float
             ) -> LeaderCommand:
        """Velocity command for the period that starts now (eq:leader).

        ``own_position`` is p_1 in the waypoint frame (m), ``sdot`` the rate this leader
        broadcast for the period (from :meth:`start_rate` or the previous :meth:`advance`).
        """
        rel = _stack(self._nbrs, relations.rel_pos, "rel_pos")  # (k, 2)
        pin_error = np.asarray(own_position, dtype=float) - self._reference.r - self.sigma
        v = laws.leader_velocity(self.u, sdot, rel, self._sigma_diff, self._weights,
                                 self.k_c, self.k_g, pin_error)
        return LeaderCommand(np.asarray(v, dtype=float), float(sdot), False, pin_error)

    def advance(self, dt: float) -> RateSample:
        """Integrate oscillator and schedule over one control period of ``dt`` s.

        Returns the rate sample for the next period (the value to broadcast as CHUA_RATE).
        """
        self._reference.advance(dt)
        self._seq += 1
        return RateSample(self._reference.t, self._seq, _wire(self._reference.period_rate()),
                          self._reference.arrived)


def drop_neighbour(agent: Any, j: str) -> None:
    """Remove neighbour ``j`` (a failed vehicle) from ``agent``'s law: its relation, offset
    and weight leave the sums (the failure policy ``continue``, on graphs checked to stay
    connected and anchored without it)."""
    keep = [n != j for n in agent._nbrs]
    if all(keep):
        return
    offsets = "_rho_diff" if hasattr(agent, "_rho_diff") else "_sigma_diff"
    agent._nbrs = tuple(n for n, k in zip(agent._nbrs, keep, strict=True) if k)
    setattr(agent, offsets, getattr(agent, offsets)[np.array(keep)])
    agent._weights = agent._weights[np.array(keep)]


class Leader:
    """Leader i >= 2: stores u and sigma_i - sigma_j, receives sdot, commands eq:leader.

    It has no route endpoints, no reference position and no oscillator; the only in-flight
    input besides its relative measurements is the :class:`ReceivedRate`. When the newest rate
    is older than ``rate_timeout`` (s) the feedforward drops to zero and the command says
    ``rate_stale`` (the consensus term keeps holding the leader formation). With
    ``extrapolate`` a rate older than the period (a late or lost CHUA_RATE) is extrapolated
    to the period's time along the slope of the two newest received (:func:`extrapolated`);
    without, the newest as it came (the paper's).
    """

    __slots__ = ("agent_id", "u", "_nbrs", "_sigma_diff", "_weights", "k_c", "rate_timeout",
                 "_last_rate", "_stale_reported", "_prev_rate", "extrapolate")

    def __init__(self, agent_id: str, u: Vec, sigma_diff: Mapping[str, Vec],
                 weights: Mapping[str, float], k_c: float, rate_timeout: float,
                 extrapolate: bool = False):
        self.agent_id = agent_id
        self.u = np.asarray(u, dtype=float).reshape(2)
        if not math.isclose(float(np.linalg.norm(self.u)), 1.0, rel_tol=1e-9):
            raise ValueError(f"u = {self.u}: must be a unit vector")
        self._nbrs = tuple(sorted(sigma_diff))
        self._sigma_diff = _stack(self._nbrs, sigma_diff, "sigma_diff")  # (k, 2)
        self._weights = np.array([float(weights[j]) for j in self._nbrs])  # (k,)
        self.k_c = float(k_c)
        if not rate_timeout > 0:
            raise ValueError(f"rate_timeout = {rate_timeout}: must be > 0")
        self.rate_timeout = float(rate_timeout)
        self._last_rate: ReceivedRate | None = None
        self._prev_rate: ReceivedRate | None = None  # the one before it (extrapolation)
        self._stale_reported = False
        self.extrapolate = bool(extrapolate)

    @property
    def neighbours(self) -> tuple[str, ...]:
        return self._nbrs

    def receive(self, rate: ReceivedRate) -> None:
        """Accept a verified rate sample; older sequence numbers than the newest are ignored."""
        if self._last_rate is None or rate.seq > self._last_rate.seq:
            self._prev_rate, self._last_rate = self._last_rate, rate

    @property
    def last_rate(self) -> ReceivedRate | None:
        return self._last_rate

    def rate_is_stale(self, now: float) -> bool:
        r = self._last_rate
        return r is None or now - r.received_at > self.rate_timeout

    def step(self, now: float, relations: LeaderRelations) -> LeaderCommand:
        """Velocity command (eq:leader with b_i = 0) at time ``now`` (s, receiver clock)."""
        rel = _stack(self._nbrs, relations.rel_pos, "rel_pos")  # (k, 2)
        stale = self.rate_is_stale(now)
        r = self._last_rate
        sdot = 0.0 if (stale or r is None or r.hold) else r.sdot
        if self.extrapolate and sdot and not r.arrived:
            sdot = extrapolated(r, self._prev_rate, now, self.rate_timeout)
        v = laws.leader_velocity(self.u, sdot, rel, self._sigma_diff, self._weights, self.k_c)
        return LeaderCommand(np.asarray(v, dtype=float), float(sdot), stale)


EXTRAPOLATE_AFTER_S = 1e-3  # s: a rate this much older than the period is extrapolated


def extrapolated(r: ReceivedRate, prev: ReceivedRate | None, now: float,
                 horizon: float) -> float:
    """The rate ``r`` (leader 1's of its time ``r.sent_time``) extrapolated to ``now`` (s,
    the receiver's period time on the flight's shared clock) along the slope from ``prev``,
    the one received before it, at most ``horizon`` s ahead; never below zero. A rate of
    the period itself (a clean link), or without an older one, is ``r.sdot`` as it came."""
    age = now - r.sent_time
    if prev is None or not age > EXTRAPOLATE_AFTER_S or not r.sent_time > prev.sent_time:
        return r.sdot
    slope = (r.sdot - prev.sdot) / (r.sent_time - prev.sent_time)
    return max(0.0, r.sdot + slope * min(age, horizon))


class Follower:
    """Follower l of a cluster: spring-damper law eq:follower_law on relative measurements.

    Stores rho_l - rho_m for its follower neighbours and, if anchored (gamma_l > 0), its own
    offset rho_l; measures relative position and velocity to its neighbours (and its leader if
    anchored). It receives nothing: no r, no sdot, no oscillator state.
    """

    __slots__ = ("agent_id", "_nbrs", "_rho_diff", "_weights", "k_s", "c_s", "gamma", "k_p",
                 "c_p", "rho")

    def __init__(self, agent_id: str, rho_diff: Mapping[str, Vec], weights: Mapping[str, float],
                 k_s: float, c_s: float, gamma: float = 0.0, k_p: float = 0.0, c_p: float = 0.0,
                 rho: Vec | None = None):
        self.agent_id = agent_id
        self._nbrs = tuple(sorted(rho_diff))
        self._rho_diff = _stack(self._nbrs, rho_diff, "rho_diff")  # (k, 2)
        self._weights = np.array([float(weights[j]) for j in self._nbrs])  # (k,)
        self.k_s, self.c_s = float(k_s), float(c_s)
        self.gamma = float(gamma)
        self.k_p, self.c_p = float(k_p), float(c_p)
        if self.gamma > 0 and rho is None:
            raise ValueError(f"{agent_id}: an anchored follower needs its offset rho")
        self.rho = None if self.gamma == 0 else np.asarray(rho, dtype=float).reshape(2)

    @property
    def neighbours(self) -> tuple[str, ...]:
        return self._nbrs

    @property
    def anchored(self) -> bool:
        return self.gamma > 0

    def step(self, relations: FollowerRelations) -> FollowerCommand:
        """Acceleration command of eq:follower_law, m/s^2."""
        rel_p = _stack(self._nbrs, relations.rel_pos, "rel_pos")  # (k, 2)
        rel_v = _stack(self._nbrs, relations.rel_vel, "rel_vel")  # (k, 2)
        if self.anchored:
            if relations.leader_rel_pos is None or relations.leader_rel_vel is None:
                raise ValueError(f"{self.agent_id}: anchored follower needs its leader relation")
            a = laws.follower_acceleration(
                rel_p, rel_v, self._rho_diff, self._weights, self.k_s, self.c_s,
                self.gamma, self.k_p, self.c_p, relations.leader_rel_pos,
                relations.leader_rel_vel, self.rho)
        else:
            if relations.leader_rel_pos is not None or relations.leader_rel_vel is not None:
                raise ValueError(f"{self.agent_id}: a non-anchored follower measures no leader")
            a = laws.follower_acceleration(rel_p, rel_v, self._rho_diff, self._weights,
                                           self.k_s, self.c_s)
        return FollowerCommand(np.asarray(a, dtype=float))


class FollowerGroups:
    """Every follower's eq:follower_law in a few calls instead of one per agent (the
    centralised runner, which measures every vehicle, evaluates them all each period).

    Followers with the same number of neighbours, anchoring and gains form a group, and one
    :func:`~chua_mission.model.laws.follower_acceleration` call over the group's leading
    axis, each row with its own stored data (offsets rho_l - rho_m and rho_l, weights),
    gives each member the very numbers its :meth:`Follower.step` gives (tested bit for
    bit): each reads only the rows of the neighbours its row of Table info names. ``ids``:
    the agent order of the position arrays (``layout.agents``).
    """

    def __init__(self, layout, followers: list[Follower], ids: list[str]) -> None:
        row = {a: j for j, a in enumerate(ids)}
        groups: dict[tuple, list[Follower]] = {}
        for a in followers:
            key = (len(a.neighbours), a.anchored, a.k_s, a.c_s, a.gamma, a.k_p, a.c_p)
            groups.setdefault(key, []).append(a)
        nl = len(layout.leaders)
        self.groups = []
        for members in groups.values():
            a = members[0]
            k = len(a.neighbours)
            own = np.array([row[x.agent_id] for x in members])  # (c,)
            nbr = np.array([[row[m] for m in x.neighbours] for x in members],
                           dtype=int).reshape(len(members), k)  # (c, k)
            lead = (np.array([row[layout.anchor_of[x.agent_id]] for x in members])
                    if a.anchored else None)
            data = (np.array([x._rho_diff for x in members]).reshape(len(members), k, 2),
                    np.array([x._weights for x in members]).reshape(len(members), k),
                    np.array([x.rho for x in members]) if a.anchored else None)
            self.groups.append((a, own, nbr, lead, own - nl, data))

    def step(self, P: np.ndarray, V: np.ndarray, out: np.ndarray) -> None:
        """Accelerations (m/s^2) of every follower into ``out`` (rows in follower order, as
        ``ids[nl:]``) from mission-plane positions P and velocities V, (n, 2) in ``ids``
        order."""
        for a, own, nbr, lead, dst, (rho_diff, weights, rho) in self.groups:
            q, w = P[own], V[own]  # (c, 2)
            rel_p = q[:, None, :] - P[nbr]  # (c, k, 2)
            rel_v = w[:, None, :] - V[nbr]
            if lead is None:
                out[dst] = laws.follower_acceleration(rel_p, rel_v, rho_diff, weights,
                                                      a.k_s, a.c_s)
            else:
                out[dst] = laws.follower_acceleration(
                    rel_p, rel_v, rho_diff, weights, a.k_s, a.c_s, a.gamma, a.k_p,
                    a.c_p, q - P[lead], w - V[lead], rho)


def build_agent(layout, aid: str, sigma: np.ndarray, rho: np.ndarray, gains, *,
                reference: ReferenceGenerator | None = None, u: Vec | None = None,
                rate_timeout: float = 0.1, extrapolate: bool = False
                ) -> GeneratingLeader | Leader | Follower:
    """The agent ``aid`` of ``layout`` (a :class:`~.measure.SwarmLayout`),
    handed only its row of Table info: the generating leader its ``reference`` (built on the
    endpoints read back from its own autopilot), a leader the route direction ``u``, a
    follower neither.

    sigma: (N_L, 2) leader station offsets, m; rho: (n-1, 2) follower offsets, m; gains: a
    :class:`chua_mission.model.laws.Gains`; rate_timeout: s; extrapolate: a leader
    extrapolates a late rate (:class:`Leader`).
    """
    sigma = np.asarray(sigma, dtype=float)
    rho = np.asarray(rho, dtype=float)
    if aid in layout.leader_weights:
        i = layout.index_of[aid] - 1
        nbrs = layout.leader_weights[aid]
        sdiff = {j: sigma[i] - sigma[layout.index_of[j] - 1] for j in nbrs}
        if aid == layout.generating_leader:
            if reference is None:
                raise ValueError(f"{aid}: the generating leader needs its reference generator")
            return GeneratingLeader(aid, reference.p_s, reference.p_goal, sigma[i], sdiff,
                                    nbrs, gains.k_c, gains.k_g, reference)
        if u is None:
            raise ValueError(f"{aid}: a leader needs the route direction u")
        return Leader(aid, np.asarray(u, dtype=float).copy(), sdiff, nbrs, gains.k_c,
                      rate_timeout, extrapolate)
    ell = layout.index_of[aid] - 1
    nbrs = layout.follower_weights[aid]
    rdiff = {m: rho[ell] - rho[layout.index_of[m] - 1] for m in nbrs}
    g = layout.gamma[aid]
    return Follower(aid, rdiff, nbrs, gains.k_s, gains.c_s, g, gains.k_p if g > 0 else 0.0,
                    gains.c_p if g > 0 else 0.0, rho[ell] if g > 0 else None)


def build_agents(layout, sigma: np.ndarray, rho: np.ndarray, gains, reference: ReferenceGenerator,
                 rate_timeout: float, extrapolate: bool = False
                 ) -> dict[str, GeneratingLeader | Leader | Follower]:
    """One agent per id of ``layout``, each handed only its row of Table info
    (:func:`build_agent`); ``reference``: leader 1's generator, built on the endpoints read
    back from leader 1's autopilot."""
    return {aid: build_agent(layout, aid, sigma, rho, gains, reference=reference,
                             u=reference.u, rate_timeout=rate_timeout,
                             extrapolate=extrapolate)
            for aid in layout.agents}
