"""Section V-B: the separate large-displacement convergence demonstration
(:func:`convergence_demo`, :class:`ConvergenceDemo`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from chua_mission.model.formation import route
from chua_mission.model.simulation import SimResult, simulate
from chua_mission.model.trials import InitialState


@dataclass(eq=False)
class ConvergenceDemo:
    """Result of :func:`convergence_demo`: the run and the leader settling times."""

    result: SimResult  # one run (R = 1)
    mission: Any  # the mission with the demo's gains
    releases: tuple[float, ...]  # m, distance of each cluster from its station at t = 0
    directions: np.ndarray  # (N_L, 2) unit release directions
    below_1m: np.ndarray  # (N_L,) first recorded time after which |ptilde_i| < 1 m, s
    lambda_L: float  # 1/s, of the demo's M_L


def convergence_demo(mission, releases: tuple[float, ...] = (100.0, 80.0, 60.0),
                     k_c: float = 0.25, k_g: float = 0.25, bearing: float | None = None,
                     xi0: np.ndarray | None = None, directions: np.ndarray | None = None,
                     record_every: int = 20, T: float | None = None) -> ConvergenceDemo:
    """Release cluster i ``releases[i]`` m from its station and fly the same schedule.

    The paper (Section V-B) gives k_c = k_g = 0.25 1/s (lambda_L = 0.0495 1/s) and releases of
    100, 80 and 60 m; it does not give their directions. By default every cluster is moved
    rigidly (leader and followers, at rest) to the left of the route (u rotated by +90 deg);
    ``directions`` (N_L, 2) unit vectors override this. Bearing and oscillator
    state default to those of trial 1 of the mission's recipe.
    """
    from chua_mission.model.trials import draw_ensemble, stations

    demo = mission.replace(gains=dataclasses.replace(mission.gains, k_c=k_c, k_g=k_g))
    nl = demo.n_clusters
    rel = np.zeros(nl)
    rel[:len(releases)] = releases[:nl]
    if bearing is None or xi0 is None:
        first, _ = draw_ensemble(demo, trials=1)
        bearing = float(first.bearing[0]) if bearing is None else bearing
        xi0 = first.xi0[0] if xi0 is None else xi0
    b = np.array([bearing], dtype=float)
    if directions is None:  # all clusters to the left of the route: (u rotated +90 deg)
        _, u = route(demo.goal_array, demo.D, b)
        directions = np.repeat(np.array([[-u[0, 1], u[0, 0]]]), nl, axis=0)
    directions = np.asarray(directions, dtype=float)
    lead0, foll0 = stations(demo, b)
    shift = rel[:, None] * directions  # (N_L, 2)
    lp = lead0 + shift
    fp = foll0 + shift[:, None, :]
    init = InitialState(b, np.asarray(xi0, dtype=float)[None], lp, fp, np.zeros_like(fp),
                        np.array([demo.kappa]), np.array([-1]), np.array([-1]))
    res = simulate(demo, init, T=T, record_every=record_every)
    each = res.leader_err_each[0]  # (Kr, N_L)
    below = np.full(nl, np.nan)
    for i in range(nl):
        above = np.flatnonzero(each[:, i] >= 1.0)
        k = 0 if above.size == 0 else above[-1] + 1
        if k < each.shape[0]:
            below[i] = res.t_rec[k]
    return ConvergenceDemo(res, demo, tuple(float(r) for r in rel), directions, below,
                           demo.lambda_L)
