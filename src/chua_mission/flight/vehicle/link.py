"""One autopilot as the runner sees it: a MAVLink link, its latest telemetry, and a machine driver.

The asyncio layer only moves bytes (docs/architecture.md, 'Sans-IO protocols'): :class:`VehicleLink`
owns a :class:`chua_mission.mavlink.link.Link` (UDP or TCP: transport, its Framer, malformed
input counted in ``link.stats``) and a codec, turns messages into :class:`Telemetry`, writes
every frame to the link's .tlog (one per record), drives sans-IO machines (mission
upload/download, command/ack) with :meth:`run_machine`. The control loop's hot path rides on
the Link's ``on_datagram`` hook: a datagram that is exactly one unsigned LOCAL_POSITION_NED of
our vehicle is decoded by :class:`~chua_mission.mavlink.fastcodec.FastDecoder` into a slotted
:class:`LocalPosition` without a pymavlink object; a lone frame of a message nothing reads
(ATTITUDE and the like, :data:`READ` says what is read) while no machine or listener is
attached is CRC-checked (:class:`~chua_mission.mavlink.fastcodec.FrameCheck`), tlogged and
counted as the framer's path would, and not decoded; everything else goes through the Link's
framer. Setpoints are packed by the fast encoder's ``packer(SET_POSITION_TARGET_LOCAL_NED)``
with our codec (seq advances per frame) and sent as raw bytes on the Link.

Connection strings: ``udpout:HOST:PORT`` (we send to the vehicle's port, as to PX4's 14580+i or
the emulator), ``udpin:HOST:PORT`` (we listen; the vehicle pushes to us, as PX4 SITL does to
14540+i; replies go to the address the vehicle's datagrams come from), ``udp:`` (= udpin) and
``tcp:HOST:PORT`` (a TCP client, as to ArduPilot SITL's 5760, through
:func:`chua_mission.mavlink.link.open_link`). Serial ports need a bridge (mavlink-router,
MAVProxy) to one of these.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

from chua_mission.errors import ConfigError, ProtocolError
from chua_mission.mavlink.dialect import mavlink, new_codec, pack_message
from chua_mission.mavlink.fastcodec import FastDecoder, FastEncoder, FrameCheck
from chua_mission.mavlink.link import Link, open_link

MAV_AUTOPILOT_PX4 = mavlink.MAV_AUTOPILOT_PX4  # 12
MAV_AUTOPILOT_ARDUPILOTMEGA = mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA  # 3
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # 128
PX4_OFFBOARD = 6 << 16  # PX4 custom_mode: main mode OFFBOARD (6) in bits 16..23
ARDUPILOT_GUIDED = 4  # ArduCopter custom_mode GUIDED
FRAME_LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED
_SETPOINT = mavlink.MAVLink_set_position_target_local_ned_message


# the messages :meth:`VehicleLink._message` reads (the others only a machine, a waiter or a
# listener can want)
READ = frozenset(getattr(mavlink, f"MAVLINK_MSG_ID_{t}") for t in (
    "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "HEARTBEAT", "HOME_POSITION", "SYS_STATUS",
    "STATUSTEXT"))
_FRAME_CHECK = FrameCheck(mavlink)
_LOCAL_ID = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED  # 32: fits the id's low byte

# a LOCAL_POSITION_NED this much older than the newest (ms) is a reboot, not a late copy
REBOOT_JUMP_MS = 10_000

class LocalPosition:
    """LOCAL_POSITION_NED as the hot path decodes it (attribute names as pymavlink's message,
    so telemetry code reads either); built from :meth:`FastDecoder.fields`, no pymavlink
    object."""

    __slots__ = ("time_boot_ms", "x", "y", "z", "vx", "vy", "vz", "_src")

    def __init__(self, src: int, fields) -> None:
        (self.time_boot_ms, self.x, self.y, self.z, self.vx, self.vy, self.vz) = fields
        self._src = src

    def get_type(self) -> str:
        return "LOCAL_POSITION_NED"

    def get_srcSystem(self) -> int:  # noqa: N802 - pymavlink's name
        return self._src


def parse_connection(text: str) -> tuple[str, str, int]:
    """``udpin:HOST:PORT`` / ``udpout:HOST:PORT`` / ``udp:HOST:PORT`` / ``tcp:HOST:PORT`` /
    ``serial:DEVICE:BAUD`` -> (kind, host or device, port or baud)."""
    kind, _, rest = text.partition(":")
    host, _, port = rest.rpartition(":")
    if kind not in ("udpin", "udpout", "udp", "tcp", "serial") or not host \
            or not port.isdigit():
        raise ConfigError("connection", text, "the runner speaks udpin:HOST:PORT, "
                          "udpout:HOST:PORT, tcp:HOST:PORT or serial:DEVICE:BAUD")
    return ("udpin" if kind == "udp" else kind), host, int(port)


FAILSAFE_STATES = {mavlink.MAV_STATE_CRITICAL: "MAV_STATE_CRITICAL",
                   mavlink.MAV_STATE_EMERGENCY: "MAV_STATE_EMERGENCY"}


@dataclass
class Telemetry:
    """The latest of each message the runner uses, with the local receive time (s)."""

    heartbeat: Any = None
    heartbeat_at: float = -math.inf
    local: Any = None  # LOCAL_POSITION_NED
    local_at: float = -math.inf
    global_pos: Any = None  # GLOBAL_POSITION_INT
    home: Any = None  # HOME_POSITION
    sys_status: Any = None
    statustext: list[str] = field(default_factory=list)
    pairs: list[tuple[tuple[float, float, float], tuple[float, float, float]]] = field(
        default_factory=list)  # simultaneous (global lat/lon/alt, local ned) samples

    @property
    def autopilot(self) -> int | None:
        return None if self.heartbeat is None else self.heartbeat.autopilot

    @property
    def armed(self) -> bool:
        return self.heartbeat is not None and bool(self.heartbeat.base_mode & ARMED)

    @property
    def custom_mode(self) -> int | None:
        return None if self.heartbeat is None else self.heartbeat.custom_mode

    @property
    def failsafe_state(self) -> str | None:
        """The HEARTBEAT's system_status name when it says a failsafe (MAV_STATE_CRITICAL or
        MAV_STATE_EMERGENCY), else None."""
        hb = self.heartbeat
        return None if hb is None else FAILSAFE_STATES.get(hb.system_status)

    @property
    def unhealthy(self) -> int | None:
        """SYS_STATUS sensor bits present and enabled but not healthy (0: all healthy; None:
        no SYS_STATUS yet)."""
        st = self.sys_status
        if st is None:
            return None
        return st.onboard_control_sensors_present & st.onboard_control_sensors_enabled & \
            ~st.onboard_control_sensors_health


class VehicleLink:
    """MAVLink over UDP or TCP to one vehicle (system id ``system_id``)."""

    def __init__(self, name: str, connection: str, system_id: int, *,
                 own_system_id: int = 245, own_component_id: int = 190,
                 tlog: Callable[[bytes], None] | None = None,
                 clock: Callable[[], float] = time.monotonic, local_port: int | None = None,
                 impair: Any = None):
        self.name = name
        self.connection = connection
        try:
            self.kind, self.host, self.port = parse_connection(connection)
        except ConfigError as exc:
            raise ConfigError(f"{name} (system {system_id}) connection", connection,
                              exc.rule) from None
        self.system_id = system_id
        self.local_port = local_port  # udpout: send from this port (None: OS-chosen)
        self.impair = impair  # mavlink.impair.ImpairSpec: the link impaired on the wall clock
        self.codec = new_codec(own_system_id, own_component_id)  # packs what we send
        self._fast_in = FastDecoder(mavlink, ("LOCAL_POSITION_NED",)).fields
        self._pack_setpoint = FastEncoder(self.codec).packer(_SETPOINT)
        self.tlog = tlog
        self.clock = clock
        self.telemetry = Telemetry()
        self.link: Link | None = None  # the MAVLink layer's link (frames, counts in .stats)
        self.peer: tuple[str, int] | None = None
        self.received = 0
        self.local_count = 0  # LOCAL_POSITION_NED received
        self.older_samples = 0  # LOCAL_POSITION_NED older than the newest, dropped
        # the downlink's loss, from the gaps in the vehicle's frame sequence numbers
        self._seq: dict[int, int] = {}  # component -> last sequence number
        self.frames_seen = 0
        self.frames_missed = 0
        self.sent = 0
        self._machines: list[Any] = []
        self._wake = asyncio.Event()
        self.on_local: Callable[[VehicleLink], None] | None = None  # new LOCAL_POSITION_NED
        self.on_message: Callable[[VehicleLink, Any], None] | None = None
        self.on_statustext: Callable[[VehicleLink, Any], None] | None = None
        self._waiters: list[tuple[Callable[[Telemetry], bool], asyncio.Event]] = []

    async def open(self) -> None:
        host = f"[{self.host}]" if ":" in self.host and self.kind != "serial" else self.host
        try:
            self.link = await open_link(f"{self.kind}:{host}:{self.port}",
                                        system_id=self.codec.srcSystem,
                                        component_id=self.codec.srcComponent,
                                        on_message=self._link_message,
                                        local_port=self.local_port)
        except OSError as exc:
            raise ProtocolError(f"{self.name} (system {self.system_id}, "
                                f"{self.connection}): cannot connect: {exc}") from None
        self.link.on_datagram = self._datagram  # UDP only; a TCP stream goes to the framer
        if self.impair is not None and self.kind in ("udpin", "udpout"):  # not TCP, serial
            self.link.impair(self.impair, f"{self.name}-sys{self.system_id}", ends=(self.name,))
        if self.kind != "udpin":  # serial: (device, baud), the one end of the cable
            self.peer = (self.host, self.port)  # udpin: replies go to the first sender

    def close(self) -> None:
        if self.link is not None:
            self.link.close()
            self.link = None

    @contextlib.contextmanager
    def listening(self, hook: Callable[[VehicleLink, Any], None]) -> Iterator[None]:
        """``hook(link, message)`` for every message while inside, after any ``on_message``
        already set (which is restored on the way out)."""
        prev = self.on_message
        self.on_message = hook if prev is None else (lambda lk, m: (prev(lk, m), hook(lk, m)))
        try:
            yield
        finally:
            self.on_message = prev

    def _raw(self, buf: bytes) -> None:
        self.link.send_bytes(buf, self.peer)

    # -- bytes in ------------------------------------------------------------------------
    def _datagram(self, data: bytes, addr) -> bool:
        """Every UDP datagram, before the Link's framer: take a lone LOCAL_POSITION_NED of
        our vehicle on the hot path (True: consumed; tlogged here as the one frame it is), and
        a lone frame of a message nothing reads (module docstring); a datagram of several
        such frames (the emulator packs a period's streams together) frame by frame.
        Everything else goes to the framer and is tlogged frame by frame in _link_message."""
        if self.peer is None:
            self.peer = addr
        if self._local_frame(data):
            return True
        if self._machines or self.on_message is not None:
            return False  # they may read any message: the framer decodes it (waiters read
            # the Telemetry, which only READ messages change)
        frames = _FRAME_CHECK.split(data)
        if frames is None:
            return False  # not only checked frames (garbage, v1, signed): the framer
        got = [(f, f[7] | (f[8] << 8) | (f[9] << 16)) for f in frames]
        if any(mid in READ and not self._is_local(f) for f, mid in got):
            return False  # a message to decode: the framer, as before
        for f, mid in got:
            if not self._local_frame(f):
                self._unread_frame(f, mid)
        return True

    def _is_local(self, frame: bytes) -> bool:
        return frame[7] == _LOCAL_ID and frame[8] == 0 and frame[9] == 0 \
            and frame[5] == self.system_id

    def _local_frame(self, data: bytes) -> bool:
        """One LOCAL_POSITION_NED frame of our vehicle on the hot path (True: taken)."""
        lp = self._fast_in(data)  # the control loop's hot path (mavlink/fastcodec.py)
        if lp is None or lp[1] != self.system_id:
            return False
        if data[0] == 0xFD:  # one frame: v2 seq at byte 4, component 6; v1 at 2 and 4
            self._sequence(data[6], data[4])
        elif data[0] == 0xFE:
            self._sequence(data[4], data[2])
        if self.tlog is not None:
            self.tlog(data)  # exactly one CRC-checked frame
        self.received += 1
        self._local(LocalPosition(lp[1], lp[3]), self.clock())
        if self._waiters:
            self._check_waiters()
        return True

    def _unread_frame(self, data: bytes, mid: int | None) -> bool:
        """A checked frame (id ``mid``; None: not one) of a message nothing reads: what
        _link_message does with it, without decoding it (True: taken)."""
        if mid is None or mid in READ:
            return False
        self.link.stats.messages_in += 1
        if self.tlog is not None:
            self.tlog(data)
        if data[5] == self.system_id:
            self._sequence(data[6], data[4])
            self.received += 1
        return True

    def _link_message(self, m: Any, addr) -> None:
        if self.tlog is not None:
            # one frame per tlog record (pymavlink's tools read them); what the framer
            # rejected (garbage, bad CRC) is not logged but counted in self.link.stats
            self.tlog(bytes(m.get_msgbuf()))
        if m.get_srcSystem() != self.system_id:
            return  # another vehicle on a shared port, or a GCS
        self._sequence(m.get_srcComponent(), m.get_seq())
        self.received += 1
        self._message(m, self.clock())

    def _sequence(self, component: int, seq: int) -> None:
        """Count the frames missing before this one (a frame older than the last, reordered
        or doubled, counts nothing; a reordered one was counted missing: the estimate errs
        high, towards more retries)."""
        last = self._seq.get(component)
        if last is None:
            self._seq[component] = seq
            return
        gap = (seq - last - 1) & 0xFF
        if gap < 128:
            self._seq[component] = seq
            self.frames_missed += gap
            self.frames_seen += 1

    def measured_loss(self) -> float:
        """The share of the vehicle's frames that did not arrive (0 before 50 arrived)."""
        n = self.frames_seen + self.frames_missed
        return self.frames_missed / n if self.frames_seen >= 50 else 0.0

    def _message(self, m: Any, now: float) -> None:
        t = m.get_type()
        tel = self.telemetry
        if t == "LOCAL_POSITION_NED":
            self._local(m, now)
        elif t == "GLOBAL_POSITION_INT":
            tel.global_pos = m
            loc = tel.local
            if loc is not None and loc.time_boot_ms == m.time_boot_ms and len(tel.pairs) < 50:
                tel.pairs.append(((m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3),
                                  (loc.x, loc.y, loc.z)))
        elif t == "HEARTBEAT":
            # the autopilot's only: a companion computer on the same system id (its
            # heartbeat forwarded by the autopilot) says MAV_AUTOPILOT_INVALID
            if m.autopilot != mavlink.MAV_AUTOPILOT_INVALID and (
                    m.get_srcComponent() == 1 or tel.heartbeat is None):
                tel.heartbeat, tel.heartbeat_at = m, now
        elif t == "HOME_POSITION":
            tel.home = m
        elif t == "SYS_STATUS":
            tel.sys_status = m
        elif t == "STATUSTEXT":
            tel.statustext.append(m.text.rstrip())  # PX4 ends some with a tab
            del tel.statustext[:-20]
            if self.on_statustext is not None:
                self.on_statustext(self, m)
        for mach in list(self._machines):
            out = mach.receive(m, now)
            self._send_out(out)
        if self._machines:
            self._wake.set()
        if self._waiters:
            self._check_waiters()
        if self.on_message is not None:
            self.on_message(self, m)

    def _local(self, m: Any, now: float) -> None:
        tel = self.telemetry
        prev = tel.local
        if prev is not None and 0 < prev.time_boot_ms - m.time_boot_ms < REBOOT_JUMP_MS:
            # older than the sample we have (a link that reorders, a late duplicate): never
            # used, never counted as the period's news; a jump back further is a reboot
            self.older_samples += 1
            return
        tel.local, tel.local_at = m, now
        self.local_count += 1
        g = tel.global_pos
        if g is not None and g.time_boot_ms == m.time_boot_ms and len(tel.pairs) < 50:
            tel.pairs.append(((g.lat * 1e-7, g.lon * 1e-7, g.alt * 1e-3), (m.x, m.y, m.z)))
        if self.on_local is not None:
            self.on_local(self)

    def _check_waiters(self) -> None:
        tel = self.telemetry
        for pred, ev in self._waiters:
            if not ev.is_set() and pred(tel):
                ev.set()

    # -- bytes out -----------------------------------------------------------------------
    def send(self, msg: Any) -> None:
        if self.peer is None or self.link is None:
            return
        buf = pack_message(self.codec, msg)
        self._raw(buf)
        self.sent += 1
        if self.tlog is not None:
            self.tlog(buf)

    def send_setpoint(self, time_boot_ms: int, type_mask: int, pos=(0.0, 0.0, 0.0),
                      vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0)) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED) packed on the hot path."""
        if self.peer is None or self.link is None:
            return
        buf = self._pack_setpoint(time_boot_ms & 0xFFFFFFFF, self.system_id, 1,
                                  FRAME_LOCAL_NED, type_mask, pos[0], pos[1], pos[2],
                                  vel[0], vel[1], vel[2], acc[0], acc[1], acc[2], 0.0, 0.0)
        self._raw(buf)
        self.sent += 1
        if self.tlog is not None:
            self.tlog(buf)

    def _send_out(self, out: Any) -> None:
        for msg in out.send:
            self.send(msg)

    async def run_machine(self, machine: Any, clock: Callable[[], float] | None = None,
                          limit: float = 60.0) -> Any:
        """Drive a sans-IO client machine to completion; returns its result or raises
        :class:`ProtocolError` naming this vehicle."""
        clock = clock or time.monotonic
        if getattr(machine, "source_system", 0) is None:
            # answers addressed to another client of the same vehicle (a companion's agent
            # and the ground station share it, and the autopilot sends acks on every link)
            # are not ours
            machine.source_system = self.codec.srcSystem
        self._machines.append(machine)
        try:
            self._send_out(machine.start(clock()))
            t_end = clock() + limit
            while not machine.done:
                dl = machine.deadline
                wait = 0.05 if dl is None else max(0.0, min(dl - clock(), 0.25))
                self._wake.clear()
                try:
                    await asyncio.wait_for(self._wake.wait(), wait)
                except TimeoutError:
                    pass
                if not machine.done:
                    self._send_out(machine.poll(clock()))
                if clock() > t_end and not machine.done:
                    raise ProtocolError(f"{self.name} (system {self.system_id}): "
                                        f"{machine.operation}: no result in {limit:g} s")
        finally:
            self._machines.remove(machine)
        if machine.failure is not None:
            raise ProtocolError(f"{self.name} (system {self.system_id}): "
                                f"{machine.failure.operation}: {machine.failure.reason}")
        return machine.result

    async def read_params(self, names: Iterable[str],
                          timeout: float = 0.5, retries: int = 2) -> dict[str, float]:
        """The values of the parameters ``names`` the vehicle answers, one
        PARAM_REQUEST_READ each (``timeout`` s, ``retries``); an unanswered one is left out."""
        from chua_mission.mavlink.params import ParamReader

        out: dict[str, float] = {}
        for name in names:
            with contextlib.suppress(ProtocolError):
                _, out[name] = await self.run_machine(ParamReader(
                    name, target_system=self.system_id, timeout=timeout, retries=retries))
        return out

    async def wait_for(self, predicate: Callable[[Telemetry], bool], timeout: float,
                       what: str) -> None:
        """Wait until ``predicate(telemetry)`` holds (checked on every message)."""
        if predicate(self.telemetry):
            return
        entry = (predicate, asyncio.Event())
        self._waiters.append(entry)
        try:
            await asyncio.wait_for(entry[1].wait(), timeout)
        except TimeoutError:
            raise ProtocolError(f"{self.name} (system {self.system_id}, {self.connection}): "
                                f"{what} not seen within {timeout:g} s") from None
        finally:
            self._waiters.remove(entry)
