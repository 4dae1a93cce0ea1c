"""``chua-mission identify CONNECTION --profile-out FILE``: identify a vehicle's inner loop.

Flies the bounded step test of :mod:`chua_mission.flight.identify` on a live vehicle, writes the
samples to ``FILE`` with ``-steps.csv`` for ``.toml`` beside the profile, fits the response
model (:mod:`chua_mission.model.identify`) and writes the profile: the base profile's limits,
offboard and link tables (``--base``, default the shipped one of the flavour) with the
identified ``[response]``. Exit 0 on success, 1 when the test aborted or the vehicle did not
answer, 2 for bad input.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import re
import sys
from pathlib import Path

from chua_mission.errors import ChuaMissionError, ConfigError

BASE = {"px4": "px4-multicopter", "ardupilot": "ardupilot-copter"}
# what the fit leaves free per flavour: PX4 SIH shows drag; ArduCopter's shaping shows
# acceleration and jerk limits and no drag
# (a separate acceleration_drag_per_s fits PX4 SIH's acceleration-only phase better, rms 0.085
# instead of 0.095 m/s, but puts the step's onset 20 % off: left tied to drag_per_s)
# PX4's velocity loop is a PID: its integral (MPC_XY_VEL_I_ACC) is fitted too, and its
# acceleration and jerk limits: with MPC_XY_VEL_P_ACC 2.5 PX4 SIH saturates on the 2 m/s step
# and no dead time fits within the tolerance without them (vehicles/px4-sih.toml)
FREE = {"px4": ("velocity_loop_gain", "drag_per_s", "acceleration_ff_gain",
                "acceleration_gain", "velocity_loop_integral_gain", "acc_max", "jerk_max"),
        "ardupilot": ("velocity_loop_gain", "acceleration_ff_gain", "acceleration_gain",
                      "acc_max", "jerk_max")}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "identify", help="fly a short bounded step test on a live vehicle and write its "
                         "identified profile",
        description="Take off (unless already flying), follow our setpoints (PX4 OFFBOARD, "
                    "ArduPilot GUIDED), fly a velocity step, a stop, an acceleration-only "
                    "setpoint, a stop and a velocity ramp with acceleration feedforward on the "
                    "north axis (about 23 s, 25 m), hold, record the response to a CSV beside "
                    "the profile, fit dead time, velocity loop, drag, feedforward and "
                    "acceleration gains and limits, and write the profile TOML. Aborts and "
                    "holds when the speed or distance exceed the limits.")
    p.add_argument("connection", help="udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT "
                   "(PX4 SITL: udpin:127.0.0.1:14540; ArduCopter SITL: tcp:127.0.0.1:5760)")
    p.add_argument("--profile-out", required=True, metavar="FILE",
                   help="profile TOML to write (the samples go to FILE-steps.csv)")
    p.add_argument("--flavour", choices=("px4", "ardupilot"), default=None,
                   help="expected autopilot (default: what the HEARTBEAT says)")
    p.add_argument("--system-id", type=int, default=1, help="vehicle system id (default 1)")
    p.add_argument("--altitude", type=float, default=10.0, metavar="M",
                   help="test altitude above home, m (default 10)")
    p.add_argument("--step", type=float, default=2.0, metavar="MPS",
                   help="velocity step, m/s (default 2)")
    p.add_argument("--accel", type=float, default=1.0, metavar="MPS2",
                   help="acceleration of the acceleration-only phase and the ramp (default 1)")
    p.add_argument("--rate", type=float, default=50.0, metavar="HZ",
                   help="setpoint rate (default 50)")
    p.add_argument("--duration-scale", type=float, default=1.0, metavar="X",
                   help="phase durations times X (default 1: 5, 4, 3, 4, 3, 4 s)")
    p.add_argument("--max-speed", type=float, default=None, metavar="MPS",
                   help="abort above this horizontal speed (default 2 x the largest commanded"
                        " + 1)")
    p.add_argument("--max-distance", type=float, default=80.0, metavar="M",
                   help="abort farther than this from the test start (default 80)")
    p.add_argument("--base", default=None, metavar="PROFILE",
                   help="profile whose limits/offboard/link tables the output keeps (default "
                        "px4-multicopter or ardupilot-copter)")
    p.add_argument("--name", default=None, help="profile name (default: the file's stem)")
    p.set_defaults(func=run)


def _validate(args: argparse.Namespace) -> None:
    checks = (("--altitude", args.altitude, 2.0, 120.0), ("--step", args.step, 0.2, 8.0),
              ("--accel", args.accel, 0.1, 4.0), ("--rate", args.rate, 5.0, 200.0),
              ("--duration-scale", args.duration_scale, 0.2, 3.0),
              ("--max-distance", args.max_distance, 5.0, 1000.0))
    for name, v, lo, hi in checks:
        if not (math.isfinite(v) and lo <= v <= hi):
            raise ConfigError(name, v, f"must be a number in [{lo:g}, {hi:g}]")
    if args.max_speed is not None and not (math.isfinite(args.max_speed)
                                           and args.max_speed > args.step):
        raise ConfigError("--max-speed", args.max_speed, f"must be > --step {args.step:g}")
    if not 1 <= args.system_id <= 255:
        raise ConfigError("--system-id", args.system_id, "must be in 1..255")
    out = Path(args.profile_out)
    if out.suffix != ".toml":
        raise ConfigError("--profile-out", args.profile_out, "must end in .toml")
    from chua_mission.cli.paths import check_output_file

    check_output_file(args.profile_out, "--profile-out")  # a file, its folder made if needed
    from chua_mission.flight.vehicle import parse_connection

    parse_connection(args.connection)


def profile_text(base_text: str, name: str, response_table: str, comment: str) -> str:
    """The base profile's text with ``name`` and without its own [response] table, plus
    ``response_table``."""
    text = re.sub(r'(?m)^name = ".*"$', f'name = "{name}"', base_text, count=1)
    text = re.sub(r"(?ms)^\[response\]\n.*?(?=^\[|\Z)", "", text)
    return text.rstrip() + "\n\n" + comment + response_table


def run(args: argparse.Namespace) -> int:
    from chua_mission.flight.identify import StepTestSettings, run_step_test
    from chua_mission.model.identify import fit_response, format_steps, parse_steps
    from chua_mission.profiles import format_response, load_profile, resolve_profile

    _validate(args)
    out = Path(args.profile_out)
    csv_path = out.with_name(out.stem + "-steps.csv")
    st = StepTestSettings(altitude_m=args.altitude, step_mps=args.step, accel_mps2=args.accel,
                          rate_hz=args.rate, duration_scale=args.duration_scale,
                          max_speed_mps=args.max_speed, max_distance_m=args.max_distance,
                          flavour=args.flavour)

    def say(msg: str) -> None:
        print(msg, flush=True)

    try:
        rec = asyncio.run(run_step_test(args.connection, args.system_id, st, say))
    except ChuaMissionError as exc:
        print(f"chua-mission identify: {exc}", file=sys.stderr)
        return 1
    rows = rec.rows(st)
    text = format_steps(rows, [f"step test of {args.connection} (system {args.system_id}, "
                               f"{rec.flavour}) by chua-mission identify",
                               "NED, x = north; t_s from the first setpoint; 10 Hz resampled"])
    csv_path.write_text(text)
    say(f"wrote {len(rows)} samples to {csv_path}")
    series = parse_steps(text, str(csv_path))
    say("fitting the response model ...")
    fit = fit_response(series, FREE[rec.flavour])
    m = fit.model
    say(f"dead time {m.dead_time_s:.3f} s, velocity loop {m.velocity_loop_gain:.3f} 1/s "
        f"(integral {m.velocity_loop_integral_gain:.3f} 1/s^2), drag "
        f"{m.drag_per_s:.3f} 1/s (acceleration only {m.acc_drag:.3f}), feedforward gain "
        f"{m.acceleration_ff_gain:.3f}, acceleration gain {m.acceleration_gain:.3f}, acc_max "
        f"{m.acc_max:.3g} m/s^2, jerk_max {m.jerk_max:.3g} m/s^3; rms error {fit.rms:.3f} "
        f"m/s, worst {fit.worst_error:.3f} m/s"
        + ("" if fit.within_tolerance else " (OUTSIDE the tolerance max(10 %, 0.2 m/s))"))
    base = resolve_profile(args.base or BASE[rec.flavour], field="--base")
    if base.flavour != rec.flavour:
        raise ConfigError("--base", args.base, f"is a {base.flavour} profile, the vehicle is "
                          f"{rec.flavour}")
    comment = (f"# Identified by chua-mission identify from {csv_path.name} (model in "
               "chua_mission/model/response.py)\n")
    if math.isfinite(m.acc_max) and m.acc_max > base.xy_acc_max:
        say(f"note: the fitted acc_max {m.acc_max:.3g} m/s^2 is above the base profile's "
            f"limits.xy_acc_max {base.xy_acc_max:g} m/s^2, at which the emulator saturates: "
            "raise it in the written profile to emulate the measured response")
    out.write_text(profile_text(Path(base.source).read_text(), args.name or out.stem,
                                format_response(m, csv_path.name, FREE[rec.flavour]), comment))
    load_profile(out)  # what we wrote must load
    say(f"wrote {out}")
    return 0 if fit.within_tolerance else 1
