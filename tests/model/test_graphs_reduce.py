"""Removing failed agents from the graphs: still connected and anchored?"""

from __future__ import annotations

import pytest

from chua_mission.model.graphs import Graph, path_graph, reduce_graphs, ring_graph


def paper_like():
    """Ring of 6 leaders; each cluster a path of 4 followers anchored at both ends."""
    return ring_graph(6), path_graph(4), (1.0, 0.0, 0.0, 1.0)


def test_nothing_failed_is_ok_and_unchanged():
    lg, fg, g = paper_like()
    r = reduce_graphs(lg, fg, g)
    assert r.ok and r.reasons == ()
    assert r.leader_graph == lg and r.follower_graphs == (fg,) * 6
    assert r.alive_leaders == tuple(range(6))


def test_one_leader_of_a_ring_and_its_whole_cluster_may_fail():
    lg, fg, g = paper_like()
    r = reduce_graphs(lg, fg, g, failed_leaders={3},
                      failed_followers=[(3, f) for f in range(4)])
    assert r.ok, r.reasons
    assert all(3 not in e[:2] for e in r.leader_graph.edges)
    assert len(r.leader_graph.edges) == 4 and r.alive_leaders == (0, 1, 2, 4, 5)
    assert r.alive_followers[3] == ()


def test_two_leaders_of_a_ring_split_it():
    lg, fg, g = paper_like()
    dead = [(c, f) for c in (1, 4) for f in range(4)]
    r = reduce_graphs(lg, fg, g, failed_leaders={1, 4}, failed_followers=dead)
    assert not r.ok
    assert any("not connected" in x and "'L3'" in x and "'L6'" in x for x in r.reasons)


def test_generating_leader_failed_is_refused():
    lg, fg, g = paper_like()
    r = reduce_graphs(lg, fg, g, failed_leaders={0},
                      failed_followers=[(0, f) for f in range(4)])
    assert not r.ok and "generating leader L1" in r.reasons[0]


def test_a_leader_whose_followers_survive_is_refused():
    lg, fg, g = paper_like()
    r = reduce_graphs(lg, fg, g, failed_leaders={2})
    assert not r.ok and any("leader L3 failed" in x and "F3.1" in x for x in r.reasons)


def test_follower_failures_keep_or_break_anchoring():
    lg, fg, g = paper_like()
    # path F1-F2-F3-F4 anchored at F1 and F4; losing F2 leaves {F1} and {F3, F4}: both anchored
    r = reduce_graphs(lg, fg, g, failed_followers=[(4, 1)])
    assert r.ok, r.reasons
    assert r.follower_graphs[4].edges == ((2, 3, 1.0),) and r.follower_graphs[0] == fg
    assert r.gammas[4] == (1.0, 0.0, 0.0, 1.0)
    # losing F4 too leaves F3 alone and unanchored
    r = reduce_graphs(lg, fg, g, failed_followers=[(4, 1), (4, 3)])
    assert not r.ok and r.reasons == (
        "cluster 5: followers ['F5.3'] have no anchored follower left (Assumption 1)",)
    assert r.gammas[4] == (1.0, 0.0, 0.0, 0.0)


def test_bad_indices_are_named():
    lg, fg, g = paper_like()
    with pytest.raises(ValueError, match="failed leaders"):
        reduce_graphs(lg, fg, g, failed_leaders={6})
    with pytest.raises(ValueError, match="failed follower"):
        reduce_graphs(lg, fg, g, failed_followers=[(0, 4)])
    with pytest.raises(ValueError, match="gamma"):
        reduce_graphs(lg, fg, (1.0,))


def test_a_path_of_leaders_loses_connectivity_in_the_middle():
    r = reduce_graphs(path_graph(3), Graph(0, ()), (), failed_leaders={1})
    assert not r.ok and "not connected" in r.reasons[0]
