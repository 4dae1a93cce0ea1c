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

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from chua_mission.check.stability import GAIN_MARGIN, Loop, follower_loop, leader_loop
from chua_mission.model.graphs import follower_matrices
from chua_mission.model.lookahead import AxisModel, profile_axis_model
from chua_mission.model.response import ResponseModel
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


def compensated(mission: Any) -> bool:
    """The mission's ``[flight] delay_compensation``: the laws fed states predicted over the
    delay (:mod:`chua_mission.model.lookahead`), the check models it. Read from the table
    itself: the check sits below flight/, whose ``load_flight_settings`` validates the whole
    table (same field, default false)."""
    from chua_mission.tomlfields import Table

    flight = Table(mission.extensions.get("flight", {}), "flight", mission.source)
    return flight.bool("delay_compensation", False)


def lookahead_models(profile: VehicleProfile, n_leaders: int, n_followers: int,
                     rate_hz: float) -> tuple[AxisModel, AxisModel]:
    """The predictor's models of the leaders and the followers flown with ``profile``."""
    h = 1.0 / rate_hz
    return (AxisModel.of([profile_axis_model(profile, True, h)] * n_leaders),
            AxisModel.of([profile_axis_model(profile, False, h, True)] * max(n_followers, 1)))


MISMATCH = 0.2  # the predictor's robustness margin: plant dead time and gains off by +-20 %


def mismatched(response: ResponseModel, dead: float, gains: float) -> ResponseModel:
    """``response`` with its dead time scaled by ``dead`` and its loop and acceleration gains
    by ``gains`` (the plant a nominal predictor meets)."""
    return dataclasses.replace(
        response, dead_time_s=response.dead_time_s * dead,
        velocity_loop_gain=response.velocity_loop_gain * gains,
        acceleration_gain=response.acceleration_gain * gains,
        acceleration_ff_gain=response.acceleration_ff_gain * gains)


def mismatch_corners() -> list[tuple[float, float]]:
    """(dead time, gains) factors of the robustness margin's four corners."""
    return [(1.0 + a * MISMATCH, 1.0 + b * MISMATCH) for a in (-1, 1) for b in (-1, 1)]


def loops(M_L: np.ndarray, K_F: np.ndarray | None, C_F: np.ndarray | None,
          profile: VehicleProfile, rate_hz: float, predicted: bool = False,
          mismatch: tuple[float, float] | None = None) -> list[Loop]:
    """The leader loop and (with followers) the follower loop the profile flies;
    ``predicted``: the laws fed the states predicted over the delay; ``mismatch``: the plant
    with its dead time and gains scaled by these factors, the predictor keeping the
    identified model (:func:`mismatched`; identified profiles only)."""
    pr = True if predicted else None
    if not identified(profile):
        out = [leader_loop(M_L, predictor=pr)]
        if K_F is not None and K_F.size:
            out.append(follower_loop(K_F, C_F, predictor=pr))
        return out
    r, extra = profile.response, 0.0
    if predicted and mismatch is not None:
        pr, r = r, mismatched(r, *mismatch)
        extra = r.dead_time_s - pr.dead_time_s
    k = None if profile.velocity_tracking == "kinematic" else r.velocity_loop_gain
    out = [leader_loop(M_L, k, r.drag_per_s, r.velocity_loop_integral_gain,
                       leader_position_gain(profile), predictor=pr, extra_delay_s=extra,
                       lag_s=r.acceleration_lag_s)]
    if K_F is not None and K_F.size:
        h = 1.0 / rate_hz if follower_velocity_ff(profile) else None
        out.append(follower_loop(K_F, C_F, r, h, predictor=pr,
                                           extra_delay_s=extra,
                                           compensated=profile.setpoints != "tracking"))
    return out


def _largest_stable_scale(radius: Any, lo: float = 1e-3, target: float = TARGET_RADIUS,
                          iters: int = 30) -> tuple[float, float] | None:
    """Largest s in [lo, 1] with radius(s) <= target, by a descending grid and bisection;
    with the radius there. None when no grid point qualifies."""
    grid = np.geomspace(1.0, lo, 60)
    prev = None
    for s in grid:
        if radius(s) <= target:
            if prev is None:
                return float(s), radius(s)
            a, b = float(s), float(prev)  # a stable, b not
            for _ in range(iters):
                mid = math.sqrt(a * b)
                if radius(mid) <= target:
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
    # the largest scale of the loop's gains that is stable at all (radius < 1; None: none),
    # the gain_scale when that decays fast enough
    stable_scale: float | None = None


def slow_text(radius: float, rate_hz: float) -> str:
    """A stable radius as a decay rate and time constant: ``-ln(radius) * rate`` 1/s."""
    decay = -math.log(radius) * rate_hz
    return f"radius {radius:.4f}, slowest mode decaying at {decay:.3g} 1/s (time constant " \
        f"{1.0 / decay:.3g} s)"


def _slow_or_unstable(loop_name: str, scaled: Any, fastest: tuple[float, float],
                      rate_hz: float, K_F: np.ndarray | None) -> tuple[str, float | None]:
    """What is true when no scale reaches TARGET_RADIUS: either smaller gains are stable but
    decay slower than the target (how slow, and, for the followers, how far a steady leader
    acceleration of 1 m/s^2 leaves them behind their slots: max K_F^-1 1 at that scale,
    eq:follower_state at rest), or no scale down to 1/1000 is stable at all. With the largest
    stable scale (None: none)."""
    stable = _largest_stable_scale(scaled, target=1.0 - 1e-9, iters=10)
    if stable is None:
        return "no scale of the gains down to 1/1000 stabilises it", None
    s_f, r_f = fastest
    if not r_f < 1.0:  # stable only below the grid's 1/100: report the largest stable scale
        s_f, r_f = stable
    text = (f"scaled by {stable[0]:.3g} or less the gains are stable, but none decays as fast "
            f"as the radius {TARGET_RADIUS} per period asked of a suggestion: at its fastest "
            f"(scale {s_f:.3g}) {slow_text(r_f, rate_hz)}")
    if loop_name == "follower" and K_F is not None and K_F.size:
        lag = float(np.max(np.abs(np.linalg.solve(s_f * K_F, np.ones(K_F.shape[0])))))
        text += (f"; at that scale a steady leader acceleration of 1 m/s^2 leaves the "
                 f"followers up to {lag:.3g} m behind their slots (max K_F^-1 1)")
    return text, stable[0]


def scaled_loop(mission: Any, profile: VehicleProfile, loop_name: str, s: float,
                rate_hz: float) -> Loop:
    """``loop_name`` ("leader" or "follower") of ``mission`` as ``profile`` flies it, with that
    loop's gains scaled by ``s`` (M_L; or K_F and C_F)."""
    M, K, C = ((s * mission.M_L, None, None) if loop_name == "leader"
               else (mission.M_L, s * mission.K_F, s * mission.C_F))
    lp = loops(M, K, C, profile, rate_hz, compensated(mission))
    return lp[0] if loop_name == "leader" else lp[1]


def margin_text(mission: Any, profile: VehicleProfile, loop_name: str, rate_hz: float,
                tau: float) -> str:
    """For a stable loop without the gain margin: the largest scale of its gains that stays
    stable with them multiplied by ``GAIN_MARGIN`` (what a flight in gusts needs:
    a loop at its bound rings up when the autopilot's jerk and acceleration limits add lag)."""
    g = mission.gains

    def radius(s: float) -> float:
        return scaled_loop(mission, profile, loop_name, s, rate_hz).radius(
            rate_hz, tau, GAIN_MARGIN)

    found = _largest_stable_scale(radius, lo=0.01, target=1.0 - 1e-9, iters=12)
    m = f"{GAIN_MARGIN:g}"
    if found is None:
        return f"no scale of the gains down to 1/100 keeps a gain margin of {m}"
    s = found[0]
    if loop_name == "leader":
        return (f"for a gain margin of {m}: scale M_L by {s:.3g} or less (k_c {g.k_c * s:.3g}, "
                f"k_g {g.k_g * s:.3g} 1/s)")
    return (f"for a gain margin of {m}: scale K_F and C_F by {s:.3g} or less (k_s "
            f"{g.k_s * s:.3g}, c_s {g.c_s * s:.3g}, k_p {g.k_p * s:.3g}, c_p {g.c_p * s:.3g}), "
            "or soften the springs more than the dampers")


def _best_rate(radius_at: Callable[[float], float]) -> tuple[float | None, float]:
    """(rate, radius): of 40 setpoint rates log-spaced over RATE_RANGE_HZ, the one whose loop
    has the smallest spectral radius ``radius_at(rate)``."""
    best_rate, best_r = None, math.inf
    for f in np.geomspace(RATE_RANGE_HZ[0], RATE_RANGE_HZ[1], 40):
        rr = radius_at(float(f))
        if rr < best_r:
            best_rate, best_r = float(f), rr
    return best_rate, best_r


def _alternatives(mission: Any, anch: tuple[float, float] | None,
                  ds: tuple[float, float] | None, best_rate: float | None, best_r: float,
                  tau: float) -> list[str]:
    """The suggestion's other ways to stability: anchoring every follower, the dampers alone,
    another setpoint rate (or why none helps)."""
    g = mission.gains
    parts = []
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
    return parts


def suggest(mission: Any, profile: VehicleProfile, loop_name: str, rate_hz: float,
            tau: float) -> Suggestion:
    """What would make ``loop_name`` ("leader" or "follower") of ``mission`` stable."""
    g = mission.gains
    M_L, K_F, C_F = mission.M_L, mission.K_F, mission.C_F
    pred = compensated(mission)

    def radius_with(M: np.ndarray, K: np.ndarray | None, C: np.ndarray | None,
                    rate: float = rate_hz) -> float:
        lp = loops(M, K, C, profile, rate, pred)
        return (lp[0] if loop_name == "leader" else lp[1]).gain_radius(rate, tau)

    def scaled(s: float) -> float:
        return scaled_loop(mission, profile, loop_name, s, rate_hz).gain_radius(rate_hz, tau)

    if loop_name == "leader":
        ds = None
    else:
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
    best_rate, best_r = _best_rate(
        lambda f: radius_with(M_L, K_F, C_F, f) if loop_name == "follower"
        else radius_with(M_L, None, None, f))
    parts = []
    stable_scale = None if gs is None else gs[0]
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
        slow, stable_scale = _slow_or_unstable(loop_name, scaled, fastest, rate_hz, K_F)
        parts.append(slow)
    parts += _alternatives(mission, anch, ds, best_rate, best_r, tau)
    return Suggestion(loop_name, gs[0] if gs else None, gs[1] if gs else math.nan, *fastest,
                      ds[0] if ds else None, ds[1] if ds else math.nan,
                      anch[0] if anch else None, anch[1] if anch else math.nan,
                      best_rate if best_r <= TARGET_RADIUS else None, best_r,
                      f"to make the {loop_name} loop stable: " + "; ".join(parts), stable_scale)
