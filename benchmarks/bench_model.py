"""Benchmark of the model: the paper's experiment, its direct transcription, timing ensembles,
and the cost in the number of agents. Prints its figures; run with

    python benchmarks/bench_model.py [--quick]

``--quick`` shortens the transcription timing horizon (the per-step figure is what counts).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
import warnings

import numpy as np

from chua_mission.mission import load_mission
from chua_mission.model.direct import simulate_direct
from chua_mission.model.experiment import run_experiment
from chua_mission.model.formation import ring_offsets
from chua_mission.model.graphs import path_graph
from chua_mission.model.simulation import simulate
from chua_mission.model.timing import simulate_timing
from chua_mission.model.trials import concat, draw_ensemble, timing_states

PAPER = os.path.join(os.path.dirname(__file__), "..", "missions", "paper-30.toml")


def timed(fn, *a, repeat: int = 1, **kw):
    """(best wall time of ``repeat`` calls, s; result of the last call)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn(*a, **kw)
        best = min(best, time.perf_counter() - t0)
    return best, out


def scaled(mission, clusters: int):
    """The paper's clusters of 10, ``clusters`` of them on a path leader graph."""
    sigma = ring_offsets(12.0 * max(1.0, np.sqrt(clusters / 3)),
                         90.0 + 360.0 * np.arange(clusters) / clusters)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # R_geom >= R_A for large formations: only timing here
        return mission.replace(n_clusters=clusters, leader_graph=path_graph(clusters),
                               sigma=tuple(map(tuple, sigma)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--timing-trials", type=int, default=10_000)
    args = ap.parse_args()
    m = load_mission(PAPER)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"numpy {np.__version__}, load average {os.getloadavg()[0]:.2f} (other processes "
          "inflate every figure)")
    ch, co = draw_ensemble(m)
    init = concat(ch, co)
    simulate(m, init.select(slice(0, 2)), T=1.0)  # warm-up

    print("\n1. Paper experiment: 10 chaotic + 10 constant-rate trials, 30 agents, "
          f"{m.T:g} s at dt = {m.dt * 1e3:g} ms RK4 ({m.n_steps} steps)")
    t_sim, res = timed(simulate, m, init, repeat=3)
    t_exp, exp = timed(run_experiment, m, repeat=3)
    print(f"   simulate (20 runs, metrics included):      {t_sim:6.2f} s   (target <= 3 s; "
          "best of 3)")
    print(f"   run_experiment (+ predictor RMSE):         {t_exp:6.2f} s   (best of 3)")

    horizon = 1.0 if args.quick else 2.0
    steps = int(round(horizon / m.dt))
    t1, _ = timed(simulate_direct, m, init.select(slice(0, 1)), horizon)
    per_step_one = t1 / steps
    t20, _ = timed(simulate_direct, m, init, horizon)
    per_step_all = t20 / steps
    direct_one = per_step_one * m.n_steps * init.n_runs
    direct_all = per_step_all * m.n_steps
    print(f"   direct transcription, timed on {horizon:g} s ({steps} steps) and scaled per "
          f"step to {m.n_steps} steps:")
    print(f"     one run at a time:      {per_step_one * 1e3:6.3f} ms/step/run -> "
          f"{direct_one:7.1f} s for 20 runs; fast path is {direct_one / t_sim:6.0f}x faster "
          "(target >= 30x)")
    print(f"     vectorized over 20 runs: {per_step_all * 1e3:6.3f} ms/step      -> "
          f"{direct_all:7.1f} s for 20 runs; fast path is {direct_all / t_sim:6.1f}x faster")

    print(f"\n2. Timing only: {args.timing_trials} chaotic references (oscillator + s, "
          "no swarm)")
    t_bank, xs = timed(timing_states, m, args.timing_trials)
    t_tim, tr = timed(simulate_timing, m, xs)
    q = tr.quantiles((0.05, 0.5, 0.95))
    print(f"   state bank extension:  {t_bank:6.2f} s")
    print(f"   timing integration:    {t_tim:6.2f} s")
    print(f"   total:                 {t_bank + t_tim:6.2f} s   (target <= 30 s)")
    print(f"   T_A q5/q50/q95 = {q['T_A']['q0.05']:.1f}/{q['T_A']['q0.5']:.1f}/"
          f"{q['T_A']['q0.95']:.1f} s, T_g q5/q50/q95 = {q['T_g']['q0.05']:.1f}/"
          f"{q['T_g']['q0.5']:.1f}/{q['T_g']['q0.95']:.1f} s")

    print(f"\n3. Agents: one chaotic run, clusters of 10 on a path leader graph, {m.T:g} s")
    base = None
    for clusters in (3, 30, 100, 300):
        ms = scaled(m, clusters)
        one, _ = draw_ensemble(ms, trials=1)
        t_run, _ = timed(simulate, ms, one, record_every=200)
        n = ms.n_agents
        base = base or t_run / n
        print(f"   {n:5d} agents: {t_run:6.2f} s  ({t_run / n / m.n_steps * 1e9:7.1f} ns per "
              f"agent-step){'   (target <= 10 s)' if n == 1000 else ''}")


if __name__ == "__main__":
    main()
