"""Direct transcription of the closed loop (:func:`simulate_direct`): textbook RK4 with the
per-agent neighbour-sum laws, the reference the fast path
(:func:`~chua_mission.model.simulation.simulate`) is checked against."""

from __future__ import annotations

import numpy as np

from chua_mission.model import laws
from chua_mission.model.formation import route
from chua_mission.model.oscillator import chua_rhs
from chua_mission.model.schedule import rate
from chua_mission.model.simulation import ARRIVAL_TOL, mission_rate_params
from chua_mission.model.trials import InitialState


def simulate_direct(mission, init: InitialState, T: float) -> dict[str, np.ndarray]:
    """Textbook RK4 of the closed loop with the per-agent neighbour-sum laws, step by step.

    A per-step Python loop of numpy calls: at every stage the oscillator field
    (:func:`~chua_mission.model.oscillator.chua_rhs`), the rate
    (:func:`~chua_mission.model.schedule.rate`), every leader's
    :func:`~chua_mission.model.laws.leader_velocity` and every follower's
    :func:`~chua_mission.model.laws.follower_acceleration` on its own neighbourhood, in the
    mission plane. Same stop rule as :func:`simulate`. Vectorized over runs only.
    Returns ``{"t", "s", "xi", "leader_pos", "follower_pos", "follower_vel"}`` at every step.
    """
    h = mission.dt
    K = int(round(T / h))
    p_s, u = route(mission.goal_array, mission.D, init.bearing)
    sigma, rho = mission.sigma_array, mission.rho_array
    nb = laws.neighbourhoods(mission.leader_graph, mission.follower_graph, mission.gamma_array)
    gains = mission.gains
    rp1 = mission_rate_params(mission, init.kappa, False)
    D = mission.D
    xi = np.array(init.xi0, dtype=float)
    s = np.zeros(init.n_runs)
    p = np.array(init.leader_pos, dtype=float)
    q = np.array(init.follower_pos, dtype=float)
    v = np.array(init.follower_vel, dtype=float)
    hist = {k: [] for k in ("s", "xi", "leader_pos", "follower_pos", "follower_vel")}

    def f(t, s_sample, xi_, s_, p_, q_, v_):
        sdot = rate(t, s_sample, xi_[:, 0], rp1)
        r = p_s + u * s_[:, None]
        pdot = laws.leaders_velocity_per_agent(p_, r, sigma, u, sdot, nb, gains)
        acc = laws.followers_acceleration_per_agent(q_, v_, p_, pdot, rho, nb, gains)
        return chua_rhs(xi_, mission.oscillator), sdot, pdot, v_, acc

    for k in range(K + 1):
        for key, val in (("s", s), ("xi", xi), ("leader_pos", p), ("follower_pos", q),
                         ("follower_vel", v)):
            hist[key].append(val.copy())
        if k == K:
            break
        t = k * h
        y = (xi, s, p, q, v)
        k1 = f(t, s, *y)
        k2 = f(t + h / 2, s, *(a + h / 2 * b for a, b in zip(y, k1, strict=True)))
        k3 = f(t + h / 2, s, *(a + h / 2 * b for a, b in zip(y, k2, strict=True)))
        k4 = f(t + h, s, *(a + h * b for a, b in zip(y, k3, strict=True)))
        new = [a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
               for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4, strict=True)]
        arrived = (s < D) & (new[1] >= D - ARRIVAL_TOL)
        new[1] = np.where(arrived, D, new[1])
        xi, s, p, q, v = new
    out = {k: np.stack(vals, axis=1) for k, vals in hist.items()}
    out["t"] = np.arange(K + 1) * h
    return out
