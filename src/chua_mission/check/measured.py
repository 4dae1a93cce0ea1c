"""Checks measured on a run's histories: command peaks, the stop, separation and the windows.

Both runs of the ensemble (``ideal`` and ``sampled``, :mod:`chua_mission.check.ensemble`) are
measured by the same functions. :class:`_Context` knows each trial's phases (start, transit,
stop, settle) and the agents' names, so that every result says where its worst value occurred.
"""


from __future__ import annotations

import math
from typing import Any

import numpy as np

from chua_mission.check.limits import braking
from chua_mission.check.report import CheckResult, Status, Where, status_upper
from chua_mission.model.simulation import SimResult
from chua_mission.profiles import VehicleProfile

WARN_FRACTION = 0.9  # WARN when a peak is within 10 % of its limit
SETTLE_S = 5.0  # s: "start" lasts the soft-start ramp plus this; "stop" ends this after T_g


class _Context:
    """Per-trial phase boundaries and agent names."""

    def __init__(self, mission: Any, T_g: np.ndarray, t_brake: np.ndarray):
        self.nl, self.nf = mission.n_clusters, mission.n_followers
        self.start_end = float(mission.start_time) + SETTLE_S
        self.T_g = T_g  # (R,) s, inf where the reference never arrived
        self.t_brake = t_brake  # (R,) s, brake onset (= T_g for the ideal stop)

    def phase(self, t: float, trial: int) -> str:
        if t >= self.T_g[trial] + SETTLE_S:
            return "settle"
        if t >= self.t_brake[trial]:
            return "stop"
        if t < self.start_end:
            return "start"
        return "transit"

    def phases(self, t: np.ndarray) -> np.ndarray:
        """(R, K) phase codes 0 start, 1 transit, 2 stop, 3 settle at times ``t`` (K,)."""
        tt = t[None, :]
        code = np.ones((self.T_g.size, t.size), dtype=np.int8)
        code[tt < self.start_end] = 0
        code[tt >= self.t_brake[:, None]] = 2
        code[tt >= self.T_g[:, None] + SETTLE_S] = 3
        return code

    def leader(self, i: int) -> str:
        return f"leader {i + 1}"

    def follower(self, j: int) -> str:
        return f"follower {j // self.nf + 1}.{j % self.nf + 1}"

    def agent(self, k: int) -> str:
        """Flat agent index: leaders 0..N_L-1, then followers cluster-major."""
        return self.leader(k) if k < self.nl else self.follower(k - self.nl)

    def where(self, agent: str | None, t: float, trial: int) -> Where:
        return Where(agent, float(t), self.phase(float(t), trial), trial + 1)


def nan_as_inf(x: np.ndarray) -> np.ndarray:
    """NaN (an overflowed, diverged run) as +inf; inf stays inf (np.nan_to_num would make it
    the largest float)."""
    return np.where(np.isnan(x), np.inf, x)


def _peak(values: np.ndarray, t: np.ndarray) -> tuple[float, int, int, int]:
    """Largest entry of ``values`` (R, K, agents): (value, trial, time index, agent)."""
    flat = nan_as_inf(values).reshape(values.shape[0], values.shape[1], -1)
    idx = np.unravel_index(int(np.argmax(flat)), flat.shape)
    return float(flat[idx]), int(idx[0]), int(idx[1]), int(idx[2])


def _upper(key: str, name: str, run: str, value: float, limit: float, unit: str,
           where: Where, detail: str = "") -> CheckResult:
    return CheckResult(key, name, run, value, limit, unit,
                       status_upper(value, limit, WARN_FRACTION), where, detail)


def _norm(x: np.ndarray) -> np.ndarray:
    return np.sqrt(np.sum(x * x, axis=-1))


def _command_checks(ctx: _Context, prof: VehicleProfile, run: str, t: np.ndarray,
                    lead_v: np.ndarray, lead_a: np.ndarray, lead_j: np.ndarray | None,
                    foll_a: np.ndarray, foll_j: np.ndarray | None, foll_v: np.ndarray,
                    mission: Any) -> list[CheckResult]:
    """Peaks of the command norms, all (R, K, agents) arrays of magnitudes."""
    out = []
    name_l, name_f = ctx.leader, ctx.follower

    val, tr, k, ag = _peak(lead_v, t)
    out.append(_upper("leader_velocity", "leader velocity (feedforward + correction)", run, val,
                      prof.xy_vel_max, "m/s", ctx.where(name_l(ag), t[k], tr)))
    val, tr, k, ag = _peak(lead_a, t)
    detail = ""
    ph = ctx.phase(float(t[k]), tr)
    if k == 0:
        detail = "velocity step from rest at the first setpoint (no soft start)"
    elif ph == "stop" and mission.brake_distance == 0:
        detail = "ideal stop: the velocity command drops to zero within one step"
    out.append(_upper("leader_acceleration", "leader acceleration (setpoint rate of change)",
                      run, val, prof.xy_acc_max, "m/s^2", ctx.where(name_l(ag), t[k], tr),
                      detail))
    if prof.finite_jerk and lead_j is not None:
        val, tr, k, ag = _peak(lead_j, t)
        out.append(_upper("leader_jerk", "leader jerk", run, val, prof.jerk_max, "m/s^3",
                          ctx.where(name_l(ag), t[k], tr)))
    if foll_a.shape[-1] == 0:  # no followers
        return out
    val, tr, k, ag = _peak(foll_a, t)
    detail = ""
    if ctx.phase(float(t[k]), tr) == "start":
        speed = float(lead_v[tr, k].max())
        detail = (f"at the start the leaders move at up to {speed:.2f} m/s: an anchored "
                  f"follower at rest gets c_p |pdot| = {mission.gains.c_p * speed:.1f} m/s^2 "
                  f"from its damper alone (at the nominal v0 = {mission.v0:g} m/s: "
                  f"c_p v0 = {mission.gains.c_p * mission.v0:.0f} m/s^2)")
    out.append(_upper("follower_acceleration", "follower acceleration command", run, val,
                      prof.xy_acc_max, "m/s^2", ctx.where(name_f(ag), t[k], tr), detail))
    if prof.finite_jerk and foll_j is not None:
        val, tr, k, ag = _peak(foll_j, t)
        out.append(_upper("follower_jerk", "follower jerk", run, val, prof.jerk_max, "m/s^3",
                          ctx.where(name_f(ag), t[k], tr)))
    val, tr, k, ag = _peak(foll_v, t)
    out.append(_upper("follower_velocity", "follower velocity", run, val, prof.xy_vel_max,
                      "m/s", ctx.where(name_f(ag), t[k], tr)))
    return out


def _stop_checks(ctx: _Context, prof: VehicleProfile, run: str, mission: Any,
                 t: np.ndarray, lead_speed: np.ndarray, foll_err: np.ndarray,
                 t_err: np.ndarray, err_budget: float) -> list[CheckResult]:
    """Braking at the vehicle's limits vs the schedule's stop, and the follower stop transient.

    lead_speed (R, K, N_L) at ``t``; foll_err (R, Ke) max_il |e_il| at ``t_err``.
    """
    out = []
    R = lead_speed.shape[0]
    worst = (-1.0, 0, 0.0, 0.0, 0)
    for j in range(R):
        tb = ctx.t_brake[j]
        if not math.isfinite(tb):
            continue
        kb = max(0, int(np.searchsorted(t, tb, side="left")) - 1)  # last sample before onset
        v_app = float(lead_speed[j, kb].max())
        if v_app > worst[0]:
            worst = (v_app, j, float(t[kb]), tb, int(np.argmax(lead_speed[j, kb])))
    v_app, tr, t_app, tb, ag = worst
    d_need, t_need = braking(max(v_app, 0.0), prof.xy_acc_max, prof.jerk_max, prof.latency_s)
    d_have = float(mission.brake_distance)
    T_brake = float(ctx.T_g[tr] - tb) if v_app >= 0 else 0.0
    if v_app < 0:
        out.append(CheckResult("stop_braking", "stop: braking distance at the limits", run,
                               math.nan, d_have, "m", Status.FAIL, Where(),
                               "the reference never reached the goal within the horizon"))
    else:
        kind = ("ideal stop at T_g (the reference stops within one step)" if d_have == 0 else
                f"finite braking over {d_have:.2f} m in {T_brake:.2f} s")
        detail = (f"approach speed {v_app:.2f} m/s; at {prof.xy_acc_max:g} m/s^2"
                  + (f", {prof.jerk_max:g} m/s^3" if prof.finite_jerk else "")
                  + f" and {prof.latency_s * 1e3:.0f} ms latency a vehicle needs {d_need:.2f} m "
                  f"and {t_need:.2f} s; the schedule gives: {kind}")
        status = Status.FAIL if d_need > d_have else Status.PASS
        name = ("stop: braking distance at the limits vs the ideal stop" if d_have == 0 else
                "stop: braking distance at the limits vs the schedule's braking")
        out.append(CheckResult("stop_braking", name, run,
                               d_need, d_have, "m", status,
                               Where(ctx.leader(ag), tb, "stop", tr + 1), detail))
    # follower stop transient: max follower error from brake onset on
    val, wtr, wt = -1.0, 0, 0.0
    for j in range(R):
        tb = ctx.t_brake[j]
        if not math.isfinite(tb):
            continue
        sel = t_err >= tb
        if sel.any():
            kk = int(np.argmax(nan_as_inf(foll_err[j, sel])))
            vv = float(nan_as_inf(foll_err[j, sel][kk]))
            if vv > val:
                val, wtr, wt = vv, j, float(t_err[sel][kk])
    if val >= 0:
        st = Status.PASS if val <= err_budget else Status.WARN
        out.append(CheckResult(
            "stop_transient", "stop: follower error transient", run, val, err_budget, "m", st,
            ctx.where(None, wt, wtr),
            "budget: half the closest station spacing less two safety radii (the separation "
            "check measures the actual distances)"))
    return out


def _separation_check(ctx: _Context, prof: VehicleProfile, run: str, dmin: np.ndarray,
                      pair: np.ndarray, t: np.ndarray) -> CheckResult:
    """dmin (R, K) smallest distance at each time, pair (R, K, 2) agent indices."""
    d = np.where(np.isnan(dmin), np.inf, dmin)
    tr, k = np.unravel_index(int(np.argmin(d)), d.shape)
    val = float(d[tr, k])
    a, b = (int(x) for x in pair[tr, k])
    limit = 2.0 * prof.safety_radius_m
    status = Status.FAIL if val < limit else Status.PASS
    return CheckResult("separation", "separation (closest pair)", run, val, limit, "m", status,
                       ctx.where(f"{ctx.agent(a)} / {ctx.agent(b)}", t[k], tr),
                       f"twice the safety radius {prof.safety_radius_m:g} m", upper=False)


def _station_spacing(mission: Any) -> float:
    """Closest distance between two stations of the final formation, m."""
    sig, rho = mission.sigma_array, mission.rho_array
    pts = np.concatenate([sig, (sig[:, None, :] + rho[None, :, :]).reshape(-1, 2)])
    d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1)
    d[np.diag_indices_from(d)] = np.inf
    return float(d.min())


def _windows_check(mission: Any, res: SimResult) -> CheckResult:
    """Reference entry and arrival times inside the schedule's windows (eq:windows, or their
    soft-start/braking counterparts of :func:`chua_mission.model.schedule.flyable_windows`)."""
    w = mission.windows
    worst, text = 0.0, []
    for key, name in (("entry", "T_A"), ("arrival", "T_g")):
        lo, hi = w[key]
        vals = res.metrics[name]
        if np.isnan(vals).any():
            worst = math.inf
        v = vals[~np.isnan(vals)]
        if v.size:
            worst = max(worst, float(np.max(np.maximum(lo - v, v - hi))), 0.0)
            text.append(f"{name} in [{v.min():.1f}, {v.max():.1f}] s, window "
                        f"[{lo:.1f}, {hi:.1f}] s")
    tol = mission.dt
    status = Status.PASS if worst <= tol else Status.FAIL
    return CheckResult("windows", "reference entry/arrival inside the schedule's windows",
                       "ideal", worst, tol, "s", status, Where(),
                       "; ".join(text) + " (value: worst time outside a window; limit: one "
                       "step, the crossing-time resolution)")
