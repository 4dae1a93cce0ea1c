"""The sans-IO emulated vehicle: point-mass dynamics behind a PX4 or ArduPilot MAVLink face.

A :class:`Vehicle` never touches a socket or a clock. It is fed decoded MAVLink messages
(``receive(msg, now)``), advanced by exactly one control period (``step()``), and asked for its
protocol timers (``poll(now)``); everything it wants to send accumulates in ``outbox`` (taken
with ``take()``). ``now`` is the wall time in seconds, used only by protocol timers (mission
retries, command IN_PROGRESS delays) that face a client living on the wall clock; the vehicle's
own time ``t`` (s) is ``tick * period_s`` and drives dynamics, streams, time_boot_ms and the
offboard rules, so a lockstep run is deterministic.

What it shows (PX4 flavour; ArduPilot differences in brackets):

- HEARTBEAT at 1 Hz of vehicle time: MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4 [ARDUPILOTMEGA],
  base_mode = CUSTOM_MODE_ENABLED | armed bit (| AUTO/GUIDED/STABILIZE when flying itself),
  custom_mode in PX4's encoding main_mode << 16 | sub_mode << 24 (OFFBOARD = 6 << 16,
  AUTO_LOITER = 4 << 16 | 3 << 24, AUTO_TAKEOFF = 4 << 16 | 2 << 24, AUTO_LAND = 4 << 16 | 6
  << 24) [ArduCopter mode numbers: STABILIZE 0, GUIDED 4, LOITER 5, LAND 9, BRAKE 17].
- streams at settable rates (MAV_CMD_SET_MESSAGE_INTERVAL): LOCAL_POSITION_NED,
  GLOBAL_POSITION_INT, ATTITUDE, SYS_STATUS, EXTENDED_SYS_STATE, HOME_POSITION, MISSION_CURRENT.
- COMMAND_LONG and COMMAND_INT with COMMAND_ACK: COMPONENT_ARM_DISARM, NAV_TAKEOFF (PX4:
  param7 AMSL, NaN -> MIS_TAKEOFF_ALT; [relative altitude, GUIDED and armed only]), NAV_LAND,
  DO_SET_MODE, SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL, REQUEST_MESSAGE (AUTOPILOT_VERSION,
  HOME_POSITION, any stream), REQUEST_AUTOPILOT_CAPABILITIES; others MAV_RESULT_UNSUPPORTED.
  Retries (confirmation > 0) of a command just executed get the same ACK and are not run again.
- mission upload/download/clear and the parameter protocol: the shared vehicle-side machines
  ``mavlink.mission.MissionServer`` and ``mavlink.params.ParamServer``; command retries:
  ``mavlink.command.CommandDeduplicator``; offboard timing and type_mask rules:
  ``mavlink.offboard``.
- SET_POSITION_TARGET_LOCAL_NED: type_mask rules in ``setpoints.py``. PX4 enters OFFBOARD only
  when valid setpoints have streamed for more than 1 s at 2 Hz or more (no gap over 0.5 s) and
  falls back to AUTO_LOITER (hold) when none arrives for COM_OF_LOSS_T [GUIDED is entered at
  any time; a velocity or acceleration target older than GUID_TIMEOUT stops the vehicle, which
  stays in GUIDED].
- messages whose target_system is neither 0 nor this vehicle's are ignored.

Dynamics (``dynamics.py``): per axis, an axis given a position or velocity is velocity-tracked
(v_cmd = v_sp + K_P (p_sp - p), K_P = 1 /s), either kinematically (profile velocity_tracking
= "kinematic": v = v_cmd) or by a first-order loop a = a_ff + k (v_cmd - v) with k the
profile's velocity_loop_gain; an axis given acceleration only integrates it. Hold, takeoff and
land use the same loops with the autopilot's own targets.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass
from typing import Any

from chua_mission.emulator.config import DEFAULT_STREAM_RATES_HZ, VehicleConfig
from chua_mission.emulator.dynamics import InnerLoop, Limits, PointMass
from chua_mission.emulator.setpoints import STOP, Setpoint, classify_ardupilot, classify_px4
from chua_mission.mavlink import frames, offboard
from chua_mission.mavlink.command import CommandDeduplicator, command_ack_msg, command_params
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.mavlink.mission import MissionCleared, MissionServer, MissionStored
from chua_mission.mavlink.params import ParamChanged, ParamServer

Msg = Any

# fault names of config.FaultConfig.mission -> the shared MissionServer's
MISSION_FAULT_NAMES = {"no-response": "no_response", "first-response-dropped": "drop_first",
                       "wrong-sequence": "wrong_seq", "error-ack": "error_ack",
                       "missing-final-ack": "no_final_ack"}

# PX4 custom_mode encoding main_mode << 16 | sub_mode << 24 and ArduCopter mode numbers: the
# shared definitions of mavlink/offboard.py
PX4_MAIN_POSCTL = offboard.PX4_MAIN["POSCTL"]
PX4_MAIN_ALTCTL = offboard.PX4_MAIN["ALTCTL"]
PX4_MAIN_AUTO = offboard.PX4_MAIN["AUTO"]
PX4_MAIN_OFFBOARD = offboard.PX4_MAIN["OFFBOARD"]
PX4_SUB_TAKEOFF = offboard.PX4_AUTO_SUB["TAKEOFF"]
PX4_SUB_LOITER = offboard.PX4_AUTO_SUB["LOITER"]
PX4_SUB_LAND = offboard.PX4_AUTO_SUB["LAND"]
px4_custom_mode = offboard.px4_custom_mode
PX4_OFFBOARD = offboard.PX4_OFFBOARD
PX4_HOLD = offboard.PX4_HOLD
PX4_TAKEOFF = offboard.PX4_TAKEOFF
PX4_LAND = offboard.PX4_LAND
PX4_POSCTL = offboard.PX4_POSCTL

AP_STABILIZE = offboard.ARDUPILOT_COPTER_MODES["STABILIZE"]
AP_GUIDED = offboard.ARDUPILOT_COPTER_MODES["GUIDED"]
AP_LOITER = offboard.ARDUPILOT_COPTER_MODES["LOITER"]
AP_LAND = offboard.ARDUPILOT_COPTER_MODES["LAND"]
AP_BRAKE = offboard.ARDUPILOT_COPTER_MODES["BRAKE"]
TIMER_EPS = 1e-9  # s, so that an age of exactly the timeout (float ticks) is not yet a loss

STREAM_IDS = {
    "LOCAL_POSITION_NED": mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "GLOBAL_POSITION_INT": mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "ATTITUDE": mav.MAVLINK_MSG_ID_ATTITUDE,
    "SYS_STATUS": mav.MAVLINK_MSG_ID_SYS_STATUS,
    "EXTENDED_SYS_STATE": mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "HOME_POSITION": mav.MAVLINK_MSG_ID_HOME_POSITION,
    "MISSION_CURRENT": mav.MAVLINK_MSG_ID_MISSION_CURRENT,
}
STREAM_NAMES = {v: k for k, v in STREAM_IDS.items()}

CAPABILITIES = (mav.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | mav.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mav.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mav.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mav.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mav.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
SENSORS = (mav.MAV_SYS_STATUS_SENSOR_3D_GYRO | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mav.MAV_SYS_STATUS_SENSOR_3D_MAG | mav.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mav.MAV_SYS_STATUS_SENSOR_GPS | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | mav.MAV_SYS_STATUS_PREARM_CHECK)

K_P = 1.0  # 1/s, position loop gain of hold, takeoff, land and position setpoints
TAKEOFF_SPEED = 1.5  # m/s, MPC_TKO_SPEED (PX4) / ArduCopter's default climb
LAND_SPEED = 0.7  # m/s, MPC_LAND_SPEED
AUTO_XY_SPEED = 5.0  # m/s, horizontal speed limit of hold
DEFAULT_TAKEOFF_ALT = 2.5  # m, MIS_TAKEOFF_ALT
ARM_FORCE_MAGIC = 21196.0
PX4_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255  # v1.14.0 official
AP_VERSION = (4 << 24) | (5 << 16) | (0 << 8) | 255  # v4.5.0 official

# Parameters whose value changes the emulated behaviour: name -> (attribute, scale to SI)
_PX4_LIVE = {
    "MPC_XY_VEL_MAX": ("xy_vel_max", 1.0), "MPC_Z_VEL_MAX_UP": ("z_vel_max_up", 1.0),
    "MPC_Z_VEL_MAX_DN": ("z_vel_max_dn", 1.0), "MPC_ACC_HOR_MAX": ("xy_acc_max", 1.0),
    "MPC_ACC_UP_MAX": ("z_acc_max", 1.0),
}
_AP_LIVE = {
    "WPNAV_SPEED": ("xy_vel_max", 0.01), "WPNAV_SPEED_UP": ("z_vel_max_up", 0.01),
    "WPNAV_SPEED_DN": ("z_vel_max_dn", 0.01), "WPNAV_ACCEL": ("xy_acc_max", 0.01),
    "WPNAV_ACCEL_Z": ("z_acc_max", 0.01),
}


@dataclass
class Counters:
    """What the vehicle saw and did (for tests and benchmarks)."""

    received: int = 0
    ignored_other_target: int = 0
    setpoints: int = 0
    setpoints_rejected: int = 0
    setpoints_applied: int = 0
    commands: int = 0
    command_duplicates: int = 0
    offboard_losses: int = 0
    steps: int = 0


class Vehicle:
    """One emulated vehicle (sans-IO). See the module docstring for what it implements."""

    def __init__(self, config: VehicleConfig):
        self.config = config
        self.system_id = config.system_id
        self.flavour = config.resolved_flavour  # "px4" | "ardupilot"
        self.profile = config.resolved_profile
        self.dt = config.period_s
        self.tick = 0
        self.body = PointMass(config.initial_position_ned, config.initial_velocity_ned)
        prof = self.profile
        self.limits = Limits(prof.xy_vel_max, prof.z_vel_max_up, prof.z_vel_max_dn,
                             prof.xy_acc_max, prof.z_acc_max)
        self.kinematic = prof.velocity_tracking == "kinematic"
        self.k_v = prof.velocity_loop_gain
        self.loop = InnerLoop(prof.response, self.dt)  # identified horizontal response
        self.home = frames.GeoOrigin(*config.home)
        self.yaw = 0.0
        self.rng = random.Random(config.seed)
        self.counters = Counters()
        self.outbox: list[Msg] = []
        self.statustexts: deque[str] = deque(maxlen=100)  # what it announced, newest last
        self._classify = classify_px4 if self.flavour == "px4" else classify_ardupilot

        # mode state
        self.armed = config.start_mode != "landed"
        self.mode = {"landed": "idle", "hold": "hold", "offboard": "offboard"}[config.start_mode]
        self.setpoint: Setpoint | None = None  # the one being flown in offboard/GUIDED
        self.target: list[float] = list(self.body.p)  # hold/takeoff/land target (NED m)
        self._latency_ticks = int(round(config.latency_s / self.dt))
        self._pending: deque[tuple[int, Setpoint]] = deque()
        # services
        self.params = ParamServer(self._initial_params(), system_id=self.system_id)
        # offboard stream tracking in vehicle time (s): PX4 entry rule and COM_OF_LOSS_T, or
        # ArduPilot's GUID_TIMEOUT (shared rules of mavlink/offboard.py)
        timeout = self.offboard_loss_timeout_s + TIMER_EPS
        self.monitor = (offboard.px4_offboard_monitor(timeout) if self.flavour == "px4"
                        else offboard.ardupilot_guided_monitor(timeout))
        if self.mode == "offboard":
            self.monitor.setpoint(0.0)  # the loss timer runs from t = 0
        self.mission = MissionServer(self.system_id, 1,
                                     fault=MISSION_FAULT_NAMES.get(config.faults.mission))
        self._wrong_request_pending = False
        self.mission_events: deque = deque(maxlen=100)  # mission server events, newest last
        self.dedupe = CommandDeduplicator(window=3.0)
        self._in_progress: list[tuple[float, Msg, int]] = []  # (due wall time, cmd, final)
        self._fail_once_done: set[int] = set()

        # streams: msg id -> (interval s, next due vehicle time)
        self.intervals: dict[int, float] = {}
        self._next_due: dict[int, float] = {}
        rates = dict(DEFAULT_STREAM_RATES_HZ)
        rates.update(config.stream_rates_hz)
        for name, hz in rates.items():
            self._set_interval(STREAM_IDS[name], 1.0 / hz if hz > 0 else -1.0)
        self._next_heartbeat = 0.0
        self._noise = (0.0, 0.0, 0.0)
        self._geo_cache: tuple | None = None

    # ------------------------------------------------------------------ public state
    @property
    def t(self) -> float:
        """Vehicle time, s since boot."""
        return self.tick * self.dt

    @property
    def position_ned(self) -> tuple[float, float, float]:
        return tuple(self.body.p)

    @property
    def velocity_ned(self) -> tuple[float, float, float]:
        return tuple(self.body.v)

    @property
    def custom_mode(self) -> int:
        if self.flavour == "px4":
            return {"idle": PX4_HOLD, "hold": PX4_HOLD, "takeoff": PX4_TAKEOFF,
                    "land": PX4_LAND, "offboard": PX4_OFFBOARD, "posctl": PX4_POSCTL
                    }[self.mode]
        return {"idle": AP_STABILIZE, "hold": AP_LOITER, "takeoff": AP_GUIDED,
                "land": AP_LAND, "offboard": AP_GUIDED, "brake": AP_BRAKE}[self.mode]

    @property
    def landed(self) -> bool:
        return self.body.p[2] >= 0.0 and self.body.v[2] >= 0.0

    @property
    def offboard_loss_timeout_s(self) -> float:
        name = "COM_OF_LOSS_T" if self.flavour == "px4" else "GUID_TIMEOUT"
        values = self.params.values
        return float(values.get(name, self.profile.offboard_loss_timeout_s))

    MODES = ("idle", "hold", "takeoff", "land", "offboard")

    def force_mode(self, mode: str) -> None:
        """Put the vehicle in ``mode`` now, as a pilot or failsafe would (tests of a client's
        reaction: a vehicle leaving offboard mid-flight). ``mode``: one of :attr:`MODES`
        (offboard = PX4 OFFBOARD / ArduPilot GUIDED, hold = AUTO.LOITER / LOITER)."""
        if mode not in self.MODES:
            raise ValueError(f"mode = {mode!r}: must be one of {', '.join(self.MODES)}")
        self._enter(mode)

    def force_disarm(self) -> None:
        """Disarm now, even in the air (tests: a vehicle disarming mid-flight)."""
        self._disarm()

    def take(self) -> list[Msg]:
        """Messages waiting to be sent (and empties the outbox)."""
        out, self.outbox = self.outbox, []
        return out

    # ------------------------------------------------------------------ parameters
    def _initial_params(self) -> dict[str, float]:
        values = dict(self.profile.parameters)
        if self.flavour == "px4":
            values.setdefault("COM_OF_LOSS_T", self.profile.offboard_loss_timeout_s)
            values.setdefault("MIS_TAKEOFF_ALT", DEFAULT_TAKEOFF_ALT)
        else:
            values.setdefault("GUID_TIMEOUT", self.profile.offboard_loss_timeout_s)
        return values

    def _param_changed(self, name: str, value: float) -> None:
        if name in ("COM_OF_LOSS_T", "GUID_TIMEOUT") and value > 0:
            self.monitor.loss_timeout_s = value + TIMER_EPS
            if self.flavour == "ardupilot":
                self.monitor.max_gap = value + TIMER_EPS
        live = _PX4_LIVE if self.flavour == "px4" else _AP_LIVE
        if name in live:
            attr, scale = live[name]
            fields = dict(self.limits.__dict__)
            fields[attr] = value * scale if value > 0 else math.inf
            self.limits = Limits(**fields)

    # ------------------------------------------------------------------ input
    def receive(self, msg: Msg, now: float) -> None:
        """Handle one decoded message from a client; ``now`` is wall time (s)."""
        self.counters.received += 1
        target = getattr(msg, "target_system", 0)
        if target not in (0, self.system_id):
            self.counters.ignored_other_target += 1
            return
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self._on_setpoint(msg)
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            if getattr(msg, "target_component", 1) in (0, 1):
                self._on_command(msg, now)
        elif kind.startswith("MISSION_"):
            if kind == "MISSION_COUNT" and self.config.faults.mission == "wrong-sequence":
                self._wrong_request_pending = True
            self._mission_output(self.mission.receive(msg, now))
        elif kind.startswith("PARAM_"):
            out = self.params.receive(msg, now)
            self.outbox.extend(out.send)
            for ev in out.events:
                if isinstance(ev, ParamChanged):
                    self._param_changed(ev.name, ev.value)
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            self.outbox.append(mav.MAVLink_timesync_message(int(self.t * 1e9), msg.ts1))

    def is_setpoint_for_me(self, msg: Msg) -> bool:
        """True for a SET_POSITION_TARGET_LOCAL_NED addressed to this vehicle (or to all):
        in lockstep each one advances the vehicle by one period."""
        return (msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
                and msg.target_system in (0, self.system_id))

    def _mission_output(self, out) -> None:
        if self._wrong_request_pending:
            # fault wrong-sequence, uploads (MockLink's FailWriteRequest0IncorrectSequence):
            # the first item request of the upload asks for the next item instead
            for i, m in enumerate(out.send):
                if m.get_type() == "MISSION_REQUEST_INT":
                    out.send[i] = mav.MAVLink_mission_request_int_message(
                        m.target_system, m.target_component, m.seq + 1, m.mission_type)
                    self._wrong_request_pending = False
                    break
        self.outbox.extend(out.send)
        for ev in out.events:
            self.mission_events.append(ev)
            if isinstance(ev, MissionStored | MissionCleared):
                self.outbox.append(self.mission.mission_current_msg())

    # ------------------------------------------------------------------ setpoints
    def _on_setpoint(self, msg: Msg) -> None:
        self.counters.setpoints += 1
        sp = self._classify(msg)
        if sp is None:
            self.counters.setpoints_rejected += 1
            return
        if sp is STOP:
            self.counters.setpoints_rejected += 1
        else:
            self.monitor.setpoint(self.t)
        self._pending.append((self.tick + self._latency_ticks, sp))
        if self._latency_ticks == 0:
            self._apply_pending()

    def _apply_pending(self) -> None:
        while self._pending and self._pending[0][0] <= self.tick:
            _, sp = self._pending.popleft()
            self.counters.setpoints_applied += 1
            if sp is STOP:
                self.setpoint = Setpoint("stop", tuple(self.body.p), (0.0, 0.0, 0.0),
                                         (None, None, None))
            else:
                self.setpoint = sp
            if sp.yaw is not None:
                self.yaw = sp.yaw

    def offboard_ready(self) -> bool:
        """PX4: setpoints streaming for more than 1 s with no gap over 0.5 s (>= 2 Hz)."""
        return self.monitor.can_enter(self.t)

    # ------------------------------------------------------------------ commands
    def _on_command(self, msg: Msg, now: float) -> None:
        self.counters.commands += 1
        cmd = msg.command
        faults = self.config.faults
        peer = _src(msg)
        for _due, pending, _ in self._in_progress:
            if (pending.command == cmd and _src(pending) == peer
                    and _same_params(command_params(pending), command_params(msg))):
                self.outbox.append(command_ack_msg(msg, mav.MAV_RESULT_IN_PROGRESS))
                return
        # a retry (COMMAND_LONG confirmation > 0; COMMAND_INT has none) of a command just
        # executed gets the same ACK and is not run again; a new command (confirmation 0)
        # always runs, as on PX4, so e.g. OFFBOARD requested again after a failsafe works
        # (both rules are CommandDeduplicator's)
        previous = self.dedupe.check(msg, now)
        if previous is not None:
            self.counters.command_duplicates += 1
            self.outbox.append(previous)
            return
        if faults.commands_affected(cmd):
            if faults.command == "no-ack":
                return
            if faults.command == "fail-once" and cmd not in self._fail_once_done:
                self._fail_once_done.add(cmd)
                self.outbox.append(command_ack_msg(msg, mav.MAV_RESULT_TEMPORARILY_REJECTED))
                return
            if faults.command == "in-progress":
                self.outbox.append(command_ack_msg(msg, mav.MAV_RESULT_IN_PROGRESS))
                self._in_progress.append((now + faults.in_progress_s, msg, 0))
                return
        self._execute(msg, now)

    def _execute(self, msg: Msg, now: float) -> None:
        try:
            result, follow = self._run_command(msg)
        except (ValueError, OverflowError):  # NaN or infinite where an integer is needed
            result, follow = mav.MAV_RESULT_DENIED, []
        ack = command_ack_msg(msg, result)  # progress 0: only meaningful with IN_PROGRESS
        if result == mav.MAV_RESULT_ACCEPTED:
            self.dedupe.record(msg, ack, now)
        self.outbox.append(ack)
        self.outbox.extend(follow)

    def _run_command(self, msg: Msg) -> tuple[int, list[Msg]]:
        """Execute a command; returns (MAV_RESULT, messages to send after the ACK)."""
        cmd = msg.command
        params = command_params(msg)

        def p(_msg: Msg, i: int) -> float:
            return float(params[i - 1])

        if cmd == mav.MAV_CMD_COMPONENT_ARM_DISARM:
            if p(msg, 1) not in (0.0, 1.0):
                return mav.MAV_RESULT_DENIED, []  # param1 must be 1 (arm) or 0 (disarm)
            return self._arm(p(msg, 1) == 1.0, p(msg, 2) == ARM_FORCE_MAGIC), []
        if cmd == mav.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(p(msg, 7)), []
        if cmd == mav.MAV_CMD_NAV_LAND:
            if not self.armed or self.landed:
                return mav.MAV_RESULT_TEMPORARILY_REJECTED, []
            self._enter("land")
            return mav.MAV_RESULT_ACCEPTED, []
        if cmd == mav.MAV_CMD_DO_SET_MODE:
            return self._set_mode(p(msg, 1), p(msg, 2), p(msg, 3)), []
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid = int(p(msg, 1))
            if mid not in STREAM_NAMES:
                return mav.MAV_RESULT_DENIED, []
            us = p(msg, 2)
            if us == 0:
                hz = DEFAULT_STREAM_RATES_HZ[STREAM_NAMES[mid]]
                interval = 1.0 / hz if hz > 0 else -1.0
            else:
                interval = -1.0 if us < 0 else us * 1e-6
            self._set_interval(mid, interval)
            return mav.MAV_RESULT_ACCEPTED, []
        if cmd == mav.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p(msg, 1))
            interval = self.intervals.get(mid)
            if mid == mav.MAVLINK_MSG_ID_HEARTBEAT:
                interval = 1.0
            if interval is None:
                return mav.MAV_RESULT_DENIED, []
            us = -1 if interval < 0 else int(round(interval * 1e6))
            return mav.MAV_RESULT_ACCEPTED, [mav.MAVLink_message_interval_message(mid, us)]
        if cmd == mav.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p(msg, 1))
            out = self._requested(mid)
            return (mav.MAV_RESULT_ACCEPTED, out) if out else (mav.MAV_RESULT_DENIED, [])
        if cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return mav.MAV_RESULT_ACCEPTED, [self._autopilot_version()]
        return mav.MAV_RESULT_UNSUPPORTED, []

    def _requested(self, mid: int) -> list[Msg]:
        if mid == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return [self._autopilot_version()]
        if mid == mav.MAVLINK_MSG_ID_HEARTBEAT:
            return [self._heartbeat()]
        if mid in STREAM_NAMES:
            return [self._stream_message(mid)]
        return []

    def _arm(self, arm: bool, force: bool) -> int:
        if arm:
            self.armed = True
            return mav.MAV_RESULT_ACCEPTED
        if not self.armed:
            return mav.MAV_RESULT_ACCEPTED
        if not self.landed and not force:
            return mav.MAV_RESULT_DENIED  # PX4 refuses to disarm in the air without force
        self._disarm()
        return mav.MAV_RESULT_ACCEPTED

    def _disarm(self) -> None:
        self.armed = False
        if self.mode in ("takeoff", "land", "hold"):
            self.mode = "idle"

    def _takeoff(self, alt_param: float) -> int:
        if not self.armed:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        if self.flavour == "px4":
            if math.isnan(alt_param):
                rel = float(self.params.values.get("MIS_TAKEOFF_ALT", DEFAULT_TAKEOFF_ALT))
            else:
                rel = alt_param - self.home.alt_m  # PX4: param7 is AMSL
        else:
            if self.mode != "offboard":
                return mav.MAV_RESULT_TEMPORARILY_REJECTED  # ArduCopter: GUIDED only
            rel = alt_param if math.isfinite(alt_param) else DEFAULT_TAKEOFF_ALT
        if not rel > 0:
            return mav.MAV_RESULT_DENIED
        p = self.body.p
        self.target = [p[0], p[1], -rel]
        self.mode = "takeoff"
        return mav.MAV_RESULT_ACCEPTED

    def _set_mode(self, base: float, custom: float, sub: float) -> int:
        if not int(base) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mav.MAV_RESULT_DENIED
        main = int(custom)
        if self.flavour == "px4":
            if main == PX4_MAIN_OFFBOARD:
                if not self.offboard_ready():
                    self.statustexts.append("Offboard not ready: stream setpoints first")
                    return mav.MAV_RESULT_TEMPORARILY_REJECTED
                self._enter("offboard")
                return mav.MAV_RESULT_ACCEPTED
            if main == PX4_MAIN_AUTO and int(sub) == PX4_SUB_LOITER:
                self._enter("hold" if self.armed else "idle")
                return mav.MAV_RESULT_ACCEPTED
            if main == PX4_MAIN_AUTO and int(sub) == PX4_SUB_LAND:
                if not self.armed:
                    return mav.MAV_RESULT_TEMPORARILY_REJECTED
                self._enter("land")
                return mav.MAV_RESULT_ACCEPTED
            if main == PX4_MAIN_AUTO and int(sub) == PX4_SUB_TAKEOFF:
                return self._takeoff(math.nan)
            if main in (PX4_MAIN_POSCTL, PX4_MAIN_ALTCTL):  # behave as a position hold
                self._enter("posctl" if self.armed else "idle")
                return mav.MAV_RESULT_ACCEPTED
            return mav.MAV_RESULT_DENIED
        if main == AP_GUIDED:
            self._enter("offboard")
            return mav.MAV_RESULT_ACCEPTED
        if main in (AP_LOITER, AP_BRAKE):
            self._enter(("hold" if main == AP_LOITER else "brake") if self.armed else "idle")
            return mav.MAV_RESULT_ACCEPTED
        if main == AP_LAND:
            self._enter("land" if self.armed else "idle")
            return mav.MAV_RESULT_ACCEPTED
        if main == AP_STABILIZE:
            self._enter("idle" if self.landed else "hold")
            return mav.MAV_RESULT_ACCEPTED
        return mav.MAV_RESULT_DENIED

    def _enter(self, mode: str) -> None:
        p = self.body.p
        if mode in ("hold", "posctl", "brake"):
            self.target = [p[0], p[1], p[2]]
        elif mode == "land":
            self.target = [p[0], p[1], 0.0]
        elif mode == "offboard":
            if self.flavour == "ardupilot" and (self.setpoint is None
                                                or self.setpoint.kind == "stop"):
                self.setpoint = Setpoint("stop", tuple(p), (0.0, 0.0, 0.0), (None, None, None))
        self.mode = mode

    # ------------------------------------------------------------------ time
    def step(self) -> None:
        """Advance one control period: failsafes, control, dynamics, then due streams."""
        self._apply_pending()
        self._failsafes()
        self._control()
        self.tick += 1
        self.counters.steps += 1
        self._landing_check()
        self._emit_streams()

    def _failsafes(self) -> None:
        if self.mode != "offboard":
            return
        if not self.monitor.lost(self.t):
            return
        if self.flavour == "px4":
            self.counters.offboard_losses += 1
            self.statustexts.append("Offboard lost: holding")
            self.outbox.append(mav.MAVLink_statustext_message(
                mav.MAV_SEVERITY_WARNING, b"Failsafe: offboard lost, holding", 0, 0))
            self._enter("hold" if self.armed else "idle")
        elif self.setpoint is not None and self.setpoint.times_out and \
                self.setpoint.kind != "stop":
            self.counters.offboard_losses += 1
            self.statustexts.append("Guided timeout: stopping")
            p = self.body.p
            self.setpoint = Setpoint("stop", (p[0], p[1], p[2]), (0.0, 0.0, 0.0),
                                     (None, None, None))

    def _control(self) -> None:
        body = self.body
        dt = self.dt
        if not self.armed:
            body.stop()
            return
        mode = self.mode
        if mode == "offboard":
            sp = self.setpoint
            if sp is None:  # no setpoint yet: coast on the initial velocity
                body.step_acceleration(0.0, 0.0, 0.0, dt, self.limits)
                return
            self._fly(sp.pos, sp.vel, sp.acc, math.inf, math.inf, math.inf)
            if sp.yaw_rate is not None and sp.yaw is None:
                self.yaw = (self.yaw + sp.yaw_rate * dt + math.pi) % (2 * math.pi) - math.pi
            return
        if mode == "idle":
            if self.landed:
                body.stop()
                return
            mode = "hold"
        tgt = self.target
        if mode in ("hold", "posctl", "brake"):
            self._fly(tuple(tgt), (0.0, 0.0, 0.0), (None, None, None), AUTO_XY_SPEED,
                      TAKEOFF_SPEED, LAND_SPEED * 2)
        elif mode == "takeoff":
            self._fly(tuple(tgt), (0.0, 0.0, 0.0), (None, None, None), AUTO_XY_SPEED,
                      TAKEOFF_SPEED, LAND_SPEED * 2)
        elif mode == "land":
            self._fly((tgt[0], tgt[1], None), (0.0, 0.0, LAND_SPEED), (None, None, None),
                      AUTO_XY_SPEED, TAKEOFF_SPEED, LAND_SPEED)

    def _fly(self, pos: tuple, vel: tuple, acc: tuple, xy_max: float, up_max: float,
             dn_max: float) -> None:
        """Per-axis control law of the module docstring, then one dynamics step."""
        p = self.body.p
        v = self.body.v
        vcmd: list[float | None] = [None, None, None]
        a = [0.0, 0.0, 0.0]
        for i in range(3):
            pi, vi, ai = pos[i], vel[i], acc[i]
            if pi is not None or vi is not None:
                c = 0.0 if vi is None else vi
                if pi is not None:
                    c += K_P * (pi - p[i])
                vcmd[i] = c
            if ai is not None:
                a[i] = ai
        # autopilot mode speed limits on the commanded velocity
        if xy_max != math.inf and vcmd[0] is not None and vcmd[1] is not None:
            n = math.hypot(vcmd[0], vcmd[1])
            if n > xy_max:
                vcmd[0] *= xy_max / n
                vcmd[1] *= xy_max / n
        if vcmd[2] is not None:
            vcmd[2] = min(max(vcmd[2], -up_max), dn_max)
        if self.kinematic:
            kin = vcmd
        else:
            kin = [None, None, None]
            a[0], a[1] = self.loop.horizontal(vcmd[0], vcmd[1], a[0], a[1], v)
            if vcmd[2] is not None:
                a[2] += self.k_v * (vcmd[2] - v[2])
        self.body.step(a, kin, self.dt, self.limits)

    def _landing_check(self) -> None:
        if self.mode == "takeoff":
            if abs(self.body.p[2] - self.target[2]) < 0.05:
                if self.flavour == "px4":
                    self._enter("hold")
                else:
                    p = self.body.p
                    self.mode = "offboard"
                    self.monitor.setpoint(self.t)
                    self.setpoint = Setpoint("position", (p[0], p[1], self.target[2]),
                                             (None, None, None), (None, None, None))
        elif self.mode == "land" and self.body.p[2] >= 0.0:
            self.body.stop()
            self._disarm()  # PX4 and ArduCopter disarm on their own after landing

    # ------------------------------------------------------------------ protocol timers
    def poll(self, now: float) -> None:
        """Wall-clock protocol timers: mission retries, delayed command results."""
        deadline = self.mission.deadline
        if deadline is not None and now >= deadline:
            self._mission_output(self.mission.poll(now))
        if self._in_progress:
            keep = []
            for due, msg, _ in self._in_progress:
                if now >= due:
                    self._execute(msg, now)
                else:
                    keep.append((due, msg, 0))
            self._in_progress = keep

    # ------------------------------------------------------------------ streams
    def _set_interval(self, mid: int, interval: float) -> None:
        self.intervals[mid] = interval
        self._next_due[mid] = self.t if interval > 0 else math.inf

    def _emit_streams(self) -> None:
        t = self.t + 1e-9
        if t >= self._next_heartbeat:
            self.outbox.append(self._heartbeat())
            self._next_heartbeat += 1.0
            if self._next_heartbeat < t:
                self._next_heartbeat = t + 1.0
        if self.config.position_noise_m > 0:
            s = self.config.position_noise_m
            g = self.rng.gauss
            self._noise = (g(0.0, s), g(0.0, s), g(0.0, s))
        for mid, due in self._next_due.items():
            if t >= due:
                self.outbox.append(self._stream_message(mid))
                interval = self.intervals[mid]
                due += interval
                self._next_due[mid] = due if due > t else t - 1e-9 + interval

    def initial_messages(self) -> list[Msg]:
        """What a vehicle sends when a client first appears: a heartbeat and its state."""
        out = [self._heartbeat()]
        for mid in (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
            if self.intervals.get(mid, -1) > 0:
                out.append(self._stream_message(mid))
        return out

    def _heartbeat(self) -> Msg:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            base |= mav.MAV_MODE_FLAG_SAFETY_ARMED
        if self.mode in ("offboard", "hold", "takeoff", "land", "brake"):
            base |= (mav.MAV_MODE_FLAG_AUTO_ENABLED | mav.MAV_MODE_FLAG_GUIDED_ENABLED
                     | mav.MAV_MODE_FLAG_STABILIZE_ENABLED)
        autopilot = (mav.MAV_AUTOPILOT_PX4 if self.flavour == "px4"
                     else mav.MAV_AUTOPILOT_ARDUPILOTMEGA)
        status = mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY
        return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, autopilot, base,
                                             self.custom_mode, status, 3)

    def _autopilot_version(self) -> Msg:
        version = PX4_VERSION if self.flavour == "px4" else AP_VERSION
        return mav.MAVLink_autopilot_version_message(
            CAPABILITIES, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
            0x43480000 + self.system_id, [0] * 18)

    def _time_boot_ms(self) -> int:
        return int(round(self.t * 1000.0)) & 0xFFFFFFFF

    def _stream_message(self, mid: int) -> Msg:
        p, v = self.body.p, self.body.v
        if mid == mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            n = self._noise
            return mav.MAVLink_local_position_ned_message(
                self._time_boot_ms(), p[0] + n[0], p[1] + n[1], p[2] + n[2], v[0], v[1], v[2])
        if mid == mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return self._global_position()
        if mid == mav.MAVLINK_MSG_ID_ATTITUDE:
            a = self.body.a
            cy, sy = math.cos(self.yaw), math.sin(self.yaw)
            # small-angle tilt that produces the horizontal acceleration (body axes)
            ax_b = cy * a[0] + sy * a[1]
            ay_b = -sy * a[0] + cy * a[1]
            pitch = -math.atan2(ax_b, 9.80665)
            roll = math.atan2(ay_b, 9.80665)
            return mav.MAVLink_attitude_message(self._time_boot_ms(), roll, pitch, self.yaw,
                                                0.0, 0.0, 0.0)
        if mid == mav.MAVLINK_MSG_ID_SYS_STATUS:
            drop = int(round(self.config.faults.link_loss * 10000))
            return mav.MAVLink_sys_status_message(SENSORS, SENSORS, SENSORS, 100, 16200, 500,
                                                  100, drop, 0, 0, 0, 0, 0, 0, 0, 0)
        if mid == mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            if self.mode == "takeoff":
                state = mav.MAV_LANDED_STATE_TAKEOFF
            elif self.mode == "land":
                state = mav.MAV_LANDED_STATE_LANDING
            elif self.landed:
                state = mav.MAV_LANDED_STATE_ON_GROUND
            else:
                state = mav.MAV_LANDED_STATE_IN_AIR
            return mav.MAVLink_extended_sys_state_message(mav.MAV_VTOL_STATE_UNDEFINED, state)
        if mid == mav.MAVLINK_MSG_ID_HOME_POSITION:
            h = self.home
            return mav.MAVLink_home_position_message(
                frames.deg_to_e7(h.lat_deg), frames.deg_to_e7(h.lon_deg),
                int(round(h.alt_m * 1000)), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                int(round(self.t * 1e6)))
        if mid == mav.MAVLINK_MSG_ID_MISSION_CURRENT:
            return self.mission.mission_current_msg()
        raise KeyError(mid)

    def _global_position(self) -> Msg:
        """GLOBAL_POSITION_INT of the (noisy) NED state, through ``mavlink.frames``.

        frames.ned_to_geodetic costs about 35 us, too much at 50 Hz x 30 vehicles. It is
        evaluated exactly at a reference point, with its first-order expansion there (the
        Jacobian from frames.ned_to_geodetic at +1 m along each axis); positions within
        GEO_RELINEARISE_M of the reference use the expansion, further ones move the reference.
        The neglected second-order term is about r^2 / R = 1.6e-5 m at r = 10 m, far below the
        1.1 cm resolution of degE7.
        """
        p, v, n = self.body.p, self.body.v, self._noise
        q = (p[0] + n[0], p[1] + n[1], p[2] + n[2])
        ref = self._geo_cache
        if ref is None or max(abs(q[0] - ref[0][0]), abs(q[1] - ref[0][1]),
                              abs(q[2] - ref[0][2])) > GEO_RELINEARISE_M:
            ref = self._geo_cache = _geo_reference(q, self.home)
        r0, g0, jac = ref
        d = (q[0] - r0[0], q[1] - r0[1], q[2] - r0[2])
        lat = g0[0] + jac[0][0] * d[0] + jac[0][1] * d[1] + jac[0][2] * d[2]
        lon = g0[1] + jac[1][0] * d[0] + jac[1][1] * d[1] + jac[1][2] * d[2]
        alt = g0[2] + jac[2][0] * d[0] + jac[2][1] * d[1] + jac[2][2] * d[2]
        hdg = int(round(math.degrees(self.yaw) % 360.0 * 100.0)) % 36000
        return mav.MAVLink_global_position_int_message(
            self._time_boot_ms(), int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round(alt * 1000.0)), int(round(-q[2] * 1000.0)),
            _cms(v[0]), _cms(v[1]), _cms(v[2]), hdg)


GEO_RELINEARISE_M = 10.0  # m, see Vehicle._global_position


def _geo_reference(q: tuple[float, float, float], home: frames.GeoOrigin) -> tuple:
    """(point, (lat, lon, alt) there, Jacobian d(lat, lon, alt)/d(n, e, d)) via frames."""
    g0 = tuple(float(x) for x in frames.ned_to_geodetic(q, home))
    jac = [[0.0] * 3 for _ in range(3)]
    for axis in range(3):
        qq = list(q)
        qq[axis] += 1.0
        g1 = frames.ned_to_geodetic(tuple(qq), home)
        for k in range(3):
            jac[k][axis] = float(g1[k]) - g0[k]
    return (q, g0, jac)


def _src(msg: Msg) -> tuple[int, int]:
    return (msg.get_srcSystem(), msg.get_srcComponent())


def _same_params(a: tuple, b: tuple) -> bool:
    return all(x == y or (x != x and y != y) for x, y in zip(a, b, strict=True))


def _cms(v: float) -> int:
    return max(-32768, min(32767, int(round(v * 100.0))))
