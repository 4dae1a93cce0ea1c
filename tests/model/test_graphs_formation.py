"""Laplacians, pinned matrices (Lemma 1), lambda_L, R_geom and the reference."""

import numpy as np

from chua_mission.mission import load_mission
from chua_mission.model.formation import r_geom, reference, ring_offsets, route
from chua_mission.model.graphs import (
    Graph,
    lambda_min,
    leader_matrix,
    path_graph,
    pinned,
    ring_graph,
    unanchored_components,
)


def test_laplacian_identity_with_neighbour_sums():
    g = Graph(4, ((0, 1, 2.0), (1, 2, 0.5), (2, 3, 1.5), (3, 0, 1.0)))
    L = g.laplacian()
    x = np.random.default_rng(1).normal(size=(4, 2))
    sums = np.array([sum(w * (x[i] - x[j]) for j, w in zip(*g.neighbours(i), strict=True))
                     for i in range(4)])
    np.testing.assert_allclose(L @ x, sums, atol=1e-12)
    np.testing.assert_allclose(L @ np.ones(4), 0, atol=1e-12)


def test_lemma1_pinned_matrix_definite_iff_every_component_pinned():
    g = Graph(5, ((0, 1, 1.0), (1, 2, 1.0), (3, 4, 1.0)))  # two components
    L = g.laplacian()
    assert lambda_min(pinned(L, [1, 0, 0, 0, 0])) < 1e-12  # {3,4} unpinned: singular
    assert unanchored_components(g, np.array([1, 0, 0, 0, 0.0])) == [[3, 4]]
    assert lambda_min(pinned(L, [1, 0, 0, 0, 2])) > 0
    assert unanchored_components(g, np.array([1, 0, 0, 0, 2.0])) == []


def test_paper_lambda_L_and_half_gains():
    m = load_mission("missions/paper-30.toml")
    assert round(m.lambda_L, 4) == 0.0990
    # Section V-B demo: k_c = k_g = 0.25 halves M_L
    assert round(lambda_min(leader_matrix(path_graph(3), 0.25, 0.25)), 4) == 0.0495
    assert np.all(np.linalg.eigvalsh(m.K_F) > 0) and np.all(np.linalg.eigvalsh(m.C_F) > 0)


def test_ring_components():
    assert ring_graph(9).is_connected()
    assert not Graph(3, ((0, 1, 1.0),)).is_connected()


def test_r_geom_paper_value():
    sigma = ring_offsets(12.0, [90, 210, 330])
    rho = ring_offsets(3.0, np.arange(9) * 40.0)
    rg = r_geom(sigma, rho)
    assert 12.0 < rg <= 15.0
    # brute force over the same stations
    pts = [np.linalg.norm(s) for s in sigma] + [np.linalg.norm(s + r) for s in sigma for r in rho]
    assert rg == max(pts)


def test_route_and_reference_goal_at_origin():
    p_s, u = route(np.zeros(2), 130.0, np.deg2rad(30.0))
    np.testing.assert_allclose(np.linalg.norm(p_s), 130.0)
    np.testing.assert_allclose(np.linalg.norm(u), 1.0)
    np.testing.assert_allclose(reference(130.0, p_s, u), [0, 0], atol=1e-12)
    np.testing.assert_allclose(reference(0.0, p_s, u), p_s)


def test_shape_error_is_free_of_rotation_and_translation() -> None:
    from chua_mission.model.formation import shape_error, slots

    want = slots(np.array([[0.0, 0.0]]), np.array([[6.0, 0.0], [0.0, 6.0]]))
    assert want.tolist() == [[0.0, 0.0], [6.0, 0.0], [0.0, 6.0]]
    c, s = np.cos(0.7), np.sin(0.7)
    moved = want @ np.array([[c, s], [-s, c]]) + np.array([30.0, -4.0])
    assert np.allclose(shape_error(moved[None], want), 0.0)
    stretched = want * 1.5  # every pair half as far apart again
    assert np.allclose(shape_error(stretched[None], want),
                       [[3.0, 3.0, 0.5 * np.hypot(6.0, 6.0)]])
