"""Can a fixed RK4 step integrate the mission's closed loops? (Stability region of classical RK4.)

The ideal simulation integrates the leader error dynamics (eq:leader_error,
d tilde p / dt = -M_L tilde p) and the follower error dynamics (eq:follower_stacked,
e'' = -K_F e - C_F e') with classical RK4 at the mission's step ``dt``. RK4 applied to
x' = lambda x multiplies x by R(lambda dt) each step, R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24;
the numerical solution decays as the true one does only if |R(lambda dt)| <= 1 for every
eigenvalue lambda of the linear dynamics. On the negative real axis that is
|lambda| dt <= 2.7853 (:data:`RK4_REAL_LIMIT`); off the axis the region is computed.
Gains beyond the bound (k_c = 1000 at dt = 5 ms) make the simulation blow up in numpy overflow;
the mission check refuses them first, naming the bound.

Public API::

    RK4_REAL_LIMIT                              # 2.7853..., |z| on the negative real axis
    rk4_factor(z) -> ndarray                    # |R(z)|, elementwise
    leader_eigenvalues(M_L) -> ndarray          # of -M_L, 1/s
    follower_eigenvalues(K_F, C_F) -> ndarray   # of [[0, I], [-K_F, -C_F]], 1/s
    max_stable_step(eigenvalues) -> float       # largest h with |R(lambda h)| <= 1 for all (s)
"""

from __future__ import annotations

import numpy as np

RK4_REAL_LIMIT = 2.785293563405282  # root of R(-x) = -1


def rk4_factor(z) -> np.ndarray:
    """|R(z)| of classical RK4 (the growth factor of one step on x' = lambda x, z = lambda h)."""
    z = np.asarray(z, dtype=complex)
    return np.abs(1 + z * (1 + z * (1 / 2 + z * (1 / 6 + z / 24))))


def leader_eigenvalues(M_L: np.ndarray) -> np.ndarray:
    """Eigenvalues of the leader error dynamics -M_L (M_L symmetric), 1/s."""
    return -np.linalg.eigvalsh(np.asarray(M_L, dtype=float)).astype(complex)


def follower_eigenvalues(K_F: np.ndarray, C_F: np.ndarray) -> np.ndarray:
    """Eigenvalues of the follower error dynamics [[0, I], [-K_F, -C_F]], 1/s."""
    K = np.atleast_2d(np.asarray(K_F, dtype=float))
    n = K.shape[0]
    if n == 0:
        return np.zeros(0, dtype=complex)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-K, -np.atleast_2d(C_F)]])
    return np.linalg.eigvals(A)


def max_stable_step(eigenvalues) -> float:
    """The largest step h (s) with |R(lambda h)| <= 1 for every eigenvalue (inf if all are 0).

    Along each ray z = lambda h the first h where |R| exceeds 1 is found on a grid of 4096
    points up to 3.5 / |lambda| (beyond RK4's region in every direction of the left half
    plane) and refined by bisection. Eigenvalues with a positive real part have no stable
    step (0 is returned)."""
    lam = np.asarray(eigenvalues, dtype=complex).ravel()
    lam = lam[np.abs(lam) > 0]
    if lam.size == 0:
        return float("inf")
    if np.any(lam.real > 1e-12 * np.abs(lam)):
        return 0.0
    best = float("inf")
    t = np.linspace(0.0, 3.5, 4097)[1:]  # |z| along the ray
    for u in np.unique(np.round(lam / np.abs(lam), 12)):
        bad = np.flatnonzero(rk4_factor(u * t) > 1 + 1e-12)
        if bad.size == 0:
            continue
        hi = t[bad[0]]
        lo = t[bad[0] - 1] if bad[0] > 0 else 0.0
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if rk4_factor(u * mid) <= 1 + 1e-12 else (lo, mid)
        scale = float(np.max(np.abs(lam[np.isclose(lam / np.abs(lam), u, atol=1e-9)])))
        best = min(best, lo / scale)
    return best
