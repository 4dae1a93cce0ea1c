"""Framer: frames cut out of streams and datagrams, and resynchronisation: a candidate frame
that cannot be validated (unknown message id, bad CRC, longer than its datagram) never hides a
valid frame that starts inside it."""

from __future__ import annotations

import asyncio
import random
import socket

from chua_mission.mavlink.dialect import mavlink, new_codec, pack_message
from chua_mission.mavlink.framer import Framer
from chua_mission.mavlink.link import open_link

NAN = float("nan")


def _command_long(codec) -> bytes:
    msg = mavlink.MAVLink_command_long_message(
        1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, NAN, NAN, NAN, NAN
    )
    return pack_message(codec, msg)


def _unknown_frame(sysid: int = 7, compid: int = 1, payload: bytes = b"\x01\x02\x03") -> bytes:
    """A well-formed MAVLink 2 frame of message id 0xABCDEF (not in our dialect)."""
    body = bytes([len(payload), 0, 0, 9, sysid, compid, 0xEF, 0xCD, 0xAB]) + payload
    return b"\xfd" + body + b"\x55\xaa"  # CRC unknowable without CRC_EXTRA


def test_short_garbage_before_a_valid_frame_does_not_swallow_it() -> None:
    cmd = _command_long(new_codec(255, 190))
    data = b"\xfd\x03\x00" + cmd  # parsed as a 15-byte frame of an unknown id
    f = Framer()
    msgs = f.feed(data)
    f.end_datagram()
    assert [m.get_type() for m in msgs] == ["COMMAND_LONG"]
    assert msgs[0].command == mavlink.MAV_CMD_DO_SET_MODE
    assert f.stats.unknown == 0  # the bogus candidate is garbage, not an unknown message
    assert f.stats.garbage_bytes == 3


def test_garbage_claiming_more_bytes_than_the_datagram_does_not_swallow_frames() -> None:
    codec = new_codec(255, 190)
    cmd = _command_long(codec)
    f = Framer()
    msgs = f.feed_datagram(b"\xfd\xf0\x00" + cmd + cmd)  # claims 252 bytes of payload
    assert [m.get_type() for m in msgs] == ["COMMAND_LONG", "COMMAND_LONG"]
    assert f.stats.garbage_bytes == 3


def test_well_formed_unknown_frames_are_counted_as_unknown() -> None:
    codec = new_codec(255, 190)
    hb = pack_message(codec, mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    unknown = _unknown_frame(payload=b"\x01\xfd\x02\xfe\x03")  # magic bytes inside
    f = Framer()
    msgs = f.feed_datagram(hb + unknown + hb + unknown)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "HEARTBEAT"]
    assert (f.stats.unknown, f.stats.garbage_bytes, f.stats.malformed_frames) == (2, 0, 0)
    # stream mode, fed one byte at a time: the same answer
    g = Framer()
    out = [m for b in hb + unknown + hb for m in g.feed(bytes([b]))]
    assert [m.get_type() for m in out] == ["HEARTBEAT", "HEARTBEAT"]
    assert (g.stats.unknown, g.stats.garbage_bytes) == (1, 0)


def test_unknown_frame_with_source_id_zero_is_malformed() -> None:
    f = Framer()
    assert f.feed_datagram(_unknown_frame(sysid=0)) == []
    assert (f.stats.unknown, f.stats.malformed_frames) == (0, 1)


def test_valid_frame_split_across_stream_feeds_inside_a_bogus_candidate() -> None:
    cmd = _command_long(new_codec(255, 190))
    data = b"\xfd\x03\x00" + cmd
    for cut in range(1, len(data)):
        f = Framer()
        out = f.feed(data[:cut]) + f.feed(data[cut:])
        assert [m.get_type() for m in out] == ["COMMAND_LONG"], cut


def test_random_bytes_never_raise_and_embedded_frames_are_found() -> None:
    rng = random.Random(20261212)
    codec = new_codec(3, 1)
    frames = [
        pack_message(codec, mavlink.MAVLink_heartbeat_message(6, 8, 0, i, 0, 3)) for i in range(200)
    ]
    magic_heavy = bytes([0xFD, 0xFE, 0x00, 0x01, 0x03, 0x09, 0xFF])
    f = Framer()
    stream = Framer()
    found: list[int] = []
    streamed: list[int] = []
    for i, frame in enumerate(frames):
        n = rng.randrange(0, 40)
        if i % 2:
            garbage = bytes(rng.choice(magic_heavy) for _ in range(n))
        else:
            garbage = rng.randbytes(n)
        data = garbage + frame + rng.randbytes(rng.randrange(0, 5))
        found += [m.custom_mode for m in f.feed_datagram(data) if m.get_type() == "HEARTBEAT"]
        pos = 0
        while pos < len(data):  # the same bytes as a TCP stream, in random pieces
            step = rng.randrange(1, 64)
            for m in stream.feed(data[pos : pos + step]):
                if m.get_type() == "HEARTBEAT":
                    streamed.append(m.custom_mode)
            pos += step
    # a stream keeps a candidate until it has all the bytes its length byte claims: bytes
    # that start no candidate complete them (a frame's delivery may lag, never be lost)
    streamed += [m.custom_mode for m in stream.feed(bytes(300)) if m.get_type() == "HEARTBEAT"]
    assert found == list(range(200))
    assert streamed == list(range(200))
    for _ in range(300):  # pure noise, both modes
        noise = rng.randbytes(rng.randrange(0, 600))
        f.feed_datagram(noise)
        stream.feed(noise)
    assert f.stats.garbage_bytes > 0 and f.stats.malformed_frames > 0


async def test_garbage_then_command_long_in_one_datagram_over_udp() -> None:
    got = []
    event = asyncio.Event()

    def on_msg(msg, addr):
        got.append(msg)
        event.set()

    async with await open_link("udpin:127.0.0.1:0", system_id=1, on_message=on_msg) as rx:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        try:
            sock.sendto(b"\xfd\x03\x00" + _command_long(new_codec(255, 190)), rx.local_address)
            await asyncio.wait_for(event.wait(), 5)
        finally:
            sock.close()
    assert [m.get_type() for m in got] == ["COMMAND_LONG"]
    assert got[0].get_srcSystem() == 255
    assert rx.stats.garbage_bytes == 3 and rx.stats.unknown == 0


def test_framer_recovers_where_pymavlink_parse_buffer_loses_frames() -> None:
    codec = new_codec(1, 1)
    hb = codec.heartbeat_encode(2, 12, 0, 0, 0).pack(codec)
    data = b"\xfd\x09junkjunkjunk" + hb + hb
    assert [m.get_type() for m in new_codec(2, 1).parse_buffer(data) or []].count(
        "HEARTBEAT"
    ) < 2  # the reason Framer exists
    f = Framer()
    assert [m.get_type() for m in f.feed(data)] == ["HEARTBEAT", "HEARTBEAT"]
    # stream mode: a frame split across feeds is reassembled
    f2 = Framer()
    assert f2.feed(hb[:7]) == [] and [m.get_type() for m in f2.feed(hb[7:])] == ["HEARTBEAT"]
