"""The link impairment model (sans-IO) and its spec; its sender over real UDP on 127.0.0.1."""

from __future__ import annotations

import asyncio
import socket

import pytest

from chua_mission.errors import ConfigError
from chua_mission.mavlink.impair import ImpairedSender, Impairment, ImpairSpec, parse_impair

PERIOD = 0.02  # s between datagrams in the statistics below (a 50 Hz stream)


def run(spec: ImpairSpec, n: int, name: str = "link") -> tuple[Impairment, list[tuple]]:
    """Offer datagrams 0..n-1, one per PERIOD; (the model, [(arrival time, datagram)])."""
    imp = Impairment(spec, name)
    out = []
    for i in range(n):
        now = i * PERIOD
        imp.offer(i, now)
        out += [(now, x) for x in imp.due(now)]
    t = n * PERIOD + 10.0
    out += [(t, x) for x in imp.due(t)]
    return imp, out


def loss_runs(spec: ImpairSpec, n: int) -> tuple[float, float]:
    """(loss share, mean length of runs of consecutive losses) of a seeded run."""
    _, out = run(spec, n)
    got = {x for _, x in out}
    runs, cur = [], 0
    for i in range(n):
        if i in got:
            if cur:
                runs.append(cur)
            cur = 0
        else:
            cur += 1
    if cur:
        runs.append(cur)
    return 1 - len(got) / n, sum(runs) / len(runs)


def test_the_spec_of_the_issue_parses_and_round_trips():
    s = parse_impair("loss=10%,burst=4,delay=40ms,jitter=20ms,dup=1%,cut=5s-7s")
    assert (s.loss, s.burst, s.delay_s, s.jitter_s, s.dup, s.cuts) == (
        0.1, 4.0, 0.04, 0.02, 0.01, ((5.0, 7.0),))
    assert parse_impair(str(s)) == s
    assert parse_impair("cut=9s-10s,cut=1.5s-2s,seed=7").cuts == ((1.5, 2.0), (9.0, 10.0))
    assert parse_impair("delay=0.05s").delay_s == 0.05


@pytest.mark.parametrize(("text", "field", "rule"), [
    ("loss=10", "--impair loss", "percentage"),
    ("loss=100%", "--impair loss", "[0%, 100%)"),
    ("burst=4", "--impair burst", "needs loss > 0%"),
    ("loss=10%,burst=0.5", "--impair burst", ">= 1"),
    ("loss=80%,burst=2", "--impair burst", "too short"),
    ("delay=40", "--impair delay", "40ms"),
    ("delay=10ms,jitter=20ms", "--impair jitter", "must not exceed delay"),
    ("cut=7s-5s", "--impair cut", "T1 < T2"),
    ("cut=5s", "--impair cut", "T1-T2"),
    ("cut=3:2s-4s", "--impair cut", "agent id such as L3"),
    ("cut=L3:4s-2s", "--impair cut", "T1 < T2"),
    ("cut=L3:", "--impair cut", "AGENT:T1-T2"),
    ("dup=200%", "--impair dup", "[0%, 100%]"),
    ("jam=1", "--impair jam", "unknown key"),
    ("loss=1%,loss=2%", "--impair loss", "given twice"),
    ("loss", "--impair", "KEY=VALUE"),
    ("", "--impair", "KEY=VALUE"),
    ("seed=-1", "--impair seed", "integer"),
])
def test_bad_specs_name_field_value_and_rule(text, field, rule):
    with pytest.raises(ConfigError) as exc:
        parse_impair(text)
    msg = str(exc.value)
    assert field in msg and rule in msg


def test_burst_loss_has_the_asked_rate_and_mean_burst_length():
    # 10 % in bursts of 4 over 200 000 datagrams: the estimates' standard errors are about
    # 0.2 % (rate) and 0.05 (run length); the tolerances are several of them
    loss, burst = loss_runs(parse_impair("loss=10%,burst=4"), 200_000)
    assert loss == pytest.approx(0.10, abs=0.01)
    assert burst == pytest.approx(4.0, abs=0.3)
    # independent loss: runs of mean length 1 / (1 - p)
    loss, burst = loss_runs(parse_impair("loss=10%"), 200_000)
    assert loss == pytest.approx(0.10, abs=0.01)
    assert burst == pytest.approx(1 / 0.9, abs=0.05)


def test_a_seeded_run_repeats_and_links_differ():
    spec = parse_impair("loss=10%,burst=4,delay=40ms,jitter=20ms,dup=1%,seed=3")
    a, b, c = run(spec, 5000), run(spec, 5000), run(spec, 5000, name="other")
    assert a[1] == b[1] and a[0].counts == b[0].counts
    assert c[1] != a[1]
    assert run(parse_impair("loss=10%,seed=4"), 5000)[1] != run(parse_impair(
        "loss=10%,seed=5"), 5000)[1]


def test_delay_and_jitter_bound_every_arrival_and_reorder():
    spec = parse_impair("delay=40ms,jitter=20ms")
    imp = Impairment(spec, "x")
    sent = {}
    arrivals = []
    for i in range(2000):
        now = i * PERIOD
        sent[i] = now
        imp.offer(i, now)
        # poll finely: arrival time within 1 ms of when it was due
        for k in range(20):
            t = now + k * 0.001
            arrivals += [(t, x) for x in imp.due(t)]
    for k in range(1, 80):  # after the last one
        t = now + k * 0.001
        arrivals += [(t, x) for x in imp.due(t)]
    d = [t - sent[x] for t, x in arrivals]
    assert min(d) >= 0.020 - 1e-9 and max(d) <= 0.060 + 0.001
    assert 0.039 < sum(d) / len(d) < 0.042  # uniform about 40 ms (+ the 1 ms poll)
    order = [x for _, x in arrivals]
    assert sorted(order) == list(range(2000))  # nothing lost, nothing doubled
    assert order != sorted(order) and imp.counts.reordered > 0  # jitter > spacing reorders
    # without jitter, order is kept
    _, out = run(parse_impair("delay=40ms"), 500)
    assert [x for _, x in out] == list(range(500))


def test_a_cut_drops_everything_in_its_window_only():
    imp, out = run(parse_impair("cut=1s-1.5s"), 200)  # 0 .. 3.98 s
    got = {x for _, x in out}
    lost = set(range(200)) - got
    assert lost == {i for i in range(200) if 1.0 <= i * PERIOD < 1.5}
    assert imp.counts.cut == 25 and imp.counts.lost == 0


def test_an_agent_cut_drops_only_the_links_at_that_agent():
    spec = parse_impair("cut=L3:1s-1.5s,cut=F1.2:0s-0.1s")
    assert spec.cuts == () and spec.agent_cuts == (("F1.2", 0.0, 0.1), ("L3", 1.0, 1.5))
    assert parse_impair(str(spec)) == spec and str(spec) == "cut=F1.2:0s-0.1s,cut=L3:1s-1.5s"
    window = {i for i in range(200) if 1.0 <= i * PERIOD < 1.5}
    for ends, cut in ((("L2", "L3"), window), (("L3",), window), (("L1", "L2"), set()),
                      ((), set())):
        imp = Impairment(spec, "x", ends)
        for i in range(200):
            imp.offer(i, i * PERIOD)
        got = {x for x in imp.due(10.0)}
        assert set(range(200)) - got == cut, ends
        assert imp.counts.cut == len(cut)
    # a whole-network cut still cuts every link, beside the agent's
    both = Impairment(parse_impair("cut=0s-0.5s,cut=L3:1s-1.5s"), "y", ("L1",))
    for i in range(200):
        both.offer(i, i * PERIOD)
    assert both.counts.cut == 25


def test_duplicates_arrive_twice():
    imp, out = run(parse_impair("dup=10%,seed=1"), 10_000)
    xs = [x for _, x in out]
    extra = len(xs) - len(set(xs))
    assert extra == imp.counts.duplicated
    assert 800 < extra < 1200
    assert imp.counts.delivered == len(xs) == 10_000 + extra


def test_no_delay_for_an_item_offered_without_it():
    imp = Impairment(parse_impair("delay=40ms"), "x")
    imp.offer("now", 1.0, delay=False)
    assert imp.due(1.0) == ["now"] and imp.counts.delayed == 0


@pytest.fixture
def udp_pair():
    """(rx, tx): a non-blocking receiver on an OS-chosen port of 127.0.0.1 and a sender."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    yield rx, tx
    rx.close()
    tx.close()


async def test_the_sender_delays_datagrams_on_the_wall_clock_over_udp(udp_pair):
    loop = asyncio.get_running_loop()
    rx, tx = udp_pair
    got: list[tuple[float, bytes]] = []
    sender = ImpairedSender(parse_impair("delay=50ms,dup=100%"), "udp",
                            lambda d, a: tx.sendto(d, a))
    t0 = loop.time()
    sender.send(b"x", rx.getsockname(), "rx")
    assert sender.counts()["total"]["delayed"] == 2  # both copies held
    for _ in range(2):
        data = await asyncio.wait_for(loop.sock_recv(rx, 100), 5.0)
        got.append((loop.time() - t0, data))
    assert [d for _, d in got] == [b"x", b"x"]
    assert got[0][0] >= 0.05 - 0.002  # not before its delay
    assert sender.counts()["rx"]["delivered"] == 2
    sender.close()


async def test_drain_sends_what_is_held_and_close_alone_drops_it_over_udp(udp_pair):
    loop = asyncio.get_running_loop()
    rx, tx = udp_pair
    spec = parse_impair("delay=40ms,jitter=20ms")
    first = ImpairedSender(spec, "udp", lambda d, a: tx.sendto(d, a))
    for i in range(5):
        first.send(bytes([i]), rx.getsockname(), "rx")
    assert first.pending == 5  # each held 20-60 ms
    assert await first.drain() and first.pending == 0
    first.close()
    got = {await asyncio.wait_for(loop.sock_recv(rx, 100), 5.0) for _ in range(5)}
    assert got == {bytes([i]) for i in range(5)}
    assert first.counts()["rx"]["delivered"] == 5
    # closed at once, a sender drops what it holds: nothing arrives, none delivered
    second = ImpairedSender(spec, "udp", lambda d, a: tx.sendto(d, a))
    second.send(b"late", rx.getsockname(), "rx")
    second.close()
    marker = ImpairedSender(parse_impair("delay=80ms"), "m", lambda d, a: tx.sendto(d, a))
    marker.send(b"marker", rx.getsockname(), "rx")  # due after "late" would have been
    assert await asyncio.wait_for(loop.sock_recv(rx, 100), 5.0) == b"marker"
    assert second.pending == 1 and second.counts()["rx"]["delivered"] == 0
    marker.close()


async def test_an_impaired_link_delays_and_counts_both_ways_over_udp():
    from chua_mission.mavlink.dialect import mavlink
    from chua_mission.mavlink.link import open_link

    hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    loop = asyncio.get_running_loop()
    async with await open_link("udpin:127.0.0.1:0", system_id=1) as server:
        host, port = server.local_address
        async with await open_link(f"udpout:{host}:{port}", system_id=2) as client:
            client.impair(parse_impair("delay=40ms"), "client")
            t0 = loop.time()
            client.send(hb)
            assert client.impair_counts()["out"]["delayed"] == 1
            msg = await asyncio.wait_for(server.recv(), 5.0)
            assert msg.get_type() == "HEARTBEAT" and loop.time() - t0 >= 0.04 - 0.002
            # and the way back, through the client's incoming impairment
            t1 = loop.time()
            server.send(hb)
            msg = await asyncio.wait_for(client.recv(), 5.0)
            assert loop.time() - t1 >= 0.04 - 0.002
            assert client.impair_counts()["in"]["delivered"] == 1


async def test_only_udp_links_are_impaired():
    from chua_mission.mavlink.endpoint import parse_endpoint
    from chua_mission.mavlink.link import Link

    link = Link(parse_endpoint("tcp:127.0.0.1:5760"), system_id=1)
    with pytest.raises(ConfigError, match="UDP links only"):
        link.impair(parse_impair("loss=1%"), "x")


@pytest.mark.parametrize("argv", [
    ["demo", "tests/flight/small.toml", "--impair", "loss=10"],
    ["emulate", "--impair", "delay=10ms,jitter=20ms"],
    ["fly", "missions/first-flight-3.toml", "--fleet", "missions/fleets/nope.toml",
     "--impair", "cut=7s-5s"],
])
def test_a_bad_impair_option_exits_2_naming_it(argv, capsys):
    from chua_mission.cli import main

    assert main(argv) == 2
    assert "--impair" in capsys.readouterr().err


async def test_an_impaired_swarm_socket_cuts_each_destination_over_udp():
    from chua_mission.fleet import Fleet, FleetAgent, SwarmPlan
    from chua_mission.flight.swarm.sockets import SwarmSocket
    from chua_mission.profiles import resolve_profile

    ports = []
    for _ in range(2):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        ports.append(s)
    prof = resolve_profile("emulated-ideal")
    addrs = [s.getsockname() for s in ports]
    agents = (FleetAgent("L1", "generating-leader", 1, None, 1, "udpout:127.0.0.1:1", prof,
                         swarm=addrs[0]),
              FleetAgent("L2", "leader", 2, None, 2, "udpout:127.0.0.1:2", prof,
                         swarm=addrs[1]))
    for s in ports:
        s.close()
    fleet = Fleet("t", agents, swarm=SwarmPlan(gcs=None))
    got: list[bytes] = []
    arrived = asyncio.Event()
    rx = SwarmSocket(fleet, "L2", lambda d: (got.append(d), arrived.set()))
    tx = SwarmSocket(fleet, "L1", lambda d: None, impair=parse_impair("delay=30ms,dup=100%"))
    await rx.open()
    await tx.open()
    try:
        tx.send(b"state", ["L2"])
        await asyncio.wait_for(arrived.wait(), 5.0)
        while len(got) < 2:
            arrived.clear()
            await asyncio.wait_for(arrived.wait(), 5.0)
        assert got == [b"state", b"state"]
        c = tx.impair_counts()
        assert c["L2"]["duplicated"] == 1 and c["total"]["delivered"] == 2
    finally:
        tx.close()
        rx.close()
