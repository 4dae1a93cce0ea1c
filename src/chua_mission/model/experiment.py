"""The paper's experiment as one call: chaotic and constant-rate ensembles, predictor, checks.

:func:`run_experiment` runs the trials of a mission's recipe (Section V-A) through
:func:`~chua_mission.model.simulation.simulate`, scores the constant-velocity predictor
(Section V-B), optionally runs the large-displacement demonstration, and returns an
:class:`Experiment` that a table, a JSON file, an NPZ file or a figure writer can read.
:func:`run_timing` is the timing-only counterpart for large ensembles. :func:`summary` turns
either into plain JSON-ready data (units: s, m, m/s). Pure numpy; the mission object is only
read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chua_mission.model.convergence import ConvergenceDemo, convergence_demo
from chua_mission.model.predictor import HORIZONS, predictor_rmse
from chua_mission.model.simulation import Progress, SimResult, simulate
from chua_mission.model.timing import TimingResult, simulate_timing
from chua_mission.model.trials import InitialState, concat, draw_ensemble, explicit_state
from chua_mission.model.trials import timing_states as _timing_states

TRIAL_METRICS = ("T_A", "T_g", "rate_min", "rate_max", "leader_err_entry",
                 "leader_err_after_arrival", "follower_peak", "stop_transient", "all_inside",
                 "left_after_inside")


@dataclass(eq=False)
class Experiment:
    """Results of :func:`run_experiment` (and the object handed to the figure writer)."""

    mission: Any
    chaotic: SimResult
    constant: SimResult
    rmse: dict[str, dict[float, np.ndarray]]  # {"chaotic"|"constant": {h: (R,) per-run RMSE}}
    demo_info: ConvergenceDemo | None = None
    timing: TimingResult | None = None
    master_seed: int | None = None
    trial_seed_offset: int | None = None
    explicit: bool = False  # the runs come from the mission's [initial] table
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def demo(self) -> SimResult | None:
        """The large-displacement demonstration run (for the swarm2d/poscons figures)."""
        return None if self.demo_info is None else self.demo_info.result


def run_experiment(mission, trials: int | None = None, master_seed: int | None = None,
                   trial_seed_offset: int | None = None, kappa: float | None = None,
                   record_every: int = 20, demo: bool = False, explicit: bool = False,
                   progress: Progress | None = None) -> Experiment:
    """Chaotic and constant-rate runs of the mission's trial recipe (or its [initial] run).

    ``trials`` (default: the recipe's count), ``master_seed`` and ``trial_seed_offset``
    override the recipe; ``kappa`` overrides the chaotic runs' modulation depth. With
    ``explicit`` the single run of the mission's ``[initial]`` table is flown with the chaotic
    and the constant rate. ``demo`` adds the Section V-B large-displacement demonstration.
    """
    if explicit:
        ch = explicit_state(mission, kappa)
        co = explicit_state(mission, 0.0)
    else:
        ch, co = draw_ensemble(mission, trials, master_seed, trial_seed_offset, kappa)
    n = ch.n_runs
    both: InitialState = concat(ch, co)
    res = simulate(mission, both, record_every=record_every, progress=progress)
    chaotic, constant = res.select(slice(0, n)), res.select(slice(n, 2 * n))
    rmse = {name: predictor_rmse(r.t, r.leader1, r.metrics["T_g"])
            for name, r in (("chaotic", chaotic), ("constant", constant))}
    info = convergence_demo(mission, record_every=record_every) if demo else None
    rec = mission.trials
    return Experiment(mission, chaotic, constant, rmse, info, None,
                      rec.master_seed if master_seed is None else master_seed,
                      rec.trial_seed_offset if trial_seed_offset is None else trial_seed_offset,
                      explicit)


def run_timing(mission, trials: int, master_seed: int | None = None,
               kappa: float | None = None, progress: Progress | None = None) -> TimingResult:
    """Reference timing of ``trials`` chaotic runs, each from its own oscillator state."""
    xs = _timing_states(mission, trials, master_seed)
    return simulate_timing(mission, xs, kappa=kappa, progress=progress)


def _num(x: Any) -> Any:
    """JSON-safe number: nan/inf -> None, numpy scalars -> Python."""
    if isinstance(x, bool | np.bool_):
        return bool(x)
    x = float(x)
    return x if math.isfinite(x) else None


def _batch(res: SimResult, rmse: dict[float, np.ndarray]) -> dict[str, Any]:
    m = res.metrics
    rows = []
    for j in range(res.n_runs):
        row = {"trial": j + 1, "seed": int(res.init.seed[j]),
               "bank_index": int(res.init.bank_index[j]),
               "bearing_deg": _num(np.degrees(res.init.bearing[j])),
               "kappa": _num(res.init.kappa[j])}
        row.update({k: _num(m[k][j]) for k in TRIAL_METRICS})
        row["overshoot"] = _num(res.overshoot[j])
        row["predictor_rmse"] = {f"{h:g}": _num(rmse[h][j]) for h in rmse}
        rows.append(row)

    def rng(key: str) -> list[Any]:
        v = m[key][np.isfinite(m[key])]
        return [_num(v.min()), _num(v.max())] if v.size else [None, None]

    def mean(key: str) -> Any:
        v = m[key][np.isfinite(m[key])]
        return _num(v.mean()) if v.size else None

    return {
        "trials": rows,
        "predictor_rmse": {f"{h:g}": _num(np.nanmean(v)) if np.isfinite(v).any() else None
                           for h, v in rmse.items()},
        "predictor_rmse_max": {f"{h:g}": _num(np.nanmax(v)) if np.isfinite(v).any() else None
                               for h, v in rmse.items()},
        "ranges": {k: rng(k) for k in ("T_A", "T_g", "leader_err_entry",
                                       "leader_err_after_arrival", "follower_peak",
                                       "stop_transient", "all_inside")}
        | {"rate": [_num(np.nanmin(m["rate_min"])), _num(np.nanmax(m["rate_max"]))]},
        "means": {k: mean(k) for k in ("follower_peak", "stop_transient")},
        "any_left_after_inside": bool(np.any(m["left_after_inside"])),
    }


def checks(exp: Experiment) -> dict[str, bool]:
    """The analytical guarantees of Theorem 1 checked on the runs (True = holds).

    arrived: every reference reached the goal within the horizon; windows: every T_A and T_g
    inside eq:windows (for each run's kappa); band: every rate before arrival inside eq:band;
    contained: where eq:geom holds, every run has all agents inside the area at the end and
    none leaves after first all-inside.
    """
    m_ = exp.mission
    ok = {"arrived": True, "windows": True, "band": True, "contained": True}
    tol = 1e-9
    for res in (exp.chaotic, exp.constant):
        met = res.metrics
        k = np.asarray(res.init.kappa, dtype=float)
        vmin, vmax = m_.v0 * (1 - k), m_.v0 * (1 + k)
        D, R_A = m_.D, m_.R_A
        ok["arrived"] &= bool(np.isfinite(met["T_g"]).all())
        # first sample past the threshold: at most one step after the continuous crossing
        ok["windows"] &= bool(np.all(met["T_g"] >= D / vmax - tol)
                              and np.all(met["T_g"] <= D / vmin + m_.dt + tol)
                              and np.all(met["T_A"] >= (D - R_A) / vmax - tol)
                              and np.all(met["T_A"] <= (D - R_A) / vmin + m_.dt + tol))
        ok["band"] &= bool(np.all(met["rate_min"] >= vmin - tol)
                           and np.all(met["rate_max"] <= vmax + tol))
        if m_.R_geom < m_.R_A:
            ok["contained"] &= bool(np.all(res.all_inside[:, -1])
                                    and not np.any(met["left_after_inside"]))
    return ok


def timing_summary(tr: TimingResult) -> dict[str, Any]:
    """JSON-ready summary of a timing ensemble (quantiles, window check, histogram)."""
    q = tr.quantiles()
    out: dict[str, Any] = {"trials": int(tr.T_g.size), "kappa": _num(tr.kappa),
                           "arrived": int(np.isfinite(tr.T_g).sum()),
                           "windows": {k: [_num(a), _num(b)] for k, (a, b) in tr.windows.items()},
                           "rate": [_num(np.min(tr.rate_min)), _num(np.max(tr.rate_max))]}
    for name, key in (("T_A", "entry"), ("T_g", "arrival")):
        v = getattr(tr, name)
        lo, hi = tr.windows[key]
        fin = v[np.isfinite(v)]
        counts, edges = np.histogram(fin, bins=40) if fin.size else (np.zeros(0), np.zeros(0))
        out[name] = {"quantiles": {k: _num(x) for k, x in q[name].items()},
                     "inside_window": bool(np.all((fin >= lo - 1e-9) & (fin <= hi + 1e-9))),
                     "histogram": {"counts": counts.astype(int).tolist(),
                                   "edges": [float(e) for e in edges]}}
    return out


def summary(exp: Experiment) -> dict[str, Any]:
    """JSON-ready results (units: s, m, m/s) with the keys the
    summary tables and ``summary.json`` read."""
    m_ = exp.mission
    w = m_.windows
    ratio = {}
    for h in HORIZONS:
        a = np.nanmean(exp.rmse["chaotic"][h]) if np.isfinite(exp.rmse["chaotic"][h]).any() \
            else np.nan
        b = np.nanmean(exp.rmse["constant"][h]) if np.isfinite(exp.rmse["constant"][h]).any() \
            else np.nan
        ratio[f"{h:g}"] = _num(a / b) if b and np.isfinite(b) and b > 0 else None
    out: dict[str, Any] = {
        "mission": m_.name, "source": m_.source, "lambda_L": _num(m_.lambda_L),
        "R_geom": _num(m_.R_geom), "R_A": _num(m_.R_A), "D": _num(m_.D),
        "band": [_num(b) for b in m_.band],
        "windows": {"entry": [_num(x) for x in w["entry"]],
                    "arrival": [_num(x) for x in w["arrival"]]},
        "dt": m_.dt, "T": _num(exp.chaotic.t[-1]), "explicit_initial_conditions": exp.explicit,
        "master_seed": exp.master_seed, "trial_seed_offset": exp.trial_seed_offset,
        "chaotic": _batch(exp.chaotic, exp.rmse["chaotic"]),
        "constant": _batch(exp.constant, exp.rmse["constant"]),
        "predictor_ratio": ratio,
        "checks": checks(exp),
    }
    if exp.demo_info is not None:
        d = exp.demo_info
        out["demo"] = {"releases": list(d.releases), "k_c": d.mission.gains.k_c,
                       "k_g": d.mission.gains.k_g, "lambda_L": _num(d.lambda_L),
                       "leader_below_1m": [_num(x) for x in d.below_1m]}
    if exp.timing is not None:
        out["timing"] = timing_summary(exp.timing)
    return out


def npz_arrays(exp: Experiment, save_every: int = 1) -> dict[str, np.ndarray]:
    """Arrays for an NPZ file: histories decimated by ``save_every`` recorded samples.

    Runs are the chaotic ones then the constant ones (``kind``). Time ``t`` (Kt,), s and sdot
    (R, Kt), leader_pos (R, Kt, N_L, 2), follower_pos (R, Kt, N_L, F, 2) and r (R, Kt, 2) in the
    mission plane (m), xi (R, Kt, 3), leader_err and follower_err (R, Kt), and each run's
    initial conditions (``init_*``: bearing rad, xi0, leader_pos, follower_pos, follower_vel,
    kappa, seed, bank_index), so that any run can be re-run elsewhere.
    """
    runs = (exp.chaotic, exp.constant)
    rec = runs[0].record_every
    idx = np.arange(0, runs[0].t.size, rec * save_every)
    ridx = slice(None, None, save_every)
    cat = lambda f: np.concatenate([f(r) for r in runs])  # noqa: E731
    init = concat(exp.chaotic.init, exp.constant.init)
    out = {
        "t": runs[0].t[idx],
        "s": cat(lambda r: r.s[:, idx]), "sdot": cat(lambda r: r.sdot[:, idx]),
        "leader_err": cat(lambda r: r.leader_err[:, idx]),
        "follower_err": cat(lambda r: r.follower_err[:, idx]),
        "leader_pos": cat(lambda r: r.leader_pos[:, ridx]),
        "follower_pos": cat(lambda r: r.follower_pos[:, ridx]),
        "r": cat(lambda r: r.r[:, ridx]), "xi": cat(lambda r: r.xi[:, ridx]),
        "kind": np.array(["chaotic"] * exp.chaotic.n_runs + ["constant"] * exp.constant.n_runs),
        "p_s": cat(lambda r: r.p_s), "u": cat(lambda r: r.u),
        "goal": runs[0].goal, "dt": np.array(runs[0].dt),
        "save_dt": np.array(runs[0].dt * rec * save_every),
    }
    out.update(init.as_arrays("init_"))
    for k in TRIAL_METRICS:
        out["metric_" + k] = cat(lambda r, k=k: r.metrics[k])
    return out
