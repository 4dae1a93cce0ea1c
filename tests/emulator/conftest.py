"""A raw pymavlink client over asyncio UDP for the emulator tests (no project client code)."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from typing import Any

import pytest

from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.mavlink.dialect import new_codec

NAN = math.nan
TIMEOUT = 5.0


class RawClient(asyncio.DatagramProtocol):
    """A GCS on 127.0.0.1 (OS-chosen port) that sends to one vehicle port and queues what
    it receives, decoded by plain pymavlink."""

    def __init__(self, system_id: int = 255, component_id: int = 190):
        self.codec = new_codec(system_id, component_id)
        self.queue: asyncio.Queue = asyncio.Queue()
        self.all: list[Any] = []
        self.transport: asyncio.DatagramTransport | None = None
        self.port = 0
        self.target: tuple[str, int] | None = None

    def connection_made(self, transport):
        self.transport = transport
        self.port = transport.get_extra_info("sockname")[1]

    def datagram_received(self, data, addr):
        for m in self.codec.parse_buffer(data) or []:
            self.all.append(m)
            self.queue.put_nowait(m)

    def send(self, msg: Any, addr: tuple[str, int] | None = None) -> bytes:
        buf = msg.pack(self.codec)
        self.transport.sendto(buf, addr or self.target)
        return buf

    def send_raw(self, buf: bytes, addr: tuple[str, int] | None = None) -> None:
        self.transport.sendto(buf, addr or self.target)

    async def recv(self, pred: Callable[[Any], bool] | str, timeout: float = TIMEOUT) -> Any:
        """The next received message matching ``pred`` (a type name or a predicate)."""
        if isinstance(pred, str):
            name = pred
            pred = lambda m: m.get_type() == name  # noqa: E731

        async def wait():
            while True:
                m = await self.queue.get()
                if pred(m):
                    return m

        return await asyncio.wait_for(wait(), timeout)

    def drain(self) -> list[Any]:
        out = []
        while not self.queue.empty():
            out.append(self.queue.get_nowait())
        return out

    async def command(self, target: int, cmd: int, *params: float, confirmation: int = 0,
                      timeout: float = TIMEOUT) -> Any:
        p = list(params) + [NAN] * (7 - len(params))
        self.send(mav.MAVLink_command_long_message(target, 1, cmd, confirmation, *p))
        return await self.recv(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd
                               and m.get_srcSystem() == target, timeout)

    def setpoint(self, target: int, type_mask: int, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0),
                 acc=(0.0, 0.0, 0.0), yaw: float = 0.0) -> None:
        self.send(mav.MAVLink_set_position_target_local_ned_message(
            0, target, 1, mav.MAV_FRAME_LOCAL_NED, type_mask, *pos, *vel, *acc, yaw, 0.0))

    def close(self):
        if self.transport is not None:
            self.transport.close()


# type masks (POSITION_TARGET_TYPEMASK); yaw and yaw rate ignored
VEL_ONLY = 0b110111000111
ACC_ONLY = 0b110000111111
POS_ONLY = 0b110111111000


async def open_client(port: int, system_id: int = 255) -> RawClient:
    loop = asyncio.get_running_loop()
    _, client = await loop.create_datagram_endpoint(
        lambda: RawClient(system_id), local_addr=("127.0.0.1", 0))
    client.target = ("127.0.0.1", port)
    return client


@pytest.fixture
async def client_factory():
    made: list[RawClient] = []

    async def make(port: int, system_id: int = 255) -> RawClient:
        c = await open_client(port, system_id)
        made.append(c)
        return c

    yield make
    for c in made:
        c.close()


def heartbeat(client: RawClient) -> None:
    client.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID,
                                              0, 0, 0, 3))


# sans-IO helpers: a decoded message as if from a client (system 255), a COMMAND_LONG to system 1

def from_client(msg, sysid: int = 255, compid: int = 190):
    msg._header = mav.MAVLink_header(msg.id, srcSystem=sysid, srcComponent=compid)
    return msg


def cmd(command: int, *params: float):
    p = list(params) + [0.0] * (7 - len(params))
    return from_client(mav.MAVLink_command_long_message(1, 1, command, 0, *p))
