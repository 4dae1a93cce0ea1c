"""The fast closed-loop simulation against its direct transcription, and the paper's figures."""

import dataclasses

import numpy as np
import pytest

from chua_mission.mission import load_mission
from chua_mission.model.convergence import convergence_demo
from chua_mission.model.direct import simulate_direct
from chua_mission.model.predictor import predictor_errors, predictor_rmse
from chua_mission.model.simulation import simulate
from chua_mission.model.timing import simulate_timing
from chua_mission.model.trials import (
    InitialState,
    bank_for,
    concat,
    draw_ensemble,
    stations,
    timing_states,
)

PAPER = "missions/paper-30.toml"


@pytest.fixture(scope="module")
def mission():
    return load_mission(PAPER)


@pytest.fixture(scope="module")
def ensemble(mission):
    chaotic, constant = draw_ensemble(mission)
    return chaotic, constant, simulate(mission, concat(chaotic, constant))


def on_station(mission, bearing, xi0, kappa):
    b = np.array([bearing])
    lp, fp = stations(mission, b)
    return InitialState(b, np.array([xi0], float), lp, fp, np.zeros_like(fp),
                        np.array([kappa]), np.array([-1]), np.array([-1]))


@pytest.mark.slow
def test_fast_path_equals_direct_transcription_10s(mission, ensemble):
    chaotic, constant, _ = ensemble
    init = concat(chaotic.select(slice(0, 1)), constant.select(slice(0, 1)))
    fast = simulate(mission, init, T=10.0, record_every=1)
    ref = simulate_direct(mission, init, 10.0)
    assert fast.leader_pos.shape == ref["leader_pos"].shape
    assert np.abs(fast.leader_pos - ref["leader_pos"]).max() < 1e-9
    assert np.abs(fast.follower_pos - ref["follower_pos"]).max() < 1e-9
    assert np.abs(fast.s - ref["s"]).max() < 1e-9
    assert np.abs(fast.xi - ref["xi"]).max() < 1e-9
    # the runs really move and the errors really change: the comparison is not trivial
    assert np.abs(ref["leader_pos"][:, -1] - ref["leader_pos"][:, 0]).max() > 15
    assert fast.follower_err[:, -1].max() < 0.5 * fast.follower_err[:, 0].max()


@pytest.mark.filterwarnings("ignore:.*R_geom")
@pytest.mark.slow
def test_stop_rule_overshoot_and_agreement_across_arrival(mission):
    m = mission.replace(D=12.0, R_A=5.0, T=12.0)
    rng = np.random.RandomState(5)
    init = on_station(m, 0.3, bank_for(m)[3], m.kappa)
    init = dataclasses.replace(init, leader_pos=init.leader_pos + rng.normal(0, 1, (1, 3, 2)))
    fast = simulate(m, init, record_every=1)
    ref = simulate_direct(m, init, m.T)
    assert np.abs(fast.leader_pos - ref["leader_pos"]).max() < 1e-9
    assert np.abs(fast.follower_pos - ref["follower_pos"]).max() < 1e-9
    ig = int(np.argmax(fast.s[0] >= m.D))
    assert fast.metrics["T_g"][0] == pytest.approx(fast.t[ig])
    assert 0 < fast.overshoot[0] <= m.band[1] * m.dt
    assert np.all(fast.s[0, ig:] == m.D) and np.all(fast.sdot[0, ig:] == 0)
    assert np.all(fast.sdot[0, :ig] > 0)


@pytest.mark.filterwarnings("ignore:.*R_geom")
def test_arrival_step_is_the_overshoot_when_leaders_start_on_station(mission):
    m = mission.replace(D=10.0, R_A=4.0, T=12.0)
    fast = simulate(m, on_station(m, 1.0, bank_for(m)[0], m.kappa), record_every=1)
    ig = int(np.argmax(fast.s[0] >= m.D))
    # Theorem 1(ii): leaders on station stay on station whatever the rate ...
    assert fast.leader_err[0, :ig].max() < 1e-12
    # ... until the ideal stop, where r returns to the goal and the leaders are ahead by it
    assert fast.leader_err[0, ig] == pytest.approx(fast.overshoot[0], rel=1e-9)
    assert fast.metrics["leader_err_after_arrival"][0] == pytest.approx(fast.overshoot[0],
                                                                        rel=1e-9)
    # followers receive no feedforward: the rate changes excite their error
    assert fast.follower_err[0, 200:ig].max() > 1e-3


@pytest.mark.slow
def test_leader_error_bound_eq_leader_bound(mission, ensemble):
    _, _, res = ensemble
    lam = mission.lambda_L
    tot = np.sqrt((res.leader_err_each**2).sum(axis=-1))  # (R, Kr) stacked norm
    before = res.t_rec[None, :] < res.metrics["T_g"][:, None]
    bound = np.exp(-lam * res.t_rec)[None, :] * tot[:, :1]
    assert np.all(tot[before] <= bound[before] * (1 + 1e-9) + 1e-12)


@pytest.mark.slow
def test_done_when_paper_figures(mission, ensemble):
    _, _, res = ensemble
    met = res.metrics
    ch, co = slice(0, 10), slice(10, 20)
    assert round(mission.lambda_L, 4) == 0.0990
    w = mission.windows
    assert np.allclose(w["entry"], (25, 75)) and np.allclose(w["arrival"], (130 / 3, 130))
    np.testing.assert_allclose(met["T_A"][co], 37.5, atol=1e-9)
    np.testing.assert_allclose(met["T_g"][co], 65.0, atol=1e-9)
    assert np.all((met["T_A"][ch] >= 25) & (met["T_A"][ch] <= 75))
    assert np.all((met["T_g"][ch] >= 130 / 3) & (met["T_g"][ch] <= 130))
    assert met["rate_min"][ch].min() >= 1.0 and met["rate_max"][ch].max() <= 3.0
    # the chaotic rate really varies; the constant one does not
    assert met["rate_max"][ch].max() - met["rate_min"][ch].min() > 1.0
    np.testing.assert_allclose(met["rate_min"][co], 2.0)
    # follower peaks of the paper's order (centimetres), larger for the chaotic rate
    assert 0.01 < met["follower_peak"][ch].min() and met["follower_peak"][ch].max() < 0.5
    assert met["follower_peak"][ch].mean() > met["follower_peak"][co].mean()
    assert not met["left_after_inside"].any() and np.isfinite(met["all_inside"]).all()
    rmse = predictor_rmse(res.t, res.leader1, met["T_g"])
    for h in (5.0, 10.0, 20.0):
        assert rmse[h][ch].mean() > 10 * rmse[h][co].mean()


@pytest.mark.slow
def test_timing_path_matches_full_simulation(mission, ensemble):
    chaotic, _, res = ensemble
    tr = simulate_timing(mission, chaotic.xi0)
    np.testing.assert_array_equal(tr.T_A, res.metrics["T_A"][:10])
    np.testing.assert_array_equal(tr.T_g, res.metrics["T_g"][:10])
    np.testing.assert_allclose(tr.rate_min, res.metrics["rate_min"][:10], rtol=1e-12)
    np.testing.assert_allclose(tr.rate_max, res.metrics["rate_max"][:10], rtol=1e-12)
    q = tr.quantiles()
    assert q["T_g"]["q0"] == res.metrics["T_g"][:10].min()


def test_timing_states_extend_the_bank_with_distinct_states(mission):
    xs = timing_states(mission, 60)
    np.testing.assert_array_equal(xs[:40], bank_for(mission))
    assert len(np.unique(xs[:, 0])) == 60
    assert np.abs(xs[40:, 0]).max() < 3.0  # still on the attractor


def test_predictor_exact_on_known_paths():
    t = np.arange(0, 60.0005, 0.005)
    v = np.array([1.5, -0.5])
    line = 3.0 + t[:, None] * v
    assert np.abs(predictor_errors(t, line, 50.0, 5.0)).max() < 1e-9
    a = 0.02
    quad = np.stack([a * t**2 / 2, 0 * t], -1)
    err = predictor_errors(t, quad, 50.0, 10.0)
    # least squares on [t0-2, t0] gives the slope at t0-1: error a (h^2/2 + h)
    np.testing.assert_allclose(err, a * (10.0**2 / 2 + 10.0), rtol=1e-6)
    # issue times 5, 5.5, ..., T_g - h = 40
    assert err.size == 71


def test_trial_recipe_is_deterministic_and_independent(mission):
    ch, co = draw_ensemble(mission)
    ch2, _ = draw_ensemble(mission)
    np.testing.assert_array_equal(ch.leader_pos, ch2.leader_pos)
    assert list(ch.seed) == list(range(101, 111))
    np.testing.assert_array_equal(ch.bearing, co.bearing)
    np.testing.assert_array_equal(ch.bank_index, np.random.RandomState(1).randint(0, 40, 10))
    assert not np.allclose(ch.leader_pos, co.leader_pos)  # independent baseline errors
    assert np.all(co.kappa == 0) and np.all(ch.kappa == 0.5)
    rs = np.random.RandomState(101)
    assert ch.bearing[0] == rs.uniform(0, 2 * np.pi)
    lead0, _ = stations(mission, ch.bearing)
    np.testing.assert_allclose(ch.leader_pos[0] - lead0[0], rs.normal(0, 2.0, (3, 2)),
                               atol=1e-12)
    other, _ = draw_ensemble(mission, master_seed=2, trial_seed_offset=200)
    assert not np.allclose(other.bearing, ch.bearing)


def test_convergence_demo_section_vb(mission):
    d = convergence_demo(mission, T=120.0)
    assert round(d.lambda_L, 4) == 0.0495
    np.testing.assert_allclose(d.result.leader_err_each[0, 0], (100, 80, 60), rtol=1e-12)
    assert np.all(np.isfinite(d.below_1m)) and np.all(np.diff(d.below_1m) > 0)


def test_explicit_initial_state_is_flown_as_given(mission):
    from chua_mission.mission import InitialConditions
    from chua_mission.model.trials import explicit_state

    rng = np.random.RandomState(9)
    lead0, foll0 = stations(mission, np.array([0.4]))
    lp = lead0[0] + rng.normal(0, 1, (3, 2))
    fp = foll0[0] + rng.normal(0, 0.5, (3, 9, 2))
    fv = rng.normal(0, 0.3, (3, 9, 2))
    tup = lambda a: tuple(map(tuple, a))  # noqa: E731
    ic = InitialConditions(0.4, (0.1, 0.2, -0.3), tup(lp), tuple(tup(c) for c in fp),
                           tuple(tup(c) for c in fv))
    m = mission.replace(initial=ic)
    st = explicit_state(m)
    res = simulate(m, st, T=1.0, record_every=1)
    np.testing.assert_allclose(res.leader_pos[0, 0], lp, atol=1e-12)
    np.testing.assert_allclose(res.follower_pos[0, 0], fp, atol=1e-12)
    np.testing.assert_allclose(res.xi[0, 0], [0.1, 0.2, -0.3])
    ref = simulate_direct(m, st, 1.0)  # reads the same initial state independently
    assert np.abs(res.follower_pos - ref["follower_pos"]).max() < 1e-9
    # the initial follower velocities matter: at rest the followers end elsewhere
    rest = simulate(m, dataclasses.replace(st, follower_vel=np.zeros_like(st.follower_vel)),
                    T=1.0, record_every=1)
    assert np.abs(rest.follower_pos[0, -1] - res.follower_pos[0, -1]).max() > 1e-2


@pytest.mark.slow
def test_multi_step_blocks_equal_single_steps(mission, ensemble):
    # whole 200 s runs through arrivals and region crossings: blocks fall back to single
    # steps exactly where they must, and otherwise give the same RK4 to rounding
    chaotic, constant, _ = ensemble
    init = concat(chaotic.select(slice(1, 2)), constant.select(slice(1, 2)))
    one = simulate(mission, init, block=1)
    blk = simulate(mission, init, block=16)
    assert np.abs(blk.leader_pos - one.leader_pos).max() < 1e-9
    assert np.abs(blk.follower_pos - one.follower_pos).max() < 1e-9
    np.testing.assert_array_equal(blk.metrics["T_g"], one.metrics["T_g"])
    np.testing.assert_array_equal(blk.metrics["T_A"], one.metrics["T_A"])
    np.testing.assert_allclose(blk.overshoot, one.overshoot, rtol=1e-9)
