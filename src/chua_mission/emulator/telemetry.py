"""Telemetry of the emulated vehicle: HEARTBEAT, the streams and their rates, packed values.

:class:`Telemetry` is a mixin of :class:`~chua_mission.emulator.vehicle.Vehicle`: it reads the
vehicle's state (``body``, ``mode``, ``armed``, ``yaw``, ``home``, ``t``) and appends the due
messages to ``outbox``. Streams run at settable rates (MAV_CMD_SET_MESSAGE_INTERVAL) in
vehicle time; HEARTBEAT at 1 Hz.
"""

from __future__ import annotations

import math
from typing import Any

from chua_mission.emulator.envelope import int32
from chua_mission.mavlink import frames
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.mavlink.frames import G0
from chua_mission.model.wind import airframe_drag

Msg = Any

STREAM_IDS = {
    "LOCAL_POSITION_NED": mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "GLOBAL_POSITION_INT": mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "ATTITUDE": mav.MAVLINK_MSG_ID_ATTITUDE,
    "SYS_STATUS": mav.MAVLINK_MSG_ID_SYS_STATUS,
    "EXTENDED_SYS_STATE": mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "HOME_POSITION": mav.MAVLINK_MSG_ID_HOME_POSITION,
    "MISSION_CURRENT": mav.MAVLINK_MSG_ID_MISSION_CURRENT,
    # what PX4 SIH's companion instance streams at 50 Hz beside LOCAL_POSITION_NED (measured
    # on an agent's link); off unless asked for (VehicleConfig.stream_rates_hz)
    "ATTITUDE_QUATERNION": mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    "ATTITUDE_TARGET": mav.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    "POSITION_TARGET_LOCAL_NED": mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    "SERVO_OUTPUT_RAW": mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
}
PX4_COMPANION_STREAMS_HZ = {"ATTITUDE": 50.0, "ATTITUDE_QUATERNION": 50.0,
                            "ATTITUDE_TARGET": 50.0, "POSITION_TARGET_LOCAL_NED": 50.0,
                            "SERVO_OUTPUT_RAW": 50.0}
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



class Telemetry:
    """Streams and HEARTBEAT of a :class:`~chua_mission.emulator.vehicle.Vehicle` (mixin)."""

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
        noise = [0.0, 0.0, 0.0]
        if self.config.position_noise_m > 0:
            s = self.config.position_noise_m
            g = self.rng.gauss
            noise = [g(0.0, s), g(0.0, s), g(0.0, s)]
        sw = self.profile.estimate_wander_m
        if sw > 0:  # first-order Gauss-Markov estimate error, north and east
            dt = max(t - self._wander_t, 0.0)
            self._wander_t = t
            w = self._wander.step(dt)
            noise[0] += w[0]
            noise[1] += w[1]
        if self.config.position_noise_m > 0 or sw > 0:
            self._noise = tuple(noise)
        for mid, due in self._next_due.items():
            if t >= due:
                self.outbox.append(self._stream_message(mid))
                interval = self.intervals[mid]
                due += interval
                self._next_due[mid] = due if due > t else t - 1e-9 + interval

    def initial_messages(self) -> list[Msg]:
        """What a vehicle sends when a client first appears: a heartbeat and its state."""
        if self.crashed:
            return []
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
        autopilot = self.flavour.autopilot
        status = mav.MAV_STATE_CRITICAL if self.failsafe else \
            mav.MAV_STATE_ACTIVE if self.armed else mav.MAV_STATE_STANDBY
        return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, autopilot, base,
                                             self.custom_mode, status, 3)

    def _autopilot_version(self) -> Msg:
        version = self.flavour.version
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
            roll, pitch = self._tilt()
            return mav.MAVLink_attitude_message(self._time_boot_ms(), roll, pitch, self.yaw,
                                                0.0, 0.0, 0.0)
        if mid == mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return mav.MAVLink_attitude_quaternion_message(self._time_boot_ms(),
                                                           *self._quaternion(), 0.0, 0.0, 0.0)
        if mid == mav.MAVLINK_MSG_ID_ATTITUDE_TARGET:  # hover thrust, the attitude flown
            return mav.MAVLink_attitude_target_message(self._time_boot_ms(), 0,
                                                       self._quaternion(), 0.0, 0.0, 0.0, 0.5)
        if mid == mav.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED:
            sp = self.setpoint
            pos = sp.pos if sp is not None else tuple(self.target)
            vel = sp.vel if sp is not None else (0.0, 0.0, 0.0)
            acc = sp.acc if sp is not None else (0.0, 0.0, 0.0)
            f = [math.nan if x is None else float(x) for x in (*pos, *vel, *acc)]
            return mav.MAVLink_position_target_local_ned_message(
                self._time_boot_ms(), mav.MAV_FRAME_LOCAL_NED, 0, *f, self.yaw, 0.0)
        if mid == mav.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:  # four motors at hover
            pwm = 1500 if self.armed else 1000
            return mav.MAVLink_servo_output_raw_message(int(round(self.t * 1e6)) & 0xFFFFFFFF,
                                                        0, pwm, pwm, pwm, pwm, 0, 0, 0, 0)
        if mid == mav.MAVLINK_MSG_ID_SYS_STATUS:
            drop = int(round(self.config.faults.link_loss * 10000))
            sick = self.config.faults.unhealthy
            have = SENSORS | (sick[0] if sick is not None else 0)
            health = have & ~sick[0] if sick is not None and sick[1] <= self.t < sick[2] \
                else have
            return mav.MAVLink_sys_status_message(have, have, health, 100, 16200, 500,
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

    def _tilt(self) -> tuple[float, float]:
        """(roll, pitch), rad: the tilt whose thrust gives the vehicle's horizontal
        acceleration less the airframe drag at its velocity relative to the air (the
        profile's ``air_drag_per_*``, model/wind.py; the inverse of
        ``frames.tilt_acceleration_ned``): a vehicle holding against the wind, or flying
        through still air, leans as a real one does; on the ground it is level."""
        a, v, air = self.body.a, self.body.v, self.air
        prof = self.profile
        if not self.armed or self.landed:
            dn = de = 0.0
        else:
            dn, de = airframe_drag(prof.air_drag_per_s, prof.air_drag_per_m, v[0] - air[0],
                                   v[1] - air[1])
        an, ae = a[0] - dn, a[1] - de
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)
        ax_b = cy * an + sy * ae
        ay_b = -sy * an + cy * ae
        pitch = -math.atan2(ax_b, G0)
        return math.atan2(ay_b * math.cos(pitch), G0), pitch

    def _quaternion(self) -> list[float]:
        """The attitude (roll, pitch, yaw; ZYX) as w, x, y, z."""
        roll, pitch = self._tilt()
        cr, sr = math.cos(roll / 2), math.sin(roll / 2)
        cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
        cy, sy = math.cos(self.yaw / 2), math.sin(self.yaw / 2)
        return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]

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
        lat = min(max(lat, -90.0), 90.0)
        lon = (lon + 180.0) % 360.0 - 180.0
        return mav.MAVLink_global_position_int_message(
            self._time_boot_ms(), int32(lat * 1e7), int32(lon * 1e7),
            int32(alt * 1000.0), int32(-q[2] * 1000.0),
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



def _cms(v: float) -> int:
    if not math.isfinite(v):
        return 0
    return max(-32768, min(32767, int(round(v * 100.0))))
