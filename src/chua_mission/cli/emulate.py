"""``chua-mission emulate``: start N emulated MAVLink vehicles and serve until Ctrl-C."""

from __future__ import annotations

import argparse
import asyncio
import json
import signal
import sys
from dataclasses import replace
from typing import Any

from chua_mission.cli.impair import add_impair_argument, impair_spec
from chua_mission.cli.paths import check_input, check_profile
from chua_mission.emulator.clock import SPEED_RANGE
from chua_mission.emulator.config import (
    DEFAULT_BASE_PORT,
    DEFAULT_STREAM_RATES_HZ,
    VehicleConfig,
    parse_fault,
    parse_faults,
    parse_signing_key,
)
from chua_mission.emulator.fleet import Fleet
from chua_mission.emulator.fleet_file import read_fleet_file
from chua_mission.errors import ConfigError
from chua_mission.mavlink.flavour import FLAVOURS
from chua_mission.model.wind import parse_wind
from chua_mission.profiles import resolve_profile

HELP_FAULTS = (
    "inject a fault (repeatable): [SYSID[,SYSID..]:]KIND=VALUE, into the listed vehicles or "
    "every vehicle; a fleet file can also give each vehicle its faults. KIND=VALUE: "
    "mission=no-response|first-response-dropped|wrong-sequence|error-ack|missing-final-ack|"
    "duplicate-request|stall-once, "
    "command=no-ack|fail-once|in-progress|denied-once[@CMD,...], in-progress=SECONDS, "
    "loss=PERCENT, "
    "latency=MS, outage=START_S:END_S (vehicle time), fpe=trap|off (ArduPilot: SITL's "
    "floating-point traps, a NaN in a compared command param kills the vehicle)")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "emulate", help="start N emulated MAVLink vehicles (PX4 or ArduPilot flavour)",
        description="Start emulated double-integrator vehicles that MAVLink clients "
                    "(MAVSDK, MAVProxy, QGroundControl, pymavlink) can connect to and fly. "
                    "With --count N, vehicle k = 1..N has system id k and listens on UDP "
                    "BASE_PORT+k-1. With --fleet FILE (the file `fly --fleet` reads), exactly "
                    "the vehicles it names start, each where its connection says: "
                    "udpout:H:P -> the vehicle listens on H:P; udpin:H:P -> the vehicle sends "
                    "to P. Each answers whoever talks to it. Prints one line per vehicle, "
                    "runs until Ctrl-C.")
    p.add_argument("--count", type=int, default=None,
                   help="number of vehicles (default 1, or the fleet file's)")
    p.add_argument("--fleet", metavar="FILE",
                   help="fleet file ([[agent]] per vehicle, as for `fly --fleet`; optional "
                   "[agent.emulator] keys: initial position, faults, noise, ...)")
    p.add_argument("--port-offset", type=int, default=None, metavar="N",
                   help="add N to every port of the fleet file (default its [fleet] "
                   "port_offset, 0)")
    p.add_argument("--base-port", type=int, default=None,
                   help=f"UDP port of vehicle 1 with --count (default {DEFAULT_BASE_PORT}); "
                   "0 = OS-chosen")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default loopback; a fleet's udpout "
                   "connections name their own)")
    p.add_argument("--client-port", type=int, default=None,
                   help="also push to 127.0.0.1:CLIENT_PORT+i, like PX4 SITL's 14540+i")
    p.add_argument("--shared-client-port", action="store_true",
                   help="push every vehicle to CLIENT_PORT itself (one client sees all)")
    p.add_argument("--lockstep", action="store_true",
                   help="lockstep clock: a vehicle advances one period per setpoint received")
    p.add_argument("--speed", type=float, default=None, metavar="S",
                   help="real time only: vehicle time (time_boot_ms, physics, streams) "
                   "advances S seconds per wall second, like a simulator run slower or "
                   "faster than real time (default the fleet file's [fleet] speed, else 1); "
                   "fly it with --clock vehicle")
    p.add_argument("--profile", help="vehicle profile TOML (default vehicles/px4-multicopter)")
    p.add_argument("--flavour", choices=tuple(FLAVOURS), default=None,
                   help="autopilot flavour (default: the profile's)")
    p.add_argument("--period", type=float, default=None, help="control period, s (0.02)")
    p.add_argument("--fault", action="append", default=[], metavar="KIND=VALUE",
                   help=HELP_FAULTS)
    p.add_argument("--stream", action="append", default=[], metavar="MESSAGE=HZ",
                   help="initial stream rate, e.g. LOCAL_POSITION_NED=50 (repeatable; 0 = off; "
                        "clients can change it with MAV_CMD_SET_MESSAGE_INTERVAL)")
    add_impair_argument(p, "; each vehicle's link, both ways in real time, the uplink in "
                        "lockstep (in vehicle time)")
    p.add_argument("--signing-key", help="MAVLink 2 signing key, 64 hex digits")
    p.add_argument("--wind", metavar="SPEED,FROM_DEG[,TURB[,SEED]]", default=None,
                   help="fly in wind: mean speed m/s, direction it comes from (degrees from "
                   "north), turbulence intensity m/s (Dryden length scale, seeded); it pushes "
                   "each vehicle through its profile's [emulator] air_drag_per_m")
    p.set_defaults(func=run)


def build_configs(args: argparse.Namespace) -> list[VehicleConfig]:
    """The vehicle configurations the arguments describe (ConfigError on bad input)."""
    base_port = _check_ports_and_clock(args)
    common = _common_settings(args)
    rates = _stream_rates(args.stream)
    per_vehicle: dict[int | None, list[str]] = {}
    for text in args.fault:
        ids, spec = _fault_target(text)
        for sid in ids:
            per_vehicle.setdefault(sid, []).append(spec)
    configs, bound = _base_configs(args)
    out = []
    for i, cfg in enumerate(configs):
        kw = dict(common)
        mine = per_vehicle.get(None, []) + per_vehicle.get(cfg.system_id, [])
        if mine:  # added to what a fleet file gives the vehicle
            faults = cfg.faults
            for text in mine:
                faults = parse_fault(text, faults)
            kw["faults"] = faults
        if not bound:
            port = base_port + i if base_port else 0
            if port > 65535:
                raise ConfigError("--base-port", base_port,
                                  f"vehicle {i + 1} would need port {port} > 65535")
            kw["port"] = cfg.port or port
            kw["host"] = args.host
        if rates:
            kw["stream_rates_hz"] = {**cfg.stream_rates_hz, **rates}
        if args.client_port is not None:
            cp = args.client_port if args.shared_client_port else args.client_port + i
            kw["push_to"] = (("127.0.0.1", cp),)
        out.append(replace(cfg, **kw))
    return out


def _check_ports_and_clock(args: argparse.Namespace) -> int:
    """Check the count, ports, period and speed; set ``args.clock_speed``; return the base
    port."""
    if args.count is not None and not 1 <= args.count <= 250:
        raise ConfigError("--count", args.count, "must be in 1..250")
    base_port = DEFAULT_BASE_PORT if args.base_port is None else args.base_port
    if not 0 <= base_port <= 65535:
        raise ConfigError("--base-port", base_port, "must be in 0..65535")
    if args.port_offset is not None and not args.fleet:
        raise ConfigError("--port-offset", args.port_offset, "needs --fleet (with --count, "
                          "use --base-port)")
    if args.client_port is not None and not 1 <= args.client_port <= 65535:
        raise ConfigError("--client-port", args.client_port, "must be in 1..65535")
    if args.shared_client_port and args.client_port is None:
        raise ConfigError("--shared-client-port", True, "needs --client-port")
    if args.period is not None and not args.period > 0:
        raise ConfigError("--period", args.period, "must be > 0 s")
    args.clock_speed = 1.0
    if args.speed is not None:
        lo, hi = SPEED_RANGE
        if not lo <= args.speed <= hi:
            raise ConfigError("--speed", args.speed, f"must be in {lo:g}..{hi:g} vehicle "
                              "seconds per wall second")
        if args.lockstep:
            raise ConfigError("--speed", args.speed, "a lockstep vehicle advances one "
                              "period per setpoint, at no wall-clock speed: give --speed or "
                              "--lockstep")
        args.clock_speed = args.speed
    return base_port


def _common_settings(args: argparse.Namespace) -> dict:
    """What every vehicle gets: profile, flavour, period, signing key, wind."""
    common: dict = {}
    if args.profile:
        check_profile(args.profile, "--profile")
        common["profile"] = resolve_profile(args.profile, field="--profile")
    if args.flavour:
        common["flavour"] = args.flavour
    if args.period is not None:
        common["period_s"] = args.period
    if args.signing_key:
        common["signing_key"] = parse_signing_key(args.signing_key)
    if args.wind is not None:
        common["wind"] = parse_wind(args.wind)
    return common


def _stream_rates(streams: list[str]) -> dict[str, float]:
    """``--stream MESSAGE=HZ`` -> {MESSAGE: HZ}."""
    rates = {}
    for text in streams:
        name, sep, hz = text.partition("=")
        if not sep or name not in DEFAULT_STREAM_RATES_HZ:
            raise ConfigError("--stream", text, "must be MESSAGE=HZ with MESSAGE one of "
                              + ", ".join(DEFAULT_STREAM_RATES_HZ))
        try:
            rates[name] = float(hz)
        except ValueError:
            raise ConfigError("--stream", text, "HZ must be a number") from None
        if not 0 <= rates[name] < 1e4:
            raise ConfigError("--stream", text, "HZ must be in [0, 10000)")
    return rates


def _base_configs(args: argparse.Namespace) -> tuple[list[VehicleConfig], bool]:
    """(the fleet file's vehicles, or ``--count`` default ones; whether their connections set
    the ports); sets ``args.labels`` (and ``args.clock_speed`` from the fleet file)."""
    args.labels = ()
    if not args.fleet:
        return [VehicleConfig(system_id=i + 1, seed=i) for i in range(args.count or 1)], False
    ff = read_fleet_file(check_input(args.fleet, "--fleet"), args.port_offset, args.host)
    if ff.warning:
        print(f"chua-mission emulate: warning: {args.fleet}: {ff.warning}",
              file=sys.stderr)
    configs, bound, args.labels = list(ff.configs), ff.bound, ff.labels
    if args.speed is None and not args.lockstep:
        args.clock_speed = ff.speed
    if args.count is not None and args.count != len(configs):
        raise ConfigError("--count", args.count,
                          f"the fleet file {args.fleet} has {len(configs)} vehicles")
    if bound and args.base_port is not None:
        raise ConfigError("--base-port", args.base_port, "the fleet file's connections "
                          "set the ports: move them with --port-offset")
    if bound and args.client_port is not None:
        raise ConfigError("--client-port", args.client_port, "the fleet file's udpin "
                          "connections set where each vehicle sends")
    return configs, bound


def _fault_target(text: str) -> tuple[list[int | None], str]:
    """``"2,3:loss=10"`` -> ([2, 3], "loss=10"); ``"loss=10"`` -> ([None], "loss=10")."""
    head, sep, rest = text.partition(":")
    if sep and "=" not in head:
        try:
            ids = [int(x) for x in head.split(",")]
        except ValueError:
            raise ConfigError("--fault", text, "must be [SYSID[,SYSID..]:]KIND=VALUE") from None
        if not all(1 <= i <= 255 for i in ids):
            raise ConfigError("--fault", text, "system ids must be in 1..255")
        parse_faults([rest])  # validate now, naming the whole argument on error
        return list(ids), rest
    parse_faults([text])
    return [None], text


async def serve(configs: list[VehicleConfig], lockstep: bool,
                labels: tuple[str, ...] = (), speed: float = 1.0,
                impair: Any = None) -> int:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        fleet = Fleet(configs, clock="lockstep" if lockstep else "realtime", speed=speed,
                      impair=impair,  # labels: the fleet file's agents, when one is read
                      agents={c.system_id: a for c, a in zip(configs, labels, strict=False)})
        try:
            await fleet.start()
        except OSError as exc:
            ports = ", ".join(f"{c.host}:{c.port}" for c in configs if c.port)
            print(f"chua-mission emulate: error: cannot listen ({exc.strerror or exc})"
                  + (f" on one of {ports}: move the fleet with --port-offset N or "
                     "--base-port P" if ports else ""), file=sys.stderr)
            return 2
        try:
            clock = "lockstep" if lockstep else (
                "real time" if speed == 1.0 else f"real time x{speed:g}")
            for k, v in enumerate(fleet.vehicles):
                core = v.vehicle
                push = "".join(f" push {h}:{p}" for h, p in v.push_to)
                agent = f" agent {labels[k]}" if k < len(labels) else ""
                print(f"vehicle {k + 1}: sysid {v.system_id} {v.connection_string} "
                      f"({core.flavour}, {core.profile.name}, {clock}{push}){agent}",
                      flush=True)
            if impair is not None:
                print(f"links impaired: {impair}", flush=True)
            print(f"emulating {len(fleet)} vehicle(s); Ctrl-C to stop", flush=True)
            await stop.wait()
        finally:
            await fleet.stop()
            if impair is not None:
                print(f"impairment: {json.dumps(fleet.impair_counts()['total'])}", flush=True)
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    print("stopped", flush=True)
    return 0


def run(args: argparse.Namespace) -> int:
    impair = impair_spec(args)
    configs = build_configs(args)
    return asyncio.run(serve(configs, args.lockstep, args.labels, args.clock_speed, impair))
