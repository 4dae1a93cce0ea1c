"""``chua-mission fly``: fly a mission on the vehicles of a fleet file."""

from __future__ import annotations

import argparse
import asyncio
import math
import time

import numpy as np

from chua_mission.cli.impair import add_impair_argument, impair_spec
from chua_mission.cli.interrupt import interruptible
from chua_mission.cli.paths import check_input, check_output_dir
from chua_mission.cli.progress import qty, transit_bar
from chua_mission.cli.review import add_review_argument, after_flight
from chua_mission.errors import ConfigError, ProtocolError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "fly", help="fly a mission on MAVLink vehicles (PX4 offboard / ArduPilot GUIDED)",
        description="Connect to every vehicle of the fleet, upload the endpoints to the "
        "generating leader, take off, enter offboard, stream setpoints and the signed rate, "
        "stop at the goal, hold (or land) and leave a log directory.")
    p.add_argument("mission", help="mission file (TOML)")
    p.add_argument("--fleet", required=True, help="fleet file (TOML), one [[agent]] per vehicle")
    p.add_argument("--port-offset", type=int, default=None, metavar="N",
                   help="add N to every port of the fleet's connections (default the fleet's "
                   "[fleet] port_offset, 0)")
    p.add_argument("--log-dir", default=None, metavar="DIR",
                   help="log directory (default flight-logs/<mission>-<date>-<time>)")
    p.add_argument("--force", action="store_true",
                   help="fly even if `chua-mission check` fails (logged)")
    p.add_argument("--land", action="store_true", help="land after the transit (default hold)")
    p.add_argument("--keep-streams", action="store_true",
                   help="leave each vehicle's streams as they are (default, real time: turn "
                   "off those of 2 Hz or more on our link that the flight does not read, e.g. "
                   "PX4's 100 Hz ATTITUDE; keep them where another client shares the link)")
    p.add_argument("--airborne", action="store_true",
                   help="the vehicles are already airborne at the mission altitude: no takeoff")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="control rate (default [flight] rate_hz, 50 Hz)")
    p.add_argument("--lockstep", action="store_true",
                   help="the vehicles are lockstep emulators (`chua-mission emulate "
                   "--lockstep`): the control loop runs on their simulated time")
    p.add_argument("--clock", choices=("wall", "vehicle"), default=None,
                   help="what the mission time, the control period and every timeout run on "
                   "in real time: wall (default) or vehicle (the vehicles' time_boot_ms: "
                   "simulators slower or faster than real time; default when the fleet "
                   "file's [fleet] speed is not 1)")
    p.add_argument("--bearing", type=float, default=None, metavar="DEG",
                   help="route bearing b (p_s = goal + D (cos b, sin b)) when the mission has "
                   "no [world] deploy point")
    p.add_argument("--seed", type=int, default=1, metavar="N",
                   help="take xi(0) from trial N of the mission's recipe when the mission has "
                   "no [initial] xi0 (default 1)")
    p.add_argument("--start", choices=("acquire", "perturbed"), default=None,
                   help="acquire: fly every vehicle to its station first (default for fly, "
                   "unless the mission's [flight] start says otherwise); perturbed: start the "
                   "transit from wherever the vehicles are (the paper's perturbed start)")
    add_key_arguments(p, required=False)
    p.add_argument("--distributed", action="store_true",
                   help="the agents fly the transit: one `chua-mission agent` per vehicle on "
                   "the fleet's [swarm] network (needs --key or --key-file, the agents' key); "
                   "this process uploads, checks, takes off, starts and watches")
    add_impair_argument(p, "; real time: every vehicle link and the swarm network on the "
                        "wall clock; --lockstep: leader 1's rate in mission time (impair the "
                        "vehicle links on the emulator's side: emulate --lockstep --impair; "
                        "--distributed: the agents' own --impair)")
    add_review_argument(p)
    p.set_defaults(func=run)


def add_key_arguments(p: argparse.ArgumentParser, required: bool) -> None:
    p.add_argument("--key", default=None, metavar="HEX",
                   help="64-hex-digit mission signing key for the swarm network's messages "
                   + ("(this or --key-file is required)" if required else
                      "(default: a fresh random key for this flight)")
                   + "; never written to the log")
    p.add_argument("--key-file", default=None, metavar="FILE",
                   help="read the key (64 hex digits) from FILE instead")


def parse_key(args: argparse.Namespace, required: bool) -> bytes | None:
    """The 32-byte mission key from --key or --key-file (None when neither is given)."""
    if args.key is not None and args.key_file is not None:
        raise ConfigError("--key-file", args.key_file, "give --key or --key-file, not both")
    text, field = args.key, "--key"
    if args.key_file is not None:
        check_input(args.key_file, "--key-file")
        import os
        import sys

        mode = os.stat(args.key_file).st_mode & 0o777
        if mode & 0o077:
            print(f"chua-mission: warning: --key-file {args.key_file} is readable by others "
                  f"(mode {mode:03o}): anyone who reads it can sign swarm messages; "
                  "chmod 600 it", file=sys.stderr)
        with open(args.key_file, encoding="utf-8", errors="replace") as fh:
            text, field = fh.read().strip(), "--key-file"
    if text is None:
        if required:
            raise ConfigError("--key", None, "a distributed flight needs the swarm's shared "
                              "key: give --key HEX or --key-file FILE (the same on every "
                              "agent and the ground station)")
        return None
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise ConfigError(field, "<hidden>", "must be 64 hexadecimal digits (32 bytes)")
    return key


def endpoints(mission, world, bearing_deg: float | None) -> tuple[np.ndarray, np.ndarray]:
    """(p_s, p_goal) in the mission plane from [world] deploy, --bearing or [initial]."""
    goal = mission.goal_array
    if world.deploy_latlon is not None:
        return world.latlon_to_plane(*world.deploy_latlon), goal
    if bearing_deg is not None:
        b = math.radians(bearing_deg)
    elif mission.initial is not None:
        b = mission.initial.bearing
    else:
        raise ConfigError("--bearing", None, "the mission has no [world] deploy point and no "
                          "[initial] bearing_deg: give the route bearing in degrees")
    return goal + mission.D * np.array([math.cos(b), math.sin(b)]), goal


def initial_xi0(mission, seed: int) -> np.ndarray:
    """xi(0): the mission's [initial] xi0, else trial ``seed`` of its recipe."""
    if mission.initial is not None:
        return np.array(mission.initial.xi0)
    from chua_mission.demo import trial_state

    return trial_state(mission, seed).xi0[0]


def summary_line(summary: dict) -> str:
    """``T_A = 42.44 s, T_g = 63.50 s, follower peak = 0.1053 m, all inside at 47.70 s``."""
    m = summary.get("metrics", {})
    return (f"T_A = {qty(m.get('T_A'), 's')}, T_g = {qty(m.get('T_g'), 's')}, follower peak = "
            f"{qty(m.get('follower_peak'), 'm')}, all inside at {qty(m.get('all_inside'), 's')}")


def flight_clock(args: argparse.Namespace, fleet) -> str:
    """The flight's clock: --clock, else the fleet file's; checked against the fleet's speed,
    --lockstep and --distributed (ConfigError naming the option)."""
    clock = args.clock or fleet.clock
    src = "--clock" if args.clock else f"{fleet.source}: fleet.clock"
    if clock == "wall" and fleet.speed != 1.0:
        raise ConfigError("--clock", clock, f"the fleet runs at speed {fleet.speed:g} "
                          f"({fleet.source}: fleet.speed): only the vehicle clock flies it")
    if clock == "vehicle" and args.lockstep:
        raise ConfigError(src, clock, "--lockstep already flies on the vehicles' time (one "
                          "period per setpoint): give one of them")
    if clock == "vehicle" and args.distributed:
        raise ConfigError(src, clock, "the agents of a distributed flight run on the wall "
                          "clock: fly the vehicle clock centralised (without --distributed)")
    return clock


def clock_line(summary: dict) -> str:
    """``clock: vehicle, 0.300 vehicle s per wall s (fleet speed 0.3)``."""
    f = summary.get("realtime_factor")
    speed = summary.get("speed", 1.0)
    return (f"clock: {summary.get('clock')}"
            + (f", {f:.3f} vehicle s per wall s" if f is not None else "")
            + (f" (fleet speed {speed:g})" if speed != 1.0 else ""))


def run(args: argparse.Namespace) -> int:
    from rich.console import Console

    from chua_mission.fleet import load_fleet
    from chua_mission.flight.ground.runner import FlightRefused, Runner, new_key
    from chua_mission.flight.log import FlightLog
    from chua_mission.flight.settings import load_flight_settings, load_world
    from chua_mission.mission import load_mission

    if args.rate is not None and not args.rate > 0:
        raise ConfigError("--rate", args.rate, "must be > 0 Hz")
    if args.seed < 1:
        raise ConfigError("--seed", args.seed, "must be a trial number >= 1")
    key = parse_key(args, required=args.distributed) or new_key()
    impair = impair_spec(args)
    check_input(args.mission, "mission")
    check_input(args.fleet, "--fleet")
    check_output_dir(args.log_dir, "--log-dir")
    if args.port_offset is not None and not -65535 <= args.port_offset <= 65535:
        raise ConfigError("--port-offset", args.port_offset, "must be in -65535..65535")
    mission = load_mission(args.mission)
    fleet = load_fleet(args.fleet, args.port_offset)
    fleet.check_matches(mission.n_clusters, mission.n_followers)
    clock = flight_clock(args, fleet)
    impair = impair or fleet.impair  # --impair replaces the fleet file's
    world = load_world(mission)
    start = args.start
    if start is None and "start" not in mission.extensions.get("flight", {}):
        start = "acquire"  # real vehicles are not where the paper's perturbed start puts them
    settings = load_flight_settings(mission, rate_hz=args.rate, start=start)
    p_s, p_goal = endpoints(mission, world, args.bearing)
    xi0 = initial_xi0(mission, args.seed)
    log_dir = args.log_dir or f"flight-logs/{mission.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    log = FlightLog(log_dir, args.mission, args.fleet)
    console = Console()
    horizon = settings.max_time_s or mission.T
    bar, status = transit_bar(console, horizon, "transit (lockstep)" if args.lockstep
                              else "transit")
    runner = Runner(mission, fleet, world, settings, log, p_s=p_s, p_goal=p_goal, key=key,
                    lockstep=args.lockstep, airborne=args.airborne, land=args.land,
                    force=args.force, print_fn=print, status=status,
                    distributed=args.distributed, keep_streams=args.keep_streams,
                    clock=clock,
                    impair=impair, impair_links=impair is not None and not args.lockstep)
    try:
        result = asyncio.run(interruptible(runner.run(xi0), lambda: runner.stopping))
    except (FlightRefused, ProtocolError) as exc:  # a failed flight (exit 1), not bad input
        bar.stop()
        what = "refused" if isinstance(exc, FlightRefused) else "failed"
        print(f"chua-mission fly: {what}: {exc} (log: {log_dir})")
        after_flight(log_dir, args.review)
        return 1
    finally:
        bar.stop()
    _print_outcome(result, log_dir)
    after_flight(log_dir, args.review)
    return 0 if result.ok else 1


def _print_outcome(result, log_dir: str) -> None:
    """The summary line, the clock, what degraded, and whether the flight completed."""
    print(summary_line(result.summary) + f"; log: {log_dir}")
    print(clock_line(result.summary))
    for why in result.summary.get("degraded", []):
        print(f"  degraded: {why}")
    if not result.ok:
        print("chua-mission fly: the flight did not complete as planned (exit 1)")
