"""Reference timing only (beyond the paper: arrival-time distributions): the oscillator and
the progress s of many runs without the swarm (:func:`simulate_timing`, :class:`TimingResult`),
with the stepper, rate and stop rule of :func:`~chua_mission.model.simulation.simulate`."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from chua_mission.model.oscillator import ChuaStepper
from chua_mission.model.schedule import rate, windows
from chua_mission.model.simulation import ARRIVAL_TOL, RK4_STAGE_TIMES, RK4_WEIGHTS, Progress


@dataclass(eq=False)
class TimingResult:
    """Reference entry and arrival times of many runs (no swarm), s; rates in m/s."""

    T_A: np.ndarray  # (R,) first sample with D - s <= R_A (nan if not within T)
    T_g: np.ndarray  # (R,) first sample with s >= D
    rate_min: np.ndarray  # (R,) over the samples before T_g
    rate_max: np.ndarray  # (R,)
    xi0: np.ndarray  # (R, 3)
    kappa: float
    windows: dict[str, tuple[float, float]]

    def quantiles(self, qs: tuple[float, ...] = (0.0, 0.01, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99,
                                                    1.0)) -> dict[str, dict[str, float]]:
        """``{"T_A": {"q0.05": ..}, "T_g": {..}}`` over the runs that arrived."""
        out = {}
        for name in ("T_A", "T_g"):
            v = getattr(self, name)
            v = v[np.isfinite(v)]
            out[name] = {f"q{q:g}": float(np.quantile(v, q)) if v.size else float("nan")
                         for q in qs}
            out[name]["mean"] = float(v.mean()) if v.size else float("nan")
            out[name]["std"] = float(v.std(ddof=1)) if v.size > 1 else float("nan")
        return out


def simulate_timing(mission, xi0: np.ndarray, kappa: float | None = None,
                    T: float | None = None, progress: Progress | None = None,
                    compact_every: int = 400) -> TimingResult:
    """Integrate only the oscillator and s (eq:chua, eq:schedule) for R runs.

    The same stepper, rate function and stop rule as :func:`simulate`, so T_A and T_g equal
    those of a full simulation from the same oscillator state; runs that have arrived are
    dropped every ``compact_every`` steps.
    """
    h = mission.dt
    T = mission.T if T is None else float(T)
    K = int(round(T / h))
    k_ = mission.kappa if kappa is None else float(kappa)
    R = xi0.shape[0]
    osc = ChuaStepper(mission.oscillator, h)
    rp = dataclasses.replace(mission.rate_params, kappa=k_)
    D, level_A = mission.D, mission.D - mission.R_A
    xT = np.ascontiguousarray(np.asarray(xi0, dtype=float).T)  # (3, R)
    s = np.zeros(R)
    alive = np.arange(R)
    T_A = np.full(R, np.nan)
    T_g = np.full(R, np.nan)
    rmin = np.full(R, np.inf)
    rmax = np.full(R, -np.inf)
    tcol = (RK4_STAGE_TIMES * h)[:, None]
    wts = RK4_WEIGHTS * h
    for k in range(K):
        xT, st = osc.step_T(xT)
        SD = rate(k * h + tcol, s, st, rp)  # (4, R_alive)
        moving = s < D  # the rate range is taken over the samples before T_g
        rmin[alive] = np.minimum(rmin[alive], np.where(moving, SD[0], np.inf))
        rmax[alive] = np.maximum(rmax[alive], np.where(moving, SD[0], -np.inf))
        s_new = s + wts @ SD
        hitA = (s < level_A - ARRIVAL_TOL) & (s_new >= level_A - ARRIVAL_TOL)
        if hitA.any():
            T_A[alive[hitA]] = (k + 1) * h
        hit = (s < D) & (s_new >= D - ARRIVAL_TOL)
        if hit.any():
            T_g[alive[hit]] = (k + 1) * h
            s_new[hit] = D
        s = s_new
        if (k + 1) % compact_every == 0 or k == K - 1:
            keep = s < D
            if not keep.all():
                alive, s, xT = alive[keep], s[keep], np.ascontiguousarray(xT[:, keep])
            if progress is not None:
                progress(k + 1, K)
            if alive.size == 0:
                break
    if progress is not None:
        progress(K, K)
    return TimingResult(T_A, T_g, rmin, rmax, np.asarray(xi0), k_,
                        windows=windows(rp, mission.R_A))
