"""What one agent of a distributed flight keeps of the swarm network (sans-IO bookkeeping).

Its Table-info row only: the newest CHUA_STATE of each neighbour it measures
(:func:`~chua_mission.flight.swarm.sockets.neighbours`); in lockstep also the period (sequence
number, nothing else) of the agents that measure it, and, for a leader, the rates not yet
due. In lockstep each vehicle's simulated time advances only with its own agent's setpoints,
so an agent waits for both: neighbours in either direction stay within one period of each
other and the swarm within its graph's diameter (leaders would otherwise run ahead of their
followers without bound: nothing flows from followers to leaders).

Impaired links in lockstep (``impair``, :mod:`chua_mission.mavlink.impair`): every datagram
still arrives at once and ends the wait for its period (it carries the lockstep clock, as a
setpoint does on the emulator's impaired uplink), but what it says reaches the agent when
its delay in mission time has passed since its time of validity, or never if it was lost:
:meth:`Neighbourhood.release` hands over what is due at the start of each period, so the
laws take each neighbour's newest state that has arrived. Each sender (and leader 1's rate)
has its own seeded stream, drawn in the sender's order, so the flight repeats.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from chua_mission.flight.control.measure import SwarmLayout
from chua_mission.flight.control.records import ReceivedRate
from chua_mission.flight.settings import LOCKSTEP_LATE_S, LOCKSTEP_WATCHDOG_S
from chua_mission.flight.swarm.sockets import GCS, keepers, neighbours
from chua_mission.flight.swarm.wire import ReceivedState

MAX_PREDICT_S = 0.2  # s, farthest a state is predicted back (a clock offset) or, by default,
# forward; an agent predicts its neighbours forward up to their stale timeout
# ([flight] neighbour_timeout_s): a burst of lost states is flown through on dead reckoning
HISTORY = 16  # states kept per neighbour (lockstep: a neighbour is at most one period ahead;
# the delay-compensated laws read up to 13 periods of a neighbour's commands at 50 Hz)


class Neighbourhood:
    """Agent ``aid``'s view of its neighbours. ``to``: who receives this agent's state."""

    def __init__(self, layout: SwarmLayout, aid: str, lockstep: bool,
                 impair: Any = None, horizon: float = MAX_PREDICT_S) -> None:
        self.aid, self.lockstep = aid, lockstep
        self.horizon = horizon  # s, farthest a neighbour's state is predicted forward
        self.nbrs = list(neighbours(layout, aid))
        kept_by = list(keepers(layout, aid))
        self.sync = [j for j in kept_by if j not in self.nbrs] if lockstep else []
        self.to = kept_by + [j for j in self.nbrs if j not in kept_by and lockstep] + [GCS]
        self.states: dict[str, list[ReceivedState]] = {j: [] for j in self.nbrs}
        self.ticks: dict[str, int] = {j: -1 for j in self.sync}
        self.rates: list[ReceivedRate] = []  # lockstep: rates not yet due
        self.lost: dict[str, str] = {}  # neighbour -> why it was dropped
        self.late = False  # the last lockstep wait timed out
        self.waits = 0  # lockstep waits that timed out
        self.watchdog = 0  # of which LOCKSTEP_WATCHDOG_S ones (a neighbour silent in wall time)
        self.predicted = 0  # states predicted forward (real time)
        self.used: dict[str, int] = {}  # measured(): the period of each neighbour's state
        # lockstep over impaired links: one impairment per sender and for the rate; the
        # newest period each one's datagrams carried (their content may still be on its way)
        self.imp: dict[str, Any] = {}
        self.carried: dict[str, int] = {j: -1 for j in self.nbrs}
        self.rate_carried = -1
        if impair is not None:
            from chua_mission.mavlink.impair import Impairment

            self.imp = {j: Impairment(impair, f"{j}>{aid}", (j, aid)) for j in self.nbrs}
            self.imp["rate"] = Impairment(impair, f"rate>{aid}",
                                          (layout.generating_leader, aid))

    def arrive(self, rec: ReceivedState) -> None:
        """A neighbour's (or measuring agent's) state off the network."""
        imp = self.imp.get(rec.agent)
        if imp is None:
            self.keep(rec)
            return
        self.carried[rec.agent] = max(self.carried[rec.agent], rec.seq)
        imp.offer(rec, rec.t)

    def arrive_rate(self, rec: ReceivedRate) -> None:
        """Lockstep: leader 1's rate off the network (applied in its own period)."""
        imp = self.imp.get("rate")
        if imp is None:
            self.rates.append(rec)
            return
        self.rate_carried = max(self.rate_carried, rec.seq)
        imp.offer(rec, rec.sent_time)

    def release(self, t: float) -> None:
        """Impaired links: what has arrived by mission time ``t`` (see the module)."""
        for j, imp in self.imp.items():
            for rec in imp.due(t):
                if j == "rate":
                    self.rates.append(replace(rec, received_at=t))
                else:
                    self.keep(rec)

    def impair_counts(self) -> dict[str, Any] | None:
        if not self.imp:
            return None
        from chua_mission.mavlink.impair import ImpairCounts

        total = ImpairCounts()
        out: dict[str, Any] = {}
        for j, imp in sorted(self.imp.items()):
            out[j] = imp.counts.as_dict()
            total.add(imp.counts)
        out["total"] = total.as_dict()
        return out

    @property
    def senders(self) -> list[str]:
        """The agents whose CHUA_STATE this one takes from the network."""
        return self.nbrs + self.sync

    def keep(self, rec: ReceivedState) -> None:
        hist = self.states.get(rec.agent)
        if hist is None:  # an agent that measures this one: its period only
            self.ticks[rec.agent] = max(self.ticks[rec.agent], rec.seq)
            return
        if hist and rec.seq <= hist[-1].seq:  # late or doubled (an impaired link)
            if any(st.seq == rec.seq for st in hist):
                return  # a duplicate: never used twice
            i = len(hist)
            while i and hist[i - 1].seq > rec.seq:
                i -= 1
            hist.insert(i, rec)  # in order of period: the newest stays the last
        else:
            hist.append(rec)
        if len(hist) > HISTORY:
            del hist[0]

    def newest(self, j: str, seq: int | None = None) -> ReceivedState | None:
        """Neighbour ``j``'s state of period ``seq`` (its newest with None)."""
        hist = self.states[j]
        if not hist:
            return None
        if seq is None:
            return hist[-1]
        return next((st for st in reversed(hist) if st.seq == seq), None)

    def commands(self, j: str, seq: int, J: int) -> tuple[np.ndarray, np.ndarray]:
        """Neighbour ``j``'s commands of the ``J`` periods before its period ``seq`` (each
        CHUA_STATE carries the one applied in the period before it), newest first, and its
        velocities at those periods' samples: two (J, 2) arrays, zeros where not heard."""
        by_seq = {st.seq: st for st in self.states[j]}
        u, v = np.zeros((J, 2)), np.zeros((J, 2))
        for i in range(1, J + 1):
            carrier, sample = by_seq.get(seq - i + 1), by_seq.get(seq - i)
            if carrier is not None and np.isfinite(carrier.cmd).all():
                u[i - 1] = carrier.cmd
            if sample is not None:
                v[i - 1] = sample.vel
        return u, v

    def ready(self, k: int, last_rate: ReceivedRate | None, leader: bool) -> bool:
        """Lockstep: every kept neighbour's state of period ``k`` is here (and, for a
        leader, rate ``k``), and every agent measuring this one has reached ``k``."""
        if self.imp:  # impaired: the datagrams of period k have come, whatever they said
            if any(self.carried[j] < k for j in self.nbrs if j not in self.lost):
                return False
        elif any(self.newest(j, k) is None for j in self.nbrs if j not in self.lost):
            return False
        if any(self.ticks[j] < k for j in self.sync):
            return False
        if leader:
            return self.rate_carried >= k or any(r.seq >= k for r in self.rates) or (
                last_rate is not None and last_rate.seq >= k)
        return True

    async def wait(self, ready: Callable[[], bool], changed: asyncio.Event,
                   interrupted: Callable[[], bool]) -> None:
        """Wait for ``ready()``: up to LOCKSTEP_WATCHDOG_S of wall time (lockstep only: the
        neighbours' simulated time stands still while they are paused), LOCKSTEP_LATE_S while
        already late (a neighbour that never answered)."""
        deadline = time.monotonic() + (LOCKSTEP_LATE_S if self.late else LOCKSTEP_WATCHDOG_S)
        while not ready():
            left = deadline - time.monotonic()
            if left <= 0 or interrupted():
                self.waits += 1
                self.watchdog += left <= 0 and not self.late
                self.late = True
                return
            changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(changed.wait(), left)
        self.late = False

    def due_rates(self, k: int) -> list[ReceivedRate]:
        """Lockstep: the rates of periods up to ``k``, in order (leader 1 may already have
        sent the next period's, as its own period ended first): every leader applies the
        rate of its period, as in the centralised runner."""
        due = sorted((r for r in self.rates if r.seq <= k), key=lambda r: r.seq)
        self.rates = [r for r in self.rates if r.seq > k]
        return due

    def stale(self, t: float, limit: float) -> list[str]:
        """Neighbours whose newest state is older than ``limit`` at time ``t`` (one never
        heard from: ``limit`` after the start), or holds."""
        out = []
        for j in self.nbrs:
            if j in self.lost:
                continue
            st = self.newest(j)
            t_j = 0.0 if st is None else st.t  # never heard: measured from the start
            if t - t_j > limit or (st is not None and st.hold):
                out.append(j)
        return out

    def unheard(self) -> list[str]:
        """Live neighbours not heard from yet (real time, the transit's first periods)."""
        return [j for j in self.nbrs if j not in self.lost and not self.states[j]]

    def measured(self, own_pos: np.ndarray, own_vel: np.ndarray, t_valid: float, k: int
                 ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """(positions, velocities) by agent id: this agent's and its live neighbours'. In
        lockstep the neighbours' states of period ``k``; in real time (and in lockstep over
        impaired links) their newest, dead-reckoned to ``t_valid`` with their velocity (by
        their time of validity; forward at most ``horizon``, back at most MAX_PREDICT_S)."""
        pos = {self.aid: own_pos}
        vel = {self.aid: own_vel}
        self.used = {}  # the period of each neighbour's state used
        for j in self.nbrs:
            if j in self.lost:
                continue
            st = (self.newest(j, k) if self.lockstep else None) or self.newest(j)
            self.used[j] = st.seq
            dt = t_valid - st.t
            if dt != 0.0 and (not self.lockstep or self.imp):  # an older state: predicted
                dt = min(max(dt, -MAX_PREDICT_S), self.horizon)
                pos[j] = st.pos + st.vel * dt
                self.predicted += 1
            else:
                pos[j] = st.pos
            vel[j] = st.vel
        return pos, vel
