"""Horizontal response of a vehicle to velocity and acceleration setpoints (identified model).

One horizontal axis of a multicopter under its autopilot's position controller, as seen from
SET_POSITION_TARGET_LOCAL_NED (the model `chua-mission identify` fits and the emulator flies):

    u(t)      = setpoint (v_sp, a_sp) received at t - L             dead time L (s)
    a_des     = k (v_sp - v) + k_i int (v_sp - v) + g_ff a_sp
                                              velocity given (a_sp: feedforward, may be 0);
                                              the integral restarts with every velocity
                                              phase (PX4's velocity PID integrator, k_i 0
                                              for a plain first-order loop)
    a_des     = g_acc a_sp                    acceleration only
    a' = clip((sat(a_des, a_max) - a) / T_a, +-j_max)
                                              acceleration limit a_max, jerk limit j_max,
                                              the tilt's first-order lag T_a (s; 0: none)
    v' = a - c v                               linear drag c (1/s); c_acc under
                                               acceleration-only setpoints
    p' = v

k (1/s) is the bandwidth of the first-order velocity loop (time constant 1/k); with drag the
steady-state velocity gain of a velocity step is k / (k + c) and its time constant
1 / (k + c); acceleration-only setpoints settle at v = g_acc a_sp / c (drag-limited, as PX4 SIH
shows). The drag seen under acceleration-only setpoints, c_acc, defaults to c; PX4 shows
more there (its velocity loop's integrator cancels part of the drag when it runs). Without
limits (a_max = j_max = inf) and lag (T_a = 0) a is a_des itself. The lag is the attitude
loop's: a multicopter accelerates sideways by tilting, and its tilt follows the attitude
setpoint through the attitude and rate loops, about first order (PX4 SIH: measured by a
frequency sweep, docs/vehicle-models.md). Step responses hardly tell it from the dead time;
above a few hertz it is what attenuates the response.

Discretization: forward Euler at the step ``dt`` (the emulator's period, 0.02 s at 50 Hz), the
delay rounded to whole steps, exactly as :class:`chua_mission.emulator.dynamics.InnerLoop`
steps it, so a fitted model means the same in the fit and in the emulator.

Pure numpy, vectorized over a batch of parameter sets (for the least-squares fit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# tracking setpoints (control/tracking.py): how far a virtual position target may run ahead of
# the measured position, m, and a follower's virtual velocity of the measured one, m/s
MAX_LEAD_M = 2.0
MAX_LEAD_M_S = 1.5


@dataclass(frozen=True)
class ResponseModel:
    """Identified horizontal inner loop (SI units); defaults: an ideal first-order loop."""

    dead_time_s: float = 0.0  # s, L: setpoint-to-response dead time
    velocity_loop_gain: float = 4.0  # 1/s, k: velocity loop bandwidth
    drag_per_s: float = 0.0  # 1/s, c: linear drag (0: none)
    acceleration_ff_gain: float = 1.0  # g_ff: gain on acceleration feedforward with velocity
    acceleration_gain: float = 1.0  # g_acc: gain on acceleration-only setpoints
    acc_max: float = math.inf  # m/s^2, a_max: acceleration the loop commands at most
    jerk_max: float = math.inf  # m/s^3, j_max: rate limit of that acceleration
    acceleration_drag_per_s: float | None = None  # 1/s, c_acc; None: drag_per_s
    velocity_loop_integral_gain: float = 0.0  # 1/s^2, k_i: integral of the velocity error
    acceleration_lag_s: float = 0.0  # s, T_a: first-order lag of the acceleration (the tilt)

    @property
    def acc_drag(self) -> float:
        """Drag under acceleration-only setpoints, c_acc (1/s)."""
        return self.drag_per_s if self.acceleration_drag_per_s is None else \
            self.acceleration_drag_per_s

    @property
    def velocity_time_constant_s(self) -> float:
        """Time constant of a velocity step, 1 / (k + c) (s)."""
        return 1.0 / (self.velocity_loop_gain + self.drag_per_s)

    @property
    def steady_state_gain(self) -> float:
        """Steady-state velocity / commanded velocity, k / (k + c)."""
        return self.velocity_loop_gain / (self.velocity_loop_gain + self.drag_per_s)

    def as_vector(self) -> np.ndarray:
        return np.array([self.dead_time_s, self.velocity_loop_gain, self.drag_per_s,
                         self.acceleration_ff_gain, self.acceleration_gain, self.acc_max,
                         self.jerk_max, self.acc_drag, self.velocity_loop_integral_gain,
                         self.acceleration_lag_s])


PARAMS = ("dead_time_s", "velocity_loop_gain", "drag_per_s", "acceleration_ff_gain",
          "acceleration_gain", "acc_max", "jerk_max", "acceleration_drag_per_s",
          "velocity_loop_integral_gain", "acceleration_lag_s")


def from_vector(x: np.ndarray) -> ResponseModel:
    v = [float(e) for e in x]
    return ResponseModel(*v[:7], acceleration_drag_per_s=None if v[7] == v[2] else v[7],
                         velocity_loop_integral_gain=v[8],
                         acceleration_lag_s=v[9] if len(v) > 9 else 0.0)


@dataclass(frozen=True)
class Setpoints:
    """Setpoint history on the grid ``k dt``: vsp (K,) m/s, asp (K,) m/s^2, has_v (K,) bool
    (False: acceleration only)."""

    dt: float
    vsp: np.ndarray
    asp: np.ndarray
    has_v: np.ndarray


def simulate(P: np.ndarray, sp: Setpoints, v0: float = 0.0) -> np.ndarray:
    """Velocity at every grid point for a batch of models.

    P: (B, 10) rows of :data:`PARAMS` (9 columns: no lag); sp: the setpoints; v0: initial
    velocity (m/s). Before the first delayed setpoint acts, the vehicle tracks velocity 0 (it
    was holding).
    Returns (K, B) velocities, m/s, the velocity after each step.
    """
    P = np.atleast_2d(np.asarray(P, dtype=float))
    if P.shape[1] == 9:
        P = np.hstack([P, np.zeros((P.shape[0], 1))])
    L, k, c, gff, gacc, amax, jmax, cacc, ki, lag = P.T
    dt = sp.dt
    B, K = P.shape[0], sp.vsp.size
    d = np.round(L / dt).astype(int)  # (B,) delay in steps
    jstep = jmax * dt
    follow = np.minimum(1.0, dt / np.maximum(lag, 1e-12))  # the lag's share per step
    v = np.full(B, float(v0))
    a = np.zeros(B)
    integ = np.zeros(B)  # m/s * s: integral of the velocity error in this velocity phase
    out = np.empty((K, B))
    for i in range(K):
        j = i - d
        ok = j >= 0
        jj = np.where(ok, j, 0)
        hv = sp.has_v[jj] | ~ok
        vs = np.where(ok, sp.vsp[jj], 0.0)
        acc = np.where(ok, sp.asp[jj], 0.0)
        e = vs - v
        integ = np.where(hv, integ + e * dt, 0.0)
        a_des = np.where(hv, k * e + ki * integ + gff * acc, gacc * acc)
        a_des = np.clip(a_des, -amax, amax)
        a = a + np.clip((a_des - a) * follow, -jstep, jstep)
        v = v + (a - np.where(hv, c, cacc) * v) * dt
        out[i] = v
    return out
