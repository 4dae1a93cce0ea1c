"""MAVLink links: connection strings, a byte framer that survives garbage, asyncio UDP and TCP.

The asyncio code only moves bytes (docs/architecture.md, 'Sans-IO protocols'): frames are cut out
of datagrams or the TCP stream by :class:`Framer` (sans-IO), decoded with the project's dialect,
optionally checked by a :class:`~chua_mission.mavlink.signing.SignatureFilter`, and handed to the
owner either through an ``on_message(msg, addr)`` callback (no queueing; what the emulator wants)
or an internal queue read with ``await link.recv()`` / ``async for msg in link``.

Malformed input never raises: bytes that are not part of a valid frame are counted in
``link.stats.garbage_bytes``, frames whose CRC (or header) is wrong in
``link.stats.malformed_frames``, frames of unknown message ids in ``link.stats.unknown``; each
datagram is framed on its own (a frame never spans datagrams), so a corrupt datagram cannot
swallow the next one, and inside a datagram or stream the framer resynchronises one byte after
a rejected candidate, so garbage cannot swallow a valid frame that follows it (see
:class:`Framer`). (pymavlink's own ``parse_buffer`` can lose valid frames that follow a bogus
length byte; see tests/mavlink/test_link.py and tests/mavlink/test_framer_resync.py.)

Connection strings (:func:`parse_endpoint`, ConfigError on anything else)::

    udpin:HOST:PORT     listen on HOST:PORT (PORT 0: OS-chosen), answer whoever talks
    udpout:HOST:PORT    send to HOST:PORT from an OS-chosen local port, accept replies
    tcp:HOST:PORT       TCP client (e.g. ArduPilot SITL 5760)
    serial:DEVICE:BAUD  parsed and validated only; opening it raises ChuaMissionError (no
                        serial backend without a pyserial dependency)

Public API::

    Endpoint(scheme, host=None, port=None, device=None, baud=None)     # frozen; str() round trip
    parse_endpoint(text, field="connection", source=None) -> Endpoint
    Framer(codec=None, stats=None)   .feed(data) -> list[msg]   (stream: keeps a partial tail)
          .feed_datagram(data) -> list[msg]   (one whole datagram; keeps nothing)
          .end_datagram() -> list[msg]   (finish what feed kept); .stats (LinkStats)
    LinkStats: datagrams, bytes_in, messages_in, messages_out, garbage_bytes,
               malformed_frames, unknown, rejected_signature (+ .signing SigningCounts | None)
    await open_link(endpoint, *, system_id, component_id=1, signing=None, on_message=None)
        -> Link           # endpoint: str or Endpoint; signing: SigningConfig or None
    Link: .send(msg, addr=None) -> None   (pack once with the link's codec: seq +1, signing)
          .send_bytes(data, addr=None)    (raw, for tests and forwarding)
          .add_peer(addr); .peers (list of (host, port)); .local_address -> (host, port)
          await .recv() -> msg; async for msg in link; .codec; .stats; .endpoint
          .close(); async with link: ...
          messages received carry ``msg.link_addr`` = (host, port) of the sender
          .on_datagram: (data, addr) -> bool | None   optional hook run on every received
              UDP datagram (counted in stats) before the framer; True = consumed (a hot-path
              decoder took it), so the framer and signature filter never see it; set it only
              on a link without signing
          .impair(spec, name, ends)   UDP, wall clock: both directions through
              :class:`~chua_mission.mavlink.impair.ImpairedSender` s (seeded by ``name``);
              .impair_counts() -> {"in": counts, "out": counts} | None
    await run_client(link, machine, *, clock=None, addr=None, raise_on_failure=True) -> result
          drive a client machine over a queue-mode link; raises ProtocolError on failure
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import re
import socket
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from chua_mission.errors import ChuaMissionError, ConfigError
from chua_mission.mavlink.dialect import mavlink, new_codec, pack_message
from chua_mission.mavlink.signing import (
    SignatureFilter,
    SigningConfig,
    SigningCounts,
    enable_signing,
)

SCHEMES = ("udpin", "udpout", "tcp", "serial")
_HOST_RE = re.compile(
    r"^(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$"
)  # noqa: E501
_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1000000,
          1500000, 2000000, 3000000)  # fmt: skip


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string."""

    scheme: str
    host: str | None = None
    port: int | None = None
    device: str | None = None
    baud: int | None = None

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial:{self.device}:{self.baud}"
        host = f"[{self.host}]" if self.host and ":" in self.host else self.host
        return f"{self.scheme}:{host}:{self.port}"

    @property
    def address(self) -> tuple[str, int]:
        assert self.host is not None and self.port is not None
        return self.host, self.port


def parse_endpoint(text: str, field: str = "connection", source: str | None = None) -> Endpoint:
    """``udpin:HOST:PORT`` | ``udpout:HOST:PORT`` | ``tcp:HOST:PORT`` | ``serial:DEV:BAUD``."""

    def bad(rule: str) -> ConfigError:
        return ConfigError(field, text, rule, source)

    if not isinstance(text, str) or ":" not in text:
        raise bad("must be udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or serial:DEV:BAUD")
    scheme, rest = text.split(":", 1)
    scheme = scheme.lower()
    if scheme not in SCHEMES:
        raise bad(f"scheme {scheme!r} is not one of {', '.join(SCHEMES)}")
    if ":" not in rest:
        raise bad(f"{scheme} needs {'DEVICE:BAUD' if scheme == 'serial' else 'HOST:PORT'}")
    head, tail = rest.rsplit(":", 1)
    if scheme == "serial":
        if not head:
            raise bad("serial device is empty")
        if not tail.isdigit() or int(tail) not in _BAUDS:
            raise bad(f"baud rate {tail!r} is not one of {', '.join(map(str, _BAUDS))}")
        return Endpoint("serial", device=head, baud=int(tail))
    host = head[1:-1] if head.startswith("[") and head.endswith("]") else head
    if not host:
        raise bad("host is empty")
    try:
        ipaddress.ip_address(host)
    except ValueError:
        if not _HOST_RE.match(host):
            raise bad(f"host {host!r} is neither an IP address nor a host name") from None
    if not tail.isdigit() or not 0 <= int(tail) <= 65535:
        raise bad(f"port {tail!r} must be an integer 0..65535")
    port = int(tail)
    if port == 0 and scheme != "udpin":
        raise bad("port 0 (OS-chosen) is only meaningful for udpin")
    return Endpoint(scheme, host=host, port=port)


@dataclass
class LinkStats:
    datagrams: int = 0
    bytes_in: int = 0
    messages_in: int = 0
    messages_out: int = 0
    garbage_bytes: int = 0
    malformed_frames: int = 0
    unknown: int = 0
    rejected_signature: int = 0
    signing: SigningCounts | None = field(default=None)


class Framer:
    """Cut MAVLink 1/2 frames out of bytes, decode them, count and skip what is not a frame.

    Sans-IO. ``feed`` may be called with partial data (TCP: an incomplete frame at the end is
    kept for the next call); ``feed_datagram`` frames one whole datagram (UDP: frames never
    span datagrams, so an incomplete candidate is not a frame). ``end_datagram`` finishes
    what ``feed`` kept, for a transport whose packets hold whole frames.

    Resynchronisation. A magic byte (0xFD, 0xFE) only starts a *candidate*; the length byte
    says where it would end. A candidate that fails validation (bad header, bad CRC, longer
    than its datagram) is counted in ``malformed_frames`` / ``garbage_bytes`` and the search
    for the next magic byte resumes one byte after the candidate's start, not after its end,
    so a valid frame inside the rejected span is still found (after the manner of
    rust-mavlink's backtracking parser; the C library's byte-wise parser can lose frames the
    same way pymavlink's ``parse_buffer`` does). A candidate of an unknown message id cannot
    be checked at all (its CRC_EXTRA is unknown: MAVLink's serialization adds a
    per-message seed to the CRC), so it is *held*: if a frame
    that passes its CRC starts inside its span, the candidate was garbage (counted malformed,
    and the bytes before that frame as garbage); otherwise it is a well-formed message of a
    dialect we do not have and is counted in ``unknown``, its bytes neither garbage nor
    searched. An unknown candidate whose source system or component id is 0 is malformed
    (the spec forbids 0 as a source address). Over TCP, a held candidate may delay the frames
    after it until enough bytes arrived to check every candidate inside it (at most 280).
    """

    def __init__(self, codec: Any | None = None, stats: LinkStats | None = None) -> None:
        self.codec = codec if codec is not None else new_codec(255, 0)
        self.stats = stats if stats is not None else LinkStats()
        self._buf = b""

    def feed(self, data: bytes) -> list[Any]:
        """Frames completed by ``data`` (stream mode); an incomplete tail is kept."""
        buf = self._buf + data if self._buf else bytes(data)
        out, keep = self._scan(buf, final=False)
        self._buf = buf[keep:]
        return out

    def feed_datagram(self, data: bytes) -> list[Any]:
        """Frames of one datagram (with anything ``feed`` kept before it); keeps nothing."""
        buf = self._buf + data if self._buf else bytes(data)
        self._buf = b""
        return self._scan(buf, final=True)[0]

    def end_datagram(self) -> list[Any]:
        """The bytes ``feed`` kept are final: frame them, count the rest as garbage."""
        if not self._buf:
            return []
        return self.feed_datagram(b"")

    def _scan(self, buf: bytes, final: bool) -> tuple[list[Any], int]:
        """(messages, index of the first byte to keep for the next call)."""
        n = len(buf)
        i = 0
        out: list[Any] = []
        decode = self.codec.decode
        st = self.stats
        held = -1  # start of an unknown-id candidate not yet confirmed; its span ends held_end
        held_end = 0
        while True:
            if held >= 0 and i >= held_end:
                st.unknown += 1  # no valid frame starts inside it: a message we cannot decode
                held = -1
            if i >= n:
                return out, n
            b = buf[i]
            if b != 0xFD and b != 0xFE:
                j = _next_magic(buf, i + 1)
                if held >= 0:
                    j = min(j, held_end)
                else:
                    st.garbage_bytes += j - i
                i = j
                continue
            flen = -1  # -1: not enough bytes to know
            if b == 0xFD:
                if n - i >= 10:
                    inc = buf[i + 2]
                    if inc & ~0x01:  # an incompatibility flag we do not know: not a frame
                        if held < 0:
                            st.garbage_bytes += 1
                        i += 1
                        continue
                    flen = 12 + buf[i + 1] + (13 if inc & 0x01 else 0)
            elif n - i >= 6:
                flen = 8 + buf[i + 1]
            if flen < 0 or n - i < flen:
                if not final:
                    return out, (held if held >= 0 else i)
                if held < 0:  # cut off by the end of the datagram: not a frame
                    st.garbage_bytes += 1
                i += 1
                continue
            try:
                msg = decode(bytearray(buf[i : i + flen]))
            except Exception:  # bad CRC, bad header, bad payload: never crash on input
                if held < 0:
                    st.malformed_frames += 1
                    st.garbage_bytes += 1
                i += 1
                continue
            if isinstance(msg, mavlink.MAVLink_unknown):
                if held < 0:
                    src = (buf[i + 5], buf[i + 6]) if b == 0xFD else (buf[i + 3], buf[i + 4])
                    if 0 in src:
                        st.malformed_frames += 1
                        st.garbage_bytes += 1
                    else:
                        held, held_end = i, i + flen
                i += 1  # search inside the candidate for a frame that can be checked
                continue
            if held >= 0:  # a CRC-checked frame starts inside the held candidate: garbage
                st.malformed_frames += 1
                st.garbage_bytes += 1
                i, held = held + 1, -1  # rescan from there, counting as usual
                continue
            out.append(msg)
            i += flen


def _next_magic(buf: bytes, start: int) -> int:
    a = buf.find(b"\xfd", start)
    b = buf.find(b"\xfe", start)
    if a < 0:
        return len(buf) if b < 0 else b
    return a if b < 0 else min(a, b)


class Link:
    """A MAVLink link over one transport (see module docstring)."""

    def __init__(
        self,
        endpoint: Endpoint,
        *,
        system_id: int,
        component_id: int = 1,
        signing: SigningConfig | None = None,
        on_message: Callable[[Any, tuple[str, int]], None] | None = None,
    ) -> None:
        self.endpoint = endpoint
        self.codec = new_codec(system_id, component_id)
        self.stats = LinkStats()
        self.framer = Framer(stats=self.stats)
        self.filter: SignatureFilter | None = None
        if signing is not None:
            enable_signing(self.codec, signing.key, signing.link_id)
            self.filter = SignatureFilter(signing.key, signing.allow_unsigned)
            self.stats.signing = self.filter.counts
        self.on_message = on_message
        self.on_datagram: Callable[[bytes, tuple[str, int]], bool] | None = None
        self._queue: asyncio.Queue[Any] = asyncio.Queue()
        self.peers: list[tuple[str, int]] = []
        self._transport: Any = None
        self._writer: asyncio.StreamWriter | None = None
        self._serial: Any = None  # serialport.SerialPort
        self._reader_task: asyncio.Task[None] | None = None
        self._imp_in: Any = None  # mavlink.impair.ImpairedSender of each direction
        self._imp_out: Any = None
        self.closed = False

    def impair(self, spec: Any, name: str, ends: Any = ()) -> None:
        """Impair this UDP link both ways on the wall clock (:mod:`~chua_mission.mavlink.
        impair`); ``name`` seeds its random streams; ``ends``: the agents at its ends (their
        cuts)."""
        from chua_mission.mavlink.impair import ImpairedSender

        if self.endpoint.scheme not in ("udpin", "udpout"):
            raise ConfigError("--impair", str(spec), f"impairs UDP links only, not "
                              f"{self.endpoint}")
        self._imp_in = ImpairedSender(spec, name + "<", lambda d, a: self._deliver(d, a, True),
                                      ends=ends)
        self._imp_out = ImpairedSender(spec, name + ">", self._sendto, ends=ends)

    def impair_counts(self) -> dict[str, Any] | None:
        if self._imp_in is None:
            return None
        return {"in": self._imp_in.counts()["total"], "out": self._imp_out.counts()["total"]}

    def _sendto(self, data: bytes, addr: tuple[str, int]) -> None:
        if not self.closed:
            self._transport.sendto(data, addr)

    # -- receiving ------------------------------------------------------------------------
    def _deliver(self, data: bytes, addr: tuple[str, int], datagram: bool) -> None:
        st = self.stats
        st.bytes_in += len(data)
        if datagram:
            st.datagrams += 1
            hook = self.on_datagram
            if hook is not None and hook(data, addr):
                return
            msgs = self.framer.feed_datagram(data)
        else:
            msgs = self.framer.feed(data)
        flt = self.filter
        for msg in msgs:
            if flt is not None and not flt.accept(msg):
                st.rejected_signature += 1
                continue
            st.messages_in += 1
            msg.link_addr = addr
            if self.on_message is not None:
                self.on_message(msg, addr)
            else:
                self._queue.put_nowait(msg)

    async def recv(self) -> Any:
        return await self._queue.get()

    def __aiter__(self) -> Link:
        return self

    async def __anext__(self) -> Any:
        if self.closed and self._queue.empty():
            raise StopAsyncIteration
        return await self._queue.get()

    # -- sending --------------------------------------------------------------------------
    def add_peer(self, addr: tuple[str, int]) -> None:
        if addr not in self.peers:
            self.peers.append(addr)

    def send(self, msg: Any, addr: tuple[str, int] | None = None) -> None:
        """Pack ``msg`` with this link's codec and send it; every call advances the sequence
        number by one (:func:`~chua_mission.mavlink.dialect.pack_message`), signs if set up."""
        self.send_bytes(pack_message(self.codec, msg), addr)
        self.stats.messages_out += 1

    def send_bytes(self, data: bytes, addr: tuple[str, int] | None = None) -> None:
        if self.closed:
            return
        if self._writer is not None:
            self._writer.write(data)
            return
        if self._serial is not None:
            self._serial.write(data)
            return
        if self._transport is None:
            raise ChuaMissionError(f"{self.endpoint}: link is not open")
        out = self._imp_out
        if addr is not None:
            if out is not None:
                out.send(data, addr, "out")
            else:
                self._transport.sendto(data, addr)
        else:
            for peer in self.peers:
                if out is not None:
                    out.send(data, peer, "out")
                else:
                    self._transport.sendto(data, peer)

    @property
    def local_address(self) -> tuple[str, int]:
        if self._serial is not None:
            return self._serial.device, self._serial.baud
        if self._writer is not None:
            return self._writer.get_extra_info("sockname")[:2]
        return self._transport.get_extra_info("sockname")[:2]

    # -- lifecycle ------------------------------------------------------------------------
    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for imp in (self._imp_in, self._imp_out):
            if imp is not None:
                imp.close()
        if self._transport is not None:
            self._transport.close()
        if self._writer is not None:
            self._writer.close()
        if self._serial is not None:
            self._serial.close()
        if self._reader_task is not None:
            self._reader_task.cancel()

    async def __aenter__(self) -> Link:
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()
        if self._reader_task is not None:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._reader_task


class _UdpProtocol(asyncio.DatagramProtocol):
    def __init__(self, link: Link, learn_peers: bool) -> None:
        self.link = link
        self.learn_peers = learn_peers

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        addr = addr[:2]
        if self.learn_peers and addr not in self.link.peers:
            self.link.peers.append(addr)
        if self.link._imp_in is not None:
            self.link._imp_in.send(data, addr, "in")
            return
        self.link._deliver(data, addr, datagram=True)

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP port unreachable
        pass


async def open_link(
    endpoint: str | Endpoint,
    *,
    system_id: int,
    component_id: int = 1,
    signing: SigningConfig | None = None,
    on_message: Callable[[Any, tuple[str, int]], None] | None = None,
    local_port: int | None = None,
) -> Link:
    """Open a link. udpin binds HOST:PORT and learns peers from what it receives; udpout sends
    to HOST:PORT (from ``local_port`` if given: autopilots that keep their first client's
    address, PX4's UDP links, then find the same client after a restart); tcp connects;
    serial opens DEVICE at BAUD (POSIX termios, :mod:`~chua_mission.mavlink.serialport`). Use
    ``async with await open_link(...) as link``."""
    ep = parse_endpoint(endpoint) if isinstance(endpoint, str) else endpoint
    link = Link(ep, system_id=system_id, component_id=component_id, signing=signing,
                on_message=on_message)  # fmt: skip
    loop = asyncio.get_running_loop()
    if ep.scheme == "udpin":
        transport, _ = await loop.create_datagram_endpoint(
            lambda: _UdpProtocol(link, learn_peers=True), local_addr=ep.address
        )
        link._transport = transport
    elif ep.scheme == "udpout":
        family = socket.AF_INET6 if ":" in (ep.host or "") else socket.AF_INET
        local = None
        if local_port:
            local = ("::" if family == socket.AF_INET6 else "127.0.0.1"
                     if (ep.host or "").startswith("127.") else "0.0.0.0", local_port)
        transport, _ = await loop.create_datagram_endpoint(
            lambda: _UdpProtocol(link, learn_peers=False), family=family, local_addr=local
        )
        link._transport = transport
        link.add_peer(ep.address)
    elif ep.scheme == "tcp":
        reader, writer = await asyncio.open_connection(*ep.address)
        link._writer = writer
        peer = writer.get_extra_info("peername")[:2]
        link.add_peer(peer)

        async def pump() -> None:
            while True:
                data = await reader.read(65536)
                if not data:
                    link.closed = True
                    return
                link._deliver(data, peer, datagram=False)

        link._reader_task = asyncio.create_task(pump())
    else:  # serial: termios on POSIX (mavlink.serialport)
        from chua_mission.mavlink.serialport import SerialPort

        where = (str(ep.device), int(ep.baud or 0))

        def gone() -> None:
            link.closed = True

        link._serial = SerialPort(str(ep.device), int(ep.baud or 0),
                                  lambda data: link._deliver(data, where, datagram=False),
                                  gone)
    return link


async def run_client(
    link: Link,
    machine: Any,
    *,
    clock: Any = None,
    addr: tuple[str, int] | None = None,
    raise_on_failure: bool = True,
) -> Any:
    """Drive a client machine (uploader, command, param ...) over ``link`` until it is done.

    Reads the link's queue (so the link must have been opened without ``on_message``) and feeds
    every message to the machine; fires ``poll`` at the machine's deadline. Returns
    ``machine.result``; raises the machine's ProtocolError on failure unless told otherwise.
    ``clock`` defaults to real monotonic time.
    """
    from chua_mission.mavlink.machines import MonotonicClock

    clk = clock if clock is not None else MonotonicClock()
    out = machine.start(clk.now())
    for m in out.send:
        link.send(m, addr)
    while not machine.done:
        now = clk.now()
        timeout = None if machine.deadline is None else max(0.0, machine.deadline - now)
        try:
            msg = await asyncio.wait_for(link.recv(), timeout)
        except TimeoutError:
            out = machine.poll(clk.now())
        else:
            out = machine.receive(msg, clk.now())
        for m in out.send:
            link.send(m, addr)
    if machine.failure is not None and raise_on_failure:
        raise machine.failure.error()
    return machine.result
