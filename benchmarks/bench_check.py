"""Runtime of ``chua-mission check``: the whole check and its parts, per mission.

Run: /work/venv/bin/python benchmarks/bench_check.py [--trials N] [--repeat R]
Prints wall-clock and process CPU seconds (the machine may be shared: CPU time is the steadier
figure) for run_check and for its two simulations and the stability analysis alone.
"""

from __future__ import annotations

import argparse
import platform
import warnings

from chua_mission.check import run_check
from chua_mission.check.ensemble import _ensemble, _reference_on_grid, _sampled_setup
from chua_mission.check.stability import analyse, follower_loop, leader_loop
from chua_mission.mission import load_mission
from chua_mission.model.sampled import simulate_sampled
from chua_mission.model.simulation import simulate
from chua_mission.profiles import builtin_profile_path, load_profile
from timing import timed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=None, help="ensemble size (mission default)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per figure (best is kept)")
    args = ap.parse_args(argv)
    prof = load_profile(builtin_profile_path("px4-multicopter"))
    print(f"python {platform.python_version()} on {platform.machine()}, best of {args.repeat}, "
          f"profile {prof.name} ({prof.setpoint_rate_hz:g} Hz, {prof.latency_s * 1e3:g} ms)")
    print(f"{'mission':18s} {'part':28s} {'wall s':>8s} {'cpu s':>8s}")
    for name in ("paper-30", "paper-30-flyable"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            m = load_mission(f"missions/{name}.toml")
        init = _ensemble(m, args.trials)  # also warms the oscillator-state bank cache
        res = simulate(m, init, record_every=20)
        setup = _sampled_setup(m, res, init)
        ref = _reference_on_grid(res, prof.setpoint_rate_hz, m.T)
        parts = {
            f"run_check ({init.n_runs} trials)":
                lambda m=m: run_check(m, prof, trials=args.trials),
            "ideal RK4 ensemble": lambda m=m, init=init: simulate(m, init, record_every=20),
            "sampled-data ensemble": lambda setup=setup, ref=ref, m=m: simulate_sampled(
                setup, m.T, prof.setpoint_rate_hz, prof.latency_s, reference=ref,
                separation_every=2),
            "stability analysis": lambda m=m: (
                analyse(leader_loop(m.M_L), prof.setpoint_rate_hz, prof.latency_s),
                analyse(follower_loop(m.K_F, m.C_F), prof.setpoint_rate_hz, prof.latency_s)),
        }
        for part, fn in parts.items():
            wall, cpu = timed(fn, args.repeat)
            print(f"{name:18s} {part:28s} {wall:8.2f} {cpu:8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
