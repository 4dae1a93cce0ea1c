"""A minimal swarm-network hub on UDP: every datagram to every other endpoint it has heard
from (what a MAVLink router's UDP server endpoint does for messages without a target).

For one machine (the distributed demo, the tests): the fleet's ``[swarm] router`` points at
it. On real hardware use mavlink-router or MAVProxy (docs/agents.md). :meth:`SwarmHub.cut`
drops everything from and to one system id (a radio out of range, in tests).
"""

from __future__ import annotations

import asyncio


class SwarmHub(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.transport: asyncio.DatagramTransport | None = None
        self.endpoints: dict[tuple[str, int], int | None] = {}  # address -> its system id
        self.cut_ids: set[int] = set()
        self.forwarded = self.dropped = 0

    @classmethod
    async def start(cls, host: str = "127.0.0.1", port: int = 0) -> SwarmHub:
        loop = asyncio.get_running_loop()
        _, hub = await loop.create_datagram_endpoint(cls, local_addr=(host, port))
        return hub

    @property
    def address(self) -> tuple[str, int]:
        return self.transport.get_extra_info("sockname")[:2]

    def connection_made(self, transport) -> None:  # type: ignore[override]
        self.transport = transport

    def cut(self, system_id: int) -> None:
        self.cut_ids.add(system_id)

    def restore(self, system_id: int) -> None:
        self.cut_ids.discard(system_id)

    def datagram_received(self, data: bytes, addr) -> None:
        # MAVLink 2 header: magic 0xFD, len, incompat, compat, seq, sysid (v1: 0xFE .. byte 3)
        sid = data[5] if data[:1] == b"\xfd" and len(data) > 5 else (
            data[3] if data[:1] == b"\xfe" and len(data) > 3 else None)
        if sid is not None:
            self.endpoints[addr] = sid
        else:
            self.endpoints.setdefault(addr, None)
        if sid in self.cut_ids:
            self.dropped += 1
            return
        for other, osid in self.endpoints.items():
            if other == addr:
                continue
            if osid in self.cut_ids:
                self.dropped += 1
                continue
            self.transport.sendto(data, other)
            self.forwarded += 1

    def error_received(self, exc: Exception) -> None:
        pass

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
