"""Delay-compensated law inputs: each agent's state predicted over the delay to its command.

A command computed from a sample acts ``tau`` seconds later (telemetry age + link + vehicle
dead time, :func:`chua_mission.check.inner.delay`). Fed the sampled states, the paper's laws
(:mod:`chua_mission.model.laws`) act on a picture ``tau`` old; fed the states predicted to the
moment the command takes effect, they act on the present (a Smith predictor). Over
``[0, tau)`` after the sample the vehicle is driven by commands already sent: the one sent
``j`` periods before the sample acts on ``[tau - j h, tau - (j - 1) h)``. The laws themselves
are unchanged; only their inputs move.

Each agent's horizontal axis is modelled as the first-order response of the identified inner
loop (:mod:`chua_mission.model.response`, its linear part) to the law's own output ``u``
(a leader's velocity command, a follower's acceleration command):

    x' = v,   v' = g u + k_v v_s - lam v

(``v_s``: the agent's velocity measured at the sample the command was computed on), with,
per agent (:func:`axis_model`):

* leaders flying tracking setpoints or behind a velocity integral: ``g = lam = k + c`` (they
  reach their command: the position target and the integral remove the drag's offset);
  plain velocity setpoints ``g = k, lam = k + c``; kinematic leaders ``lam = inf``
  (``v = u`` at once);
* followers on acceleration setpoints: ``g = g_acc, lam = c_acc``; on the velocity one period
  ahead with the acceleration as feedforward (``v_sp = v_s + h u``, the loop's
  ``k (v_sp - v) + g_ff u - c v``): ``g = k h + g_ff, k_v = k, lam = k + c``;
  double-integrator followers ``g = 1, lam = 0``. ``k_v = 0`` but there.

With ``compensated`` (delay compensation: a follower's setpoint carries the velocity ``v^``
predicted to when it acts instead of ``v_s``, ``v_sp = v^ + h u``, and its acceleration the
identified drag at ``v^``, ``u + d v^`` with :func:`drag_feedforward` d; control/setpoints.py)
the loop's output is ``k (v^ - v) + c (v^ - v) + g u``: where the prediction holds
(``v^ = v``) the follower is a double integrator of gain g, ``lam = k_v = 0``, the model of
every agent's predictor, centralised or distributed alike (a neighbour's ``v^`` is not on
the wire). The check measures the loop with ``v^`` the prediction itself
(:func:`chua_mission.check.stability.follower_loop`).

Neither the acceleration and jerk limits nor the velocity integral's state are modelled (the
check measures what that mismatch costs). Pure numpy, vectorised over agents.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from chua_mission.model.response import ResponseModel


@dataclass(frozen=True)
class AxisModel:
    """Per-agent ``v' = g u + k_v v_s - lam v``: gain g (1/s for a velocity command, 1 for an
    acceleration), lam (1/s; inf: kinematic, v = u) and k_v (1/s), arrays (n,)."""

    gain: np.ndarray
    lam: np.ndarray
    vgain: np.ndarray

    @classmethod
    def of(cls, rows: list[tuple[float, float, float]]) -> AxisModel:
        a = np.array(rows, dtype=float).reshape(-1, 3)
        return cls(a[:, 0], a[:, 1], a[:, 2])

    def select(self, idx: np.ndarray) -> AxisModel:
        return AxisModel(self.gain[idx], self.lam[idx], self.vgain[idx])


def drag_feedforward(response: ResponseModel | None, velocity_ff: bool = False) -> float:
    """The acceleration (m/s^2) a follower's setpoint carries per m/s of its measured velocity
    so that the autopilot's output cancels the identified drag: ``c / g_ff`` on the velocity
    one period ahead with the acceleration as feedforward, ``c_acc / g_acc`` on acceleration
    setpoints (``response`` None: 0, the paper's ideal vehicles have none). The setpoint's
    acceleration is then ``u + drag_feedforward * v_s``, ``u`` the law's command."""
    if response is None:
        return 0.0
    if velocity_ff:
        return response.drag_per_s / response.acceleration_ff_gain
    return response.acc_drag / response.acceleration_gain


def profile_drag_feedforward(profile) -> float:
    """:func:`drag_feedforward` of a follower flown with ``profile`` (0 where followers get
    tracking targets or the profile has no identified ``[response]``)."""
    if not profile.response_identified or profile.setpoints == "tracking":
        return 0.0
    return drag_feedforward(profile.response, profile.acceleration_as_velocity_feedforward)


def axis_model(response: ResponseModel | None, leader: bool, period: float,
               velocity_ff: bool = False, reaches_command: bool = True,
               kinematic: bool = False, compensated: bool = False
               ) -> tuple[float, float, float]:
    """``(g, lam, k_v)`` of one agent (module docstring). ``response`` None: the paper's ideal
    vehicles (kinematic leaders, double-integrator followers); ``period``: the control period
    h (s); ``velocity_ff``: followers flown as velocity one period ahead with the acceleration
    as feedforward; ``reaches_command``: a leader's loop removes the drag offset (tracking
    setpoints or a velocity integral); ``kinematic``: the profile's leaders are kinematic;
    ``compensated``: followers' setpoints carry the predicted velocity and the drag (module
    docstring)."""
    if response is None or (leader and kinematic):
        return (1.0, math.inf, 0.0) if leader else (1.0, 0.0, 0.0)
    r = response
    k, c = r.velocity_loop_gain, r.drag_per_s
    if leader:
        return (k + c, k + c, 0.0) if reaches_command else (k, k + c, 0.0)
    if velocity_ff:
        g = k * period + r.acceleration_ff_gain
        return (g, 0.0, 0.0) if compensated else (g, k + c, k)
    return (r.acceleration_gain, 0.0 if compensated else r.acc_drag, 0.0)


def profile_axis_model(profile, leader: bool, period: float, compensated: bool = False
                       ) -> tuple[float, float, float]:
    """:func:`axis_model` of an agent flown with ``profile`` (a
    :class:`~chua_mission.profiles.VehicleProfile`, read by attribute): its identified
    ``[response]`` (none: the paper's ideal vehicles), how its followers are flown and whether
    its leaders reach their command (tracking setpoints or a velocity integral);
    ``compensated``: followers' setpoints carry the predicted velocity and the drag (module
    docstring; not followers on tracking targets)."""
    if not profile.response_identified:
        return axis_model(None, leader, period)
    r = profile.response
    tracking = profile.setpoints == "tracking" or (
        leader and profile.setpoints == "tracking-leaders")
    return axis_model(r, leader, period, profile.acceleration_as_velocity_feedforward,
                      tracking or r.velocity_loop_integral_gain > 0,
                      profile.velocity_tracking == "kinematic",
                      compensated and profile.setpoints != "tracking")


def profile_lag(profile, leader: bool) -> float:
    """The tilt lag (s) a compensated follower's prediction models (:class:`Lookahead`
    ``lag_s``): its profile's identified ``acceleration_lag_s``; 0 for leaders, followers on
    tracking targets and profiles without an identified ``[response]``."""
    if leader or not profile.response_identified or profile.setpoints == "tracking":
        return 0.0
    return profile.response.acceleration_lag_s


def segments(horizon_s: float, period: float) -> list[tuple[float, int]]:
    """The held inputs over ``[0, horizon_s)`` after a sample, oldest first: ``(length, j)``,
    the command sent ``j`` periods before the sample acting for ``length`` seconds."""
    if horizon_s < 0 or period <= 0:
        raise ValueError(f"need horizon_s >= 0 and period > 0 (got {horizon_s}, {period})")
    out = []
    J = int(math.ceil(horizon_s / period - 1e-9))
    for j in range(J, 0, -1):
        b = max(0.0, horizon_s - j * period)
        e = horizon_s - (j - 1) * period
        if e - b > 1e-12:
            out.append((e - b, j))
    return out


def head_segments(segs: list[tuple[float, int]], span_s: float) -> list[tuple[float, int]]:
    """The part of ``segs`` (:func:`segments`, oldest first from the sample) within the first
    ``span_s`` seconds after the sample; past their end, j = 0: the command computed on the
    sample itself. What carries a predictor's lag state to the next sample."""
    out, t = [], 0.0
    for length, j in segs:
        if t >= span_s - 1e-12:
            break
        take = min(length, span_s - t)
        out.append((take, j))
        t += take
    if span_s - t > 1e-12:
        out.append((span_s - t, 0))
    return out


def history_length(horizon_s: float, period: float) -> int:
    """How many past commands a prediction over ``horizon_s`` reads."""
    return max((j for _, j in segments(horizon_s, period)), default=0)


def _advance(x: np.ndarray, v: np.ndarray, u: np.ndarray, vs: np.ndarray, m: AxisModel,
             T: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact solution over T of x' = v, v' = g u + k_v v_s - lam v with u, v_s held (lam
    inf: v = u); x, v, u, vs (..., n, 2)."""
    g, lam = m.gain[:, None], m.lam[:, None]
    fin = np.isfinite(lam)
    lf = np.where(fin, lam, 0.0)
    pos = lf > 0
    safe = np.where(pos, lf, 1.0)
    e = np.where(pos, np.exp(-safe * T), 1.0)
    phi1 = np.where(pos, (1.0 - e) / safe, T)  # int_0^T e^{-lam s} ds
    phi2 = np.where(pos, (T - phi1) / safe, 0.5 * T * T)
    b = g * u + m.vgain[:, None] * vs
    return (np.where(fin, x + v * phi1 + b * phi2, x + u * T),
            np.where(fin, v * e + b * phi1, u))


def predict(x: np.ndarray, v: np.ndarray, past: np.ndarray, model: AxisModel,
            horizon_s: float, period: float, past_v: np.ndarray | None = None,
            segs: list[tuple[float, int]] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """States predicted ``horizon_s`` ahead of the sample ``(x, v)``, each (..., n, 2) m and
    m/s, from the commands already sent: ``past`` (J, ..., n, 2), ``past[j - 1]`` the command
    sent j periods before the sample, and ``past_v`` likewise the velocities measured at those
    samples (None: zeros; only agents with k_v > 0 read them). A missing older command: zeros
    (the vehicle held). ``segs``: the held inputs (:func:`timed_segments`; None:
    :func:`segments` of ``horizon_s`` and ``period``)."""
    xp, vp = np.asarray(x, dtype=float), np.asarray(v, dtype=float)
    past = np.asarray(past, dtype=float)
    zero = np.zeros_like(xp)
    for length, j in segments(horizon_s, period) if segs is None else segs:
        known = j <= past.shape[0]
        u = past[j - 1] if known else zero
        vs = past_v[j - 1] if known and past_v is not None else zero
        xp, vp = _advance(xp, vp, u, vs, model, length)
    return xp, vp


def _advance_lagged(x: np.ndarray, v: np.ndarray, a: np.ndarray, u: np.ndarray,
                    g: np.ndarray, lag: np.ndarray, T: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact solution over T of x' = v, v' = a, a' = (g u - a) / lag with u held: a
    compensated follower behind its tilt's lag; x, v, a, u (n, 2), g and lag (n, 1)."""
    b = g * u
    e = np.exp(-T / lag)
    d = (a - b) * lag
    return (x + v * T + 0.5 * b * T * T + d * (T - lag * (1.0 - e)),
            v + b * T + d * (1.0 - e), b + (a - b) * e)


def timed_segments(times: np.ndarray, t: float, age_s: float, act_s: float
                   ) -> list[tuple[float, int]]:
    """:func:`segments` from the times the commands were really sent: the sample at ``t`` is
    ``age_s`` old, a command sent at ``times[j - 1]`` (newest first; -inf: none) acts from
    ``act_s`` after it until the next one does. Oldest first; j past ``len(times)``: none."""
    t0, t1 = t - age_s, t + act_s
    starts = np.asarray(times, dtype=float) + act_s  # (J,) decreasing
    cuts = sorted({t0, t1, *(float(x) for x in starts if t0 < x < t1)})
    out = []
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        if b - a <= 1e-12:
            continue
        due = np.flatnonzero(starts <= a + 1e-12)
        out.append((b - a, int(due[0]) + 1 if due.size else len(starts) + 1))
    return out


class Lookahead:
    """The predictor of a runner or an agent: ``n`` agents, each with its own horizon
    ``horizon_s`` (n,) s, of which ``act_s`` (n,) s (link and dead time; default the whole
    horizon) lie after the tick that computes the command, and the commands they sent, newest
    first.

    :meth:`predict` the states at a sample to their horizons; :meth:`sent` records the
    commands computed on it (the laws' outputs, (n, 2)) before the next sample. Given the
    ticks' times ``t`` (s), the commands act from when they were really sent (a late tick
    holds the previous command longer); without, every period is ``period``.
    """

    def __init__(self, model: AxisModel, horizon_s: np.ndarray, period: float,
                 act_s: np.ndarray | None = None, lag_s: np.ndarray | None = None) -> None:
        self.model, self.period = model, float(period)
        n = model.gain.shape[0]
        # the agents behind a tilt lag (compensated followers: lam = k_v = 0), and their
        # acceleration as the model has it at the newest sample, carried to the next by
        # sent() over the first period of the prediction (check/loop_matrices.py does so)
        self.lag = np.zeros(n) if lag_s is None else np.broadcast_to(
            np.asarray(lag_s, dtype=float), (n,)).copy()
        lagged = self.lag > 0
        if np.any(lagged & ((model.lam != 0) | (model.vgain != 0))):
            raise ValueError("a tilt lag is modelled for compensated followers only "
                             "(lam = k_v = 0)")
        self.acc = np.zeros((n, 2))
        self._heads: list[tuple[np.ndarray, list[tuple[float, int]]]] = []
        self.horizon_s = np.broadcast_to(np.asarray(horizon_s, dtype=float), (n,)).copy()
        self.act_s = self.horizon_s.copy() if act_s is None else \
            np.broadcast_to(np.asarray(act_s, dtype=float), (n,)).copy()
        keys = sorted(set(zip(self.horizon_s.tolist(), self.act_s.tolist(), strict=True)))
        self.groups = [(hz, act, np.flatnonzero((self.horizon_s == hz) & (self.act_s == act)))
                       for hz, act in keys]
        J = max(history_length(hz, period) for hz, _, _ in self.groups)
        self.past = np.zeros((2 * max(1, J) + 2, n, 2))  # ticks may come faster than period
        self.past_v = np.zeros_like(self.past)
        self.times = np.full(self.past.shape[0], -np.inf)  # when each was sent, s
        self._v = np.zeros((n, 2))  # the velocities of the newest sample

    def predict(self, x: np.ndarray, v: np.ndarray, t: float | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
        """(x, v) (n, 2) at the sample of the tick at ``t`` -> predicted (x, v) (n, 2), m and
        m/s."""
        self._v = np.array(v, dtype=float)
        xp, vp = np.array(x, dtype=float), np.array(v, dtype=float)
        self._heads = []
        for hz, act, idx in self.groups:
            segs = segments(hz, self.period) if t is None else \
                timed_segments(self.times, t, hz - act, act)
            lagged = self.lag[idx] > 0
            plain = idx[~lagged]
            if plain.size:
                xp[plain], vp[plain] = predict(xp[plain], vp[plain], self.past[:, plain],
                                               self.model.select(plain), hz, self.period,
                                               self.past_v[:, plain], segs)
            li = idx[lagged]
            if li.size:
                xp[li], vp[li] = self._predict_lagged(li, xp[li], vp[li], segs)
                self._heads.append((li, head_segments(segs, self.period)))
        return xp, vp

    def _held(self, li: np.ndarray, j: int, u: np.ndarray | None = None) -> np.ndarray:
        """The command agents ``li`` sent j periods before the sample (0: ``u``, this one)."""
        if j == 0:
            return np.zeros((li.size, 2)) if u is None else u[li]
        return self.past[j - 1, li] if j <= self.past.shape[0] else np.zeros((li.size, 2))

    def _predict_lagged(self, li: np.ndarray, x: np.ndarray, v: np.ndarray,
                        segs: list[tuple[float, int]]) -> tuple[np.ndarray, np.ndarray]:
        g, lag, a = self.model.gain[li, None], self.lag[li, None], self.acc[li]
        for length, j in segs:
            x, v, a = _advance_lagged(x, v, a, self._held(li, j), g, lag, length)
        return x, v

    def sent(self, u: np.ndarray, t: float | None = None) -> None:
        """The commands computed on the newest sample (the one :meth:`predict` saw), sent at
        ``t`` (s, the clock of :meth:`predict`'s ``t``)."""
        u = np.asarray(u, dtype=float)
        for li, head in self._heads:  # the lag's state to the next sample
            g, lag, a = self.model.gain[li, None], self.lag[li, None], self.acc[li]
            for length, j in head:
                b = g * self._held(li, j, u)
                a = b + (a - b) * np.exp(-length / lag)
            self.acc[li] = a
        self._heads = []
        self.past = np.roll(self.past, 1, axis=0)
        self.past[0] = u
        self.past_v = np.roll(self.past_v, 1, axis=0)
        self.past_v[0] = self._v
        self.times = np.roll(self.times, 1)
        self.times[0] = -np.inf if t is None else t
