"""Per-link .tlog files that pymavlink's own reader (mavlogdump.py's) reads without loss.

One MAVLink frame per tlog record: datagrams holding several frames are split, garbage is not
written (counted instead). And the documented way (docs/tlogs.md) to make mavlogdump.py decode
CHUA_RATE works.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pymavlink
import pytest
from pymavlink import mavutil

from chua_mission.flight.log import FlightLog, TlogWriter, read_tlog
from chua_mission.flight.swarm.ratelink import RateSender
from chua_mission.flight.vehicle.link import VehicleLink
from chua_mission.mavlink.dialect import install_into_pymavlink, mavlink, new_codec, pack_message

GARBAGE = b"\xfd\x09\x00\x00garbage\xfe\x03\x00" + bytes(range(40))


def _frames(codec, i: int) -> list[bytes]:
    """What the emulator packs into one datagram: several telemetry frames."""
    return [
        pack_message(codec, codec.local_position_ned_encode(i * 20, 1.0 * i, 2.0, -10.0,
                                                            0.5, 0.0, 0.0)),
        pack_message(codec, codec.global_position_int_encode(i * 20, 473977000, 85455000,
                                                             500000, 10000, 0, 0, 0, 0)),
        pack_message(codec, codec.sys_status_encode(0, 0, 0, 500, 12000, -1, 90, 0, 0, 0,
                                                    0, 0, 0)),
    ]


def _read_all(path: Path) -> Counter:
    """Every message pymavlink's tlog reader returns (the reader mavlogdump.py uses)."""
    conn = mavutil.mavlink_connection(str(path))
    got: Counter = Counter()
    while (m := conn.recv_msg()) is not None:
        got[m.get_type()] += 1
    conn.close()
    return got


def test_datagrams_of_several_frames_and_garbage_become_one_record_per_frame(tmp_path):
    codec = new_codec(1, 1)
    path = tmp_path / "v.tlog"
    w = TlogWriter(path)
    n = 50
    for i in range(n):
        w.write_datagram(b"".join(_frames(codec, i)) + (GARBAGE if i % 5 == 0 else b""),
                         t=1000.0 + i * 0.02)
    w.close()
    assert w.packets == 3 * n
    assert w.garbage_bytes > 0  # not written, counted
    assert all(p[0] in (0xFD, 0xFE) for _, p in read_tlog(path))
    got = _read_all(path)
    assert got == {"LOCAL_POSITION_NED": n, "GLOBAL_POSITION_INT": n, "SYS_STATUS": n}
    assert path.stat().st_size == sum(8 + len(f) for i in range(n)
                                      for f in _frames(new_codec(1, 1), i))


async def test_vehicle_link_tlog_over_udp_has_every_message_and_no_garbage(tmp_path):
    """Real UDP on 127.0.0.1: an emulator-like vehicle sends datagrams of three frames, some
    with garbage appended; the VehicleLink's tlog (as the runner sets it up) reads back in
    pymavlink with every message, no BAD_DATA, and the garbage counted in the link stats."""
    log = FlightLog(tmp_path / "log")
    tl = log.tlog("L1-sys1")
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    veh.bind(("127.0.0.1", 0))
    veh.setblocking(False)
    link = VehicleLink("L1", "udpin:127.0.0.1:0", 1, tlog=tl.write)
    await link.open()
    codec = new_codec(1, 1)
    n, lone = 40, 20
    try:
        addr = link.link.local_address
        for i in range(n):
            dgram = b"".join(_frames(codec, i)) + (GARBAGE if i % 4 == 0 else b"")
            veh.sendto(dgram, addr)
        for i in range(n, n + lone):  # lone LOCAL_POSITION_NED: the fast path
            veh.sendto(_frames(codec, i)[0], addr)
        await link.wait_for(lambda t: t.local is not None and t.local.time_boot_ms
                            == (n + lone - 1) * 20, 5.0, "last LOCAL_POSITION_NED")
        await link.wait_for(lambda t: t.sys_status is not None, 5.0, "SYS_STATUS")
        garbage = link.link.stats.garbage_bytes
    finally:
        link.close()
        veh.close()
        log.close()
    assert garbage > 0
    got = _read_all(tmp_path / "log" / "links" / "L1-sys1.tlog")
    assert "BAD_DATA" not in got
    assert got == {"LOCAL_POSITION_NED": n + lone, "GLOBAL_POSITION_INT": n, "SYS_STATUS": n}


def _pymavlink_overlay(root: Path) -> Path:
    """A copy of the installed pymavlink made of symlinks, except dialects/v20 whose entries
    are linked one by one, so installing a dialect into it leaves the shared venv alone."""
    src = Path(pymavlink.__file__).parent
    dst = root / "pymavlink"
    dst.mkdir(parents=True)
    for entry in src.iterdir():
        if entry.name != "dialects":
            (dst / entry.name).symlink_to(entry)
    (dst / "dialects").mkdir()
    for entry in (src / "dialects").iterdir():
        if entry.name != "v20":
            (dst / "dialects" / entry.name).symlink_to(entry)
    (dst / "dialects" / "v20").mkdir()
    for entry in (src / "dialects" / "v20").iterdir():
        if entry.name != "__pycache__":
            (dst / "dialects" / "v20" / entry.name).symlink_to(entry)
    return dst / "dialects" / "v20"


@pytest.mark.slow
def test_documented_install_lets_mavlogdump_decode_chua_rate(tmp_path):
    key = bytes(range(32))
    tx = RateSender(key, 1)
    path = tmp_path / "swarm-rate.tlog"
    w = TlogWriter(path)
    for seq in range(5):
        w.write(tx.pack(0.02 * seq, seq, 1.25 + seq, arrived=seq == 4), t=1000.0 + seq)
    w.close()
    v20 = _pymavlink_overlay(tmp_path / "overlay")
    env = dict(os.environ, PYTHONPATH=f"{tmp_path / 'overlay'}{os.pathsep}src")
    env.pop("MAVLINK_DIALECT", None)
    env.pop("MAVLINK20", None)
    # the documented command: python -m chua_mission.mavlink.dialect install [DIR]
    out = subprocess.run([sys.executable, "-m", "chua_mission.mavlink.dialect", "install",
                          str(v20)], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert (v20 / "chua.py").is_file() and not (v20 / "chua.py").is_symlink()
    mavlogdump = Path(sys.executable).parent / "mavlogdump.py"
    dump = subprocess.run([sys.executable, str(mavlogdump), "--dialect", "chua", str(path)],
                          env=env, capture_output=True, text=True, timeout=120)
    assert dump.returncode == 0, dump.stderr
    lines = [ln for ln in dump.stdout.splitlines() if ln.strip()]
    assert len(lines) == 5 and all("CHUA_RATE" in ln for ln in lines), dump.stdout
    assert "sdot : 3.25" in lines[2] and "seq : 4" in lines[4]
    assert "UNKNOWN" not in dump.stdout and "BAD_DATA" not in dump.stdout


def test_install_refuses_a_missing_directory(tmp_path):
    try:
        install_into_pymavlink(tmp_path / "nope")
    except FileNotFoundError as exc:
        assert "nope" in str(exc)
    else:
        raise AssertionError("no error")



async def test_setpoints_on_the_wire_and_in_the_tlog_are_pymavlinks_bytes(tmp_path):
    """Real UDP on 127.0.0.1: every setpoint the runner's hot path sends (fast packer, one
    C-level pack per tlog record) is byte for byte what pymavlink's own encoder packs for
    the same fields and sequence number, and pymavlink's tlog reader gets them all back."""
    import asyncio
    import random

    log = FlightLog(tmp_path / "log")
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    veh.bind(("127.0.0.1", 0))
    veh.setblocking(False)
    link = VehicleLink("F1.1", f"udpout:127.0.0.1:{veh.getsockname()[1]}", 4,
                       tlog=log.tlog("F1.1-sys4").write)
    await link.open()
    ref = new_codec(245, 190)  # the runner's own system and component ids
    rng = random.Random(3)
    loop = asyncio.get_running_loop()
    want = []
    try:
        for k in range(300):
            ms = rng.randrange(2**32)
            mask = rng.choice([3527, 3135, 3079, 3576])
            pos, vel, acc = ([rng.uniform(-40, 40) if rng.random() < 0.8 else 0.0
                              for _ in range(3)] for _ in range(3))
            link.send_setpoint(ms, mask, pos=pos, vel=vel, acc=acc)
            ref.seq = k % 256
            want.append(bytes(ref.set_position_target_local_ned_encode(
                ms, 4, 1, mavlink.MAV_FRAME_LOCAL_NED, mask, *pos, *vel, *acc, 0.0,
                0.0).pack(ref)))  # pymavlink's encoder, the same sequence number
            got, _ = await asyncio.wait_for(loop.sock_recvfrom(veh, 4096), 5.0)
            assert got == want[-1], k
    finally:
        link.close()
        veh.close()
        log.close()
    path = tmp_path / "log" / "links" / "F1.1-sys4.tlog"
    assert [p for _, p in read_tlog(path)] == want
    assert _read_all(path) == {"SET_POSITION_TARGET_LOCAL_NED": len(want)}


@contextlib.asynccontextmanager
async def _tlogged_link(tmp_path: Path):
    """Real UDP on 127.0.0.1: a vehicle socket and L1's VehicleLink, tlogged to
    tmp_path/log/links/L1-sys1.tlog, every datagram its framer gets recorded -> (vehicle
    socket, link, the framer's datagrams, system 1's codec); all closed on exit."""
    log = FlightLog(tmp_path / "log")
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    veh.bind(("127.0.0.1", 0))
    veh.setblocking(False)
    link = VehicleLink("L1", "udpin:127.0.0.1:0", 1, tlog=log.tlog("L1-sys1").write)
    await link.open()
    framed: list[bytes] = []
    feed = link.link.framer.feed_datagram
    link.link.framer.feed_datagram = lambda data: (framed.append(data), feed(data))[1]
    try:
        yield veh, link, framed, new_codec(1, 1)
    finally:
        link.close()
        veh.close()
        log.close()


async def test_messages_nobody_reads_are_tlogged_and_counted_without_being_decoded(tmp_path):
    """Real UDP on 127.0.0.1: lone ATTITUDE frames (streamed, read by nothing in a flight)
    are written to the tlog byte for byte and counted as the framer would, without going
    through it; a listener attached gets them decoded, and a bad CRC is still refused."""
    heard = []
    sent = []
    async with _tlogged_link(tmp_path) as (veh, link, framed, codec):
        addr = link.link.local_address

        def burst(i0: int, n: int) -> None:
            for i in range(i0, i0 + n):
                for m in (codec.attitude_encode(i * 20, 0.01 * i, 0.0, 1.0, 0.0, 0.0, 0.0),
                          codec.local_position_ned_encode(i * 20, 1.0, 2.0, -10.0, 0, 0, 0)):
                    sent.append(pack_message(codec, m))
                    veh.sendto(sent[-1], addr)

        async def until(ms: int) -> None:
            await link.wait_for(lambda t: t.local is not None
                                and t.local.time_boot_ms == ms, 5.0, "LOCAL_POSITION_NED")

        burst(0, 30)
        await until(29 * 20)
        skipped = link.link.stats.messages_in
        bad = bytearray(pack_message(codec, codec.attitude_encode(0, 0, 0, 0, 0, 0, 0)))
        bad[-1] ^= 0xFF
        veh.sendto(bytes(bad), addr)
        with link.listening(lambda lk, m: heard.append(m.get_type())):
            burst(30, 10)
            await until(39 * 20)
        malformed = link.link.stats.malformed_frames
    assert skipped == 30 and link.received == 80
    assert framed[0] == bytes(bad)  # the bad frame went to the framer, which refused it
    assert len(framed) == 11 and malformed == 1
    assert heard.count("ATTITUDE") == 10
    assert [p for _, p in read_tlog(tmp_path / "log" / "links" / "L1-sys1.tlog")] == sent
    assert link.frames_missed == 1  # the refused frame's sequence number, no other


async def test_a_datagram_of_telemetry_and_unread_frames_is_taken_frame_by_frame(tmp_path):
    """Real UDP on 127.0.0.1: LOCAL_POSITION_NED + ATTITUDE in one datagram (the emulator
    packs a period's streams together) are tlogged frame by frame, byte for byte, the
    position used, without the framer; with garbage appended the framer takes the datagram
    (and writes only the frames, counting the garbage) as before."""
    sent = []
    async with _tlogged_link(tmp_path) as (veh, link, framed, codec):
        addr = link.link.local_address
        for i in range(30):
            pair = [pack_message(codec, codec.local_position_ned_encode(
                        i * 20, 1.0 * i, 2.0, -10.0, 0.5, 0.0, 0.0)),
                    pack_message(codec, codec.attitude_encode(i * 20, 0.01, 0, 1, 0, 0, 0))]
            sent += pair
            veh.sendto(b"".join(pair) + (GARBAGE if i >= 25 else b""), addr)
        await link.wait_for(lambda t: t.local is not None and t.local.time_boot_ms == 29 * 20,
                            5.0, "the last LOCAL_POSITION_NED")
        garbage = link.link.stats.garbage_bytes
    assert len(framed) == 5 and garbage > 0  # the five with garbage, and only they
    assert [p for _, p in read_tlog(tmp_path / "log" / "links" / "L1-sys1.tlog")] == sent
    assert link.received == 60 and link.local_count == 30 and link.frames_missed == 0
