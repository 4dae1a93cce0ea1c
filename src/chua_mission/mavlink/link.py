"""MAVLink links: asyncio UDP, TCP and serial transports that hand decoded messages to their owner.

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
length byte; see tests/mavlink/test_framer.py.)

Connection strings (``udpin:``, ``udpout:``, ``tcp:``, ``serial:``) are parsed by
``mavlink/endpoint.py``; the framer and the link's counts (:class:`LinkStats`) live in
``mavlink/framer.py``.

Public API::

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
import socket
from collections.abc import Callable
from typing import Any

from chua_mission.errors import ChuaMissionError, ConfigError
from chua_mission.mavlink.dialect import new_codec, pack_message
from chua_mission.mavlink.endpoint import Endpoint, parse_endpoint
from chua_mission.mavlink.framer import Framer, LinkStats
from chua_mission.mavlink.signing import SignatureFilter, SigningConfig, enable_signing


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
        self._sock: socket.socket | None = None  # the UDP transport's socket (_udp_sendto)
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
            self._udp_sendto(data, addr)

    def _udp_sendto(self, data: bytes, addr: tuple[str, int]) -> None:
        """What the datagram transport's ``sendto`` does for an unconnected socket, without
        its Python checks on every datagram (one setpoint per vehicle and period): the
        socket's ``sendto`` while nothing is queued; would it block, or anything queued, the
        transport's ``sendto`` queues it in order; an OSError goes to the protocol's
        ``error_received``, as the transport does."""
        sock, t = self._sock, self._transport
        if sock is not None and data and not t.get_write_buffer_size() and not t.is_closing():
            try:
                sock.sendto(data, addr)
                return
            except (BlockingIOError, InterruptedError):
                pass
            except OSError as exc:
                t.get_protocol().error_received(exc)
                return
        t.sendto(data, addr)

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
                self._udp_sendto(data, addr)
        else:
            for peer in self.peers:
                if out is not None:
                    out.send(data, peer, "out")
                else:
                    self._udp_sendto(data, peer)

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
    if ep.scheme == "udpin":
        await _open_udpin(link, ep)
    elif ep.scheme == "udpout":
        await _open_udpout(link, ep, local_port)
    elif ep.scheme == "tcp":
        await _open_tcp(link, ep)
    else:  # serial: termios on POSIX (mavlink.serialport)
        _open_serial(link, ep)
    return link


def _socket_of(transport: Any) -> socket.socket | None:
    """The unconnected socket under an asyncio datagram transport (the selector loop's; None
    for any other kind: then every datagram goes through the transport's ``sendto``)."""
    sock = getattr(transport, "_sock", None)
    if not isinstance(sock, socket.socket) or transport.get_extra_info("peername"):
        return None
    return sock


async def _open_udpin(link: Link, ep: Endpoint) -> None:
    loop = asyncio.get_running_loop()
    transport, _ = await loop.create_datagram_endpoint(
        lambda: _UdpProtocol(link, learn_peers=True), local_addr=ep.address
    )
    link._transport, link._sock = transport, _socket_of(transport)


async def _open_udpout(link: Link, ep: Endpoint, local_port: int | None) -> None:
    loop = asyncio.get_running_loop()
    family = socket.AF_INET6 if ":" in (ep.host or "") else socket.AF_INET
    local = None
    if local_port:
        local = ("::" if family == socket.AF_INET6 else "127.0.0.1"
                 if (ep.host or "").startswith("127.") else "0.0.0.0", local_port)
    transport, _ = await loop.create_datagram_endpoint(
        lambda: _UdpProtocol(link, learn_peers=False), family=family, local_addr=local
    )
    link._transport, link._sock = transport, _socket_of(transport)
    link.add_peer(ep.address)


async def _open_tcp(link: Link, ep: Endpoint) -> None:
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


def _open_serial(link: Link, ep: Endpoint) -> None:
    from chua_mission.mavlink.serialport import SerialPort

    where = (str(ep.device), int(ep.baud or 0))

    def gone() -> None:
        link.closed = True

    link._serial = SerialPort(str(ep.device), int(ep.baud or 0),
                              lambda data: link._deliver(data, where, datagram=False),
                              gone)  # fmt: skip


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
