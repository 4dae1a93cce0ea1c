"""Links over real UDP on 127.0.0.1 (OS-chosen ports)."""

from __future__ import annotations

import asyncio
import contextlib
import socket

import pytest

from chua_mission.errors import ProtocolError
from chua_mission.mavlink.command import CommandClient, CommandDeduplicator, command_ack_msg
from chua_mission.mavlink.dialect import mavlink, new_codec
from chua_mission.mavlink.link import open_link, run_client
from chua_mission.mavlink.mission_client import MissionDownloader, MissionUploader
from chua_mission.mavlink.mission_item import MissionItem
from chua_mission.mavlink.mission_server import MissionServer
from chua_mission.mavlink.signing import SigningConfig, enable_signing

ITEMS = [
    MissionItem.waypoint(0, 47.397742, 8.545594, 10.0),
    MissionItem.waypoint(1, 47.398642, 8.546994, 10.0),
]


class VehicleOverUdp:
    """MissionServer behind a udpin link: replies go to whoever sent the request."""

    def __init__(self, server):
        self.server = server
        self.link = None
        self._timer = None

    async def start(self):
        self.link = await open_link("udpin:127.0.0.1:0", system_id=1, on_message=self.on_msg)
        return self

    def on_msg(self, msg, addr):
        out = self.server.receive(msg, asyncio.get_running_loop().time())
        for m in out.send:
            self.link.send(m, addr)
        self._arm(addr)

    def _arm(self, addr):
        if self._timer is not None:
            self._timer.cancel()
        if self.server.deadline is not None:
            loop = asyncio.get_running_loop()
            self._timer = loop.call_at(self.server.deadline, self._poll, addr)

    def _poll(self, addr):
        out = self.server.poll(asyncio.get_running_loop().time())
        for m in out.send:
            self.link.send(m, addr)
        self._arm(addr)

    def close(self):
        if self._timer is not None:
            self._timer.cancel()
        self.link.close()


class LoopClock:
    def now(self):
        return asyncio.get_running_loop().time()


async def test_mission_upload_and_download_over_udp() -> None:
    vehicle = await VehicleOverUdp(MissionServer(1, 1)).start()
    host, port = vehicle.link.local_address
    async with await open_link(f"udpout:{host}:{port}", system_id=255, component_id=190) as gcs:
        n = await asyncio.wait_for(
            run_client(gcs, MissionUploader(ITEMS, target_system=1), clock=LoopClock()), 10
        )
        assert n == 2
        items = await asyncio.wait_for(
            run_client(gcs, MissionDownloader(target_system=1), clock=LoopClock()), 10
        )
        assert len(items) == 2 and all(a.same_as(b) for a, b in zip(items, ITEMS, strict=True))
        assert gcs.stats.messages_in >= 4 and gcs.stats.garbage_bytes == 0
    vehicle.close()


async def test_params_and_clear_over_udp() -> None:
    from chua_mission.mavlink.mission_client import MissionClearer
    from chua_mission.mavlink.params import ParamClient, ParamServer

    class Both:  # one vehicle object serving two protocols
        def __init__(self):
            self.p = ParamServer({"MPC_XY_VEL_MAX": 12.0, "COM_OF_LOSS_T": 1.0}, system_id=1)
            self.m = MissionServer(1, 1)

        @property
        def deadline(self):
            return self.m.deadline

        def receive(self, msg, now):
            return self.p.receive(msg, now).extend(self.m.receive(msg, now))

        def poll(self, now):
            return self.m.poll(now)

    vehicle = await VehicleOverUdp(Both()).start()
    host, port = vehicle.link.local_address
    async with await open_link(f"udpout:{host}:{port}", system_id=255) as gcs:
        pc = ParamClient(1)
        values = await asyncio.wait_for(run_client(gcs, pc.fetch_all(), clock=LoopClock()), 10)
        assert values == {"MPC_XY_VEL_MAX": 12.0, "COM_OF_LOSS_T": 1.0}
        v = await asyncio.wait_for(run_client(gcs, pc.set("COM_OF_LOSS_T", 0.5)), 10)
        assert v == 0.5 and vehicle.server.p.get("COM_OF_LOSS_T") == 0.5
        await asyncio.wait_for(run_client(gcs, MissionUploader(ITEMS, target_system=1)), 10)
        assert await asyncio.wait_for(run_client(gcs, MissionClearer(target_system=1)), 10) == 0
        assert vehicle.server.m.items() == ()
    vehicle.close()


async def test_mission_upload_over_udp_recovers_from_dropped_first_response() -> None:
    vehicle = await VehicleOverUdp(
        MissionServer(1, 1, fault="drop_first", item_timeout=0.05)
    ).start()
    host, port = vehicle.link.local_address
    async with await open_link(f"udpout:{host}:{port}", system_id=255) as gcs:
        n = await asyncio.wait_for(
            run_client(gcs, MissionUploader(ITEMS, target_system=1), clock=LoopClock()), 10
        )
        assert n == 2 and len(vehicle.server.items()) == 2
    vehicle.close()


async def test_upload_to_silent_vehicle_raises_protocol_error_over_udp() -> None:
    vehicle = await VehicleOverUdp(MissionServer(1, 1, fault="no_response")).start()
    host, port = vehicle.link.local_address
    async with await open_link(f"udpout:{host}:{port}", system_id=255) as gcs:
        up = MissionUploader(ITEMS, target_system=1, timeout=0.02)
        with pytest.raises(ProtocolError, match="after 5 retries"):
            await asyncio.wait_for(run_client(gcs, up, clock=LoopClock()), 10)
    vehicle.close()


async def test_garbage_counted_and_skipped_over_udp() -> None:
    got: list = []
    event = asyncio.Event()

    def on_msg(msg, addr):
        got.append(msg)
        if msg.get_type() == "HEARTBEAT" and msg.custom_mode == 7:
            event.set()

    async with await open_link("udpin:127.0.0.1:0", system_id=1, on_message=on_msg) as rx:
        addr = rx.local_address
        codec = new_codec(9, 1)
        hb = codec.heartbeat_encode(2, 12, 0, 0, 0).pack(codec)
        bad_crc = bytearray(hb)
        bad_crc[-1] ^= 0xFF
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        me = sock.getsockname()[:2]
        try:
            for data in (
                b"hello, not mavlink",
                bytes(bad_crc),
                b"\xfd\x09junk" + hb,
                hb[:-3],
                b"\xfe\x05abc" + hb,
                codec.heartbeat_encode(2, 12, 0, 7, 0).pack(codec),
            ):
                sock.sendto(data, addr)
            await asyncio.wait_for(event.wait(), 5)
        finally:
            sock.close()
        assert [m.get_type() for m in got] == ["HEARTBEAT"] * 3
        assert rx.stats.malformed_frames >= 1
        assert rx.stats.garbage_bytes >= len(b"hello, not mavlink") + len(hb) - 3
        assert rx.stats.datagrams == 6
        assert rx.peers == [me]


async def test_command_over_udp_with_signing_and_dedup() -> None:
    key = bytes(range(32))
    dedup = CommandDeduplicator()
    executed = []
    calls = []
    second = asyncio.Event()
    third = asyncio.Event()

    def on_cmd(msg, addr):
        if msg.get_type() != "COMMAND_LONG":
            return
        calls.append(msg)
        if len(calls) == 2:
            second.set()
        if len(calls) == 3:
            third.set()
        ack = dedup.check(msg, 0.0)
        if ack is None:
            executed.append(msg.command)
            ack = command_ack_msg(msg, mavlink.MAV_RESULT_ACCEPTED)
            dedup.record(msg, ack, 0.0)
        vehicle.send(ack, addr)

    vehicle = await open_link(
        "udpin:127.0.0.1:0", system_id=1, on_message=on_cmd, signing=SigningConfig(key)
    )
    host, port = vehicle.local_address
    async with await open_link(
        f"udpout:{host}:{port}", system_id=255, signing=SigningConfig(key)
    ) as gcs:
        ack = await asyncio.wait_for(
            run_client(
                gcs,
                CommandClient(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, [1], target_system=1),
                clock=LoopClock(),
            ),
            5,
        )
        assert ack.result == 0 and executed == [400]
        # an unsigned copy and a forged copy are rejected and counted, never executed
        plain = new_codec(255, 190)
        forged = new_codec(255, 190)
        enable_signing(forged, bytes(32))
        for c in (plain, forged):
            gcs.send_bytes(c.command_long_encode(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0).pack(c))
        # a genuine retransmission (signed, confirmation 1): answered again, not re-executed
        gcs.send(
            mavlink.MAVLink_command_long_message(1, 1, 400, 1, 1, 0, 0, 0, 0, 0, 0)
        )
        await asyncio.wait_for(second.wait(), 5)  # sent last; loopback keeps order
        s = vehicle.stats.signing
        assert (s.unsigned, s.bad_signature, s.accepted) == (1, 1, 2)
        assert vehicle.stats.rejected_signature == 2
        assert executed == [400] and dedup.duplicates == 1
        # the same command sent anew (confirmation 0) is a new command: executed again
        gcs.send(
            mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        )
        await asyncio.wait_for(third.wait(), 5)
        assert executed == [400, 400] and dedup.duplicates == 1
    vehicle.close()


async def test_tcp_link_round_trip() -> None:
    codec = new_codec(1, 1)
    got = asyncio.Event()

    async def handle(reader, writer):
        data = await reader.read(1024)
        assert b"\xfd" in data
        writer.write(b"\x00garbage" + codec.heartbeat_encode(2, 12, 0, 3, 0).pack(codec))
        await writer.drain()
        got.set()

    srv = await asyncio.start_server(handle, "127.0.0.1", 0)
    port = srv.sockets[0].getsockname()[1]
    async with await open_link(f"tcp:127.0.0.1:{port}", system_id=255) as link:
        link.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        msg = await asyncio.wait_for(link.recv(), 5)
        assert msg.get_type() == "HEARTBEAT" and msg.custom_mode == 3
        assert link.stats.garbage_bytes == 8
    srv.close()
    await srv.wait_closed()


class _Sock:
    """A link's socket that would block on some sends and fail on others (the rest real)."""

    def __init__(self, sock, block, fail):
        self.sock, self.block, self.fail, self.calls = sock, block, fail, 0

    def sendto(self, data, addr):
        self.calls += 1
        if self.calls in self.block:
            raise BlockingIOError
        if self.calls in self.fail:
            raise ConnectionRefusedError
        return self.sock.sendto(data, addr)


async def test_udp_sends_bypass_the_transport_and_fall_back_to_it_in_order():
    """A link's datagrams go out on the socket itself; one that would block goes through the
    transport (which sends or queues it), in order; a send error goes to the protocol's
    error_received, as asyncio's own sendto does, and the link carries on."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    link = await open_link(f"udpout:127.0.0.1:{rx.getsockname()[1]}", system_id=1)
    try:
        assert link._sock is not None  # the fast path is on for a selector-loop UDP link
        link._sock = fake = _Sock(link._sock, block={5, 6, 30}, fail={12})
        errors = []
        link._transport.get_protocol().error_received = errors.append
        loop = asyncio.get_running_loop()
        got, t_end = [], loop.time() + 10.0
        for i in range(40):
            link.send_bytes(i.to_bytes(4, "big"))
            while True:
                try:
                    got.append(int.from_bytes(rx.recv(64), "big"))
                except BlockingIOError:
                    break
        while len(got) < 39 and loop.time() < t_end:
            await asyncio.sleep(0.005)
            with contextlib.suppress(BlockingIOError):
                got.append(int.from_bytes(rx.recv(64), "big"))
        assert got == [i for i in range(40) if i != 11]  # send 12 failed: datagram 11
        assert fake.calls == 40 and len(errors) == 1
        assert isinstance(errors[0], ConnectionRefusedError)
    finally:
        link.close()
        rx.close()
