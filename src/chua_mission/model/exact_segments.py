"""Exact solutions over a segment with held inputs, as the sampled-data closed loop
(``model/sampled.py``) integrates between switching instants: a first-order velocity loop
(:func:`first_order`), the identified loop with integral and position target
(:class:`LoopSegment`), the wind's deviation under the autopilot's rejection
(:class:`Deviation`), and the small matrix exponential they use (:func:`expm`, also the
check's sampled-data stability, ``check/stability.py``)."""

from __future__ import annotations

import math

import numpy as np


def first_order(x: np.ndarray, v: np.ndarray, lam: float, b: np.ndarray, T: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Exact solution over T of x' = v, v' = b - lam v with b held: (x(T), v(T))."""
    if lam <= 0.0:
        return x + v * T + 0.5 * b * T * T, v + b * T
    vt = b / lam
    e = math.exp(-lam * T)
    return x + vt * T + (v - vt) * (1.0 - e) / lam, vt + (v - vt) * e


def expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential of a small square matrix (scaling and squaring of a Taylor series);
    also the check's sampled-data stability (check/stability.py)."""
    M = np.asarray(M, dtype=float)
    norm = np.abs(M).sum(axis=1).max() if M.size else 0.0
    squarings = max(0, int(math.ceil(math.log2(norm))) + 1) if norm > 0.5 else 0
    X = M / (2.0**squarings)
    out = np.eye(M.shape[0])
    term = np.eye(M.shape[0])
    for k in range(1, 20):
        term = term @ X / k
        out = out + term
    for _ in range(squarings):
        out = out @ out
    return out


class LoopSegment:
    """Exact solution over a segment of length T of one axis behind the identified loop with
    a velocity integral and a position target:
    x' = v, v' = k (u_c - v) + k_i I - c v + f, I' = u_c - v, u_c = u + k_p (x_t - x),
    with u (velocity setpoint), x_t (position target, k_p the autopilot's position gain; 0:
    none) and f (other forcing) held: the matrix exponential of the augmented
    (x, v, I, u, x_t, f) system, one per segment length (cached)."""

    def __init__(self, k: float, ki: float, c: float, kp: float = 0.0) -> None:
        self.M = np.zeros((6, 6))
        self.M[0, 1] = 1.0
        self.M[1] = [-k * kp, -(k + c), ki, k, k * kp, 1.0]
        self.M[2] = [-kp, -1.0, 0.0, 1.0, kp, 0.0]
        self._E: dict[float, np.ndarray] = {}

    def __call__(self, x, v, integ, u, xt, f, T: float):
        E = self._E.get(T)
        if E is None:
            E = self._E[T] = expm(self.M * T)
        z = (x, v, integ, u, xt, f)
        return tuple(sum(E[r, j] * z[j] for j in range(6) if E[r, j] != 0.0)
                     for r in range(3))


class Deviation:
    """Exact solution over a segment of length T of the deviation (dp, dv, I) a held push f
    drives off the still-air path behind an acceleration-only axis with drag c and the
    autopilot's rejection (gains k, k_i, position gain K; module docstring):
    dp' = dv, dv' = -c dv + f - k (K dp + dv) - k_i I, I' = K dp + dv."""

    def __init__(self, c: float, k: float, ki: float, kp: float) -> None:
        self.M = np.zeros((4, 4))
        self.M[0, 1] = 1.0
        self.M[1] = [-k * kp, -(c + k), -ki, 1.0]
        self.M[2] = [kp, 1.0, 0.0, 0.0]
        self.k, self.ki, self.kp = k, ki, kp
        self._E: dict[float, np.ndarray] = {}

    def feedback(self, dp, dv, integ):
        """What the autopilot adds now, m/s^2."""
        return -self.k * (self.kp * dp + dv) - self.ki * integ

    def __call__(self, dp, dv, integ, f, T: float):
        E = self._E.get(T)
        if E is None:
            E = self._E[T] = expm(self.M * T)
        z = (dp, dv, integ, f)
        return tuple(sum(E[r, j] * z[j] for j in range(4) if E[r, j] != 0.0)
                     for r in range(3))
