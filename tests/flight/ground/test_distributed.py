"""Distributed flights: one agent per emulated vehicle, the ground station starting
and watching. Lockstep: the metrics and every position are the centralised runner's, to the
last digit (agents as tasks in this process and as `chua-mission agent` processes). Faults: a
killed agent process, an agent cut off the swarm network, forged and replayed states, the
ground station going away."""

from __future__ import annotations

import asyncio
import csv
import os
import signal
from pathlib import Path

import pytest

from chua_mission.demo import run_demo
from chua_mission.flight.ground import runner as runner_mod
from chua_mission.flight.settings import load_flight_settings
from chua_mission.flight.swarm.wire import SignedSender
from chua_mission.mission import load_mission
from chua_mission.swarmdemo import ROUTER_VAR

from ..netcaps import multicast_here

HERE = Path(__file__).resolve().parents[1]  # tests/flight: small.toml and the shared helpers
SMALL = HERE / "small.toml"  # 2 clusters of 3, 20 m; trial 2 reaches the goal at 7.5 s
# every test here flies a whole distributed mission (agent tasks or processes): slow
pytestmark = pytest.mark.slow


def positions(log_dir) -> list[tuple]:
    """(t, agent, x, y, z, vx, vy) of every row, sorted: what the vehicles flew."""
    with open(Path(log_dir) / "trajectory.csv") as fh:
        return sorted((r["t"], r["agent"], r["x"], r["y"], r["z"], r["vx"], r["vy"])
                      for r in csv.DictReader(fh))


async def fly(tmp_path, name, **kw):
    return await run_demo(load_mission(SMALL), trial=2, log_dir=tmp_path / name,
                          mission_path=SMALL, ideal=False, **kw)


@pytest.fixture(scope="module")
def centralised(tmp_path_factory):
    res = asyncio.run(fly(tmp_path_factory.mktemp("central"), "c"))
    assert res.flight["complete"]
    return res


ROUTER = pytest.param("processes", "mavlink-router", marks=pytest.mark.skipif(
    not os.environ.get(ROUTER_VAR), reason=f"set {ROUTER_VAR} to a mavlink-routerd executable "
    "(mavlink-router's, built with meson and ninja) to fly the swarm "
    "network through it"))


@pytest.mark.parametrize("how,network", [("tasks", "hub"), ("processes", "hub"),
                                         ("processes", "broadcast"), ("processes", "hosts"),
                                         ROUTER])
async def test_lockstep_distributed_flight_is_the_centralised_one_to_the_last_digit(
        tmp_path, centralised, how, network):
    res = await fly(tmp_path, how, distributed=how, network=network)
    _is_the_centralised_flight(res, centralised)


async def test_lockstep_flight_over_multicast_is_the_centralised_one_to_the_last_digit(
        tmp_path, request):
    """Over a multicast group on loopback: here if this loopback carries multicast, else in a
    network namespace of the test's own (the module's centralised flight is flown there too)."""
    if not await multicast_here(request):
        return
    centralised = await fly(tmp_path, "central")
    assert centralised.flight["complete"]
    res = await fly(tmp_path, "multicast", distributed="processes", network="multicast")
    _is_the_centralised_flight(res, centralised)


def _is_the_centralised_flight(res, centralised) -> None:
    assert res.flight["complete"], res.flight["degraded"]
    assert res.flight["metrics"] == centralised.flight["metrics"]  # exact, every metric
    assert positions(res.log_dir) == positions(centralised.log_dir)
    assert set(res.agents) == {"L1", "L2", "F1.1", "F1.2", "F2.1", "F2.2"}
    for aid, a in res.agents.items():
        assert a["complete"] and a["outcome"] == "stopped by the ground station", (aid, a)
        assert a.get("exit_code", 0) == 0
        c = a["swarm_filter"]
        assert c["accepted"] > 0 and c["bad_signature"] == c["replayed"] == 0
        # every booked period flown (the STOP may land before or after the agent's last one)
        booked = len(positions(centralised.log_dir)) // 6
        assert booked - 1 <= a["counters"]["periods"] <= booked, (aid, a["counters"])
    # the agents' own logs: each its own rows, the rate L2 applied is leader 1's
    l2 = positions(Path(res.log_dir) / "agents" / "L2")
    assert {r[1] for r in l2} == {"L2"}


async def test_a_paused_agent_process_changes_nothing_in_lockstep(tmp_path, centralised):
    """A busy machine pauses one process for seconds: in lockstep the swarm waits for it in
    simulated time (every rule judges time by the vehicles' clock), so the flight is the
    centralised one to the last digit and no rule fires. The old 0.5 s wall-clock waits failed
    this (F2.1 'silent on the swarm network')."""
    paused = {}

    async def pause(emu, runner, swarm):
        while runner.t < 2.0 or runner.phase != "transit":
            await asyncio.sleep(0.005)
        pid = swarm.procs["F2.1"].pid
        os.kill(pid, signal.SIGSTOP)
        paused["at"] = runner.t
        try:
            await asyncio.sleep(PAUSE_S)  # the stimulus: a process the scheduler left out
        finally:
            os.kill(pid, signal.SIGCONT)
        paused["t_after"] = runner.t

    res = await fly(tmp_path, "paused", distributed="processes", during=pause)
    assert paused and res.flight["complete"], res.flight["degraded"]
    # simulated time stood still (within the periods already in flight) while F2.1 slept
    assert paused["t_after"] - paused["at"] < 0.2
    assert res.flight["metrics"] == centralised.flight["metrics"]
    assert positions(res.log_dir) == positions(centralised.log_dir)
    assert res.flight["counters"]["lockstep_watchdog"] == 0
    assert all(a["counters"]["lockstep_watchdog"] == 0 for a in res.agents.values())


async def test_a_paused_vehicle_changes_nothing_in_the_centralised_lockstep_flight(
        tmp_path, centralised):
    """The same in the centralised runner: one vehicle's process paused (its datagrams held
    for PAUSE_S and then delivered in order, as the kernel's socket buffer does for a stopped
    process) leaves the flight identical; the old 0.5 s telemetry wait booked late ticks."""
    held = {}

    async def pause(emu, runner):
        while runner.t < 2.0 or runner.phase != "transit":
            await asyncio.sleep(0.005)
        v = next(v for v in emu.vehicles if v.system_id == 3)
        queue: list = []
        v.datagram_received = lambda data, addr: queue.append((data, addr))
        held["at"] = runner.t
        try:
            await asyncio.sleep(PAUSE_S)  # the stimulus
        finally:
            del v.datagram_received  # the class's own handler again
            for data, addr in queue:
                v.datagram_received(data, addr)
        held["datagrams"], held["t_after"] = len(queue), runner.t

    res = await fly(tmp_path, "paused", during=pause)
    assert held["datagrams"] > 0 and held["t_after"] - held["at"] < 0.2
    assert res.flight["complete"], res.flight["degraded"]
    assert res.flight["metrics"] == centralised.flight["metrics"]
    assert positions(res.log_dir) == positions(centralised.log_dir)
    assert res.flight["counters"]["late_ticks"] == 0


PAUSE_S = 3.0  # s of wall time: above the 2 s pauses seen on a loaded 2-core machine


async def test_forged_and_replayed_states_change_nothing(tmp_path, centralised):
    captured: list[bytes] = []
    sent = {"forged": 0, "replayed": 0}

    async def attack(emu, runner, swarm):
        loop = asyncio.get_running_loop()

        class Sniffer(asyncio.DatagramProtocol):  # a stranger on the hub: hears everything
            def datagram_received(self, data, addr):
                captured.append(data)

        tr, _ = await loop.create_datagram_endpoint(Sniffer, local_addr=("127.0.0.1", 0))
        try:
            liar = SignedSender(bytes(32), 2, 191)  # claims to be L2, wrong key
            tr.sendto(liar.pack_heartbeat(), swarm.hub.address)
            while True:
                tr.sendto(liar.pack_state(runner.t, 10**6, (50.0, 50.0), 5, (9, 9)),
                          swarm.hub.address)
                sent["forged"] += 1
                if len(captured) > 50:  # genuine frames, again: replays
                    tr.sendto(captured[len(captured) // 2], swarm.hub.address)
                    sent["replayed"] += 1
                await asyncio.sleep(0.01)
        finally:
            tr.close()

    res = await fly(tmp_path, "attacked", distributed="tasks", during=attack)
    assert sent["forged"] > 50 and sent["replayed"] > 20
    assert res.flight["complete"]
    assert res.flight["metrics"] == centralised.flight["metrics"]
    assert positions(res.log_dir) == positions(centralised.log_dir)
    l1 = res.agents["L1"]["swarm_filter"]  # L1 measures L2: the forgeries were aimed at it
    assert l1["bad_signature"] >= sent["forged"] // 2 and l1["replayed"] > 0


async def test_an_agent_cut_off_the_swarm_network_makes_its_neighbours_and_the_swarm_hold(
        tmp_path):
    async def cut(emu, runner, swarm):
        while runner.t < 2.0 or runner.phase != "transit":
            await asyncio.sleep(0.005)
        swarm.hub.cut(2)  # L2 (system 2): nothing from it or to it any more

    res = await fly(tmp_path, "cut", distributed="tasks", during=cut)
    f = res.flight
    assert not f["complete"]
    # the ground station names L2: failed as silent, or as the one the others hold for
    (why,) = [d for d in f["degraded"] if d.startswith("transit aborted")]
    assert "silent" in why and "L2" in why
    a = res.agents
    # L1 measures L2: its own stale rule or the station's HOLD (the same 1 s neighbour
    # timeout of vehicle time, whichever is read first) holds it
    assert a["L1"]["outcome"] in ("held: HOLD from the ground station",) or \
        "neighbour L2 stale" in a["L1"]["outcome"], a["L1"]["outcome"]
    # L2 hears no L1 either: it holds for its stale neighbour, or, when the station's silence
    # rule (the same 1 s) came first, the station's hold took its vehicle out of offboard
    assert "stale" in a["L2"]["outcome"] or "left offboard" in a["L2"]["outcome"], \
        a["L2"]["outcome"]
    assert not any(x["complete"] for x in a.values())
    assert all(2.0 <= x["duration_s"] < 3.5 for x in a.values())  # within the stale timeout


async def test_killing_one_agent_process_fails_its_vehicle_and_holds_the_swarm(tmp_path):
    killed = {}

    async def kill(emu, runner, swarm):
        while runner.t < 2.0 or runner.phase != "transit":
            await asyncio.sleep(0.005)
        proc = swarm.procs["F1.2"]
        os.kill(proc.pid, signal.SIGKILL)
        killed["at"] = runner.t

    res = await fly(tmp_path, "kill", distributed="processes", during=kill)
    f = res.flight
    assert killed and not f["complete"]
    (why,) = [d for d in f["degraded"] if d.startswith("transit aborted")]
    # its states stop (silent) and its vehicle's time with them (telemetry stale, in vehicle
    # time): whichever rule the station reads first names it
    assert ("silent" in why or "telemetry stale" in why) and "F1.2" in why, why
    assert res.agents["F1.2"]["exit_code"] == -signal.SIGKILL
    # F1.1 measures F1.2: its own stale rule or the station's HOLD (the same 1 s neighbour
    # timeout of vehicle time, whichever is read first) holds it
    out = res.agents["F1.1"]["outcome"]
    assert "neighbour F1.2" in out or out == "held: HOLD from the ground station", out
    assert all(res.agents[a]["exit_code"] == 1 for a in ("L1", "L2", "F1.1", "F2.1", "F2.2"))


class StationGone(BaseException):
    """The ground station's process dies: no STOP, no HOLD, no hold commands."""


async def test_the_swarm_flies_on_to_the_horizon_when_the_ground_station_goes_away(
        tmp_path, monkeypatch):
    from chua_mission.flight.ground.phases import distributed

    async def vanish(f):  # a dead station sends nothing
        return None

    main = {}
    watch = distributed.watch

    def dies_at_2_s(f):
        if f.t >= 2.0:
            main["at"] = f.t
            raise StationGone()
        watch(f)

    monkeypatch.setattr(runner_mod.finish, "emergency_stop", vanish)
    monkeypatch.setattr(distributed, "watch", dies_at_2_s)

    async def keep(emu, runner, swarm):
        main["swarm"] = swarm
        await asyncio.Event().wait()

    with pytest.raises(StationGone):
        await fly(tmp_path, "gone", distributed="tasks", during=keep)
    res = main["swarm"].results
    horizon = load_mission(SMALL).T
    for aid, a in res.items():
        assert a["outcome"].startswith("horizon reached"), (aid, a["outcome"])
        assert a["complete"], aid
        assert a["duration_s"] >= horizon - 0.05
        rows = positions(Path(tmp_path / "gone" / "agents" / aid))
        assert max(float(r[0]) for r in rows) >= horizon - 0.05 > main["at"]


def test_demo_distributed_on_the_command_line(tmp_path):
    import json
    import subprocess
    import sys

    mission = HERE.parents[1] / "missions" / "sitl" / "3L-40m.toml"
    log = tmp_path / "demo"
    p = subprocess.run([sys.executable, "-m", "chua_mission", "demo", str(mission),
                        "--distributed", "--log-dir", str(log)], capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "3 agent processes: every one stopped by the ground station" in p.stdout
    for a in ("L1", "L2", "L3"):
        s = json.loads((log / "agents" / a / "summary.json").read_text())
        assert s["complete"] and s["counters"]["periods"] > 1000, s


async def test_continue_policy_drops_a_lost_follower_and_the_swarm_reaches_the_goal(tmp_path):
    from dataclasses import replace

    from chua_mission.flight.settings import load_flight_settings

    m = load_mission(SMALL)
    settings = replace(load_flight_settings(m), on_failure="continue")

    async def cut(emu, runner, swarm):
        while runner.t < 2.0 or runner.phase != "transit":
            await asyncio.sleep(0.005)
        swarm.hub.cut(4)  # F1.2 (system 4): follower 2 of cluster 1, not anchored

    res = await run_demo(m, trial=2, log_dir=tmp_path / "cont", mission_path=SMALL,
                         ideal=False, distributed="tasks", during=cut, settings=settings)
    f = res.flight
    assert list(f["failed_vehicles"]) == ["F1.2"], f["failed_vehicles"]
    assert not f["complete"] and not any(d.startswith("transit aborted") for d in f["degraded"])
    assert f["metrics"]["T_g"] is not None and f["metrics"]["all_inside"] is not None
    a = res.agents
    assert a["F1.1"]["outcome"] == "stopped by the ground station"
    assert a["F1.1"]["degraded"] == ["flew without F1.2"]
    # alone (unanchored) it holds on its stale neighbours; on a loaded machine the ground
    # station's wall-clock watchdog may send it to hold first (its agent then sees its own
    # vehicle leave offboard: 2 of 4 runs at load 10-20, 1 of 8 at load 6): held either way
    assert ("stale and the rest cannot continue" in a["F1.2"]["outcome"]
            or "own vehicle left offboard" in a["F1.2"]["outcome"]), a["F1.2"]["outcome"]
    for x in ("L1", "L2", "F2.1", "F2.2"):
        assert a[x]["complete"], (x, a[x]["outcome"])


# Across hosts, as far as one computer shows it: every participant on its own loopback address
# with one port number (as separate computers on a subnet), and clocks that disagree by far more
# than the stale timeout. Without the TIMESYNC offsets L1's states look 1.8 s old to L2 and
# the swarm holds (measured at 0.6 s skew and a 0.5 s timeout: every agent held); with them the
# flight is the unskewed one. The stale timeout is 1.5 s here, not 0.5 s: a real-time flight of
# six agent processes on a loaded 2-core machine sees states 0.5 s late that no skew explains.
SKEW = {"L1": -1.8, "L2": 1.2, "F1.1": -0.9}
SKEW_STALE_S = 1.5


@pytest.mark.serial  # beside a worker's SITL fleet its states arrived 1.5 s late
async def test_real_time_across_hosts_with_skewed_clocks_flies_as_if_they_agreed(
        tmp_path, centralised):
    # the agents read the mission file: the timeout goes there
    path = tmp_path / "small-stale.toml"
    path.write_text(SMALL.read_text().replace(
        "[flight]\n", f"[flight]\ntelemetry_timeout_s = {SKEW_STALE_S}\n"
        f"neighbour_timeout_s = {SKEW_STALE_S}\n", 1))
    m = load_mission(path)
    assert load_flight_settings(m).neighbour_timeout_s == SKEW_STALE_S
    assert max(abs(s) for s in SKEW.values()) > SKEW_STALE_S
    res = await run_demo(m, trial=2, log_dir=tmp_path / "hosts", mission_path=path,
                         ideal=False, distributed="processes", network="hosts",
                         lockstep=False, clock_skew=SKEW)
    assert res.flight["complete"], res.flight["degraded"]
    fleet = (Path(res.log_dir) / "agents" / "fleet.toml").read_text()
    assert '"127.0.0.11:' in fleet and '"127.0.0.16:' in fleet  # six addresses, one port
    for aid, a in res.agents.items():
        assert a["complete"] and a.get("exit_code", 0) == 0, (aid, a.get("outcome"))
        cs = a["clock_sync"]  # offset = station minus agent = minus the skew, within its bound
        assert abs(cs["offset_ms"] + 1e3 * SKEW.get(aid, 0.0)) <= cs["error_ms"] + 1e-3, (aid, cs)
        assert cs["error_ms"] < 5.0 and cs["unmatched"] == 0
    m, c = res.flight["metrics"], centralised.flight["metrics"]
    assert abs(m["T_A"] - c["T_A"]) <= 0.1 and abs(m["T_g"] - c["T_g"]) <= 0.1
    for key in ("leader_err_entry", "leader_err_after_arrival", "stop_transient"):
        assert abs(m[key] - c[key]) <= 0.25 * c[key] + 0.02, (key, m[key], c[key])
    # real time on a loaded machine: late periods widen the followers' peak by a few cm
    assert m["follower_peak"] <= c["follower_peak"] + 0.05


async def test_agents_refuse_a_real_time_start_that_their_clocks_cannot_time(
        tmp_path, monkeypatch):
    from chua_mission.flight.ground.phases import distributed

    monkeypatch.setattr(distributed, "answer", lambda rec, now: None)  # a mute station
    main = {}

    async def keep(emu, runner, swarm):
        main["swarm"] = swarm
        await asyncio.Event().wait()

    from chua_mission.flight.ground.state import FlightRefused

    # at load 10-12 this process's emulator ran at 0.54 s per wall second, which the station
    # refuses at connect (tests/flight/vehicle/test_clock.py), before the agents' refusal
    # under test: here the station lets any clock rate fly
    from chua_mission.flight.vehicle.clock import WallClock

    monkeypatch.setattr(WallClock, "refusal", lambda self, factor: None)
    with pytest.raises(FlightRefused, match="agents did not start within 5 s: L1, L2"):
        await fly(tmp_path, "mute", distributed="tasks", lockstep=False, during=keep)
    assert set(main["swarm"].results) == {"L1", "L2", "F1.1", "F1.2", "F2.1", "F2.2"}
    for aid, a in main["swarm"].results.items():
        assert not a["complete"], aid
        assert "no TIMESYNC answer from the ground station" in (a["error"] or ""), (aid, a)
        assert a["clock_sync"]["requests"] >= 1 and a["clock_sync"]["replies"] == 0
