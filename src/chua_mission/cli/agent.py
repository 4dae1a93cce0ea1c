"""``chua-mission agent``: one agent of a distributed flight, on its vehicle's companion."""

from __future__ import annotations

import argparse
import asyncio
import math
import time
from pathlib import Path

from chua_mission.cli.fly import add_key_arguments, initial_xi0, parse_key
from chua_mission.cli.impair import add_impair_argument, impair_spec
from chua_mission.cli.interrupt import interruptible
from chua_mission.cli.paths import check_input, check_output_dir
from chua_mission.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "agent", help="fly one agent of a distributed flight beside its autopilot",
        description="Run one agent of the swarm on its vehicle's companion computer: connect "
        "to the autopilot (the fleet's companion connection), wait for the ground station's "
        "START (`chua-mission fly --distributed`), then compute this agent's law at the "
        "control rate from its own telemetry and its neighbours' signed CHUA_STATE on the "
        "swarm network, and stream the setpoints. Exit 0 when the ground station stopped "
        "the transit (or the horizon was reached) as planned, 1 when the agent held or the "
        "flight was refused.")
    p.add_argument("mission", help="mission file (TOML), the same as the ground station's")
    p.add_argument("--fleet", required=True, help="fleet file (TOML) with a [swarm] table")
    p.add_argument("--agent", required=True, metavar="ID",
                   help="the agent this process flies: L1 (the generating leader), L2 .., "
                   "F1.1 ..")
    p.add_argument("--connection", default=None, metavar="CONN",
                   help="link to the own autopilot (default: the fleet's companion, else "
                   "connection)")
    p.add_argument("--port-offset", type=int, default=None, metavar="N",
                   help="add N to every port of the fleet (as fly --port-offset)")
    add_key_arguments(p, required=True)
    p.add_argument("--lockstep", action="store_true",
                   help="the vehicles are lockstep emulators (as fly --lockstep)")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="control rate (default [flight] rate_hz; must match the ground "
                   "station's)")
    p.add_argument("--seed", type=int, default=1, metavar="N",
                   help="xi(0) from trial N when the mission has no [initial] xi0 (as fly)")
    p.add_argument("--start-timeout", type=float, default=300.0, metavar="S",
                   help="give up when no START arrives within S seconds (default 300)")
    p.add_argument("--log-dir", default=None, metavar="DIR",
                   help="log directory (default flight-logs/<mission>-<agent>-<date>-<time>)")
    p.add_argument("--keep-streams", action="store_true",
                   help="leave the autopilot's streams on this link as they are (default: "
                   "turn off those of 2 Hz or more that the agent does not read, e.g. PX4's "
                   "50 Hz ATTITUDE on a companion link; keep them where a ground station "
                   "shares this link through a router)")
    p.add_argument("--clock-skew", type=float, default=0.0, metavar="S",
                   help="read this computer's clock S seconds off (|S| <= 10), to try the "
                   "time sync with the ground station on one computer (default 0)")
    p.add_argument("--clock-tolerance", type=float, default=None, metavar="MS",
                   help="real time: accept the ground station's START when this computer's "
                   "clock offset to it is known to within MS ms (default: half a control "
                   "period, 10 ms at 50 Hz; over a radio whose delay each way is longer, "
                   "TIMESYNC's round trip never gets that short)")
    add_impair_argument(p, "; real time: its vehicle link (UDP) and what it sends on the "
                        "swarm network, on the wall clock; --lockstep: what it receives from "
                        "the other agents, in mission time")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from chua_mission.fleet import load_fleet
    from chua_mission.flight.log import FlightLog
    from chua_mission.flight.onboard.agent import OnboardAgent
    from chua_mission.flight.settings import load_flight_settings, load_world
    from chua_mission.flight.vehicle.connection import FlightRefused
    from chua_mission.mission import load_mission

    _check_numbers(args)
    key = parse_key(args, required=True)
    impair = impair_spec(args)
    check_input(args.mission, "mission")
    check_input(args.fleet, "--fleet")
    check_output_dir(args.log_dir, "--log-dir")
    mission = load_mission(args.mission)
    fleet = load_fleet(args.fleet, args.port_offset)
    fleet.check_matches(mission.n_clusters, mission.n_followers)
    impair = impair or fleet.impair  # --impair replaces the fleet file's
    fleet = _agent_link(args, fleet)
    world = load_world(mission)
    settings = load_flight_settings(mission, rate_hz=args.rate)
    # xi(0) is leader 1's alone (the oscillator's initial state); the others never draw it
    xi0 = initial_xi0(mission, args.seed) if fleet.by_id()[args.agent].role == \
        "generating-leader" else None
    log_dir = args.log_dir or (f"flight-logs/{mission.name}-{args.agent}-"
                               f"{time.strftime('%Y%m%d-%H%M%S')}")
    log = FlightLog(log_dir, args.mission, args.fleet)
    agent = OnboardAgent(mission, fleet, world, settings, log, args.agent, key=key, xi0=xi0,
                         lockstep=args.lockstep,
                         start_timeout_s=args.start_timeout, clock_skew_s=args.clock_skew,
                         keep_streams=args.keep_streams, impair=impair,
                         clock_tolerance_s=None if args.clock_tolerance is None
                         else args.clock_tolerance / 1e3,
                         print_fn=lambda s: print(s, flush=True))
    try:
        summ = asyncio.run(interruptible(agent.run(), lambda: agent.stopping))
    except FlightRefused as exc:
        print(f"chua-mission agent {args.agent}: refused: {exc} (log: {log_dir})")
        return 1
    print(f"{args.agent}: {summ['outcome']}; {summ['counters']['periods']} periods, "
          f"{summ['cpu_s_per_period'] * 1e3:.3f} ms CPU per period "
          f"({100 * (summ['cpu_share'] or 0):.1f} % of a core); log: {log_dir}")
    for why in summ["degraded"]:
        print(f"  degraded: {why}")
    return 0 if summ["complete"] else 1


def _check_numbers(args: argparse.Namespace) -> None:
    if args.rate is not None and not args.rate > 0:
        raise ConfigError("--rate", args.rate, "must be > 0 Hz")
    if not args.start_timeout > 0:
        raise ConfigError("--start-timeout", args.start_timeout, "must be > 0 s")
    if not (math.isfinite(args.clock_skew) and abs(args.clock_skew) <= 10.0):
        raise ConfigError("--clock-skew", args.clock_skew, "must be a number of seconds "
                          "within +-10")
    if args.clock_tolerance is not None and not 0 < args.clock_tolerance <= 1000.0:
        raise ConfigError("--clock-tolerance", args.clock_tolerance, "must be a number of "
                          "milliseconds in (0, 1000]")
    if args.seed < 1:
        raise ConfigError("--seed", args.seed, "must be a trial number >= 1")


def _agent_link(args: argparse.Namespace, fleet):
    """The fleet with ``--agent``'s own link to its autopilot (``--connection`` replaces the
    fleet file's companion); a serial link's device must exist."""
    from dataclasses import replace

    from chua_mission.fleet import validate_connection

    if args.agent not in fleet.by_id():
        raise ConfigError("--agent", args.agent, "not an agent of the fleet (" + ", ".join(
            a.agent_id for a in fleet.agents) + ")")
    if args.connection is not None:
        try:
            validate_connection(args.connection)
        except ValueError as exc:
            raise ConfigError("--connection", args.connection, str(exc)) from None
        fleet = replace(fleet, agents=tuple(replace(a, companion=args.connection)
                                            if a.agent_id == args.agent else a
                                            for a in fleet.agents))
    conn = fleet.by_id()[args.agent].agent_connection
    if conn.startswith("serial:"):
        from chua_mission.mavlink.endpoint import parse_endpoint

        field = "--connection" if args.connection else f"agent {args.agent}: companion"
        ep = parse_endpoint(conn, field)  # DEVICE:BAUD, a known baud rate
        if not Path(str(ep.device)).exists():
            raise ConfigError(field, conn, f"serial device {ep.device} does not exist")
    return fleet
