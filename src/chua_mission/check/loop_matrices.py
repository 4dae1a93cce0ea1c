"""The one-period matrices of a sampled-data loop: zero-order hold at the setpoint rate plus
latency (:func:`closed_loop_matrix`; with the laws fed predicted states,
:func:`predicted_loop_matrix`), their spectral radius, and the graph-mode decoupling
(:func:`graph_basis`, :func:`mode_blocks`, :func:`graph_modes`). The loops themselves and the
analysis are ``check/stability.py``.

A flight computes each command from states sampled every ``h = 1/rate`` seconds, holds it for
one period (zero-order hold) and the vehicle applies it ``tau`` seconds after the sample
(latency). For a plant ``xdot = A x + B a`` with the state
feedback ``a_k = -F x_k`` computed at ``t_k = k h`` and applied on ``[t_k + tau, t_{k+1} + tau)``,
write ``tau = d h + tau'`` with ``d = floor(tau / h)`` and ``0 <= tau' < h``. Over one period the
input is ``a_{k-d-1}`` on ``[t_k, t_k + tau')`` and ``a_{k-d}`` on ``[t_k + tau', t_{k+1})``, so

    x_{k+1} = Phi x_k + Gamma_1 a_{k-d-1} + Gamma_0 a_{k-d},
    Phi = e^{A h},  Gamma_0 = G(h - tau'),  Gamma_1 = e^{A (h - tau')} G(tau'),
    G(T) = int_0^T e^{A s} ds B.

The past inputs ``a_{k-1}, ..., a_{k-d-1}`` are the extra delay states; the loop is stable iff
the spectral radius of the augmented matrix is below one.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from chua_mission.model.exact_segments import expm
from chua_mission.model.lookahead import head_segments, segments

Array = NDArray[np.float64]


def _phi_gamma(A: Array, B: Array, T: float) -> tuple[Array, Array]:
    """``(e^{A T}, int_0^T e^{A s} ds B)`` from one exponential of ``[[A, B], [0, 0]] T``."""
    nx, m = B.shape
    M = np.zeros((nx + m, nx + m))
    M[:nx, :nx] = A * T
    M[:nx, nx:] = B * T
    E = expm(M)
    return E[:nx, :nx], E[:nx, nx:]


def _held_period(A: Array, B: Array, h: float, tau: float
                 ) -> tuple[int, Array, Array, Array]:
    """``(d, Phi, Gamma_0, Gamma_1)`` of one period of the plant behind the delay ``tau``
    (module docstring)."""
    d = int(math.floor(tau / h + 1e-12))
    tau_r = max(0.0, tau - d * h)
    Phi, _ = _phi_gamma(A, B, h)
    E_rest, G0 = _phi_gamma(A, B, h - tau_r)
    _, G_tau = _phi_gamma(A, B, tau_r)
    return d, Phi, G0, E_rest @ G_tau


def closed_loop_matrix(A: Array, B: Array, F: Array, h: float, tau: float) -> Array:
    """Augmented one-period matrix of ``xdot = A x + B a``, ``a_k = -F x_k`` held, delayed ``tau``.

    State ``col(x_k, a_{k-1}, ..., a_{k-d-1})`` with ``d = floor(tau / h)`` (module docstring).
    ``h`` and ``tau`` in seconds.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.atleast_2d(np.asarray(B, dtype=float))
    F = np.atleast_2d(np.asarray(F, dtype=float))
    nx, m = B.shape
    if h <= 0 or tau < 0:
        raise ValueError(f"need h > 0 and tau >= 0, got h={h}, tau={tau}")
    d, Phi, G0, G1 = _held_period(A, B, h, tau)
    nz = nx + m * (d + 1)
    Z = np.zeros((nz, nz))

    def a_block(j: int) -> slice:  # a_{k-j} sits in block j (1..d+1) of the past-input states
        return slice(nx + m * (j - 1), nx + m * j)

    Z[:nx, :nx] = Phi
    # Gamma_0 a_{k-d}: a_k = -F x_k when d = 0, otherwise a stored past input
    if d == 0:
        Z[:nx, :nx] -= G0 @ F
    else:
        Z[:nx, a_block(d)] += G0
    Z[:nx, a_block(d + 1)] += G1
    # shift register: new a_{k} (block 1) = -F x_k, new a_{k-j} = old a_{k-j+1}
    Z[a_block(1), :nx] = -F
    for j in range(2, d + 2):
        Z[a_block(j), a_block(j - 1)] = np.eye(m)
    return Z


@dataclass(frozen=True)
class Predicted:
    """The laws fed the states predicted over the delay (:mod:`chua_mission.model.lookahead`).

    The law ``l = -gain F_y y^`` acts on ``y^``, the prediction over the loop's latency of the
    measured coordinates ``y = C x`` (positions, then velocities) from the setpoints already
    sent, ``w = S x + R l`` (e.g. a velocity one period ahead, ``v_sp = edot + h l``, beside
    the acceleration ``l``), by the predictor's model ``y' = A_m y + B_m w``.
    ``model_of(rate_hz)`` gives ``(A_m, B_m)``, ``io_of(rate_hz)`` ``(S, R)``.
    ``extra_delay_s``: how much longer the plant's delay is than the predictor's horizon
    (model mismatch; may be negative). ``carried_of(rate_hz)`` (None: none): the setpoints
    also carry the prediction itself, ``w = S x + S^ y^ + R l`` (a follower's velocity one
    period ahead from its predicted velocity, the drag at it; flight/control/setpoints.py); the
    predictor then runs on the laws' outputs ``l``, ``y' = A_m y + B_m l``, as the flight's
    does (:func:`chua_mission.model.lookahead.axis_model`, ``compensated``). A model with more
    states than ``y`` (with ``carried_of`` only: the followers' tilt lag, their acceleration)
    keeps the rest as the predictor's own estimate, carried from sample to sample by the model
    over the first period (:func:`chua_mission.model.lookahead.head_segments`), as the
    flight's :class:`~chua_mission.model.lookahead.Lookahead` carries it.
    """

    C: Array
    F_y: Array
    model_of: Callable[[float], tuple[Array, Array]]
    io_of: Callable[[float], tuple[Array, Array]]
    extra_delay_s: float = 0.0
    carried_of: Callable[[float], Array] | None = None


def _propagate(A_m: Array, B_m: Array, segs: list[tuple[float, int]], J: int
               ) -> tuple[Array, list[Array]]:
    """``(P, [Q_0, ..., Q_J])``: the model's state after the held inputs ``segs``, ``P y_k +
    sum_j Q_j w_{k-j}`` (j = 0: the input computed on the sample)."""
    P = np.eye(A_m.shape[0])
    Q = [np.zeros(B_m.shape) for _ in range(J + 1)]
    for length, j in segs:
        E, G = _phi_gamma(A_m, B_m, length)
        P = E @ P
        Q = [E @ q for q in Q]
        Q[j] = Q[j] + G
    return P, Q


def predictor_matrices(A_m: Array, B_m: Array, horizon_s: float, h: float
                       ) -> tuple[Array, list[Array]]:
    """``y^ = P y_k + sum_j Q_j w_{k-j}``: the prediction over ``horizon_s`` of
    :func:`chua_mission.model.lookahead.predict` as matrices (``Q_j`` for j = 1..J)."""
    segs = segments(horizon_s, h)
    P, Q = _propagate(A_m, B_m, segs, max((j for _, j in segs), default=0))
    return P, Q[1:]


def predicted_loop_matrix(A: Array, B: Array, pr: Predicted, rate_hz: float,
                          latency_s: float, gain: float = 1.0) -> Array:
    """One-period matrix of the loop ``xdot = A x + B w`` whose law acts on predicted states
    (:class:`Predicted`): state ``col(x_k, w_{k-1}, ..., w_{k-D})`` with ``D`` the longer of
    the plant's ``d + 1`` (delay ``latency_s + pr.extra_delay_s``, ``d`` as in
    :func:`closed_loop_matrix`) and the predictor's ``J`` (horizon ``latency_s``); with
    ``pr.carried_of`` also ``l_{k-1}, ..., l_{k-J}``, the predictor's inputs."""
    h = 1.0 / rate_hz
    tau = latency_s + pr.extra_delay_s
    if h <= 0 or tau < 0 or latency_s < 0:
        raise ValueError(f"need h > 0 and delays >= 0, got h={h}, tau={tau}")
    A_m, B_m = pr.model_of(rate_hz)
    ny, ne = pr.C.shape[0], A_m.shape[0] - pr.C.shape[0]  # ne: the predictor's own states
    if ne and pr.carried_of is None:
        raise ValueError("a predictor model with states of its own needs carried_of")
    P, Q = predictor_matrices(A_m, B_m, latency_s, h)
    (S, R), F = pr.io_of(rate_hz), gain * np.asarray(pr.F_y, dtype=float)
    nx, m = B.shape
    d, Phi, G0, G1 = _held_period(A, B, h, tau)
    on_law = pr.carried_of is not None
    D = max(d + 1, 1 if on_law else len(Q))
    nl = F.shape[0]
    J = len(Q) if on_law else 0
    nz = nx + m * D + nl * J + ne
    Z, own = np.zeros((nz, nz)), slice(nz - ne, nz)  # own: the predictor's own states

    def w_block(j: int) -> slice:  # w_{k-j}, j = 1..D
        return slice(nx + m * (j - 1), nx + m * j)

    def l_block(j: int) -> slice:  # l_{k-j}, j = 1..J (on_law)
        return slice(nx + m * D + nl * (j - 1), nx + m * D + nl * j)

    # y^_k = P C x_k + sum_j Q_j (w or l)_{k-j}; l_k = -F y^_k; w_k = S x_k (+ S^ y^_k)
    # + R l_k, as rows over z
    Y = np.zeros((P.shape[0], nz))
    Y[:, :nx] = P[:, :ny] @ pr.C
    Y[:, own] = P[:, ny:]
    for j, q in enumerate(Q, start=1):
        Y[:, l_block(j) if on_law else w_block(j)] = q
    Y = Y[:ny]
    L = -F @ Y
    W = R @ L
    W[:, :nx] += S
    if on_law:
        W += pr.carried_of(rate_hz) @ Y
        Z[l_block(1)] = L
        for j in range(2, J + 1):
            Z[l_block(j), l_block(j - 1)] = np.eye(nl)
    if ne:
        Z[own] = _estimate_rows(pr.C, A_m, B_m, latency_s, h, L, nx + m * D)
    Z[:nx, :nx] = Phi
    if d == 0:
        Z[:nx] += G0 @ W
    else:
        Z[:nx, w_block(d)] += G0
    Z[:nx, w_block(d + 1)] += G1
    Z[w_block(1)] = W
    for j in range(2, D + 1):
        Z[w_block(j), w_block(j - 1)] = np.eye(m)
    return Z


def _estimate_rows(C: Array, A_m: Array, B_m: Array, latency_s: float, h: float, L: Array,
                   l_start: int) -> Array:
    """The predictor's own states at the next sample as rows over the loop's state: its model
    over the first period of the prediction (``head_segments``) from those at this sample,
    driven by the laws' outputs that act in it (``l_{k-j}`` from column ``l_start`` on, this
    period's ``l_k = L``)."""
    ny, ne = C.shape[0], A_m.shape[0] - C.shape[0]
    segs = segments(latency_s, h)
    J = max((j for _, j in segs), default=0)
    P1, Q1 = _propagate(A_m, B_m, head_segments(segs, h), J)
    rows = Q1[0][ny:] @ L
    rows[:, :C.shape[1]] += P1[ny:, :ny] @ C
    rows[:, rows.shape[1] - ne:] += P1[ny:, ny:]
    nl = B_m.shape[1]
    for j in range(1, J + 1):
        rows[:, l_start + nl * (j - 1):l_start + nl * j] += Q1[j][ny:]
    return rows


def spectral_radius(Z: Array) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(Z)))) if Z.size else 0.0


def graph_basis(*mats: Array) -> Array | None:
    """An orthonormal basis diagonalising every one of the symmetric ``mats`` (n, n) at once,
    from the eigenvectors of a generic combination of them, if they are symmetric and commute
    (else None; :func:`graph_modes` verifies the basis on every use)."""
    mats = [np.asarray(m, dtype=float) for m in mats]
    if any(not np.allclose(m, m.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(m).max()))
           for m in mats):
        return None
    weights = (1.0, math.sqrt(2.0), math.sqrt(3.0), math.pi)  # generic: no accidental ties
    combo = sum(w * m for w, m in zip(weights, mats, strict=False))
    return np.linalg.eigh(combo)[1]


def mode_blocks(Q: Array, X: Array) -> Array | None:
    """``(n, r, c)``: entry (r, c) of mode j is the j-th diagonal element of block (r, c) of
    ``Q^T X Q`` (X made of (n, n) blocks); None unless X is and every block is diagonal in
    ``Q`` to 1e-9 of the largest."""
    n = Q.shape[0]
    if X.shape[0] % n or X.shape[1] % n:
        return None
    r, c = X.shape[0] // n, X.shape[1] // n
    blocks = X.reshape(r, n, c, n).transpose(0, 2, 1, 3)  # (r, c, n, n)
    D = Q.T @ blocks @ Q
    diag = np.diagonal(D, axis1=2, axis2=3)  # (r, c, n)
    off = D - diag[..., None] * np.eye(n)
    if np.abs(off).max(initial=0.0) > 1e-9 * max(1.0, np.abs(D).max(initial=0.0)):
        return None
    return np.moveaxis(diag, -1, 0)


def graph_modes(Q: Array, A: Array, B: Array, F: Array) -> list[tuple[Array, Array, Array]] | None:
    """Per graph mode j, (A_j, B_j, F_j) (:func:`mode_blocks` of each); None unless each
    decouples."""
    out = [mode_blocks(Q, X) for X in (A, B, F)]
    if any(o is None for o in out):
        return None
    return list(zip(*out, strict=True))
