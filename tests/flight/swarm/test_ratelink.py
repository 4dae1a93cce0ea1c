"""Signed CHUA_RATE: accepted from leader 1 only; unsigned, forged, replayed counted and dropped."""

from __future__ import annotations

import asyncio
import os
import sys
import textwrap

import pytest

from chua_mission.flight.swarm.ratelink import RateFilter, RateReceiverProtocol, RateSender
from chua_mission.mavlink.dialect import new_codec

KEY = bytes(range(32))


def make():
    now = [0.0]
    return RateSender(KEY, 1), RateFilter(KEY, 1, lambda: now[0]), now


def test_genuine_rate_is_accepted_with_its_fields():
    tx, rx, now = make()
    now[0] = 3.0
    (r,) = rx.feed(tx.pack(2.5, 7, 1.75, arrived=True))
    assert (r.sdot, r.seq, r.sent_time, r.received_at, r.arrived) == (1.75, 7, 2.5, 3.0, True)
    assert rx.counters.accepted == 1 and rx.counters.rejected == 0


def test_unsigned_forged_replayed_wrong_sender_are_rejected_and_counted():
    tx, rx, _ = make()
    plain = new_codec(1, 1)
    assert rx.feed(bytes(plain.chua_rate_encode(0, 1, 9.0, 0).pack(plain))) == []
    assert rx.counters.unsigned == 1
    forger = RateSender(os.urandom(32), 1)
    assert rx.feed(forger.pack(0.0, 2, 9.0)) == []
    assert rx.counters.bad_signature == 1
    good = tx.pack(0.0, 3, 2.0)
    assert len(rx.feed(good)) == 1
    assert rx.feed(good) == []  # the same packet again
    assert rx.counters.replayed == 1
    impostor = RateSender(KEY, 9)  # holds the key, is not leader 1
    assert rx.feed(impostor.pack(0.0, 4, 9.0)) == []
    assert rx.counters.wrong_sender == 1
    assert rx.feed(b"\xfd\x09garbage") == []
    assert rx.counters.malformed == 1
    assert rx.counters.accepted == 1


def test_forged_future_timestamp_does_not_lock_out_the_real_sender():
    tx, rx, _ = make()
    forger = RateSender(os.urandom(32), 1)
    forger.codec.signing.timestamp += 10**12  # far future
    assert rx.feed(forger.pack(0.0, 1000, 9.0)) == []
    assert len(rx.feed(tx.pack(0.0, 1, 2.0))) == 1


def test_older_sequence_number_is_rejected_even_if_freshly_signed():
    tx, rx, _ = make()
    assert len(rx.feed(tx.pack(0.0, 10, 2.0))) == 1
    assert rx.feed(tx.pack(0.0, 9, 5.0)) == []
    assert rx.counters.replayed == 1


@pytest.mark.slow
async def test_second_process_injecting_rates_over_udp_cannot_change_the_rate():
    loop = asyncio.get_running_loop()
    got = []
    rx = RateFilter(KEY, 1, loop.time)
    arrived = asyncio.Event()

    def deliver(r):
        got.append(r)
        arrived.set()

    transport, proto = await loop.create_datagram_endpoint(
        lambda: RateReceiverProtocol(rx, deliver), local_addr=("127.0.0.1", 0))
    port = transport.get_extra_info("sockname")[1]
    try:
        # another process: unsigned, wrong key, and replays of a genuine packet it sniffed
        tx = RateSender(KEY, 1)
        sniffed = tx.pack(0.0, 1, 2.0)
        script = textwrap.dedent(f"""
            import os, socket
            from chua_mission.flight.swarm.ratelink import RateSender
            from chua_mission.mavlink.dialect import new_codec
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            c = new_codec(1, 1)
            bad = RateSender(os.urandom(32), 1)
            to = ("127.0.0.1", {port})
            for k in range(50):
                s.sendto(bytes(c.chua_rate_encode(0, 100 + k, 9.0, 0).pack(c)), to)
                s.sendto(bad.pack(0.0, 200 + k, 9.0), to)
                s.sendto(bytes.fromhex({sniffed.hex()!r}), to)
            s.sendto(b"done", to)
        """)
        transport.sendto(sniffed, ("127.0.0.1", port))
        await asyncio.wait_for(arrived.wait(), 5)
        proc = await asyncio.create_subprocess_exec(sys.executable, "-c", script)
        assert await asyncio.wait_for(proc.wait(), 30) == 0

        async def drained():
            while rx.counters.malformed < 1:  # the b"done" marker
                await asyncio.sleep(0.01)
        await asyncio.wait_for(drained(), 5)
        transport.sendto(tx.pack(0.02, 2, 2.5), ("127.0.0.1", port))

        async def second():
            while len(got) < 2:
                await asyncio.sleep(0.01)
        await asyncio.wait_for(second(), 5)
    finally:
        transport.close()
    assert [r.sdot for r in got] == [2.0, 2.5]
    c = rx.counters
    assert c.unsigned == 50 and c.bad_signature == 50 and c.replayed == 50
    assert c.accepted == 2


@pytest.mark.parametrize("bad", [b"", b"\xfe", b"\x00" * 20])
def test_junk_never_raises(bad):
    _, rx, _ = make()
    assert rx.feed(bad) == []
