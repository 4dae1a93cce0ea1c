"""``chua-mission sitl``: start, prepare and stop a fleet of SITL autopilots for a mission."""

from __future__ import annotations

import argparse
import asyncio
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sitl", help="start/stop PX4 SIH or ArduCopter SITL instances for a mission (your "
        "own binaries) and write the fleet file `fly` needs",
        description="Start one SITL autopilot per agent of MISSION on 127.0.0.1, make them "
        "flyable without RC, wait until each reports its position, and write the fleet file; "
        "then `chua-mission fly MISSION --fleet FLEET`. `stop` ends what `start` started.")
    ss = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    st = ss.add_parser("start", help="start a fleet for MISSION")
    _start_arguments(st)
    sp = ss.add_parser("stop", help="stop the fleet recorded in the run directory")
    sp.add_argument("--run-dir", metavar="DIR", default="sitl-run",
                    help="the run directory `sitl start` recorded the instances in "
                    "(default ./sitl-run)")
    sa = ss.add_parser("status", help="list the recorded instances")
    sa.add_argument("--run-dir", metavar="DIR", default="sitl-run",
                    help="the run directory `sitl start` recorded the instances in "
                    "(default ./sitl-run)")
    p.set_defaults(func=run)


def _start_arguments(st: argparse.ArgumentParser) -> None:
    st.add_argument("mission", help="mission file (TOML): one instance per agent")
    st.add_argument("--autopilot", choices=("px4", "ardupilot", "mixed"), default="px4",
                    help="px4 (PX4 SIH), ardupilot (ArduCopter SITL) or mixed (PX4 and "
                    "ArduCopter alternating, leaders first); default px4")
    st.add_argument("--px4", metavar="PATH", help="the PX4 SITL binary (build/px4_sitl_default"
                    "/bin/px4); its ROMFS is ../etc beside it unless --px4-rootfs")
    st.add_argument("--px4-rootfs", metavar="DIR", help="PX4's ROMFS folder (etc)")
    st.add_argument("--arducopter", metavar="PATH", help="the ArduCopter SITL binary "
                    "(build/sitl/bin/arducopter)")
    st.add_argument("--ardupilot-defaults", metavar="FILE", action="append",
                    help="ArduCopter defaults file(s) (repeatable; default copter.parm beside "
                    "the binary)")
    st.add_argument("--ardupilot-link", choices=("tcp", "udp"), default="tcp",
                    help="how ArduCopter's SERIAL0 (fly) and SERIAL1 (agent) reach us: tcp "
                    "(its TCP servers 5760+10*I, 5762+10*I) or udp (it sends to the same "
                    "port numbers on UDP, which we bind: the links --impair and the UDP "
                    "decoder serve); default tcp")
    st.add_argument("--fleet-out", metavar="FILE", required=True,
                    help="where to write the fleet file of the started instances")
    st.add_argument("--run-dir", metavar="DIR", default="sitl-run",
                    help="instance folders, logs and recorded PIDs (default ./sitl-run)")
    st.add_argument("--px4-profile", default="px4-sih",
                    help="vehicle profile for PX4 agents (default px4-sih, identified on PX4 SIH)")
    st.add_argument("--ardupilot-profile", default="arducopter-sitl",
                    help="vehicle profile for ArduCopter agents (default arducopter-sitl, "
                    "identified on ArduCopter SITL)")
    st.add_argument("--fresh", action="store_true",
                    help="forget saved parameters/eeprom of earlier runs in the run directory")
    st.add_argument("--distributed", action="store_true",
                    help="write the fleet for distributed flights (fly --distributed and one "
                    "agent per vehicle): PX4's onboard-mode instance (udpin 14540+I) to the "
                    "agents, its GCS-link instance (udpout 18570+I) to the ground station; "
                    "default: fly on the onboard-mode instance, agents on the GCS link")
    st.add_argument("--wind", metavar="SPEED,FROM_DEG[,TURB]", default=None,
                    help="ArduCopter flies in this wind (m/s, degrees it comes from, m/s of "
                    "turbulence: SIM_WIND_SPD, SIM_WIND_DIR, SIM_WIND_TURB); default the "
                    "mission's [wind]; PX4 SIH has no wind in this build (refused)")
    st.add_argument("--speed", type=float, default=None, metavar="S",
                    help="run every instance S simulated seconds per wall second (ArduCopter "
                    "--speedup, PX4 PX4_SIM_SPEED_FACTOR), e.g. 0.5 when the machine cannot "
                    "hold the fleet in real time; written into the fleet file, so `fly` "
                    "flies on the vehicles' clock. Default: measured once the instances are "
                    "ready (their CPU and clocks against the cores, with a share left for "
                    "the runner): 1 (real time) when the machine holds it")
    st.add_argument("--no-wait", action="store_true",
                    help="do not wait for the instances to be ready (ArduCopter ~41 s)")


def run(args: argparse.Namespace) -> int:
    from chua_mission import sitl

    if args.action == "stop":
        n = sitl.stop(args.run_dir)
        print(f"stopped {n} SITL instance(s) recorded in {args.run_dir}")
        return 0
    if args.action == "status":
        rows = sitl.recorded(args.run_dir)
        if not rows:
            print(f"no SITL instances recorded in {args.run_dir}")
        alive = set(sitl.running(args.run_dir))
        for pid, kind, i, sid in rows:
            print(f"{kind} instance {i} pid {pid} system {sid}: "
                  f"{'running' if pid in alive else 'dead'}")
        return 0
    return _start(args)


def _start(args: argparse.Namespace) -> int:
    """``sitl start``: start the instances, write the fleet file, wait until they are ready
    (and measure their speed); 1 when they do not become ready."""
    from chua_mission import sitl
    from chua_mission.mission import load_mission

    mission = load_mission(args.mission)
    agents = sitl.mission_agents(mission)
    out, profiles, tuning, kinds, wind, speed = _start_plan(args, mission, len(agents))
    insts = sitl.start(kinds, args.run_dir, px4=args.px4, px4_rootfs=args.px4_rootfs,
                       arducopter=args.arducopter, ardupilot_defaults=args.ardupilot_defaults,
                       fresh=args.fresh, wind=wind, speed=speed,
                       ardupilot_link=args.ardupilot_link)
    if not wind.calm:
        print(f"ArduCopter flies in the wind: {wind.describe()} (SIM_WIND_* in "
              f"{Path(args.run_dir) / 'wind.parm'})")
    _print_instances(insts)

    def write_fleet(insts, speed: float) -> None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(sitl.fleet_toml(f"sitl-{mission.name}", agents, insts, profiles,
                                       distributed=args.distributed, speed=speed))

    write_fleet(insts, speed)
    print(f"fleet file: {out}")
    if not args.no_wait:
        print("waiting for every instance to report its position "
              "(ArduCopter boots on its first connection, ~41 s) ...")
        try:
            asyncio.run(sitl.prepare(insts, say=print, tuning=tuning, speed=speed))
            if args.speed is None:
                chosen = _choose_speed(insts, len(agents), args.distributed, speed)
                if chosen != speed:
                    insts = _set_speed(insts, chosen, kinds, args, wind, tuning)
                    write_fleet(insts, chosen)
                    print(f"fleet file: {out} (speed = {chosen:g})")
        except sitl.NotReady as exc:  # the fleet failed, not the input: exit 1
            sitl.stop(args.run_dir)
            print(f"chua-mission sitl start: the instances did not become ready, stopped "
                  f"them: {exc}", file=sys.stderr)
            return 1
        except BaseException:
            sitl.stop(args.run_dir)
            raise
    elif args.speed is None:
        print("--no-wait: the speed is not measured; the instances run in real time")
    print(f"ready: chua-mission fly {args.mission} --fleet {out}"
          f"{' --distributed (and one agent per vehicle)' if args.distributed else ''}   "
          f"(stop with: chua-mission sitl stop --run-dir {args.run_dir})")
    return 0


def _start_plan(args: argparse.Namespace, mission, n_agents: int):
    """(fleet file path, profile per kind, tuning per kind, kind per agent, wind, speed to
    start at), checked before anything starts."""
    from chua_mission.cli.paths import check_input, check_output_file
    from chua_mission.model.wind import load_wind, parse_wind
    from chua_mission.profiles import resolve_profile

    check_input(args.mission, "mission")
    check_output_file(args.fleet_out, "--fleet-out")
    out = Path(args.fleet_out)
    profiles = {"px4": args.px4_profile, "ardupilot": args.ardupilot_profile}
    # a bad profile name fails now, before anything starts; each kind's tuning is set at start
    tuning = {kind: resolve_profile(name).tuning for kind, name in profiles.items()}
    kinds = ([args.autopilot] * n_agents if args.autopilot != "mixed"
             else ["px4" if k % 2 == 0 else "ardupilot" for k in range(n_agents)])
    wind = parse_wind(args.wind) if args.wind is not None else load_wind(mission)
    if args.speed not in (None, 1.0) and args.distributed:
        from chua_mission.errors import ConfigError

        raise ConfigError("--speed", args.speed, "the agents of a distributed flight run on "
                          "the wall clock: start a fleet at another speed for `fly` without "
                          "--distributed")
    speed = 1.0 if args.speed is None else args.speed
    if args.speed is None and not args.distributed and not args.no_wait:
        from chua_mission import sitl_speed

        speed = sitl_speed.measuring_speed(kinds, sitl_speed.cores())
        if speed != 1.0:
            print(f"{len(kinds)} instances do not wait on the ground in real time on "
                  f"{sitl_speed.cores()} cores: measuring them at speed {speed:g}")
    return out, profiles, tuning, kinds, wind, speed


def _print_instances(insts) -> None:
    for inst in insts:
        print(f"{inst.kind} instance {inst.index} pid {inst.pid} system {inst.system_id} "
              f"home {inst.home[0]:.7f} {inst.home[1]:.7f} {inst.home[2]:.1f} "
              f"{inst.connection}")


def _choose_speed(insts, agents: int, distributed: bool, started: float) -> float:
    """Measure the ready fleet (started at speed ``started``) and choose the speed the machine
    holds."""
    from chua_mission import sitl_speed

    load = asyncio.run(sitl_speed.measure(insts))
    n = sitl_speed.cores()
    chosen = sitl_speed.choose_speed(load, n, agents)
    at = "in real time" if started == 1.0 else f"at speed {started:g}"
    print(f"measured {at}: {load.describe()}; {n} cores, {agents} agents for the "
          f"runner: speed {chosen:g}" + ("" if chosen == 1.0 else
                                         " (the machine does not hold them in real time)"))
    if chosen != 1.0 and distributed:
        print("the agents of a distributed flight run on the wall clock: the fleet stays in "
              "real time (start it with --speed to override)")
        return 1.0
    return chosen


def _set_speed(insts, speed: float, kinds, args, wind, tuning):
    """Start the ready fleet again at ``speed`` (ArduCopter's --speedup, PX4 SIH's speed
    factor: both are read at start). ArduCopter takes SIM_SPEEDUP live too, but 30 instances
    switched that way from real time to 0.4 flew their leaders' velocity targets short (0.75
    m/s of 0.94; leaders 0.6-1.2 m RMS against 0.22-0.43 m started at 0.4, one flight each)."""
    from chua_mission import sitl

    print(f"starting the fleet again at speed {speed:g} ...")
    sitl.stop(args.run_dir)
    insts = sitl.start(kinds, args.run_dir, px4=args.px4, px4_rootfs=args.px4_rootfs,
                       arducopter=args.arducopter, ardupilot_defaults=args.ardupilot_defaults,
                       fresh=args.fresh, wind=wind, speed=speed,
                       ardupilot_link=args.ardupilot_link)
    _print_instances(insts)
    asyncio.run(sitl.prepare(insts, say=print, tuning=tuning, speed=speed))
    return insts
