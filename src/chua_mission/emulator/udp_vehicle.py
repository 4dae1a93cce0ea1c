"""One emulated vehicle on one UDP port (:class:`EmulatedVehicle`): the asyncio transport
around the sans-IO :class:`~chua_mission.emulator.vehicle.Vehicle`, and its link's counts
(:class:`LinkStats`). :class:`~chua_mission.emulator.fleet.Fleet` starts and clocks them.

It answers the addresses that have sent it a valid MAVLink frame and can also push to fixed
addresses (``VehicleConfig.push_to``, like PX4's 14540 + i for the offboard API); each address
gets each frame once (``peers.PeerTable``: the learning and eviction rule). This module only
moves bytes:


- in: datagram -> link faults (outage window in vehicle time, seeded loss, latency) ->
  ``mavlink.framer.Framer`` (each datagram framed on its own; malformed bytes counted and
  skipped) -> ``mavlink.signing.SignatureFilter`` when a key is configured (unsigned
  HEARTBEAT allowed, unsigned/forged/replayed counted) -> ``Vehicle.receive``; in lockstep, each
  SET_POSITION_TARGET_LOCAL_NED for this vehicle (including one lost to an injected link
  fault, but not one the signature check rejects) then advances the vehicle one period
  (``Vehicle.step``).
- out: ``Vehicle.take()`` -> pack once (signed when a key is configured), the frames of one
  step packed together into datagrams of at most MAX_DATAGRAM bytes -> sendto every peer and


Impairment (``Fleet(..., impair=spec)``, :mod:`chua_mission.mavlink.impair`): every
vehicle's link loses, delays, reorders and duplicates datagrams, seeded per vehicle and
direction. Real time: both directions, in wall time. Lockstep: the uplink only, in vehicle
time (the telemetry carries the lockstep clock to the client, which waits for every period's
sample): a datagram with a setpoint for the vehicle still ends its period when it arrives,
its content reaches the vehicle when its delay in vehicle time has passed (or never, if
lost); other datagrams (commands, transfers) go through whole: vehicle time stands still
between setpoints, and a lost command would be retried on the wall clock while setpoints
tick, so the transit would start at a vehicle time that depends on the machine's load.

Isolation: a vehicle whose step, timers or packing raise is silenced alone (``guarded``:
logged once, ``EmulatedVehicle.failed`` says why, ``stats.step_errors``); the loops go on.
"""

from __future__ import annotations

import asyncio
import logging
import random
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from chua_mission.emulator.clock import Clock
from chua_mission.emulator.config import VehicleConfig
from chua_mission.emulator.peers import PeerTable
from chua_mission.emulator.vehicle import Vehicle
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.mavlink.dialect import new_codec
from chua_mission.mavlink.fastcodec import FastDecoder, FastEncoder
from chua_mission.mavlink.framer import Framer
from chua_mission.mavlink.framer import LinkStats as FramingStats
from chua_mission.mavlink.impair import ImpairedSender, ImpairSpec
from chua_mission.mavlink.signing import SignatureFilter, SigningCounts, enable_signing

log = logging.getLogger(__name__)
MAX_DATAGRAM = 1200  # bytes of MAVLink frames per UDP datagram sent
_MSGID_SETPOINT = mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED


@dataclass
class LinkStats:
    """Counters of one vehicle's UDP link."""

    datagrams_in: int = 0
    bytes_in: int = 0
    datagrams_out: int = 0
    bytes_out: int = 0
    dropped_in: int = 0  # by injected loss or outage
    handler_errors: int = 0  # messages whose handling raised (logged once)
    step_errors: int = 0  # a step/poll/send raised: the vehicle was silenced (logged)
    dropped_out: int = 0
    framing: FramingStats = field(default_factory=FramingStats)  # garbage_bytes, malformed..
    signing: SigningCounts | None = None  # accepted, unsigned_allowed, unsigned,
    # bad_signature (forged), replayed: mavlink.signing.SignatureFilter's counts

    @property
    def malformed_bytes(self) -> int:
        return self.framing.garbage_bytes


class EmulatedVehicle(asyncio.DatagramProtocol):
    """One vehicle on one UDP port: the transport around a sans-IO :class:`Vehicle`."""

    def __init__(self, config: VehicleConfig, clock: Clock,
                 impair: ImpairSpec | None = None, agent: str | None = None):
        self.config = config
        self.clock = clock
        self.vehicle = Vehicle(config)
        self.system_id = config.system_id
        self.stats = LinkStats()
        self.peers = PeerTable(tuple(config.push_to))
        self.push_to = self.peers.push_to
        self.failed: str | None = None  # why this vehicle was silenced (an internal error)
        self.transport: asyncio.DatagramTransport | None = None
        self.port = 0
        self._codec = new_codec(config.system_id, 1)
        self._encoder = FastEncoder(self._codec)
        self._framer = Framer(new_codec(255, 0), self.stats.framing)
        self._fast = FastDecoder(mav)
        faults = config.faults
        self._loss = faults.link_loss
        self._latency = faults.link_latency_s
        self._outage = faults.outage
        self._link_rng = random.Random((config.seed << 8) ^ 0x5EED)
        self._sig: SignatureFilter | None = None
        if config.signing_key is not None:
            enable_signing(self._codec, config.signing_key)
            self._sig = SignatureFilter(config.signing_key, allow_unsigned=("HEARTBEAT",))
            self.stats.signing = self._sig.counts
        self._last_heartbeat_wall = 0.0
        self._up: ImpairedSender | None = None  # the impaired uplink and downlink
        self._down: ImpairedSender | None = None
        if impair is not None:
            name = f"vehicle{config.system_id}"
            ends = () if agent is None else (agent,)
            self._up = ImpairedSender(impair, name, self._deliver_late, ends=ends,
                                      lockstep=clock.lockstep)
            if not clock.lockstep:
                self._down = ImpairedSender(impair, name, self._sendto, ends=ends)
        self._loop: asyncio.AbstractEventLoop | None = None
        self.closed = asyncio.Event()

    # ------------------------------------------------------------------ addresses
    @property
    def host(self) -> str:
        return self.config.host

    @property
    def connection_string(self) -> str:
        """How a pymavlink client reaches this vehicle: ``udpout:HOST:PORT``."""
        return f"udpout:{self.host}:{self.port}"

    @property
    def mavsdk_url(self) -> str:
        """How a MAVSDK client reaches this vehicle: ``udpout://HOST:PORT``."""
        return f"udpout://{self.host}:{self.port}"

    # ------------------------------------------------------------------ asyncio protocol
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]
        self.port = transport.get_extra_info("sockname")[1]
        self._loop = asyncio.get_running_loop()

    def connection_lost(self, exc: Exception | None) -> None:
        self.closed.set()

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP port unreachable
        pass

    def _in_outage(self) -> bool:
        o = self._outage
        return o is not None and o[0] <= self.vehicle.t < o[1]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        st = self.stats
        st.datagrams_in += 1
        st.bytes_in += len(data)
        lost = self._in_outage() or (self._loss > 0 and self._link_rng.random() < self._loss)
        if lost:
            st.dropped_in += 1
            if self.clock.lockstep:
                self._lockstep_lost(data, addr)
            return
        if self._up is not None:
            self._impaired_in(data, addr)
        elif self._latency > 0:
            self._loop.call_later(self._latency, self._deliver, data, addr)
        else:
            self._deliver(data, addr)

    def _impaired_in(self, data: bytes, addr: tuple[str, int]) -> None:
        """Through the uplink's impairment (see the module docstring)."""
        if not self.clock.lockstep:
            self._up.send(data, addr, "up")
            return
        v = self.vehicle
        if not any(m.get_msgId() == _MSGID_SETPOINT and v.is_setpoint_for_me(m)
                   for m in self._parse(data)):
            self._deliver(data, addr)  # not a period's carrier: whole (see the module)
            return
        self._up.send(data, addr, "setpoints", v.t)
        self.guarded(v.step)  # the period ends on arrival, whatever became of its content
        self.flush()

    def _deliver_late(self, data: bytes, addr: tuple[str, int]) -> None:
        """An impaired uplink's datagram arrives (lockstep: it does not advance the vehicle:
        its carrier did when it came)."""
        self._deliver(data, addr, tick=False)

    def impair_counts(self) -> dict[str, dict[str, int]] | None:
        if self._up is None:
            return None
        up = self._up.counts()
        out = {"up": up["total"]}
        if "setpoints" in up:  # lockstep: the setpoints alone (the period carriers)
            out["setpoints"] = up["setpoints"]
        if self._down is not None:
            out["down"] = self._down.counts()["total"]
        return out

    def _parse(self, data: bytes) -> list[Any]:
        """Frames of one datagram (malformed bytes counted in ``stats.framing``)."""
        m = self._fast.decode(data)  # a lone unsigned setpoint: the hot path
        if m is not None:
            return [m]
        return self._framer.feed_datagram(data)

    def _deliver(self, data: bytes, addr: tuple[str, int], tick: bool = True) -> None:
        v = self.vehicle
        now = self.clock.now()
        lockstep = self.clock.lockstep and tick
        valid = False
        for msg in self._parse(data):
            if self._sig is not None and not self._sig.accept(msg):
                continue  # unsigned, forged or replayed: not a client's setpoint, no tick
            if not valid:
                valid = True  # a CRC-checked (and, with a key, signed) frame: a real peer
                if self.peers.heard_from(addr, now):
                    self._send_to([addr], v.initial_messages())
            try:
                v.receive(msg, now)
            except Exception:  # a message the vehicle cannot handle must not stop the link
                st = self.stats
                st.handler_errors += 1
                if st.handler_errors == 1:
                    log.exception("vehicle %d: error handling %s (counted in "
                                  "stats.handler_errors, reported once)", self.system_id,
                                  msg.get_type())
            if lockstep and msg.get_msgId() == _MSGID_SETPOINT and v.is_setpoint_for_me(msg):
                self.guarded(v.step)
        self.flush()

    def guarded(self, fn, *args) -> None:
        """Run one step/flush/poll of this vehicle; an exception silences this vehicle only
        (logged once, ``failed`` says why), never the fleet's loop or another vehicle."""
        if self.failed is not None:
            return
        try:
            fn(*args)
        except Exception as exc:
            self.failed = f"{type(exc).__name__}: {exc}"
            self.stats.step_errors += 1
            log.exception("vehicle %d: internal error, vehicle silenced (the others go on)",
                          self.system_id)
            self.vehicle.crash(self.failed)

    def _lockstep_lost(self, data: bytes, addr: tuple[str, int]) -> None:
        """A datagram lost to a link fault still ends its period in lockstep."""
        v = self.vehicle
        for msg in self._parse(data):
            if msg.get_msgId() == _MSGID_SETPOINT and v.is_setpoint_for_me(msg):
                self.guarded(v.step)
        self.flush()

    # ------------------------------------------------------------------ output
    def flush(self) -> None:
        """Send what the vehicle has queued to every peer and push address."""
        msgs = self.vehicle.take()
        if msgs and self.failed is None:
            self.guarded(self._send_to, None, msgs)

    def _send_to(self, addrs: Iterable[tuple[str, int]] | None, msgs: list[Any]) -> None:
        tr = self.transport
        if tr is None or tr.is_closing():
            return
        targets = self.peers.targets if addrs is None else list(addrs)
        if not targets:
            return
        st = self.stats
        pack = self._encoder.pack
        hb = mav.MAVLINK_MSG_ID_HEARTBEAT
        # frames of one flush travel together, several per datagram (as PX4 does); each
        # datagram stays below MAX_DATAGRAM bytes
        datagrams: list[bytes] = []
        cur = b""
        for m in msgs:
            buf = pack(m)
            if m.get_msgId() == hb:
                self._last_heartbeat_wall = self.clock.now()
            if cur and len(cur) + len(buf) > MAX_DATAGRAM:
                datagrams.append(cur)
                cur = buf
            else:
                cur += buf
        if cur:
            datagrams.append(cur)
        outage = self._in_outage()
        loss = self._loss
        for addr in targets:
            for dg in datagrams:
                if outage or (loss > 0 and self._link_rng.random() < loss):
                    st.dropped_out += 1
                    continue
                st.datagrams_out += 1
                st.bytes_out += len(dg)
                if self._down is not None:
                    self._down.send(dg, addr, "down")
                elif self._latency > 0:
                    self._loop.call_later(self._latency, self._sendto, dg, addr)
                else:
                    tr.sendto(dg, addr)

    def _sendto(self, buf: bytes, addr: tuple[str, int]) -> None:
        if self.transport is not None and not self.transport.is_closing():
            self.transport.sendto(buf, addr)

    # ------------------------------------------------------------------ time
    def advance(self, periods: int = 1) -> None:
        """Step the vehicle ``periods`` periods now (in process; lockstep tests)."""
        for _ in range(periods):
            self.guarded(self.vehicle.step)
        self.flush()

    def poll(self, now: float) -> None:
        self.guarded(self.vehicle.poll, now)
        if self.clock.lockstep and now - self._last_heartbeat_wall >= 1.0:
            self.vehicle.outbox.append(self.vehicle._heartbeat())
        self.flush()
