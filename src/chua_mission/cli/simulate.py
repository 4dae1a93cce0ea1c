"""``chua-mission simulate MISSION``: the paper's ideal equations, ensembles, tables, figures.

Runs the mission's trials with the chaotic rate and with the constant-rate baseline, prints
the paper's results table (lambda_L, windows, per-trial timing and errors, predictor RMSE),
and optionally writes JSON, NPZ and the figures. With ``--timing-only`` (automatic above
``AUTO_TIMING_TRIALS`` trials) only the reference timing is integrated and the T_A / T_g
distributions are reported. Exit 0 when every guarantee of Theorem 1 held on the runs
(arrivals, windows, band, containment), 1 when one did not, 2 for bad input.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from chua_mission.cli.paths import (
    check_input,
    check_output_dir,
    check_output_file,
)
from chua_mission.errors import ConfigError
from chua_mission.mission import load_mission

AUTO_TIMING_TRIALS = 100  # more trials than this run timing-only (the full swarm is not stored)
MAX_TRIALS = 1_000_000


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate", help="simulate the mission with the paper's ideal equations",
        description="Simulate the mission's trials (chaotic rate and constant-rate baseline) "
                    "with fixed-step RK4, print the paper's results table and optionally write "
                    "JSON, NPZ and figures. Exit 0 when every guarantee of Theorem 1 held on "
                    "the runs, 1 when one did not, 2 for bad input.")
    p.add_argument("mission", help="mission TOML file (e.g. missions/paper-30.toml)")
    p.add_argument("--trials", type=int, default=None, metavar="N",
                   help="number of trials (default: the mission's trials.count; above "
                        f"{AUTO_TIMING_TRIALS} timing only)")
    p.add_argument("--seed", type=int, default=None, metavar="S",
                   help="master seed: bank draws use seed S, trial j seed 100*S + j "
                        "(default: the mission's recipe, S = 1)")
    p.add_argument("--kappa", type=float, default=None, metavar="K",
                   help="modulation depth of the chaotic runs, 0 <= K < 1 (default: mission's)")
    p.add_argument("--json", metavar="PATH", help="write the results as JSON ('-': stdout)")
    p.add_argument("--save", metavar="PATH.npz",
                   help="write time histories and initial conditions of every run (NPZ)")
    p.add_argument("--save-every", type=int, default=20, metavar="K",
                   help="keep every K-th integration step in --save and the figures "
                        "(default 20, i.e. 0.1 s at dt = 5 ms)")
    p.add_argument("--figures", metavar="DIR", help="write the paper's figures (PNG) into DIR")
    p.add_argument("--timing-only", action="store_true",
                   help="integrate only the oscillator and the reference: T_A/T_g distributions")
    p.add_argument("--demo", action="store_true",
                   help="also run the Section V-B large-displacement demonstration "
                        "(implied by --figures)")
    p.add_argument("--explicit", action="store_true",
                   help="fly the single run of the mission's [initial] table "
                        "(default when the mission has one and --trials is not given)")
    p.add_argument("--progress", choices=("auto", "on", "off"), default="auto",
                   help="progress bar on stderr (auto: when stderr is a terminal)")
    p.add_argument("--quiet", action="store_true", help="print only the verdict line")
    p.set_defaults(func=run)


def _validate(args: argparse.Namespace, mission) -> None:
    if args.trials is not None and not 1 <= args.trials <= MAX_TRIALS:
        raise ConfigError("--trials", args.trials, f"must be an integer in 1..{MAX_TRIALS}")
    if args.seed is not None and not 0 <= args.seed < 2**32 // 100 - 1:
        raise ConfigError("--seed", args.seed, f"must be an integer in 0..{2**32 // 100 - 2}")
    if args.kappa is not None and not (math.isfinite(args.kappa) and 0 <= args.kappa < 1):
        raise ConfigError("--kappa", args.kappa, "must satisfy 0 <= kappa < 1 (eq:schedule)")
    if not args.save_every >= 1:
        raise ConfigError("--save-every", args.save_every, "must be an integer >= 1")
    if args.save_every > mission.n_steps:
        raise ConfigError("--save-every", args.save_every,
                          f"must be <= the number of steps ({mission.n_steps})")
    if args.save and not args.save.endswith(".npz"):
        raise ConfigError("--save", args.save, "must end in .npz")
    if args.explicit and mission.initial is None:
        raise ConfigError("--explicit", True, "the mission has no [initial] table")
    if args.explicit and args.trials is not None:
        raise ConfigError("--trials", args.trials, "cannot be combined with --explicit")
    check_output_dir(args.figures, "--figures")
    check_output_file(args.json, "--json", stdout_ok=True)  # creates missing parent folders
    check_output_file(args.save, "--save")


@contextmanager
def _progress_bar(enabled: bool, label: str):
    """Yield a ``progress(done, total)`` callback drawing a rich bar on stderr (or None)."""
    if not enabled:
        yield None
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(TextColumn("{task.description}"), BarColumn(),
                  TextColumn("{task.percentage:>5.1f}%"), TimeRemainingColumn(),
                  console=Console(file=sys.stderr), transient=True) as bar:
        task = bar.add_task(label, total=1)

        def update(done: int, total: int) -> None:
            bar.update(task, completed=done, total=total)

        yield update


def _console(to_stderr: bool = False):
    from rich.console import Console

    stream = sys.stderr if to_stderr else sys.stdout
    width = None if stream.isatty() else 160
    return Console(file=stream, width=width, highlight=False)


def _f(x: Any, fmt: str = ".2f", scale: float = 1.0) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(float(x) * scale, fmt)


def _print_tables(con, data: dict[str, Any], exp) -> None:
    _print_windows(con, data)
    con.print(_trials_table(data))
    con.print(_ensemble_table(data))
    con.print(_predictor_table(data))
    if "demo" in data:
        d = data["demo"]
        con.print(f"Large-displacement demo (Section V-B): releases {d['releases']} m, "
                  f"k_c = k_g = {d['k_c']:g}, lambda_L = {d['lambda_L']:.4f} 1/s; leader errors "
                  f"below 1 m from {', '.join(_f(x, '.1f') for x in d['leader_below_1m'])} s")


def _print_windows(con, data: dict[str, Any]) -> None:
    w = data["windows"]
    con.print(f"[bold]{data['mission']}[/bold]  ({data['source']})")
    con.print(f"lambda_L = {data['lambda_L']:.4f} 1/s   band [{data['band'][0]:g}, "
              f"{data['band'][1]:g}] m/s   entry window [{w['entry'][0]:.1f}, "
              f"{w['entry'][1]:.1f}] s   arrival window [{w['arrival'][0]:.1f}, "
              f"{w['arrival'][1]:.1f}] s   R_geom = {data['R_geom']:.2f} m < R_A = "
              f"{data['R_A']:g} m" if data["R_geom"] < data["R_A"] else
              f"lambda_L = {data['lambda_L']:.4f} 1/s (R_geom >= R_A: containment not "
              "guaranteed)")


def _trials_table(data: dict[str, Any]):
    from rich.table import Table

    t = Table(title="Per trial (first sample past each threshold)", title_justify="left")
    for col in ("rate", "trial", "seed", "bank", "bearing deg", "T_A s", "T_g s",
                "rate range m/s", "leader err entry m", "leader err after arr. cm",
                "follower peak cm", "stop transient m", "all inside s", "leaves"):
        t.add_column(col, justify="right")
    for kind in ("chaotic", "constant"):
        for row in data[kind]["trials"]:
            t.add_row(kind, str(row["trial"]), str(row["seed"]), str(row["bank_index"]),
                      _f(row["bearing_deg"], ".1f"), _f(row["T_A"], ".1f"),
                      _f(row["T_g"], ".1f"),
                      f"[{_f(row['rate_min'])}, {_f(row['rate_max'])}]",
                      _f(row["leader_err_entry"], ".3f"),
                      _f(row["leader_err_after_arrival"], ".2f", 100),
                      _f(row["follower_peak"], ".1f", 100), _f(row["stop_transient"], ".2f"),
                      _f(row["all_inside"], ".1f"),
                      "yes" if row["left_after_inside"] else "no")
        t.add_section()
    return t


def _ensemble_table(data: dict[str, Any]):
    from rich.table import Table

    s = Table(title="Ensemble", title_justify="left")
    for col in ("", "chaotic", "constant"):
        s.add_column(col, justify="right")

    def rng(kind: str, key: str, fmt: str = ".1f", scale: float = 1.0) -> str:
        a, b = data[kind]["ranges"][key]
        return f"[{_f(a, fmt, scale)}, {_f(b, fmt, scale)}]"

    s.add_row("rates before arrival, m/s", rng("chaotic", "rate", ".2f"),
              rng("constant", "rate", ".2f"))
    s.add_row("reference entry T_A, s", rng("chaotic", "T_A"), rng("constant", "T_A"))
    s.add_row("reference arrival T_g, s", rng("chaotic", "T_g"), rng("constant", "T_g"))
    s.add_row("leader err at entry (max), m", _f(data["chaotic"]["ranges"]["leader_err_entry"][1],
                                                 ".3f"),
              _f(data["constant"]["ranges"]["leader_err_entry"][1], ".3f"))
    s.add_row("leader err after arrival (max), cm",
              _f(data["chaotic"]["ranges"]["leader_err_after_arrival"][1], ".2f", 100),
              _f(data["constant"]["ranges"]["leader_err_after_arrival"][1], ".2f", 100))
    s.add_row("follower peak after 5 s, cm", rng("chaotic", "follower_peak", ".1f", 100),
              rng("constant", "follower_peak", ".1f", 100))
    s.add_row("follower peak mean, cm", _f(data["chaotic"]["means"]["follower_peak"], ".1f", 100),
              _f(data["constant"]["means"]["follower_peak"], ".1f", 100))
    s.add_row("stop transient, m", rng("chaotic", "stop_transient", ".2f"),
              rng("constant", "stop_transient", ".2f"))
    s.add_row("first all inside, s", rng("chaotic", "all_inside"), rng("constant", "all_inside"))
    s.add_row("any agent leaves afterwards", str(data["chaotic"]["any_left_after_inside"]),
              str(data["constant"]["any_left_after_inside"]))
    return s


def _predictor_table(data: dict[str, Any]):
    from rich.table import Table

    p = Table(title="Constant-velocity predictor RMSE (mean over trials), m",
              title_justify="left")
    for col in ("horizon s", "chaotic", "constant", "ratio", "chaotic max"):
        p.add_column(col, justify="right")
    for h, a in data["chaotic"]["predictor_rmse"].items():
        b = data["constant"]["predictor_rmse"][h]
        p.add_row(h, _f(a), _f(b, ".3f"), _f(data["predictor_ratio"][h], ".1f"),
                  _f(data["chaotic"]["predictor_rmse_max"][h]))
    return p


def _print_timing(con, data: dict[str, Any]) -> None:
    from rich.table import Table

    w = data["windows"]
    con.print(f"timing only: {data['trials']} chaotic references (kappa = {data['kappa']:g}), "
              f"{data['arrived']} arrived; rates [{_f(data['rate'][0])}, {_f(data['rate'][1])}]"
              f" m/s; entry window [{w['entry'][0]:.1f}, {w['entry'][1]:.1f}] s, arrival "
              f"window [{w['arrival'][0]:.1f}, {w['arrival'][1]:.1f}] s")
    t = Table(title="Reference entry T_A and arrival T_g, s", title_justify="left")
    qs = list(data["T_A"]["quantiles"])
    t.add_column("")
    for q in qs:
        t.add_column(q, justify="right")
    t.add_column("inside window", justify="right")
    for name in ("T_A", "T_g"):
        t.add_row(name, *[_f(data[name]["quantiles"][q]) for q in qs],
                  str(data[name]["inside_window"]))
    con.print(t)


def _write_json(path: str, data: dict[str, Any]) -> None:
    text = json.dumps(data, indent=2)
    if path == "-":
        print(text)
    else:
        Path(path).write_text(text + "\n")


def _figures(results: Any, outdir: str, con) -> list[Path] | None:
    try:
        mod = importlib.import_module("chua_mission.report.figures")
        write = mod.write_figures
    except (ImportError, AttributeError):
        print("chua-mission simulate: figures are not available (chua_mission.report.figures."
              "write_figures is missing); no figures written", file=sys.stderr)
        return None
    Path(outdir).mkdir(parents=True, exist_ok=True)
    return list(write(results, outdir))


def run(args: argparse.Namespace) -> int:
    mission = load_mission(check_input(args.mission, "mission"))
    _validate(args, mission)
    if args.kappa is not None:  # band and windows follow the chaotic runs' kappa
        mission = mission.replace(kappa=args.kappa)
    explicit = args.explicit or (mission.initial is not None and args.trials is None)
    trials = mission.trials.count if args.trials is None else args.trials
    timing_only = args.timing_only or (not explicit and trials > AUTO_TIMING_TRIALS)
    master = None if args.seed is None else args.seed
    offset = None if args.seed is None else 100 * args.seed
    show = args.progress == "on" or (args.progress == "auto" and sys.stderr.isatty())
    con = _console(to_stderr=args.json == "-")  # keep stdout clean for JSON
    t0 = time.perf_counter()
    if timing_only:
        return _run_timing(args, mission, trials, master, show, con, t0)
    return _run_experiment(args, mission, explicit, trials, master, offset, show, con, t0)


def _run_timing(args: argparse.Namespace, mission, trials: int, master, show: bool, con,
                t0: float) -> int:
    """Timing only: the references and the oscillator of ``trials`` trials, no swarm."""
    from chua_mission.model.experiment import run_timing, timing_summary

    if not args.quiet and not args.timing_only:
        con.print(f"{trials} trials > {AUTO_TIMING_TRIALS}: timing only (reference and "
                  "oscillator, no swarm)")
    with _progress_bar(show, f"timing {trials} references") as cb:
        tr = run_timing(mission, trials, master, args.kappa, progress=cb)
    data = {"mission": mission.name, "source": mission.source,
            "lambda_L": mission.lambda_L, "timing": timing_summary(tr)}
    ok = (data["timing"]["arrived"] == trials and data["timing"]["T_A"]["inside_window"]
          and data["timing"]["T_g"]["inside_window"])
    if not args.quiet:
        _print_timing(con, data["timing"])
    if args.json:
        _write_json(args.json, data)
    if args.save:
        np.savez_compressed(args.save, T_A=tr.T_A, T_g=tr.T_g, rate_min=tr.rate_min,
                            rate_max=tr.rate_max, xi0=tr.xi0, kappa=np.array(tr.kappa))
    if args.figures:
        from types import SimpleNamespace

        written = _figures(SimpleNamespace(mission=mission, timing=tr), args.figures, con)
        if written is not None and not args.quiet:
            con.print(f"figures: {', '.join(str(p) for p in written)}")
    verdict = "all arrivals inside their windows" if ok else "an arrival left its window"
    print(f"simulate: {trials} timing trials in {time.perf_counter() - t0:.1f} s: {verdict}",
          file=sys.stderr if args.json == "-" else sys.stdout)
    return 0 if ok else 1


def _run_experiment(args: argparse.Namespace, mission, explicit: bool, trials: int, master,
                    offset, show: bool, con, t0: float) -> int:
    """The chaotic and constant-rate runs of the swarm, and Theorem 1's checks on them."""
    from chua_mission.model.experiment import run_experiment, summary

    with _progress_bar(show, f"simulating {2 * (1 if explicit else trials)} runs") as cb:
        exp = run_experiment(mission, None if explicit else trials, master, offset, args.kappa,
                             record_every=args.save_every, demo=bool(args.demo or args.figures),
                             explicit=explicit, progress=cb)
    data = summary(exp)
    if not args.quiet:
        _print_tables(con, data, exp)
    if args.json:
        _write_json(args.json, data)
    if args.save:
        from chua_mission.model.experiment import npz_arrays

        arrays = npz_arrays(exp)
        arrays["mission_toml"] = np.array(Path(args.mission).read_text())
        np.savez_compressed(args.save, **arrays)
    if args.figures:
        written = _figures(exp, args.figures, con)
        if written is not None and not args.quiet:
            con.print(f"figures: {', '.join(str(p) for p in written)}")
    failed = [k for k, v in data["checks"].items() if not v]
    verdict = ("Theorem 1 checks hold (arrived, windows, band, contained)" if not failed
               else f"FAILED: {', '.join(failed)}")
    print(f"simulate: {2 * exp.chaotic.n_runs} runs in {time.perf_counter() - t0:.1f} s: "
          f"{verdict}", file=sys.stderr if args.json == "-" else sys.stdout)
    return 0 if not failed else 1
