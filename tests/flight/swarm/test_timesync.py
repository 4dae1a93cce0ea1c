"""An agent's clock against the ground station's (across hosts): the TIMESYNC
estimator sans-IO, the signed frames through the swarm filter, a round trip over real UDP on
127.0.0.1 with a skewed clock, and the START refusal rule."""

from __future__ import annotations

import asyncio
import socket

import pytest

from chua_mission.flight.swarm.timesync import (
    TIMESYNC_ID,
    ClockSync,
    ReceivedTimesync,
    answer,
    refusal,
)
from chua_mission.flight.swarm.wire import SignedSender, SwarmFilter

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
MS = 1_000_000  # ns


def exchange(sync: ClockSync, agent_ns: int, offset_ns: int, up_ns: int, down_ns: int,
             turn_ns: int = 0) -> bool:
    """One round trip: the request leaves the agent at ``agent_ns`` (its clock), reaches the
    station ``up_ns`` later, is answered ``turn_ns`` later and is back ``down_ns`` after."""
    ts1 = sync.request(agent_ns)
    station = agent_ns + offset_ns + up_ns + turn_ns
    tc1, echo = answer(ReceivedTimesync("gcs", 0, ts1), station)
    return sync.reply(tc1, echo, agent_ns + up_ns + turn_ns + down_ns)


def test_a_symmetric_round_trip_gives_the_offset_exactly():
    s = ClockSync()
    assert s.offset_ns is None and s.error_ns is None
    assert exchange(s, 10**18, offset_ns=-123_456_789, up_ns=200_000, down_ns=200_000)
    assert s.offset_ns == -123_456_789 and s.error_ns == 200_000


@pytest.mark.parametrize("up,down", [(0, 9 * MS), (9 * MS, 0), (3 * MS, 5 * MS)])
def test_an_asymmetric_path_errs_by_at_most_half_the_round_trip(up, down):
    s = ClockSync()
    exchange(s, 5 * 10**17, offset_ns=777 * MS, up_ns=up, down_ns=down)
    assert s.offset_ns != 777 * MS or up == down
    assert abs(s.offset_ns - 777 * MS) <= s.error_ns == (up + down + 1) // 2


def test_the_shortest_round_trip_in_the_window_wins_and_old_ones_leave_it():
    s = ClockSync()
    t = 10**18
    exchange(s, t, 50 * MS, up_ns=1 * MS, down_ns=1 * MS)  # the best, at first
    for i in range(1, 6):  # slow, lopsided replies: they must not move the estimate
        exchange(s, t + i * 10**9, 50 * MS, up_ns=30 * MS, down_ns=2 * MS)
    assert s.offset_ns == 50 * MS and s.error_ns == 1 * MS
    for i in range(6, 6 + ClockSync.WINDOW):  # the best sample ages out of the window
        exchange(s, t + i * 10**9, 50 * MS, up_ns=30 * MS, down_ns=2 * MS)
    assert s.error_ns == 16 * MS and s.offset_ns == 50 * MS + 14 * MS


def test_replies_that_answer_no_request_of_ours_are_ignored_and_counted():
    s = ClockSync()
    ts1 = s.request(10**18)
    assert not s.reply(10**18 + 5, ts1 + 1, 10**18 + MS)  # another agent's request
    assert not s.reply(0, ts1, 10**18 + MS)  # a request, not a reply
    assert not s.reply(10**18, ts1, ts1 - 1)  # back before it left
    assert not s.reply(10**18, ts1, ts1 + 2 * 10**9)  # later than MAX_RTT_NS
    assert s.reply(10**18 + 7, ts1, 10**18 + MS)
    assert not s.reply(10**18 + 7, ts1, 10**18 + MS)  # the same reply again
    assert (s.replies, s.unmatched, len(s.samples)) == (1, 5, 1)
    # two requests in the same nanosecond still get distinct stamps
    assert s.request(5) != s.request(5)


def test_the_station_answers_requests_only():
    assert answer(ReceivedTimesync("L1", 0, 42), 1000) == (1000, 42)
    assert answer(ReceivedTimesync("L1", 99, 42), 1000) is None


def test_the_start_refusal_rule_names_what_is_missing():
    s = ClockSync()
    s.request(1)
    why = refusal(s, 0.01)
    assert "no TIMESYNC answer" in why and "1 requests" in why
    exchange(s, 10**18, 0, up_ns=15 * MS, down_ns=15 * MS)  # +-15 ms > 10 ms
    why = refusal(s, 0.01)
    assert "+-15.0 ms" in why and "10 ms" in why and "half a control period" in why
    assert refusal(s, 0.02, "--clock-tolerance") is None  # a looser bound the user chose
    why = refusal(s, 0.012, "--clock-tolerance")
    assert "+-15.0 ms" in why and "at most --clock-tolerance, 12 ms" in why
    exchange(s, 10**18 + 10**9, 0, up_ns=MS, down_ns=MS)
    assert refusal(s, 0.01) is None


def station_filter():
    return SwarmFilter(KEY, {TIMESYNC_ID: {1: "L1"}}, lambda: 0.0, flight_id=None,
                       known=(1, 2, 245))


def agent_filter():
    return SwarmFilter(KEY, {TIMESYNC_ID: {245: "gcs"}}, lambda: 0.0, flight_id=None,
                       known=(1, 2, 245))


def test_signed_timesync_passes_the_swarm_filter_and_forgeries_do_not():
    gcs = station_filter()
    agent = SignedSender(KEY, 1, 191)
    (rec,) = gcs.feed(agent.pack_timesync(0, 123456789))
    assert rec == ReceivedTimesync("L1", 0, 123456789)
    forged = SignedSender(OTHER_KEY, 1, 191)
    assert gcs.feed(forged.pack_timesync(0, 5)) == []
    frame = agent.pack_timesync(0, 77)
    assert len(gcs.feed(frame)) == 1 and gcs.feed(frame) == []  # a replay
    # another agent's request is not this agent's business (a router delivers it anyway)
    assert agent_filter().feed(SignedSender(KEY, 2, 191).pack_timesync(0, 1)) == []
    c = gcs.counters
    assert (c.accepted, c.bad_signature, c.replayed) == (2, 1, 1)


async def test_a_skewed_clock_is_measured_over_udp_on_loopback():
    """The agent's clock reads 0.75 s ahead; the station answers over real UDP sockets."""
    skew = 750 * MS
    loop = asyncio.get_running_loop()
    got = asyncio.Event()
    sync = ClockSync()
    gcs_rx, agent_rx = station_filter(), agent_filter()
    gcs_tx, agent_tx = SignedSender(KEY, 245, 190), SignedSender(KEY, 1, 191)
    import time

    def clock_agent() -> int:
        return time.time_ns() + skew

    class Station(asyncio.DatagramProtocol):
        def connection_made(self, tr):
            self.tr = tr

        def datagram_received(self, data, addr):
            for rec in gcs_rx.feed(data):
                reply = answer(rec, time.time_ns())
                self.tr.sendto(gcs_tx.pack_timesync(*reply), addr)

    class Agent(asyncio.DatagramProtocol):
        def datagram_received(self, data, addr):
            for rec in agent_rx.feed(data):
                if sync.reply(rec.tc1, rec.ts1, clock_agent()) and sync.replies >= 5:
                    got.set()

    st, _ = await loop.create_datagram_endpoint(Station, local_addr=("127.0.0.1", 0),
                                                family=socket.AF_INET)
    ag, _ = await loop.create_datagram_endpoint(Agent, local_addr=("127.0.0.1", 0),
                                                family=socket.AF_INET)
    try:
        where = st.get_extra_info("sockname")
        for _ in range(5):
            ag.sendto(agent_tx.pack_timesync(0, sync.request(clock_agent())), where)
        await asyncio.wait_for(got.wait(), 5.0)
    finally:
        st.close()
        ag.close()
    assert abs(sync.offset_ns + skew) <= sync.error_ns + MS  # within the bound, and 1 ms
    assert sync.error_ns < 5 * MS
