"""Flight agents: Table info holds by construction, and the commands equal the model's laws."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from chua_mission.flight.control.agents import (
    Follower,
    GeneratingLeader,
    Leader,
    build_agents,
)
from chua_mission.flight.control.measure import MeasurementProvider, SwarmLayout
from chua_mission.flight.control.records import FollowerRelations, LeaderRelations, ReceivedRate
from chua_mission.flight.control.reference import ReferenceGenerator
from chua_mission.model import graphs, laws
from chua_mission.model.formation import ring_offsets
from chua_mission.model.oscillator import ChuaParams
from chua_mission.model.schedule import RateParams

CHUA = ChuaParams(15.6, 28.0, -1.143, -0.714, 12.0)
RATE = RateParams(2.0, 0.5, 2.5, 130.0)
GAINS = laws.Gains(k_c=0.5, k_g=0.5, k_s=8.0, c_s=8.0, k_p=20.0, c_p=20.0)
GAMMA = np.array([1, 0, 0, 0, 1, 0, 0, 0, 0], dtype=float)
LG = graphs.path_graph(3)
FG = graphs.ring_graph(9)
SIGMA = ring_offsets(12.0, [90, 210, 330])
RHO = ring_offsets(3.0, 40.0 * np.arange(9))
P_S = np.array([130.0 * np.cos(1.0), 130.0 * np.sin(1.0)])
GOAL = np.zeros(2)


def swarm(rate_timeout=0.1):
    layout = SwarmLayout.from_matrices(LG.adjacency(), FG.adjacency(), GAMMA)
    ref = ReferenceGenerator(P_S, GOAL, CHUA, np.array([0.7, 0.0, 0.0]), RATE,
                             0.005, 0.02)
    return layout, build_agents(layout, SIGMA, RHO, GAINS, ref, rate_timeout), ref


def random_state(rng, layout):
    pos = {a: rng.normal(0, 20, 2) for a in layout.agents}
    vel = {a: rng.normal(0, 2, 2) for a in layout.agents}
    return pos, vel


# ---------------------------------------------------------------------------------------------
# structure (Table info)


def params(cls):
    return set(inspect.signature(cls.__init__).parameters) - {"self"}


FORBIDDEN_LEADER = {"r", "p_s", "p_goal", "reference", "xi", "xi0", "oscillator", "chua", "s",
                    "sigma", "rho", "D"}


def test_leader_can_only_be_given_u_sigma_diffs_and_the_rate():
    # (and ``extrapolate``: a switch, no data: how it treats the rate it receives)
    assert params(Leader) == {"agent_id", "u", "sigma_diff", "weights", "k_c", "rate_timeout",
                              "extrapolate"}
    assert set(inspect.signature(Leader.step).parameters) == {"self", "now", "relations"}
    assert set(inspect.signature(Leader.receive).parameters) == {"self", "rate"}
    assert set(LeaderRelations.__slots__) == {"rel_pos"}  # measurements: positions only
    assert not (FORBIDDEN_LEADER & set(Leader.__slots__))
    _, agents, _ = swarm()
    lead = agents["L2"]
    assert not hasattr(lead, "__dict__")
    with pytest.raises(AttributeError):
        lead.r = np.zeros(2)  # nothing can be attached afterwards
    # nothing reachable from the object is the reference generator or an endpoint
    for name in Leader.__slots__:
        value = getattr(lead, name, None)
        assert not isinstance(value, ReferenceGenerator | GeneratingLeader)


def test_followers_get_no_rate_no_reference_no_oscillator():
    assert params(Follower) == {"agent_id", "rho_diff", "weights", "k_s", "c_s", "gamma", "k_p",
                                "c_p", "rho"}
    assert set(inspect.signature(Follower.step).parameters) == {"self", "relations"}
    assert set(FollowerRelations.__slots__) == {"rel_pos", "rel_vel", "leader_rel_pos",
                                                "leader_rel_vel"}
    assert not hasattr(Follower, "receive")
    _, agents, _ = swarm()
    f_unanchored = agents["F1.2"]
    assert f_unanchored.rho is None  # a non-anchored follower does not even store rho_l
    assert agents["F1.1"].rho is not None
    with pytest.raises(AttributeError):
        f_unanchored.sdot = 1.0


def test_generating_leader_alone_holds_the_endpoints_and_oscillator():
    assert {"p_s", "p_goal", "reference", "sigma"} <= params(GeneratingLeader)
    _, agents, ref = swarm()
    gl = agents["L1"]
    assert isinstance(gl, GeneratingLeader) and np.allclose(gl.p_s, P_S)
    assert all(not isinstance(a, GeneratingLeader) for k, a in agents.items() if k != "L1")


def test_provider_hands_each_agent_only_its_relations():
    layout, agents, _ = swarm()
    prov = MeasurementProvider(layout)
    rng = np.random.default_rng(3)
    pos, vel = random_state(rng, layout)
    rel = prov.leader_relations("L2", pos)
    assert set(rel.rel_pos) == {"L1", "L3"}
    assert np.allclose(rel.rel_pos["L1"], pos["L2"] - pos["L1"])
    assert set(prov.leader_relations("L1", pos).rel_pos) == {"L2"}
    # nothing flows from followers to leaders: moving every follower changes no leader input
    pos2 = dict(pos)
    for f in layout.followers:
        pos2[f] = pos[f] + 100.0
    for lid in layout.leaders:
        a = prov.leader_relations(lid, pos).rel_pos
        b = prov.leader_relations(lid, pos2).rel_pos
        assert all(np.array_equal(a[k], b[k]) for k in a)
    # an unanchored follower measures no leader; an anchored one only its own
    fr = prov.follower_relations("F2.2", pos, vel)
    assert fr.leader_rel_pos is None and set(fr.rel_pos) == {"F2.1", "F2.3"}
    fa = prov.follower_relations("F2.5", pos, vel)
    assert np.allclose(fa.leader_rel_pos, pos["F2.5"] - pos["L2"])
    assert np.allclose(fa.leader_rel_vel, vel["F2.5"] - vel["L2"])
    with pytest.raises(PermissionError):
        prov.own_position("L2", pos)
    assert np.allclose(prov.own_position("L1", pos), pos["L1"])


# ---------------------------------------------------------------------------------------------
# one law, two uses: agent commands == the model's stacked laws


@pytest.mark.parametrize("seed", range(5))
def test_agent_commands_equal_stacked_laws_on_random_states(seed):
    layout, agents, ref = swarm(rate_timeout=10.0)
    prov = MeasurementProvider(layout)
    rng = np.random.default_rng(seed)
    for _ in range(int(rng.integers(0, 200))):
        ref.advance()
    pos, vel = random_state(rng, layout)
    sdot = ref.period_rate()
    for lid in ("L2", "L3"):
        agents[lid].receive(ReceivedRate(sdot, 1, 0.0, 0.0))
    cmds = {"L1": agents["L1"].step(prov.own_position("L1", pos),
                                    prov.leader_relations("L1", pos), sdot)}
    for lid in ("L2", "L3"):
        cmds[lid] = agents[lid].step(0.0, prov.leader_relations(lid, pos))
    M_L = graphs.leader_matrix(LG, GAINS.k_c, GAINS.k_g)
    p = np.array([pos[f"L{i}"] for i in (1, 2, 3)])  # (N_L, 2)
    pdot = laws.leaders_velocity_stacked(p, ref.r, SIGMA, ref.u, sdot, M_L)
    got = np.array([cmds[f"L{i}"].velocity for i in (1, 2, 3)])
    np.testing.assert_allclose(got, pdot, rtol=1e-12, atol=1e-12)

    K_F, C_F = graphs.follower_matrices(FG, GAMMA, GAINS.k_s, GAINS.c_s, GAINS.k_p, GAINS.c_p)
    q = np.array([[pos[f"F{i}.{ell}"] for ell in range(1, 10)] for i in (1, 2, 3)])
    w = np.array([[vel[f"F{i}.{ell}"] for ell in range(1, 10)] for i in (1, 2, 3)])
    pv = np.array([vel[f"L{i}"] for i in (1, 2, 3)])
    want = laws.followers_acceleration_stacked(q, w, p, pv, RHO, K_F, C_F)
    for i in (1, 2, 3):
        for ell in range(1, 10):
            fid = f"F{i}.{ell}"
            a = agents[fid].step(prov.follower_relations(fid, pos, vel)).acceleration
            np.testing.assert_allclose(a, want[i - 1, ell - 1], rtol=1e-12, atol=1e-11)


def test_stale_rate_drops_feedforward_and_says_so():
    layout, agents, ref = swarm(rate_timeout=0.1)
    prov = MeasurementProvider(layout)
    pos = {a: np.zeros(2) for a in layout.agents}
    for i, lid in enumerate(layout.leaders):
        pos[lid] = SIGMA[i].copy()  # on station: consensus term zero
    lead = agents["L2"]
    c0 = lead.step(0.0, prov.leader_relations("L2", pos))
    assert c0.rate_stale and np.allclose(c0.velocity, 0.0)  # nothing received yet
    lead.receive(ReceivedRate(2.0, 5, 1.0, 1.0))
    c1 = lead.step(1.05, prov.leader_relations("L2", pos))
    assert not c1.rate_stale and np.allclose(c1.velocity, ref.u * 2.0)
    lead.receive(ReceivedRate(9.0, 4, 1.0, 1.06))  # older seq: ignored
    c2 = lead.step(1.2, prov.leader_relations("L2", pos))
    assert c2.rate_stale and c2.sdot_applied == 0.0 and np.allclose(c2.velocity, 0.0)


def test_reference_generator_period_rate_integrates_to_the_route():
    ref = ReferenceGenerator(P_S, GOAL, CHUA, np.array([0.7, 0.0, 0.0]), RATE,
                             0.005, 0.02)
    s_sum = 0.0
    while not ref.arrived:
        r = ref.period_rate()
        assert 0.0 <= r <= 3.0 + 1e-12
        s_sum += r * 0.02
        ref.advance()
    assert abs(s_sum - ref.s) < 1e-9
    assert 130 / 3 <= ref.T_g <= 130.0
    assert ref.period_rate() == 0.0 and 130.0 <= ref.s <= 130.0 + 3.0 * 0.005


def test_reference_generator_matches_the_ideal_simulation_at_every_control_sample():
    from chua_mission.mission import load_mission
    from chua_mission.model.simulation import simulate
    from chua_mission.model.trials import draw_ensemble

    m = load_mission("missions/paper-30.toml").replace(D=30.0, R_A=20.0, T=25.0)
    init, _ = draw_ensemble(m, trials=1)
    res = simulate(m, init, record_every=4)
    p_s = m.goal_array + m.D * np.array([np.cos(init.bearing[0]), np.sin(init.bearing[0])])
    ref = ReferenceGenerator(p_s, m.goal_array, m.oscillator, init.xi0[0], m.rate_params,
                             m.dt, 0.02)
    s_flight = [ref.s]
    while ref.t < 24.99:
        ref.advance()
        s_flight.append(ref.s)
    np.testing.assert_allclose(s_flight, res.s[0, ::4][:len(s_flight)], atol=1e-9)
    assert abs(ref.T_g - res.metrics["T_g"][0]) <= 0.02 + 1e-9


def reachable(root) -> list:
    """Every object reachable from ``root`` through slots, attributes and containers."""
    seen, out, todo = set(), [], [root]
    while todo:
        o = todo.pop()
        if id(o) in seen or isinstance(o, str | int | float | bool | type(None)):
            continue
        seen.add(id(o))
        out.append(o)
        if isinstance(o, dict):
            todo += list(o.keys()) + list(o.values())
        elif isinstance(o, list | tuple | set | frozenset):
            todo += list(o)
        elif isinstance(o, np.ndarray):
            continue
        else:
            for cls in type(o).__mro__:
                for name in getattr(cls, "__slots__", ()):
                    if hasattr(o, name):
                        todo.append(getattr(o, name))
            todo += list(getattr(o, "__dict__", {}).values())
    return out


def test_nothing_forbidden_is_reachable_from_a_leader_or_a_follower():
    from chua_mission.model.schedule import RateParams as RP

    layout, agents, ref = swarm()
    agents["L2"].receive(ReceivedRate(2.0, 1, 0.0, 0.0))
    forbidden_for_leader = (ReferenceGenerator, GeneratingLeader, Follower, ChuaParams, RP)
    for lid in ("L2", "L3"):
        objs = reachable(agents[lid])
        assert not [o for o in objs if isinstance(o, forbidden_for_leader)]
        arrays = [o for o in objs if isinstance(o, np.ndarray)]
        # no stored vector equals an endpoint or the reference position
        for a in arrays:
            for v in (ref.p_s, ref.p_goal, ref.r):
                assert a.shape != (2,) or not np.allclose(a, v)
    for fid in layout.followers:
        objs = reachable(agents[fid])[1:]  # everything but the follower itself
        assert not [o for o in objs if isinstance(o, forbidden_for_leader + (Leader,
                                                                             ReceivedRate))]
    # and leader 1 does hold them (the walk would find them)
    assert [o for o in reachable(agents["L1"]) if isinstance(o, ReferenceGenerator)]


@pytest.mark.parametrize("seed", range(5))
def test_follower_groups_give_every_follower_its_own_step_bit_for_bit(seed):
    """The centralised runner's grouped evaluation is each Follower.step, to the last bit
    (the lockstep metrics do not move), each row of a group with its own stored data."""
    from chua_mission.flight.control.agents import FollowerGroups

    layout, agents, _ = swarm()
    rng = np.random.default_rng(seed)
    pos, vel = random_state(rng, layout)
    ids = list(layout.agents)
    prov = MeasurementProvider(layout)
    followers = [agents[a] for a in layout.followers]
    want = np.array([agents[a].step(prov.follower_relations(a, pos, vel)).acceleration
                     for a in layout.followers])
    groups = FollowerGroups(layout, followers, ids)
    # one group per neighbour count, anchoring and gains (here two: anchored or not)
    assert len(groups.groups) == len({(len(x.neighbours), x.anchored) for x in followers})
    got = np.full((len(followers), 2), np.nan)
    groups.step(np.array([pos[a] for a in ids]), np.array([vel[a] for a in ids]), got)
    assert got.tobytes() == want.tobytes()
    # one follower with other weights, still bit for bit in its group
    odd = agents["F2.3"]
    odd._weights = odd._weights * 1.5
    want[layout.followers.index("F2.3")] = odd.step(
        prov.follower_relations("F2.3", pos, vel)).acceleration
    n_groups = len(groups.groups)
    groups = FollowerGroups(layout, followers, ids)
    assert len(groups.groups) == n_groups
    groups.step(np.array([pos[a] for a in ids]), np.array([vel[a] for a in ids]), got)
    assert got.tobytes() == want.tobytes()


def test_reference_generator_batches_give_the_one_period_numbers(monkeypatch):
    # leader 1 integrates AHEAD periods in one go; one period at a time gives the same bits
    from chua_mission.flight.control import reference

    def run() -> list[bytes]:
        ref = ReferenceGenerator(P_S, GOAL, CHUA, np.array([0.7, 0.1, -0.2]), RATE, 0.005, 0.02)
        out = []
        for _ in range(3 * 25 + 7):
            out.append(ref.xi.tobytes() + np.array([ref.s, ref.period_rate(), ref.t]).tobytes())
            ref.advance()
        return out

    batched = run()
    monkeypatch.setattr(reference, "AHEAD", 1)
    assert run() == batched
    monkeypatch.setattr(reference, "AHEAD", 3)
    assert run() == batched
