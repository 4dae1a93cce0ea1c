"""Weighted undirected graphs, Laplacians and the pinned matrices M_L, K_F, C_F (Lemma 1).

Nodes are numbered from 0 here; mission files number them from 1 as the paper does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Graph:
    """A weighted undirected graph on ``n`` nodes: ``edges`` are ``(i, j, a_ij)``, 0-based."""

    n: int
    edges: tuple[tuple[int, int, float], ...]

    def adjacency(self) -> np.ndarray:
        """Symmetric weight matrix (a_lm), shape (n, n)."""
        A = np.zeros((self.n, self.n))
        for i, j, w in self.edges:
            A[i, j] += w
            A[j, i] += w
        return A

    def laplacian(self) -> np.ndarray:
        """L with L_ll = sum_m a_lm and L_lm = -a_lm, shape (n, n)."""
        A = self.adjacency()
        return np.diag(A.sum(axis=1)) - A

    def neighbours(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(indices, weights) of the neighbours of node ``i`` (N_i = {m : a_im > 0})."""
        row = self.adjacency()[i]
        idx = np.flatnonzero(row > 0)
        return idx, row[idx]

    def components(self) -> list[list[int]]:
        """Connected components, each a sorted list of node indices."""
        parent = list(range(self.n))

        def find(x: int) -> int:
            while parent[x] != x:
                parent[x] = parent[parent[x]]
                x = parent[x]
            return x

        for i, j, w in self.edges:
            if w > 0:
                parent[find(i)] = find(j)
        groups: dict[int, list[int]] = {}
        for v in range(self.n):
            groups.setdefault(find(v), []).append(v)
        return sorted(groups.values())

    def is_connected(self) -> bool:
        return self.n > 0 and len(self.components()) == 1


def path_graph(n: int, weight: float = 1.0) -> Graph:
    """Path 0-1-...-(n-1) with equal weights."""
    return Graph(n, tuple((i, i + 1, weight) for i in range(n - 1)))


def ring_graph(n: int, weight: float = 1.0) -> Graph:
    """Ring 0-1-...-(n-1)-0 with equal weights (n >= 3)."""
    return Graph(n, tuple((i, (i + 1) % n, weight) for i in range(n)))


def unanchored_components(graph: Graph, pins: np.ndarray) -> list[list[int]]:
    """Components of ``graph`` containing no node with ``pins > 0`` (Lemma 1 fails on them)."""
    pins = np.asarray(pins, dtype=float)
    return [c for c in graph.components() if not np.any(pins[c] > 0)]


def pinned(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    """L + diag(b): positive definite iff every component has a node with b > 0 (Lemma 1)."""
    return L + np.diag(np.asarray(b, dtype=float))


def leader_matrix(graph: Graph, k_c: float, k_g: float, pinned_leader: int = 0) -> np.ndarray:
    """M_L = k_c L_L + k_g B_L with B_L = diag(1, 0, ..., 0) (eq:leader_error), 1/s."""
    b = np.zeros(graph.n)
    b[pinned_leader] = 1.0
    return k_c * graph.laplacian() + k_g * np.diag(b)


def follower_matrices(graph: Graph, gamma: np.ndarray, k_s: float, c_s: float, k_p: float,
                      c_p: float) -> tuple[np.ndarray, np.ndarray]:
    """(K_F, C_F) = (k_s L_F + k_p Gamma, c_s L_F + c_p Gamma) (eq:follower_stacked)."""
    L = graph.laplacian()
    G = np.diag(np.asarray(gamma, dtype=float))
    return k_s * L + k_p * G, c_s * L + c_p * G


def lambda_min(M: np.ndarray) -> float:
    """Smallest eigenvalue of a symmetric matrix (lambda_L = lambda_min(M_L)), 1/s."""
    return float(np.linalg.eigvalsh(M)[0])


def without_nodes(graph: Graph, removed: set[int] | frozenset[int]) -> Graph:
    """The same ``n`` nodes with every edge touching a node of ``removed`` dropped (those
    nodes become isolated; numbering is kept so agents keep their indices)."""
    return Graph(graph.n, tuple(e for e in graph.edges if e[0] not in removed
                                and e[1] not in removed))


def _alive_components(graph: Graph, alive: list[int]) -> list[list[int]]:
    keep = set(alive)
    return [c for c in graph.components() if c[0] in keep]  # removed nodes are singletons


@dataclass(frozen=True)
class Reduction:
    """The swarm's graphs with failed agents removed, and whether the paper's conditions
    still hold on what remains (Assumption 1 / Lemma 1 on the surviving agents).

    Nodes keep their 0-based numbers; a failed node has no edges and gamma 0. ``ok`` is True
    when the generating leader is alive, the surviving leaders form one connected component
    of ``leader_graph``, and in every cluster whose leader is alive every component of its
    surviving followers has an anchored follower (gamma > 0); a cluster whose leader failed
    must have no surviving follower. ``reasons`` says what fails, 1-based as the mission file.
    """

    ok: bool
    reasons: tuple[str, ...]
    leader_graph: Graph  # G_L without the failed leaders' edges
    follower_graphs: tuple[Graph, ...]  # per cluster: G_F without its failed followers' edges
    gammas: tuple[tuple[float, ...], ...]  # per cluster: gamma with failed followers at 0
    alive_leaders: tuple[int, ...]
    alive_followers: tuple[tuple[int, ...], ...]  # per cluster


def reduce_graphs(leader_graph: Graph, follower_graph: Graph, gamma, failed_leaders=(),
                  failed_followers=(), generating_leader: int = 0) -> Reduction:
    """Remove failed agents from the leader graph and from each cluster's follower graph and
    check connectivity and anchoring of what remains (see :class:`Reduction`).

    ``follower_graph``: G_F, the same in every cluster (one cluster per leader);
    ``gamma``: (n_followers,) anchoring weights; ``failed_leaders``: 0-based leader indices;
    ``failed_followers``: (cluster, follower) 0-based pairs.
    """
    n_l, n_f = leader_graph.n, follower_graph.n
    fl = {int(i) for i in failed_leaders}
    ff: dict[int, set[int]] = {}
    for c, f in failed_followers:
        if not (0 <= int(c) < n_l and 0 <= int(f) < n_f):
            raise ValueError(f"failed follower ({c}, {f}): must be in 0..{n_l - 1} x "
                             f"0..{n_f - 1}")
        ff.setdefault(int(c), set()).add(int(f))
    bad = sorted(i for i in fl if not 0 <= i < n_l)
    if bad:
        raise ValueError(f"failed leaders {bad}: must be in 0..{n_l - 1}")
    g = [float(x) for x in np.asarray(gamma, dtype=float)]
    if len(g) != n_f:
        raise ValueError(f"gamma has {len(g)} weights for {n_f} followers")
    reasons: list[str] = []
    if generating_leader in fl:
        reasons.append(f"the generating leader L{generating_leader + 1} failed: the reference "
                       "has no generator")
    lg = without_nodes(leader_graph, fl)
    alive_l = [i for i in range(n_l) if i not in fl]
    comps = _alive_components(lg, alive_l)
    if len(comps) > 1:
        names = [[f"L{i + 1}" for i in c] for c in comps]
        reasons.append(f"the surviving leaders are not connected: components {names}")
    fgs, gms, alive_f = [], [], []
    for c in range(n_l):
        dead = ff.get(c, set())
        fg = without_nodes(follower_graph, dead)
        gc = tuple(0.0 if f in dead else g[f] for f in range(n_f))
        alive = [f for f in range(n_f) if f not in dead]
        fgs.append(fg)
        gms.append(gc)
        alive_f.append(tuple(alive))
        if c in fl:
            if alive:
                reasons.append(f"leader L{c + 1} failed but its followers "
                               f"{[f'F{c + 1}.{f + 1}' for f in alive]} survive: they have "
                               "no leader to track")
            continue
        for comp in _alive_components(fg, alive):
            if not any(gc[f] > 0 for f in comp):
                reasons.append(f"cluster {c + 1}: followers "
                               f"{[f'F{c + 1}.{f + 1}' for f in comp]} have no anchored "
                               "follower left (Assumption 1)")
    return Reduction(not reasons, tuple(reasons), lg, tuple(fgs), tuple(gms), tuple(alive_l),
                     tuple(alive_f))
