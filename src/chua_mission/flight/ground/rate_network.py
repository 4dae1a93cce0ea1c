"""The swarm network of a centralised flight: leader 1's signed CHUA_RATE to every leader.

One UDP socket on 127.0.0.1 per receiving leader (each with its own
:class:`~..swarm.ratelink.RateFilter`: signature, replay, sender, sequence) and one
sending socket; what every leader receives goes to its agent, which applies its own
staleness rule. The frames are written to the ``swarm-rate`` tlog (as sent).

With the flight's ``impair`` (:mod:`chua_mission.mavlink.impair`) each receiver's link loses,
delays, reorders and duplicates datagrams: in lockstep in mission time (what is due goes out
at each period's send, and the period waits for exactly that), otherwise in wall time.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from typing import Any

from chua_mission.flight.control.agents import Leader
from chua_mission.flight.control.records import ReceivedRate
from chua_mission.flight.ground.state import Flight
from chua_mission.flight.settings import LOCKSTEP_LATE_S, LOCKSTEP_WATCHDOG_S
from chua_mission.flight.swarm.ratelink import (
    RateFilter,
    RateReceiverProtocol,
    RateSender,
    new_flight_id,
)


class SwarmNetwork:
    """Leader 1's rate to the other leaders, over real UDP sockets."""

    def __init__(self, f: Flight) -> None:
        self.f = f
        self.receivers: dict[str, tuple[Any, RateFilter, tuple[str, int]]] = {}
        self.seen: dict[str, int] = {}
        self.late = False  # lockstep: the last wait for a delivery gave up
        self.event = asyncio.Event()
        self.sock: Any = None
        self.sender: RateSender | None = None
        self.expect: tuple[int, list[str]] = (-1, [])
        self._due: dict[str, int] = {}  # impaired: receiver -> newest seq sent this period
        self.tlog: Any = None
        self.impaired: Any = None  # mavlink.impair.ImpairedSender when the links are impaired
        # binds every CHUA_RATE to this flight: a frame of an earlier flight (same key or not)
        # is rejected and moves no receiver's replay state
        self.flight_id = new_flight_id()

    async def open(self) -> None:
        f = self.f
        loop = asyncio.get_running_loop()
        gl_sid = f.spec[f.layout.generating_leader].system_id
        for lid in f.layout.leaders[1:]:
            filt = RateFilter(f.key, gl_sid, f.mission_clock, flight_id=self.flight_id,
                              max_rate_hz=f.settings.rate_hz)
            tr, _ = await loop.create_datagram_endpoint(
                lambda filt=filt, lid=lid: RateReceiverProtocol(
                    filt, lambda r, lid=lid: self.deliver(lid, r)),
                local_addr=("127.0.0.1", 0))
            self.receivers[lid] = (tr, filt, tr.get_extra_info("sockname")[:2])
        self.sock, _ = await loop.create_datagram_endpoint(
            asyncio.DatagramProtocol, local_addr=("127.0.0.1", 0))
        self.tlog = f.log.tlog("swarm-rate").write
        self.sender = RateSender(f.key, gl_sid, flight_id=self.flight_id)
        if f.impair is not None:
            from chua_mission.mavlink.impair import ImpairedSender

            self.impaired = ImpairedSender(f.impair, "swarm-rate", self._sendto,
                                           ends=(f.layout.generating_leader,),
                                           lockstep=f.lockstep)
        f.event("swarm-network", flight_id=f"{self.flight_id:016x}",
                receivers=sorted(self.receivers))

    def deliver(self, lid: str, r: ReceivedRate) -> None:
        agent = self.f.agents.get(lid)
        if isinstance(agent, Leader):
            agent.receive(r)
        self.seen[lid] = max(self.seen.get(lid, -1), r.seq)  # impaired links reorder
        self.event.set()

    def send(self, sample: Any) -> None:
        """Leader 1 sends the rate of the coming period (signed CHUA_RATE). It is sent as
        soon as leader 1 has integrated that period, i.e. at the end of the previous one, so
        it has arrived when the period starts. If leader 1's own vehicle has failed, the
        message carries CHUA_RATE_FLAGS_HOLD: every leader drops its feedforward and holds
        formation (the reference has lost its generator)."""
        f = self.f
        hold = f.layout.generating_leader in f.failed
        data = self.sender.pack(sample.time, sample.seq, sample.sdot, sample.arrived, hold=hold)
        self.tlog(data)
        expect = []
        imp = self.impaired
        if imp is not None:  # what arrives by now: the period waits for exactly that
            self._due = {}
            now = sample.time if f.lockstep else None
        for lid, (_, _, addr) in self.receivers.items():
            if f.rate_loss is not None and f.rate_loss(lid, sample.time):
                continue
            if imp is not None:
                imp.send(data, (lid, addr, sample.seq), lid, now)
                continue
            self.sock.sendto(data, addr)
            expect.append(lid)
        if imp is not None:
            imp.pump(now)
            seq, expect = -1, sorted(self._due) if f.lockstep else []
            self.expect = (seq, expect)
            return
        self.expect = (sample.seq, expect)

    def _sendto(self, data: bytes, dest: tuple[str, tuple[str, int], int]) -> None:
        lid, addr, seq = dest
        self.sock.sendto(data, addr)
        self._due[lid] = max(self._due.get(lid, -1), seq)

    async def wait_delivered(self) -> None:
        """At the start of a period: wait (briefly) until every leader the rate was sent to
        has received it; a leader that has not applies its own staleness rule."""
        seq, expect = self.expect
        due = self._due if self.impaired is not None else {lid: seq for lid in expect}
        if all(self.seen.get(lid, -1) >= due[lid] for lid in expect):
            return
        if self.f.lockstep:  # the leaders must apply rate k in period k: wait in simulated time
            wait = LOCKSTEP_LATE_S if self.late else LOCKSTEP_WATCHDOG_S
        else:
            wait = 0.003
        deadline = time.perf_counter() + wait
        while any(self.seen.get(lid, -1) < due[lid] for lid in expect):
            left = deadline - time.perf_counter()
            if left <= 0:
                self.f.counters["rate_missing"] += 1
                if self.f.lockstep and not self.late:
                    self.f.counters["lockstep_watchdog"] += 1
                self.late = True
                return
            self.event.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.event.wait(), left)
        self.late = False

    def filter_counters(self) -> dict[str, dict[str, int]]:
        return {lid: filt.counters.as_dict() for lid, (_, filt, _) in self.receivers.items()}

    def impair_counts(self) -> dict[str, Any] | None:
        return None if self.impaired is None else self.impaired.counts()

    def close(self) -> None:
        if self.impaired is not None:
            self.impaired.close()
        for tr, _, _ in self.receivers.values():
            tr.close()
        if self.sock is not None:
            self.sock.close()
