"""The figures from simulation results: adapters and :func:`write_figures`.

Adapters from the model's SimResult (chua_mission.model.simulation) and Mission objects to the
plain-array figure functions. Only attribute access is used, so any object with the same
fields (e.g. a loaded NPZ wrapped in a namespace) works too.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from chua_mission.report.chua import chua_figure
from chua_mission.report.ensemble import arrival_histogram_figure, ensemble_figure
from chua_mission.report.style import save_figure
from chua_mission.report.swarm import poscons_figure, swarm2d_figure
from chua_mission.report.transit import TransitTrace, transit_figure

FIGURE_FILES = {
    "chua": "chua.png",
    "transit": "transit.png",
    "swarm2d": "swarm2d.png",
    "poscons": "poscons.png",
    "ensemble": "ensemble.png",
    "arrival_histogram": "arrival_histogram.png",
}


def _band_and_windows(mission, kappa: float) -> tuple[float, float, dict[str, tuple]]:
    """(v_min, v_max, eq:windows) for the mission's v0, D, R_A at modulation depth ``kappa``."""
    v_min, v_max = mission.v0 * (1.0 - kappa), mission.v0 * (1.0 + kappa)
    D, R_A = mission.D, mission.R_A
    win = {"entry": ((D - R_A) / v_max, (D - R_A) / v_min), "arrival": (D / v_max, D / v_min)}
    return v_min, v_max, win


def _chaotic_kappa(res) -> float:
    return float(np.max(np.asarray(res.init.kappa, dtype=float)))


def representative_run(res) -> int:
    """Index of the run whose arrival T_g is closest to the median arrival (first on ties)."""
    tg = np.asarray(res.metrics["T_g"], dtype=float)
    ok = np.isfinite(tg)
    if not ok.any():
        return 0
    med = np.median(tg[ok])
    return int(np.argmin(np.where(ok, np.abs(tg - med), np.inf)))


def _rec_index(res) -> np.ndarray:
    return np.arange(0, res.t.size, res.record_every)[: res.t_rec.size]


def trace_from_result(mission, res, j: int) -> TransitTrace:
    """Fig. transit histories of run ``j`` of a SimResult, on its recorded time base t_rec.

    Leader velocities are exact, p_i' = u sdot - (M_L ptilde)_i (eq:leader); follower speeds
    are the recorded follower velocities (``res.follower_vel``) or, where a result has none,
    central differences of the recorded positions.
    """
    idx = _rec_index(res)
    t = np.asarray(res.t_rec, dtype=float)
    lp = np.asarray(res.leader_pos[j], dtype=float)  # (Kr, N_L, 2)
    fp = np.asarray(res.follower_pos[j], dtype=float)  # (Kr, N_L, F, 2)
    r = np.asarray(res.r[j], dtype=float)  # (Kr, 2)
    sdot = np.asarray(res.sdot[j], dtype=float)[idx]  # (Kr,)
    ptilde = lp - r[:, None] - mission.sigma_array[None]  # (Kr, N_L, 2)
    lv = np.asarray(res.u[j])[None, None] * sdot[:, None, None] - np.einsum(
        "ij,kjc->kic", mission.M_L, ptilde)  # (Kr, N_L, 2), eq:leader
    rec_fv = getattr(res, "follower_vel", None)
    if rec_fv is not None:
        fv = np.asarray(rec_fv[j], dtype=float)  # (Kr, N_L, F, 2) recorded q'
    else:
        fv = np.gradient(fp, t, axis=0) if fp.shape[0] > 1 else np.zeros_like(fp)
    K = t.size
    return TransitTrace(
        t=t, s=np.asarray(res.s[j], dtype=float)[idx], sdot=sdot,
        leader_speed=np.linalg.norm(lv, axis=-1),
        follower_speed=np.linalg.norm(fv, axis=-1).reshape(K, -1),
        leader_err=np.asarray(res.leader_err[j], dtype=float)[idx],
        follower_err=np.asarray(res.follower_err[j], dtype=float)[idx],
    ).checked("trace")


def chua_from_result(mission, res, j: int) -> Figure:
    """Fig. chua from the recorded oscillator states: run ``j`` in time, all runs projected."""
    xi = np.asarray(res.xi, dtype=float)  # (R, Kr, 3)
    return chua_figure(np.asarray(res.t_rec, dtype=float), xi[j], mission.B1, attractor=xi)


def transit_from_results(mission, chaotic, constant, j: int | None = None) -> Figure:
    """Fig. transit: chaotic run ``j`` (default: representative) and constant run ``j``."""
    j = representative_run(chaotic) if j is None else j
    jc = min(j, constant.n_runs - 1)
    v_min, v_max, _ = _band_and_windows(mission, _chaotic_kappa(chaotic))
    return transit_figure(trace_from_result(mission, chaotic, j),
                          trace_from_result(mission, constant, jc),
                          D=mission.D, R_A=mission.R_A, v_min=v_min, v_max=v_max)


def ensemble_from_results(mission, chaotic, constant) -> Figure:
    """Fig. ensemble from the full-resolution progress histories s of both batches."""
    v_min, v_max, _ = _band_and_windows(mission, _chaotic_kappa(chaotic))
    return ensemble_figure(np.asarray(chaotic.t), np.asarray(chaotic.s),
                           np.asarray(constant.s)[0], D=mission.D, R_A=mission.R_A,
                           v_min=v_min, v_max=v_max)


def swarm2d_from_result(mission, demo, j: int = 0) -> Figure:
    """Fig. swarm2d from run ``j`` of the large-displacement demonstration."""
    return swarm2d_figure(demo.leader_pos[j], demo.follower_pos[j], p_s=demo.p_s[j],
                          goal=mission.goal_array, R_A=mission.R_A)


def poscons_from_result(mission, demo, j: int = 0) -> Figure:
    """Fig. poscons from run ``j`` of the large-displacement demonstration."""
    return poscons_figure(demo.t_rec, demo.leader_pos[j], demo.follower_pos[j],
                          sigma=mission.sigma_array, rho=mission.rho_array,
                          reference=demo.r[j])


def _get(obj: object, name: str) -> object:
    if isinstance(obj, dict):
        return obj.get(name)
    return getattr(obj, name, None)


def write_figures(results: object, outdir: str | Path) -> list[Path]:
    """Write every figure the results allow into ``outdir``; return the written paths.

    ``results`` is an object (or dict) with fields:

    * ``mission``: the :class:`~chua_mission.mission.Mission` (required);
    * ``chaotic``, ``constant``: :class:`~chua_mission.model.simulation.SimResult` batches of
      the paper's trials -> chua.png, transit.png, ensemble.png;
    * ``demo``: SimResult of the large-displacement demonstration -> swarm2d.png, poscons.png;
    * ``timing``: timing-only ensemble with (M,) arrays ``T_A`` and ``T_g`` (s), as attributes
      or keys -> arrival_histogram.png, with the analytical windows ``timing.windows``
      ({"entry": (lo, hi), "arrival": (lo, hi)}, s) if present, else eq:windows from the
      mission at ``timing.kappa`` (default the mission's kappa).

    This is the shape of :class:`chua_mission.model.experiment.Experiment` (whose ``demo``
    property is the demonstration's SimResult and ``timing`` a TimingResult).

    Missing fields skip their figures. File names are :data:`FIGURE_FILES`.
    """
    outdir = Path(outdir)
    mission = _get(results, "mission")
    if mission is None:
        raise ValueError("results.mission: missing: write_figures needs the mission")
    chaotic, constant = _get(results, "chaotic"), _get(results, "constant")
    demo, timing = _get(results, "demo"), _get(results, "timing")
    jobs: list[tuple[str, object]] = []
    if chaotic is not None:
        j = representative_run(chaotic)
        jobs.append(("chua", lambda: chua_from_result(mission, chaotic, j)))
        if constant is not None:
            jobs.append(("transit", lambda: transit_from_results(mission, chaotic, constant, j)))
            jobs.append(("ensemble", lambda: ensemble_from_results(mission, chaotic, constant)))
    if demo is not None:
        jobs.append(("swarm2d", lambda: swarm2d_from_result(mission, demo)))
        jobs.append(("poscons", lambda: poscons_from_result(mission, demo)))
    if timing is not None:
        win = _get(timing, "windows")
        if win is None:
            kappa = _get(timing, "kappa")
            kappa = mission.kappa if kappa is None else float(np.max(kappa))
            _, _, win = _band_and_windows(mission, kappa)
        jobs.append(("arrival_histogram", lambda: arrival_histogram_figure(
            np.asarray(_get(timing, "T_A")), np.asarray(_get(timing, "T_g")),
            entry_window=win["entry"], arrival_window=win["arrival"])))
    return [save_figure(build(), outdir / FIGURE_FILES[name]) for name, build in jobs]
