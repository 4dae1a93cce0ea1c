"""Point-mass dynamics of one emulated vehicle: a double integrator in local NED, saturated.

State: position p (m) and velocity v (m/s), NED about the vehicle's home. Every control mode
reduces, once per period dt, to one of two updates:

- acceleration a held over the period (zero-order hold), the paper's follower model
  (p' = v, v' = a, eq:follower_dynamics):
      a_sat = sat_a(a);  v+ = sat_v(v + a_sat dt);  p+ = p + (v + v+) dt / 2
  which is the exact double-integrator solution p + v dt + a dt^2 / 2 whenever the velocity
  limit is not hit;
- kinematic velocity (the paper's leader model p' = v_cmd, eq:leader_dynamics):
      v+ = sat_v(v_cmd);  p+ = p + v+ dt.

A velocity setpoint tracked by a first-order inner loop of bandwidth k (1/s) is the first
update with a = k (v_sp - v) evaluated at the start of the period. Horizontally that loop is
the profile's identified response (:class:`InnerLoop`, model in
:mod:`chua_mission.model.response`): the setpoints pass a delay line of the dead time, the
loop's acceleration is k (v_sp - v) + g_ff a_sp (or g_acc a_sp for acceleration only),
saturated in norm at acc_max, lagged by the tilt's first order (acceleration_lag_s),
rate-limited in norm by jerk_max, and linear drag -c v is
added (c_acc on an axis given acceleration only); the same Euler step as the model's, so
the emulator's velocity is the model's.

Saturation (profile limits): horizontal acceleration norm <= xy_acc_max, |a_down| <=
z_acc_max; horizontal speed <= xy_vel_max, -z_vel_max_up <= v_down <= z_vel_max_dn. The
ground is the plane down = 0: the vehicle cannot go below it.

Wind (``chua_mission.model.wind``) enters as an external horizontal acceleration, the change
of drag from the vehicle's velocity relative to the air, added after saturation (the
autopilot cannot limit it) on every axis that integrates acceleration.

Plain Python floats, not numpy: one vehicle's 3-vectors are far too small for numpy to pay.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from chua_mission.model.response import ResponseModel

NO_DISTURBANCE = (0.0, 0.0)  # m/s^2, north and east


@dataclass(frozen=True)
class Limits:
    """Saturation limits (SI); ``inf`` means none."""

    xy_vel_max: float = math.inf  # m/s
    z_vel_max_up: float = math.inf  # m/s
    z_vel_max_dn: float = math.inf  # m/s
    xy_acc_max: float = math.inf  # m/s^2
    z_acc_max: float = math.inf  # m/s^2


def _sat_xy(x: float, y: float, limit: float) -> tuple[float, float]:
    if limit == math.inf:
        return x, y
    n = math.hypot(x, y)
    if n > limit:
        s = limit / n
        return x * s, y * s
    return x, y


class PointMass:
    """Mutable state of one vehicle; ``a`` is the acceleration applied over the last period."""

    __slots__ = ("p", "v", "a")

    def __init__(self, p: tuple[float, float, float], v: tuple[float, float, float]):
        self.p = [float(p[0]), float(p[1]), float(p[2])]  # m, NED
        self.v = [float(v[0]), float(v[1]), float(v[2])]  # m/s, NED
        self.a = [0.0, 0.0, 0.0]  # m/s^2, NED

    def sat_velocity(self, vn: float, ve: float, vd: float, lim: Limits
                     ) -> tuple[float, float, float]:
        vn, ve = _sat_xy(vn, ve, lim.xy_vel_max)
        vd = min(max(vd, -lim.z_vel_max_up), lim.z_vel_max_dn)
        return vn, ve, vd

    def step_acceleration(self, an: float, ae: float, ad: float, dt: float, lim: Limits,
                          dist: tuple[float, float] = NO_DISTURBANCE) -> None:
        """Hold acceleration (an, ae, ad) m/s^2 over dt s (saturated), eq:follower_dynamics;
        ``dist``: an external horizontal acceleration (the wind's), added after saturation."""
        an, ae = _sat_xy(an, ae, lim.xy_acc_max)
        an += dist[0]
        ae += dist[1]
        ad = min(max(ad, -lim.z_acc_max), lim.z_acc_max)
        v = self.v
        vn, ve, vd = self.sat_velocity(v[0] + an * dt, v[1] + ae * dt, v[2] + ad * dt, lim)
        p = self.p
        p[0] += 0.5 * (v[0] + vn) * dt
        p[1] += 0.5 * (v[1] + ve) * dt
        p[2] += 0.5 * (v[2] + vd) * dt
        self.a = [(vn - v[0]) / dt, (ve - v[1]) / dt, (vd - v[2]) / dt]
        self.v = [vn, ve, vd]
        self._ground()

    def step_velocity(self, vn: float, ve: float, vd: float, dt: float, lim: Limits) -> None:
        """Follow velocity (vn, ve, vd) m/s exactly (saturated) over dt s, eq:leader_dynamics."""
        vn, ve, vd = self.sat_velocity(vn, ve, vd, lim)
        v = self.v
        p = self.p
        p[0] += vn * dt
        p[1] += ve * dt
        p[2] += vd * dt
        self.a = [(vn - v[0]) / dt, (ve - v[1]) / dt, (vd - v[2]) / dt]
        self.v = [vn, ve, vd]
        self._ground()

    def step(self, acc: list[float], kin: list[float | None], dt: float, lim: Limits,
             dist: tuple[float, float] = NO_DISTURBANCE) -> None:
        """Mixed step: axis i follows velocity ``kin[i]`` kinematically where it is not None,
        else integrates acceleration ``acc[i]`` (both updates of the module docstring) plus
        the horizontal disturbance ``dist`` (kinematic axes do not feel it)."""
        if kin[0] is None and kin[1] is None and kin[2] is None:
            self.step_acceleration(acc[0], acc[1], acc[2], dt, lim, dist)
            return
        if kin[0] is not None and kin[1] is not None and kin[2] is not None:
            self.step_velocity(kin[0], kin[1], kin[2], dt, lim)
            return
        an, ae = _sat_xy(acc[0], acc[1], lim.xy_acc_max)
        ad = min(max(acc[2], -lim.z_acc_max), lim.z_acc_max)
        a = (an + dist[0], ae + dist[1], ad)
        v = self.v
        cand = [v[i] + a[i] * dt if kin[i] is None else kin[i] for i in range(3)]
        new = self.sat_velocity(cand[0], cand[1], cand[2], lim)
        p = self.p
        for i in range(3):
            p[i] += (0.5 * (v[i] + new[i]) if kin[i] is None else new[i]) * dt
        self.a = [(new[i] - v[i]) / dt for i in range(3)]
        self.v = list(new)
        self._ground()

    def stop(self) -> None:
        """Sitting on the ground (disarmed): no motion."""
        self.v = [0.0, 0.0, 0.0]
        self.a = [0.0, 0.0, 0.0]
        if self.p[2] > 0.0:
            self.p[2] = 0.0

    def _ground(self) -> None:
        if self.p[2] > 0.0:
            self.p[2] = 0.0
            if self.v[2] > 0.0:
                self.v[2] = 0.0


class InnerLoop:
    """Horizontal inner loop of one vehicle: the identified response (module docstring).

    ``horizontal(vcmd_n, vcmd_e, a_n, a_e, v)`` takes this period's velocity command per
    axis (None: acceleration only) and acceleration setpoint (0 where none), m/s and m/s^2,
    and returns the horizontal acceleration (north, east) m/s^2 to hold over the period.
    """

    __slots__ = ("model", "dt", "delay", "line", "a", "integ", "dev", "acc_only",
                 "disturbance_integral_gain", "follow")

    def __init__(self, model: ResponseModel, dt: float, disturbance_integral_gain: float = 0.0):
        self.model = model
        self.dt = dt
        self.disturbance_integral_gain = disturbance_integral_gain  # 1/s^2, k_i of reject
        self.delay = int(round(model.dead_time_s / dt))
        # before any setpoint arrives the vehicle was holding: velocity 0
        self.line: deque[tuple[float | None, float | None, float, float]] = deque(
            [(0.0, 0.0, 0.0, 0.0)] * self.delay)
        self.a = [0.0, 0.0]  # m/s^2, the loop's acceleration (lagged, jerk-limited state)
        # the share of the way to its command the acceleration goes in a period (the lag's)
        lag = model.acceleration_lag_s
        self.follow = 1.0 if lag <= 0 else min(1.0, dt / lag)
        self.integ = [0.0, 0.0]  # m, integral of the velocity error per axis (k_i's state)
        # m: integral of the velocity loop's error a disturbance causes (reject), per axis
        self.dev = [0.0, 0.0]
        self.acc_only = (False, False)  # this period's setpoint, per axis: acceleration only

    def horizontal(self, vcmd_n: float | None, vcmd_e: float | None, a_n: float, a_e: float,
                   v: list[float]) -> tuple[float, float]:
        m = self.model
        self.line.append((vcmd_n, vcmd_e, a_n, a_e))
        vn_sp, ve_sp, an_sp, ae_sp = self.line.popleft()
        k, ki, integ = m.velocity_loop_gain, m.velocity_loop_integral_gain, self.integ
        self.acc_only = (vn_sp is None, ve_sp is None)
        if vn_sp is None:
            integ[0] = 0.0  # the integral restarts with the next velocity phase
            dn = m.acceleration_gain * an_sp
        else:
            en = vn_sp - v[0]
            integ[0] += en * self.dt
            dn = k * en + ki * integ[0] + m.acceleration_ff_gain * an_sp
        if ve_sp is None:
            integ[1] = 0.0
            de = m.acceleration_gain * ae_sp
        else:
            ee = ve_sp - v[1]
            integ[1] += ee * self.dt
            de = k * ee + ki * integ[1] + m.acceleration_ff_gain * ae_sp
        dn, de = _sat_xy(dn, de, m.acc_max)
        a, f = self.a, self.follow
        if m.jerk_max == math.inf and f == 1.0:
            a[0], a[1] = dn, de
        else:  # _sat_xy passes an infinite jerk limit through
            jn, je = _sat_xy((dn - a[0]) * f, (de - a[1]) * f, m.jerk_max * self.dt)
            a[0] += jn
            a[1] += je
        cn = m.acc_drag if vn_sp is None else m.drag_per_s
        ce = m.acc_drag if ve_sp is None else m.drag_per_s
        return a[0] - cn * v[0], a[1] - ce * v[1]

    def reject(self, dp: list[float], dv: list[float], hold: tuple[float, float],
               base: tuple[float, float] = (0.0, 0.0), lean: float = math.inf
               ) -> tuple[float, float]:
        """What the autopilot adds against a disturbance this period, per axis (north,
        east): ``dp``, ``dv`` how far it has pushed the vehicle off the path the same
        setpoints fly in still air (m, m/s); ``hold`` per axis the position gain with which
        the autopilot holds its target (0 under a velocity setpoint).

        ArduCopter shapes its own position and velocity target from every GUIDED setpoint
        (an acceleration-only one integrated into both, GUID_OPTIONS 0) and closes a PID on
        it, which the identified still-air response never sees (its target is met). Against
        the deviation it adds a_fb = -k e - k_i int e, e = K dp + dv (K the position gain; k
        the identified loop, k_i ``disturbance_integral_gain``): all of it on an axis given
        acceleration only (the setpoint that acts now, after the dead time), whose identified
        response has no feedback; only the integral on one given a velocity or position,
        whose identified loop already reacts to the measured state. It is not limited by the
        loop's acc_max (the shaping's limit) but by the lean-angle limit, as ArduCopter's
        position controller limits its acceleration target: ``base`` the loop's own
        acceleration this period, ``lean`` g tan(ANGLE_MAX) (profiles.lean_authority; 30 deg:
        5.66 m/s^2); base + the rejection is held within ``lean`` in norm, and the integral
        stops growing while it is (ArduCopter's limit flag). In still air the deviation is 0:
        the same flight."""
        dev, k, ki = self.dev, self.model.velocity_loop_gain, self.disturbance_integral_gain
        out = [0.0, 0.0]
        errs = [0.0, 0.0]
        for i, acc_only in enumerate(self.acc_only):
            err = errs[i] = hold[i] * dp[i] + dv[i]  # the velocity loop's error (sign flipped)
            dev[i] += err * self.dt
            integral = -ki * dev[i]
            out[i] = -k * err + integral if acc_only else integral
        tn, te = base[0] + out[0], base[1] + out[1]
        n = math.hypot(tn, te)
        if n > lean:
            for i in range(2):
                dev[i] -= errs[i] * self.dt
            s = lean / n
            return tn * s - base[0], te * s - base[1]
        return out[0], out[1]
