"""``run_check``: is this mission flyable on this vehicle? (issue 5; paper Sections IV-E, V-A).

The paper's own warnings become measured checks: the band constrains the reference, not the
vehicles; an anchored follower at rest behind a moving leader is commanded c_p |pdot| by its
damper alone; the stop at T_g is ideal; fixed offsets give no collision avoidance; and the
analysis assumes exact, delay-free information. The mission's ensemble is run twice:

* ``ideal``: the paper's equations (:func:`chua_mission.model.simulation.simulate`, RK4);
* ``sampled``: the same laws evaluated every 1/rate s, held and applied after the profile's
  latency (:func:`chua_mission.model.sampled.simulate_sampled`).

Vehicles are taken to be at rest before t = 0 (a multicopter hovering at its start point):
a leader whose first command is v is asked for a velocity step v at the first setpoint.
Commanded leader acceleration and jerk are the derivatives of the velocity setpoints (ideal:
the exact derivatives of eq:leader along the solution; sampled: differences of consecutive
setpoints over 1/rate). Follower acceleration is the eq:follower_law command; follower jerk
its derivative (ideal) or setpoint difference (sampled).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from chua_mission.check import inner, stability
from chua_mission.check.limits import (
    Stream,
    WireSize,
    braking,
    default_wire_size,
    link_bytes_per_s,
)
from chua_mission.check.report import CheckReport, CheckResult, Status, Where, status_upper
from chua_mission.errors import ConfigError
from chua_mission.model.laws import followers_acceleration_stacked, leaders_velocity_stacked
from chua_mission.model.sampled import SampledRun, SampledSetup, simulate_sampled
from chua_mission.model.simulation import SimResult, simulate
from chua_mission.model.trials import InitialState, draw_ensemble, explicit_state
from chua_mission.profiles import VehicleProfile

if TYPE_CHECKING:
    from chua_mission.mission import Mission

WARN_FRACTION = 0.9  # WARN when a peak is within 10 % of its limit
SETTLE_S = 5.0  # s: "start" lasts the soft-start ramp plus this; "stop" ends this after T_g
LINK_WARN_FRACTION = 0.5  # WARN when a link is more than half full
CHUNK_TRIALS = 16  # trials simulated together (peak RSS ~350 MB for paper-30, any count)
PX4_MIN_OFFBOARD_HZ = 2.0  # PX4 leaves offboard below 2 Hz of setpoints
DIVERGED_FACTOR = 10.0  # a sampled run whose error ends 10x above its initial error diverged
DIVERGED_FLOOR_M = 0.1  # m, initial errors below this count as this (formations acquired at rest)

Progress = Callable[[str, "float | None"], None]  # (stage, fraction of the work done or None)


# ----------------------------------------------------------------------------------------------
# Bookkeeping: agents, phases, peaks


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


def _peak(values: np.ndarray, t: np.ndarray) -> tuple[float, int, int, int]:
    """Largest entry of ``values`` (R, K, agents): (value, trial, time index, agent)."""
    flat = np.nan_to_num(values, nan=np.inf).reshape(values.shape[0], values.shape[1], -1)
    idx = np.unravel_index(int(np.argmax(flat)), flat.shape)
    return float(flat[idx]), int(idx[0]), int(idx[1]), int(idx[2])


def _upper(key: str, name: str, run: str, value: float, limit: float, unit: str,
           where: Where, detail: str = "") -> CheckResult:
    return CheckResult(key, name, run, value, limit, unit,
                       status_upper(value, limit, WARN_FRACTION), where, detail)


# ----------------------------------------------------------------------------------------------
# Runs


def _ensemble(mission: Any, trials: int | None) -> InitialState:
    chaotic, _ = draw_ensemble(mission, trials)
    if mission.initial is None:
        return chaotic
    from chua_mission.model.trials import concat

    return concat(chaotic, explicit_state(mission))


def _sampled_setup(mission: Any, res: SimResult, init: InitialState) -> SampledSetup:
    rp = dataclasses.replace(mission.rate_params, kappa=np.asarray(init.kappa, dtype=float))
    return SampledSetup(mission.oscillator, rp, np.asarray(init.xi0), res.p_s, res.u,
                        mission.sigma_array, mission.rho_array, mission.M_L, mission.K_F,
                        mission.C_F, np.asarray(init.leader_pos), np.asarray(init.follower_pos),
                        np.asarray(init.follower_vel))


def _reference_on_grid(res: SimResult, rate_hz: float, T: float
                       ) -> tuple[np.ndarray, np.ndarray] | None:
    """(s, sdot) of the ideal run at the setpoint instants, if they lie on its step grid."""
    ratio = 1.0 / (rate_hz * res.dt)
    m = int(round(ratio))
    if m < 1 or abs(ratio - m) > 1e-9 * ratio:
        return None
    K = int(math.floor(T * rate_hz + 1e-9)) + 1
    idx = np.arange(K) * m
    if idx[-1] >= res.t.size:
        return None
    return res.s[:, idx].T.copy(), res.sdot[:, idx].T.copy()


# ----------------------------------------------------------------------------------------------
# Checks on the ideal run


def _ideal_commands(mission: Any, res: SimResult) -> dict[str, np.ndarray]:
    """Leader velocity/acceleration/jerk and follower acceleration/jerk at the recorded samples.

    Along the ideal solution ptilde' = -M_L ptilde (eq:leader_error), so the derivatives of
    the leader command v = u sdot - M_L ptilde are u sddot + M_L^2 ptilde and
    u sdddot - M_L^3 ptilde. The rate derivatives come from the full-resolution rate history
    (the largest value within each record interval, so a step such as the ideal stop is not
    averaged away). Follower: a = -K_F e - C_F edot, edot = w - pdot,
    adot = -K_F edot - C_F (a - pddot). Shapes (R, Kr, N_L, 2) and (R, Kr, N_L, F, 2).
    """
    M, K, C = mission.M_L, mission.K_F, mission.C_F
    sigma, rho = mission.sigma_array, mission.rho_array
    dt, every = res.dt, res.record_every
    idx = np.arange(0, res.t.size, every)
    sd = res.sdot  # (R, K+1)
    # the vehicles rest before t = 0: prepend sdot(0-) = 0 so the first command is a step
    sd_ext = np.concatenate([np.zeros((sd.shape[0], 1)), sd], axis=1)
    s2 = np.diff(sd_ext, axis=1) / dt  # (R, K+1): (sdot_k - sdot_{k-1}) / dt
    s3 = np.diff(np.concatenate([np.zeros((sd.shape[0], 1)), s2], axis=1), axis=1) / dt

    def window_peak(x: np.ndarray) -> np.ndarray:
        """Signed value of largest magnitude in (k - every, k] around each recorded k."""
        out = np.empty((x.shape[0], idx.size))
        for j, k in enumerate(idx):
            seg = x[:, max(0, k - every + 1):k + 1]
            out[:, j] = seg[np.arange(seg.shape[0]), np.argmax(np.abs(seg), axis=1)]
        return out

    sdd, sddd = window_peak(s2), window_peak(s3)  # (R, Kr)
    p, r = res.leader_pos, res.r  # (R, Kr, N_L, 2), (R, Kr, 2)
    u = res.u[:, None, :]  # (R, 1, 2)
    sdot = sd[:, idx]  # (R, Kr)
    v = leaders_velocity_stacked(p, r, sigma, u, sdot, M)  # eq:leader, (R, Kr, N_L, 2)
    ptilde = p - r[:, :, None, :] - sigma
    M2, M3 = M @ M, M @ M @ M
    v_dot = u[:, :, None, :] * sdd[..., None, None] + M2 @ ptilde
    v_ddot = u[:, :, None, :] * sddd[..., None, None] - M3 @ ptilde
    # at t = 0 the vehicles leave rest: the whole first command is a step within one step dt
    v_dot[:, 0] = v[:, 0] / dt
    v_ddot[:, 0] = v[:, 0] / dt**2
    q = res.follower_pos  # (R, Kr, N_L, F, 2)
    w = _follower_velocities(res)
    a = followers_acceleration_stacked(q, w, p, v, rho, K, C)  # eq:follower_law
    edot = w - v[..., None, :]
    a_dot = -(K @ edot) - (C @ (a - v_dot[..., None, :]))
    return {"v": v, "v_dot": v_dot, "v_ddot": v_ddot, "a": a, "a_dot": a_dot, "w": w,
            "t": res.t[idx]}


def _follower_velocities(res: SimResult) -> np.ndarray:
    """Recorded follower velocities (R, Kr, N_L, F, 2), m/s.

    Uses ``res.follower_vel`` when the simulation records it; otherwise central differences
    of the recorded positions (exact initial velocities at t = 0), accurate to
    O(record interval^2) where the motion is smooth.
    """
    w = getattr(res, "follower_vel", None)
    if w is not None:
        return w
    q = res.follower_pos
    dt = res.t_rec[1] - res.t_rec[0]
    w = np.gradient(q, dt, axis=1)
    w[:, 0] = res.init.follower_vel
    return w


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
            kk = int(np.argmax(np.nan_to_num(foll_err[j, sel], nan=np.inf)))
            vv = float(np.nan_to_num(foll_err[j, sel][kk], nan=np.inf))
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


def _ideal_separation(res: SimResult) -> tuple[np.ndarray, np.ndarray]:
    """Smallest pairwise distance at every recorded sample: (R, Kr), (R, Kr, 2)."""
    R, Kr = res.leader_pos.shape[:2]
    allpos = np.concatenate([res.leader_pos, res.follower_pos.reshape(R, Kr, -1, 2)], axis=2)
    n = allpos.shape[2]
    if n < 2:  # one vehicle: no pair to separate
        return np.full((R, Kr), np.inf), np.zeros((R, Kr, 2), dtype=np.int64)
    iu = np.triu_indices(n, k=1)
    dmin = np.empty((R, Kr))
    arg = np.empty((R, Kr), dtype=np.int64)
    for j in range(R):
        diff = allpos[j][:, iu[0]] - allpos[j][:, iu[1]]  # (Kr, pairs, 2)
        d2 = np.einsum("kpc,kpc->kp", diff, diff)
        arg[j] = np.argmin(d2, axis=1)
        dmin[j] = np.sqrt(d2[np.arange(Kr), arg[j]])
    pairs = np.stack(iu, axis=-1)[arg]  # (R, Kr, 2)
    return dmin, pairs


def _station_spacing(mission: Any) -> float:
    """Closest distance between two stations of the final formation, m."""
    sig, rho = mission.sigma_array, mission.rho_array
    pts = np.concatenate([sig, (sig[:, None, :] + rho[None, :, :]).reshape(-1, 2)])
    d = np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1)
    d[np.diag_indices_from(d)] = np.inf
    return float(d.min())


# ----------------------------------------------------------------------------------------------
# Static checks


def _stability_checks(mission: Any, profile: VehicleProfile, rate_hz: float,
                      latency_s: float) -> list[CheckResult]:
    """Spectral radius of each loop as the profile flies it (:mod:`chua_mission.check.inner`),
    ``latency_s`` the whole delay; an unstable loop says what would make it stable."""
    out = []
    loops = inner.loops(mission.M_L, mission.K_F if mission.n_followers else None,
                        mission.C_F, profile, rate_hz)
    for loop in loops:
        a = stability.analyse(loop, rate_hz, latency_s)
        if not a.stable:
            status = Status.FAIL
        elif not a.has_margin:
            status = Status.WARN
        else:
            status = Status.PASS
        h = 1.0 / rate_hz
        decay = -math.log(a.radius) / h if 0 < a.radius < 1 else math.nan
        fm = "none (the latency alone forbids it)" if math.isinf(a.f_margin_hz) else \
            f"{a.f_margin_hz:.1f} Hz"
        gains = "M_L" if loop.name == "leader" else "K_F, C_F"
        eig = (np.linalg.eigvalsh(mission.M_L).max() if loop.name == "leader"
               else np.linalg.eigvalsh(mission.C_F).max())
        detail = (f"lowest stable rate {a.f_stable_hz:.1f} Hz; lowest rate with gain margin "
                  f"{stability.GAIN_MARGIN:g} ({gains} doubled): {fm}; radius with doubled "
                  f"gains {a.radius_margin:.3f}; slowest decay {decay:.3f} 1/s (ideal "
                  f"{-a.continuous_abscissa:.3f} 1/s); largest eigenvalue of "
                  f"{'M_L' if loop.name == 'leader' else 'C_F'} {eig:.1f} 1/s")
        if not a.stable:
            detail += "; " + inner.suggest(mission, profile, loop.name, rate_hz, latency_s).text
        out.append(CheckResult(f"stability_{loop.name}",
                               f"sampled-data stability, {loop.name} loop (spectral radius)",
                               "static", a.radius, 1.0, "", status,
                               Where(None, None, None, None), detail))
    return out


def _link_checks(mission: Any, prof: VehicleProfile, rate_hz: float, wire_size: WireSize
                 ) -> list[CheckResult]:
    tele = prof.telemetry_rate_hz or rate_hz
    common = (
        Stream("SET_POSITION_TARGET_LOCAL_NED", rate_hz, False, "to vehicle", "setpoints"),
        Stream("HEARTBEAT", 1.0, False, "to vehicle", "companion heartbeat"),
        Stream("LOCAL_POSITION_NED", tele, False, "from vehicle", "telemetry"),
        Stream("GLOBAL_POSITION_INT", tele, False, "from vehicle", "telemetry"),
        Stream("ATTITUDE", tele, False, "from vehicle", "telemetry"),
        Stream("HEARTBEAT", 1.0, False, "from vehicle", "telemetry"),
        Stream("SYS_STATUS", 1.0, False, "from vehicle", "telemetry"),
        Stream("EXTENDED_SYS_STATE", 1.0, False, "from vehicle", "telemetry"),
    )
    rate_msg = Stream("CHUA_RATE", rate_hz, True, "to vehicle", "rate broadcast (signed)")
    leader = common + (rate_msg,)
    per_leader = link_bytes_per_s(leader, wire_size)
    per_follower = link_bytes_per_s(common, wire_size)
    cap = prof.link_capacity_Bps
    worst = max(per_leader, per_follower)
    if worst > cap:
        status = Status.FAIL
    elif worst > LINK_WARN_FRACTION * cap:
        status = Status.WARN
    else:
        status = Status.PASS
    sizes = ", ".join(f"{s.msg} {wire_size(s.msg, s.signed)} B x {s.rate_hz:g} Hz"
                      for s in leader if s.rate_hz > 1.0)
    out = [CheckResult("link_budget", "link budget (busiest link: a leader)", "static",
                       worst, cap, "B/s", status, Where("leader 1"),
                       f"leader link {per_leader:.0f} B/s, follower link {per_follower:.0f} B/s "
                       f"(MAVLink 2 frames: {sizes})")]
    total = per_leader * mission.n_clusters + per_follower * mission.n_clusters * \
        mission.n_followers
    out.append(CheckResult(
        "link_budget_shared", "link budget if every vehicle shares one channel", "static",
        total, cap, "B/s", Status.PASS if total <= cap else Status.WARN, Where(),
        f"{mission.n_agents} vehicles; only a concern when the links share one radio channel"))
    min_rate = max(1.0 / prof.offboard_loss_timeout_s,
                   PX4_MIN_OFFBOARD_HZ if prof.flavour == "px4" else 0.0)
    out.append(CheckResult(
        "setpoint_rate", "setpoint rate keeps offboard/guided control", "static", rate_hz,
        min_rate, "Hz", Status.PASS if rate_hz > min_rate else Status.FAIL, Where(),
        f"offboard-loss timeout {prof.offboard_loss_timeout_s:g} s"
        + ("; PX4 needs more than 2 Hz" if prof.flavour == "px4" else ""), upper=False))
    return out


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


FOLLOWER_SETPOINTS = ("acceleration", "velocity+acceleration", "position+velocity+acceleration")


def _setpoint_types_check(mission: Any, prof: VehicleProfile) -> CheckResult:
    """Leaders fly velocity setpoints (eq:leader), followers acceleration (eq:follower_law)."""
    have = set(prof.setpoint_types)
    missing = [] if "velocity" in have else ["velocity (leaders)"]
    if mission.n_followers and not have & set(FOLLOWER_SETPOINTS):
        missing.append("acceleration, velocity+acceleration or position+velocity+acceleration "
                       "(followers)")
    return CheckResult("setpoint_types", "setpoint types the laws need", "static",
                       float(len(missing)), 0.0, "missing",
                       Status.FAIL if missing else Status.PASS, Where(),
                       ("missing: " + "; ".join(missing)) if missing else
                       f"profile accepts: {', '.join(prof.setpoint_types)}")


def _geometry_check(mission: Any) -> CheckResult:
    rg, ra = mission.R_geom, mission.R_A
    return CheckResult("geometry", "geometry R_geom < R_A (eq:geom)", "static", rg, ra, "m",
                       Status.PASS if rg < ra else Status.FAIL, Where(),
                       "smallest goal-centred disc holding every final station")


# ----------------------------------------------------------------------------------------------


def run_check(mission: Mission, profile: VehicleProfile, *, trials: int | None = None,
              rate_hz: float | None = None, latency_s: float | None = None,
              wire_size: WireSize | None = None, progress: Progress | None = None
              ) -> CheckReport:
    """Check ``mission`` (a :class:`chua_mission.mission.Mission`) against ``profile``.

    trials: ensemble size (default the mission's ``trials.count``); rate_hz, latency_s: the
    setpoint rate and latency of the sampled-data run and the stability analysis (default
    the profile's); wire_size: ``(msg_name, signed) -> bytes`` of one MAVLink frame (default
    computed from pymavlink's message definitions and the chua dialect XML); progress:
    optional ``f(stage, fraction)``, told each stage and the fraction of the work done (0..1,
    or None). Returns a
    :class:`CheckReport`; ``report.ok`` is False when any check FAILs.
    """
    t0 = time.perf_counter()
    rate_hz = float(profile.setpoint_rate_hz if rate_hz is None else rate_hz)
    latency_s = float(profile.latency_s if latency_s is None else latency_s)
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError("rate_hz", rate_hz, "must be a number > 0 (Hz)")
    if not (math.isfinite(latency_s) and latency_s >= 0):
        raise ConfigError("latency_s", latency_s, "must be a number >= 0 (s)")
    if trials is not None and (isinstance(trials, bool) or int(trials) != trials or trials < 1):
        raise ConfigError("trials", trials, "must be an integer >= 1")
    wire_size = wire_size or default_wire_size
    say = progress or (lambda _msg, _done: None)
    notes = []

    dl = inner.delay(profile, rate_hz, latency_s)
    if inner.identified(profile):
        r = profile.response
        notes.append(
            f"{profile.name}: identified inner loop (dead time {r.dead_time_s:g} s, velocity "
            f"loop {r.velocity_loop_gain:.3g} 1/s, drag {r.drag_per_s:.3g} 1/s, feedforward "
            f"gain {r.acceleration_ff_gain:.3g}, acceleration gain {r.acceleration_gain:.3g}) "
            f"in the stability analysis and the sampled-data run; followers flown as "
            + ("velocity one period ahead with acceleration feedforward"
               if inner.follower_velocity_ff(profile) else "acceleration setpoints")
            + f"; delay from a sample to its effect: {dl.text()}")
    init = _ensemble(mission, trials)
    R = init.n_runs
    results: list[CheckResult] = []
    for lo in range(0, R, CHUNK_TRIALS):  # bounded memory for large ensembles
        hi = min(R, lo + CHUNK_TRIALS)
        def chunk_say(msg: str, f: float | None, lo: int = lo, hi: int = hi) -> None:
            say(msg, None if f is None else (lo + (hi - lo) * f) / R)  # f: of this chunk

        chunk_say(f"trials {lo + 1}-{hi} of {R}", 0.0)
        part = _simulated_checks(mission, profile, init.select(slice(lo, hi)), rate_hz,
                                 dl.total, chunk_say)
        part = [r if r.where.trial is None else dataclasses.replace(
            r, where=dataclasses.replace(r.where, trial=r.where.trial + lo)) for r in part]
        results = part if not results else _merge(results, part)
    results += _stability_checks(mission, profile, rate_hz, dl.total)
    results += _link_checks(mission, profile, rate_hz, wire_size)
    results.append(_setpoint_types_check(mission, profile))
    results.append(_geometry_check(mission))
    say("done", 1.0)
    if profile.flavour == "px4" and mission.n_followers:
        notes.append("PX4 does not limit offboard acceleration setpoints by MPC_ACC_HOR_MAX "
                     "(PX4 issue 18033): the follower acceleration check is the only limit")
    if profile.acceleration_as_velocity_feedforward and not inner.identified(profile):
        notes.append(f"{profile.name}: followers are flown as velocity setpoints with the "
                     "acceleration as feedforward; the checks model the paper's ideal inner "
                     "loops (kinematic leaders, double-integrator followers)")
    return CheckReport(mission.name, profile.name, rate_hz, latency_s, R, tuple(results),
                       time.perf_counter() - t0, tuple(notes))


def _simulated_checks(mission: Any, profile: VehicleProfile, init: InitialState,
                      rate_hz: float, latency_s: float, say: Progress) -> list[CheckResult]:
    """The checks that need the ideal and the sampled-data runs of the runs ``init``."""
    results: list[CheckResult] = []
    R = init.n_runs
    every = max(1, int(round(0.1 / mission.dt)))  # record the ideal run every ~100 ms
    stage = f"ideal run: {R} trials, RK4 dt = {mission.dt:g} s, T = {mission.T:g} s"
    say(stage, 0.0)
    res = simulate(mission, init, record_every=every,
                   progress=lambda k, K: say(stage, 0.5 * k / K))  # ~half of the time
    D = mission.D
    T_g = np.where(np.isnan(res.metrics["T_g"]), np.inf, res.metrics["T_g"])
    if mission.brake_distance > 0:
        onset = res.s >= D - mission.brake_distance  # (R, K+1)
        t_brake = np.where(onset.any(axis=1), res.t[np.argmax(onset, axis=1)], np.inf)
    else:
        t_brake = T_g.copy()
    ctx = _Context(mission, T_g, t_brake)
    spacing = _station_spacing(mission)
    err_budget = max(0.0, (spacing - 2.0 * profile.safety_radius_m) / 2.0)

    cmd = _ideal_commands(mission, res)
    t_rec = cmd["t"]
    R_, Kr = cmd["v"].shape[:2]
    results += _command_checks(
        ctx, profile, "ideal", t_rec, _norm(cmd["v"]), _norm(cmd["v_dot"]),
        _norm(cmd["v_ddot"]), _norm(cmd["a"]).reshape(R_, Kr, -1),
        _norm(cmd["a_dot"]).reshape(R_, Kr, -1), _norm(cmd["w"]).reshape(R_, Kr, -1), mission)
    results += _stop_checks(ctx, profile, "ideal", mission, t_rec, _norm(cmd["v"]),
                            res.follower_err, res.t, err_budget)
    dmin, pairs = _ideal_separation(res)
    results.append(_separation_check(ctx, profile, "ideal", dmin, pairs, t_rec))
    results.append(_windows_check(mission, res))

    say(f"sampled-data run: {rate_hz:g} Hz, {latency_s * 1e3:g} ms latency", 0.5)
    setup = _sampled_setup(mission, res, init)
    ref = _reference_on_grid(res, rate_hz, mission.T)
    srun = simulate_sampled(setup, mission.T, rate_hz, latency_s, reference=ref,
                            separation=mission.n_agents > 1,  # one vehicle: no pair
                            separation_every=max(1, int(round(rate_hz / 25.0))),
                            response=profile.response if inner.identified(profile) else None,
                            follower_velocity_ff=inner.follower_velocity_ff(profile))
    results += _sampled_checks(ctx, profile, mission, srun, err_budget)
    results += _divergence_check(ctx, srun)
    return results


def _merge(a: list[CheckResult], b: list[CheckResult]) -> list[CheckResult]:
    """Per (key, run), the worse of two chunks' results (larger value for an upper limit)."""
    out = []
    other = {(r.key, r.run): r for r in b}
    for r in a:
        s = other.get((r.key, r.run))
        if s is None:
            out.append(r)
            continue
        rv = r.value if math.isfinite(r.value) else math.inf
        sv = s.value if math.isfinite(s.value) else math.inf
        worse = (sv > rv) if r.upper else (sv < rv)
        if math.isnan(s.value) and not math.isnan(r.value):
            worse = True
        out.append(s if worse else r)
    seen = {(r.key, r.run) for r in a}
    out += [r for r in b if (r.key, r.run) not in seen]
    return out


def _sampled_checks(ctx: _Context, prof: VehicleProfile, mission: Any, run: SampledRun,
                    err_budget: float) -> list[CheckResult]:
    h = 1.0 / run.rate_hz
    t = run.t
    v = np.transpose(run.leader_cmd, (1, 0, 2, 3))  # (R, K, N_L, 2)
    v_prev = np.concatenate([np.zeros_like(v[:, :1]), v[:, :-1]], axis=1)  # at rest before 0
    acc = (v - v_prev) / h
    acc_prev = np.concatenate([np.zeros_like(acc[:, :1]), acc[:, :-1]], axis=1)
    jerk = (acc - acc_prev) / h

    def per_agent(maxv: np.ndarray, arg: np.ndarray, n: int) -> np.ndarray:
        """Scatter per-sample maxima (K, R) onto an (R, K, n) array (zeros elsewhere)."""
        out = np.zeros((maxv.shape[1], maxv.shape[0], n))
        R, K = out.shape[:2]
        if n:
            out[np.arange(R)[:, None], np.arange(K)[None, :], arg.T] = maxv.T
        return out

    nfl = ctx.nl * ctx.nf
    label = "sampled"
    res = _command_checks(
        ctx, prof, label, t, _norm(v), _norm(acc), _norm(jerk),
        per_agent(run.follower_acc_max, run.follower_acc_arg, nfl),
        per_agent(run.follower_jerk_max, run.follower_jerk_arg, nfl),
        per_agent(run.follower_speed_max, run.follower_speed_arg, nfl), mission)
    res += _stop_checks(ctx, prof, label, mission, t, _norm(v), run.follower_err.T, t,
                        err_budget)
    if run.min_sep is not None:
        res.append(_separation_check(ctx, prof, label, run.min_sep.T,
                                     np.transpose(run.min_sep_pair, (1, 0, 2)), t))
    return res


def _divergence_check(ctx: _Context, run: SampledRun) -> list[CheckResult]:
    """The sampled-data run must settle: its final errors must not grow past the initial."""
    fe, le = run.follower_err, run.leader_err  # (K, R)
    start = np.maximum(fe[0], le[0])
    end = np.nan_to_num(np.maximum(fe[-1], le[-1]), nan=np.inf)
    ratio = end / np.maximum(start, DIVERGED_FLOOR_M)
    j = int(np.argmax(ratio))
    val = float(ratio[j])
    status = Status.FAIL if val > DIVERGED_FACTOR or not math.isfinite(val) else Status.PASS
    return [CheckResult(
        "sampled_settles", "sampled-data run settles (final / initial error)", "sampled", val,
        DIVERGED_FACTOR, "", status, ctx.where(None, float(run.t[-1]), j),
        f"final error {float(end[j]):.3g} m, initial {float(start[j]):.3g} m (floor "
        f"{DIVERGED_FLOOR_M:g} m)")]
