"""The check models what it flies: identified inner loops, the delay, the rate."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest

from chua_mission.check import Status, inner, run_check, stability
from chua_mission.mission import load_mission
from chua_mission.model.response import ResponseModel
from chua_mission.profiles import resolve_profile

MISSIONS = Path(__file__).resolve().parents[2] / "missions"


def _mission(name: str):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return load_mission(MISSIONS / f"{name}.toml")


@pytest.fixture(scope="module")
def m1l2f():
    return _mission("sitl/1L2F-40m-cp8")


@pytest.mark.slow
def test_ideal_loops_pass_at_20_ms_and_the_follower_loop_fails_at_80_ms(m1l2f):
    """What the check said before it knew the inner loop."""
    prof = resolve_profile("ardupilot-copter")
    assert not inner.identified(prof)
    rep = run_check(m1l2f, prof, trials=1)
    assert rep.ok, [r.name for r in rep.failures]
    slow = run_check(m1l2f, prof, trials=1, latency_s=0.08)
    f = slow.get("stability_follower")
    assert f.status is Status.FAIL and 1.05 <= f.value <= 1.07
    assert slow.get("stability_leader").status is Status.PASS


@pytest.mark.slow
def test_arducopter_sitl_model_fails_the_follower_loop_and_says_what_would_fly(m1l2f):
    prof = resolve_profile("arducopter-sitl")
    rep = run_check(m1l2f, prof, trials=1)
    assert not rep.ok
    f = rep.get("stability_follower")
    assert f.status is Status.FAIL and f.value > 1.05
    assert rep.get("stability_leader").status is Status.PASS
    assert "to make the follower loop stable: scale K_F and C_F by" in f.detail
    assert rep.get("sampled_settles").status is Status.FAIL  # the ensemble diverges too
    assert any("vehicle dead time 160 ms" in n for n in rep.notes)

    tau = inner.delay(prof, 50.0, prof.latency_s).total
    assert tau == pytest.approx(0.02 + 0.02 + 0.16)
    sug = inner.suggest(m1l2f, prof, "follower", 50.0, tau)
    assert sug.gain_scale is not None and 0.1 < sug.gain_scale < 0.5
    assert sug.rate_hz is None  # no rate helps: the delay dominates
    g = m1l2f.gains
    s = sug.gain_scale
    fixed = m1l2f.replace(gains=dataclasses.replace(g, k_s=g.k_s * s, c_s=g.c_s * s,
                                                    k_p=g.k_p * s, c_p=g.c_p * s))
    ok = run_check(fixed, prof, trials=1)
    assert ok.get("stability_follower").value < 1.0
    assert ok.ok, [(r.name, r.value) for r in ok.failures]


@pytest.mark.slow
def test_three_leaders_fly_on_both_identified_models():
    m = _mission("sitl/3L-40m")
    for name in ("arducopter-sitl", "px4-sih"):
        rep = run_check(m, resolve_profile(name), trials=1)
        assert rep.ok, (name, [(r.name, r.value) for r in rep.failures])


def test_default_response_follower_loop_is_the_ideal_one():
    K = np.array([[28.0, -8.0], [-8.0, 28.0]])
    C = np.array([[16.0, -8.0], [-8.0, 16.0]])
    ideal = stability.follower_loop(K, C)
    same = stability.follower_loop(K, C, ResponseModel())
    assert same.radius(50, 0.04) == pytest.approx(ideal.radius(50, 0.04), abs=1e-12)
    # a fast velocity loop approaches the kinematic leader
    M = np.array([[1.0, -0.5], [-0.5, 1.5]])
    assert stability.leader_loop(M, 500.0).radius(50, 0.04) == pytest.approx(
        stability.leader_loop(M).radius(50, 0.04), abs=2e-3)
    # a slow one with dead time is less stable than the ideal loop at the same delay
    assert stability.leader_loop(M, 2.0).radius(50, 0.2) > stability.leader_loop(M).radius(
        50, 0.2)


def test_velocity_feedforward_loop_depends_on_the_rate():
    K = np.array([[20.0]])
    C = np.array([[8.0]])
    r = ResponseModel(0.2, 2.0, 0.5, 0.4, 0.6)
    lp = stability.follower_loop(K, C, r, velocity_ff_period=0.02)
    assert not np.allclose(lp.feedback(50.0), lp.feedback(10.0))
    assert lp.feedback(50.0, 0.5)[1] == pytest.approx(0.5 * np.hstack([K, C])[0])


@pytest.mark.slow
def test_sampled_run_with_a_fast_ideal_response_matches_the_ideal_sampled_run(m1l2f):
    from chua_mission.check.ensemble import _ensemble, _sampled_setup
    from chua_mission.model.sampled import simulate_sampled
    from chua_mission.model.simulation import simulate

    m = m1l2f.replace(T=20.0)
    init = _ensemble(m, 1)
    res = simulate(m, init, record_every=20)
    setup = _sampled_setup(m, res, init)
    a = simulate_sampled(setup, m.T, 50.0, 0.02)
    b = simulate_sampled(setup, m.T, 50.0, 0.02, response=ResponseModel(velocity_loop_gain=1e4))
    np.testing.assert_allclose(b.follower_err, a.follower_err, atol=2e-3)
    np.testing.assert_allclose(b.leader_err, a.leader_err, atol=2e-3)


@pytest.mark.slow
def test_the_sitl_guide_mission_fails_on_arducopter_sitl_and_the_suggestion_flies():
    """missions/sitl/1L2F-40m.toml, the mission flown on the real SITL."""
    m = load_mission(MISSIONS / "sitl" / "1L2F-40m.toml")
    prof = resolve_profile("arducopter-sitl")
    rep = run_check(m, prof, trials=1)
    f = rep.get("stability_follower")
    assert f.status is Status.FAIL and "to make the follower loop stable" in f.detail
    tau = inner.delay(prof, 50.0, prof.latency_s).total
    s = inner.suggest(m, prof, "follower", 50.0, tau).gain_scale
    g = m.gains
    fixed = m.replace(gains=dataclasses.replace(g, k_s=g.k_s * s, c_s=g.c_s * s,
                                                k_p=g.k_p * s, c_p=g.c_p * s))
    ok = run_check(fixed, prof, trials=1)
    assert ok.get("stability_follower").value < 1.0
    assert ok.get("sampled_settles").status is Status.PASS


def test_gain_radius_leaves_out_only_the_velocity_integrals_drift():
    """px4-sih followers flown as velocity one period ahead: the autopilot's integral sees only
    h a, a mode near 1 that no formation gain moves; the suggestions judge the rest."""
    r = resolve_profile("px4-sih").response
    assert r.velocity_loop_integral_gain > 0
    K, C = np.array([[20.0]]), np.array([[10.0]])
    lp = stability.follower_loop(K, C, r, velocity_ff_period=0.02)
    assert lp.radius(50.0, 0.24) > 0.9995  # the drift
    assert lp.gain_radius(50.0, 0.24) < 0.995  # the formation's own modes decay
    # softer gains move the formation's modes, not the drift
    soft = stability.follower_loop(0.1 * K, 0.1 * C, r, velocity_ff_period=0.02)
    assert soft.radius(50.0, 0.24) == pytest.approx(lp.radius(50.0, 0.24), abs=1e-5)
    assert soft.gain_radius(50.0, 0.24) != pytest.approx(lp.gain_radius(50.0, 0.24), abs=1e-4)
    # without an integral it is the spectral radius (the same code path: equal to the bit)
    plain = stability.follower_loop(K, C, resolve_profile("arducopter-sitl").response)
    assert plain.gain_radius(50.0, 0.2) == plain.radius(50.0, 0.2)
    # an unstable loop keeps every mode: the same spectral radius, computed once by
    # np.linalg.eig (with vectors) and once by eigvals, so equal to rounding (1e-12 relative)
    hot = stability.follower_loop(5 * K, 5 * C, r, velocity_ff_period=0.02)
    assert hot.radius(50.0, 0.24) > 1.0
    assert hot.gain_radius(50.0, 0.24) == pytest.approx(hot.radius(50.0, 0.24), rel=1e-12)


@pytest.mark.parametrize("profile", ["arducopter-sitl", "px4-sih"])
@pytest.mark.slow
def test_a_ring_of_nine_with_two_anchors_is_told_to_anchor_every_follower(profile):
    """The paper's cluster (a ring of nine, anchors 1 and 5) at the paper's gains behind a real
    loop: no scale of the gains stabilises it; anchoring every follower does, and the
    suggestion's gains pass the check."""
    paper = _mission("sitl/1L9F-40m").replace(
        gamma=(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0),
        gains=dataclasses.replace(_mission("sitl/1L9F-40m").gains, k_s=8.0, c_s=4.0,
                                  k_p=20.0, c_p=10.0))
    prof = resolve_profile(profile)
    tau = inner.delay(prof, 50.0, prof.latency_s).total
    assert inner.loops(paper.M_L, paper.K_F, paper.C_F, prof, 50.0)[1].radius(50.0, tau) > 1.0
    sug = inner.suggest(paper, prof, "follower", 50.0, tau)
    assert sug.gain_scale is None and "anchor every follower (gamma = 1; now 2 of 9)" in sug.text
    s = sug.anchored_scale
    assert s is not None and 0.05 < s < 1.0
    g = paper.gains
    fixed = paper.replace(gamma=(1.0,) * 9, gains=dataclasses.replace(
        g, k_s=g.k_s * s, c_s=g.c_s * s, k_p=g.k_p * s, c_p=g.c_p * s))
    lp = inner.loops(fixed.M_L, fixed.K_F, fixed.C_F, prof, 50.0)[1]
    assert lp.gain_radius(50.0, tau) <= inner.TARGET_RADIUS + 1e-9
    assert lp.radius(50.0, tau) < 1.0


@pytest.mark.slow
def test_the_paper_size_sitl_cluster_flies_on_both_identified_models():
    """missions/sitl/1L9F-40m.toml, flown on 10 PX4 SIH and 10 ArduCopter SITL instances."""
    m = _mission("sitl/1L9F-40m")
    assert m.cluster_size == 10 and min(m.gamma) == 1.0
    for name in ("arducopter-sitl", "px4-sih"):
        rep = run_check(m, resolve_profile(name), trials=1)
        assert rep.ok, (name, [(r.name, r.value) for r in rep.failures])


@pytest.mark.slow
def test_stable_but_slow_gains_are_called_stable_with_their_decay_and_lag():
    """The paper's ring with anchors 1 and 5 at half the paper's gains on arducopter-sitl:
    smaller gains are stable but never decay at the suggestion's target radius. The text says
    so (how slow, what lag that gives), not that no scale stabilises the loop."""
    base = _mission("sitl/1L9F-40m")
    half = base.replace(gamma=(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0),
                        gains=dataclasses.replace(base.gains, k_s=4.0, c_s=4.0, k_p=10.0,
                                                  c_p=10.0))
    prof = resolve_profile("arducopter-sitl")
    tau = inner.delay(prof, 50.0, prof.latency_s).total
    sug = inner.suggest(half, prof, "follower", 50.0, tau)
    assert sug.gain_scale is None
    assert "no scale of the gains" not in sug.text
    assert "the gains are stable, but none decays as fast as the radius 0.995" in sug.text
    assert "time constant" in sug.text and "behind their slots" in sug.text
    s = sug.stable_scale
    assert f"scaled by {s:.3g} or less" in sug.text
    lp = inner.loops(half.M_L, s * half.K_F, s * half.C_F, prof, 50.0)[1]
    assert inner.TARGET_RADIUS < lp.gain_radius(50.0, tau) < 1.0  # stable, and slow
    lp2 = inner.loops(half.M_L, 1.2 * s * half.K_F, 1.2 * s * half.C_F, prof, 50.0)[1]
    assert lp2.radius(50.0, tau) > 1.0  # the scale said is the largest stable one (to 20 %)


def test_slow_text_is_a_decay_rate_and_time_constant():
    assert inner.slow_text(0.99, 50.0) == \
        "radius 0.9900, slowest mode decaying at 0.503 1/s (time constant 1.99 s)"


@pytest.mark.parametrize("profile", ["arducopter-sitl", "px4-sih"])
@pytest.mark.slow
def test_the_paper_allocation_is_stable_with_the_delay_compensated_laws(profile):
    """missions/sitl/1L9F-40m-paper.toml: the ring of nine, anchors 1 and 5, half the paper's
    gains. With [flight] delay_compensation both loops are stable, also with the vehicle's
    dead time and gains 20 % off the predictor's model; without it the follower loop is not.
    At the paper's gains both fail that margin (the cluster diverged on ArduCopter SITL; on
    px4-sih, whose followers' setpoints now carry their predicted velocity, the loop is as
    stiff as the gains say)."""
    from chua_mission.check.static import _stability_checks

    m = _mission("sitl/1L9F-40m-paper")
    assert inner.compensated(m) and m.gamma == (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0)
    assert (m.gains.k_s, m.gains.c_s, m.gains.k_p, m.gains.c_p) == (4.0, 4.0, 10.0, 10.0)
    prof = resolve_profile(profile)
    tau = inner.delay(prof, 50.0, prof.latency_s).total
    rows = {r.key: r for r in _stability_checks(m, prof, 50.0, tau)}
    assert set(rows) == {"stability_leader", "stability_follower", "stability_leader_mismatch",
                         "stability_follower_mismatch"}
    for r in rows.values():
        assert r.status is Status.PASS and r.value < 1.0, (r.key, r.value, r.detail)
    assert "predicted over the delay" in rows["stability_follower"].detail
    paper = m.replace(gains=dataclasses.replace(m.gains, k_s=8.0, c_s=8.0, k_p=20.0, c_p=20.0))
    robust = {r.key: r for r in _stability_checks(paper, prof, 50.0, tau)}
    assert robust["stability_follower"].status is Status.PASS
    r = robust["stability_follower_mismatch"]
    assert r.status is Status.FAIL and 1.0 < r.value < 1.1, r.detail
    flight = dict(m.extensions["flight"], delay_compensation=False)
    off = m.replace(extensions={**m.extensions, "flight": flight})
    assert not inner.compensated(off)
    lp = inner.loops(off.M_L, off.K_F, off.C_F, prof, 50.0)[1]
    assert lp.radius(50.0, tau) > 1.03


def test_a_loop_at_its_bound_is_told_the_gains_that_keep_a_gain_margin():
    """The 0.29-scaled followers of 1L2F-40m-tuned are stable on arducopter-sitl but not with
    their gains doubled (a WARN); the warning names the scale that keeps a gain margin of 2,
    and gains scaled so pass that loop without the warning, while 10 % more do not."""
    import re

    from chua_mission.check.static import _stability_checks

    m, prof = _mission("sitl/1L2F-40m-tuned"), resolve_profile("arducopter-sitl")
    tau = inner.delay(prof, 50.0, prof.latency_s).total

    def follower(mission):
        return next(r for r in _stability_checks(mission, prof, 50.0, tau)
                    if r.key == "stability_follower")

    warn = follower(m)
    assert warn.status is Status.WARN and warn.value < 1.0
    found = re.search(r"for a gain margin of 2: scale K_F and C_F by ([0-9.]+) or less",
                      warn.detail)
    assert found, warn.detail
    s = float(found.group(1))
    assert 0.3 < s < 0.9

    def scaled(x):
        g = m.gains
        return m.replace(gains=dataclasses.replace(g, k_s=g.k_s * x, c_s=g.c_s * x,
                                                   k_p=g.k_p * x, c_p=g.c_p * x))

    assert follower(scaled(s * 0.999)).status is Status.PASS
    assert follower(scaled(s * 1.1)).status is Status.WARN
