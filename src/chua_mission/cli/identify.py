"""``chua-mission identify CONNECTION --profile-out FILE``: identify a vehicle's inner loop.

Flies the bounded step test of ``flight/ground/identify.py`` on a live vehicle, writes the
samples to ``FILE`` with ``-steps.csv`` for ``.toml`` beside the profile, fits the response
model (:mod:`chua_mission.model.identify`) and writes the profile: the base profile's limits,
offboard and link tables (``--base``, default the shipped one of the flavour) with the
identified ``[response]`` and the lean-angle limit the vehicle's parameters give
(``[limits] tilt_max_deg``, ``profiles.tilt_from_parameters``). With ``--wind`` (the wind
the vehicle flies in) it flies the drag test after the step test and writes the fitted linear
and quadratic airframe drag to the profile's ``[emulator]`` table (``air_drag_per_s``,
``air_drag_per_m``). With ``--sweep`` it flies the frequency sweep after the step test
(``flight/ground/sweep.py``), fits the tilt's lag (``acceleration_lag_s``) with the rest and
prints the measured and the fitted response at each frequency. Exit 0 on success, 1 when the
test aborted or the vehicle did not answer, 2 for bad input.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import re
import sys
from pathlib import Path

from chua_mission.errors import ChuaMissionError, ConfigError
from chua_mission.mavlink.flavour import ARDUPILOT, FLAVOURS, PX4

BASE = {PX4.name: "px4-multicopter", ARDUPILOT.name: "ardupilot-copter"}
# what the fit leaves free per flavour: PX4 SIH shows drag; ArduCopter's shaping shows
# acceleration and jerk limits and no drag
# (a separate acceleration_drag_per_s fits PX4 SIH's acceleration-only phase better, rms 0.085
# instead of 0.095 m/s, but puts the step's onset 20 % off: left tied to drag_per_s)
# PX4's velocity loop is a PID: its integral (MPC_XY_VEL_I_ACC) is fitted too, and its
# acceleration and jerk limits: with MPC_XY_VEL_P_ACC 2.5 PX4 SIH saturates on the 2 m/s step
# and no dead time fits within the tolerance without them (vehicles/px4-sih.toml)
FREE = {PX4.name: ("velocity_loop_gain", "drag_per_s", "acceleration_ff_gain",
                "acceleration_gain", "velocity_loop_integral_gain", "acc_max", "jerk_max"),
        ARDUPILOT.name: ("velocity_loop_gain", "acceleration_ff_gain", "acceleration_gain",
                         "acc_max", "jerk_max")}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "identify", help="fly a short bounded step test on a live vehicle and write its "
                         "identified profile",
        description="Take off (unless already flying), follow our setpoints (PX4 OFFBOARD, "
                    "ArduPilot GUIDED), fly a velocity step, a stop, an acceleration-only "
                    "setpoint, a stop, a velocity ramp with acceleration feedforward, a stop and "
                    "the followers' setpoint form on the north axis (about 30 s, 35 m), hold, "
                    "record the response to a CSV beside "
                    "the profile, fit dead time, velocity loop, drag, feedforward and "
                    "acceleration gains and limits, and write the profile TOML. Aborts and "
                    "holds when the speed or distance exceed the limits.")
    p.add_argument("connection", help="udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT "
                   "(PX4 SITL: udpin:127.0.0.1:14540; ArduCopter SITL: tcp:127.0.0.1:5760)")
    p.add_argument("--profile-out", required=True, metavar="FILE",
                   help="profile TOML to write (the samples go to FILE-steps.csv)")
    p.add_argument("--flavour", choices=tuple(FLAVOURS), default=None,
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
    p.add_argument("--wind", default=None, metavar="SPEED,FROM[,TURB]",
                   help="the wind the vehicle flies in (as given to sitl start --wind: m/s, "
                        "degrees it comes from, turbulence m/s): after the step test hold, fly "
                        "downwind and upwind, and fit the airframe drag from the lean")
    p.add_argument("--drag-speed", type=float, default=2.0, metavar="MPS",
                   help="speed of the drag test's downwind and upwind legs (default 2)")
    p.add_argument("--follow-delay", type=float, default=0.24, metavar="S",
                   help="the delay the follow phase predicts the velocity over, as the "
                        "delay-compensated laws do (default 0.24, px4-sih's)")
    p.add_argument("--sweep", nargs="?", const=DEFAULT_SWEEP, default=None, metavar="HZ,...",
                   help="after the step test, fly the followers' setpoint form as sines at "
                        f"these frequencies (default {DEFAULT_SWEEP} Hz; 8 s each, --accel "
                        "m/s^2) and fit the tilt's lag (acceleration_lag_s)")
    p.set_defaults(func=run)


DEFAULT_SWEEP = "0.5,1,1.5,2,2.5,3,3.5,4,5"


def parse_sweep(text: str | None) -> tuple[float, ...]:
    """``--sweep``'s frequencies, Hz (None: no sweep)."""
    if text is None:
        return ()
    try:
        hz = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise ConfigError("--sweep", text, "must be frequencies in Hz separated by commas "
                          "(e.g. 1,2,3)") from None
    bad = [f for f in hz if not (math.isfinite(f) and 0.1 <= f <= 10.0)]
    if bad or not hz:
        raise ConfigError("--sweep", text, "every frequency must be in [0.1, 10] Hz")
    return hz


def _validate(args: argparse.Namespace) -> None:
    checks = (("--altitude", args.altitude, 2.0, 120.0), ("--step", args.step, 0.2, 8.0),
              ("--accel", args.accel, 0.1, 4.0), ("--rate", args.rate, 5.0, 200.0),
              ("--duration-scale", args.duration_scale, 0.2, 3.0),
              ("--follow-delay", args.follow_delay, 0.0, 1.0),
              ("--max-distance", args.max_distance, 5.0, 1000.0))
    for name, v, lo, hi in checks:
        if not (math.isfinite(v) and lo <= v <= hi):
            raise ConfigError(name, v, f"must be a number in [{lo:g}, {hi:g}]")
    if args.max_speed is not None and not (math.isfinite(args.max_speed)
                                           and args.max_speed > args.step):
        raise ConfigError("--max-speed", args.max_speed, f"must be > --step {args.step:g}")
    if args.wind is not None:
        from chua_mission.model.wind import parse_wind

        wind = parse_wind(args.wind)
        if wind.speed_m_s < 1.0:
            raise ConfigError("--wind", args.wind, "must be at least 1 m/s: the drag test "
                              "measures the lean at the wind speed and at it +- --drag-speed")
        if not (math.isfinite(args.drag_speed) and 0.5 <= args.drag_speed
                <= wind.speed_m_s - 0.5):
            raise ConfigError("--drag-speed", args.drag_speed, "must be a number in [0.5, "
                              f"the wind speed - 0.5 = {wind.speed_m_s - 0.5:g}] (the upwind "
                              "and downwind legs at distinct airspeeds)")
    parse_sweep(args.sweep)
    if not 1 <= args.system_id <= 255:
        raise ConfigError("--system-id", args.system_id, "must be in 1..255")
    out = Path(args.profile_out)
    if out.suffix != ".toml":
        raise ConfigError("--profile-out", args.profile_out, "must end in .toml")
    from chua_mission.cli.paths import check_output_file

    check_output_file(args.profile_out, "--profile-out")  # a file, its folder made if needed
    from chua_mission.flight.vehicle.link import parse_connection

    parse_connection(args.connection)


def profile_text(base_text: str, name: str, response_table: str, comment: str) -> str:
    """The base profile's text with ``name`` and without its own [response] table, plus
    ``response_table``."""
    text = re.sub(r'(?m)^name = ".*"$', f'name = "{name}"', base_text, count=1)
    text = re.sub(r"(?ms)^\[response\]\n.*?(?=^\[|\Z)", "", text)
    return text.rstrip() + "\n\n" + comment + response_table


def set_emulator_drag(text: str, per_s: float, per_m: float, comment: str) -> str:
    """``text`` with ``air_drag_per_s`` and ``air_drag_per_m`` in its ``[emulator]`` table
    (replaced where the table has them; a table added without one)."""
    text = re.sub(r"(?m)^air_drag_per_[sm] *=.*\n", "", text)
    keys = f"{comment}air_drag_per_s = {per_s:.4g}\nair_drag_per_m = {per_m:.4g}\n"
    if re.search(r"(?m)^\[emulator\]$", text):
        return re.sub(r"(?m)^\[emulator\]\n", lambda m: m.group(0) + keys, text, count=1)
    return text.rstrip() + "\n\n[emulator]\n" + keys


def set_tilt_limit(text: str, tilt_deg: float, comment: str) -> str:
    """``text`` with ``tilt_max_deg`` in its ``[limits]`` table (replaced where it has it)."""
    text = re.sub(r"(?m)^# the autopilot's lean-angle limit.*\n", "", text)
    text = re.sub(r"(?m)^tilt_max_deg *=.*\n", "", text)
    key = f"{comment}tilt_max_deg = {tilt_deg:g}\n"
    if re.search(r"(?m)^\[limits\]$", text):
        return re.sub(r"(?m)^\[limits\]\n", lambda m: m.group(0) + key, text, count=1)
    return text.rstrip() + "\n\n[limits]\n" + key


def fit_airframe_drag(rec, st, say) -> tuple[float, float, str]:
    """The drag test's windows, printed, and the fit: (c, k, the profile's comment)."""
    from chua_mission.model.wind import fit_drag

    windows = rec.drag_windows(st.wind)
    for name, rn, re_, an, ae in windows:
        say(f"  {name}: airspeed {math.hypot(rn, re_):.2f} m/s, thrust against the drag "
            f"{math.hypot(an, ae):.3f} m/s^2")
    fit = fit_drag([w[1:] for w in windows], st.wind.turbulence_m_s)
    say(f"airframe drag: air_drag_per_s {fit.per_s:.4f} 1/s, air_drag_per_m {fit.per_m:.4f} "
        f"1/m (rms {fit.rms_m_s2:.3f} m/s^2 over {len(windows)} windows)")
    comment = (f"# linear (1/s) and quadratic (1/m) airframe drag: fitted by chua-mission "
               f"identify to the lean in {st.wind.describe()} at airspeeds "
               + ", ".join(f"{x:.2f}" for x in fit.airspeeds_m_s)
               + f" m/s (rms {fit.rms_m_s2:.3f} m/s^2)\n")
    return fit.per_s, fit.per_m, comment


def run(args: argparse.Namespace) -> int:
    from chua_mission.flight.ground.identify import StepTestSettings, run_step_test
    from chua_mission.model.wind import parse_wind
    from chua_mission.profiles import load_profile

    _validate(args)
    out = Path(args.profile_out)
    csv_path = out.with_name(out.stem + "-steps.csv")
    st = StepTestSettings(altitude_m=args.altitude, step_mps=args.step, accel_mps2=args.accel,
                          rate_hz=args.rate, duration_scale=args.duration_scale,
                          max_speed_mps=args.max_speed, max_distance_m=args.max_distance,
                          flavour=args.flavour, drag_speed_mps=args.drag_speed,
                          follow_delay_s=args.follow_delay, sweep_hz=parse_sweep(args.sweep),
                          wind=None if args.wind is None else parse_wind(args.wind))

    def say(msg: str) -> None:
        print(msg, flush=True)

    try:
        rec = asyncio.run(run_step_test(args.connection, args.system_id, st, say))
    except ChuaMissionError as exc:
        print(f"chua-mission identify: {exc}", file=sys.stderr)
        return 1
    fit = _fit(args, rec, st, csv_path, say)
    text = _identified_profile(args, out, rec, fit.model, csv_path, say, st)
    if st.wind is not None:
        try:
            c, k, drag_comment = fit_airframe_drag(rec, st, say)
        except (ValueError, ChuaMissionError) as exc:
            print(f"chua-mission identify: the drag fit: {exc}", file=sys.stderr)
            return 1
        text = set_emulator_drag(text, c, k, drag_comment)
    out.write_text(text)
    load_profile(out)  # what we wrote must load
    say(f"wrote {out}")
    return 0 if fit.within_tolerance else 1


def _fit(args: argparse.Namespace, rec, st, csv_path: Path, say):
    """Write the step test's samples to ``csv_path`` and fit the response model to them."""
    from chua_mission.flight.ground.sweep import sweep_rows
    from chua_mission.model.identify import fit_response, format_steps, parse_steps, sweep_table

    rows = rec.rows(st) + sweep_rows(rec, st)
    text = format_steps(rows, [f"step test of {args.connection} (system {args.system_id}, "
                               f"{rec.flavour}) by chua-mission identify",
                               "NED, x = north; t_s from the first setpoint; 10 Hz resampled"
                               + (f" (the sweep at {st.rate_hz:g} Hz)" if st.sweep_hz else "")])
    csv_path.write_text(text)
    say(f"wrote {len(rows)} samples to {csv_path}")
    series = parse_steps(text, str(csv_path))
    say("fitting the response model ...")
    fit = fit_response(series, free(rec.flavour, st))
    m = fit.model
    say(f"dead time {m.dead_time_s:.3f} s, velocity loop {m.velocity_loop_gain:.3f} 1/s "
        f"(integral {m.velocity_loop_integral_gain:.3f} 1/s^2), drag "
        f"{m.drag_per_s:.3f} 1/s (acceleration only {m.acc_drag:.3f}), feedforward gain "
        f"{m.acceleration_ff_gain:.3f}, acceleration gain {m.acceleration_gain:.3f}, acc_max "
        f"{m.acc_max:.3g} m/s^2, jerk_max {m.jerk_max:.3g} m/s^3; rms error {fit.rms:.3f} "
        f"m/s, worst {fit.worst_error:.3f} m/s"
        + ("" if fit.within_tolerance else " (OUTSIDE the tolerance max(10 %, 0.2 m/s))"))
    if st.sweep_hz:
        say(f"tilt lag {m.acceleration_lag_s:.3f} s; the sweep, velocity against the "
            "setpoint's (gain, phase deg): measured | fitted model")
        for f, g, ph, gm, phm in sweep_table(series, m):
            say(f"  {f:4.1f} Hz: {g:5.2f} {ph:7.1f} | {gm:5.2f} {phm:7.1f}")
    return fit


def free(flavour: str, st) -> tuple[str, ...]:
    """The parameters the fit leaves free: :data:`FREE`'s, and the tilt's lag with a sweep."""
    return FREE[flavour] + (("acceleration_lag_s",) if st.sweep_hz else ())


def _identified_profile(args: argparse.Namespace, out: Path, rec, m, csv_path: Path,
                        say, st) -> str:
    """The base profile with the fitted response model ``m`` and the vehicle's lean-angle
    limit (where it answered)."""
    from chua_mission.profiles import (
        TILT_PARAMS,
        format_response,
        resolve_profile,
        tilt_from_parameters,
    )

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
    text = profile_text(Path(base.source).read_text(), args.name or out.stem,
                        format_response(m, csv_path.name, free(rec.flavour, st)), comment)
    tilt = tilt_from_parameters(rec.flavour, rec.tilt_params)
    if tilt is not None:
        names = ", ".join(f"{n} {v:g}" for n, v in rec.tilt_params.items())
        say(f"lean-angle limit {tilt:g} deg ({names})")
        text = set_tilt_limit(text, tilt, f"# the autopilot's lean-angle limit, deg: read from "
                              f"the vehicle by chua-mission identify ({names})\n")
    else:
        say("the vehicle did not answer its lean-angle parameters "
            f"({', '.join(TILT_PARAMS[rec.flavour])}): the profile keeps its own")
    return text
