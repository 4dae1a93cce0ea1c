"""MAVLink over a serial port (POSIX termios, no pyserial), driven through a pseudo-terminal:
frames in and out byte-exact, a write larger than the port's buffer drained, the device going
away closes the link. A distributed lockstep flight with one agent on a serial companion link
(bridged to its emulated vehicle) is the centralised flight to the last digit."""

from __future__ import annotations

import asyncio
import os
import socket
from pathlib import Path

import pytest

from chua_mission.mavlink.dialect import mavlink, new_codec, pack_message
from chua_mission.mavlink.link import open_link

pytestmark = pytest.mark.skipif(not hasattr(os, "openpty"), reason="no pseudo-terminals")


def _hb(sid: int) -> bytes:
    return bytes(pack_message(new_codec(sid, 1), mavlink.MAVLink_heartbeat_message(
        2, 12, 0, 0, 4, 3)))


async def test_frames_cross_a_serial_port_both_ways():
    master, slave = os.openpty()
    got: asyncio.Queue = asyncio.Queue()
    link = await open_link(f"serial:{os.ttyname(slave)}:921600", system_id=245,
                           component_id=190, on_message=lambda m, a: got.put_nowait(m))
    try:
        stream = _hb(1) * 3
        os.write(master, stream[:17])  # a frame split across reads is reassembled
        os.write(master, stream[17:])
        for _ in range(3):
            m = await asyncio.wait_for(got.get(), 5.0)
            assert m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1
        link.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
        loop = asyncio.get_running_loop()
        data = await asyncio.wait_for(loop.run_in_executor(None, os.read, master, 4096), 5.0)
        (back,) = new_codec(1, 1).parse_buffer(data)
        assert back.get_srcSystem() == 245 and back.type == 6
        assert link.local_address == (os.ttyname(slave), 921600)
    finally:
        link.close()
        os.close(master)
        os.close(slave)


async def test_a_write_larger_than_the_port_buffer_is_queued_and_drained():
    master, slave = os.openpty()
    link = await open_link(f"serial:{os.ttyname(slave)}:57600", system_id=245,
                           on_message=lambda m, a: None)
    try:
        frame = _hb(245)
        for _ in range(20000):  # ~420 kB: far beyond a pty's buffer
            link.send_bytes(frame)
        assert link._serial._out  # queued, not blocked, not lost
        loop = asyncio.get_running_loop()
        total = 0
        while total < 20000 * len(frame):
            total += len(await asyncio.wait_for(
                loop.run_in_executor(None, os.read, master, 65536), 10.0))
        assert total == 20000 * len(frame) and not link._serial._out
    finally:
        link.close()
        os.close(master)
        os.close(slave)


async def test_an_unplugged_device_closes_the_link():
    master, slave = os.openpty()
    link = await open_link(f"serial:{os.ttyname(slave)}:115200", system_id=245,
                           on_message=lambda m, a: None)
    os.close(slave)
    os.close(master)  # the other end goes away: reads fail with EIO

    async def closed():
        while not link.closed:
            await asyncio.sleep(0.01)
    await asyncio.wait_for(closed(), 5.0)


def test_a_bad_baud_rate_or_device_is_refused_naming_the_rule():
    from chua_mission.errors import ConfigError
    from chua_mission.mavlink.endpoint import parse_endpoint

    with pytest.raises(ConfigError, match="baud rate '1234'"):
        parse_endpoint("serial:/dev/ttyAMA0:1234")
    with pytest.raises(FileNotFoundError):
        asyncio.run(open_link("serial:/dev/no-such-tty:57600", system_id=245))


class PtyBridge:
    """A serial cable to an emulated vehicle: a pty whose other end is a UDP client of the
    vehicle (what a companion's UART to its autopilot is, with the emulator on UDP)."""

    def __init__(self, udp_port: int) -> None:
        self.master, self.slave = os.openpty()
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.peer = ("127.0.0.1", udp_port)
        loop = asyncio.get_running_loop()
        loop.add_reader(self.master, self._from_serial)
        loop.add_reader(self.sock.fileno(), self._from_vehicle)

    def _from_serial(self) -> None:
        try:
            self.sock.sendto(os.read(self.master, 65536), self.peer)
        except OSError:
            pass

    def _from_vehicle(self) -> None:
        try:
            os.write(self.master, self.sock.recv(65536))
        except OSError:
            pass

    def close(self) -> None:
        loop = asyncio.get_running_loop()
        loop.remove_reader(self.master)
        loop.remove_reader(self.sock.fileno())
        self.sock.close()
        os.close(self.master)
        os.close(self.slave)


@pytest.mark.slow
async def test_an_agent_on_a_serial_companion_link_flies_the_centralised_flight(tmp_path):
    from chua_mission.demo import run_demo
    from chua_mission.mission import load_mission

    small = Path(__file__).resolve().parents[1] / "flight" / "small.toml"
    m = load_mission(small)
    bridges = []

    async def serial_for_l2(conns):
        port = int(conns[1].rsplit(":", 1)[1])  # L2's emulated vehicle
        bridges.append(PtyBridge(port))
        return {"L2": f"serial:{bridges[0].path}:921600"}

    try:
        central = await run_demo(m, trial=2, log_dir=tmp_path / "c", mission_path=small,
                                 ideal=False)
        dist = await run_demo(m, trial=2, log_dir=tmp_path / "d", mission_path=small,
                              ideal=False, distributed="tasks", companions=serial_for_l2)
    finally:
        for b in bridges:
            b.close()
    assert dist.flight["complete"] and dist.flight["metrics"] == central.flight["metrics"]
    ev = (tmp_path / "d" / "agents" / "L2" / "events.jsonl").read_text()
    assert f'"connection": "serial:{bridges[0].path}:921600"' in ev
