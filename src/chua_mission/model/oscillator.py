"""Chua oscillator (eq:chua): parameters, vector field, RK4 step and the initial-state bank.

Time ``t`` is in seconds; the oscillator's own time unit is ``T_s`` seconds, so the
dimensionless time is ``t / T_s``. All functions are vectorized over leading axes: a state is
an array of shape ``(..., 3)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ChuaParams:
    """Parameters of eq:chua. ``alpha``, ``beta``, ``m0``, ``m1`` dimensionless, ``T_s`` in s."""

    alpha: float
    beta: float
    m0: float
    m1: float
    T_s: float

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A, g)`` with ``xi' = A xi - g * clip(xi_1, -1, 1)`` (per second).

        Uses f(x) = m1 x + (m0 - m1) clip(x, -1, 1), which equals the paper's
        m1 x + (m0 - m1)(|x+1| - |x-1|)/2.
        """
        a, b, Ts = self.alpha, self.beta, self.T_s
        A = np.array([[-a * (1.0 + self.m1), a, 0.0],
                      [1.0, -1.0, 1.0],
                      [0.0, -b, 0.0]]) / Ts  # (3, 3), 1/s
        g = np.array([a * (self.m0 - self.m1) / Ts, 0.0, 0.0])  # (3,), 1/s
        return A, g


def chua_f(x: np.ndarray, m0: float, m1: float) -> np.ndarray:
    """The piecewise-linear nonlinearity f(x) = m1 x + (m0 - m1)(|x+1| - |x-1|)/2 of eq:chua."""
    return m1 * x + 0.5 * (m0 - m1) * (np.abs(x + 1.0) - np.abs(x - 1.0))


def chua_rhs(xi: np.ndarray, p: ChuaParams) -> np.ndarray:
    """Time derivative of the oscillator state (eq:chua), per second. ``xi``: (..., 3)."""
    x1, x2, x3 = xi[..., 0], xi[..., 1], xi[..., 2]
    d1 = p.alpha * (x2 - x1 - chua_f(x1, p.m0, p.m1))
    d2 = x1 - x2 + x3
    d3 = -p.beta * x2
    return np.stack([d1, d2, d3], axis=-1) / p.T_s


class ChuaStepper:
    """Fixed-step classical RK4 for eq:chua, vectorized over leading axes.

    ``step(xi)`` returns the new state and the first coordinate at the four RK4 stages
    (``(R, 4)``), which the schedule needs to evaluate the rate at the same stages.

    eq:chua is affine in each of the three regions xi_1 < -1, |xi_1| <= 1, xi_1 > 1, so when
    all four stages of a step stay in the region of the step's start, the RK4 step is an
    affine map of the state (precomputed once per region: the textbook RK4 formulas applied to
    an affine field, to rounding). Runs whose stages leave the region in a step (near a
    crossing of |xi_1| = 1) are advanced by the textbook RK4 of :func:`chua_rhs`.
    """

    def __init__(self, p: ChuaParams, h: float):
        self.p = p
        self.h = h = float(h)
        A, g = p.matrices()
        maps = []
        aug: list[tuple[np.ndarray, np.ndarray]] = []  # (one-step map, stage rows) on (xi, 1)
        for c_slope, c_off in ((1.0, 0.0), (0.0, 0.0), (0.0, 1.0)):
            Ah = np.zeros((4, 4))  # augmented affine field on (xi, 1): clip(x) = slope x + off
            Ah[:3, :3] = A
            Ah[0, 0] -= g[0] * c_slope
            Ah[0, 3] = -g[0] * c_off
            eye = np.eye(4)
            K1 = Ah
            S2 = eye + 0.5 * h * K1
            K2 = Ah @ S2
            S3 = eye + 0.5 * h * K2
            K3 = Ah @ S3
            S4 = eye + h * K3
            K4 = Ah @ S4
            P = eye + (h / 6.0) * (K1 + 2.0 * K2 + 2.0 * K3 + K4)
            aug.append((P, np.stack([eye[0], S2[0], S3[0], S4[0]])))
            # columns: new xi (3), xi_1 at stages 1..4; rows: xi (3), 1
            maps.append(np.concatenate([P[:3].T, eye[:, :1], S2[:1].T, S3[:1].T, S4[:1].T],
                                       axis=1))  # (4, 7)
        inner, outer0, outer1 = maps  # inner has no offset: clip(x) = x
        self._WiT = np.ascontiguousarray(inner[:3].T)  # (7, 3), |xi_1| <= 1
        self._WoT = np.ascontiguousarray(outer0[:3].T)  # (7, 3), |xi_1| > 1: clip = sign
        self._wo = (outer1[3] - outer0[3])[:, None]  # (7, 1): RK4 is affine in the offset
        self._aug_inner, self._aug_outer = aug[0], aug[2]
        self._blocks: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _block_maps(self, B: int) -> tuple[np.ndarray, np.ndarray]:
        """(7B, 4) maps of (xi, sign) to B steps of [new xi (3), stage xi_1 (4)] per region."""
        if B not in self._blocks:
            out = []
            for P, S in (self._aug_inner, self._aug_outer):
                rows, Pj = [], np.eye(4)
                for _ in range(B):
                    stages = S @ Pj  # xi_1 at the stages of this step, from the block start
                    Pj = P @ Pj
                    rows += [Pj[:3], stages]
                out.append(np.ascontiguousarray(np.concatenate(rows)))
            self._blocks[B] = (out[0], out[1])
        return self._blocks[B]

    def block_T(self, xT: np.ndarray, B: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """B steps at once on the transposed layout, valid where no stage leaves its region.

        xT (3, n) -> (states after steps 1..B (B, 3, n), stage xi_1 (B, 4, n), ok (n,)).
        Where ``ok`` is False a stage crossed |xi_1| = 1 inside the block and the values are
        not RK4: the caller must step those runs with :meth:`step_T`.
        """
        Wi, Wo = self._block_maps(B)
        x1 = xT[0]
        inner = np.abs(x1) <= 1.0
        sgn = np.copysign(1.0, x1)
        xa = np.concatenate([xT, sgn[None]])  # (4, n): the outer offset is sign(xi_1)
        out = np.where(inner, Wi @ xa, Wo @ xa).reshape(B, 7, -1)
        m = out[:, 3:] * sgn
        margin = np.where(inner, 1.0 - np.abs(m), m - 1.0)  # (B, 4, n), >= 0 where valid
        return out[:, :3], out[:, 3:], margin.min(axis=(0, 1)) >= 0.0

    def step(self, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """xi (..., 3) -> (xi after one step (..., 3), xi_1 at the four stages (..., 4))."""
        xi = np.asarray(xi, dtype=float)
        shape = xi.shape
        new, st = self.step_T(np.ascontiguousarray(xi.reshape(-1, 3).T))
        return new.T.reshape(shape), st.T.reshape(shape[:-1] + (4,))

    def step_T(self, xT: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The same step on the transposed layout: xT (3, n) -> ((3, n), stages (4, n))."""
        if xT.shape[1] == 1:  # one run (the generating leader, every period): one region's
            return self._step_one(xT)  # map only, the same numbers
        return self._step_many(xT)

    def _step_many(self, xT: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        x1 = xT[0]
        inner = np.abs(x1) <= 1.0
        sgn = np.copysign(1.0, x1)
        out = self._WoT @ xT  # (7, n)
        out += self._wo * sgn
        out = np.where(inner, self._WiT @ xT, out)
        m = out[3:] * sgn  # stages, signed: outer region needs m >= 1, inner |m| <= 1
        margin = np.where(inner, 1.0 - np.abs(m), m - 1.0)  # (4, n), >= 0 where valid
        if margin.min() < 0.0:
            bad = np.flatnonzero((margin < 0.0).any(axis=0))
            new, stb = _rk4_with_stages(xT[:, bad].T, self.h, self.p)
            out[:3, bad] = new.T
            out[3:, bad] = stb.T
        return out[:3], out[3:]

    def _step_one(self, xT: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`step_T` of one run, (3, 1): the map of its region alone (:meth:`_step_many`
        computes both and picks one per run with np.where), the same operations on the same
        numbers (tested bit for bit)."""
        x1 = float(xT[0, 0])
        # the stage test in plain floats (a NaN passes, as numpy's max / min propagate it)
        if abs(x1) <= 1.0:
            out = self._WiT @ xT
            m = out[3:, 0].tolist()
            ok = not any(abs(v) > 1.0 for v in m) or _has_nan(m)  # as margin 1 - |m| < 0
        else:
            sgn = math.copysign(1.0, x1)
            out = self._WoT @ xT
            out += self._wo * sgn
            m = out[3:, 0].tolist()
            ok = not any(v * sgn < 1.0 for v in m) or _has_nan(m)  # as margin m - 1 < 0
        if not ok:  # a stage crossed |xi_1| = 1: the textbook RK4 of chua_rhs
            new, stb = _rk4_with_stages(xT.T, self.h, self.p)
            out[:3] = new.T
            out[3:] = stb.T
        return out[:3], out[3:]


def _has_nan(values: list[float]) -> bool:
    return any(v != v for v in values)


def _rk4_with_stages(xi: np.ndarray, h: float, p: ChuaParams) -> tuple[np.ndarray, np.ndarray]:
    """Textbook RK4 step of :func:`chua_rhs` returning also xi_1 at the four stages."""
    k1 = chua_rhs(xi, p)
    x2 = xi + 0.5 * h * k1
    k2 = chua_rhs(x2, p)
    x3 = xi + 0.5 * h * k2
    k3 = chua_rhs(x3, p)
    x4 = xi + h * k3
    k4 = chua_rhs(x4, p)
    new = xi + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return new, np.stack([xi[..., 0], x2[..., 0], x3[..., 0], x4[..., 0]], axis=-1)


def rk4_step(xi: np.ndarray, h: float, p: ChuaParams) -> np.ndarray:
    """One textbook RK4 step of eq:chua with step ``h`` seconds (reference implementation)."""
    k1 = chua_rhs(xi, p)
    k2 = chua_rhs(xi + 0.5 * h * k1, p)
    k3 = chua_rhs(xi + 0.5 * h * k2, p)
    k4 = chua_rhs(xi + h * k3, p)
    return xi + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def integrate(xi0: np.ndarray, p: ChuaParams, h: float, n_steps: int,
              record_every: int = 1) -> np.ndarray:
    """RK4 trajectory from ``xi0`` (..., 3): returns ``(n_steps // record_every + 1, ..., 3)``."""
    stepper = ChuaStepper(p, h)
    xi = np.array(xi0, dtype=float)
    out = [xi.copy()]
    for k in range(1, n_steps + 1):
        xi, _ = stepper.step(xi)
        if k % record_every == 0:
            out.append(xi.copy())
    return np.array(out)


def state_bank(p: ChuaParams, xi0: tuple[float, float, float], discard: float, count: int,
               spacing: float, step: float) -> np.ndarray:
    """The oscillator-state bank of Section V-A, shape ``(count, 3)``.

    From ``xi0`` integrate ``discard`` oscillator time units (a transient), then keep ``count``
    states ``spacing`` units apart. ``step`` is the RK4 step in oscillator time units (the paper
    does not state it). Plain Python floats: this serial loop is faster than numpy on a
    3-vector.
    """
    a, b, m0, m1 = p.alpha, p.beta, p.m0, p.m1
    dm = m0 - m1
    h = float(step)

    def f(x1: float, x2: float, x3: float) -> tuple[float, float, float]:
        c = -1.0 if x1 < -1.0 else (1.0 if x1 > 1.0 else x1)
        return a * (x2 - x1 - m1 * x1 - dm * c), x1 - x2 + x3, -b * x2

    def advance(x: tuple[float, float, float], n: int) -> tuple[float, float, float]:
        x1, x2, x3 = x
        hh = 0.5 * h
        h6 = h / 6.0
        for _ in range(n):
            a1, a2, a3 = f(x1, x2, x3)
            b1, b2, b3 = f(x1 + hh * a1, x2 + hh * a2, x3 + hh * a3)
            c1, c2, c3 = f(x1 + hh * b1, x2 + hh * b2, x3 + hh * b3)
            d1, d2, d3 = f(x1 + h * c1, x2 + h * c2, x3 + h * c3)
            x1 += h6 * (a1 + 2.0 * (b1 + c1) + d1)
            x2 += h6 * (a2 + 2.0 * (b2 + c2) + d2)
            x3 += h6 * (a3 + 2.0 * (b3 + c3) + d3)
        return x1, x2, x3

    x = advance(tuple(float(v) for v in xi0), int(round(discard / h)))
    n_sp = int(round(spacing / h))
    bank = [x]
    for _ in range(count - 1):
        x = advance(x, n_sp)
        bank.append(x)
    return np.array(bank)


def extend_bank(bank: np.ndarray, size: int, p: ChuaParams, spacing: float, step: float,
                rng: np.random.RandomState, perturbation: float = 1e-6) -> np.ndarray:
    """A larger bank for big ensembles (beyond the paper), shape ``(size, 3)``.

    A 40-state bank gives at most 40 distinct transits, which cannot estimate a distribution.
    Extra state ``k`` starts from bank state ``k mod count`` plus a Gaussian perturbation of
    standard deviation ``perturbation`` and is integrated ``2 * spacing`` oscillator time units
    (all in parallel); sensitive dependence (largest Lyapunov exponent of the double scroll
    about 0.3 per unit) spreads the copies over the attractor. The first ``count`` states are
    the bank itself.
    """
    count = bank.shape[0]
    if size <= count:
        return bank[:size].copy()
    extra = size - count
    start = bank[np.arange(extra) % count] + perturbation * rng.standard_normal((extra, 3))
    unit = ChuaParams(p.alpha, p.beta, p.m0, p.m1, 1.0)
    stepper = ChuaStepper(unit, step)
    x = start
    for _ in range(int(round(2.0 * spacing / step))):
        x, _ = stepper.step(x)
    return np.concatenate([bank, x], axis=0)
