"""The leader law (eq:leader) and the follower law (eq:follower_law), per agent and stacked.

Written once, used twice (docs/architecture.md, 'One law, two uses'): a flight agent calls the
per-agent forms with what it measures of its own neighbourhood; the ideal simulation uses the
stacked forms (or their RK4 step matrices). ``tests/model/test_laws.py`` shows both give the same
numbers.

The per-agent signatures carry exactly the information of Table info:

* a leader gets the route direction ``u``, the broadcast rate ``sdot``, relative positions
  ``p_i - p_j`` of its leader neighbours and the stored ``sigma_i - sigma_j``; only the pinned
  leader 1 also gets its own pinning error ``p_1 - r - sigma_1`` (it alone knows r);
* a follower gets relative positions and velocities to its follower neighbours and the stored
  ``rho_l - rho_m``; an anchored follower also gets relative position and velocity to its own
  leader and its stored ``rho_l``. No follower gets r, sdot or the oscillator state.

All per-agent functions broadcast over leading axes (e.g. trials): neighbour arrays have shape
``(..., k, 2)``, the result ``(..., 2)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Gains:
    """Controller gains: k_c, k_g in 1/s; k_s, k_p in 1/s^2; c_s, c_p in 1/s (Table II)."""

    k_c: float
    k_g: float
    k_s: float
    c_s: float
    k_p: float
    c_p: float


def leader_velocity(u: np.ndarray, sdot: float | np.ndarray, rel_pos: np.ndarray,
                    sigma_diff: np.ndarray, weights: np.ndarray, k_c: float, k_g: float = 0.0,
                    pin_error: np.ndarray | None = None) -> np.ndarray:
    """Velocity command of leader i, m/s (eq:leader).

    u: (..., 2) unit route direction. sdot: (...) broadcast rate, m/s.
    rel_pos: (..., k, 2) p_i - p_j over the k leader neighbours, m.
    sigma_diff: (k, 2) or (..., k, 2) stored sigma_i - sigma_j, m. weights: (k,) a_ij.
    pin_error: (..., 2) p_1 - r - sigma_1, given only to the pinned leader (b_1 = 1), m.

    Returns u sdot - k_c sum_j a_ij ((p_i - p_j) - (sigma_i - sigma_j)) - k_g b_i ptilde_i.
    """
    u = np.asarray(u, dtype=float)
    v = u * np.asarray(sdot, dtype=float)[..., None]
    rel = np.asarray(rel_pos, dtype=float) - np.asarray(sigma_diff, dtype=float)  # (..., k, 2)
    w = np.asarray(weights, dtype=float)
    if w.size:
        v = v - k_c * np.sum(w[:, None] * rel, axis=-2)
    if pin_error is not None:
        v = v - k_g * np.asarray(pin_error, dtype=float)
    return v


def follower_acceleration(rel_pos: np.ndarray, rel_vel: np.ndarray, rho_diff: np.ndarray,
                          weights: np.ndarray, k_s: float, c_s: float, gamma: float = 0.0,
                          k_p: float = 0.0, c_p: float = 0.0,
                          leader_rel_pos: np.ndarray | None = None,
                          leader_rel_vel: np.ndarray | None = None,
                          rho: np.ndarray | None = None) -> np.ndarray:
    """Acceleration command of follower l of cluster i, m/s^2 (eq:follower_law).

    rel_pos: (..., k, 2) q_l - q_m over the k follower neighbours, m. rel_vel: (..., k, 2)
    qdot_l - qdot_m, m/s. rho_diff: (k, 2) stored rho_l - rho_m, m. weights: (k,) a_lm.
    For an anchored follower (gamma > 0): leader_rel_pos (..., 2) q_l - p_i, m;
    leader_rel_vel (..., 2) qdot_l - pdot_i, m/s; rho (2,) stored rho_l, m. Over many
    followers at once (a leading axis), rho_diff (..., k, 2), weights (..., k) and rho
    (..., 2) may carry each one's own stored data: every row gets the numbers of its own
    call.

    Returns -sum_m a_lm [k_s (e_l - e_m) + c_s (edot_l - edot_m)] - gamma (k_p e_l + c_p edot_l)
    with e_l - e_m = (q_l - q_m) - (rho_l - rho_m), e_l = (q_l - p_i) - rho_l.
    """
    rel_p = np.asarray(rel_pos, dtype=float) - np.asarray(rho_diff, dtype=float)
    rel_v = np.asarray(rel_vel, dtype=float)
    w = np.asarray(weights, dtype=float)
    acc = -np.sum(w[..., None] * (k_s * rel_p + c_s * rel_v), axis=-2)
    if gamma > 0:
        if leader_rel_pos is None or leader_rel_vel is None or rho is None:
            raise ValueError("an anchored follower (gamma > 0) needs leader_rel_pos, "
                             "leader_rel_vel and rho")
        e = np.asarray(leader_rel_pos, dtype=float) - np.asarray(rho, dtype=float)
        acc = acc - gamma * (k_p * e + c_p * np.asarray(leader_rel_vel, dtype=float))
    return acc


# ----------------------------------------------------------------------------------------------
# Stacked forms over the whole swarm (and over leading trial axes).


def leaders_velocity_stacked(p: np.ndarray, r: np.ndarray, sigma: np.ndarray, u: np.ndarray,
                             sdot: float | np.ndarray, M_L: np.ndarray) -> np.ndarray:
    """pdot = (1 (x) u) sdot - Mbar_L (p - r - sigma), m/s (eq:leader, stacked).

    p: (..., N_L, 2) m; r: (..., 2) m; sigma: (N_L, 2) m; u: (..., 2); sdot: (...) m/s;
    M_L: (N_L, N_L) 1/s. Returns (..., N_L, 2).
    """
    ptilde = p - np.asarray(r)[..., None, :] - sigma  # (..., N_L, 2)
    ff = np.asarray(u)[..., None, :] * np.asarray(sdot, dtype=float)[..., None, None]
    return ff - M_L @ ptilde


def followers_acceleration_stacked(q: np.ndarray, qdot: np.ndarray, p: np.ndarray,
                                   pdot: np.ndarray, rho: np.ndarray, K_F: np.ndarray,
                                   C_F: np.ndarray) -> np.ndarray:
    """qddot_i = -Kbar_F e_i - Cbar_F edot_i, m/s^2 (eq:follower_stacked), every cluster i.

    q, qdot: (..., N_L, n-1, 2); p, pdot: (..., N_L, 2); rho: (n-1, 2);
    K_F: (n-1, n-1) 1/s^2; C_F: (n-1, n-1) 1/s. Returns (..., N_L, n-1, 2).
    """
    e = q - p[..., :, None, :] - rho  # (..., N_L, n-1, 2)
    edot = qdot - pdot[..., :, None, :]
    return -(K_F @ e) - (C_F @ edot)


# ----------------------------------------------------------------------------------------------
# Per-agent evaluation over a whole swarm: what every agent computes from its own neighbourhood.


@dataclass(frozen=True)
class Neighbourhoods:
    """Neighbour index lists and weights for every leader and follower (from the graphs)."""

    leader_nbrs: tuple[tuple[np.ndarray, np.ndarray], ...]  # per leader: (indices, weights)
    follower_nbrs: tuple[tuple[np.ndarray, np.ndarray], ...]  # per follower slot
    gamma: np.ndarray  # (n-1,)


def leaders_velocity_per_agent(p: np.ndarray, r: np.ndarray, sigma: np.ndarray, u: np.ndarray,
                               sdot: float | np.ndarray, nb: Neighbourhoods, gains: Gains,
                               pinned_leader: int = 0) -> np.ndarray:
    """Every leader applies :func:`leader_velocity` to its own neighbourhood. Shapes as stacked."""
    out = np.empty(np.broadcast_shapes(p.shape))
    for i, (idx, w) in enumerate(nb.leader_nbrs):
        rel = p[..., i:i + 1, :] - p[..., idx, :]
        pin = p[..., i, :] - r - sigma[i] if i == pinned_leader else None
        out[..., i, :] = leader_velocity(u, sdot, rel, sigma[i] - sigma[idx], w, gains.k_c,
                                         gains.k_g, pin)
    return out


def followers_acceleration_per_agent(q: np.ndarray, qdot: np.ndarray, p: np.ndarray,
                                     pdot: np.ndarray, rho: np.ndarray, nb: Neighbourhoods,
                                     gains: Gains) -> np.ndarray:
    """Every follower applies :func:`follower_acceleration` to its own neighbourhood."""
    out = np.empty(q.shape)
    for ell, (idx, w) in enumerate(nb.follower_nbrs):
        g = float(nb.gamma[ell])
        ql = q[..., ell:ell + 1, :]
        vl = qdot[..., ell:ell + 1, :]
        kw = {}
        if g > 0:
            kw = dict(leader_rel_pos=q[..., ell, :] - p, leader_rel_vel=qdot[..., ell, :] - pdot,
                      rho=rho[ell])
        out[..., ell, :] = follower_acceleration(ql - q[..., idx, :], vl - qdot[..., idx, :],
                                                 rho[ell] - rho[idx], w, gains.k_s, gains.c_s,
                                                 g, gains.k_p, gains.c_p, **kw)
    return out


def neighbourhoods(leader_graph, follower_graph, gamma: np.ndarray) -> Neighbourhoods:
    """Build :class:`Neighbourhoods` from the leader and follower graphs (``graphs.Graph``)."""
    return Neighbourhoods(
        tuple(leader_graph.neighbours(i) for i in range(leader_graph.n)),
        tuple(follower_graph.neighbours(m) for m in range(follower_graph.n)),
        np.asarray(gamma, dtype=float))
