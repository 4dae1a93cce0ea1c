"""Benchmark of impaired radio links: false holds and formation error over several seeds.

Lockstep flights (deterministic: each seed repeats to the last digit) of a mission on an
emulated profile, clean and with ``--impair SPEC,seed=N`` for each seed, centralised and
distributed (``run_demo(distributed="tasks")``: one agent per vehicle in this process). Prints,
per flight, how it ended (complete / held and why), the formation error RMS
(``flight.log.formation_rms``) and its ratio to the clean flight of the same mode, then the
false-hold count.

    PYTHONPATH=src python benchmarks/bench_radio.py missions/sitl/1L9F-40m.toml \
        --profile px4-sih --seeds 1-6 --duration 40

Runtime: about five minutes per 40 s distributed flight of 10 vehicles on a 2-core machine
at load average 20.

``--links-only`` flies nothing: for each seed it runs the impairment of every neighbour link
of the mission's graphs (the links a distributed lockstep flight impairs, with their names,
so their random streams are the flight's: ``flight/swarm/neighbours.py``) at the control rate for
the duration, and reports the longest age of a neighbour's newest state that any agent sees,
and how many seeds would exceed each stale timeout (a false hold): thousands of seeds in
seconds.

    PYTHONPATH=src python benchmarks/bench_radio.py missions/sitl/1L9F-40m.toml \
        --links-only --seeds 1-1000 --duration 40
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import tempfile
import time
from pathlib import Path

ISSUE = "loss=10%,burst=4,delay=40ms,jitter=20ms"


def seeds(text: str) -> list[int]:
    a, _, b = text.partition("-")
    return list(range(int(a), int(b or a) + 1))


async def one(mission, profile: str, T: float, spec: str | None, distributed: bool,
              path: Path, log: Path) -> tuple[str, float | None]:
    from chua_mission.demo import run_demo
    from chua_mission.flight.log import formation_rms, read_trajectory
    from chua_mission.mavlink.impair import parse_impair

    try:
        res = await run_demo(mission, log_dir=log, T=T, ideal=False, profile=profile,
                             mission_path=path, distributed="tasks" if distributed else None,
                             impair=None if spec is None else parse_impair(spec))
    except Exception as exc:  # a refused start (a loaded machine): not a flight
        return f"ERROR {type(exc).__name__}: {str(exc)[:120]}", None
    f = res.flight
    rows = read_trajectory(Path(res.log_dir) / "trajectory.csv")
    rms = formation_rms(rows) if rows else None
    if f["complete"]:
        return "complete", rms
    why = "; ".join(f["degraded"]) or str(f.get("error"))
    return f"NOT complete: {why[:160]}", rms


def link_ages(mission, spec: str, T: float) -> float:
    """The longest age (s) of a neighbour's newest state over every neighbour link of the
    mission's distributed flight, for ``T`` s at its control rate (see the module)."""
    from chua_mission.flight.control.measure import SwarmLayout
    from chua_mission.flight.settings import load_flight_settings
    from chua_mission.flight.swarm.sockets import neighbours
    from chua_mission.mavlink.impair import Impairment, parse_impair

    lay = SwarmLayout.from_matrices(mission.leader_graph.adjacency(),
                                    mission.follower_graph.adjacency(), mission.gamma_array)
    period = load_flight_settings(mission).period
    imp = parse_impair(spec)
    worst = 0.0
    n = int(round(T / period))
    for aid in lay.agents:
        for j in neighbours(lay, aid):
            link = Impairment(imp, f"{j}>{aid}", (j, aid))
            newest = 0.0
            for k in range(n):
                t = k * period
                link.offer(t, t)
                for t_j in link.due(t):
                    newest = max(newest, t_j)
                worst = max(worst, t - newest)
    return worst


def links_only(mission, a) -> int:
    limits = (0.5, 1.0)
    over = dict.fromkeys(limits, 0)
    ages = []
    for s in seeds(a.seeds):
        age = link_ages(mission, f"{a.spec},seed={s}", a.duration)
        ages.append(age)
        for lim in limits:
            over[lim] += age > lim
    ages.sort()
    print(f"{len(ages)} seeds of {a.spec}, {a.duration:g} s: longest age of a neighbour's "
          f"newest state p50 {ages[len(ages) // 2]:.2f} s, max {ages[-1]:.2f} s")
    for lim in limits:
        print(f"  stale timeout {lim:g} s: {over[lim]} of {len(ages)} flights would hold "
              f"({100 * over[lim] / len(ages):.1f} %)")
    return 0


async def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mission")
    ap.add_argument("--profile", default="px4-sih")
    ap.add_argument("--seeds", default="1-4")
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--spec", default=ISSUE, help=f"impairment without the seed ({ISSUE})")
    ap.add_argument("--modes", default="centralised,distributed")
    ap.add_argument("--links-only", action="store_true",
                    help="only the neighbour links' impairment, no flight (see the module)")
    a = ap.parse_args()
    from chua_mission.mission import load_mission

    path = Path(a.mission)
    m = load_mission(path)
    if a.links_only:
        return links_only(m, a)
    holds = total = 0
    with tempfile.TemporaryDirectory() as tmp:
        for mode in a.modes.split(","):
            dist = mode == "distributed"
            t0 = time.monotonic()
            out, rms_c = await one(m, a.profile, a.duration, None, dist, path,
                                   Path(tmp) / f"{mode}-clean")
            print(f"{mode:12s} clean         {out:12s} RMS "
                  f"{'-' if rms_c is None else f'{rms_c:.3f}'} m "
                  f"({time.monotonic() - t0:.0f} s)", flush=True)
            for s in seeds(a.seeds):
                spec = f"{a.spec},seed={s}"
                t0 = time.monotonic()
                out, rms = await one(m, a.profile, a.duration, spec, dist, path,
                                     Path(tmp) / f"{mode}-{s}")
                total += not out.startswith("ERROR")
                holds += out.startswith("NOT")
                ratio = f"{rms / rms_c:.2f}x" if rms and rms_c else "-"
                print(f"{mode:12s} seed {s:<8d} {out} RMS "
                      f"{'-' if rms is None else f'{rms:.3f}'} m {ratio} "
                      f"({time.monotonic() - t0:.0f} s)", flush=True)
    print(f"not complete: {holds} of {total} impaired flights ({a.spec})")
    return 0


if __name__ == "__main__":
    sys.exit(asyncio.run(main()))
