"""CHUA_RATE bound to one flight: a rate captured in an earlier flight (same key, under a minute
old) is rejected in the next flight and cannot move the receivers' sequence state; a validly
signed frame whose seq jumps further than the sender can have advanced is refused and counted."""

from __future__ import annotations

import asyncio
import os
import socket

import pytest

from chua_mission.flight.swarm.ratelink import (
    RateFilter,
    RateReceiverProtocol,
    RateSender,
    new_flight_id,
)

KEY = bytes(range(32))
RATE_HZ = 50.0


def flight(key: bytes = KEY, fid: int | None = None):
    """One flight's sender and one leader's filter, with a mission clock the test drives."""
    fid = new_flight_id() if fid is None else fid
    now = [0.0]
    tx = RateSender(key, 1, flight_id=fid)
    rx = RateFilter(key, 1, lambda: now[0], flight_id=fid, max_rate_hz=RATE_HZ)
    return tx, rx, now


def test_flight_ids_are_random_nonzero_64_bit():
    ids = {new_flight_id() for _ in range(100)}
    assert len(ids) == 100 and all(0 < i < 2**64 for i in ids)


def test_rates_replayed_from_the_previous_flight_are_rejected_and_genuine_ones_all_accepted():
    tx1, rx1, now1 = flight()
    captured = []
    for seq in range(4000):  # flight 1: 80 s at 50 Hz; the attacker keeps every frame
        now1[0] = seq / RATE_HZ
        data = tx1.pack(seq / RATE_HZ, seq, 2.0)
        assert len(rx1.feed(data)) == 1
        captured.append(data)
    tx2, rx2, now2 = flight()  # the next flight, same key, seconds later
    late = captured[3915]  # a late frame of flight 1: seq 3915
    assert rx2.feed(late) == []  # before the first genuine rate
    got = []
    for seq in range(500):
        now2[0] = seq / RATE_HZ
        got += rx2.feed(captured[(seq * 7) % len(captured)])  # replays interleaved
        got += rx2.feed(tx2.pack(seq / RATE_HZ, seq, 1.5))
        got += rx2.feed(late)
    assert [r.seq for r in got] == list(range(500))
    assert all(r.sdot == 1.5 for r in got)
    c = rx2.counters
    assert c.accepted == 500 and c.wrong_flight == 1 + 2 * 500
    assert c.replayed == 0 and c.seq_jump == 0 and c.bad_signature == 0


def test_a_previous_flight_under_another_key_is_rejected_too():
    tx1, _, _ = flight(key=os.urandom(32))
    tx2, rx2, _ = flight()
    assert rx2.feed(tx1.pack(0.0, 3915, 9.0)) == []
    assert rx2.counters.bad_signature == 1
    assert len(rx2.feed(tx2.pack(0.0, 0, 1.0))) == 1


def test_an_unbound_sender_is_not_this_flights_rate():
    _, rx, _ = flight()
    old = RateSender(KEY, 1)  # flight_id 0: a sender that does not bind its rate
    assert rx.feed(old.pack(0.0, 1, 9.0)) == [] and rx.counters.wrong_flight == 1


def test_a_signed_seq_far_ahead_is_refused_and_does_not_lock_out_the_stream():
    tx, rx, now = flight()
    assert [r.seq for r in rx.feed(tx.pack(0.0, 0, 1.0))] == [0]
    assert rx.feed(tx.pack(0.02, 3915, 9.0)) == []  # key holder, right flight, seq jump
    assert rx.counters.seq_jump == 1
    for seq in range(1, 100):
        now[0] = seq / RATE_HZ
        assert [r.seq for r in rx.feed(tx.pack(seq / RATE_HZ, seq, 1.0))] == [seq]
    # an outage: 10 s without rates, then the stream resumes 500 periods later: accepted
    now[0] += 10.0
    assert [r.seq for r in rx.feed(tx.pack(now[0], 99 + 500, 1.0))] == [599]
    assert rx.counters.accepted == 101 and rx.counters.seq_jump == 1


def test_a_first_frame_far_ahead_of_the_flight_start_is_refused():
    tx, rx, now = flight()
    assert rx.feed(tx.pack(0.0, 10**6, 9.0)) == [] and rx.counters.seq_jump == 1
    assert [r.seq for r in rx.feed(tx.pack(0.0, 0, 1.0))] == [0]


@pytest.mark.parametrize("bad", [-1.0, 0.0, float("nan"), float("inf")])
def test_bad_max_rate_is_named(bad):
    with pytest.raises(ValueError, match="max_rate_hz"):
        RateFilter(KEY, 1, lambda: 0.0, flight_id=1, max_rate_hz=bad)


async def test_replay_of_the_previous_flight_over_udp_is_rejected():
    """Real UDP on 127.0.0.1: flight 2's receiver (RateReceiverProtocol) gets flight 1's
    captured frames from an attacker's socket interleaved with flight 2's genuine rates."""
    loop = asyncio.get_running_loop()
    tx1 = RateSender(KEY, 1, flight_id=new_flight_id())
    captured = [tx1.pack(k / RATE_HZ, k, 9.0) for k in range(3900, 3950)]
    fid = new_flight_id()
    tx2 = RateSender(KEY, 1, flight_id=fid)
    rx = RateFilter(KEY, 1, loop.time, flight_id=fid, max_rate_hz=RATE_HZ)
    got = []
    arrived = asyncio.Event()

    def deliver(r):
        got.append(r)
        arrived.set()

    transport, _ = await loop.create_datagram_endpoint(
        lambda: RateReceiverProtocol(rx, deliver), local_addr=("127.0.0.1", 0))
    to = transport.get_extra_info("sockname")[:2]
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    leader1 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        n = 40
        for seq in range(n):
            attacker.sendto(captured[seq], to)
            arrived.clear()
            leader1.sendto(tx2.pack(seq / RATE_HZ, seq, 1.5), to)
            await asyncio.wait_for(arrived.wait(), 5)
        attacker.sendto(b"done", to)

        async def drained():
            while rx.counters.malformed < 1:
                await asyncio.sleep(0.005)
        await asyncio.wait_for(drained(), 5)
    finally:
        transport.close()
        attacker.close()
        leader1.close()
    assert [r.seq for r in got] == list(range(n))
    assert rx.counters.wrong_flight == n and rx.counters.accepted == n
