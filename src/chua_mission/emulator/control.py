"""Flight control of the emulated vehicle: failsafes, the per-axis control law, landing.

:class:`Control` is a mixin of :class:`~chua_mission.emulator.vehicle.Vehicle`. Per axis, an
axis given a position or velocity is velocity-tracked (v_cmd = v_sp + K_P (p_sp - p); an
ArduPilot-flavoured vehicle's horizontal position error beyond a / K_P^2 through ArduCopter's
square-root law instead, :func:`sqrt_gain`), either kinematically or by a first-order loop
a = a_ff + k (v_cmd - v) (horizontally the profile's
identified response, ``dynamics.InnerLoop``: dead time, drag, gains, limits); an axis given
acceleration only integrates it (``dynamics.PointMass``). Hold, takeoff and land use the same
loops with the autopilot's own targets. Wind (the vehicle config's ``wind``) pushes every
axis that integrates acceleration through the profile's airframe drag (``_wind_push``).
"""

from __future__ import annotations

import math
from collections import deque

from chua_mission.emulator.dynamics import NO_DISTURBANCE, InnerLoop, PointMass
from chua_mission.emulator.flavour import AP_AIRBORNE_M, AP_DISARM_DELAY_S, AP_LOITER_DESCENT
from chua_mission.emulator.setpoints import Setpoint
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.model.wind import drag_disturbance

K_P = 1.0  # 1/s, position loop gain of hold, takeoff, land and position setpoints (vertical;
# horizontal too unless the vehicle has the position gain parameter, profiles.position_gain)
TAKEOFF_SPEED = 1.5  # m/s, MPC_TKO_SPEED (PX4) / ArduCopter's default climb
LAND_SPEED = 0.7  # m/s, MPC_LAND_SPEED
AUTO_XY_SPEED = 5.0  # m/s, horizontal speed limit of hold


def sqrt_gain(error: float, k: float, a_max: float) -> float:
    """The gain (1/s) that turns a position error (m) into ArduCopter's velocity correction:
    k within a_max / k^2 of the target, beyond it sqrt(2 a_max (error - a_max / (2 k^2)))
    / error, the speed from which a_max brakes in time (AC_P_2D's square-root controller;
    continuous at the switch, k with no acceleration limit)."""
    if a_max == math.inf or k <= 0.0:
        return k
    linear = a_max / (k * k)
    if error <= linear:
        return k
    return math.sqrt(2.0 * a_max * (error - 0.5 * linear)) / error


class Control:
    """Failsafes and control law of a :class:`~chua_mission.emulator.vehicle.Vehicle` (mixin)."""

    def _failsafes(self) -> None:
        if self.mode != "offboard":
            return
        if not self.monitor.lost(self.t):
            return
        if self.flavour.holds_on_offboard_loss:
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
        if self.flavour.land_detector and self.land_complete and mode != "takeoff":
            # ArduCopter on the ground (land complete): GUIDED, LOITER, BRAKE do not lift it
            # (ModeGuided::run -> make_safe_ground_handling); only a takeoff does
            body.stop()
            body.p[2] = 0.0
            return
        if mode == "offboard":
            sp = self.setpoint
            if sp is None:  # no setpoint yet: coast on the initial velocity
                body.step_acceleration(0.0, 0.0, 0.0, dt, self.limits, self._wind_push())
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
        if mode == "hold" and self.flavour.hold_descends:
            # ArduCopter LOITER without RC: SITL's throttle (RC3 = 1000) is at minimum, the
            # pilot's climb rate is the maximum descent: it descends, lands and auto-disarms
            # (measured on SITL: within about a minute from 10 m)
            self._fly((tgt[0], tgt[1], None), (0.0, 0.0, AP_LOITER_DESCENT), (None, None, None),
                      AUTO_XY_SPEED, TAKEOFF_SPEED, AP_LOITER_DESCENT)
        elif mode in ("hold", "posctl", "brake"):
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
        self._flew = True
        k_xy = self.params.values.get(self.flavour.position_gain_param, K_P)
        limits = (xy_max, up_max, dn_max)
        push = self._wind_push()
        still = self.still
        if still is not None:  # the same setpoints flown in still air (InnerLoop.reject)
            body, loop = still
            sa, skin = self._law(body, loop, pos, vel, acc, k_xy, limits)
            dp = [self.body.p[i] - body.p[i] for i in range(2)]
            dv = [self.body.v[i] - body.v[i] for i in range(2)]
            body.step(sa, skin, self.dt, self.limits)
        a, kin = self._law(self.body, self.loop, pos, vel, acc, k_xy, limits)
        if still is not None:
            # ArduCopter rejects what pushed it off that path: the PID around the target it
            # shapes from every setpoint (an acceleration-only one too)
            hold = tuple(k_xy if pos[i] is not None or vel[i] is None else 0.0
                         for i in range(2))
            rn, re = self.loop.reject(dp, dv, hold, (a[0], a[1]), self.lean_max)
            push = (push[0] + rn, push[1] + re)
        self.body.step(a, kin, self.dt, self.limits, push)

    def _law(self, body, loop, pos: tuple, vel: tuple, acc: tuple, k_xy: float,
             limits: tuple[float, float, float]) -> tuple[list[float], list[float | None]]:
        """The acceleration per axis and the kinematic velocities (None: integrate the
        acceleration) that the control law gives ``body`` flown by ``loop``."""
        p, v = body.p, body.v
        xy_max, up_max, dn_max = limits
        vcmd: list[float | None] = [None, None, None]
        a = [0.0, 0.0, 0.0]
        for i in range(3):
            pi, vi, ai = pos[i], vel[i], acc[i]
            if pi is not None or vi is not None:
                c = 0.0 if vi is None else vi
                if pi is not None:
                    c += (K_P if i == 2 else k_xy) * (pi - p[i])
                vcmd[i] = c
            if ai is not None:
                a[i] = ai
        if self.flavour.position_sqrt_controller and pos[0] is not None and pos[1] is not None:
            en, ee = pos[0] - p[0], pos[1] - p[1]
            s = sqrt_gain(math.hypot(en, ee), k_xy, self.limits.xy_acc_max) - k_xy
            vcmd[0] += s * en
            vcmd[1] += s * ee
        # autopilot mode speed limits on the commanded velocity
        if xy_max != math.inf and vcmd[0] is not None and vcmd[1] is not None:
            n = math.hypot(vcmd[0], vcmd[1])
            if n > xy_max:
                vcmd[0] *= xy_max / n
                vcmd[1] *= xy_max / n
        if vcmd[2] is not None:
            vcmd[2] = min(max(vcmd[2], -up_max), dn_max)
        if self.kinematic:
            return a, vcmd
        # horizontal: the profile's identified response (dynamics.InnerLoop)
        a[0], a[1] = loop.horizontal(vcmd[0], vcmd[1], a[0], a[1], v)
        if vcmd[2] is not None:
            a[2] += self.k_v * (vcmd[2] - v[2])
        return a, [None, None, None]

    def _sync_still(self) -> None:
        """After a step that did not fly the control law (on the ground, coasting), the
        still-air path restarts from the vehicle's state."""
        if self.still is not None and not self._flew:
            self.still = self._still_air()
        self._flew = False

    def _still_air(self):
        """A copy of the vehicle and its loop that flies the same setpoints in still air:
        the path ArduCopter's own target follows (InnerLoop.reject); None without wind, for
        PX4 (no such loop) and for kinematic vehicles."""
        if self.gusts is None or not self.flavour.family.still_air_target or self.kinematic:
            return None
        b = self.body
        body = PointMass(tuple(b.p), tuple(b.v))
        loop = InnerLoop(self.loop.model, self.dt)
        loop.line = deque(self.loop.line)
        loop.a = list(self.loop.a)
        loop.integ = list(self.loop.integ)
        return body, loop

    def _wind_push(self) -> tuple[float, float]:
        """The wind's acceleration on the vehicle now (model/wind.py), m/s^2 north, east."""
        if self.gusts is None:
            return NO_DISTURBANCE
        prof = self.profile
        return drag_disturbance(prof.air_drag_per_s, prof.air_drag_per_m, self.body.v, self.air)

    def _landing_check(self) -> None:
        if self.mode == "takeoff":
            if abs(self.body.p[2] - self.target[2]) < 0.05:
                if not self.flavour.takeoff_ends_in_offboard:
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
        if self.flavour.land_detector and self.armed:
            self._ardupilot_land_detector()

    def _ardupilot_land_detector(self) -> None:
        """ArduCopter: land complete until a takeoff climb passes AP_AIRBORNE_M; again at
        touchdown; armed and land complete for DISARM_DELAY s -> "Disarming motors"."""
        p = self.body.p
        if self.land_complete:
            if self.mode == "takeoff" and -p[2] > AP_AIRBORNE_M:
                self.land_complete = False
            else:
                delay = float(self.params.values.get("DISARM_DELAY", AP_DISARM_DELAY_S))
                if delay > 0 and self.t - self._ground_since >= delay - 1e-9:
                    self._announce(mav.MAV_SEVERITY_INFO, "Disarming motors")
                    self._disarm()
        elif p[2] >= 0.0 and self.body.v[2] >= 0.0 and self.mode != "takeoff":
            self.land_complete = True  # touched down (LOITER descent, GUIDED descent)
            self._ground_since = self.t
            self.body.stop()
