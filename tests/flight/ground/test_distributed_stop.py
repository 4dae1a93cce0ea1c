"""The ground station's STOP to the agents of a real-time distributed flight, through a lossy
late radio, over real UDP on 127.0.0.1: the repeats run their whole STOP_REPEAT_S and what
the radio holds for its delay goes out before the station's socket closes."""

from __future__ import annotations

import asyncio
import socket
import time
from types import SimpleNamespace

from chua_mission.fleet import Fleet, FleetAgent, SwarmPlan
from chua_mission.flight.ground.phases.distributed import STOP_REPEAT_S, Monitor
from chua_mission.flight.swarm.sockets import GCS, SwarmSocket
from chua_mission.flight.swarm.timesync import TIMESYNC_ID
from chua_mission.flight.swarm.wire import (
    AGENT_COMPONENT_ID,
    GCS_SYSTEM_ID,
    HEARTBEAT_ID,
    STOP,
    ReceivedControl,
    SignedSender,
    SwarmFilter,
)
from chua_mission.mavlink import dialect
from chua_mission.mavlink.impair import Impairment, parse_impair
from chua_mission.profiles import resolve_profile

KEY = bytes(range(32))
PERIOD = 0.02
# on this seed the station's link to L1 loses its first 9 datagrams (a burst: the first
# heartbeat, the 3 STOP copies and the 5 repeats after them, ~0.1 s: as long as the finish's
# hold took on the emulator and PX4 SIH before the station closed its socket), then none
RADIO = "loss=10%,burst=4,delay=40ms,jitter=20ms,seed=1644"


def _free_ports(n: int) -> list[tuple[str, int]]:
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    addrs = [s.getsockname() for s in socks]
    for s in socks:
        s.close()
    return addrs


def test_the_seed_loses_the_first_nine_datagrams_to_l1_then_none():
    imp = Impairment(parse_impair(RADIO), f"swarm-{GCS}>L1")  # the station's path to L1
    for i in range(60):
        imp.offer(i, 0.0)
    assert imp.counts.lost == 9
    assert sorted(imp.due(1.0)) == list(range(9, 60))


def _station(fleet: Fleet, impair) -> SimpleNamespace:
    """What Monitor reads of the ground station's flight."""
    t0 = time.monotonic()
    return SimpleNamespace(
        key=KEY, fleet=fleet, lockstep=False, impair=impair, period=PERIOD, tasks=[],
        layout=SimpleNamespace(agents=["L1"], generating_leader="L1"),
        spec={"L1": SimpleNamespace(system_id=1)}, settings=SimpleNamespace(rate_hz=50.0),
        mission_clock=lambda: time.monotonic() - t0,
        log=SimpleNamespace(tlog=lambda name: SimpleNamespace(write=lambda data: None)),
        event=lambda *a, **k: None, say=lambda s: None)


async def test_an_agent_behind_a_burst_gets_the_stop_before_the_station_closes():
    gcs_addr, l1_addr = _free_ports(2)
    agent = FleetAgent("L1", "generating-leader", 1, None, 1, "udpout:127.0.0.1:1",
                       resolve_profile("emulated-ideal"), swarm=l1_addr)
    fleet = Fleet("t", (agent,), swarm=SwarmPlan(gcs=gcs_addr))
    f = _station(fleet, parse_impair(RADIO))
    mon = Monitor(f)
    # L1's side: the agent's own filter (network.SwarmSide), bound to the flight
    t0 = time.monotonic()
    filt = SwarmFilter(KEY, {dialect.CHUA_CONTROL_ID: {GCS_SYSTEM_ID: GCS},
                             HEARTBEAT_ID: {GCS_SYSTEM_ID: GCS}, TIMESYNC_ID: {GCS_SYSTEM_ID: GCS}},
                       lambda: time.monotonic() - t0, flight_id=mon.flight_id, max_rate_hz=50.0,
                       known={1, GCS_SYSTEM_ID})
    stops: list[ReceivedControl] = []
    stopped = asyncio.Event()

    def arrived(data: bytes) -> None:
        for rec in filt.feed(data):
            if isinstance(rec, ReceivedControl) and rec.command == STOP:
                stops.append(rec)
                stopped.set()

    l1 = SwarmSocket(fleet, "L1", arrived)
    await l1.open()
    hb = SignedSender(KEY, 1, AGENT_COMPONENT_ID).pack_heartbeat()
    # L1 is up: its heartbeat as soon as the station's socket is open
    f.event = lambda kind, **kw: kind == "swarm-network" and l1.send(hb, [GCS])
    try:
        await mon.open()  # returns on L1's heartbeat
        t_stop = time.monotonic()
        mon.stop_agents()
        # the flight's end as the runner has it once the finish has held the vehicles
        await asyncio.wait_for(mon.drain(), 5.0)
        drained = time.monotonic()
        mon.close()
        await asyncio.wait_for(stopped.wait(), 1.0)
    finally:
        for task in f.tasks:
            task.cancel()
        mon.close()
        l1.close()
    assert drained - t_stop >= STOP_REPEAT_S  # the repeats ran their time
    c = mon.impair_counts()["L1"]
    assert c["lost"] >= 9
    assert c["offered"] == c["lost"] + c["delivered"]  # nothing left held at the close
    n_stop = mon.control_seq  # every control of this flight was a STOP
    assert n_stop == 3 + round(STOP_REPEAT_S / PERIOD)  # the repeats in copies, one a period
    # every STOP the radio delivered reached L1's filter: accepted, or dropped as reordered
    fc = filt.counters
    assert len(stops) >= 1 and fc.accepted + fc.replayed == c["delivered"]
    # the burst took the first copies (and the station's first heartbeat, perhaps a second)
    assert min(r.seq for r in stops) >= 8
