"""N emulated vehicles in one asyncio process, each on its own UDP port (``async with Fleet``).

Like PX4 SITL: vehicle i listens on its port (``base_port + i`` from the CLI, OS-chosen in
tests), answers the addresses that have sent it a valid MAVLink frame, and can also push to
fixed addresses (``VehicleConfig.push_to``, like PX4's 14540 + i for the offboard API); each
address gets each frame once (``peers.PeerTable``: the learning and eviction rule). Each
vehicle is one :class:`asyncio.DatagramProtocol` (:class:`EmulatedVehicle`) around the
sans-IO :class:`~chua_mission.emulator.vehicle.Vehicle`; this module only moves bytes:

- in: datagram -> link faults (outage window in vehicle time, seeded loss, latency) ->
  ``mavlink.link.Framer`` (each datagram framed on its own; malformed bytes counted and
  skipped) -> ``mavlink.signing.SignatureFilter`` when a key is configured (unsigned
  HEARTBEAT allowed, unsigned/forged/replayed counted) -> ``Vehicle.receive``; in lockstep, each
  SET_POSITION_TARGET_LOCAL_NED for this vehicle (including one lost to an injected link
  fault, but not one the signature check rejects) then advances the vehicle one period
  (``Vehicle.step``).
- out: ``Vehicle.take()`` -> pack once (signed when a key is configured), the frames of one
  step packed together into datagrams of at most MAX_DATAGRAM bytes -> sendto every peer and
  push address (loss and latency applied per datagram).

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

Real time (:class:`~chua_mission.emulator.clock.RealTimeClock`): one task steps every vehicle
at absolute deadlines t0 + k period. Lockstep: vehicles step only on setpoints; a slow task
(20 Hz wall) runs protocol timers and sends a heartbeat to a vehicle's peers whenever its
last one is over a wall second old, so clients do not declare an idle lockstep vehicle lost.

Example::

    async with Fleet([VehicleConfig(system_id=1), VehicleConfig(system_id=2)],
                     clock="lockstep") as fleet:
        print(fleet.connection_strings)     # ['udpout:127.0.0.1:40123', ...]
        v = fleet.vehicle(1).vehicle        # the sans-IO core: .position_ned, .mode, .armed
"""

from __future__ import annotations

import asyncio
import logging
import random
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from chua_mission.emulator import peers
from chua_mission.emulator.clock import Clock, make_clock
from chua_mission.emulator.config import VehicleConfig, numbered_configs  # noqa: F401
from chua_mission.emulator.peers import PeerTable
from chua_mission.emulator.vehicle import Vehicle
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.mavlink.dialect import new_codec
from chua_mission.mavlink.fastcodec import FastDecoder, FastEncoder
from chua_mission.mavlink.impair import ImpairCounts, ImpairedSender, ImpairSpec
from chua_mission.mavlink.link import Framer
from chua_mission.mavlink.link import LinkStats as FramingStats
from chua_mission.mavlink.signing import SignatureFilter, SigningCounts, enable_signing
from chua_mission.mavlink.signing import signing_timestamp as _signing_timestamp

log = logging.getLogger(__name__)
MAX_PEERS = peers.MAX_PEERS
MAX_DATAGRAM = 1200  # bytes of MAVLink frames per UDP datagram sent
LOCKSTEP_TIMER_S = 0.05  # s, wall period of protocol timers in lockstep
_MSGID_SETPOINT = mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED


signing_timestamp = _signing_timestamp  # 10 us units since 2015-01-01 UTC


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


class Fleet:
    """Emulated vehicles in this process: ``async with Fleet(configs, clock=...) as fleet``.

    configs: one :class:`VehicleConfig` per vehicle (system ids must be unique).
    clock: ``"realtime"`` (default), ``"lockstep"`` or a clock object (``clock.py``); speed:
    vehicle seconds per wall second of a ``"realtime"`` clock (1: real time). impair: every
    vehicle link impaired; agents: system id -> the agent id it flies (that agent's cuts).
    """

    def __init__(self, configs: Sequence[VehicleConfig], *, clock: str | Clock | None = None,
                 speed: float = 1.0, impair: ImpairSpec | None = None,
                 agents: Mapping[int, str] | None = None):
        ids = [c.system_id for c in configs]
        if len(set(ids)) != len(ids):
            raise ValueError(f"system ids {ids}: must be unique")
        self.configs = list(configs)
        self.clock = make_clock(clock, speed)
        self.impair = impair
        self.agents = dict(agents or {})
        self.vehicles: list[EmulatedVehicle] = []
        self._tasks: list[asyncio.Task] = []
        # real time: set to a list to record how late (s) each fleet step ran after its deadline
        self.lateness: list[float] | None = None

    # ------------------------------------------------------------------ lookup
    def vehicle(self, system_id: int) -> EmulatedVehicle:
        for v in self.vehicles:
            if v.system_id == system_id:
                return v
        raise KeyError(f"no vehicle with system id {system_id}")

    def __getitem__(self, index: int) -> EmulatedVehicle:
        return self.vehicles[index]

    def __len__(self) -> int:
        return len(self.vehicles)

    @property
    def connection_strings(self) -> list[str]:
        return [v.connection_string for v in self.vehicles]

    @property
    def lockstep(self) -> bool:
        return self.clock.lockstep

    def impair_counts(self) -> dict[str, Any] | None:
        """What the impairment did on each vehicle's link ("sysN": up, down) and in all."""
        if self.impair is None:
            return None
        out: dict[str, Any] = {}
        total = ImpairCounts()
        for v in self.vehicles:
            c = v.impair_counts() or {}
            out[f"sys{v.system_id}"] = c
            for key in ("up", "down"):
                if key in c:
                    total.add(ImpairCounts(**c[key]))
        out["total"] = total.as_dict()
        return out

    # ------------------------------------------------------------------ life cycle
    async def start(self) -> Fleet:
        loop = asyncio.get_running_loop()
        for cfg in self.configs:
            try:
                _, proto = await loop.create_datagram_endpoint(
                    lambda cfg=cfg: EmulatedVehicle(cfg, self.clock, self.impair,
                                                    self.agents.get(cfg.system_id)),
                    local_addr=(cfg.host, cfg.port))
            except OSError as exc:
                await self.stop()
                raise OSError(exc.errno, f"vehicle {cfg.system_id}: cannot listen on UDP "
                                         f"{cfg.host}:{cfg.port}: {exc.strerror}") from exc
            self.vehicles.append(proto)
        for v in self.vehicles:  # announce to push addresses (PX4 SITL style)
            v._send_to(v.push_to, v.vehicle.initial_messages())
        body = self._lockstep_timers if self.clock.lockstep else self._realtime
        self._tasks.append(asyncio.create_task(body(), name="emulator-fleet"))
        return self

    async def stop(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            try:
                await t
            except asyncio.CancelledError:
                pass
        self._tasks = []
        for v in self.vehicles:
            if v.transport is not None:
                v.transport.close()
        for v in self.vehicles:
            if v.transport is not None:
                await v.closed.wait()

    async def __aenter__(self) -> Fleet:
        return await self.start()

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def run_forever(self) -> None:
        """Serve until cancelled."""
        await asyncio.Event().wait()

    # ------------------------------------------------------------------ clocks
    async def _realtime(self) -> None:
        """Step every vehicle at absolute deadlines t0 + k dt / speed (vehicles may differ
        in dt)."""
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        vs = self.vehicles
        scale = 1.0 / self.clock.speed  # wall s per vehicle s
        while True:
            # the next deadline of each vehicle is t0 + (tick + 1) dt / speed
            nxt = min(t0 + (v.vehicle.tick + 1) * v.vehicle.dt * scale for v in vs)
            delay = nxt - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            now_loop = loop.time()
            now = self.clock.now()
            if self.lateness is not None:
                self.lateness.append(now_loop - nxt)
            for v in vs:
                core = v.vehicle
                step = core.dt * scale
                due = t0 + (core.tick + 1) * step
                n = 0
                while due <= now_loop + 1e-4 and n < 5:
                    if v.failed is None:
                        v.guarded(core.step)
                    else:
                        core.tick += 1  # a silenced vehicle's clock still runs
                    n += 1
                    due += step
                if n == 5 and due <= now_loop:  # far behind (suspended?): resynchronise
                    core.tick = int((now_loop - t0) / step)
                v.guarded(core.poll, now)
                v.flush()

    async def _lockstep_timers(self) -> None:
        while True:
            await asyncio.sleep(LOCKSTEP_TIMER_S)
            now = self.clock.now()
            for v in self.vehicles:
                v.poll(now)
