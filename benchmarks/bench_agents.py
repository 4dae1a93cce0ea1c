"""Benchmark of distributed flight: one `chua-mission agent` process per vehicle at 50 Hz.

(a) CPU per agent in real time: tests/flight/small.toml (6 agents, trial 2) flown with
    ``run_demo(distributed="processes", lockstep=False)``; each agent process's utime + stime
    (/proc/<pid>/stat) over the transit, divided by the transit's wall time: % of one core
    (target <= 5 %); beside it the agents' own ``cpu_s_per_period`` (their process CPU over
    the transit per period, from os.times)
    and the baseline: the centralised runner's CPU per vehicle for the same mission and trial
    in real time, with the emulator in its own process so that the runner's share is its own.
(b) Swarm-network bytes per second per vehicle: the agents' ``swarm_bytes`` over their
    transit time and the hub's forwarded datagrams, against the check's distributed budget
    for the demo's deployment (a router: the hub on 127.0.0.1).
(c) The check's link budget, centralised vs distributed, for missions/paper-30.toml on
    px4-multicopter.

    PYTHONPATH=src python benchmarks/bench_agents.py [--skip-flights]

Runtime about a minute (two real-time flights of the small mission, ~15 s each, and their
start-up), on a 2-core machine shared with others.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from chua_mission.check import run_check
from chua_mission.check.limits import swarm_radio
from chua_mission.demo import emulated_fleet, run_demo, trial_state
from chua_mission.fleet import Fleet, FleetAgent
from chua_mission.flight.ground.runner import Runner, new_key
from chua_mission.flight.log import FlightLog
from chua_mission.flight.settings import load_flight_settings, load_world
from chua_mission.mission import load_mission
from chua_mission.model.layout import SwarmLayout
from chua_mission.profiles import builtin_profile_path, load_profile

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_flight import emulator_fleet_file, start_emulator  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "tests" / "flight" / "small.toml"
PAPER = ROOT / "missions" / "paper-30.toml"
TRIAL = 2
TICK = os.sysconf("SC_CLK_TCK")
POLL_S = 0.1

def proc_cpu_s(pid: int) -> float | None:
    """utime + stime of process ``pid`` in seconds (None once it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / TICK  # fields 14, 15 of proc(5)


def self_cpu_s() -> float:
    t = os.times()
    return t.user + t.system


class _NoHub:  # a mesh: nothing between the participants
    forwarded = 0


async def fly_distributed(mission, log_dir: Path, network: str = "hub") -> dict:
    """The real-time distributed flight; CPU of every agent process over the transit."""
    marks: dict = {}

    async def sample(emu, runner, swarm):
        hub = swarm.hub or _NoHub()
        counted = {"bytes": 0, "datagrams": 0}
        if swarm.hub is not None:
            forward = hub.datagram_received

            def counting(data, addr):  # the hub's own counters count datagrams out only
                counted["bytes"] += len(data)
                counted["datagrams"] += 1
                forward(data, addr)

            hub.datagram_received = counting
        marks["hub_in"] = counted
        while runner.phase != "transit":
            await asyncio.sleep(POLL_S / 2)
        pids = {aid: p.pid for aid, p in swarm.procs.items()}
        marks["start"] = (time.monotonic(), {a: proc_cpu_s(p) for a, p in pids.items()},
                          self_cpu_s(), dict(counted), hub.forwarded)
        while runner.phase == "transit":
            cpu = {a: proc_cpu_s(p) for a, p in pids.items()}
            if any(c is None for c in cpu.values()):
                break
            marks["end"] = (time.monotonic(), cpu, self_cpu_s(), dict(counted), hub.forwarded)
            await asyncio.sleep(POLL_S)

    res = await run_demo(mission, trial=TRIAL, lockstep=False, log_dir=log_dir,
                         mission_path=SMALL, ideal=False, distributed="processes",
                         network=network, during=sample)
    (t0, c0, s0, h0, f0), (t1, c1, s1, h1, f1) = marks["start"], marks["end"]
    wall = t1 - t0
    return {"flight": res.flight, "agents": res.agents, "wall": wall, "network": network,
            "share": {a: (c1[a] - c0[a]) / wall for a in c0},
            "parent_share": (s1 - s0) / wall,
            "hub_in_Bps": (h1["bytes"] - h0["bytes"]) / wall,
            "hub_in_per_s": (h1["datagrams"] - h0["datagrams"]) / wall,
            "hub_out_per_s": (f1 - f0) / wall}


async def fly_centralised(mission, log_dir: Path) -> dict:
    """The centralised runner in real time, the emulator in its own process (benchmarks/
    bench_flight.py): the runner process's CPU over the transit."""
    settings, world = load_flight_settings(mission), load_world(mission)
    prof_path = builtin_profile_path("emulated-ideal")
    prof = load_profile(prof_path)
    init = trial_state(mission, TRIAL)
    configs, roles = emulated_fleet(mission, init, world, prof, settings.period)
    ff = log_dir / "emu.toml"
    log_dir.mkdir(parents=True, exist_ok=True)
    emulator_fleet_file(configs, roles, prof_path, ff)
    proc, conns = await start_emulator(ff, lockstep=False)
    marks: dict = {}
    try:
        agents = tuple(FleetAgent(a, r, c, f, cfg.system_id, conns[cfg.system_id], prof)
                       for (a, r, c, f), cfg in zip(roles, configs, strict=True))
        b = float(init.bearing[0])
        p_s = mission.goal_array + mission.D * np.array([np.cos(b), np.sin(b)])
        runner = Runner(mission, Fleet("bench", agents), world, replace(settings),
                        FlightLog(log_dir), p_s=p_s, p_goal=mission.goal_array, key=new_key(),
                        lockstep=False, airborne=True, horizon=True)

        def status(_f):
            now = (time.monotonic(), self_cpu_s())
            marks.setdefault("start", now)
            marks["end"] = now

        runner.status_cb = status
        res = await runner.run(init.xi0[0])
    finally:
        proc.terminate()
        with contextlib.suppress(Exception):
            await asyncio.wait_for(proc.wait(), 10)
    (t0, c0), (t1, c1) = marks["start"], marks["end"]
    return {"flight": res.summary, "wall": t1 - t0, "share": (c1 - c0) / (t1 - t0),
            "n": len(agents)}


def report_flights(mission, dist: dict, cent: dict) -> None:
    n = len(dist["share"])
    print(f"(a) CPU per agent at {load_flight_settings(mission).rate_hz:g} Hz, real time, "
          f"{mission.name} trial {TRIAL} ({n} agent processes, swarm network: "
          f"{dist['network']}, transit {dist['wall']:.1f} s wall; flight complete: "
          f"{dist['flight']['complete']})")
    for why in dist["flight"].get("degraded", []):
        print(f"    degraded: {why}")
    print(f"    {'agent':6s} {'CPU % of a core':>16s} {'CPU ms/period (own)':>19s} "
          f"{'periods':>8s} {'late':>5s} {'predicted':>10s}")
    for aid in sorted(dist["share"]):
        a = dist["agents"].get(aid, {})
        c = a.get("counters", {})
        print(f"    {aid:6s} {100 * dist['share'][aid]:16.2f} "
              f"{1e3 * a.get('cpu_s_per_period', float('nan')):19.3f} "
              f"{c.get('periods', 0):8d} {c.get('late_periods', 0):5d} "
              f"{c.get('predicted', 0):10d}")
    shares = np.array(list(dist["share"].values()))
    per_vehicle = cent["share"] / cent["n"]
    print(f"    agents: mean {100 * shares.mean():.2f} %, max {100 * shares.max():.2f} % of one "
          f"core (target <= 5 %: {'met' if shares.max() <= 0.05 else 'NOT met'})")
    print(f"    centralised runner (emulator in its own process): {100 * cent['share']:.1f} % "
          f"of one core for {cent['n']} vehicles = {100 * per_vehicle:.2f} % per vehicle "
          f"(transit {cent['wall']:.1f} s wall; complete: {cent['flight']['complete']})")
    print(f"    ratio agent / centralised per vehicle: {shares.mean() / per_vehicle:.2f} "
          f"(mean), {shares.max() / per_vehicle:.2f} (max)")
    print(f"    ground station + embedded emulator + hub process during the distributed "
          f"transit: {100 * dist['parent_share']:.1f} % of one core")


def report_bytes(mission, dist: dict) -> None:
    rate = load_flight_settings(mission).rate_hz
    lay = SwarmLayout.from_matrices(mission.leader_graph.adjacency(),
                                    mission.follower_graph.adjacency(), mission.gamma_array)
    budget = swarm_radio(lay, rate, "router")
    print(f"(b) swarm-network bytes per second per vehicle ({mission.name}, through the hub = "
          f"a router; budget: the check's figure for a router, full-length frames)")
    print(f"    {'agent':6s} {'out B/s':>8s} {'budget':>7s} {'in B/s':>8s} {'budget':>7s} "
          f"{'transit s':>9s}")
    for aid in lay.agents:
        a = dist["agents"].get(aid, {})
        d = max(a.get("duration_s", 0.0), 1e-9)
        sb = a.get("swarm_bytes", {"out": 0, "in": 0})
        print(f"    {aid:6s} {sb['out'] / d:8.0f} {budget.tx[aid]:7.0f} {sb['in'] / d:8.0f} "
              f"{budget.rx[aid]:7.0f} {d:9.2f}")
    print("    (the agents' byte counters run from their start, the heartbeats before the "
          "transit included, and are divided by the transit's mission time)")
    print(f"    hub during the transit: {dist['hub_in_Bps']:.0f} B/s in "
          f"({dist['hub_in_per_s']:.0f} datagrams/s), {dist['hub_out_per_s']:.0f} datagrams/s "
          f"forwarded; budget: {budget.channel / (1 + len(lay.agents)):.0f} B/s in (every "
          f"participant's messages once)")


def report_check() -> None:
    mission = load_mission(PAPER)
    prof = load_profile(builtin_profile_path("px4-multicopter"))
    rep = run_check(mission, prof, trials=1)
    print(f"(c) the check's link budget, {mission.name} on {prof.name} "
          f"({prof.link_capacity_Bps:.0f} B/s per link):")
    for key in ("link_budget", "link_budget_distributed", "link_budget_shared",
                "link_budget_distributed_shared"):
        r = rep.get(key)
        where = f" at {r.where.agent}" if r.where.agent else ""
        print(f"    {r.name}: {r.value:.0f} {r.unit}{where} [{r.status.name}]")
        print(f"      {r.detail}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-flights", action="store_true", help="only (c)")
    a = ap.parse_args()
    t0 = time.monotonic()
    if not a.skip_flights:
        mission = load_mission(SMALL)
        with tempfile.TemporaryDirectory() as tmp:
            dist = asyncio.run(fly_distributed(mission, Path(tmp) / "dist"))
            mesh = asyncio.run(fly_distributed(mission, Path(tmp) / "mesh", "mesh"))
            cent = asyncio.run(fly_centralised(mission, Path(tmp) / "cent"))
        report_flights(mission, dist, cent)
        report_flights(mission, mesh, cent)
        report_bytes(mission, dist)
    report_check()
    print(f"bench_agents took {time.monotonic() - t0:.0f} s")


if __name__ == "__main__":
    main()
