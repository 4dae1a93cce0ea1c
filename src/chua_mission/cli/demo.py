"""``chua-mission demo``: fly a mission on an embedded emulated fleet and compare with the model."""

from __future__ import annotations

import argparse
import asyncio
import time
from pathlib import Path

from chua_mission.cli.impair import add_impair_argument, impair_spec
from chua_mission.cli.paths import check_input, check_output_dir, check_profile
from chua_mission.cli.progress import num, transit_bar
from chua_mission.cli.review import add_review_argument, after_flight
from chua_mission.errors import ConfigError, ProtocolError

DEFAULT_MISSION = "missions/paper-30.toml"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo", help="fly a mission on an embedded emulated fleet over UDP, beside the ideal "
        "simulation of the same trial",
        description="Start one emulated vehicle per agent at the initial conditions of trial "
        "--seed, fly them with the real mission runner over UDP on 127.0.0.1 (lockstep clock "
        "unless --realtime), and print the flight summary beside the ideal simulation.")
    p.add_argument("mission", nargs="?", default=None,
                   help=f"mission file (default {DEFAULT_MISSION})")
    p.add_argument("--seed", type=int, default=1, metavar="N",
                   help="trial number of the mission's recipe (trial N uses seed "
                   "trial_seed_offset + N; default 1)")
    p.add_argument("--realtime", action="store_true",
                   help="run on the wall clock with a live status table")
    p.add_argument("--log-dir", default=None, metavar="DIR",
                   help="log directory (default flight-logs/demo-<mission>-<date>-<time>)")
    p.add_argument("--profile", default="emulated-ideal",
                   help="vehicle profile of every emulated vehicle (default emulated-ideal, "
                   "the paper's kinematic leaders and ideal followers)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="control rate (default the mission's [flight] rate_hz, 50 Hz)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="fly this many seconds of mission time (default the mission's T)")
    p.add_argument("--force", action="store_true",
                   help="fly even if `chua-mission check` fails on the profile (logged)")
    p.add_argument("--wind", metavar="SPEED,FROM_DEG[,TURB[,SEED]]", default=None,
                   help="fly in this wind instead of the mission's [wind] (m/s, degrees it "
                   "comes from, m/s of turbulence); it pushes each vehicle through its "
                   "profile's [emulator] airframe drag")
    p.add_argument("--distributed", action="store_true",
                   help="one `chua-mission agent` process per emulated vehicle flies the "
                   "transit over a swarm hub on 127.0.0.1; this process starts and watches "
                   "(lockstep: the same metrics as the centralised demo, to the last digit)")
    add_impair_argument(p, "; every vehicle link (the emulator's side) and leader 1's rate "
                        "(not with --distributed)")
    add_review_argument(p)
    p.set_defaults(func=run)


def _mission_path(arg: str | None) -> Path:
    if arg is not None:
        return Path(arg)
    p = Path(DEFAULT_MISSION)
    if p.is_file():
        return p
    return Path(__file__).resolve().parents[3] / DEFAULT_MISSION


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from chua_mission.demo import run_demo
    from chua_mission.flight.ground.runner import FlightRefused
    from chua_mission.flight.settings import load_flight_settings
    from chua_mission.mission import load_mission

    if args.seed < 1:
        raise ConfigError("--seed", args.seed, "must be a trial number >= 1")
    if args.rate is not None and not args.rate > 0:
        raise ConfigError("--rate", args.rate, "must be > 0 Hz")
    if args.duration is not None and not args.duration > 0:
        raise ConfigError("--duration", args.duration, "must be > 0 s")
    from chua_mission.model.wind import parse_wind

    wind = None if args.wind is None else parse_wind(args.wind)
    impair = impair_spec(args)
    path = _mission_path(args.mission)
    check_input(path, "mission")
    check_profile(args.profile, "--profile")
    check_output_dir(args.log_dir, "--log-dir")
    mission = load_mission(path)
    settings = load_flight_settings(mission, rate_hz=args.rate)
    log_dir = args.log_dir or f"flight-logs/demo-{mission.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    console = Console()
    live, status = _progress(console, args, mission)

    def say(text: str) -> None:
        console.print(f"[dim]{text}[/dim]" if live is None else text)

    t0 = time.monotonic()
    try:
        result = asyncio.run(run_demo(mission, trial=args.seed, lockstep=not args.realtime,
                                      log_dir=log_dir, profile=args.profile, settings=settings,
                                      mission_path=path, status=status, print_fn=say,
                                      T=args.duration, force=args.force,
                                      distributed="processes" if args.distributed
                                      else None, wind=wind, impair=impair))
    except (FlightRefused, ProtocolError) as exc:  # a failed flight (exit 1), not bad input
        what = "refused" if isinstance(exc, FlightRefused) else "failed"
        print(f"chua-mission demo: {what}: {exc} (log: {log_dir})")
        after_flight(log_dir, args.review)
        return 1
    finally:
        if live is not None:
            live.stop()
    ok = _report(console, args, mission, settings, result, time.monotonic() - t0)
    after_flight(result.log_dir, args.review)
    return 0 if ok else 1


def _progress(console, args: argparse.Namespace, mission):
    """(live display, status callback): a status table in real time, else a bar of mission
    time against the horizon."""
    if not args.realtime:
        # Lockstep runs take tens of seconds: show mission time against the horizon.
        return transit_bar(console, args.duration or mission.T, "flying (lockstep)")
    from rich.live import Live

    live = Live(console=console, refresh_per_second=4, transient=False)
    live.start()
    last = [0.0]

    def status(runner) -> None:
        now = time.monotonic()
        if now - last[0] >= 0.25:
            last[0] = now
            live.update(status_table(runner))

    return live, status


def _report(console, args: argparse.Namespace, mission, settings, result, wall: float) -> bool:
    """Print the flight against the ideal run (and the agents' outcomes); True when they
    agree and the flight completed."""
    from chua_mission.demo import compare

    rows = compare(result.flight, result.ideal, settings.period)
    console.print(comparison_table(rows, mission, result, settings))
    f = result.flight
    if f.get("impairment") is not None:
        console.print(impairment_line(f["impairment"]))
    console.print(f"wall time {wall:.1f} s for {f['duration_s']:.1f} s of mission time "
                  f"({f['clock']}); telemetry-to-setpoint latency p99 "
                  f"{_ms(f['latency_ms']['p99'])}; log: {result.log_dir}")
    ok = all(r[4] is not False for r in rows) and not f["failed_vehicles"] and f["complete"]
    if args.distributed:
        bad = {a: r.get("outcome", r.get("error")) for a, r in result.agents.items()
               if not r.get("complete") or r.get("exit_code", 0) != 0}
        console.print(f"{len(result.agents)} agent processes: "
                      + ("every one stopped by the ground station as planned" if not bad
                         else "; ".join(f"{a}: {why}" for a, why in sorted(bad.items())))
                      + f"; their logs: {result.log_dir}/agents/")
        ok = ok and not bad
    return ok


def impairment_line(imp: dict) -> str:
    """What the links' impairment did, in one line (from the summary's ``impairment``)."""
    parts = []
    for name, key in (("vehicle links", "vehicle_links"), ("swarm network", "swarm_network")):
        c = (imp.get(key) or {}).get("total")
        if c:
            parts.append(f"{name}: {c['offered']} datagrams, {c['lost']} lost, {c['cut']} "
                         f"cut, {c['duplicated']} duplicated, {c['delayed']} delayed, "
                         f"{c['reordered']} reordered")
    return f"links impaired ({imp['spec']['spec']}): " + "; ".join(parts)


def _ms(x) -> str:
    return "-" if x is None else f"{x:.2f} ms"


def _fmt(x) -> str:
    return num(x)


def comparison_table(rows, mission, result, settings):
    from rich.table import Table

    t = Table(title=f"demo: {mission.name}, trial {result.trial} (bearing "
              f"{result.init.bearing[0] * 57.29577951308232:.1f} deg): flight vs ideal "
              "simulation")
    t.add_column("metric")
    t.add_column("flight", justify="right")
    t.add_column("ideal", justify="right")
    t.add_column("flight - ideal", justify="right")
    t.add_column("agrees", justify="center")
    units = {"T_A": "s", "T_g": "s", "rate_min": "m/s", "rate_max": "m/s",
             "leader_err_entry": "m", "follower_peak": "m", "stop_transient": "m",
             "all_inside": "s", "left_after_inside": ""}
    for k, a, b, d, ok in rows:
        mark = "" if ok is None else ("[green]yes[/green]" if ok else "[red]NO[/red]")
        u = units.get(k, "")
        t.add_row(f"{k} ({u})" if u else k, _fmt(a), _fmt(b),
                  "-" if d is None else f"{d:.4g}", mark)
    return t


def status_table(runner):
    from rich.table import Table

    t = Table(title=f"{runner.phase}  t = {runner.t:6.2f} s   rate sdot = "
              f"{runner.rate_now:5.3f} m/s   progress {100 * runner.progress:5.1f} %")
    for col in ("agent", "sys", "mode", "error (m)", "speed (m/s)", "flags"):
        t.add_column(col, justify="right" if col not in ("agent", "mode", "flags") else "left")
    for aid, st in runner.status.items():
        tel = runner.links[aid].telemetry if aid in runner.links else None
        mode = "-"
        if tel is not None and tel.heartbeat is not None:
            from chua_mission.mavlink.flavour import PX4

            fl = runner.flavour.get(aid, PX4)
            mode = fl.mode_name(tel.custom_mode) + ("" if tel.armed else " disarmed")
        t.add_row(aid, str(st.system_id), mode, f"{st.error:.3f}", f"{st.speed:.2f}",
                  ",".join(sorted(st.flags)))
    return t
