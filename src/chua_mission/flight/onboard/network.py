"""The onboard agent's side of the swarm network: its socket and signed filter, its
heartbeats and TIMESYNC requests to the ground station, and what each datagram does
(a neighbour's state, the ground station's START / HOLD / STOP, a time sync reply, leader 1's
rate). :class:`SwarmSide` is a part of :class:`~chua_mission.flight.onboard.agent.OnboardAgent`,
which sets the attributes it reads."""

from __future__ import annotations

import asyncio
import time
from typing import Any

from chua_mission.flight.control.agents import Leader
from chua_mission.flight.control.records import ReceivedRate
from chua_mission.flight.swarm.sockets import GCS, SwarmSocket, repeat_each_period
from chua_mission.flight.swarm.timesync import TIMESYNC_ID, ReceivedTimesync
from chua_mission.flight.swarm.wire import (
    AGENT_COMPONENT_ID,
    GCS_SYSTEM_ID,
    HEARTBEAT_ID,
    START,
    STATE_HOLD,
    ReceivedControl,
    ReceivedState,
    SignedSender,
    SwarmFilter,
)
from chua_mission.mavlink import dialect

# s an agent that holds repeats its HOLD state in real time, one a period after its three
# copies, as the ground station repeats its STOP (flight/ground/phases/distributed.py,
# STOP_REPEAT_S): three back-to-back copies fall inside one loss burst of a lossy radio
HOLD_REPEAT_S = 1.0


class SwarmSide:
    """The swarm network of one agent process (the module)."""

    f: Any
    aid: str
    sid: int
    t: float
    hood: Any
    sync: Any
    agent: Any
    control: ReceivedControl | None
    changed: asyncio.Event
    sock: SwarmSocket | None
    filter: SwarmFilter | None
    sender: SignedSender | None
    is_leader: bool
    is_gl: bool
    _skew_ns: int
    _offset_ns: int
    seq: int
    recipients: list[str]
    last: Any

    def _on_start(self, c: ReceivedControl) -> None:
        raise NotImplementedError

    def wall_ns(self) -> int:
        """This computer's clock (Unix ns)."""
        return time.time_ns() + self._skew_ns

    def clock(self) -> float:
        """Mission time for receive stamps (lockstep: the period's time; real time: the
        ground station's clock, through the measured offset, since the START's time)."""
        c = self.control
        if self.f.lockstep or c is None or c.command != START:
            return self.t
        return (self.wall_ns() + self._offset_ns - c.start_usec * 1000) / 1e9

    def _datagram(self, data: bytes) -> None:
        for rec in self.filter.feed(data):
            if isinstance(rec, ReceivedState):
                self.hood.arrive(rec)
            elif isinstance(rec, ReceivedControl):
                if self.control is None:  # the first START binds the agent to its flight
                    if rec.command == START:
                        self.filter.bind(rec.flight_id)
                        self.control = rec
                        self._on_start(rec)
                elif rec.command != START:  # HOLD or STOP of the bound flight
                    self.control = rec
            elif isinstance(rec, ReceivedTimesync):
                if self.sync.reply(rec.tc1, rec.ts1, self.wall_ns()):
                    self._offset_ns = self.sync.offset_ns
            elif isinstance(rec, ReceivedRate):
                if self.f.lockstep:  # applied in its own period (Neighbourhood.due_rates)
                    self.hood.arrive_rate(rec)
                elif isinstance(self.agent, Leader):
                    self.agent.receive(rec)
        self.changed.set()

    async def _open_swarm(self) -> None:
        f, lay = self.f, self.f.layout
        accept: dict[int, dict[int, str]] = {
            dialect.CHUA_STATE_ID: {f.spec[j].system_id: j for j in self.hood.senders},
            dialect.CHUA_CONTROL_ID: {GCS_SYSTEM_ID: GCS},
            HEARTBEAT_ID: {GCS_SYSTEM_ID: GCS}, TIMESYNC_ID: {GCS_SYSTEM_ID: GCS}}
        if self.is_leader and not self.is_gl:
            accept[dialect.CHUA_RATE_ID] = {f.spec[lay.generating_leader].system_id: "rate"}
        self.filter = SwarmFilter(f.key, accept, self.clock, flight_id=None,
                                  max_rate_hz=f.settings.rate_hz,
                                  known={a.system_id for a in f.fleet.agents}
                                  | {GCS_SYSTEM_ID})
        self.sock = SwarmSocket(f.fleet, self.aid, self._datagram,
                                tlog=f.log.tlog("swarm").write,
                                impair=None if f.lockstep else f.impair)
        await self.sock.open()
        f.closers.append(self.sock.close)
        self.sender = SignedSender(f.key, self.sid, AGENT_COMPONENT_ID)
        f.tasks.append(asyncio.create_task(self._heartbeats()))
        if not f.lockstep:
            f.tasks.append(asyncio.create_task(self._timesync()))

    async def _timesync(self) -> None:
        """TIMESYNC requests to the ground station: 5 Hz until 10 replies, then 1 Hz."""
        while True:
            ts1 = self.sync.request(self.wall_ns())
            self.sock.send(self.sender.pack_timesync(0, ts1), [GCS])
            await asyncio.sleep(0.2 if self.sync.replies < 10 else 1.0)

    async def _heartbeats(self) -> None:
        """A signed HEARTBEAT to the ground station every second: this agent is up."""
        while True:
            self.sock.send(self.sender.pack_heartbeat(), [GCS])
            await asyncio.sleep(1.0)

    def _hold_state(self) -> None:
        P, V = self.last
        self.seq += 1
        self.sock.send(self.sender.pack_state(self.t, self.seq, P[:2], P[2], V[:2],
                                              flags=STATE_HOLD), self.recipients)

    def announce_hold(self) -> asyncio.Task | None:
        """HOLD in this agent's state to the agents that measure it and the ground station
        (a datagram may be lost: they must learn it): three copies now and, in real time, one
        a period for HOLD_REPEAT_S from the task returned (None: nothing to send, or
        lockstep, whose links are whole). :meth:`hold_announced` waits for it to end."""
        if self.sender is None or self.sock is None or self.last is None:
            return None
        for _ in range(3):
            self._hold_state()
        if self.f.lockstep:
            return None
        task = asyncio.create_task(repeat_each_period(self._hold_state, self.f.period,
                                                      HOLD_REPEAT_S))
        self.f.tasks.append(task)  # cancelled with the flight
        return task

    async def hold_announced(self, repeats: asyncio.Task | None) -> None:
        """The hold's end, before the flight closes the socket: the repeats run their
        HOLD_REPEAT_S and what the impaired radio holds for its delay goes out (closing
        drops both: an agent that exits right after its hold mode, which a companion's
        autopilot sets in milliseconds, sent its HOLD only as far as the radio's delay)."""
        if repeats is not None:
            await asyncio.wait([repeats])  # ends by itself; cancelled with the flight
        if self.sock is not None:
            await self.sock.drain()
