"""The step test on a live vehicle over MAVLink (``chua-mission identify``).

What it does, top to bottom (the sequence that measured the shipped profiles' data; see
docs/vehicle-models.md):

1. connect (:class:`~chua_mission.flight.vehicle.link.VehicleLink`), wait for HEARTBEAT, request
   LOCAL_POSITION_NED at the setpoint rate and GLOBAL_POSITION_INT (SET_MESSAGE_INTERVAL, zeros
   in the unused parameters: ArduCopter denies NaN in param3), read the lean-angle parameters
   (``profiles.TILT_PARAMS``, one PARAM_REQUEST_READ each, an unanswered one left out);
2. take off unless already flying at the altitude. PX4: arm, NAV_TAKEOFF to home AMSL +
   altitude (lat/lon/yaw NaN: "here"). ArduPilot: GUIDED, arm, NAV_TAKEOFF with zeros and the
   relative altitude in param7, and NO setpoints until the climb is done (setpoints streamed
   during the climb cancel an ArduCopter takeoff, docs/fly.md, 'PX4 and ArduPilot differences');
3. follow our setpoints: PX4 streams hold-position setpoints for 1.2 s, then DO_SET_MODE
   OFFBOARD (it rejects OFFBOARD without a recent setpoint); ArduPilot is GUIDED; hold 2 s;
4. the test, on the north axis at the setpoint rate (:data:`chua_mission.model.identify.
   STEPTEST`, durations times ``duration_scale``): velocity step V, acceleration A only,
   velocity ramp A t with A as feedforward, the followers' form (the measured velocity
   ``follow_delay_s`` plus one period ahead at A, A as feedforward), each followed by
   velocity 0; with ``sweep_hz`` the frequency sweep (:mod:`~chua_mission.flight.ground.sweep`).
   It aborts (and holds) when the horizontal speed exceeds ``max_speed_mps``, the vehicle is
   ``max_distance_m`` from the start, telemetry stops for 1 s, or it leaves OFFBOARD/GUIDED;
5. with a wind given (``wind``: the wind the vehicle flies in, e.g. ``sitl start --wind``),
   the drag test (:data:`DRAGTEST`, durations times ``duration_scale``): hold position, fly
   ``drag_speed_mps`` downwind, then upwind (velocity setpoints along the direction the wind
   blows), recording ATTITUDE. Over the last 60 % of each phase the mean lean
   (``frames.tilt_acceleration_ned``) is the acceleration the thrust gives against the drag at
   the mean velocity relative to the air: three airspeeds (w, w - V, w + V) to which
   :func:`chua_mission.model.wind.fit_drag` fits the linear and quadratic airframe drag;
6. hold: position setpoints here for 1 s, then PX4 AUTO.LOITER (ArduPilot stays in GUIDED).

Each LOCAL_POSITION_NED is stamped on arrival (monotonic clock), resampled at 10 Hz from each
phase start into the rows of :data:`chua_mission.model.identify.COLUMNS`. Commands: the sans-IO
:class:`~chua_mission.mavlink.command.CommandClient` machines, via ``VehicleLink.run_machine``."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from chua_mission.errors import ChuaMissionError, ProtocolError
from chua_mission.flight.ground.sweep import run_sweep
from chua_mission.flight.vehicle import commands as cmd
from chua_mission.flight.vehicle.link import VehicleLink
from chua_mission.mavlink import flavour
from chua_mission.mavlink.dialect import mavlink
from chua_mission.mavlink.flavour import Flavour
from chua_mission.mavlink.frames import tilt_acceleration_ned
from chua_mission.model.identify import STEPTEST, follow_velocity
from chua_mission.model.wind import Wind
from chua_mission.profiles import TILT_PARAMS

MSG_LOCAL = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_GLOBAL = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MSG_ATTITUDE = mavlink.MAVLINK_MSG_ID_ATTITUDE
SAMPLE_HZ = 10.0
# the drag test: (phase, duration s, velocity along the wind's direction in units of V)
DRAGTEST = (("drag_hold", 10.0, 0.0), ("drag_downwind", 10.0, 1.0),
            ("drag_upwind", 10.0, -1.0))
DRAG_SETTLED = 0.4  # the first 40 % of a drag phase is its transient: left out of the means


class StepTestAborted(ChuaMissionError):
    """The step test stopped for safety (the vehicle was told to hold)."""


@dataclass(frozen=True)
class StepTestSettings:
    altitude_m: float = 10.0  # m above home
    step_mps: float = 2.0  # V, the velocity step
    accel_mps2: float = 1.0  # A, acceleration-only and ramp
    rate_hz: float = 50.0  # setpoint rate
    duration_scale: float = 1.0  # phase durations times this (1: the shipped data's test)
    max_speed_mps: float | None = None  # default: 2 x the largest speed the test commands
    max_distance_m: float = 80.0  # m from the test start
    flavour: str | None = None  # px4 | ardupilot; None: from the HEARTBEAT
    connect_timeout_s: float = 30.0
    takeoff_timeout_s: float = 90.0
    arm_timeout_s: float = 40.0  # ArduCopter's pre-arm checks need ~23 s after boot
    position_timeout_s: float = 60.0  # until LOCAL_POSITION_NED flows (EKF origin set)
    wind: Wind | None = None  # the wind the vehicle flies in: fly the drag test in it
    drag_speed_mps: float = 2.0  # V of the drag test's downwind and upwind legs
    follow_delay_s: float = 0.24  # the delay the follow phase predicts over (px4-sih's)
    sweep_hz: tuple[float, ...] = ()  # the frequency sweep's frequencies (none: no sweep)

    def phases(self) -> list[tuple[str, float, str]]:
        return [(n, d * self.duration_scale, k) for n, d, k in STEPTEST]

    def speed_limit(self) -> float:
        if self.max_speed_mps is not None:
            return self.max_speed_mps
        acc = self.accel_mps2 * max(STEPTEST[i][1] for i in (2, 4, 6)) * self.duration_scale
        return 2.0 * max(self.step_mps, acc) + 1.0


@dataclass
class StepRecord:
    flavour: str
    autopilot: int
    samples: list[tuple[float, float, float, float, float, float, float]] = field(
        default_factory=list)  # (t_monotonic, x, y, z, vx, vy, vz)
    phase_starts: list[tuple[str, float, float, str]] = field(default_factory=list)
    # (name, start monotonic, duration s, kind)
    follow_sent: list[tuple[float, float]] = field(default_factory=list)  # (t, vsp) sent
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # NED at the test start
    attitude: list[tuple[float, float, float, float]] = field(default_factory=list)
    # (t_monotonic, roll, pitch, yaw) during the drag test
    drag_phases: list[tuple[str, float, float]] = field(default_factory=list)  # (name, t0, s)
    sweep_phases: list[tuple[str, float, float, float]] = field(default_factory=list)  # + Hz
    # the lean-angle parameters the vehicle answered (profiles.TILT_PARAMS)
    tilt_params: dict[str, float] = field(default_factory=dict)

    def drag_windows(self, wind: Wind) -> list[tuple[str, float, float, float, float]]:
        """Per drag phase (name, r_n, r_e, a_n, a_e): the mean velocity relative to the
        mean wind and the mean acceleration of the thrust (the lean) less the vehicle's own
        over its settled part: what the thrust carries against the drag."""
        S = np.array(self.samples)
        A = np.array(self.attitude) if self.attitude else np.zeros((0, 4))
        wn, we = wind.mean_ned()
        out = []
        for name, start, dur in self.drag_phases:
            lo, hi = start + DRAG_SETTLED * dur, start + dur
            sv = S[(S[:, 0] >= lo) & (S[:, 0] <= hi)]
            sa = A[(A[:, 0] >= lo) & (A[:, 0] <= hi)]
            if len(sv) < 3 or len(sa) < 3:
                raise StepTestAborted(f"{name}: fewer than 3 LOCAL_POSITION_NED or ATTITUDE "
                                      "samples in its settled part")
            acc = np.array([tilt_acceleration_ned(r, p, y) for _, r, p, y in sa])
            # thrust + drag = the vehicle's acceleration: what is left of its approach to the
            # leg's velocity (the slope of its velocity) is not drag
            an = float(np.polyfit(sv[:, 0], sv[:, 4], 1)[0])
            ae = float(np.polyfit(sv[:, 0], sv[:, 5], 1)[0])
            out.append((name, float(sv[:, 4].mean()) - wn, float(sv[:, 5].mean()) - we,
                        float(acc[:, 0].mean()) - an, float(acc[:, 1].mean()) - ae))
        return out

    def rows(self, settings: StepTestSettings) -> list[tuple]:
        """Rows of :data:`chua_mission.model.identify.COLUMNS`, 10 Hz from each phase start."""
        if len(self.samples) < 3:
            raise StepTestAborted("fewer than 3 LOCAL_POSITION_NED samples recorded")
        S = np.array(self.samples)
        ts = S[:, 0]
        out = []
        t_seq0 = self.phase_starts[0][1]
        V, A = settings.step_mps, settings.accel_mps2
        F = np.array(self.follow_sent) if self.follow_sent else np.zeros((1, 2))
        for name, start, dur, kind in self.phase_starts:
            n = int(math.floor(dur * SAMPLE_HZ + 1e-9))
            for j in range(n):
                pt = j / SAMPLE_HZ
                t = start + pt
                if t > ts[-1]:
                    break
                x, y, z, vx, vy, vz = (float(np.interp(t, ts, S[:, c])) for c in range(1, 7))
                vsp = {"v": V, "0": 0.0, "a": math.nan, "r": A * pt,
                       "f": float(np.interp(t, F[:, 0], F[:, 1]))}[kind]
                asp = A if kind in ("a", "r", "f") else math.nan
                o = self.origin
                out.append((name, round(dur, 3), round(t - t_seq0, 3), round(pt, 3), vsp, asp,
                            x - o[0], y - o[1], z - o[2], vx, vy, vz))
        return out


Say = Callable[[str], None]


async def run_step_test(connection: str, system_id: int, settings: StepTestSettings,
                        say: Say = print) -> StepRecord:
    """Fly the step test on the vehicle at ``connection`` (module docstring)."""
    link = VehicleLink("vehicle", connection, system_id)
    await link.open()
    hb_task = asyncio.create_task(cmd.heartbeats([link]))
    try:
        return await _fly(link, settings, say)
    finally:
        hb_task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await hb_task
        link.close()


async def _command(link: VehicleLink, command: int, params: tuple[float, ...],
                   retry_for_s: float = 0.0) -> None:
    """One command with the spec's retries; refused ones retried for ``retry_for_s``."""
    t_end = time.monotonic() + retry_for_s
    while True:
        try:
            await link.run_machine(cmd.command(link.system_id, command, params), limit=10.0)
            return
        except ProtocolError:
            if time.monotonic() >= t_end:
                raise
            await asyncio.sleep(1.0)


def _zeros(*p: float) -> tuple[float, ...]:
    """All seven params, unused ones 0 (ArduCopter compares some, NaN ends its SITL)."""
    return tuple(p) + (0.0,) * (7 - len(p))


async def _fly(link: VehicleLink, st: StepTestSettings, say: Say) -> StepRecord:
    """Steps 1 to 6 of the module docstring, in order."""
    tel = link.telemetry
    fl, rec = await _connect(link, st, say)
    await _request_streams(link, st, rec, say)

    def alt() -> float:
        return tel.global_pos.relative_alt * 1e-3

    if tel.armed and alt() > st.altitude_m - 1.0:
        say(f"already flying at {alt():.1f} m: no takeoff")
    else:
        await _takeoff(link, fl, st, alt, say)
    streamer = _Streamer(link, 1.0 / st.rate_hz)
    await _take_control(link, fl, streamer, say)
    loc = tel.local
    rec.origin = (loc.x, loc.y, loc.z)
    guard = _test_guard(link, fl, st, rec)
    try:
        await _run_steps(st, rec, guard, streamer, say)
        if st.sweep_hz:
            await run_sweep(st, rec, guard, streamer, say)
        if st.wind is not None:
            await _drag_test(link, st, rec, guard, streamer, say)
    except StepTestAborted as exc:
        say(f"ABORT: {exc}; holding")
        await _hold(link, fl, streamer)
        raise
    await _hold(link, fl, streamer)
    say(f"step test done: {len(rec.samples)} LOCAL_POSITION_NED samples; vehicle holding")
    return rec


async def _connect(link: VehicleLink, st: StepTestSettings, say: Say) -> tuple[Flavour, StepRecord]:
    """Wait for HEARTBEAT, check the autopilot family, read the lean-angle parameters."""
    say(f"connecting to {link.connection} (system {link.system_id}) ...")
    await link.wait_for(lambda t: t.heartbeat is not None, st.connect_timeout_s, "HEARTBEAT")
    ap = link.telemetry.autopilot
    got = flavour.of_heartbeat(ap)
    if got is None:
        raise ProtocolError(f"system {link.system_id}: autopilot {ap} is neither PX4 nor "
                            "ArduPilot")
    if st.flavour is not None and flavour.by_name(st.flavour) is not got:
        raise ProtocolError(f"system {link.system_id}: the HEARTBEAT says {got.name}, --flavour "
                            f"says {st.flavour}")
    rec = StepRecord(got.name, ap)
    rec.tilt_params = await link.read_params(TILT_PARAMS[got.name])
    return got, rec


async def _request_streams(link: VehicleLink, st: StepTestSettings, rec: StepRecord,
                           say: Say) -> None:
    """Request the position (and, with a wind, attitude) streams and record them into rec."""
    say(f"{rec.flavour} autopilot; requesting LOCAL_POSITION_NED at {st.rate_hz:g} Hz")
    await _command(link, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                   _zeros(MSG_LOCAL, 1e6 / st.rate_hz))
    await _command(link, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, _zeros(MSG_GLOBAL, 2e5))
    await link.wait_for(lambda t: t.local is not None and t.global_pos is not None,
                        st.position_timeout_s, "LOCAL_POSITION_NED and GLOBAL_POSITION_INT "
                        "(is the position estimate ready? ArduCopter SITL needs ~41 s after "
                        "its first client)")
    if st.wind is not None:
        await _command(link, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, _zeros(MSG_ATTITUDE, 5e4))

        def on_message(lk: VehicleLink, m) -> None:
            if m.get_type() == "ATTITUDE":
                rec.attitude.append((time.monotonic(), m.roll, m.pitch, m.yaw))

        link.on_message = on_message
    link.on_local = lambda lk: rec.samples.append(
        (lk.telemetry.local_at, lk.telemetry.local.x, lk.telemetry.local.y,
         lk.telemetry.local.z, lk.telemetry.local.vx, lk.telemetry.local.vy,
         lk.telemetry.local.vz))


async def _take_control(link: VehicleLink, fl: Flavour, streamer: _Streamer, say: Say) -> None:
    """Enter OFFBOARD/GUIDED at the current point (step 3) and hold there 2 s."""
    tel = link.telemetry
    loc = tel.local
    hold = (loc.x, loc.y, loc.z)
    if fl.offboard_needs_stream:
        say("streaming hold setpoints, then OFFBOARD ...")
        await streamer.run(1.2, lambda t: (cmd.MASK_POSITION, hold, (0, 0, 0), (0, 0, 0)))
        task = asyncio.ensure_future(_command(link, mavlink.MAV_CMD_DO_SET_MODE,
                                              fl.set_mode_params("offboard"), 3.0))
        await streamer.run(8.0, lambda t: (cmd.MASK_POSITION, hold, (0, 0, 0), (0, 0, 0)),
                           until=lambda: task.done() and fl.in_our_control(tel.custom_mode))
        await task
    elif not fl.in_our_control(tel.custom_mode):  # ArduPilot flying in another mode (a
        # flight that ended holding in BRAKE): GUIDED holds where it is, as PX4 enters OFFBOARD
        say(f"GUIDED (from {fl.mode_name(tel.custom_mode)}) ...")
        await _command(link, mavlink.MAV_CMD_DO_SET_MODE, fl.set_mode_params("offboard"),
                       3.0)
        with contextlib.suppress(ProtocolError):
            await link.wait_for(lambda t: fl.in_our_control(t.custom_mode), 3.0,
                                "HEARTBEAT in GUIDED")
    if not fl.in_our_control(tel.custom_mode):
        raise ProtocolError(f"system {link.system_id}: not in "
                            f"{fl.offboard_name} (mode "
                            f"{fl.mode_name(tel.custom_mode)})")
    say("holding 2 s before the test")
    await streamer.run(2.0, lambda t: (cmd.MASK_POSITION, hold, (0, 0, 0), (0, 0, 0)))


def _test_guard(link: VehicleLink, fl: Flavour, st: StepTestSettings,
                rec: StepRecord) -> Callable[[], None]:
    """The bounds of the test (step 4): a check raising StepTestAborted when one is crossed."""
    tel = link.telemetry
    limit = st.speed_limit()

    def guard() -> None:
        lp = tel.local
        if time.monotonic() - tel.local_at > 1.0:
            raise StepTestAborted("no LOCAL_POSITION_NED for 1 s")
        speed = math.hypot(lp.vx, lp.vy)
        if speed > limit:
            raise StepTestAborted(f"horizontal speed {speed:.2f} m/s above the limit "
                                  f"{limit:.2f} m/s")
        dist = math.hypot(lp.x - rec.origin[0], lp.y - rec.origin[1])
        if dist > st.max_distance_m:
            raise StepTestAborted(f"{dist:.1f} m from the test start, above the limit "
                                  f"{st.max_distance_m:g} m")
        if not fl.in_our_control(tel.custom_mode):
            raise StepTestAborted(f"the vehicle left {fl.offboard_name}"
                                  f" (mode {fl.mode_name(tel.custom_mode)})")

    return guard


async def _run_steps(st: StepTestSettings, rec: StepRecord, guard: Callable[[], None],
                     streamer: _Streamer, say: Say) -> None:
    """The velocity step, acceleration step and ramp of step 4, each phase start recorded."""
    V, A = st.step_mps, st.accel_mps2
    tel, lead = streamer.link.telemetry, st.follow_delay_s + 1.0 / st.rate_hz
    for name, dur, kind in st.phases():
        say(f"step test: {name} ({dur:.1f} s)")

        def sp(t: float, kind: str = kind) -> tuple:
            if kind == "v":
                return cmd.MASK_VELOCITY, (0, 0, 0), (V, 0, 0), (0, 0, 0)
            if kind == "a":
                return cmd.MASK_ACCELERATION, (0, 0, 0), (0, 0, 0), (A, 0, 0)
            if kind == "r":
                return cmd.MASK_VELOCITY_ACCELERATION, (0, 0, 0), (A * t, 0, 0), (A, 0, 0)
            if kind == "f":
                vf = follow_velocity(tel.local.vx, A, lead)
                rec.follow_sent.append((time.monotonic(), vf))
                return cmd.MASK_VELOCITY_ACCELERATION, (0, 0, 0), (vf, 0, 0), (A, 0, 0)
            return cmd.MASK_VELOCITY, (0, 0, 0), (0, 0, 0), (0, 0, 0)

        t0 = await streamer.run(dur, sp, guard=guard)
        rec.phase_starts.append((name, t0, dur, kind))


async def _drag_test(link: VehicleLink, st: StepTestSettings, rec: StepRecord,
                     guard: Callable[[], None], streamer: _Streamer, say: Say) -> None:
    """Hold, downwind, upwind (module docstring, step 5)."""
    wn, we = st.wind.mean_ned()
    speed = math.hypot(wn, we)
    un, ue = (wn / speed, we / speed) if speed > 0 else (1.0, 0.0)
    V = st.drag_speed_mps
    for name, dur, along in DRAGTEST:
        dur *= st.duration_scale
        say(f"drag test: {name} ({dur:.1f} s)")
        loc = link.telemetry.local
        here = (loc.x, loc.y, loc.z)
        if along == 0.0:
            setpoint = (cmd.MASK_POSITION, here, (0, 0, 0), (0, 0, 0))
        else:
            setpoint = (cmd.MASK_VELOCITY, (0, 0, 0), (along * V * un, along * V * ue, 0.0),
                        (0, 0, 0))
        t0 = await streamer.run(dur, lambda t, s=setpoint: s, guard=guard)
        rec.drag_phases.append((name, t0, dur))


async def _takeoff(link: VehicleLink, fl: Flavour, st: StepTestSettings, alt: Callable[[], float],
                   say: Say) -> None:
    tel = link.telemetry
    if fl.takeoff_in_offboard:
        say("GUIDED, arming, NAV_TAKEOFF (no setpoints until the climb is done) ...")
        await _command(link, mavlink.MAV_CMD_DO_SET_MODE, fl.set_mode_params("offboard"),
                       5.0)
        await _command(link, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, _zeros(1.0),
                       st.arm_timeout_s)
        await _command(link, mavlink.MAV_CMD_NAV_TAKEOFF,
                       fl.takeoff_params(st.altitude_m))
    else:
        g = tel.global_pos
        home_amsl = (g.alt - g.relative_alt) * 1e-3
        say(f"arming, NAV_TAKEOFF to {st.altitude_m:g} m ({home_amsl + st.altitude_m:.1f} m "
            "AMSL) ...")
        await _command(link, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, _zeros(1.0),
                       st.arm_timeout_s)
        await _command(link, mavlink.MAV_CMD_NAV_TAKEOFF,  # NaN yaw/lat/lon: here
                       fl.takeoff_params(home_amsl + st.altitude_m))
    t_end = time.monotonic() + st.takeoff_timeout_s
    last = -1.0
    while alt() < st.altitude_m - 0.3:
        if time.monotonic() > t_end:
            raise ProtocolError(f"system {link.system_id}: altitude {alt():.1f} m, not "
                                f"{st.altitude_m:g} m, {st.takeoff_timeout_s:g} s after "
                                "NAV_TAKEOFF")
        if not tel.armed and time.monotonic() > t_end - st.takeoff_timeout_s + 3.0:
            raise ProtocolError(f"system {link.system_id}: disarmed during the takeoff")
        if time.monotonic() - last > 2.0:
            say(f"  climbing: {alt():.1f} m")
            last = time.monotonic()
        await asyncio.sleep(0.1)
    await asyncio.sleep(1.0)  # the climb carries on a little
    say(f"at {alt():.1f} m")


async def _hold(link: VehicleLink, fl: Flavour, streamer: _Streamer) -> None:
    loc = link.telemetry.local
    here = (loc.x, loc.y, loc.z)
    with contextlib.suppress(StepTestAborted):
        await streamer.run(1.0, lambda t: (cmd.MASK_POSITION, here, (0, 0, 0), (0, 0, 0)))
    if fl.hold_after_stream:
        with contextlib.suppress(ChuaMissionError):
            await _command(link, mavlink.MAV_CMD_DO_SET_MODE, fl.set_mode_params("hold"))


class _Streamer:
    """Setpoints at absolute deadlines t0 + k period (no drift)."""

    def __init__(self, link: VehicleLink, period: float):
        self.link, self.period = link, period

    async def run(self, seconds: float, fn: Callable[[float], tuple],
                  until: Callable[[], bool] | None = None,
                  guard: Callable[[], None] | None = None) -> float:
        t0, k = time.monotonic(), 0
        while True:
            now = time.monotonic()
            t = now - t0
            if t >= seconds - 1e-9 or (until is not None and until()):
                return t0
            if guard is not None:
                guard()
            mask, pos, vel, acc = fn(k * self.period)
            ms = int((now % 4e6) * 1000)
            self.link.send_setpoint(ms, mask, pos, vel, acc)
            k += 1
            await asyncio.sleep(max(0.0, t0 + k * self.period - time.monotonic()))
