"""Runtime of ``chua-mission check`` on the 30-agent mission on the SITL profiles, and what the
per-graph-mode stability analysis (check/stability.py) saves against the full matrices (both
with one BLAS thread, as run_check runs them).

Run: .venv/bin/python benchmarks/bench_check_swarm.py [--old] [--repeat R] [--mission M]
(``--mission missions/sitl/1L9F-40m-paper.toml``: the paper's allocation, whose delay-compensated
follower loops on px4-sih are the largest matrices the check solves)
Prints, per profile, the whole check's wall-clock and process CPU seconds (run_check, the
mission's ensemble) and the stability checks alone (with their suggestions) solved per graph
mode and, in the same process, as full matrices (the earlier code path) with the ratio.
``--old`` also runs the whole check on the full matrices (minutes). The machine may be shared:
the load average is printed, and CPU time is the steadier figure.
"""

from __future__ import annotations

import argparse
import os
import platform
import warnings

from threadpoolctl import threadpool_limits

from chua_mission.check import inner, run_check, stability
from chua_mission.check.static import _stability_checks
from chua_mission.mission import load_mission
from chua_mission.profiles import resolve_profile
from timing import timed

MISSION = "missions/paper-30-flyable.toml"
PROFILES = ("px4-sih", "arducopter-sitl")



def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=1, help="runs per figure (best is kept)")
    ap.add_argument("--old", action="store_true",
                    help="also the whole check on the full matrices (minutes)")
    ap.add_argument("--mission", default=MISSION, help=f"mission file (default {MISSION})")
    args = ap.parse_args(argv)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        m = load_mission(args.mission)
    print(f"python {platform.python_version()} on {platform.machine()}, {os.cpu_count()} "
          f"cores, load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}, "
          f"{args.mission} ({m.n_agents} agents), best of {args.repeat}", flush=True)
    print(f"{'profile':16s} {'part':44s} {'wall s':>8s} {'cpu s':>8s}")
    for name in PROFILES:
        prof = resolve_profile(name)
        tau = inner.delay(prof, prof.setpoint_rate_hz, prof.latency_s).total

        def stab(prof=prof, tau=tau):  # with one BLAS thread, as run_check runs it
            with threadpool_limits(limits=1, user_api="blas"):
                _stability_checks(m, prof, prof.setpoint_rate_hz, tau)

        def row(part: str, w: float, c: float, name: str = name) -> None:
            print(f"{name:16s} {part:44s} {w:8.2f} {c:8.2f}", flush=True)

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            row("run_check (whole check)", *timed(lambda prof=prof: run_check(m, prof),
                                                   args.repeat))
            sw, sc = timed(stab, args.repeat)
            row("stability checks, per graph mode", sw, sc)
            stability.DECOUPLE_MODES = False
            try:
                ow, oc = timed(stab, 1)
                row("stability checks, full matrices (old path)", ow, oc)
                if args.old:
                    row("run_check on the full matrices (old path)",
                        *timed(lambda prof=prof: run_check(m, prof), 1))
            finally:
                stability.DECOUPLE_MODES = True
        print(f"{name:16s} {'stability: full / per mode (CPU)':44s} {'':8s} {oc / sc:7.1f}x",
              flush=True)
    print(f"load average at the end {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
