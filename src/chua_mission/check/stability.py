"""Sampled-data stability of the closed loops: zero-order hold at the setpoint rate plus latency.

The paper's analysis (eq:leader_error, eq:follower_state) is in continuous time with exact,
delay-free information (Assumption 1). A flight computes each command from states sampled every
``h = 1/rate`` seconds, holds it for one period (zero-order hold) and the vehicle applies it
``tau`` seconds after the sample (latency); the loop is stable iff the spectral radius of its
one-period matrix is below one (the matrices: ``check/loop_matrices.py``).

The two loops of the cascade (Section IV): the leader error (eq:leader_error) with a kinematic
plant ``A = 0, B = I, F = M_L``; the follower error (eq:follower_state) with a double-integrator
plant on ``(e, edot)``, ``F = [K_F  C_F]``. The planar Kronecker factor ``I_2`` decouples the
axes, so the matrices here are the scalar-graph ones (``N_L x N_L`` and ``(n-1) x (n-1)``). The
leader velocity enters the follower loop as an input only, so the cascade is stable iff both
loops are.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from chua_mission.check.loop_matrices import (
    Array,
    Predicted,
    closed_loop_matrix,
    graph_basis,
    graph_modes,
    mode_blocks,
    predicted_loop_matrix,
    spectral_radius,
)
from chua_mission.model.lookahead import axis_model, drag_feedforward

GAIN_MARGIN = 2.0  # the loop must stay stable with every gain doubled (6 dB), see stability_margin
DECOUPLE_MODES = True  # per graph mode where the basis allows (module docstring); False: the
# full matrices always (benchmarks/bench_check.py measures both, tests compare them)
FULL_UP_TO = 96  # one-period matrices up to this size are solved whole (faster than n small)


@dataclass(frozen=True)
class Loop:
    """A state-feedback loop ``xdot = A x + B a``, ``a = -F x`` (one planar axis)."""

    name: str
    A: Array
    B: Array
    F: Array
    # F as a function of (rate_hz, gain) where it depends on the period (velocity setpoints one
    # period ahead); None: gain * F
    F_of: Callable[[float, float], Array] | None = None
    # the velocity loop's integral states within x (None: no integral)
    integral: slice | None = None
    # the laws fed states predicted over the delay (None: the sampled states, the paper's)
    predicted: Predicted | None = None
    # an orthonormal basis (n, n) of the graph's eigenvectors, n the size of every block of
    # A, B and F (None: no decoupling); see the module docstring. With a predictor the loop
    # matrix is built whole and then projected on the basis (:func:`mode_blocks`)
    basis: Array | None = None

    def feedback(self, rate_hz: float, gain: float = 1.0) -> Array:
        return gain * self.F if self.F_of is None else self.F_of(rate_hz, gain)

    def mode_matrices(self, rate_hz: float, latency_s: float, gain: float = 1.0
                      ) -> list[Array] | None:
        """The one-period matrix of each graph mode (its eigenvalues together are the loop's),
        or None where the basis does not diagonalise every block of A, B and F."""
        if self.basis is None or not DECOUPLE_MODES:
            return None
        if self.predicted is not None:
            Z = self.matrix(rate_hz, latency_s, gain)
            return None if Z.shape[0] <= FULL_UP_TO else mode_blocks(self.basis, Z)
        h = 1.0 / rate_hz
        d = int(math.floor(latency_s / h + 1e-12))
        if self.A.shape[0] + self.B.shape[1] * (d + 1) <= FULL_UP_TO:
            return None  # small enough: one eigenvalue problem beats n small ones
        modes = graph_modes(self.basis, self.A, self.B, self.feedback(rate_hz, gain))
        if modes is None:
            return None
        return [closed_loop_matrix(a, b, f, 1.0 / rate_hz, latency_s) for a, b, f in modes]

    def matrix(self, rate_hz: float, latency_s: float, gain: float = 1.0) -> Array:
        """The sampled loop's one-period matrix (:func:`closed_loop_matrix`, or with the
        predictor :func:`predicted_loop_matrix`), gains scaled."""
        if self.predicted is not None:
            return predicted_loop_matrix(self.A, self.B, self.predicted, rate_hz, latency_s,
                                         gain)
        return closed_loop_matrix(self.A, self.B, self.feedback(rate_hz, gain), 1.0 / rate_hz,
                                  latency_s)

    def radius(self, rate_hz: float, latency_s: float, gain: float = 1.0) -> float:
        """Spectral radius of the sampled loop at ``rate_hz`` with ``latency_s``, gains scaled."""
        mats = self.mode_matrices(rate_hz, latency_s, gain)
        if mats is not None:
            return float(np.max(np.abs(np.linalg.eigvals(np.stack(mats)))))
        return spectral_radius(self.matrix(rate_hz, latency_s, gain))

    def gain_radius(self, rate_hz: float, latency_s: float, gain: float = 1.0) -> float:
        """The spectral radius without the velocity integral's slow drift: a follower flown as
        velocity one period ahead feeds the autopilot's integral only ``h a``, so the integral
        keeps a mode that decays at ~ki h whatever the formation gains are (0.008 1/s for
        px4-sih at 50 Hz). What a change of gains can move is the rest. Modes whose plant part
        lies over 90 % on the integral states and with |z| > 0.99 are left out."""
        if self.integral is None:
            return self.radius(rate_hz, latency_s, gain)
        mats = self.mode_matrices(rate_hz, latency_s, gain)
        nx, integral = self.A.shape[0], self.integral
        if mats is None:
            w, v = np.linalg.eig(self.matrix(rate_hz, latency_s, gain))
            w, v = w[None], v[None]
        else:  # in a mode, state block b is index b (the basis is orthonormal)
            w, v = np.linalg.eig(np.stack(mats))
            n = self.basis.shape[0]
            nx, integral = nx // n, slice(integral.start // n, integral.stop // n)
        plant = np.abs(v[:, :nx, :]) ** 2  # (modes, plant states, eigenvectors)
        share = plant[:, integral, :].sum(axis=1) / np.maximum(plant.sum(axis=1), 1e-300)
        z = np.abs(w)
        keep = z[~((z > 0.99) & (share > 0.9))]
        return float(keep.max()) if keep.size else 0.0

    def continuous_abscissa(self) -> float:
        """Largest real part of the ideal continuous closed-loop eigenvalues (1/s, < 0)."""
        F = self.feedback(math.inf)
        return float(np.max(np.linalg.eigvals(self.A - self.B @ F).real))


def _axis_matrices(g: float, lam: float, n: int, lag_s: float = 0.0) -> tuple[Array, Array]:
    """``(A_m, B_m)`` of n agents' ``x' = v, v' = g l - lam v`` on ``y = (x, v)``; with
    ``lag_s``, ``v' = a - lam v, a' = (g l - a) / lag_s`` on ``(x, v, a)``."""
    eye, zero = np.eye(n), np.zeros((n, n))
    if lag_s > 0.0:
        return (np.block([[zero, eye, zero], [zero, -lam * eye, eye],
                          [zero, zero, -eye / lag_s]]), np.vstack([zero, zero, g / lag_s * eye]))
    return np.block([[zero, eye], [zero, -lam * eye]]), np.vstack([zero, g * eye])


def _with_predictor(loop: Loop, n: int, F_y: Array, model_of: Callable[[float], tuple[Array,
                    Array]], io_of: Callable[[float], tuple[Array, Array]] | None = None,
                    extra_delay_s: float = 0.0,
                    carried_of: Callable[[float], Array] | None = None) -> Loop:
    """``loop`` with its law fed the predicted ``(positions, velocities)``, the first ``2 n``
    (kinematic: ``n``) coordinates of its state (``carried_of``: :class:`Predicted`)."""
    nx, m = loop.B.shape
    ny = F_y.shape[1]
    C = np.eye(ny, nx)
    io = io_of or (lambda _rate: (np.zeros((m, nx)), np.eye(m)))
    return dataclasses.replace(loop, predicted=Predicted(C, F_y, model_of, io, extra_delay_s,
                                                         carried_of))


def _predictor_model(plant: Any, predictor: Any) -> Any:
    """The model the predictor uses: the plant's own (``True``) or the given one."""
    return plant if predictor is True else predictor



def leader_loop(M_L: Array, k: float | None = None, c: float = 0.0, ki: float = 0.0,
                kp: float | None = None, predictor: Any = None,
                extra_delay_s: float = 0.0, lag_s: float = 0.0) -> Loop:
    """:func:`leader_loop_plain`, and with ``predictor`` (``True``: the plant's own loop;
    a :class:`~chua_mission.model.response.ResponseModel`: that model, the plant then being
    ``k, c, ki``; None: off) the laws fed the states predicted over the latency by
    :mod:`chua_mission.model.lookahead`, the plant's delay ``extra_delay_s`` longer."""
    loop = leader_loop_plain(M_L, k, c, ki, kp, lag_s)
    if predictor is None or predictor is False:
        return loop
    M_L = np.asarray(M_L, dtype=float)
    n = M_L.shape[0]
    if k is None:  # kinematic leaders: the prediction integrates the commands
        return _with_predictor(loop, n, M_L, lambda _r: (np.zeros((n, n)), np.eye(n)),
                               extra_delay_s=extra_delay_s)
    if predictor is True:
        from chua_mission.model.response import ResponseModel
        predictor = ResponseModel(velocity_loop_gain=k, drag_per_s=c,
                                  velocity_loop_integral_gain=ki)
    g, lam, _ = axis_model(predictor, True, 0.02, reaches_command=bool(ki) or kp is not None)
    return _with_predictor(loop, n, np.hstack([M_L, np.zeros((n, n))]),
                           lambda _r: _axis_matrices(g, lam, n), extra_delay_s=extra_delay_s)


def leader_loop_plain(M_L: Array, k: float | None = None, c: float = 0.0, ki: float = 0.0,
                      kp: float | None = None, lag_s: float = 0.0) -> Loop:
    """eq:leader_error sampled, one axis. Kinematic leaders (``k`` None): ``A = 0, B = I,
    F = M_L``. Behind an identified first-order velocity loop of bandwidth ``k`` (1/s) with
    drag ``c`` (1/s) (:mod:`chua_mission.model.response`): the state is ``(p~, v~)`` with
    ``v~' = k (u - v~) - c v~`` and ``u = -M_L p~`` (the feedforward u sdot is an input, not
    part of the loop). With a velocity integral ``ki`` (1/s^2) the state is ``(p~, v~, I)``,
    ``v~' = k (u - v~) + ki I - c v~``, ``I' = u - v~``. With tracking setpoints closed by
    the autopilot's position gain ``kp`` (1/s) the virtual target x~ integrates the command,
    ``x~' = u`` (exact for the held command; the runner's target runs one period ahead and
    is clamped, neither modelled here), and the loop's velocity command is
    ``u + kp (x~ - p~)``: state ``(p~, v~, I, x~)``. ``lag_s``: the acceleration lags the
    loop's by a first order (:func:`_lagged`)."""
    M_L = np.asarray(M_L, dtype=float)
    n = M_L.shape[0]
    loop = _leader_loop(M_L, n, k, c, ki, kp)
    if k is not None:  # kinematic leaders have no loop to lag
        loop = _lagged(loop, n, c, lag_s)
    return dataclasses.replace(loop, basis=graph_basis(M_L))


def _leader_loop(M_L: Array, n: int, k: float | None, c: float, ki: float,
                 kp: float | None) -> Loop:
    if k is None:
        return Loop("leader", np.zeros((n, n)), np.eye(n), M_L)
    eye, zero = np.eye(n), np.zeros((n, n))
    if kp is not None and ki:
        A = np.block([[zero, eye, zero, zero],
                      [-k * kp * eye, -(k + c) * eye, ki * eye, k * kp * eye],
                      [-kp * eye, -eye, zero, kp * eye],
                      [zero, zero, zero, zero]])
        return Loop("leader", A, np.vstack([zero, k * eye, eye, eye]),
                    np.hstack([M_L, zero, zero, zero]))
    if kp is not None:  # no integral: state (p~, v~, x~)
        A = np.block([[zero, eye, zero], [-k * kp * eye, -(k + c) * eye, k * kp * eye],
                      [zero, zero, zero]])
        return Loop("leader", A, np.vstack([zero, k * eye, eye]),
                    np.hstack([M_L, zero, zero]))
    if ki:
        A = np.block([[zero, eye, zero], [zero, -(k + c) * eye, ki * eye],
                      [zero, -eye, zero]])
        return Loop("leader", A, np.vstack([zero, k * eye, eye]),
                    np.hstack([M_L, zero, zero]))
    A = np.block([[zero, eye], [zero, -(k + c) * eye]])
    B = np.vstack([zero, k * eye])
    return Loop("leader", A, B, np.hstack([M_L, zero]))


def follower_loop(K_F: Array, C_F: Array, response: Any = None,
                  velocity_ff_period: float | None = None, predictor: Any = None,
                  extra_delay_s: float = 0.0, compensated: bool = False) -> Loop:
    """:func:`follower_loop_plain`, and with ``predictor`` (``True``: the plant's own model
    ``response``; a :class:`~chua_mission.model.response.ResponseModel`: that one; None: off)
    the laws fed the states predicted over the latency (:mod:`chua_mission.model.lookahead`),
    the plant's delay ``extra_delay_s`` longer than the predictor's horizon. ``compensated``
    (with a predictor and an identified plant): the setpoints carry the predicted velocity
    ``v^`` as a flight with delay compensation sends them (control/setpoints.py): ``v_sp = v^ +
    h a``, the acceleration ``a + d v^`` with the predictor model's drag
    (:func:`~chua_mission.model.lookahead.drag_feedforward` d; the leader's share of it
    cancels the leader's drag, an input the error coordinates drop), and the predictor is the
    flight's (:func:`~chua_mission.model.lookahead.axis_model`)."""
    loop = follower_loop_plain(K_F, C_F, response, velocity_ff_period)
    if predictor is None or predictor is False:
        return loop
    K_F = np.asarray(K_F, dtype=float)
    n = K_F.shape[0]
    model = _predictor_model(response, predictor)
    vff = velocity_ff_period is not None and response is not None
    nx, m = loop.B.shape
    F_y = np.hstack([K_F, np.asarray(C_F, dtype=float)])
    if compensated and response is not None:
        d = drag_feedforward(model, vff)

        def law_model(rate_hz: float) -> tuple[Array, Array]:
            g, lam, _ = axis_model(model, False, 1.0 / rate_hz, vff, compensated=True)
            return _axis_matrices(g, lam, n, model.acceleration_lag_s)

        def law_io(rate_hz: float) -> tuple[Array, Array]:
            R = np.vstack([np.eye(n) / rate_hz, np.eye(n)]) if vff else np.eye(n)
            return np.zeros((m, nx)), R

        def carried_of(_rate_hz: float) -> Array:
            S_hat = np.zeros((m, 2 * n))
            if vff:
                S_hat[:n, n:] = np.eye(n)  # v_sp = v^ + h l
            S_hat[m - n:, n:] = d * np.eye(n)  # a = l + d v^
            return S_hat

        return _with_predictor(loop, n, F_y, law_model, law_io, extra_delay_s, carried_of)

    def model_of(rate_hz: float) -> tuple[Array, Array]:
        if not vff:
            g, lam, _ = axis_model(model, False, 1.0 / rate_hz)
            return _axis_matrices(g, lam, n)
        # on (v_sp, a): v' = k (v_sp - v) + g_ff a - c v (the loop, the integral left out)
        k, c = model.velocity_loop_gain, model.drag_per_s
        A_m, _ = _axis_matrices(0.0, k + c, n)
        zero = np.zeros((n, n))
        return A_m, np.block([[zero, zero], [k * np.eye(n), model.acceleration_ff_gain
                                             * np.eye(n)]])

    io_of = None
    if vff:
        def io_of(rate_hz: float) -> tuple[Array, Array]:
            S = np.zeros((m, nx))
            S[:n, n:2 * n] = np.eye(n)  # v_sp = edot + h l
            return S, np.vstack([np.eye(n) / rate_hz, np.eye(n)])
    return _with_predictor(loop, n, F_y, model_of, io_of, extra_delay_s)


def follower_loop_plain(K_F: Array, C_F: Array, response: Any = None,
                        velocity_ff_period: float | None = None) -> Loop:
    """eq:follower_state sampled, one axis, ``a = -K_F e - C_F edot``.

    ``response`` None: ideal double-integrator followers. Otherwise a
    :class:`~chua_mission.model.response.ResponseModel` and how the command is flown:

    * ``velocity_ff_period`` None, acceleration-only setpoints:
      ``edot' = g_acc a - c_acc edot`` (drag c_acc, acceleration gain g_acc);
    * ``velocity_ff_period`` h: velocity setpoint one period ahead, ``v_sp = edot + h a``, with
      ``a`` as feedforward (what the runner sends when the profile says
      acceleration_as_velocity_feedforward): ``edot' = k (v_sp - edot) + g_ff a - c edot``.

    The leader's motion enters as an input only (the error coordinates drop it).
    """
    K_F = np.asarray(K_F, dtype=float)
    C_F = np.asarray(C_F, dtype=float)
    loop = _follower_loop(K_F, C_F, response, velocity_ff_period)
    return dataclasses.replace(loop, basis=graph_basis(K_F, C_F))


def _follower_loop(K_F: Array, C_F: Array, response: Any,
                   velocity_ff_period: float | None) -> Loop:
    n = K_F.shape[0]
    eye, zero = np.eye(n), np.zeros((n, n))
    F_a = np.hstack([K_F, C_F])
    if response is None:
        A = np.block([[zero, eye], [zero, zero]])
        return Loop("follower", A, np.vstack([zero, eye]), F_a)
    k, c, lag = response.velocity_loop_gain, response.drag_per_s, response.acceleration_lag_s
    if velocity_ff_period is None:
        A = np.block([[zero, eye], [zero, -response.acc_drag * eye]])
        return _lagged(Loop("follower", A, np.vstack([zero, response.acceleration_gain * eye]),
                            F_a), n, response.acc_drag, lag)
    ki, gff = response.velocity_loop_integral_gain, response.acceleration_ff_gain
    if ki:  # the velocity integral: state (e, edot, I), I' = v_sp - edot
        A = np.block([[zero, eye, zero], [zero, -(k + c) * eye, ki * eye],
                      [zero, -eye, zero]])
        B = np.block([[zero, zero], [k * eye, gff * eye], [eye, zero]])  # (v_sp, a)
        F_a = np.hstack([K_F, C_F, zero])
        pass_v = np.hstack([zero, eye, zero])
    else:
        A = np.block([[zero, eye], [zero, -(k + c) * eye]])
        B = np.block([[zero, zero], [k * eye, gff * eye]])  # (v_sp, a)
        pass_v = np.hstack([zero, eye])

    def F_of(rate_hz: float, gain: float) -> Array:
        h = 1.0 / rate_hz  # v_sp = edot + h a = -(h F_a - [0 I]) x
        return np.vstack([gain * h * F_a - pass_v, gain * F_a])

    return _lagged(Loop("follower", A, B, F_of(1.0 / velocity_ff_period, 1.0), F_of,
                        slice(2 * n, 3 * n) if ki else None), n, c, lag)


def _lagged(loop: Loop, n: int, c: float, lag_s: float) -> Loop:
    """``loop`` with the vehicle's acceleration lagging the loop's output by a first order of
    ``lag_s`` (the tilt; :class:`~chua_mission.model.response.ResponseModel`
    ``acceleration_lag_s``; 0: ``loop`` itself): its velocity rows (block 1 of n) ``v' = o - c
    v`` become ``v' = a - c v``, ``a' = (o - a) / lag_s``, a appended to the state."""
    if lag_s <= 0.0:
        return loop
    nx, m = loop.B.shape
    eye, rows = np.eye(n), slice(n, 2 * n)
    out_A = loop.A[rows].copy()
    out_A[:, rows] += c * eye  # o: the velocity rows without the drag
    A = np.zeros((nx + n, nx + n))
    A[:nx, :nx] = loop.A
    A[rows, :nx] = 0.0
    A[rows, rows] = -c * eye
    A[rows, nx:] = eye
    A[nx:, :nx] = out_A / lag_s
    A[nx:, nx:] = -eye / lag_s
    B = np.vstack([loop.B, loop.B[rows] / lag_s])
    B[rows] = 0.0

    def pad(F: Array) -> Array:
        return np.hstack([F, np.zeros((F.shape[0], n))])

    F_of = loop.F_of
    return dataclasses.replace(loop, A=A, B=B, F=pad(loop.F), F_of=None if F_of is None else
                               (lambda rate_hz, gain: pad(F_of(rate_hz, gain))))


def lowest_stable_rate(loop: Loop, latency_s: float, gain: float = 1.0,
                       f_lo: float = 0.2, f_hi: float = 400.0, points: int = 28,
                       rtol: float = 5e-3) -> float:
    """Lowest setpoint rate (Hz) from which up to ``f_hi`` the sampled loop is stable.

    Scans a geometric grid downward from ``f_hi`` (the radius is not monotone in the rate
    because the number of delay samples jumps) and refines the crossing by bisection. Returns
    ``inf`` when the loop is unstable at ``f_hi`` (then the latency alone destabilises it:
    as ``h -> 0`` the loop tends to ``xdot = A x - B F x(t - tau)``), and ``f_lo`` when stable
    on the whole grid.
    """
    grid = np.geomspace(f_hi, f_lo, points)

    def stable(f: float) -> bool:
        return loop.radius(f, latency_s, gain) < 1.0

    if not stable(grid[0]):
        return math.inf
    prev = grid[0]
    for f in grid[1:]:
        if not stable(f):
            lo, hi = f, prev  # unstable at lo, stable at hi
            while hi - lo > rtol * hi:
                mid = math.sqrt(lo * hi)
                if stable(mid):
                    hi = mid
                else:
                    lo = mid
            return hi
        prev = f
    return float(f_lo)


@dataclass(frozen=True)
class StabilityResult:
    """Sampled-data stability of one loop at one rate and latency."""

    loop: str
    rate_hz: float
    latency_s: float
    radius: float  # spectral radius at the nominal gains (< 1: stable)
    radius_margin: float  # spectral radius with the gains scaled by GAIN_MARGIN
    f_stable_hz: float  # lowest stable setpoint rate at this latency
    f_margin_hz: float  # lowest rate stable with the gain margin (inf: latency forbids it)
    continuous_abscissa: float  # 1/s, max Re of the ideal closed-loop eigenvalues

    @property
    def stable(self) -> bool:
        return self.radius < 1.0

    @property
    def has_margin(self) -> bool:
        return self.radius_margin < 1.0


def analyse(loop: Loop, rate_hz: float, latency_s: float,
            gain_margin: float = GAIN_MARGIN) -> StabilityResult:
    """Spectral radii and lowest rates of ``loop`` (see :func:`closed_loop_matrix`)."""
    return StabilityResult(
        loop=loop.name,
        rate_hz=rate_hz,
        latency_s=latency_s,
        radius=loop.radius(rate_hz, latency_s),
        radius_margin=loop.radius(rate_hz, latency_s, gain_margin),
        f_stable_hz=lowest_stable_rate(loop, latency_s),
        f_margin_hz=lowest_stable_rate(loop, latency_s, gain_margin),
        continuous_abscissa=loop.continuous_abscissa(),
    )
