"""RateSender advances the MAVLink header seq per frame; RateFilter counts what Framer rejects."""

from __future__ import annotations

from chua_mission.flight.swarm.ratelink import RateFilter, RateSender
from chua_mission.mavlink.dialect import new_codec

KEY = bytes(range(32))


def test_rate_frames_carry_advancing_header_seq():
    tx = RateSender(KEY, 1)
    rx = new_codec(255, 0)
    seqs = [rx.parse_buffer(tx.pack(0.02 * k, k, 1.0))[0].get_seq() for k in range(300)]
    assert seqs == [k % 256 for k in range(300)]


def test_frames_in_one_datagram_and_garbage_around_them():
    tx = RateSender(KEY, 1)
    rx = RateFilter(KEY, 1, lambda: 0.0)
    got = rx.feed(b"junk" + tx.pack(0.0, 1, 1.0) + tx.pack(0.02, 2, 1.5))
    assert [r.seq for r in got] == [1, 2]
    assert rx.counters.malformed == 1 and rx.counters.accepted == 2
    bad = bytearray(tx.pack(0.04, 3, 2.0))
    bad[12] ^= 0x10  # payload byte: CRC fails before the signature is looked at
    assert rx.feed(bytes(bad)) == [] and rx.counters.malformed == 2
    assert rx.counters.bad_signature == 0
