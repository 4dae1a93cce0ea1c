"""Telemetry plausibility: is a vehicle's new position/velocity sample physically possible?

A vehicle whose telemetry is non-finite, absurdly far away, faster than
its profile allows, or that jumps further between two samples than its speed and acceleration
limits allow, is not to be believed: the runner marks it failed (and its neighbours stop
tracking it). Pure functions, no I/O; the runner calls :func:`plausible` on every new sample.

Bounds, with the profile's limits v_max (horizontal ``xy_vel_max``, vertical the larger of
``z_vel_max_up``/``z_vel_max_dn``) and a_max (``xy_acc_max``, ``z_acc_max``), a ``margin``
(default 2: estimator overshoot, wind, inner-loop transients) and additive slacks for
position noise and velocity-estimate noise:

- every component finite, and the position within ``max_distance_m`` of the mission origin
  (what LOCAL_POSITION_NED's float32 and a mission area can reasonably hold);
- speed: |v_xy| <= margin * v_max_xy + vel_slack, |v_z| <= margin * v_max_z + vel_slack;
- between two samples dt apart (dt > 0): the displacement is at most what the previous
  velocity and the acceleration limit allow, and never more than the speed limit allows::

      |dp| <= margin * min(|v_prev| dt + a_max dt^2 / 2, v_max dt) + pos_slack

  and the velocity change |dv| <= margin * a_max * dt + vel_slack.

A limit that is not a positive finite number (a profile or parameter with no limit) is not
checked; the finite and distance checks always are.

Public API::

    TelemetrySample(pos, vel)              # (3,) m and (3,) m/s, mission plane ENU (z up)
    ProfileLimits(xy_vel_max, z_vel_max, xy_acc_max, z_acc_max, margin=2.0, pos_slack_m=1.0,
                  vel_slack=0.5, max_distance_m=100_000.0)
    ProfileLimits.from_profile(profile, **overrides)   # from a VehicleProfile
    plausible(prev_sample, new_sample, dt, limits) -> str | None   # None: plausible;
                                           # else why not (names the quantity, value, bound)
    row_bounds(limits) -> tuple            # a vehicle's bounds as :func:`surely_plausible` reads
    surely_plausible(rows) -> (k,) bool    # many samples at once in numpy: True where
                                           # plausible() certainly returns None

:func:`surely_plausible` checks every vehicle's new sample of a period in one pass of numpy
over an array (one row per vehicle: :data:`ROW`); a row it does not pass (beyond a bound, on
one within a relative 1e-9, non-finite) goes to :func:`plausible`, whose verdict and reason
are the rule's, so the batch never changes what is refused nor the message.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True, slots=True)
class TelemetrySample:
    """One telemetry sample in the mission plane: position (m) and velocity (m/s), ENU."""

    pos: Sequence[float]  # (x, y, z) m
    vel: Sequence[float]  # (vx, vy, vz) m/s


@dataclass(frozen=True, slots=True)
class ProfileLimits:
    """The limits :func:`plausible` checks against (see the module docstring)."""

    xy_vel_max: float  # m/s
    z_vel_max: float  # m/s
    xy_acc_max: float  # m/s^2
    z_acc_max: float  # m/s^2
    margin: float = 2.0
    pos_slack_m: float = 1.0  # m, position noise between two samples
    vel_slack: float = 0.5  # m/s, velocity-estimate noise
    max_distance_m: float = 100_000.0  # m from the mission origin
    row: tuple[float, ...] = field(init=False, repr=False, compare=False)  # row_bounds(self)

    def __post_init__(self) -> None:
        for name in ("margin", "pos_slack_m", "vel_slack", "max_distance_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0) or (name == "margin" and v < 1):
                rule = "must be >= 1" if name == "margin" else "must be a finite number >= 0"
                raise ValueError(f"plausibility {name} = {v!r}: {rule}")
        object.__setattr__(self, "row", row_bounds(self))

    @classmethod
    def from_profile(cls, profile: Any, **overrides: float) -> ProfileLimits:
        """Limits of a :class:`~chua_mission.profiles.VehicleProfile`."""
        return cls(float(profile.xy_vel_max),
                   max(float(profile.z_vel_max_up), float(profile.z_vel_max_dn)),
                   float(profile.xy_acc_max), float(profile.z_acc_max), **overrides)


def _limit(x: float) -> float | None:
    return x if x > 0 and math.isfinite(x) else None


def _fmt(v: Sequence[float]) -> str:
    return "(" + ", ".join(f"{x:.6g}" for x in v) + ")"


def plausible(prev_sample: TelemetrySample | None, new_sample: TelemetrySample, dt: float,
              profile_limits: ProfileLimits) -> str | None:
    """None if ``new_sample`` is physically possible after ``prev_sample`` (``dt`` s earlier;
    ``prev_sample`` None or ``dt <= 0``: only the checks of one sample), else the reason."""
    lim = profile_limits
    p, v = tuple(map(float, new_sample.pos)), tuple(map(float, new_sample.vel))
    if len(p) != 3 or len(v) != 3:
        return f"telemetry sample must have 3 position and 3 velocity components, not " \
               f"{len(p)} and {len(v)}"
    # plain float arithmetic, one line per check: the runner calls this for every vehicle
    # and period (the reasons are only formatted for a sample that fails)
    fin = math.isfinite
    px, py, pz = p
    vx, vy, vz = v
    if not (fin(px) and fin(py) and fin(pz)):
        return f"non-finite position {_fmt(p)} m"
    if not (fin(vx) and fin(vy) and fin(vz)):
        return f"non-finite velocity {_fmt(v)} m/s"
    dist = math.hypot(px, py, pz)
    if dist > lim.max_distance_m:
        return (f"position {_fmt(p)} m is {dist:.6g} m from the mission origin, beyond "
                f"{lim.max_distance_m:g} m")
    m = lim.margin
    xy_v, z_v = _limit(lim.xy_vel_max), _limit(lim.z_vel_max)
    for name, speed, vmax in (("horizontal", math.hypot(vx, vy), xy_v),
                              ("vertical", abs(vz), z_v)):
        if vmax is not None and speed > m * vmax + lim.vel_slack:
            return (f"{name} speed {speed:.6g} m/s beyond the profile's {vmax:g} m/s x margin "
                    f"{m:g} (+ {lim.vel_slack:g} m/s)")
    if prev_sample is None or not (dt > 0 and fin(dt)):
        return None
    return _jumped(p, v, prev_sample, dt, lim, xy_v, z_v)


def _jumped(p: tuple[float, ...], v: tuple[float, ...], prev_sample: TelemetrySample, dt: float,
            lim: ProfileLimits, xy_v: float | None, z_v: float | None) -> str | None:
    """The two-sample checks of :func:`plausible`: position and velocity jumps since
    ``prev_sample``, ``dt`` s earlier (``xy_v``, ``z_v``: the profile's speed limits)."""
    fin = math.isfinite
    px, py, pz = p
    vx, vy, vz = v
    m = lim.margin
    qx, qy, qz = map(float, prev_sample.pos)
    wx, wy, wz = map(float, prev_sample.vel)
    if not (fin(qx) and fin(qy) and fin(qz) and fin(wx) and fin(wy) and fin(wz)):
        return None  # nothing to compare with (the previous sample was already refused)
    xy_a, z_a = _limit(lim.xy_acc_max), _limit(lim.z_acc_max)
    for name, dp, v0, dv, vmax, amax in (
            ("horizontal", math.hypot(px - qx, py - qy), math.hypot(wx, wy),
             math.hypot(vx - wx, vy - wy), xy_v, xy_a),
            ("vertical", abs(pz - qz), abs(wz), abs(vz - wz), z_v, z_a)):
        if amax is not None:
            reach = v0 * dt + 0.5 * amax * dt * dt
            if vmax is not None:
                reach = min(reach, vmax * dt)
        elif vmax is not None:
            reach = vmax * dt
        else:
            reach = None
        if reach is not None:
            bound = m * reach + lim.pos_slack_m
            if dp > bound:
                return (f"{name} position jumped {dp:.6g} m in {dt:.6g} s, beyond the "
                        f"{bound:.6g} m the profile's speed/acceleration limits allow "
                        f"(margin {m:g}, + {lim.pos_slack_m:g} m)")
        if amax is not None:
            bound = m * amax * dt + lim.vel_slack
            if dv > bound:
                return (f"{name} velocity jumped {dv:.6g} m/s in {dt:.6g} s, beyond the "
                        f"{bound:.6g} m/s the profile's {amax:g} m/s^2 allow (margin {m:g}, "
                        f"+ {lim.vel_slack:g} m/s)")
    return None


# one row per sample: new position, new velocity, previous position, previous velocity (ENU),
# dt (1.0 with no previous sample), whether to compare with the previous one (1.0 / 0.0), then
# the vehicle's row_bounds()
ROW = ("px", "py", "pz", "vx", "vy", "vz", "qx", "qy", "qz", "wx", "wy", "wz", "dt", "has_prev",
       "max_distance_m", "margin", "vel_slack", "pos_slack_m", "xy_v", "z_v", "xy_a", "z_a")
_TIGHT = 1.0 - 1e-9  # a sample this close to a bound is left to plausible() (rounding)


def row_bounds(profile_limits: ProfileLimits) -> tuple[float, ...]:
    """The last eight columns of a :data:`ROW` for a vehicle of ``profile_limits`` (a limit
    that is not checked as +inf; ``profile_limits.row`` holds them)."""
    lim, inf = profile_limits, math.inf
    limits = (_limit(lim.xy_vel_max), _limit(lim.z_vel_max), _limit(lim.xy_acc_max),
              _limit(lim.z_acc_max))
    return (float(lim.max_distance_m), float(lim.margin), float(lim.vel_slack),
            float(lim.pos_slack_m), *(inf if x is None else float(x) for x in limits))


def surely_plausible(rows: np.ndarray) -> np.ndarray:
    """(k,) bool for a (k, len(ROW)) array: True where :func:`plausible` of that row's sample
    returns None with a margin for rounding; False: ask :func:`plausible` (it may still be)."""
    with np.errstate(invalid="ignore"):  # a non-finite sample is False, silently
        return _within(rows) & np.isfinite(rows[:, :12]).all(axis=1)


def _within(rows: np.ndarray) -> np.ndarray:
    (px, py, pz, vx, vy, vz, qx, qy, qz, wx, wy, wz, dt, has, maxd, m, vs, ps, xy_v, z_v,
     xy_a, z_a) = rows.T
    ok = np.ones(len(rows), dtype=bool)
    ok &= np.sqrt(px * px + py * py + pz * pz) <= maxd * _TIGHT
    ok &= np.hypot(vx, vy) <= (m * xy_v + vs) * _TIGHT
    ok &= np.abs(vz) <= (m * z_v + vs) * _TIGHT
    # the jumps (rows without a previous sample carry dt = 1 and has = 0: no NaN, not used)
    dt2 = 0.5 * dt * dt
    reach_xy = np.minimum(np.hypot(wx, wy) * dt + xy_a * dt2, xy_v * dt)
    reach_z = np.minimum(np.abs(wz) * dt + z_a * dt2, z_v * dt)
    jump = np.hypot(px - qx, py - qy) <= (m * reach_xy + ps) * _TIGHT
    jump &= np.abs(pz - qz) <= (m * reach_z + ps) * _TIGHT
    jump &= np.hypot(vx - wx, vy - wy) <= (m * xy_a * dt + vs) * _TIGHT
    jump &= np.abs(vz - wz) <= (m * z_a * dt + vs) * _TIGHT
    return ok & (jump | (has == 0.0))


__all__ = ["TelemetrySample", "ProfileLimits", "plausible", "ROW", "row_bounds",
           "surely_plausible"]
