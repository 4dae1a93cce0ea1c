"""The distributed swarm network's messages, sans-IO and over real UDP on 127.0.0.1: CHUA_STATE
and CHUA_CONTROL round trips, what a receiver keeps (its Table-info row), forged, replayed,
other-flight and unsigned frames, the START that binds an agent to its flight."""

from __future__ import annotations

import asyncio
import math
import socket

import pytest

from chua_mission.fleet import Fleet, FleetAgent, SwarmPlan
from chua_mission.flight.control.measure import SwarmLayout
from chua_mission.flight.swarm.ratelink import new_flight_id
from chua_mission.flight.swarm.sockets import SwarmSocket, keepers, neighbours
from chua_mission.flight.swarm.wire import (
    HEARTBEAT_ID,
    HOLD,
    START,
    STATE_HOLD,
    ReceivedControl,
    ReceivedHeartbeat,
    ReceivedState,
    SignedSender,
    SwarmFilter,
)
from chua_mission.mavlink.dialect import CHUA_CONTROL_ID, CHUA_STATE_ID, new_codec, pack_message
from chua_mission.profiles import resolve_profile

from ..netcaps import multicast_here

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


def receiver(fid, keep=(2,), known=(1, 2, 3), clock=lambda: 0.0):
    return SwarmFilter(KEY, {CHUA_STATE_ID: {s: f"A{s}" for s in keep},
                             CHUA_CONTROL_ID: {245: "gcs"}, HEARTBEAT_ID: {245: "gcs"}},
                       clock, flight_id=fid, max_rate_hz=50.0, known=known)


def test_a_state_arrives_exactly_as_sent():
    fid = new_flight_id()
    tx = SignedSender(KEY, 2, 191, flight_id=fid)
    rx = receiver(fid)
    pos = (-17.541180123456789, 4.474238987654321)  # doubles: no float32 rounding
    (st,) = rx.feed(tx.pack_state(0.02, 1, pos, 5.0, (1.5, -0.25), (0.75, 0.5), 2.25,
                                  STATE_HOLD))
    assert isinstance(st, ReceivedState) and st.agent == "A2" and st.seq == 1
    assert st.t == 0.02 and tuple(st.pos) == pos and tuple(st.vel) == (1.5, -0.25)
    assert tuple(st.cmd) == (0.75, 0.5) and st.sdot == 2.25 and st.hold
    # the time of validity is the exact quotient of the integer microseconds
    (st,) = rx.feed(tx.pack_state(123.46, 2, pos, 5.0, (0, 0)))
    assert st.t == 123.46 and math.isnan(st.sdot) and not st.hold


def test_a_receiver_keeps_only_its_row_and_counts_outsiders_apart():
    fid = new_flight_id()
    rx = receiver(fid, keep=(2,), known=(1, 2, 3))
    for sid in (1, 3):  # participants not in this row: delivered by a router, not kept
        assert rx.feed(SignedSender(KEY, sid, 191, flight_id=fid).pack_state(
            0.0, 0, (0, 0), 0, (0, 0))) == []
    assert rx.feed(SignedSender(KEY, 9, 191, flight_id=fid).pack_state(
        0.0, 0, (0, 0), 0, (0, 0))) == []  # validly signed, not a participant
    c = rx.counters
    assert c.not_kept == 2 and c.wrong_sender == 1 and c.accepted == 0
    assert c.rejected == 1  # not_kept is not a rejection


def test_forged_replayed_unsigned_and_other_flight_states_change_nothing():
    fid = new_flight_id()
    tx = SignedSender(KEY, 2, 191, flight_id=fid)
    rx = receiver(fid)
    good = [tx.pack_state(k / 50, k, (k, 0), 5, (1, 0)) for k in range(5)]
    forged = SignedSender(OTHER_KEY, 2, 191, flight_id=fid).pack_state(0, 9, (99, 99), 5,
                                                                       (0, 0))
    old = SignedSender(KEY, 2, 191, flight_id=new_flight_id()).pack_state(0, 3, (7, 7), 5,
                                                                          (0, 0))
    plain = new_codec(2, 191)
    unsigned = bytes(pack_message(plain, plain.chua_state_encode(
        0, fid, 5.0, 5.0, 5, 0, 0, 0, 0, 0, 4, 0)))
    got = []
    for k, data in enumerate(good):
        got += rx.feed(data)
        got += rx.feed(forged) + rx.feed(old) + rx.feed(unsigned)
        got += rx.feed(good[max(0, k - 1)]) if k else []  # the previous frame again
        got += rx.feed(data[:20] + bytes([data[20] ^ 0xFF]) + data[21:])  # a flipped byte
    assert [s.seq for s in got] == [0, 1, 2, 3, 4]
    assert [s.pos[0] for s in got] == [0, 1, 2, 3, 4]
    c = rx.counters
    assert c.bad_signature == 5 and c.wrong_flight == 5 and c.unsigned == 5
    # each flipped datagram is malformed at least once; the parser then resyncs on the rest of
    # the datagram, which holds another frame start (0xFD) in some flight ids and signatures
    assert c.replayed == 4 and c.malformed >= 5


def test_start_binds_a_receiver_to_its_flight():
    fid, other = new_flight_id(), new_flight_id()
    rx = receiver(None)  # an agent before START: any flight's START passes
    gcs = SignedSender(KEY, 245, 190, flight_id=fid)
    (c,) = rx.feed(gcs.pack_control(START, 1, 1_800_000_000_000_000, 2000, (0.6, 0.8)))
    assert isinstance(c, ReceivedControl) and c.command == START and c.flight_id == fid
    assert c.t0_ms == 2000 and c.start_usec == 1_800_000_000_000_000
    assert tuple(c.u) == (0.6, 0.8)
    rx.bind(c.flight_id)
    intruder = SignedSender(KEY, 245, 190, flight_id=other)
    assert rx.feed(intruder.pack_control(HOLD, 2)) == []  # another flight's HOLD
    assert rx.counters.wrong_flight == 1
    (h,) = rx.feed(gcs.pack_control(HOLD, 2))
    assert h.command == HOLD and h.name == "hold"
    (hb,) = rx.feed(gcs.pack_heartbeat())
    assert isinstance(hb, ReceivedHeartbeat) and hb.agent == "gcs"


def test_a_seq_jump_beyond_the_rate_is_refused_without_locking_the_stream_out():
    fid = new_flight_id()
    now = [0.0]
    tx = SignedSender(KEY, 2, 191, flight_id=fid)
    rx = receiver(fid, clock=lambda: now[0])
    assert rx.feed(tx.pack_state(0, 10_000, (0, 0), 0, (0, 0))) == []
    assert rx.counters.seq_jump == 1
    assert [s.seq for s in rx.feed(tx.pack_state(0, 0, (0, 0), 0, (0, 0)))] == [0]


def test_keepers_and_neighbours_are_each_others_inverse():
    m = pytest.importorskip("chua_mission.mission").load_mission("missions/paper-30.toml")
    lay = SwarmLayout.from_matrices(m.leader_graph.adjacency(), m.follower_graph.adjacency(),
                                    m.gamma_array)
    for a in lay.agents:
        for b in neighbours(lay, a):
            assert a in keepers(lay, b)
        for b in keepers(lay, a):
            assert a in neighbours(lay, b)
    assert set(neighbours(lay, "L2")) <= set(lay.leaders)  # nothing flows from followers
    assert all(x.startswith("F1.") or x == "L1" for x in neighbours(lay, "F1.1"))


def _fleet(plan: SwarmPlan, agents: dict[str, tuple[str, int] | None]) -> Fleet:
    prof = resolve_profile("emulated-ideal")
    roles = {"L1": ("generating-leader", 1), "L2": ("leader", 2), "L3": ("leader", 3)}
    return Fleet("t", tuple(FleetAgent(a, roles[a][0], roles[a][1], None, k + 1,
                                       f"udpout:127.0.0.1:{20000 + k}", prof, {}, None, addr)
                            for k, (a, addr) in enumerate(agents.items())), swarm=plan)


async def _sockets(fleet: Fleet, names, **kw):
    got = {n: asyncio.Queue() for n in names}
    socks = {}
    for n in names:
        s = SwarmSocket(fleet, n, got[n].put_nowait, **kw.get(n, {}))
        await s.open()
        socks[n] = s
    return socks, got


async def test_states_cross_a_mesh_over_udp_to_exactly_the_named_receivers():
    free = []
    for _ in range(3):  # three free ports on loopback, chosen by the OS
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        free.append(s.getsockname())
        s.close()
    fleet = _fleet(SwarmPlan(gcs=free[0]), {"L1": free[1], "L2": free[2], "L3": None})
    socks, got = await _sockets(fleet, ["gcs", "L1", "L2"])
    try:
        fid = new_flight_id()
        tx = SignedSender(KEY, 2, 191, flight_id=fid)
        socks["L2"].send(tx.pack_state(0.5, 0, (1, 2), 5, (0, 0)), ["L1", "gcs", "L3"])
        rx = receiver(fid)
        for n in ("L1", "gcs"):
            data = await asyncio.wait_for(got[n].get(), 5.0)
            (st,) = rx.feed(data) if n == "L1" else receiver(fid).feed(data)
            assert tuple(st.pos) == (1.0, 2.0)
        assert got["L2"].empty() and socks["L2"].unreachable == {"L3"}
        assert socks["L2"].sent == 2
    finally:
        for s in socks.values():
            s.close()


async def test_through_a_router_every_participant_gets_every_frame():
    from chua_mission.flight.swarm.hub import SwarmHub

    hub = await SwarmHub.start()
    fleet = _fleet(SwarmPlan(router=hub.address, interface="127.0.0.1"),
                   {"L1": None, "L2": None, "L3": None})
    socks, got = await _sockets(fleet, ["gcs", "L1", "L2", "L3"])
    try:
        hello = SignedSender(KEY, 245, 190).pack_heartbeat()
        for n in ("gcs", "L1", "L2", "L3"):  # a router learns an endpoint from its frames
            socks[n].send(hello, [])
        await asyncio.wait_for(got["gcs"].get(), 5.0)  # the hub had learnt the gcs first

        async def learnt():
            while len(hub.endpoints) < 4:
                await asyncio.sleep(0.005)
        await asyncio.wait_for(learnt(), 5.0)
        for q in got.values():
            while not q.empty():
                q.get_nowait()
        socks["L2"].send(SignedSender(KEY, 2, 191).pack_state(0, 0, (3, 4), 5, (0, 0)), [])
        for n in ("gcs", "L1", "L3"):
            data = await asyncio.wait_for(got[n].get(), 5.0)
            assert receiver(0).feed(data)[0].pos.tolist() == [3.0, 4.0]
        hub.cut(2)  # L2's radio out of range
        socks["L2"].send(SignedSender(KEY, 2, 191).pack_state(0, 1, (5, 6), 5, (0, 0)), [])
        socks["L1"].send(hello, [])
        data = await asyncio.wait_for(got["L3"].get(), 5.0)  # L1's frame still flows
        assert receiver(0).feed(data)[0].agent == "gcs"
        assert got["gcs"].qsize() == 1 and hub.dropped >= 1  # L1's hello only
    finally:
        for s in socks.values():
            s.close()
        hub.close()


@pytest.mark.slow
async def test_multicast_on_the_loopback_interface(request):
    if not await multicast_here(request):
        return  # ran in a network namespace of its own
    port = 0
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    fleet = _fleet(SwarmPlan(multicast=("239.77.0.1", port), interface="127.0.0.1"),
                   {"L1": None, "L2": None, "L3": None})
    socks, got = await _sockets(fleet, ["L1", "L2"])
    try:
        socks["L1"].send(SignedSender(KEY, 1, 191).pack_heartbeat(), [])
        data = await asyncio.wait_for(got["L2"].get(), 5.0)
        assert data[5] == 1
    finally:
        for s in socks.values():
            s.close()


async def test_broadcast_on_loopback_reaches_every_participant_with_one_datagram():
    """Loopback's broadcast address 127.255.255.255: every participant binds the same port
    (SO_REUSEADDR) and gets each message, its own included (counted not_kept by the filter);
    the sender sends one datagram whatever the receivers."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    fleet = _fleet(SwarmPlan(broadcast=("127.255.255.255", port)),
                   {"L1": None, "L2": None, "L3": None})
    socks, got = await _sockets(fleet, ["gcs", "L1", "L2", "L3"])
    try:
        assert {sk.local_address for sk in socks.values()} == {("127.255.255.255", port)}
        fid = new_flight_id()
        socks["L2"].send(SignedSender(KEY, 2, 191, flight_id=fid).pack_state(
            0.5, 0, (7, 8), 5, (0, 0)), ["L1", "L3", "gcs"])
        assert socks["L2"].sent == 1 and not socks["L2"].unreachable
        for n in ("gcs", "L1", "L2", "L3"):
            data = await asyncio.wait_for(got[n].get(), 5.0)
            assert receiver(fid).feed(data)[0].pos.tolist() == [7.0, 8.0], n
        own = receiver(fid, keep=(1, 3))  # L2's own frame, as L2's filter sees it
        assert own.feed(data) == [] and own.counters.not_kept == 1
    finally:
        for sk in socks.values():
            sk.close()


def test_a_mesh_without_this_participants_address_is_refused_naming_the_field():
    from chua_mission.errors import ConfigError

    fleet = _fleet(SwarmPlan(gcs=("127.0.0.1", 1)), {"L1": None, "L2": None, "L3": None})
    with pytest.raises(ConfigError, match="agent L1: swarm"):
        SwarmSocket(fleet, "L1", lambda d: None)
    with pytest.raises(ConfigError, match=r"\[swarm\]"):
        SwarmSocket(_fleet(None, {"L1": None, "L2": None, "L3": None}), "L1", lambda d: None)


class LastSenderRouter:
    """What mavlink-router does with UDP server endpoints: one port per endpoint, each
    answering only its last sender; a frame goes out of every endpoint but the one it came
    in on."""

    def __init__(self) -> None:
        self.ends: list[list] = []  # [transport, last sender]

    async def open(self, n: int) -> list[tuple[str, int]]:
        loop = asyncio.get_running_loop()
        for _ in range(n):
            end = [None, None]

            class P(asyncio.DatagramProtocol):
                def datagram_received(s, data, addr, end=end):
                    end[1] = addr
                    for other in self.ends:
                        if other is not end and other[1] is not None:
                            other[0].sendto(data, other[1])

            end[0], _ = await loop.create_datagram_endpoint(P, local_addr=("127.0.0.1", 0))
            self.ends.append(end)
        return [e[0].get_extra_info("sockname")[:2] for e in self.ends]

    def close(self) -> None:
        for e in self.ends:
            e[0].close()


async def test_one_router_port_per_participant_works_like_mavlink_router_endpoints():
    router = LastSenderRouter()
    gcs_port, l1_port, l2_port = await router.open(3)
    prof = resolve_profile("emulated-ideal")
    fleet = Fleet("t", (
        FleetAgent("L1", "generating-leader", 1, None, 1, "udpout:127.0.0.1:1", prof, {},
                   None, None, l1_port),
        FleetAgent("L2", "leader", 2, None, 2, "udpout:127.0.0.1:2", prof, {}, None, None,
                   l2_port)), swarm=SwarmPlan(gcs_router=gcs_port, interface="127.0.0.1"))
    socks, got = await _sockets(fleet, ["gcs", "L1", "L2"])
    try:
        hb = SignedSender(KEY, 245, 190).pack_heartbeat()
        for n in ("gcs", "L1", "L2"):  # each endpoint learns its participant
            socks[n].send(hb, [])
        await asyncio.wait_for(got["gcs"].get(), 5.0)
        socks["L2"].send(SignedSender(KEY, 2, 191).pack_state(0, 0, (8, 9), 5, (0, 0)), [])
        for n in ("gcs", "L1"):
            while True:
                data = await asyncio.wait_for(got[n].get(), 5.0)
                recs = receiver(0).feed(data)
                if recs and isinstance(recs[0], ReceivedState):
                    assert recs[0].pos.tolist() == [8.0, 9.0]
                    break
    finally:
        for s in socks.values():
            s.close()
        router.close()
