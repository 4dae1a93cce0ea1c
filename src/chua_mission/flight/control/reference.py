"""The generating leader's onboard reference: oscillator + schedule stepped per control period.

eq:reference, eq:schedule, eq:chua. Leader 1 integrates the Chua oscillator with the model's
RK4 stepper (:class:`chua_mission.model.oscillator.ChuaStepper`) at the mission's integration
step ``h`` (the ideal simulation's dt), and the progress ``s`` with the model's
:func:`chua_mission.model.schedule.rate` evaluated at the four RK4 stages, the stop decision
sampled at the start of each step, exactly as the ideal simulation does. A control period T is
``T / h`` such steps (T must be a whole multiple of h; otherwise h is shortened to T / ceil(T/h)
and the difference is stated in :attr:`ReferenceGenerator.h`).

The rate broadcast for a period is its period average ``(s(t+T) - s(t)) / T``: a leader that
holds the broadcast value over the period as its velocity feedforward then advances by exactly
the reference's progress ds, so zero-order hold adds no along-route error (the point value
sdot(t) would add up to |d sdot/dt| T^2 / 2 per period). Since the generating leader computes
the coming period before it sends, this needs no look-ahead of anything it does not own.
"""

from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np

from chua_mission.model.oscillator import ChuaParams, ChuaStepper
from chua_mission.model.schedule import RateParams, rate, rate_scalar

_STAGES = np.array([0.0, 0.5, 0.5, 1.0])  # RK4 stage times, fractions of the step
# control periods integrated in one go: the reference depends on nothing measured, and one
# batch every half second (at 50 Hz) costs the agent less CPU than one period at a time
# in each wake-up, its code and data cold
AHEAD = 25


class ReferenceGenerator:
    """Oscillator state xi, progress s, rate; advanced one control period at a time.

    p_s, p_goal: (2,) m, mission plane (the endpoints as read back from the autopilot).
    chua: oscillator parameters; xi0: (3,) initial state; schedule: the mission's
    :class:`RateParams` (its D is replaced by |p_goal - p_s|, what this leader stores);
    h: integration step, s; period: control period T, s.

    As in the ideal simulation, s is set to D at the sample where it first reaches D (the
    overshoot within that step shows as a small pinning error of leader 1).
    """

    __slots__ = ("p_s", "p_goal", "D", "u", "params", "chua", "h", "n_sub", "period",
                 "_stepper", "xi", "s", "t", "T_g", "_k", "_next", "_ahead")

    def __init__(self, p_s: np.ndarray, p_goal: np.ndarray, chua: ChuaParams, xi0: np.ndarray,
                 schedule: RateParams, h: float, period: float):
        self.p_s = np.asarray(p_s, dtype=float).reshape(2)
        self.p_goal = np.asarray(p_goal, dtype=float).reshape(2)
        d = self.p_goal - self.p_s
        self.D = float(np.hypot(d[0], d[1]))
        if not self.D > 0:
            raise ValueError("p_s and p_goal coincide: the route has no direction")
        self.u = d / self.D  # eq:reference
        self.params = dataclasses.replace(schedule, D=self.D)
        self.chua = chua
        if not (h > 0 and period > 0):
            raise ValueError("h and period must be > 0")
        self.n_sub = max(1, math.ceil(period / h - 1e-9))
        self.h = period / self.n_sub
        self.period = float(period)
        self._stepper = ChuaStepper(chua, self.h)
        self.xi = np.array(xi0, dtype=float).reshape(3)
        self.s = 0.0
        self.t = 0.0
        self.T_g: float | None = None
        self._k = 0
        self._ahead: collections.deque = collections.deque()  # the periods after _next
        self._next = self._integrate(self.xi, self.s, self.T_g, 0)  # (xi, s, t_g) at the
        # end of the coming period

    @property
    def r(self) -> np.ndarray:
        """r = p_s + u s, m (eq:reference)."""
        return self.p_s + self.u * self.s

    @property
    def arrived(self) -> bool:
        return self.T_g is not None

    def _integrate(self, xi: np.ndarray, s: float, t_g: float | None,
                   k: int) -> tuple[np.ndarray, float, float | None]:
        """Integrate control period ``k`` (from t = k T) on from the state (xi, s, T_g) at
        its start (commits nothing)."""
        t = k * self.period
        h, p = self.h, self.params
        c0, c1, c2, c3 = (_STAGES * h).tolist()
        xT = xi.reshape(3, 1)  # the stepper's transposed layout (what its step() wraps)
        step = self._stepper.step_T
        for j in range(self.n_sub):
            xT, stages = step(xT)
            # sdot at the four RK4 stages, s held (sampled stop)
            x0, x1, x2, x3 = stages[:, 0].tolist()
            r0, r1 = rate_scalar(t + c0, s, x0, p), rate_scalar(t + c1, s, x1, p)
            r2, r3 = rate_scalar(t + c2, s, x2, p), rate_scalar(t + c3, s, x3, p)
            s_new = s + (h / 6.0) * (r0 + 2.0 * (r1 + r2) + r3)
            t = (k * self.n_sub + j + 1) * h
            if s < p.D <= s_new:
                s_new = p.D
                if t_g is None:
                    t_g = t
            s = s_new
        return xT[:, 0].copy(), s, t_g

    def point_rate(self) -> float:
        """sdot at the current sample (eq:schedule on xi_1(t), s(t)), m/s: what the ideal
        simulation records as its rate history."""
        return float(rate(self.t, self.s, float(self.xi[0]), self.params))

    def period_rate(self) -> float:
        """Average rate over the coming control period, m/s: (s(t+T) - s(t)) / T."""
        return (self._next[1] - self.s) / self.period

    def advance(self, dt: float | None = None) -> None:
        """Commit the coming control period (``dt`` must equal the period if given)."""
        if dt is not None and not math.isclose(dt, self.period, rel_tol=1e-9):
            raise ValueError(f"dt = {dt}: the reference advances one control period "
                             f"({self.period} s) at a time")
        self.xi, self.s, self.T_g = self._next
        self._k += 1
        self.t = self._k * self.period
        if not self._ahead:  # the coming AHEAD periods in one go (the same numbers)
            state, k = self._next, self._k
            for j in range(AHEAD):
                state = self._integrate(*state, k + j)
                self._ahead.append(state)
        self._next = self._ahead.popleft()
