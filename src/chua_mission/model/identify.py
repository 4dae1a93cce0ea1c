"""Identification of a :class:`~chua_mission.model.response.ResponseModel` from a step test.

The step test (``chua-mission identify``): at altitude, setpoints on the
north axis, back to back,

    vel_step 5 s velocity V (2 m/s)   stop1 4 s velocity 0
    acc_only 3 s acceleration A (1 m/s^2) only   stop2 4 s velocity 0
    vel_ramp 3 s velocity A t with acceleration A feedforward   stop3 4 s velocity 0
    follow   3 s the followers' form: velocity v + (tau + h) A, acceleration A feedforward
                                                                 stop4 4 s velocity 0

and the measured north velocity sampled every 0.1 s. ``follow`` flies the setpoint a follower
gets from the delay-compensated laws (flight/control/setpoints.py): its velocity is the
measured one ``v`` predicted over the delay ``tau`` at the commanded acceleration and one
period ``h`` ahead, its acceleration the command as feedforward; the rows record the velocity
sent. An autopilot whose velocity loop acts on that velocity before its dead time (PX4's
mc_pos_control: ``K_p (v_sp - v) + I - K_d v' + a_sp``, then attitude and thrust) answers it
otherwise than a ramp through the same model: the feedforward gain is fitted on it
(:func:`fit_response`). The data travel as CSV text
(``vehicles/data/*-steps.csv``): one row per sample with the phase, its time, the commanded
setpoint and the measured state (:func:`parse_steps`, :func:`format_steps`).

The fit (:func:`fit_response`) is output-error least squares: simulate the model
(:func:`chua_mission.model.response.simulate`) through the commanded setpoints from the first
measured velocity and minimize the squared velocity error over all samples. The dead time is
taken on a grid (every ``dt``, 0..0.4 s: the cost is not smooth in it); for each grid value the
other free parameters come from Levenberg-Marquardt with forward-difference Jacobians (all
Jacobian columns simulated as one batch). The acceptance rule (:func:`tolerance`) is stated in
one place.

Pure numpy, no I/O: text in, numbers out.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from chua_mission.errors import ConfigError
from chua_mission.model.response import PARAMS, ResponseModel, Setpoints, from_vector, simulate

# (name, duration s, kind) with kind: "v" velocity V, "0" velocity 0, "a" acceleration only,
# "r" velocity ramp A t with acceleration A feedforward, "f" the followers' form
STEPTEST = (("vel_step", 5.0, "v"), ("stop1", 4.0, "0"), ("acc_only", 3.0, "a"),
            ("stop2", 4.0, "0"), ("vel_ramp", 3.0, "r"), ("stop3", 4.0, "0"),
            ("follow", 3.0, "f"), ("stop4", 4.0, "0"))
FOLLOW = "follow"  # phases named so fly the followers' form (kind "f"): vsp as recorded
SWEEP = "sweep_"  # phases named so fly the frequency sweep: vsp and asp as recorded, at the
# setpoint rate (flight/ground/sweep.py)
COLUMNS = ("phase", "duration_s", "t_s", "phase_t_s", "vsp_mps", "asp_mps2", "x_m", "y_m",
           "z_m", "vx_mps", "vy_mps", "vz_mps")

REL_TOL = 0.10  # each sample within 10 % of the measured speed ...
ABS_TOL = 0.2  # ... or 0.2 m/s (10 % of the 2 m/s step) where the speed is below 2 m/s
FIT_DT = 0.02  # s, the emulator's 50 Hz period


def follow_velocity(v: float, accel: float, lead_s: float) -> float:
    """The velocity a ``follow`` phase sends: the measured ``v`` (m/s) ``lead_s`` (s: the
    delay plus one period) ahead at the commanded ``accel`` (m/s^2)."""
    return v + lead_s * accel


def tolerance(v_meas: np.ndarray) -> np.ndarray:
    """Allowed |model - measured| per sample, m/s: max(10 % of |v|, 0.2 m/s).

    The floor: near zero speed 10 % is below the estimators' own noise (PX4's EKF2 velocity
    wanders by ~0.3 m/s in SIH, measured) and below the small overshoots a first-order
    loop has no state for (ArduCopter's -0.19 m/s after stopping from 2.9 m/s).
    """
    return np.maximum(REL_TOL * np.abs(v_meas), ABS_TOL)


@dataclass(frozen=True)
class StepSeries:
    """Samples of one step test. All arrays (N,): t (s from the first setpoint), phase names,
    phase_t (s from the phase start), vsp (m/s, NaN: no velocity), asp (m/s^2, NaN: none),
    v (measured north velocity, m/s); durations: phase name -> s."""

    t: np.ndarray
    phase: tuple[str, ...]
    phase_t: np.ndarray
    vsp: np.ndarray
    asp: np.ndarray
    v: np.ndarray
    durations: dict[str, float]
    rows: tuple[tuple[str, ...], ...] = ()

    def setpoints(self, dt: float = FIT_DT) -> Setpoints:
        """Setpoints on the grid k dt, k = 0..round(t[-1]/dt): each phase's setpoint from its
        start (the velocity ramp follows vsp = phase time; a ``follow`` phase the recorded
        velocities, linear between samples)."""
        K = int(round(self.t[-1] / dt)) + 1
        grid = np.arange(K) * dt
        starts, order = {}, []
        for name, t, pt in zip(self.phase, self.t, self.phase_t, strict=True):
            if name not in starts:
                starts[name] = t - pt
                order.append(name)
        s = np.array([starts[n] for n in order])
        idx = np.clip(np.searchsorted(s, grid + 1e-9, side="right") - 1, 0, len(order) - 1)
        vsp = np.zeros(K)
        asp = np.zeros(K)
        has_v = np.ones(K, dtype=bool)
        for j, name in enumerate(order):
            m = idx == j
            k = self.phase.index(name)
            v_row, a_row = self.vsp[k], self.asp[k]
            has_v[m] = not math.isnan(v_row)
            asp[m] = 0.0 if math.isnan(a_row) else a_row
            if name.startswith(SWEEP):
                sel = [i for i, p in enumerate(self.phase) if p == name]
                vsp[m] = np.interp(grid[m], self.t[sel], self.vsp[sel])
                asp[m] = np.interp(grid[m], self.t[sel], self.asp[sel])
            elif has_v[m].any():
                if name.startswith(FOLLOW):
                    sel = [i for i, p in enumerate(self.phase) if p == name]
                    vsp[m] = _follow_setpoints(grid[m], self.t[sel], self.vsp[sel])
                elif _is_ramp(self, name):
                    slope = 0.0 if math.isnan(a_row) else a_row
                    vsp[m] = slope * (grid[m] - starts[name])
                else:
                    vsp[m] = v_row
        return Setpoints(dt, vsp, asp, has_v)


def sweep_table(series: StepSeries, model: ResponseModel, settle_s: float = 1.0
                ) -> list[tuple[float, float, float, float, float]]:
    """Per sweep phase (f Hz, measured gain, its phase deg, the model's gain, its phase deg):
    the velocity's sine at f against the setpoint's ``v_sp`` (least squares over the phase
    after ``settle_s``); gain 1, phase 0: a double integrator that follows at once."""
    pred = predict(model, series)
    out = []
    for name in dict.fromkeys(series.phase):
        if not name.startswith(SWEEP):
            continue
        sel = np.array([p == name for p in series.phase]) & (series.phase_t >= settle_s)
        f = float(name[len(SWEEP):])
        w, t = 2.0 * math.pi * f, series.phase_t[sel]
        M = np.c_[np.sin(w * t), np.cos(w * t), np.ones_like(t)]
        ref = np.linalg.lstsq(M, series.vsp[sel], rcond=None)[0]
        row = [f]
        for v in (series.v[sel], pred[sel]):
            c = np.linalg.lstsq(M, v, rcond=None)[0]
            z = complex(c[0], c[1]) / complex(ref[0], ref[1])
            row += [abs(z), math.degrees(math.atan2(z.imag, z.real))]
        out.append(tuple(row))
    return out


def _follow_setpoints(grid: np.ndarray, t: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A ``follow`` phase's velocities on ``grid``: linear between the samples ``t``, ``v``
    and on at the last two's slope to the phase's end (the setpoint rose after its last
    sample)."""
    out = np.interp(grid, t, v)
    if t.size > 1:
        late = grid > t[-1]
        out[late] = v[-1] + (grid[late] - t[-1]) * (v[-1] - v[-2]) / (t[-1] - t[-2])
    return out


def _is_ramp(series: StepSeries, name: str) -> bool:
    sel = [i for i, p in enumerate(series.phase) if p == name]
    v = series.vsp[sel]
    return v.size > 1 and not np.allclose(v, v[0])


def parse_steps(text: str, source: str = "step data") -> StepSeries:
    """Parse the CSV text of :data:`COLUMNS` (``#`` lines are comments)."""
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ConfigError("file", source, "has no step-test rows")
    reader = csv.reader(lines)
    header = next(reader)
    missing = [c for c in ("phase", "t_s", "phase_t_s", "vsp_mps", "asp_mps2", "vx_mps")
               if c not in header]
    if missing:
        raise ConfigError("header", ",".join(header), f"must have the columns {missing}",
                          source)
    col = {c: header.index(c) for c in header}
    rows = [r for r in reader]
    if len(rows) < 10:
        raise ConfigError("rows", len(rows), "must be at least 10 samples", source)

    def num(r: list[str], c: str, line: int, blank_nan: bool = False) -> float:
        s = r[col[c]].strip() if col[c] < len(r) else ""
        if s == "" and blank_nan:
            return math.nan
        try:
            x = float(s)
        except ValueError:
            raise ConfigError(f"row {line}.{c}", s, "must be a number", source) from None
        if not math.isfinite(x):
            raise ConfigError(f"row {line}.{c}", s, "must be finite", source)
        return x

    t = np.array([num(r, "t_s", i + 1) for i, r in enumerate(rows)])
    if np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0)) + 2
        raise ConfigError(f"row {i}.t_s", t[i - 1], "must increase from row to row", source)
    durations = {}
    if "duration_s" in col:
        for i, r in enumerate(rows):
            durations.setdefault(r[col["phase"]], num(r, "duration_s", i + 1))
    return StepSeries(
        t=t, phase=tuple(r[col["phase"]] for r in rows),
        phase_t=np.array([num(r, "phase_t_s", i + 1) for i, r in enumerate(rows)]),
        vsp=np.array([num(r, "vsp_mps", i + 1, True) for i, r in enumerate(rows)]),
        asp=np.array([num(r, "asp_mps2", i + 1, True) for i, r in enumerate(rows)]),
        v=np.array([num(r, "vx_mps", i + 1) for i, r in enumerate(rows)]),
        durations=durations, rows=tuple(tuple(r) for r in rows))


def format_steps(rows: Sequence[Sequence[float | str]], comments: Sequence[str] = ()) -> str:
    """CSV text with :data:`COLUMNS` from rows in that order (NaN setpoints left empty)."""
    buf = io.StringIO()
    for c in comments:
        buf.write(f"# {c}\n")
    buf.write(",".join(COLUMNS) + "\n")
    for r in rows:
        cells = []
        for x in r:
            if isinstance(x, str):
                cells.append(x)
            elif isinstance(x, float) and math.isnan(x):
                cells.append("")
            else:
                cells.append(f"{x:.3f}".rstrip("0").rstrip(".") if isinstance(x, float)
                             else str(x))
        buf.write(",".join(cells) + "\n")
    return buf.getvalue()


# ----------------------------------------------------------------------------------------------


def predict(model: ResponseModel, series: StepSeries, dt: float = FIT_DT) -> np.ndarray:
    """The model's velocity at every sample of ``series`` (m/s), from the first measured one."""
    sp = series.setpoints(dt)
    out = simulate(model.as_vector()[None], sp, float(series.v[0]))[:, 0]
    return out[np.clip(np.round(series.t / dt).astype(int), 0, out.size - 1)]


@dataclass(frozen=True)
class FitResult:
    model: ResponseModel
    predicted: np.ndarray  # (N,) m/s at the samples
    rms: float  # m/s
    worst_error: float  # m/s, max |predicted - measured|
    worst_excess: float  # m/s, max(|error| - tolerance); <= 0: every sample within tolerance
    worst_index: int  # sample of the worst excess

    @property
    def within_tolerance(self) -> bool:
        return self.worst_excess <= 0.0


def evaluate(model: ResponseModel, series: StepSeries, dt: float = FIT_DT) -> FitResult:
    pred = predict(model, series, dt)
    err = pred - series.v
    excess = np.abs(err) - tolerance(series.v)
    j = int(np.argmax(excess))
    return FitResult(model, pred, float(np.sqrt(np.mean(err * err))),
                     float(np.max(np.abs(err))), float(excess[j]), j)


BOUNDS = {  # (low, high, start) of each parameter in the fit
    "dead_time_s": (0.0, 0.4, 0.1),
    "velocity_loop_gain": (0.2, 20.0, 2.0),
    "drag_per_s": (0.0, 5.0, 0.2),
    "acceleration_ff_gain": (0.0, 3.0, 0.8),
    "acceleration_gain": (0.0, 3.0, 0.8),
    "acc_max": (0.3, 20.0, 3.0),
    "jerk_max": (0.3, 100.0, 6.0),
    "acceleration_drag_per_s": (0.0, 5.0, 0.5),
    "velocity_loop_integral_gain": (0.0, 10.0, 0.3),
    "acceleration_lag_s": (0.0, 0.5, 0.05),
}
FREE_DEFAULT = ("velocity_loop_gain", "drag_per_s", "acceleration_ff_gain",
                "acceleration_gain")


def _lm(fun, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray, iters: int = 40
        ) -> tuple[np.ndarray, float]:
    """Levenberg-Marquardt on ``fun(X (B, p)) -> residuals (B, n)``; the box by projection."""
    x = np.clip(np.asarray(x0, dtype=float), lo, hi)
    r = fun(x[None])[0]
    cost = float(r @ r)
    lam = 1e-2
    for _ in range(iters):
        h = np.maximum(1e-4, 1e-4 * np.abs(x))
        h = np.where(x + h > hi, -h, h)  # stay inside the box
        J = ((fun(x[None] + np.diag(h)) - r[None]) / h[:, None]).T  # (n, p)
        g = J.T @ r
        H = J.T @ J
        done = True
        for _ in range(10):
            step = np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-9), -g)
            xn = np.clip(x + step, lo, hi)
            rn = fun(xn[None])[0]
            cn = float(rn @ rn)
            if cn < cost:
                small = cost - cn < 1e-10 * max(cost, 1e-12)
                x, r, cost = xn, rn, cn
                lam = max(lam / 3.0, 1e-9)
                done = small
                break
            lam *= 4.0
        if done:
            break
    return x, cost


def _base_vector(free: Sequence[str], fixed: dict[str, float] | None) -> np.ndarray:
    """The parameter vector the fit starts from (the :class:`ResponseModel` defaults, the loop
    gain's start value, then ``fixed``), after checking the names in ``free`` and ``fixed``."""
    for name in free:
        if name not in PARAMS or name == "dead_time_s":
            raise ConfigError("free", name, f"must be one of {', '.join(PARAMS[1:])}")
    base = ResponseModel().as_vector()
    base[1] = BOUNDS["velocity_loop_gain"][2]
    for name, val in (fixed or {}).items():
        if name not in PARAMS:
            raise ConfigError("fixed", name, f"must be one of {', '.join(PARAMS)}")
        base[PARAMS.index(name)] = val
    return base


def fit_response(series: StepSeries, free: Sequence[str] = FREE_DEFAULT,
                 fixed: dict[str, float] | None = None, dt: float = FIT_DT,
                 dead_times: np.ndarray | None = None) -> FitResult:
    """Least-squares fit of the free parameters (names of :data:`PARAMS`) and the dead time.

    fixed: values of the parameters that are not free (default: the :class:`ResponseModel`
    defaults; the dead time is always fitted on the grid ``dead_times``, default every dt
    from 0 to 0.4 s). Returns the best :class:`FitResult`.

    A series with ``follow`` phases (the followers' form) and the feedforward gain free is
    fitted in two steps: every parameter on the other phases (a ``follow`` phase and the one
    after it left out), then the feedforward gain alone on the ``follow`` samples, the rest
    held: the gain the followers' setpoints meet.
    """
    follow = np.array([p.startswith(FOLLOW) for p in series.phase])
    if not follow.any() or "acceleration_ff_gain" not in free:
        return _fit(series, free, fixed, dt, dead_times, None)
    after = np.zeros_like(follow)  # the phase right after each follow phase
    names = list(dict.fromkeys(series.phase))
    for i, n in enumerate(names[:-1]):
        if n.startswith(FOLLOW):
            after |= np.array([p == names[i + 1] for p in series.phase])
    rest = _fit(series, free, fixed, dt, dead_times, ~(follow | after)).model
    held = {k: float(v) for k, v in zip(PARAMS, rest.as_vector(), strict=True)
            if k != "acceleration_ff_gain"}
    return _fit(series, ("acceleration_ff_gain",), held, dt,
                np.array([rest.dead_time_s]), follow)


def _fit(series: StepSeries, free: Sequence[str], fixed: dict[str, float] | None, dt: float,
         dead_times: np.ndarray | None, mask: np.ndarray | None) -> FitResult:
    """:func:`fit_response`'s least squares over the samples ``mask`` (None: all)."""
    base = _base_vector(free, fixed)
    cols = [PARAMS.index(n) for n in free]
    # c_acc follows c unless it is free or fixed on its own
    tie_cacc = "acceleration_drag_per_s" not in free and \
        "acceleration_drag_per_s" not in (fixed or {})
    i_c, i_ca = PARAMS.index("drag_per_s"), PARAMS.index("acceleration_drag_per_s")
    lo = np.array([BOUNDS[n][0] for n in free])
    hi = np.array([BOUNDS[n][1] for n in free])
    start = np.array([BOUNDS[n][2] if n not in (fixed or {}) else (fixed or {})[n]
                      for n in free])
    sp = series.setpoints(dt)
    idx = np.clip(np.round(series.t / dt).astype(int), 0, sp.vsp.size - 1)
    v0 = float(series.v[0])
    sel = np.ones(series.t.size, dtype=bool) if mask is None else mask
    if dead_times is None:  # every 2 dt, then the two neighbours of the best
        coarse = np.arange(0.0, 0.4 + 1e-9, 2 * dt)
    else:
        coarse = np.asarray(dead_times, dtype=float)
    tried: dict[float, tuple[float, np.ndarray]] = {}

    def fit_at(L: float, x0: np.ndarray) -> np.ndarray:
        def fun(X: np.ndarray) -> np.ndarray:
            P = np.tile(base, (X.shape[0], 1))
            P[:, 0] = L
            P[:, cols] = X
            if tie_cacc:
                P[:, i_ca] = P[:, i_c]
            return simulate(P, sp, v0)[idx[sel]].T - series.v[sel][None]

        x, cost = _lm(fun, x0, lo, hi)
        vec = base.copy()
        vec[0] = L
        vec[cols] = x
        if tie_cacc:
            vec[i_ca] = vec[i_c]
        tried[round(L, 9)] = (cost, vec)
        return x

    x_prev = start
    for L in coarse:
        x_prev = fit_at(float(L), x_prev)  # warm start the next dead time
    if dead_times is None:
        c_best, v_best = min(tried.values(), key=lambda cv: cv[0])
        for L in (v_best[0] - dt, v_best[0] + dt):
            if 0.0 <= L <= 0.4 + 1e-9 and round(L, 9) not in tried:
                fit_at(float(L), v_best[cols])
    best = min(tried.values(), key=lambda cv: cv[0])
    return evaluate(from_vector(best[1]), series, dt)
