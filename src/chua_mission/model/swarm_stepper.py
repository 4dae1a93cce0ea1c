"""The exact RK4 step of the swarm's error dynamics given the rate at the four stages
(:class:`SwarmStepper`), the fast path of :func:`~chua_mission.model.simulation.simulate`:
dense matrices for small swarms, the cluster structure for medium ones, neighbour lists above
``sparse_from`` leaders. Shapes: R runs, N_L clusters, F = n - 1 followers.
"""

from __future__ import annotations

import numpy as np


def _t4(X: np.ndarray) -> np.ndarray:
    """I + X + X^2/2 + X^3/6 + X^4/24: the RK4 step matrix of x' = (X/h) x."""
    n = X.shape[0]
    X2 = X @ X
    X3 = X2 @ X
    return np.eye(n) + X + X2 / 2 + X3 / 6 + X3 @ X / 24


class SwarmStepper:
    """Exact RK4 step of the swarm error dynamics given the rate at the four stages.

    State per run and route-frame axis, ``z = (ptilde, f_1, ..., f_N_L)`` of dimension
    N_L (1 + 2F): leader errors ``ptilde`` (N_L,) and per cluster the follower state
    ``f_i = (e_i, w_i)`` (2F,) with e = q - p - rho and w = qdot (eq:follower_error).
    ``ptilde' = -M_L ptilde`` (eq:leader_error) and ``f_i' = A_F f_i + g pdot_i`` with
    ``pdot_i = sdot [along-route axis only] - (M_L ptilde)_i`` and g = (-1, C_F 1).

    For RK4 on z' = A z + b sdot_k (stage k) the step is z+ = T4(hA) z + sum_k Q_k sdot_k.
    Small swarms use the dense (dim x dim) matrices; larger ones the cluster structure:
    T4(-h M_L) on the leaders, T4(h A_F) on every cluster, and a coupling that is a sum of four
    Kronecker products, sum_j [Phi_j ptilde]_i A_F^j g with Phi_j = sum_{k>j} h^k/k! (-M)^(k-j);
    above ``sparse_from`` leaders the powers of M_L act through its neighbour lists, so the cost
    per step is linear in the number of agents.
    """

    def __init__(self, M_L: np.ndarray, K_F: np.ndarray, C_F: np.ndarray, h: float,
                 dense_max: int = 160, sparse_from: int = 200):
        nl, nf = M_L.shape[0], K_F.shape[0]
        self.nl, self.nf, self.h = nl, nf, h
        self.dim = nl * (1 + 2 * nf)
        AF = np.block([[np.zeros((nf, nf)), np.eye(nf)], [-K_F, -C_F]])  # (2F, 2F)
        g = np.concatenate([-np.ones(nf), C_F @ np.ones(nf)])  # (2F,)
        self.mode = ("dense" if self.dim <= dense_max else
                     "sparse" if nl >= sparse_from else "structured")
        if self.mode == "dense":
            A = np.zeros((self.dim, self.dim))
            A[:nl, :nl] = -M_L
            b = np.zeros(self.dim)
            for i in range(nl):
                sl = slice(nl + 2 * nf * i, nl + 2 * nf * (i + 1))
                A[sl, sl] = AF
                A[sl, :nl] = -np.outer(g, M_L[i])
                b[sl] = g
            self.PT = np.ascontiguousarray(_t4(h * A).T)  # (dim, dim)
            self.Qin = _input_response(A, b, h)  # (4, dim)
            self._blocks: dict[int, tuple[np.ndarray, np.ndarray]] = {}
            return
        self.PFT = np.ascontiguousarray(_t4(h * AF).T)  # (2F, 2F)
        V = [g]
        for _ in range(3):
            V.append(AF @ V[-1])
        self.V = np.array(V)  # (4, 2F): A_F^j g
        self.Qin = _input_response(AF, g, h)  # (4, 2F): one cluster's response to the rates
        fact = [1, 1, 2, 6, 24]
        # coef[j, m]: coefficient of (-M)^m ptilde in Phi_j ptilde; row 4: T4(-hM) ptilde
        self.coef = np.zeros((5, 5))
        for j in range(4):
            for k in range(j + 1, 5):
                self.coef[j, k - j] = h**k / fact[k]
        self.coef[4] = [h**m / fact[m] for m in range(5)]
        if self.mode == "structured":
            mpow = [np.eye(nl)]
            for _ in range(4):
                mpow.append(mpow[-1] @ (-M_L))
            mats = [sum(self.coef[j, m] * mpow[m] for m in range(5)) for j in range(5)]
            # one product gives T4(-hM) ptilde and the four Phi_j ptilde, interleaved by node
            self.LT = np.ascontiguousarray(np.stack(mats, axis=-1).transpose(1, 0, 2)
                                           .reshape(nl, nl * 5))  # (N_L, 5 N_L)
        else:
            deg = np.count_nonzero(M_L - np.diag(np.diag(M_L)), axis=1)
            dmax = max(int(deg.max()), 1)
            self.nbr = np.zeros((nl, dmax), dtype=np.intp)
            self.nbw = np.zeros((nl, dmax))
            for i in range(nl):
                js = [j for j in range(nl) if j != i and M_L[i, j] != 0]
                self.nbr[i, :len(js)] = js
                self.nbw[i, :len(js)] = [-M_L[i, j] for j in js]  # a_ij k_c >= 0
            self.neg_mdiag = -np.diag(M_L)

    def step(self, Z: np.ndarray, SD: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Z (R, 2, dim) -> out (R, 2, dim, C-contiguous); SD (R, 4) stage rates."""
        R, nl, f2 = Z.shape[0], self.nl, 2 * self.nf
        Z2 = Z.reshape(R * 2, self.dim)
        if self.mode == "dense":
            np.matmul(Z2, self.PT, out=out.reshape(R * 2, self.dim))
            out[:, 0] += SD @ self.Qin
            return out
        L2 = Z2[:, :nl]
        o2 = out.reshape(R * 2, self.dim)
        F = o2[:, nl:].reshape(R * 2, nl, f2)  # a view into out: (2R, N_L, 2F)
        np.matmul(Z2[:, nl:].reshape(R * 2, nl, f2), self.PFT, out=F)
        if self.mode == "structured":
            Y = (L2 @ self.LT).reshape(R * 2, nl, 5)
            o2[:, :nl] = Y[:, :, 4]
            F += Y[:, :, :4] @ self.V
        else:
            X = np.empty((5, R * 2, nl))  # (-M)^m ptilde, m = 0..4
            X[0] = L2
            for m in range(1, 5):
                x, y = X[m - 1], X[m]
                np.multiply(x, self.neg_mdiag, out=y)
                for d in range(self.nbr.shape[1]):  # neighbour slot d of every leader
                    y += self.nbw[:, d] * x[:, self.nbr[:, d]]
            Y = self.coef @ X.reshape(5, -1)  # (5, 2R N_L)
            o2[:, :nl] = Y[4].reshape(R * 2, nl)
            F += (Y[:4].T @ self.V).reshape(R * 2, nl, f2)
        F.reshape(R, 2, nl, f2)[:, 0] += (SD @ self.Qin)[:, None, :]
        return out


    def _block_maps(self, B: int) -> tuple[np.ndarray, np.ndarray]:
        """Dense mode: z_{k+j}, j = 1..B, as ``z_k @ Wz + sigma_{k..k+B-1} @ Wsig``."""
        if B not in self._blocks:
            pw = [np.eye(self.dim)]
            for _ in range(B):
                pw.append(pw[-1] @ self.PT)  # (P^T)^j
            Wz = np.concatenate(pw[1:], axis=1)  # (dim, B dim)
            Wsig = np.zeros((4 * B, B * self.dim))
            for j in range(B):  # output step k+j+1
                for m in range(j + 1):  # input of step k+m
                    Wsig[4 * m:4 * m + 4, j * self.dim:(j + 1) * self.dim] = self.Qin @ pw[j - m]
            self._blocks[B] = (np.ascontiguousarray(Wz), Wsig)
        return self._blocks[B]

    def block(self, Z: np.ndarray, SD: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Dense mode only: B steps at once. Z (R, 2, dim), SD (B, 4, R) -> out (B, R, 2, dim).

        The same linear recursion as B calls of :meth:`step`, with the powers of the step
        matrix precomputed (equal to rounding).
        """
        B, R = SD.shape[0], Z.shape[0]
        Wz, Wsig = self._block_maps(B)
        Zb = (Z.reshape(R * 2, self.dim) @ Wz).reshape(R, 2, B, self.dim)
        Zb[:, 0] += (SD.transpose(2, 0, 1).reshape(R, 4 * B) @ Wsig).reshape(R, B, self.dim)
        out[...] = Zb.transpose(2, 0, 1, 3)
        return out


def _input_response(A: np.ndarray, b: np.ndarray, h: float) -> np.ndarray:
    """Q_k with z+ = T4(hA) z + sum_k Q_k u_k for RK4 on z' = A z + b u_k at stage k, (4, n)."""
    Ab = A @ b
    A2b = A @ Ab
    A3b = A @ A2b
    return (h / 6) * np.array([
        b + h * Ab + h**2 / 2 * A2b + h**3 / 4 * A3b,
        2 * b + h * Ab + h**2 / 2 * A2b,
        2 * b + h * Ab,
        b])
