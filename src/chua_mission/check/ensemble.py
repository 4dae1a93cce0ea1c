"""The mission's ensemble flown twice, ``ideal`` and ``sampled``, and measured.

``ideal``: the paper's equations (:func:`chua_mission.model.simulation.simulate`, RK4), with
the commands and their derivatives reconstructed along the solution; ``sampled``: the same
laws evaluated every 1/rate s, held and applied after the profile's latency
(:func:`chua_mission.model.sampled.simulate_sampled`). :func:`_simulated_checks` runs both on
one chunk of trials and measures them (:mod:`chua_mission.check.measured`). With the mission's
``[wind]`` and a profile with airframe drag the sampled-data run's followers fly in it
(:func:`_wind_disturbance`): its follower acceleration is the laws' command (against
``xy_acc_max``), its follower lean the command plus the autopilot's hold against the wind
and its gusts (against the lean-angle limit, ``profiles.lean_authority``), and a check it
fails names the wind.
"""


from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from chua_mission.check.inner import (
    compensated,
    follower_velocity_ff,
    identified,
    leader_position_gain,
    lookahead_models,
)
from chua_mission.check.measured import (
    _command_checks,
    _Context,
    _norm,
    _peak,
    _separation_check,
    _station_spacing,
    _stop_checks,
    _upper,
    _windows_check,
    nan_as_inf,
)
from chua_mission.check.report import CheckResult, Status
from chua_mission.mavlink.flavour import autopilot_of
from chua_mission.model.laws import followers_acceleration_stacked, leaders_velocity_stacked
from chua_mission.model.lookahead import profile_drag_feedforward
from chua_mission.model.sampled import SampledRun, SampledSetup, simulate_sampled
from chua_mission.model.simulation import SimResult, simulate
from chua_mission.model.trials import InitialState, draw_ensemble, explicit_state
from chua_mission.model.wind import GUST_ALTITUDE_M, EnsembleWind, Wind, load_wind
from chua_mission.profiles import VehicleProfile, lean_authority, position_gain, tilt_limit_deg

DIVERGED_FACTOR = 10.0  # a sampled run whose error ends 10x above its initial error diverged
DIVERGED_FLOOR_M = 0.1  # m, initial errors below this count as this (formations acquired at rest)

Progress = Callable[[str, "float | None"], None]  # (stage, fraction of the work done or None)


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


def _wind_disturbance(mission: Any, profile: VehicleProfile, trials: int, trial_offset: int
                      ) -> tuple[Wind | None, EnsembleWind | None, tuple | None]:
    """The mission's wind on the sampled-data run's followers: (the wind, its push through
    the profile's airframe drag, the autopilot's rejection gains (k, k_i, K) or None);
    (None, None, None) in calm air, without followers or without airframe drag (the static
    wind check says so). Trial j of the ensemble flies in gusts seeded ``seed + j`` (one
    process per trial, or per follower when the gusts are not shared). ArduCopter rejects
    the push on acceleration-only followers as the emulator's vehicle does
    (``InnerLoop.reject``): its identified velocity loop, ``disturbance_integral_gain`` and
    position gain."""
    wind = load_wind(mission)
    c, k = profile.air_drag_per_s, profile.air_drag_per_m
    if wind.calm or not (c or k) or not mission.n_followers:
        return None, None, None
    altitude = float(mission.extensions.get("world", {}).get("altitude", GUST_ALTITUDE_M))
    shape = (trials, mission.n_clusters, mission.n_followers)
    seeds = trial_offset if wind.shared else trial_offset * mission.n_clusters * \
        mission.n_followers
    push = EnsembleWind(wind, c, k, shape, max(altitude, GUST_ALTITUDE_M), seeds)
    reject = None
    family = autopilot_of(profile.flavour)
    if family is not None and family.still_air_target and identified(profile) and \
            not follower_velocity_ff(profile) and profile.velocity_tracking != "kinematic":
        reject = (profile.response.velocity_loop_gain, profile.disturbance_integral_gain,
                  position_gain(profile) or 1.0)
    return wind, push, reject


def _simulated_checks(mission: Any, profile: VehicleProfile, init: InitialState,
                      rate_hz: float, latency_s: float, say: Progress, trial_offset: int = 0
                      ) -> list[CheckResult]:
    """The checks that need the ideal and the sampled-data runs of the runs ``init``
    (``trial_offset``: the first one's index in the ensemble, for the wind's seeds)."""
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

    wind, push, reject = _wind_disturbance(mission, profile, R, trial_offset)
    say(f"sampled-data run: {rate_hz:g} Hz, {latency_s * 1e3:g} ms latency"
        + ("" if wind is None else f", followers in {wind.describe()}"), 0.5)
    setup = _sampled_setup(mission, res, init)
    ref = _reference_on_grid(res, rate_hz, mission.T)
    # an unstable loop grows until it overflows: reported below as a divergence, not warned
    with np.errstate(over="ignore", invalid="ignore"):
        srun = _run_sampled(mission, profile, setup, ref, rate_hz, latency_s, push, reject)
        div = _divergences(ctx, srun)
        sampled = _sampled_checks(ctx, profile, mission, srun, err_budget)
    sampled = [_after_divergence(r, div) for r in sampled] + _divergence_check(ctx, srun, div)
    if wind is not None:  # a sampled-data check the wind fails names it
        sampled = [r if r.status is not Status.FAIL else dataclasses.replace(
            r, detail=f"{r.detail}; " * bool(r.detail) + f"followers flown in "
            f"{wind.describe()}") for r in sampled]
    return results + sampled


def _run_sampled(mission: Any, profile: VehicleProfile, setup: SampledSetup, ref: Any,
                 rate_hz: float, latency_s: float, push: Any, reject: Any) -> SampledRun:
    """The sampled-data run of ``setup`` as ``profile`` flies it: its inner loop, setpoints,
    delay compensation and the wind's push."""
    delay_compensated = compensated(mission)
    return simulate_sampled(setup, mission.T, rate_hz, latency_s, reference=ref,
                            separation=mission.n_agents > 1,  # one vehicle: no pair
                            separation_every=max(1, int(round(rate_hz / 25.0))),
                            response=profile.response if identified(profile)
                            else None,
                            follower_velocity_ff=follower_velocity_ff(profile),
                            leader_position_gain=leader_position_gain(profile),
                            lookahead=lookahead_models(
                                profile, mission.n_clusters, mission.n_followers, rate_hz)
                            if delay_compensated else None,
                            follower_compensated=profile_drag_feedforward(profile)
                            if delay_compensated and profile.setpoints != "tracking" else None,
                            disturbance=push, reject=reject)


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
    lean = lean_authority(prof)
    if run.follower_lean_max is not None and lean is not None:
        val, tr, k, ag = _peak(per_agent(run.follower_lean_max, run.follower_lean_arg, nfl), t)
        res.append(_upper(
            "follower_lean", "follower lean: the command plus the autopilot's hold against "
            "the wind", label, val, lean, "m/s^2", ctx.where(ctx.follower(ag), t[k], tr),
            f"against the {tilt_limit_deg(prof):g} deg lean limit, g tan(tilt) (the command "
            f"alone is the follower acceleration, against xy_acc_max {prof.xy_acc_max:g} "
            "m/s^2)"))
    res += _stop_checks(ctx, prof, label, mission, t, _norm(v), run.follower_err.T, t,
                        err_budget)
    if run.min_sep is not None:
        res.append(_separation_check(ctx, prof, label, run.min_sep.T,
                                     np.transpose(run.min_sep_pair, (1, 0, 2)), t))
    return res


@dataclasses.dataclass(frozen=True)
class Divergence:
    """Where one trial of the sampled-data run diverged.

    From ``t_s`` on, the error of ``agent`` (``what``: its follower or leader error) stays
    above ``threshold_m``, DIVERGED_FACTOR times the larger of the trial's initial error and
    DIVERGED_FLOOR_M, to the end of the run; ``t_nonfinite_s``: when the run's values first
    overflowed to inf or NaN (None: they stayed finite). ``ratio``: final / initial error
    (inf once non-finite).
    """

    trial: int  # 0-based, within the chunk
    t_s: float
    agent: str
    what: str
    threshold_m: float
    ratio: float
    final_m: float
    initial_m: float
    t_nonfinite_s: float | None

    def short(self) -> str:
        return f"diverged at t = {self.t_s:.2f} s ({self.agent})"

    def text(self) -> str:
        out = (f"{self.short()}: its {self.what} stays above "
               f"{self.threshold_m:.3g} m from then on (initial error {self.initial_m:.3g} m, "
               f"final ")
        out += ("non-finite" if not math.isfinite(self.final_m) else f"{self.final_m:.3g} m")
        if self.t_nonfinite_s is not None:
            out += f"; the run's values overflow to inf/NaN from t = {self.t_nonfinite_s:.2f} s"
        return out + ")"


def _divergences(ctx: _Context, run: SampledRun) -> dict[int, Divergence]:
    """The trials of ``run`` whose final error exceeds DIVERGED_FACTOR times the initial
    (floored at DIVERGED_FLOOR_M), or that turned non-finite, keyed by trial."""
    fe, le = nan_as_inf(run.follower_err), nan_as_inf(run.leader_err)  # (K, R)
    err = np.maximum(fe, le)
    start = np.maximum(err[0], DIVERGED_FLOOR_M)
    finite = (np.isfinite(err) & np.isfinite(run.follower_acc_max)
              & np.isfinite(run.follower_speed_max)
              & np.isfinite(run.leader_cmd).all(axis=(2, 3)))  # (K, R)
    out = {}
    for j in range(err.shape[1]):
        thr = DIVERGED_FACTOR * start[j]
        ratio = float(err[-1, j] / start[j])
        if ratio <= DIVERGED_FACTOR and finite[:, j].all():
            continue
        below = np.flatnonzero(err[:, j] <= thr)
        k = int(below[-1]) + 1 if below.size else 0  # above thr from sample k to the end
        k = min(k, err.shape[0] - 1)
        bad = np.flatnonzero(~finite[:, j])
        k = min(k, int(bad[0])) if bad.size else k
        leader = bool(le[k, j] >= fe[k, j])
        arg = run.leader_err_arg if leader else run.follower_err_arg
        name = ctx.leader if leader else ctx.follower
        agent = name(int(arg[k, j])) if arg is not None else \
            ("a leader" if leader else "a follower")
        out[j] = Divergence(j, float(run.t[k]), agent,
                            "leader error" if leader else "follower error", float(thr), ratio,
                            float(err[-1, j]), float(max(err[0, j], 0.0)),
                            float(run.t[bad[0]]) if bad.size else None)
    return out


def _after_divergence(r: CheckResult, div: dict[int, Divergence]) -> CheckResult:
    """A sampled check whose worst value comes from a diverged trial says so."""
    d = div.get(r.where.trial - 1) if r.where.trial is not None else None
    if d is None or r.where.time_s is None or r.where.time_s < d.t_s:
        return r
    note = (f"non-finite: this trial's sampled-data run {d.short()} and overflowed"
            if not math.isfinite(r.value) else
            f"measured after this trial's sampled-data run {d.short()}")
    return dataclasses.replace(r, detail=f"{note}; {r.detail}" if r.detail else note)


def _divergence_check(ctx: _Context, run: SampledRun, div: dict[int, Divergence]
                      ) -> list[CheckResult]:
    """The sampled-data run must settle: its final errors must not grow past the initial.
    The trial that diverged first is reported (where, when, which agent)."""
    name = "sampled-data run settles (final / initial error)"
    if div:
        d = min(div.values(), key=lambda d: (d.t_s, -d.ratio))
        return [CheckResult(
            "sampled_settles", name, "sampled", d.ratio, DIVERGED_FACTOR, "", Status.FAIL,
            ctx.where(d.agent, d.t_s, d.trial),
            d.text())]
    fe, le = run.follower_err, run.leader_err  # (K, R)
    start = np.maximum(fe[0], le[0])
    end = np.maximum(fe[-1], le[-1])
    ratio = end / np.maximum(start, DIVERGED_FLOOR_M)
    j = int(np.argmax(ratio))
    return [CheckResult(
        "sampled_settles", name, "sampled", float(ratio[j]), DIVERGED_FACTOR, "", Status.PASS,
        ctx.where(None, float(run.t[-1]), j),
        f"final error {float(end[j]):.3g} m, initial {float(start[j]):.3g} m (floor "
        f"{DIVERGED_FLOOR_M:g} m)")]
