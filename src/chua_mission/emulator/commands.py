"""Commands of the emulated vehicle: COMMAND_LONG / COMMAND_INT in, COMMAND_ACK out.

:class:`Commands` is a mixin of :class:`~chua_mission.emulator.vehicle.Vehicle`: injected
command faults (no-ack, fail-once, in-progress, denied-once), retries (``mavlink.command.
CommandDeduplicator``), and the commands themselves: COMPONENT_ARM_DISARM, NAV_TAKEOFF,
NAV_LAND, DO_SET_MODE, SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL, REQUEST_MESSAGE,
REQUEST_AUTOPILOT_CAPABILITIES (others MAV_RESULT_UNSUPPORTED), and the mode changes they make.
"""

from __future__ import annotations

import math
from typing import Any

from chua_mission.emulator.config import DEFAULT_STREAM_RATES_HZ
from chua_mission.emulator.flavour import (
    AP_BRAKE,
    AP_GUIDED,
    AP_LAND,
    AP_LOITER,
    AP_STABILIZE,
    ARM_FORCE_MAGIC,
    DEFAULT_TAKEOFF_ALT,
    PX4_MAIN_ALTCTL,
    PX4_MAIN_AUTO,
    PX4_MAIN_OFFBOARD,
    PX4_MAIN_POSCTL,
    PX4_SUB_LAND,
    PX4_SUB_LOITER,
    PX4_SUB_TAKEOFF,
)
from chua_mission.emulator.setpoints import Setpoint
from chua_mission.emulator.telemetry import STREAM_NAMES
from chua_mission.mavlink.command import command_ack_msg, command_params
from chua_mission.mavlink.dialect import mavlink as mav

Msg = Any
MAX_TAKEOFF_ALT_M = 10_000.0  # m above home: NAV_TAKEOFF beyond this is DENIED


class Commands:
    """Command handling of a :class:`~chua_mission.emulator.vehicle.Vehicle` (mixin)."""

    def _on_command(self, msg: Msg, now: float) -> None:
        self.counters.commands += 1
        cmd = msg.command
        faults = self.config.faults
        if faults.fpe_trap and self.flavour.compared_params:
            params = command_params(msg)
            compared = self.flavour.compared_params.get(cmd, ())
            if any(params[i - 1] != params[i - 1] for i in compared):
                # ArduCopter SITL with SIM_FLOAT_EXCEPT 1: "Floating point exception -
                # aborting", no COMMAND_ACK, the process is gone (measured)
                self.crash(f"floating point exception: NaN in a compared param of command "
                           f"{cmd}")
                return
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
            if faults.command in ("fail-once", "denied-once") and \
                    cmd not in self._fail_once_done:
                self._fail_once_done.add(cmd)
                self.outbox.append(command_ack_msg(
                    msg, mav.MAV_RESULT_TEMPORARILY_REJECTED if faults.command == "fail-once"
                    else mav.MAV_RESULT_DENIED))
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
            if self.flavour.interval_param3_zero and not p(msg, 3) == 0.0:
                # ArduPilot GCS_Common handle_command_set_message_interval: param3 (response
                # target) must be 0, `if (!is_zero(packet.param3)) return DENIED`; NaN is not
                # zero; param4..7 are ignored (measured on ArduCopter SITL, no-fpe.parm)
                return mav.MAV_RESULT_DENIED, []
            mid = int(p(msg, 1))
            if mid == mav.MAVLINK_MSG_ID_HEARTBEAT and self.flavour.heartbeat_rate_fixed:
                # PX4 (measured on SIH): HEARTBEAT stays at 1 Hz on the client link, FAILED
                return mav.MAV_RESULT_FAILED, []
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
            if not self.armed:
                self.armed = True
                self.land_complete = self.landed
                self._ground_since = self.t  # ArduCopter's auto-disarm timer starts
            return mav.MAV_RESULT_ACCEPTED
        if not self.armed:
            return mav.MAV_RESULT_ACCEPTED
        if not self.landed and not force:
            return mav.MAV_RESULT_DENIED  # PX4 refuses to disarm in the air without force
        self._disarm()
        return mav.MAV_RESULT_ACCEPTED

    def _disarm(self) -> None:
        self.armed = False
        self.land_complete = self.landed
        if self.mode in ("takeoff", "land", "hold"):
            self.mode = "idle"

    def _takeoff(self, alt_param: float) -> int:
        if not self.armed:
            return mav.MAV_RESULT_TEMPORARILY_REJECTED
        family = self.flavour.family
        if family.takeoff_in_offboard and self.mode != "offboard":
            return mav.MAV_RESULT_TEMPORARILY_REJECTED  # ArduCopter: GUIDED only
        if family.takeoff_above_home:
            rel = alt_param  # ArduCopter: param7 is the altitude above home, required
        elif math.isnan(alt_param):  # PX4: NaN = MIS_TAKEOFF_ALT (MAV_CMD_NAV_TAKEOFF spec)
            rel = float(self.params.values.get(self.flavour.takeoff_alt_param,
                                               DEFAULT_TAKEOFF_ALT))
        else:
            rel = alt_param - self.home.alt_m  # PX4: param7 is AMSL
        # finite, above the vehicle, and at most MAX_TAKEOFF_ALT_M above home (the emulator's
        # own plausibility bound: +inf or 1e30 m would climb forever)
        if not (math.isfinite(rel) and 0 < rel <= MAX_TAKEOFF_ALT_M):
            self.statustexts.append(f"Takeoff altitude {rel!r} m above home refused: must be "
                                    f"finite, > 0 and <= {MAX_TAKEOFF_ALT_M:g} m")
            return mav.MAV_RESULT_DENIED
        p = self.body.p
        self.target = [p[0], p[1], -rel]
        self.mode = "takeoff"
        return mav.MAV_RESULT_ACCEPTED

    def _set_mode(self, base: float, custom: float, sub: float) -> int:
        if not int(base) & mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return mav.MAV_RESULT_DENIED
        main = int(custom)
        if self.flavour.main_sub_modes:
            if self.failsafe:  # the failsafe's LAND holds the vehicle (measured on PX4 SIH)
                self._announce(mav.MAV_SEVERITY_CRITICAL,
                               "Switching to Hold is currently not available")
                return mav.MAV_RESULT_TEMPORARILY_REJECTED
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
            if self.mode not in ("offboard", "takeoff"):  # Copter::set_mode: same mode, no-op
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
        elif mode == "offboard" and self.flavour.offboard_entry_stops and self.mode not in (
                "offboard", "takeoff"):
            # entering GUIDED (ModeGuided::init): hold where it is until a setpoint arrives
            self.setpoint = Setpoint("stop", tuple(p), (0.0, 0.0, 0.0), (None, None, None))
            self._pending.clear()
        self.mode = mode


def _src(msg: Msg) -> tuple[int, int]:
    return (msg.get_srcSystem(), msg.get_srcComponent())


def _same_params(a: tuple, b: tuple) -> bool:
    return all(x == y or (x != x and y != y) for x, y in zip(a, b, strict=True))

