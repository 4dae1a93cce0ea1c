"""``chua-mission check MISSION --vehicle PROFILE``: is this mission flyable on this vehicle?

Exit 0 when no check fails, 1 when one does, 2 for bad input (files, arguments).
"""

from __future__ import annotations

import argparse
import math
import sys
from contextlib import contextmanager
from pathlib import Path

from chua_mission.cli.impair import impair_spec
from chua_mission.cli.paths import check_input, check_output_file, check_profile
from chua_mission.cli.progress import num
from chua_mission.errors import ConfigError

STATUS_STYLE = {"PASS": "green", "WARN": "yellow", "FAIL": "bold red"}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "check", help="check a mission against a vehicle profile (limits, stability, stop, "
                      "separation, link budget, geometry)",
        description="Run the mission's ensemble with the ideal equations and as a sampled-data "
                    "loop at the profile's setpoint rate and latency, and report per check "
                    "the value, limit, margin, where it happens and PASS/WARN/FAIL. Exit 0 "
                    "when nothing fails, 1 otherwise, 2 for bad input.")
    p.add_argument("mission", help="mission TOML file (e.g. missions/paper-30.toml)")
    p.add_argument("--vehicle", required=True, metavar="PROFILE",
                   help="vehicle profile: a TOML file (e.g. vehicles/px4-multicopter.toml) or "
                   "the name of a shipped one (px4-multicopter)")
    p.add_argument("--json", metavar="PATH", help="also write the report as JSON ('-': stdout)")
    p.add_argument("--trials", type=int, default=None,
                   help="ensemble size (default: the mission's trials.count)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="setpoint rate of the sampled-data run (default: the profile's)")
    p.add_argument("--latency", type=float, default=None, metavar="S",
                   help="setpoint latency, s (default: the profile's)")
    p.add_argument("--radio", metavar="SPEC", default=None,
                   help="the radio the links ride on, for the link budget: sik, esp-now, wifi, "
                   "optionally with rate=BITS and frame=BYTES (e.g. sik,rate=128kbit or "
                   "rate=19.2kbit,frame=64); default: the profile's per-link capacity")
    p.add_argument("--impair", metavar="SPEC", default=None,
                   help="the vehicle links' impairment, as fly's --impair (e.g. "
                   "loss=10%%,burst=4,delay=40ms,jitter=20ms): adds the radio-blackout check, "
                   "the chance per flight that some vehicle's setpoints stop for its "
                   "autopilot's offboard-loss timeout (docs/check.md)")
    p.add_argument("--quiet", action="store_true", help="no table, only the verdict line")
    p.add_argument("--progress", choices=("auto", "on", "off"), default="auto",
                   help="progress bar on stderr (auto: when stderr is a terminal)")
    p.set_defaults(func=run)


def _validate(args: argparse.Namespace) -> None:
    if args.trials is not None and not 1 <= args.trials <= 10000:
        raise ConfigError("--trials", args.trials, "must be an integer in 1..10000")
    if args.rate is not None and not (math.isfinite(args.rate) and args.rate > 0):
        raise ConfigError("--rate", args.rate, "must be a number > 0 (Hz)")
    if args.latency is not None and not (math.isfinite(args.latency) and args.latency >= 0):
        raise ConfigError("--latency", args.latency, "must be a number >= 0 (s)")
    if args.radio is not None:
        from chua_mission.check.radio import parse_radio

        args.radio = parse_radio(args.radio)
    args.impair = impair_spec(args)  # the one --impair parser (mavlink.impair.parse_impair)
    check_input(args.mission, "mission")
    check_profile(args.vehicle, "--vehicle")
    check_output_file(args.json, "--json", stdout_ok=True)  # creates missing parent folders


@contextmanager
def progress_bar(enabled: bool, label: str):
    """Yield a ``progress(stage, fraction)`` callback drawing a rich bar on stderr (or None)."""
    if not enabled:
        yield None
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(TextColumn("{task.description}"), BarColumn(),
                  TextColumn("{task.percentage:>5.1f}%"), TextColumn("[dim]{task.fields[stage]}"),
                  TimeElapsedColumn(), console=Console(file=sys.stderr), transient=True) as bar:
        task = bar.add_task(label, total=1.0, stage="")

        def update(stage: str, fraction: float | None) -> None:
            if fraction is None:
                bar.update(task, stage=stage)
            else:
                bar.update(task, stage=stage, completed=min(1.0, max(0.0, fraction)))

        yield update


def _fmt(x: float) -> str:
    return "-" if x is None else num(x)  # 4 significant digits


def _failed(fails) -> list[str]:
    """One phrase per failed check (the ideal run's where both runs fail); a diverged
    sampled-data run first, then the checks whose values it made non-finite, in one phrase."""
    first: dict[str, object] = {}
    for r in fails:
        first.setdefault(r.key, r)
    out, overflowed = [], []
    for r in first.values():
        if r.key == "sampled_settles" and r.detail.startswith("diverged"):
            out.insert(0, f"the sampled-data run diverged at {r.where.text()} [{r.run}]")
        elif r.run == "sampled" and not math.isfinite(r.value):
            overflowed.append(r.name)
        else:
            out.append(f"{r.name} {_fmt(r.value)} {r.unit} (limit {_fmt(r.limit)}) at "
                       f"{r.where.text() or '-'} [{r.run}]")
    if overflowed:
        out.insert(1 if out and out[0].startswith("the sampled-data run") else 0,
                   ", ".join(overflowed) + " non-finite (the diverged run overflowed) [sampled]")
    return out


def print_report(report, file=None) -> None:
    """Render a CheckReport as a rich table (plain text when not a terminal)."""
    from rich.console import Console
    from rich.table import Table

    out = file or sys.stdout
    # a terminal gets its own width; a pipe or file gets one wide enough for a row per line
    console = Console(file=out, width=None if out.isatty() else 200, soft_wrap=False)
    table = Table(title=f"chua-mission check: {report.mission} on {report.profile} "
                        f"({report.trials} trials; sampled at {report.rate_hz:g} Hz, "
                        f"{report.latency_s * 1e3:g} ms latency)", show_lines=False)
    for col, kw in (("check", {}), ("run", {}), ("value", {"justify": "right"}),
                    ("limit", {"justify": "right"}), ("margin", {"justify": "right"}),
                    ("unit", {}), ("where", {}), ("status", {})):
        table.add_column(col, **kw)
    for r in report.results:
        lim = ("≥ " if not r.upper else "") + _fmt(r.limit)
        table.add_row(r.name, r.run, _fmt(r.value), lim, _fmt(r.margin), r.unit,
                      r.where.text(), f"[{STATUS_STYLE[r.status.value]}]{r.status.value}[/]")
    console.print(table)
    for r in report.results:
        if r.status.value != "PASS" and r.detail:
            console.print(f"[{STATUS_STYLE[r.status.value]}]{r.status.value}[/] {r.name} "
                          f"({r.run}): {r.detail}", highlight=False)
    for n in report.notes:
        console.print(f"note: {n}", highlight=False)


def run(args: argparse.Namespace) -> int:
    from chua_mission.check import run_check
    from chua_mission.mission import load_mission
    from chua_mission.profiles import resolve_profile

    _validate(args)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # eq:geom is reported as a check
        mission = load_mission(args.mission)
    profile = resolve_profile(args.vehicle, field="--vehicle")
    show = args.progress == "on" or (args.progress == "auto" and sys.stderr.isatty())
    with progress_bar(show, f"checking {mission.name} on {profile.name}") as cb:
        report = run_check(mission, profile, trials=args.trials, rate_hz=args.rate,
                           latency_s=args.latency, progress=cb, radio=args.radio,
                           impair=args.impair)
    if not args.quiet and args.json != "-":
        print_report(report)
    if args.json:
        text = report.to_json()
        if args.json == "-":
            print(text)
        else:
            Path(args.json).write_text(text + "\n")
    fails = report.failures
    verdict = ("FLYABLE: no check failed" if report.ok else
               f"NOT FLYABLE: {len(fails)} check(s) failed: " + "; ".join(_failed(fails)))
    print(f"{verdict} ({len(report.warnings)} warning(s); check took "
          f"{report.runtime_s:.1f} s)", file=sys.stdout if args.json != "-" else sys.stderr)
    return 0 if report.ok else 1
