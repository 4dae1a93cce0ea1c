"""Benchmark of the mission runner: the 30-agent paper mission over real UDP.

1. lockstep: the 200 s paper mission (trial 1) on 30 emulated vehicles in lockstep; prints the
   wall time of the transit (target <= 30 s, i.e. >= 6.7x real time) and of the whole run.
2. real time: 30 vehicles at 50 Hz on the wall clock for --realtime-seconds of the mission;
   prints the control-period jitter (|period - 20 ms|) p50/p99, the telemetry-to-setpoint
   latency p50/p99 (last LOCAL_POSITION_NED of the period received -> last setpoint sent;
   target <= 5 ms each) and the runner process's CPU share.

The emulator runs in its own process (``chua-mission emulate --fleet``), as real autopilots
would, unless ``--embedded`` puts it in the runner's process as ``chua-mission demo`` does.

    python benchmarks/bench_flight.py [--embedded] [--skip-lockstep] [--realtime-seconds 20]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from chua_mission.demo import emulated_fleet, run_demo, trial_state
from chua_mission.fleet import Fleet, FleetAgent
from chua_mission.flight.ground.runner import Runner, new_key
from chua_mission.flight.log import FlightLog
from chua_mission.flight.settings import load_flight_settings, load_world
from chua_mission.mission import load_mission
from chua_mission.profiles import builtin_profile_path, load_profile
from chua_mission.swarmdemo import free_ports

ROOT = Path(__file__).resolve().parents[1]


def emulator_fleet_file(configs, roles, profile_path: Path, path: Path) -> None:
    """Write the vehicles as a fleet file (`chua-mission emulate --fleet`): one [[agent]]
    per vehicle on a free UDP port of 127.0.0.1, its emulator state in [agent.emulator]."""
    lines = []
    for (_aid, role, cluster, follower), c, (host, port) in zip(
            roles, configs, free_ports(len(configs)), strict=True):
        lines += ["[[agent]]", f'role = "{role}"', f"cluster = {cluster}"]
        if follower is not None:
            lines.append(f"follower = {follower}")
        lines += [f"system_id = {c.system_id}", f'connection = "udpout:{host}:{port}"',
                  f'profile = "{profile_path}"', "[agent.emulator]",
                  f"home = [{c.home[0]!r}, {c.home[1]!r}, {c.home[2]!r}]",
                  "initial_position_ned = [" + ", ".join(repr(x) for x in
                                                         c.initial_position_ned) + "]",
                  "initial_velocity_ned = [" + ", ".join(repr(x) for x in
                                                         c.initial_velocity_ned) + "]",
                  f'start_mode = "{c.start_mode}"', f"period_s = {c.period_s!r}",
                  "[agent.emulator.streams]"]
        lines += [f"{k} = {v!r}" for k, v in c.stream_rates_hz.items()]
        lines.append("")
    path.write_text("\n".join(lines))


async def start_emulator(fleet_file: Path, lockstep: bool):
    args = [sys.executable, "-m", "chua_mission", "emulate", "--fleet", str(fleet_file)] + \
        (["--lockstep"] if lockstep else [])
    proc = await asyncio.create_subprocess_exec(*args, stdout=asyncio.subprocess.PIPE)
    conns = {}
    while True:
        line = (await asyncio.wait_for(proc.stdout.readline(), 60)).decode()
        if not line:
            raise RuntimeError("emulator exited")
        m = re.search(r"sysid (\d+) (udpout:\S+)", line)
        if m:
            conns[int(m.group(1))] = m.group(2)
        if line.startswith("emulating"):
            return proc, conns


async def fly_external(mission, lockstep: bool, T: float, log_dir: Path) -> dict:
    settings = load_flight_settings(mission)
    world = load_world(mission)
    prof_path = builtin_profile_path("emulated-ideal")
    prof = load_profile(prof_path)
    init = trial_state(mission, 1)
    configs, roles = emulated_fleet(mission, init, world, prof, settings.period)
    with tempfile.TemporaryDirectory() as tmp:
        ff = Path(tmp) / "emu.toml"
        emulator_fleet_file(configs, roles, prof_path, ff)
        proc, conns = await start_emulator(ff, lockstep)
        try:
            agents = tuple(FleetAgent(a, r, c, f, cfg.system_id, conns[cfg.system_id], prof)
                           for (a, r, c, f), cfg in zip(roles, configs, strict=True))
            b = float(init.bearing[0])
            p_s = mission.goal_array + mission.D * np.array([np.cos(b), np.sin(b)])
            from dataclasses import replace
            runner = Runner(mission, Fleet("bench", agents), world,
                            replace(settings, max_time_s=T), FlightLog(log_dir),
                            p_s=p_s, p_goal=mission.goal_array, key=new_key(),
                            lockstep=lockstep, airborne=True, horizon=True)
            cpu0, wall0 = os.times(), time.monotonic()
            marks = {}

            def status(r):
                if "start" not in marks:
                    marks["start"] = (time.monotonic(), os.times())

            runner.status_cb = status
            res = await runner.run(init.xi0[0])
            cpu1, wall1 = os.times(), time.monotonic()
        finally:
            proc.terminate()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(proc.wait(), 10)
    t_start, cpu_start = marks["start"]
    transit_wall = wall1 - t_start
    cpu = (cpu1.user + cpu1.system) - (cpu_start.user + cpu_start.system)
    return {"summary": res.summary, "total_wall": wall1 - wall0, "transit_wall": transit_wall,
            "cpu_share": cpu / transit_wall, "cpu_total": (cpu1.user + cpu1.system)
            - (cpu0.user + cpu0.system)}


async def timer_lateness(seconds: float = 5.0, period: float = 0.02) -> np.ndarray:
    """The platform's floor: how late a bare asyncio loop wakes up for 50 Hz deadlines (ms)."""
    late = []
    t0 = time.monotonic()
    for k in range(int(seconds / period)):
        due = t0 + (k + 1) * period
        await asyncio.sleep(max(0.0, due - time.monotonic()))
        late.append(time.monotonic() - due)
    return np.array(late) * 1e3


def report(name: str, out: dict, T: float, period: float) -> None:
    s = out["summary"]
    print(f"[{name}] mission time {s['duration_s'] + period:.1f} s, transit wall "
          f"{out['transit_wall']:.1f} s ({(s['duration_s'] + period) / out['transit_wall']:.2f}x "
          f"real time), whole run {out['total_wall']:.1f} s; runner CPU share during the "
          f"transit {100 * out['cpu_share']:.0f} % of one core")
    lat, per, wk = s["latency_ms"], s["period_ms"], s["wakeup_ms"]
    print(f"[{name}] telemetry-to-setpoint latency p50 {lat['p50']:.2f} ms, p99 "
          f"{lat['p99']:.2f} ms (n = {lat['n']}); of which waiting to be scheduled p50 "
          f"{wk['p50']:.2f} ms, p99 {wk['p99']:.2f} ms")
    if per["n"]:
        print(f"[{name}] control period p50 {per['p50']:.2f} ms, p99 {per['p99']:.2f} ms")
    m = s["metrics"]
    print(f"[{name}] T_A {m.get('T_A')} s, T_g {m.get('T_g')} s, follower peak "
          f"{m.get('follower_peak')} m, all inside {m.get('all_inside')} s, late ticks "
          f"{s['counters']['late_ticks']}, rate waits timed out {s['counters']['rate_missing']}, "
          f"failed {s['failed_vehicles']}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--embedded", action="store_true",
                    help="run the emulator in this process (as `chua-mission demo` does)")
    ap.add_argument("--skip-lockstep", action="store_true")
    ap.add_argument("--skip-realtime", action="store_true")
    ap.add_argument("--realtime-seconds", type=float, default=20.0)
    ap.add_argument("--lockstep-seconds", type=float, default=200.0)
    a = ap.parse_args()
    mission = load_mission(ROOT / "missions" / "paper-30.toml")
    period = load_flight_settings(mission).period
    with tempfile.TemporaryDirectory() as tmp:
        if not a.skip_lockstep:
            T = a.lockstep_seconds
            if a.embedded:
                t0 = time.monotonic()
                marks = {}

                def status(r):
                    if "start" not in marks:
                        marks["start"] = (time.monotonic(), os.times())

                res = asyncio.run(run_demo(mission, log_dir=Path(tmp) / "ls", T=T,
                                           ideal=False, status=status))
                c1, t1 = os.times(), time.monotonic()
                ts, c0 = marks["start"]
                out = {"summary": res.flight, "total_wall": t1 - t0, "transit_wall": t1 - ts,
                       "cpu_share": ((c1.user + c1.system) - (c0.user + c0.system)) / (t1 - ts)}
                report("lockstep, embedded emulator", out, T, period)
            else:
                out = asyncio.run(fly_external(mission, True, T, Path(tmp) / "ls"))
                report("lockstep, emulator process", out, T, period)
        if not a.skip_realtime:
            late = asyncio.run(timer_lateness())
            print(f"[platform] a bare asyncio loop with 50 Hz deadlines wakes up late by p50 "
                  f"{np.percentile(late, 50):.2f} ms, p99 {np.percentile(late, 99):.2f} ms, "
                  f"max {late.max():.2f} ms (5 s, nothing else running in this process)")
            T = a.realtime_seconds
            out = asyncio.run(fly_external(mission, False, T, Path(tmp) / "rt"))
            s = out["summary"]
            per = s["period_ms"]
            report("real time 50 Hz, emulator process", out, T, period)
            print(f"[real time] control-period jitter: period p50 {per['p50']:.2f} ms, "
                  f"p99 {per['p99']:.2f} ms (nominal {1e3 * period:.0f} ms); "
                  f"|period - nominal| p99 {s['period_jitter_ms']['p99']:.2f} ms")


if __name__ == "__main__":
    main()
