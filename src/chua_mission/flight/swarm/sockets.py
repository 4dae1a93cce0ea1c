"""The swarm network of a distributed flight on UDP: who sends what where (I/O only).

Participants are the agents (by id) and the ground station (``"gcs"``). Three deployments
(the fleet's ``[swarm]`` table, :class:`~chua_mission.fleet.SwarmPlan`):

- mesh (default): each participant binds its own ``swarm`` address and sends every message
  straight to the participants that keep it (:func:`keepers`: the agents whose Table-info row
  measures the sender, plus the ground station), one datagram each;
- router: each participant sends everything to a MAVLink router (mavlink-router), which
  forwards every frame to its other endpoints; receivers keep what their row allows
  (:class:`~chua_mission.flight.swarm.wire.SwarmFilter`). mavlink-router's UDP server
  endpoints answer only their last sender, so each participant gets its own endpoint (the
  agent's ``router``, ``[swarm] gcs_router``); one shared ``[swarm] router`` suits a hub that
  answers every sender (:class:`~chua_mission.flight.swarm.hub.SwarmHub`). A participant binds
  its ``swarm`` address if it has one, else an OS-chosen port;
- multicast: each participant binds the group's port, joins the group on ``interface`` and
  sends every message once to the group;
- broadcast: each participant binds the broadcast address and port (shared, SO_REUSEADDR) and
  sends every message once to it: the subnet's broadcast address across hosts, or
  127.255.255.255 among processes on one computer (loopback only).

With ``impair`` (:mod:`chua_mission.mavlink.impair`, wall clock) every datagram sent goes
through the impairment of its destination (named by participant: ``router`` or ``group``
when one datagram serves every receiver); the tlog records what was sent and what arrived.

The messages are the same MAVLink frames in every case, so a router needs no knowledge of our
dialect (MAVLink 2 routing forwards by header).
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import struct
from collections.abc import Callable, Iterable
from typing import Any

from chua_mission.errors import ConfigError
from chua_mission.fleet import Fleet
from chua_mission.model.layout import keepers, neighbours

__all__ = ["GCS", "SwarmSocket", "keepers", "neighbours", "repeat_each_period"]

GCS = "gcs"

RCVBUF_BYTES = 4 << 20  # receive buffer asked for each swarm socket


async def repeat_each_period(send: Callable[[], None], period: float, seconds: float) -> None:
    """``send()`` once a period, ``round(seconds / period)`` times (real time: a HOLD or a
    STOP repeated over a lossy radio). The reach is counted in copies, not read off a clock:
    a loss burst takes consecutive datagrams, and on a loaded machine, whose periods stretch,
    every copy still goes out."""
    for _ in range(max(1, round(seconds / period))):
        await asyncio.sleep(period)
        send()


class SwarmSocket(asyncio.DatagramProtocol):
    """One participant's UDP socket on the swarm network. ``on_datagram(data)`` gets every
    datagram received; :meth:`send` sends one message to the named participants."""

    def __init__(self, fleet: Fleet, me: str, on_datagram: Callable[[bytes], None],
                 tlog: Callable[[bytes], None] | None = None,
                 bind: tuple[str, int] | None = None, impair: Any = None) -> None:
        plan = fleet.swarm
        if plan is None:
            raise ConfigError("swarm", None, "a distributed flight needs the fleet's [swarm] "
                              "table (gcs = \"HOST:PORT\", and each agent's swarm address)",
                              fleet.source)
        self.plan, self.me = plan, me
        self.on_datagram, self.tlog = on_datagram, tlog
        self.addr: dict[str, tuple[str, int]] = {}
        if plan.gcs is not None:
            self.addr[GCS] = plan.gcs
        routers = {GCS: plan.gcs_router or plan.router}
        for a in fleet.agents:
            if a.swarm is not None:
                self.addr[a.agent_id] = a.swarm
            routers[a.agent_id] = a.router or plan.router
        self.router = routers.get(me)
        if plan.multicast is not None:
            self.bind = ("0.0.0.0", plan.multicast[1])
        elif plan.broadcast is not None:
            # the broadcast address itself: only broadcasts arrive (the limited broadcast
            # 255.255.255.255 cannot be bound: any address then)
            host, port = plan.broadcast
            self.bind = ("0.0.0.0" if host == "255.255.255.255" else host, port)
        elif any(routers.values()):
            if self.router is None:
                field = "swarm.gcs_router" if me == GCS else f"agent {me}: router"
                raise ConfigError(field, None, "is required: the swarm network goes through "
                                  "a router ([swarm] router, or one port per participant)",
                                  fleet.source)
            # its own swarm address if it has one (a router may send to it), else any port
            self.bind = self.addr.get(me, (plan.interface, 0))
        else:
            if me not in self.addr:
                field = "swarm.gcs" if me == GCS else f"agent {me}: swarm"
                raise ConfigError(field, None, "is required in a mesh swarm network (or give "
                                  "[swarm] router, multicast or broadcast)", fleet.source)
            self.bind = self.addr[me]
        if bind is not None:
            self.bind = bind
        self.transport: asyncio.DatagramTransport | None = None
        self.sent = self.received = self.bytes_out = self.bytes_in = 0
        self.unreachable: set[str] = set()
        self.impair = impair  # mavlink.impair.ImpairSpec, on the wall clock
        self.impaired: Any = None

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # on a group (multicast, broadcast) every participant receives every message: room for
        # a second or more of them while a loaded machine leaves this process out (the kernel
        # caps the request at net.core.rmem_max; the default ~200 kB held ~0.2 s of a 6-agent
        # swarm and lost states in lockstep)
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        if self.plan.group is not None:  # every participant on one host shares the port
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if hasattr(socket, "SO_REUSEPORT"):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        if self.plan.broadcast is not None:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_BROADCAST, 1)
        try:
            sock.bind(self.bind)
            if self.plan.multicast is not None:
                iface = socket.inet_aton(self.plan.interface)
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                                socket.inet_aton(self.plan.multicast[0]) + iface)
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, iface)
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
                sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL,
                                struct.pack("b", 1))
        except OSError as exc:
            sock.close()
            raise ConfigError(f"swarm network of {self.me}", f"{self.bind[0]}:{self.bind[1]}",
                              f"cannot bind or join: {exc}") from None
        self.transport, _ = await loop.create_datagram_endpoint(lambda: self, sock=sock)
        if self.impair is not None:
            from chua_mission.mavlink.impair import ImpairedSender

            self.impaired = ImpairedSender(self.impair, f"swarm-{self.me}", self._sendto,
                                           ends=(self.me,))

    @property
    def local_address(self) -> tuple[str, int]:
        return self.transport.get_extra_info("sockname")[:2]

    def datagram_received(self, data: bytes, addr) -> None:
        self.received += 1
        self.bytes_in += len(data)
        if self.tlog is not None:
            self.tlog(data)
        self.on_datagram(data)

    def error_received(self, exc: Exception) -> None:  # ICMP unreachable: a peer not up
        pass

    def targets(self, to: Iterable[str]) -> list[tuple[str, int]]:
        return [addr for _, addr in self._labelled(to)]

    def _labelled(self, to: Iterable[str]) -> list[tuple[str, tuple[str, int]]]:
        if self.plan.group is not None:
            return [("group", self.plan.group)]
        if self.router is not None:
            return [("router", self.router)]
        out = []
        for name in to:
            if name in self.addr and name != self.me:
                out.append((name, self.addr[name]))
            else:
                self.unreachable.add(name)
        return out

    def _sendto(self, data: bytes, addr: tuple[str, int]) -> None:
        tr = self.transport
        if tr is not None and not tr.is_closing():
            tr.sendto(data, addr)

    def impair_counts(self) -> dict[str, Any] | None:
        return None if self.impaired is None else self.impaired.counts()

    def send(self, data: bytes, to: Iterable[str]) -> None:
        tr = self.transport
        if tr is None or tr.is_closing():
            return
        if self.tlog is not None:
            self.tlog(data)
        imp = self.impaired
        for label, addr in self._labelled(to):
            if imp is not None:
                imp.send(data, addr, label)
            else:
                tr.sendto(data, addr)
            self.sent += 1
            self.bytes_out += len(data)

    async def drain(self) -> None:
        """Wait until what the impairment holds for its delay has gone out (:meth:`close`
        drops it)."""
        if self.impaired is not None:
            await self.impaired.drain()

    def close(self) -> None:
        if self.impaired is not None:
            self.impaired.close()
        if self.transport is not None:
            self.transport.close()
