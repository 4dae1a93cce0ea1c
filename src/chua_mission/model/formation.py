"""Formation geometry: offsets, R_geom (eq:geom), route and reference (eq:reference)."""

from __future__ import annotations

import numpy as np


def ring_offsets(radius: float, angles_deg: np.ndarray | list[float]) -> np.ndarray:
    """Offsets radius (cos theta, sin theta) for angles in degrees, shape (k, 2), m."""
    th = np.deg2rad(np.asarray(angles_deg, dtype=float))
    return radius * np.stack([np.cos(th), np.sin(th)], axis=-1)


def r_geom(sigma: np.ndarray, rho: np.ndarray) -> float:
    """R_geom = max(max_i |sigma_i|, max_il |sigma_i + rho_l|), m (eq:geom)."""
    sigma = np.asarray(sigma, dtype=float)  # (N_L, 2)
    rho = np.asarray(rho, dtype=float)  # (n-1, 2)
    lead = np.linalg.norm(sigma, axis=-1).max()
    foll = np.linalg.norm(sigma[:, None, :] + rho[None, :, :], axis=-1).max() if rho.size else 0.0
    return float(max(lead, foll))


def route(goal: np.ndarray, D: float, bearing: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Deployment point and unit route direction for a route of length ``D`` m (eq:reference).

    p_s = goal + D (cos b, sin b) (the paper's p_s = D (cos b, sin b) with the goal at the
    origin), u = (goal - p_s) / D. ``bearing`` (rad) may be an array of shape (...,); returns
    ``(p_s, u)`` of shape (..., 2).
    """
    b = np.asarray(bearing, dtype=float)
    direction = np.stack([np.cos(b), np.sin(b)], axis=-1)
    p_s = np.asarray(goal, dtype=float) + D * direction
    return p_s, -direction


def reference(s: np.ndarray | float, p_s: np.ndarray, u: np.ndarray) -> np.ndarray:
    """r = p_s + u s, m (eq:reference). ``s`` (...,), ``p_s`` and ``u`` (..., 2) -> (..., 2)."""
    return np.asarray(p_s) + np.asarray(u) * np.asarray(s, dtype=float)[..., None]


def slots(sigma: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """Every agent's place in the formation, leaders first then cluster by cluster:
    sigma_i, then sigma_i + rho_l for each follower l of cluster i; (N_L (1 + n-1), 2), m."""
    sigma = np.asarray(sigma, dtype=float).reshape(-1, 2)
    rho = np.asarray(rho, dtype=float).reshape(-1, 2)
    foll = (sigma[:, None, :] + rho[None, :, :]).reshape(-1, 2)
    return np.concatenate([sigma, foll])


def shape_error(positions: np.ndarray, want: np.ndarray) -> np.ndarray:
    """The formation's shape error: every pairwise distance against the formation's own,
    rotation- and translation-free. positions (K, N, 2) m, want (N, 2) m -> (K, N (N-1) / 2),
    m (positive: the pair is farther apart than the formation says)."""
    P = np.asarray(positions, dtype=float)
    W = np.asarray(want, dtype=float)
    i, j = np.triu_indices(W.shape[0], k=1)
    d = np.linalg.norm(P[:, i] - P[:, j], axis=-1)
    return d - np.linalg.norm(W[i] - W[j], axis=-1)
