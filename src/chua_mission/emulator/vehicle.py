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
  ``mavlink.mission_server.MissionServer`` and ``mavlink.params.ParamServer``; command retries:
  ``mavlink.command.CommandDeduplicator``; offboard timing and type_mask rules:
  ``mavlink.offboard``.
- SET_POSITION_TARGET_LOCAL_NED: type_mask rules in ``setpoints.py``. PX4 (as measured on
  PX4 SIH) accepts OFFBOARD when a valid setpoint arrived within the last COM_OF_LOSS_T
  (TEMPORARILY_REJECTED otherwise) and falls back to AUTO_LOITER (hold) when none arrives for
  COM_OF_LOSS_T [GUIDED is entered at any time; a velocity or acceleration target older than
  GUID_TIMEOUT stops the vehicle, which stays in GUIDED; a setpoint during a NAV_TAKEOFF
  cancels it, and on the ground the vehicle stays there].
- [ArduCopter, as measured in SITL and read in its source: SET_MESSAGE_INTERVAL needs param3
  = 0; HOME is mission item 0 and frames read back as it stores them; auto-disarm
  DISARM_DELAY after arming while on the ground; LOITER without RC descends and lands; the
  optional fault ``fpe=trap`` models SITL's floating-point traps (``flavour.py``)].
- FILE_TRANSFER_PROTOCOL answered at once (``ftp.py``: no files); hostile values bounded
  (``envelope.py``).
- messages whose target_system is neither 0 nor this vehicle's are ignored.

The vehicle is one class in five modules, one concept each: this module (state, input
dispatch, setpoints, the step), ``commands.py`` (COMMAND_LONG/INT and modes), ``control.py``
(failsafes and the control law over ``dynamics.py``), ``services.py`` (mission and parameter
glue), ``telemetry.py`` (HEARTBEAT and streams); ``flavour.py`` holds the PX4 and ArduCopter
mode numbers, constants and measured rules.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass
from typing import Any

from chua_mission.emulator.commands import Commands
from chua_mission.emulator.config import DEFAULT_STREAM_RATES_HZ, VehicleConfig
from chua_mission.emulator.control import Control
from chua_mission.emulator.dynamics import InnerLoop, Limits, PointMass
from chua_mission.emulator.envelope import clamp_state
from chua_mission.emulator.flavour import (  # noqa: F401 (re-exported for tests and users)
    AP_BRAKE,
    AP_GUIDED,
    AP_LAND,
    AP_LOITER,
    AP_STABILIZE,
    PX4_HOLD,
    PX4_LAND,
    PX4_OFFBOARD,
    PX4_POSCTL,
    PX4_TAKEOFF,
    TIMER_EPS,
    px4_custom_mode,
    vehicle_flavour,
)
from chua_mission.emulator.ftp import ftp_reply
from chua_mission.emulator.services import MISSION_FAULT_NAMES, Services
from chua_mission.emulator.setpoints import STOP, Setpoint
from chua_mission.emulator.telemetry import STREAM_IDS, Telemetry
from chua_mission.mavlink import frames
from chua_mission.mavlink.command import CommandDeduplicator
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.mavlink.mission_server import MissionServer
from chua_mission.mavlink.params import ParamChanged, ParamServer
from chua_mission.model.wind import GUST_ALTITUDE_M, GaussMarkov, Gusts
from chua_mission.profiles import lean_authority

Msg = Any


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


class Vehicle(Commands, Control, Services, Telemetry):
    """One emulated vehicle (sans-IO). See the module docstring for what it implements."""

    def __init__(self, config: VehicleConfig):
        self.config = config
        self.system_id = config.system_id
        self.flavour = vehicle_flavour(config.resolved_flavour)  # flavour.VehicleFlavour
        self.profile = config.resolved_profile
        self.dt = config.period_s
        self.tick = 0
        self.body = PointMass(config.initial_position_ned, config.initial_velocity_ned)
        prof = self.profile
        self.limits = Limits(prof.xy_vel_max, prof.z_vel_max_up, prof.z_vel_max_dn,
                             prof.xy_acc_max, prof.z_acc_max)
        self.kinematic = prof.velocity_tracking == "kinematic"
        self.k_v = prof.velocity_loop_gain
        # identified horizontal response
        self.loop = InnerLoop(prof.response, self.dt, prof.disturbance_integral_gain)
        # m/s^2: the lean-angle limit on ArduCopter's hold against the wind (InnerLoop.reject)
        self.lean_max = lean_authority(prof) or math.inf
        self.home = frames.GeoOrigin(*config.home)
        self.yaw = 0.0
        self.rng = random.Random(config.seed)
        self.counters = Counters()
        self.outbox: list[Msg] = []
        self.statustexts: deque[str] = deque(maxlen=100)  # what it announced, newest last
        self._classify = self.flavour.classify
        self._init_mode_state(config)
        self._init_services(config)
        self._init_streams(config)

    def _init_mode_state(self, config: VehicleConfig) -> None:
        """Armed, mode, land detector, setpoint and target at start."""
        self.armed = config.start_mode != "landed"
        self.crashed = False  # the process is gone (fault fpe=trap): silent, deaf
        self.failsafe = False  # a sensor failsafe (force_failsafe): CRITICAL, landing
        # ArduCopter's land detector: True on the ground; while armed and land complete for
        # DISARM_DELAY the vehicle disarms itself, and GUIDED setpoints do not move it
        self.land_complete = config.start_mode == "landed"
        self._ground_since = 0.0  # vehicle time (s) land_complete became true while armed
        self.mode = {"landed": "idle", "hold": "hold", "offboard": "offboard"}[config.start_mode]
        self.setpoint: Setpoint | None = None  # the one being flown in offboard/GUIDED
        self.target: list[float] = list(self.body.p)  # hold/takeoff/land target (NED m)
        self._latency_ticks = int(round(config.latency_s / self.dt))
        self._pending: deque[tuple[int, Setpoint]] = deque()

    def _init_services(self, config: VehicleConfig) -> None:
        """Parameters, offboard stream monitor, mission server and command state."""
        self.params = ParamServer(self._initial_params(), system_id=self.system_id,
                                  validate=self._param_valid, param_error=True)
        # offboard stream tracking in vehicle time (s): PX4 entry rule and COM_OF_LOSS_T, or
        # ArduPilot's GUID_TIMEOUT (shared rules of mavlink/offboard.py)
        timeout = self.offboard_loss_timeout_s + TIMER_EPS
        self.monitor = self.flavour.offboard_monitor(timeout)
        if self.mode == "offboard":
            self.monitor.setpoint(0.0)  # the loss timer runs from t = 0
        self.mission = MissionServer(self.system_id, 1,
                                     fault=MISSION_FAULT_NAMES.get(config.faults.mission),
                                     out_of_sequence=self.flavour.out_of_sequence)
        self._wrong_request_pending = False
        self.mission_events: deque = deque(maxlen=100)  # mission server events, newest last
        self.dedupe = CommandDeduplicator(window=3.0)
        self._in_progress: list[tuple[float, Msg, int]] = []  # (due wall time, cmd, final)
        self._fail_once_done: set[int] = set()

    def _init_streams(self, config: VehicleConfig) -> None:
        """Telemetry stream intervals, estimate noise and wander, wind."""
        prof = self.profile
        # streams: msg id -> (interval s, next due vehicle time)
        self.intervals: dict[int, float] = {}
        self._next_due: dict[int, float] = {}
        rates = dict(DEFAULT_STREAM_RATES_HZ)
        rates.update(config.stream_rates_hz)
        for name, hz in rates.items():
            self._set_interval(STREAM_IDS[name], 1.0 / hz if hz > 0 else -1.0)
        self._next_heartbeat = 0.0
        self._noise = (0.0, 0.0, 0.0)
        # m, estimate error north, east (profile estimate_wander_m)
        self._wander = GaussMarkov(prof.estimate_wander_m, prof.estimate_wander_tau_s, self.rng)
        # the wind this vehicle feels (model/wind.py), stepped once per period; None: calm
        self.gusts = None if config.wind.calm else Gusts(
            config.wind, max(-config.initial_position_ned[2], GUST_ALTITUDE_M),
            config.wind.vehicle_seed(self.system_id))
        self.air = (0.0, 0.0)  # m/s, the air's velocity (north, east) over the last period
        self._flew = False
        self.still = self._still_air()  # the still-air path (Control._still_air) or None
        self._wander_t = 0.0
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
        return self.flavour.custom_mode(self.mode)

    @property
    def landed(self) -> bool:
        return self.body.p[2] >= 0.0 and self.body.v[2] >= 0.0

    @property
    def offboard_loss_timeout_s(self) -> float:
        values = self.params.values
        return float(values.get(self.flavour.offboard_timeout_param,
                                self.profile.offboard_loss_timeout_s))

    MODES = ("idle", "hold", "takeoff", "land", "offboard", "brake")

    def force_mode(self, mode: str) -> None:
        """Put the vehicle in ``mode`` now, as a pilot or failsafe would (tests of a client's
        reaction: a vehicle leaving offboard mid-flight). ``mode``: one of :attr:`MODES`
        (offboard = PX4 OFFBOARD / ArduPilot GUIDED, hold = AUTO.LOITER / LOITER, brake =
        ArduCopter BRAKE only)."""
        if mode not in self.MODES or mode not in self.flavour.custom_modes:
            raise ValueError(f"mode = {mode!r}: must be one of {', '.join(self.MODES)} "
                             "(brake: ArduPilot only)")
        self._enter(mode)

    def force_failsafe(self, texts: tuple[str, ...] = ()) -> None:
        """A sensor failsafe now, as PX4 SIH showed one taking off (2026-12-15, an instance
        whose simulated sensors stalled): STATUSTEXT CRITICAL ``Preflight Fail: No valid data
        from Baro 0`` ... ``Failsafe activated``, HEARTBEAT system_status MAV_STATE_CRITICAL,
        AUTO.LAND, and mode changes refused (``Switching to Hold is currently not
        available``, MAV_RESULT_TEMPORARILY_REJECTED). ArduPilot flavour: the same status and
        LAND (its EKF failsafe), mode changes still accepted."""
        self.failsafe = True
        for text in texts or ("Preflight Fail: No valid data from Baro 0", "Failsafe activated"):
            self._announce(mav.MAV_SEVERITY_CRITICAL, text)
        if self.armed:
            self._enter("land")

    def _announce(self, severity: int, text: str) -> None:
        """Say ``text`` (STATUSTEXT, 50 bytes at most) and record it in ``statustexts``."""
        self.statustexts.append(text)
        self.outbox.append(mav.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0))

    def force_disarm(self) -> None:
        """Disarm now, even in the air (tests: a vehicle disarming mid-flight)."""
        self._disarm()

    def take(self) -> list[Msg]:
        """Messages waiting to be sent (and empties the outbox)."""
        out, self.outbox = self.outbox, []
        return [] if self.crashed else out

    def crash(self, reason: str) -> None:
        """The autopilot process dies: nothing is sent or handled from now on."""
        self.crashed = True
        self.statustexts.append(f"crashed: {reason}")
        self.outbox = []

    # ------------------------------------------------------------------ parameters
    # ------------------------------------------------------------------ input
    def receive(self, msg: Msg, now: float) -> None:
        """Handle one decoded message from a client; ``now`` is wall time (s)."""
        self.counters.received += 1
        if self.crashed:
            return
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
        elif kind == "FILE_TRANSFER_PROTOCOL":
            if msg.target_component in (0, 1) and msg.target_network == 0:
                reply = ftp_reply(msg.payload)
                if reply is not None:
                    self.outbox.append(mav.MAVLink_file_transfer_protocol_message(
                        0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply)))
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            self.outbox.append(mav.MAVLink_timesync_message(int(self.t * 1e9), msg.ts1))

    def is_setpoint_for_me(self, msg: Msg) -> bool:
        """True for a SET_POSITION_TARGET_LOCAL_NED addressed to this vehicle (or to all):
        in lockstep each one advances the vehicle by one period."""
        return (msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED"
                and msg.target_system in (0, self.system_id))

    # ------------------------------------------------------------------ setpoints
    def _on_setpoint(self, msg: Msg) -> None:
        self.counters.setpoints += 1
        if self.flavour.setpoints_only_in_offboard and self.mode not in ("offboard", "takeoff"):
            # ArduCopter handle_message_set_position_target_local_ned: "exit if vehicle is
            # not in Guided mode or Auto-Guided mode" - dropped before anything else
            self.counters.setpoints_rejected += 1
            return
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
            if self.mode == "takeoff" and self.flavour.setpoint_ends_takeoff:
                # ArduCopter GUIDED: a setpoint (or an unusable mask, which re-inits GUIDED)
                # replaces the takeoff: the climb is abandoned where it is; on the ground it
                # stays there (measured on ArduCopter SITL: altitude 0.01 m, disarmed 10 s
                # after arming)
                self.mode = "offboard"
                self.statustexts.append("Takeoff cancelled by a GUIDED setpoint")

    def offboard_ready(self) -> bool:
        """PX4: a valid setpoint arrived within the last COM_OF_LOSS_T (as measured)."""
        return self.monitor.can_enter(self.t)

    # ------------------------------------------------------------------ time
    def step(self) -> None:
        """Advance one control period: failsafes, control, dynamics, then due streams."""
        if self.crashed:
            self.tick += 1
            return
        self._apply_pending()
        self._failsafes()
        if self.gusts is not None:
            self.air = self.gusts.step(self.dt)
        self._control()
        self._sync_still()
        if not clamp_state(self.body.p, self.body.v):
            self.crash("state not finite")  # cannot happen with the bounds; never pack NaN
            self.tick += 1
            return
        self.tick += 1
        self.counters.steps += 1
        self._landing_check()
        self._emit_streams()

    # ------------------------------------------------------------------ protocol timers
    def poll(self, now: float) -> None:
        """Wall-clock protocol timers: mission retries, delayed command results."""
        if self.crashed:
            return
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

