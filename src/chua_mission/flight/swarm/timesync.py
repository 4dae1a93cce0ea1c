"""An agent's clock against the ground station's, from MAVLink TIMESYNC round trips (sans-IO).

In a real-time distributed flight every time on the swarm network (each state's time of
validity, the transit's start) is on **the ground station's clock**. Each agent measures its
offset to that clock with the MAVLink TIMESYNC protocol over the swarm network, signed like
every other swarm message: the agent sends ``TIMESYNC(tc1 = 0, ts1 = its own time)``, the
ground station answers at once with ``TIMESYNC(tc1 = its own time, ts1 = the request's ts1)``
(times in ns since the Unix epoch). A reply that arrives at the agent's time ``t3`` gives

- the round trip ``rtt = t3 - ts1``, and
- the offset ``tc1 - (ts1 + t3) / 2`` (ground station minus agent), wrong by at most
  ``rtt / 2`` whatever the asymmetry of the two directions.

:class:`ClockSync` keeps the last :attr:`ClockSync.WINDOW` samples and uses the one with the
shortest round trip (the least queueing: the tightest bound), so a burst of slow replies does
not move the estimate and a clock drift of tens of ppm is followed within the window. A reply
that answers no request of this agent's (another agent's, on a router or multicast network;
one replayed or held back by more than :attr:`ClockSync.MAX_RTT_NS`) is ignored and counted.

The agents' system clocks then need to agree only roughly: within a minute, for MAVLink
signing's timestamps (docs/agents.md, time synchronisation).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

from chua_mission.mavlink import dialect

TIMESYNC_ID = dialect.mavlink.MAVLINK_MSG_ID_TIMESYNC


@dataclass(frozen=True, slots=True)
class ReceivedTimesync:
    """One verified (signed) TIMESYNC of a participant."""

    agent: str  # the sender's name ("gcs" for the ground station)
    tc1: int  # ns: 0 in a request, the responder's time in a reply
    ts1: int  # ns: the requester's time (echoed in the reply)


@dataclass(frozen=True, slots=True)
class SyncSample:
    rtt_ns: int
    offset_ns: int  # ground station minus agent


class ClockSync:
    """The agent's side (see the module). Times are the agent's own clock, ns."""

    WINDOW = 16  # samples kept; the shortest round trip among them is used
    PENDING = 32  # requests remembered for matching their replies
    MAX_RTT_NS = 1_000_000_000  # a reply later than 1 s answers nothing we still trust

    def __init__(self) -> None:
        self._pending: deque[int] = deque(maxlen=self.PENDING)
        self.samples: deque[SyncSample] = deque(maxlen=self.WINDOW)
        self.requests = self.replies = self.unmatched = 0

    def request(self, now_ns: int) -> int:
        """A request at ``now_ns``: the ``ts1`` to send (tc1 = 0). Two requests never share
        a ts1 (the reply is matched on it)."""
        ts1 = int(now_ns)
        if self._pending and ts1 <= self._pending[-1]:
            ts1 = self._pending[-1] + 1
        self._pending.append(ts1)
        self.requests += 1
        return ts1

    def reply(self, tc1: int, ts1: int, now_ns: int) -> bool:
        """A reply ``(tc1, ts1)`` received at ``now_ns``; True if it answered one of our
        requests (and became a sample)."""
        rtt = int(now_ns) - int(ts1)
        if tc1 <= 0 or ts1 not in self._pending or not 0 <= rtt <= self.MAX_RTT_NS:
            self.unmatched += 1
            return False
        self._pending.remove(ts1)  # each request is answered once
        self.samples.append(SyncSample(rtt, int(tc1) - (int(ts1) + int(now_ns)) // 2))
        self.replies += 1
        return True

    @property
    def best(self) -> SyncSample | None:
        """The sample with the shortest round trip in the window (None before any)."""
        return min(self.samples, key=lambda s: s.rtt_ns, default=None)

    @property
    def offset_ns(self) -> int | None:
        """Ground station's clock minus the agent's, ns (None before any reply)."""
        b = self.best
        return None if b is None else b.offset_ns

    @property
    def error_ns(self) -> int | None:
        """The bound on the offset's error, ns: half the best sample's round trip."""
        b = self.best
        return None if b is None else (b.rtt_ns + 1) // 2

    def as_dict(self) -> dict:
        b = self.best
        return {"offset_ms": None if b is None else b.offset_ns / 1e6,
                "error_ms": None if b is None else self.error_ns / 1e6,
                "requests": self.requests, "replies": self.replies,
                "unmatched": self.unmatched}


def refusal(sync: ClockSync, bound_s: float,
            rule: str = "half a control period") -> str | None:
    """Why a real-time START cannot be timed yet (None when it can): no reply at all, or an
    offset known only to more than ``bound_s`` (an agent uses half a control period, or its
    ``--clock-tolerance``; ``rule`` says which)."""
    if sync.offset_ns is None:
        return (f"no TIMESYNC answer from the ground station on the swarm network "
                f"({sync.requests} requests): its clock, which times the flight, is unknown")
    if sync.error_ns > bound_s * 1e9:
        return (f"clock offset to the ground station known only to +-{sync.error_ns / 1e6:.1f} "
                f"ms (best TIMESYNC round trip {2 * sync.error_ns / 1e6:.1f} ms of "
                f"{len(sync.samples)}); the rule is at most {rule}, "
                f"{bound_s * 1e3:g} ms: the swarm network is too slow")
    return None


def answer(rec: ReceivedTimesync, now_ns: int) -> tuple[int, int] | None:
    """The ground station's side: the reply ``(tc1, ts1)`` to a request received at
    ``now_ns`` (its own clock), or None if ``rec`` is not a request."""
    if rec.tc1 != 0:
        return None
    return int(now_ns), int(rec.ts1)
