"""Progress-rate schedule and stop (eq:schedule), its band (eq:band) and windows (eq:windows).

:func:`rate` is the only place in the project where the rate ``sdot`` is computed: the ideal
simulation calls it at every RK4 stage; the flight's leader 1 calls its one-sample form
:func:`rate_scalar` (the same operations in plain floats, equal to the last bit).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class RateParams:
    """Parameters of eq:schedule.

    v0: nominal speed, m/s (> 0). kappa: modulation depth, 0 <= kappa < 1 (0 is the
    constant-rate baseline). B1: saturation level of xi_1 (> 0). D: route length, m; the rate
    is zero once s >= D.

    Fields may be numpy arrays broadcastable against ``xi1`` (e.g. per-trial ``kappa`` in a
    batched ensemble). Later extensions (soft start, finite braking) are added as optional
    fields with defaults that reproduce the paper's schedule exactly.
    """

    v0: float
    kappa: float
    B1: float
    D: float
    # Flyable start and stop (beyond the paper; see "Soft start and finite braking" below).
    # The defaults (0) reproduce eq:schedule exactly.
    start_time: Any = 0.0  # T_r, s: the rate ramps from 0 to the oscillator rate over T_r
    start_shape: str = "smooth"  # "linear" (constant acceleration) or "smooth" (finite jerk)
    brake_distance: Any = 0.0  # d_b, m: the rate brakes to 0 over the last d_b metres
    brake_shape: str = "smooth"  # "constant" (constant deceleration) or "smooth" (finite jerk)

    @property
    def v_min(self) -> Any:
        """Lower band edge v0 (1 - kappa), m/s (eq:band)."""
        return self.v0 * (1.0 - self.kappa)

    @property
    def v_max(self) -> Any:
        """Upper band edge v0 (1 + kappa), m/s (eq:band)."""
        return self.v0 * (1.0 + self.kappa)


def sat(y: Any) -> Any:
    """sat(y) = max(-1, min(y, 1))."""
    return np.clip(y, -1.0, 1.0)


def rate(t: Any, s: Any, xi1: Any, params: RateParams) -> Any:
    """Progress rate sdot, m/s (eq:schedule).

    t: time since start, s (unused by the paper's schedule; kept for the soft-start
    extension). s: distance travelled along the route at the last sample, m; the stop rule
    ``sdot = 0 for s >= D`` is a sampled decision, so within the step that contains the
    arrival s overshoots D by at most v_max dt (the paper's "overshoot within the arrival
    step"). xi1: first oscillator coordinate. Broadcasts over all arguments.
    """
    sat1 = np.minimum(np.maximum(np.divide(xi1, params.B1), -1.0), 1.0)  # sat(xi1 / B1)
    moving = params.v0 * (1.0 + params.kappa * sat1)
    if _active(params.start_time):
        moving = moving * start_factor(np.divide(t, params.start_time), params.start_shape)
    if _active(params.brake_distance):
        moving = moving * brake_factor(np.divide(np.subtract(params.D, s), params.brake_distance),
                                       params.brake_shape)
    sdot = np.where(np.less(s, params.D), moving, 0.0)
    if np.ndim(sdot) == 0:
        return float(sdot)
    return sdot


def rate_scalar(t: float, s: float, xi1: float, params: RateParams) -> float:
    """:func:`rate` for one sample with scalar parameters, in plain floats: bit for bit the
    same value (the same IEEE operations in the same order, numpy's own cbrt), a fraction of
    the time. The generating leader evaluates it at four RK4 stages per
    integration step, every control period (tests/model/test_schedule_scalar.py)."""
    if not s < params.D:
        return 0.0
    y = xi1 / params.B1
    sat1 = min(max(y, -1.0), 1.0) if y == y else y  # NaN passes, as np.maximum's
    moving = params.v0 * (1.0 + params.kappa * sat1)
    if params.start_time > 0:
        x = min(max(t / params.start_time, 0.0), 1.0)
        moving = moving * (x if params.start_shape == "linear" else x * x * (3.0 - 2.0 * x))
    if params.brake_distance > 0:
        y = min(max((params.D - s) / params.brake_distance, 0.0), 1.0)
        if params.brake_shape == "constant":
            moving = moving * math.sqrt(y)
        else:
            b = y * (2.0 - y)  # 1 before the braking: cbrt(1) = 1 exactly, no numpy call
            c = 1.0 if b == 1.0 else float(np.cbrt(b))  # numpy's cbrt: libm's differs in
            moving = moving * (c * c)  # the last bit
    return moving


def band(params: RateParams) -> tuple[float, float]:
    """(v_min, v_max), m/s (eq:band)."""
    return float(params.v_min), float(params.v_max)


def windows(params: RateParams, R_A: float) -> dict[str, tuple[float, float]]:
    """Entry and arrival windows of the reference, s (eq:windows).

    ``{"entry": (T_A_lo, T_A_hi), "arrival": (T_g_lo, T_g_hi)}`` with
    T_g in [D/v_max, D/v_min] and T_A in [(D-R_A)/v_max, (D-R_A)/v_min].
    With a soft start or finite braking these are the generalized windows of
    :func:`flyable_windows` (which reduce to eq:windows when both are off).
    """
    if _active(params.start_time) or _active(params.brake_distance):
        return flyable_windows(params, R_A)
    v_min, v_max = band(params)
    D = float(params.D)
    return {"entry": ((D - R_A) / v_max, (D - R_A) / v_min),
            "arrival": (D / v_max, D / v_min)}


# ----------------------------------------------------------------------------------------------
# Soft start and finite braking (beyond the paper).
#
# The rate becomes  sdot = v0 [1 + kappa sat(xi_1 / B1)] phi(t / T_r) h((D - s) / d_b)  for
# s < D and 0 after, with a start ramp phi (0 at 0, 1 from 1 on) and a brake factor h (0 at 0,
# 1 from 1 on). Along s define the effective distance  Psi(s) = int_0^s ds' / h((D - s') / d_b)
# and along t the effective time  Phi(t) = int_0^t phi(t' / T_r) dt'.  Then
# d Psi(s(t)) / dt = v0 [1 + kappa sat(.)] phi  lies in [v_min, v_max] phi (eq:band), so
# v_min Phi(t) <= Psi(s(t)) <= v_max Phi(t) and the first time s reaches a level l obeys
#     Phi^-1(Psi(l) / v_max) <= T(l) <= Phi^-1(Psi(l) / v_min),
# the counterpart of eq:windows (l = D - R_A: entry, l = D: arrival). Psi(D) is finite because
# int_0 dy / h(y) converges for both brake shapes, so s reaches D in finite time and stops
# there exactly (h(0) = 0): no overshoot, no ideal stop. Phi(t) = t - T_r / 2 once t >= T_r
# for both ramp shapes (int_0^1 phi = 1/2): the soft start costs T_r / 2 of transit time.
# Psi(D) = D - d_b + I_h d_b with I_h = int_0^1 dy / h(y) (2 for "constant", about 2.103 for
# "smooth"). Derivation and tests: docs/check.md, tests/check/test_check_schedule.py.

START_SHAPES = ("linear", "smooth")
BRAKE_SHAPES = ("constant", "smooth")
# max over the ramp of phi'(x): linear 1, smooth (3x^2 - 2x^3) 1.5
_START_SLOPE = {"linear": 1.0, "smooth": 1.5}
# max over y in [0, 1] of h(y) h'(y): sets the peak braking deceleration v^2 max(h h') / d_b.
# constant: h = sqrt(y), h h' = 1/2 everywhere; smooth: h = (y (2 - y))^(2/3), max at y(2-y)=2/5
_BRAKE_HH = {"constant": 0.5, "smooth": (4.0 / 3.0) * 0.4 ** (1.0 / 3.0) * 0.6 ** 0.5}


def _active(x: Any) -> bool:
    if isinstance(x, float | int):  # the common scalar case, kept cheap: rate() runs per stage
        return x > 0
    return bool(np.any(np.asarray(x) > 0))


def start_factor(x: Any, shape: str = "smooth") -> Any:
    """Ramp phi(x), x = t / T_r: 0 at x <= 0, 1 at x >= 1; linear x or smooth 3x^2 - 2x^3."""
    x = np.clip(x, 0.0, 1.0)
    if shape == "linear":
        return x
    return x * x * (3.0 - 2.0 * x)


def brake_factor(y: Any, shape: str = "smooth") -> Any:
    """Brake factor h(y), y = (D - s) / d_b: 0 at y <= 0, 1 at y >= 1.

    "constant": h = sqrt(y), so at a constant oscillator rate v the reference decelerates at
    exactly v^2 / (2 d_b) until it stops at D. "smooth": h = (y (2 - y))^(2/3): h'(1) = 0 (no
    acceleration step at brake onset) and near the goal sdot ~ (D - s)^(2/3), for which the
    reference jerk stays bounded and the deceleration returns to 0 at the stop.
    """
    y = np.clip(y, 0.0, 1.0)
    if shape == "constant":
        return np.sqrt(y)
    return np.cbrt(y * (2.0 - y)) ** 2


def start_time_for_acceleration(a_start: float, v_max: float, shape: str = "smooth") -> float:
    """T_r (s) whose ramp accelerates the reference by at most ``a_start`` m/s^2 at v_max."""
    return _START_SLOPE[shape] * v_max / a_start


def brake_distance_for_deceleration(b: float, v_max: float, shape: str = "smooth") -> float:
    """d_b (m) whose braking decelerates the reference by at most ``b`` m/s^2 from v_max.

    Peak deceleration from an oscillator rate v: v^2 max(h h') / d_b (plus the oscillator's own
    rate change times h, which is small and which ``chua-mission check`` measures).
    """
    return _BRAKE_HH[shape] * v_max**2 / b


def _gauss(f: Any, a: float, b: float, n: int = 64) -> float:
    x, w = np.polynomial.legendre.leggauss(n)
    mid, half = 0.5 * (a + b), 0.5 * (b - a)
    return float(half * np.sum(w * f(mid + half * x)))


def brake_integral(y0: float, shape: str = "smooth") -> float:
    """int_{y0}^1 dy / h(y) for 0 <= y0 <= 1 (the braking stretch of Psi, per metre of d_b)."""
    y0 = min(max(float(y0), 0.0), 1.0)
    if shape == "constant":
        return 2.0 * (1.0 - math.sqrt(y0))
    # y = z^3 removes the singularity: dy / h = 3 (2 - z^3)^(-2/3) dz
    return _gauss(lambda z: 3.0 * (2.0 - z**3) ** (-2.0 / 3.0), y0 ** (1.0 / 3.0), 1.0)


def effective_distance(level: float, params: RateParams) -> float:
    """Psi(level), m: the distance at full rate that takes as long as reaching ``level``."""
    D, d_b = float(params.D), float(params.brake_distance)
    if d_b <= 0 or level <= D - d_b:
        return float(level)
    return (D - d_b) + d_b * brake_integral((D - level) / d_b, params.brake_shape)


def effective_time_inverse(y: float, params: RateParams) -> float:
    """Phi^-1(y), s: the time at which the soft-started effective time Phi reaches ``y``."""
    T_r = float(params.start_time)
    if T_r <= 0:
        return float(y)
    if y >= 0.5 * T_r:
        return y + 0.5 * T_r
    target = y / T_r  # solve P(x) = target on [0, 1], P(x) = int_0^x phi
    if params.start_shape == "linear":
        return T_r * math.sqrt(2.0 * target)
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if mid**3 - 0.5 * mid**4 < target:
            lo = mid
        else:
            hi = mid
    return T_r * 0.5 * (lo + hi)


def flyable_windows(params: RateParams, R_A: float) -> dict[str, tuple[float, float]]:
    """Entry and arrival windows with a soft start and finite braking, s.

    T(l) in [Phi^-1(Psi(l) / v_max), Phi^-1(Psi(l) / v_min)] for l = D - R_A (entry) and
    l = D (arrival); see the block comment above. Reduces to eq:windows for T_r = d_b = 0.
    """
    v_min, v_max = band(params)
    out = {}
    for key, level in (("entry", float(params.D) - R_A), ("arrival", float(params.D))):
        psi = effective_distance(level, params)
        out[key] = (effective_time_inverse(psi / v_max, params),
                    effective_time_inverse(psi / v_min, params))
    return out
