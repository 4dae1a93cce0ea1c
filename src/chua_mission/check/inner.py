"""What the check flies: the profile's identified inner loop, the delay and the control rate.

A profile with a ``[response]`` table (identified, :mod:`chua_mission.model.response`) is
checked with the loops it has: leaders behind the first-order velocity loop, followers flown
as the runner flies them (acceleration only, or velocity one period ahead with the acceleration
as feedforward when the profile says ``acceleration_as_velocity_feedforward``), and the delay
from a sample to its effect

    tau = telemetry age (one telemetry period: the newest sample is up to that old)
        + link latency (the profile's latency_s or --latency)
        + vehicle dead time (identified).

A profile without ``[response]`` keeps the paper's ideal loops and the link latency alone, as
before. Where a loop is unstable, :func:`suggest` searches what would make it stable: the
loop's gains scaled down together (M_L for the leaders; K_F and C_F, i.e. k_s, c_s, k_p, c_p,
for the followers), the dampers alone, every follower anchored (when some are not), and the
setpoint rate; judged without the velocity integral's slow drift, which no gain moves
(:meth:`~chua_mission.check.stability.Loop.gain_radius`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from chua_mission.check import stability
from chua_mission.model.graphs import follower_matrices
from chua_mission.profiles import VehicleProfile, position_gain

RATE_RANGE_HZ = (1.0, 400.0)
TARGET_RADIUS = 0.995  # a suggestion must leave a visible decay per period, not just < 1


@dataclass(frozen=True)
class Delay:
    telemetry_s: float
    link_s: float
    dead_time_s: float

    @property
    def total(self) -> float:
        return self.telemetry_s + self.link_s + self.dead_time_s

    def text(self) -> str:
        return (f"telemetry age {self.telemetry_s * 1e3:.0f} ms + link {self.link_s * 1e3:.0f} "
                f"ms + vehicle dead time {self.dead_time_s * 1e3:.0f} ms = "
                f"{self.total * 1e3:.0f} ms")


def identified(profile: VehicleProfile) -> bool:
    """True when the profile has a ``[response]`` table (its inner loop is modelled)."""
    return profile.response_identified


def delay(profile: VehicleProfile, rate_hz: float, latency_s: float) -> Delay:
    if not identified(profile):
        return Delay(0.0, latency_s, 0.0)
    tele = profile.telemetry_rate_hz or rate_hz
    return Delay(1.0 / tele, latency_s, profile.response.dead_time_s)


def follower_velocity_ff(profile: VehicleProfile) -> bool:
    return profile.acceleration_as_velocity_feedforward


def leader_position_gain(profile: VehicleProfile) -> float | None:
    """The autopilot position gain that closes the leaders' tracking setpoints (profile
    ``setpoints`` "tracking" or "tracking-leaders", identified loop), else None (velocity
    setpoints, as the paper)."""
    if not identified(profile) or profile.velocity_tracking == "kinematic" or \
            profile.setpoints not in ("tracking", "tracking-leaders"):
        return None
    return position_gain(profile)


def loops(M_L: np.ndarray, K_F: np.ndarray | None, C_F: np.ndarray | None,
          profile: VehicleProfile, rate_hz: float) -> list[stability.Loop]:
    """The leader loop and (with followers) the follower loop the profile flies."""
    if not identified(profile):
        out = [stability.leader_loop(M_L)]
        if K_F is not None and K_F.size:
            out.append(stability.follower_loop(K_F, C_F))
        return out
    r = profile.response
    k = None if profile.velocity_tracking == "kinematic" else r.velocity_loop_gain
    out = [stability.leader_loop(M_L, k, r.drag_per_s, r.velocity_loop_integral_gain,
                                 leader_position_gain(profile))]
    if K_F is not None and K_F.size:
        h = 1.0 / rate_hz if follower_velocity_ff(profile) else None
        out.append(stability.follower_loop(K_F, C_F, r, h))
    return out


def _largest_stable_scale(radius: Any, lo: float = 1e-3) -> tuple[float, float] | None:
    """Largest s in [lo, 1] with radius(s) <= TARGET_RADIUS, by a descending grid and bisection;
    with the radius there. None when no grid point qualifies."""
    grid = np.geomspace(1.0, lo, 60)
    prev = None
    for s in grid:
        if radius(s) <= TARGET_RADIUS:
            if prev is None:
                return float(s), radius(s)
            a, b = float(s), float(prev)  # a stable, b not
            for _ in range(30):
                mid = math.sqrt(a * b)
                if radius(mid) <= TARGET_RADIUS:
                    a = mid
                else:
                    b = mid
            return a, radius(a)
        prev = s
    return None


@dataclass(frozen=True)
class Suggestion:
    loop: str
    gain_scale: float | None  # scale all of the loop's gains by this (None: none found)
    gain_radius: float
    fastest_scale: float  # the scale with the smallest spectral radius on a grid 1 .. 0.01
    fastest_radius: float
    damper_scale: float | None  # followers: scale c_s, c_p alone
    damper_radius: float
    # followers with unanchored members: every follower anchored (gamma = 1) and the largest
    # stable scale of the gains then (None: not searched, or no scale found)
    anchored_scale: float | None
    anchored_radius: float
    rate_hz: float | None  # a setpoint rate that makes it stable at these gains
    rate_radius: float
    text: str


def suggest(mission: Any, profile: VehicleProfile, loop_name: str, rate_hz: float,
            tau: float) -> Suggestion:
    """What would make ``loop_name`` ("leader" or "follower") of ``mission`` stable."""
    g = mission.gains
    M_L, K_F, C_F = mission.M_L, mission.K_F, mission.C_F

    def radius_with(M: np.ndarray, K: np.ndarray | None, C: np.ndarray | None,
                    rate: float = rate_hz) -> float:
        lp = loops(M, K, C, profile, rate)
        return (lp[0] if loop_name == "leader" else lp[1]).gain_radius(rate, tau)

    if loop_name == "leader":
        def scaled(s: float) -> float:
            return radius_with(s * M_L, None, None)
        ds = None
    else:
        def scaled(s: float) -> float:
            return radius_with(M_L, s * K_F, s * C_F)
        # dampers alone: C_F = c_s L_F + c_p Gamma scales with (c_s, c_p)
        ds = _largest_stable_scale(lambda s: radius_with(M_L, K_F, s * C_F), lo=0.05)
    gs = _largest_stable_scale(scaled)
    anch = None
    if loop_name == "follower" and min(mission.gamma, default=1.0) <= 0.0:
        # a follower far from every anchor is held only through the ring's springs: its slow
        # modes need stiff gains that a delayed loop cannot take. Anchoring every follower
        # (each also measures its own leader, Table info's anchored row) lifts lambda_min(K_F)
        # to k_p.
        K_a, C_a = follower_matrices(mission.follower_graph, np.ones(len(mission.gamma)),
                                     g.k_s, g.c_s, g.k_p, g.c_p)[:2]
        anch = _largest_stable_scale(lambda s: radius_with(M_L, s * K_a, s * C_a))
    grid = np.geomspace(1.0, 1e-2, 41)
    radii = [scaled(float(s)) for s in grid]
    fastest = (float(grid[int(np.argmin(radii))]), float(min(radii)))  # smallest radius
    best_rate, best_r = None, math.inf
    for f in np.geomspace(RATE_RANGE_HZ[0], RATE_RANGE_HZ[1], 40):
        rr = radius_with(M_L, K_F, C_F, float(f)) if loop_name == "follower" else \
            radius_with(M_L, None, None, float(f))
        if rr < best_r:
            best_rate, best_r = float(f), rr
    parts = []
    if gs is not None:
        s, r = gs
        if loop_name == "leader":
            parts.append(f"scale M_L by {s:.3g} or less (k_c {g.k_c * s:.3g}, k_g "
                         f"{g.k_g * s:.3g} 1/s): spectral radius {r:.4f}")
        else:
            parts.append(f"scale K_F and C_F by {s:.3g} or less (k_s {g.k_s * s:.3g}, c_s "
                         f"{g.c_s * s:.3g}, k_p {g.k_p * s:.3g}, c_p {g.c_p * s:.3g}): "
                         f"spectral radius {r:.4f}; fastest decay at scale {fastest[0]:.3g} "
                         f"(radius {fastest[1]:.4f}, {-math.log(fastest[1]) * rate_hz:.2f} 1/s)")
    else:
        parts.append("no scale of the gains down to 1/1000 stabilises it")
    if anch is not None:
        s, r = anch
        held = sum(x > 0 for x in mission.gamma)
        parts.append(f"or anchor every follower (gamma = 1; now {held} "
                     f"of {len(mission.gamma)}) and scale K_F and C_F by {s:.3g} or less (k_s "
                     f"{g.k_s * s:.3g}, c_s {g.c_s * s:.3g}, k_p {g.k_p * s:.3g}, c_p "
                     f"{g.c_p * s:.3g}): spectral radius {r:.4f}, lambda_min(K_F) "
                     f"{g.k_p * s:.3g} 1/s^2")
    if ds is not None:
        parts.append(f"or the dampers alone by {ds[0]:.3g} (c_s {g.c_s * ds[0]:.3g}, c_p "
                     f"{g.c_p * ds[0]:.3g} 1/s): radius {ds[1]:.4f}")
    if best_r <= TARGET_RADIUS:
        parts.append(f"or at these gains a setpoint rate of {best_rate:.1f} Hz: radius "
                     f"{best_r:.4f}")
    else:
        parts.append(f"no setpoint rate in {RATE_RANGE_HZ[0]:g}-{RATE_RANGE_HZ[1]:g} Hz "
                     f"stabilises it at these gains (best {best_r:.4f} at {best_rate:.1f} Hz): "
                     f"the {tau * 1e3:.0f} ms delay dominates")
    return Suggestion(loop_name, gs[0] if gs else None, gs[1] if gs else math.nan, *fastest,
                      ds[0] if ds else None, ds[1] if ds else math.nan,
                      anch[0] if anch else None, anch[1] if anch else math.nan,
                      best_rate if best_r <= TARGET_RADIUS else None, best_r,
                      f"to make the {loop_name} loop stable: " + "; ".join(parts))
