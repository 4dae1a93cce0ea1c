"""Sampled-data stability (ZOH + latency): closed forms, and agreement with the simulated loop."""

import math
import re

import numpy as np
import pytest

from chua_mission.check.loop_matrices import closed_loop_matrix, spectral_radius
from chua_mission.check.stability import (
    Loop,
    analyse,
    follower_loop,
    leader_loop,
    lowest_stable_rate,
)
from chua_mission.mission import load_mission
from chua_mission.model.sampled import SampledSetup, simulate_sampled
from chua_mission.model.schedule import RateParams
from chua_mission.model.trials import draw_ensemble


def _integrator(mu: float) -> Loop:
    return Loop("scalar", np.zeros((1, 1)), np.eye(1), np.array([[mu]]))


def test_scalar_integrator_closed_forms():
    mu, h = 10.0, 0.05
    loop = _integrator(mu)
    # no delay: x+ = (1 - mu h) x
    assert loop.radius(1 / h, 0.0) == pytest.approx(abs(1 - mu * h))
    # one full period of delay: z^2 - z + mu h = 0
    roots = np.roots([1.0, -1.0, mu * h])
    assert loop.radius(1 / h, h) == pytest.approx(np.abs(roots).max())
    # fractional delay tau' = 0.4 h: z^2 - (1 - mu (h - tau')) z + mu tau' = 0
    tp = 0.4 * h
    roots = np.roots([1.0, -(1 - mu * (h - tp)), mu * tp])
    assert loop.radius(1 / h, tp) == pytest.approx(np.abs(roots).max())
    # two and a half periods: the augmented state has d + 1 = 3 past inputs
    Z = closed_loop_matrix(loop.A, loop.B, loop.F, h, 2.5 * h)
    assert Z.shape == (4, 4)
    # stability limits: mu h < 2 without delay, < 1 with one period of delay
    assert lowest_stable_rate(loop, 0.0) == pytest.approx(mu / 2, rel=1e-2)
    assert spectral_radius(closed_loop_matrix(loop.A, loop.B, loop.F, 1 / 4.9, 0.0)) > 1


def test_double_integrator_matches_exact_discretization():
    k, c, h = 4.0, 3.0, 0.1
    loop = follower_loop(np.array([[k]]), np.array([[c]]))
    Phi = np.array([[1, h], [0, 1]])
    G = np.array([[h * h / 2], [h]])
    Z = Phi - G @ np.array([[k, c]])
    assert loop.radius(1 / h, 0.0) == pytest.approx(np.abs(np.linalg.eigvals(Z)).max())
    # continuous abscissa of s^2 + c s + k
    assert loop.continuous_abscissa() == pytest.approx(np.roots([1, c, k]).real.max())


@pytest.fixture(scope="module")
def paper():
    return load_mission("missions/paper-30.toml")


def test_paper_follower_loop_numbers(paper):
    a = analyse(follower_loop(paper.K_F, paper.C_F), 50.0, 0.02)
    assert a.stable and not a.has_margin  # stable at PX4's 50 Hz / 20 ms, no 6 dB margin
    assert math.isinf(a.f_margin_hz)
    assert 5.0 < a.f_stable_hz < 20.0
    assert np.linalg.eigvalsh(paper.C_F).max() == pytest.approx(41.76, abs=0.01)
    b = analyse(leader_loop(paper.M_L), 50.0, 0.02)
    assert b.stable and b.has_margin


def _setup(mission, trials=2):
    init, _ = draw_ensemble(mission, trials)
    from chua_mission.model.formation import route
    p_s, u = route(mission.goal_array, mission.D, init.bearing)
    rp = RateParams(mission.v0, init.kappa, mission.B1, mission.D)
    return SampledSetup(mission.oscillator, rp, init.xi0, p_s, u, mission.sigma_array,
                        mission.rho_array, mission.M_L, mission.K_F, mission.C_F,
                        init.leader_pos, init.follower_pos, init.follower_vel)


@pytest.mark.parametrize("latency", [0.0, 0.02])
@pytest.mark.slow
def test_follower_stability_agrees_with_sampled_simulation(paper, latency):
    loop = follower_loop(paper.K_F, paper.C_F)
    f_crit = lowest_stable_rate(loop, latency)
    setup = _setup(paper)
    for f, stable in ((0.8 * f_crit, False), (1.25 * f_crit, True)):
        assert (loop.radius(f, latency) < 1) == stable
        with np.errstate(all="ignore"):
            run = simulate_sampled(setup, 30.0, f, latency, separation=False)
        e0, e_end = run.follower_err[0].max(), run.follower_err[-1]
        if stable:
            assert np.all(e_end < e0), (f, e_end)
        else:
            assert not np.all(np.isfinite(e_end) & (e_end < 10 * e0)), (f, e_end)


@pytest.mark.slow
def test_leader_stability_agrees_with_sampled_simulation(paper):
    loop = leader_loop(paper.M_L)
    f_crit = lowest_stable_rate(loop, 0.0)
    assert f_crit == pytest.approx(np.linalg.eigvalsh(paper.M_L).max() / 2, rel=1e-2)
    setup = _setup(paper)
    with np.errstate(all="ignore"):
        bad = simulate_sampled(setup, 60.0, 0.8 * f_crit, 0.0, separation=False)
        good = simulate_sampled(setup, 60.0, 1.25 * f_crit, 0.0, separation=False)
    assert np.all(bad.leader_err[-1] > 10 * bad.leader_err[0])
    assert np.all(good.leader_err[-1] < good.leader_err[0])


@pytest.mark.slow
def test_sampled_loop_tends_to_the_ideal_equations(paper):
    from chua_mission.model.simulation import simulate

    init, _ = draw_ensemble(paper, 1)
    ideal = simulate(paper, init, T=20.0, record_every=1)
    setup = _setup(paper, 1)
    gaps = []
    for f in (50.0, 400.0):
        run = simulate_sampled(setup, 20.0, f, 0.0, separation=False)
        on_grid = np.abs(run.t / paper.dt - np.rint(run.t / paper.dt)) < 1e-6
        idx = np.rint(run.t[on_grid] / paper.dt).astype(int)
        gaps.append(np.abs(run.follower_err[on_grid, 0] - ideal.follower_err[0, idx]).max())
        np.testing.assert_allclose(run.s[on_grid, 0], ideal.s[0, idx], atol=1e-6)
    assert gaps[1] < gaps[0] / 4  # first order in the sampling period
    assert gaps[1] < 0.02 * ideal.follower_err[0].max()


def _ring_matrices(ks, cs, kp, cp, anchors=(0, 4), n=9):
    """K_F, C_F of a ring of n followers with the given anchors (eq:follower_state)."""
    L = 2 * np.eye(n) - np.roll(np.eye(n), 1, axis=1) - np.roll(np.eye(n), -1, axis=1)
    G = np.diag([1.0 if i in anchors else 0.0 for i in range(n)])
    return ks * L + kp * G, cs * L + cp * G


@pytest.mark.parametrize("gains,decoupled", [
    ((8.0, 4.0, 20.0, 10.0), True),  # k_s / c_s = k_p / c_p: K_F and C_F commute
    ((8.0, 8.0, 20.0, 20.0), True),  # the paper's
    ((8.0, 3.0, 20.0, 10.0), False),  # they do not: the full matrix
])
@pytest.mark.slow
def test_per_mode_radii_are_the_full_matrices(gains, decoupled, monkeypatch):
    """The per-graph-mode eigenvalue problems give the full matrix's radii (to rounding)."""
    from chua_mission.check import stability
    from chua_mission.profiles import resolve_profile

    monkeypatch.setattr(stability, "FULL_UP_TO", 0)  # decouple whatever the size
    K, C = _ring_matrices(*gains)
    M_L = np.array([[1.0, -0.5, 0.0], [-0.5, 1.0, -0.5], [0.0, -0.5, 0.5]])
    r = resolve_profile("px4-sih").response
    loops = [follower_loop(K, C, r, velocity_ff_period=0.02), follower_loop(K, C, r),
             follower_loop(K, C), leader_loop(M_L, 3.7, 1.3, 0.5, 1.8),
             # the laws on predicted states: the whole loop matrix projected on the modes
             follower_loop(K, C, r, 0.02, predictor=True, extra_delay_s=0.01,
                           compensated=True),
             follower_loop(K, C, r, predictor=True)]
    for lp in loops:
        for rate, tau, gain in [(50.0, 0.1, 1.0), (50.0, 0.07, 2.0), (80.0, 0.05, 0.7)]:
            assert (lp.mode_matrices(rate, tau, gain) is not None) == (
                decoupled or lp.name == "leader")
            fast = (lp.radius(rate, tau, gain), lp.gain_radius(rate, tau, gain))
            monkeypatch.setattr(stability, "DECOUPLE_MODES", False)
            full = (lp.radius(rate, tau, gain), lp.gain_radius(rate, tau, gain))
            monkeypatch.setattr(stability, "DECOUPLE_MODES", True)
            assert fast == pytest.approx(full, rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("velocity_ff", [False, True])
def test_the_tilt_lag_adds_a_first_order_to_the_plant(velocity_ff):
    """One follower, k_p 3, k_d 2, behind a loop whose acceleration lags by T: the lagged
    loop's continuous closed-loop poles are the roots of T s^3 + (1 + c T) s^2 + (c + g k_d)
    s + g k_p (acceleration only: g = g_acc, c = c_acc; velocity one period ahead with the
    acceleration as feedforward: g = k h + g_ff, c the drag), and without the lag those of
    s^2 + (c + g k_d) s + g k_p."""
    from chua_mission.model.response import ResponseModel

    kp, kd, T = 3.0, 2.0, 0.15
    r = ResponseModel(velocity_loop_gain=3.0, drag_per_s=0.5, acceleration_ff_gain=0.9,
                      acceleration_gain=1.1, acceleration_lag_s=T)
    h = 0.02 if velocity_ff else None
    K, C = np.array([[kp]]), np.array([[kd]])
    lagged = follower_loop(K, C, r, h)
    plain = follower_loop(K, C, ResponseModel(**{**r.__dict__, "acceleration_lag_s": 0.0}), h)
    assert lagged.A.shape[0] == plain.A.shape[0] + 1
    F = lagged.feedback(1.0 / h if h else math.inf)
    poles = np.sort_complex(np.linalg.eigvals(lagged.A - lagged.B @ F))
    if velocity_ff:  # o = k (v_sp - v) + g_ff a, v_sp = v + h a, a = -kp e - kd v
        g, c = r.velocity_loop_gain * h + r.acceleration_ff_gain, r.drag_per_s
    else:
        g, c = r.acceleration_gain, r.acc_drag
    want = np.sort_complex(np.roots([T, 1.0 + c * T, c + g * kd, g * kp]))
    np.testing.assert_allclose(poles, want, rtol=1e-9, atol=1e-9)
    poles = np.sort_complex(np.linalg.eigvals(plain.A - plain.B @ plain.feedback(
        1.0 / h if h else math.inf)))
    want = np.sort_complex(np.roots([1.0, c + g * kd, g * kp]))
    np.testing.assert_allclose(poles, want, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize(("gains", "runs_away"), [((8.0, 2.5, 20.0, 6.0), True),
                                                  ((8.0, 3.0, 20.0, 6.0), True),
                                                  ((6.0, 3.0, 15.0, 7.5), False),
                                                  ((4.0, 4.0, 10.0, 10.0), False)])
def test_a_tilt_lag_rings_the_stiff_ring_as_px4_sih_did(gains, runs_away, tmp_path):
    """The paper's ring of nine with anchors 1 and 5, delay-compensated, behind `px4-sih`'s
    identified loop with a 0.15 s tilt lag added to the plant (the predictor kept lag-free,
    as flown): the gains that ran away on 10 PX4 SIH at 3.3 Hz (docs/vehicle-models.md) have an
    unstable mode at 3.3-3.7 Hz, those that flew have none; without the lag all are stable."""
    import dataclasses
    from pathlib import Path

    from chua_mission.check.inner import delay
    from chua_mission.profiles import resolve_profile

    path = Path(__file__).resolve().parents[2] / "missions" / "sitl" / "1L9F-40m-paper-stiff.toml"
    text = path.read_text()
    for key, value in zip(("k_s", "c_s", "k_p", "c_p"), gains, strict=True):
        text = re.sub(rf"^{key} = [0-9.]+", f"{key} = {value}", text, flags=re.M)
    (tmp_path / "ring.toml").write_text(text)
    m = load_mission(tmp_path / "ring.toml")
    prof = resolve_profile("px4-sih")
    r, tau = prof.response, delay(prof, 50.0, prof.latency_s).total
    lagged = dataclasses.replace(r, acceleration_lag_s=0.15)
    for plant, unstable in ((r, False), (lagged, runs_away)):
        loop = follower_loop(m.K_F, m.C_F, plant, 0.02, predictor=r, compensated=True)
        ev = np.linalg.eigvals(loop.matrix(50.0, tau))
        ring = ev[np.abs(np.angle(ev)) > 2 * math.pi * 0.02 * 2.0]  # modes above 2 Hz
        worst = ring[np.argmax(np.abs(ring))]
        assert (abs(worst) > 1.0) == unstable, (plant.acceleration_lag_s, abs(worst))
        if unstable:
            assert 3.3 <= abs(np.angle(worst)) / (2 * math.pi * 0.02) <= 3.7
