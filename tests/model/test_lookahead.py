"""The predictor of the delay-compensated laws (model/lookahead.py): exact for its own model,
close for the emulator's identified inner loops, and the check's matrices agree with it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from chua_mission.check import stability
from chua_mission.emulator.dynamics import InnerLoop, Limits, PointMass
from chua_mission.model.lookahead import (
    AxisModel,
    Lookahead,
    axis_model,
    drag_feedforward,
    history_length,
    predict,
    segments,
    timed_segments,
)
from chua_mission.profiles import resolve_profile


def test_segments_cover_the_horizon_with_the_commands_that_act_in_it():
    segs = segments(0.05, 0.02)  # commands sent 3, 2, 1 periods before act from -0.01 ...
    assert [j for _, j in segs] == [3, 2, 1]
    assert [round(t, 12) for t, _ in segs] == [0.01, 0.02, 0.02]
    assert sum(t for t, _ in segs) == pytest.approx(0.05)
    assert segments(0.0, 0.02) == [] and history_length(0.04, 0.02) == 2
    with pytest.raises(ValueError, match="horizon_s >= 0"):
        segments(-1.0, 0.02)


def _euler(x, v, past, g, lam, horizon, h, dt=1e-5):
    """Fine integration of x' = v, v' = g u - lam v with the held past commands."""
    t = 0.0
    for length, j in segments(horizon, h):
        u = past[j - 1]
        for _ in range(int(round(length / dt))):
            v = v + dt * (g * u - lam * v)
            x = x + dt * v
        t += length
    return x, v


@pytest.mark.parametrize("g,lam", [(1.0, 0.0), (0.93, 1.337), (5.085, 5.085)])
def test_prediction_is_the_exact_solution_of_its_model(g, lam):
    rng = np.random.default_rng(3)
    past = rng.normal(size=(12, 1, 2))
    x, v = np.array([[1.0, -2.0]]), np.array([[0.5, 0.25]])
    model = AxisModel(np.array([g]), np.array([lam]), np.zeros(1))
    xp, vp = predict(x, v, past, model, 0.23, 0.02)
    xe, ve = _euler(x, v, past, g, lam, 0.23, 0.02)
    assert np.allclose(xp, xe, atol=1e-4) and np.allclose(vp, ve, atol=1e-4)


def test_kinematic_agents_move_at_their_command_and_the_runner_keeps_its_history():
    model = AxisModel(np.array([1.0, 1.0]), np.array([math.inf, 0.0]), np.zeros(2))
    look = Lookahead(model, np.array([0.04, 0.04]), 0.02)
    assert look.past.shape[1:] == (2, 2) and look.past.shape[0] >= 2
    look.sent(np.array([[1.0, 0.0], [1.0, 0.0]]))  # two periods before the next sample
    look.sent(np.array([[2.0, 0.0], [2.0, 0.0]]))  # one period before
    xp, vp = look.predict(np.zeros((2, 2)), np.zeros((2, 2)))
    assert xp[0, 0] == pytest.approx(0.02 * 1.0 + 0.02 * 2.0) and vp[0, 0] == 2.0
    assert vp[1, 0] == pytest.approx(0.02 * 1.0 + 0.02 * 2.0)  # double integrator
    mixed = Lookahead(model, np.array([0.02, 0.04]), 0.02)
    mixed.sent(np.ones((2, 2)))
    mixed.sent(2 * np.ones((2, 2)))
    xm, _ = mixed.predict(np.zeros((2, 2)), np.zeros((2, 2)))
    assert xm[0, 0] == pytest.approx(0.02 * 2.0) and xm[1, 0] == pytest.approx(xp[1, 0])


def _emulated(profile_name: str, velocity_ff: bool, steps: int = 1500,
              compensated: bool = False, lag: float = 0.0, modelled: bool = True,
              fast: float = 0.0):
    """One follower axis behind the emulator's identified inner loop (50 Hz), driven by a
    law-like acceleration command; the predictor's error over the dead time. ``compensated``:
    the setpoint carries the predicted velocity and the drag at it (flight/control/setpoints.py);
    ``lag``: the vehicle's tilt lag, s (``modelled``: the predictor's too); ``fast``: m/s^2 of
    a 3.2 Hz part in the command (the ringing of docs/vehicle-models.md)."""
    import dataclasses

    prof = resolve_profile(profile_name)
    r = dataclasses.replace(prof.response, acceleration_lag_s=lag)
    h = 0.02
    loop, pm = InnerLoop(r, h), PointMass((0.0, 0.0, -10.0), (0.0, 0.0, 0.0))
    look = Lookahead(AxisModel.of([axis_model(r, False, h, velocity_ff,
                                              compensated=compensated)]),
                     np.array([r.dead_time_s]), h,
                     lag_s=np.array([lag if modelled else 0.0]))
    drag = drag_feedforward(r, velocity_ff)
    d = int(round(r.dead_time_s / h))
    xs, vs, preds = [], [], []
    for k in range(steps):
        t = k * h
        x, v = pm.p[0], pm.v[0]
        xs.append(x)
        vs.append(v)
        preds.append(look.predict(np.array([[x, 0.0]]), np.array([[v, 0.0]])))
        a = 0.8 * math.sin(0.9 * t) + 0.5 * math.sin(2.3 * t + 1.0) + \
            fast * math.sin(20.0 * t)  # m/s^2
        look.sent(np.array([[a, 0.0]]))
        vc = preds[-1][1][0, 0] if compensated else v  # the velocity the setpoint carries
        vcmd = vc + h * a if velocity_ff else None
        a_sp = a + drag * vc if compensated else a
        an, ae = loop.horizontal(vcmd, None if velocity_ff else None, a_sp, 0.0, pm.v)
        pm.step_acceleration(an, ae, 0.0, h, Limits())
    xs, vs = np.array(xs), np.array(vs)
    px = np.array([p[0][0, 0] for p in preds])
    pv = np.array([p[1][0, 0] for p in preds])
    sl = slice(100, steps - d)  # after the start, where the future is known
    fut = slice(100 + d, steps)
    err_x = np.sqrt(np.mean((px[sl] - xs[fut]) ** 2))
    err_v = np.sqrt(np.mean((pv[sl] - vs[fut]) ** 2))
    raw_x = np.sqrt(np.mean((xs[sl] - xs[fut]) ** 2))  # the sampled state, unpredicted
    raw_v = np.sqrt(np.mean((vs[sl] - vs[fut]) ** 2))
    return err_x, err_v, raw_x, raw_v


@pytest.mark.parametrize("profile,ff", [("arducopter-sitl", False), ("px4-sih", True)])
def test_the_prediction_over_the_dead_time_matches_the_emulated_identified_vehicle(profile, ff):
    """The emulator flies the full identified model (acceleration and jerk limits, PX4's
    velocity integral); the predictor its linear first-order part. Over the dead time the
    predicted state is far closer to the vehicle's than the sampled one."""
    err_x, err_v, raw_x, raw_v = _emulated(profile, ff)
    assert err_x < 0.01 and err_v < 0.05, (err_x, err_v)
    assert err_x < 0.1 * raw_x and err_v < 0.1 * raw_v, (err_x, raw_x, err_v, raw_v)


@pytest.mark.parametrize("profile,ff", [("arducopter-sitl", False), ("px4-sih", True)])
def test_the_compensated_carriage_makes_the_vehicle_the_predictors_double_integrator(profile,
                                                                                    ff):
    """With the setpoint carrying the predicted velocity and the identified drag at it, the
    predictor's model is a double integrator of gain g (k h + g_ff on PX4 SIH's velocity one
    period ahead): over the dead time it stays as close to the emulated identified vehicle
    (limits, PX4's velocity integral, 1.34 1/s of drag) as the first-order model was."""
    err_x, err_v, raw_x, raw_v = _emulated(profile, ff, compensated=True)
    assert err_x < 0.01 and err_v < 0.05, (err_x, err_v)
    assert err_x < 0.1 * raw_x and err_v < 0.1 * raw_v, (err_x, raw_x, err_v, raw_v)
    g, lam, kv = axis_model(resolve_profile(profile).response, False, 0.02, ff,
                            compensated=True)
    assert lam == 0.0 and kv == 0.0 and g > 0.9


def test_the_prediction_models_the_tilt_lag_of_a_compensated_follower():
    """PX4 SIH's follower form behind a 0.15 s tilt lag, commanded with a 3.2 Hz part: the
    predictor that models the lag (its acceleration carried sample to sample) stays within
    1 cm and 5 cm/s of the emulated vehicle over the dead time; the one that does not model
    it is over 2.5 times farther off in velocity (measured: 0.010 against 0.034 m/s)."""
    err_x, err_v, raw_x, raw_v = _emulated("px4-sih", True, compensated=True, lag=0.15,
                                           fast=0.5)
    assert err_x < 0.01 and err_v < 0.05, (err_x, err_v)
    _, blind_v, _, _ = _emulated("px4-sih", True, compensated=True, lag=0.15, modelled=False,
                                 fast=0.5)
    assert blind_v > 2.5 * err_v, (blind_v, err_v)


def test_a_perfect_predictor_of_a_lagged_plant_leaves_the_delay_free_loop_and_its_estimate():
    """Followers behind a drag-free loop with a 0.15 s tilt lag, predicted over a 0.2 s delay
    by their own model: the one-period matrix has the delay-free lagged loop's eigenvalues,
    the predictor's acceleration estimate's own e^(-h/T) (twice: two followers), and the rest
    far inside them."""
    from chua_mission.model.response import ResponseModel

    K, C = np.array([[4.0, -2.0], [-2.0, 14.0]]), np.array([[4.0, -2.0], [-2.0, 14.0]])
    r = ResponseModel(velocity_loop_gain=3.0, acceleration_gain=0.9, acceleration_lag_s=0.15)
    free = np.sort(np.abs(np.linalg.eigvals(stability.follower_loop(K, C, r).matrix(50.0, 0.0))))
    pred = stability.follower_loop(K, C, r, predictor=True, compensated=True)
    got = np.sort(np.abs(np.linalg.eigvals(pred.matrix(50.0, 0.2))))[::-1]
    want = np.sort(np.r_[free[free > 0.5], [math.exp(-0.02 / 0.15)] * 2])[::-1]
    np.testing.assert_allclose(got[:want.size], want, atol=1e-9)
    assert got[want.size] < 0.2
    assert stability.follower_loop(K, C, r).radius(50.0, 0.2) > 1.0  # unpredicted: unstable


def test_a_predicted_loop_with_no_horizon_is_the_plain_loop_and_a_perfect_one_undoes_the_delay():
    K, C = np.array([[4.0, -2.0], [-2.0, 14.0]]), np.array([[4.0, -2.0], [-2.0, 14.0]])
    plain = stability.follower_loop(K, C)
    pred = stability.follower_loop(K, C, predictor=True)
    assert pred.radius(50.0, 0.0) == pytest.approx(plain.radius(50.0, 0.0), abs=1e-12)
    # double integrators: predicting over the whole delay gives the delay-free loop's modes
    assert plain.radius(50.0, 0.2) > 1.0
    assert pred.radius(50.0, 0.2) == pytest.approx(plain.radius(50.0, 0.0), abs=1e-9)
    lead = stability.leader_loop(np.array([[0.5]]), predictor=True)
    assert lead.radius(50.0, 0.3) == pytest.approx(
        stability.leader_loop(np.array([[0.5]])).radius(50.0, 0.0), abs=1e-9)


def test_timed_segments_hold_a_late_ticks_command_longer():
    # evenly sent every 20 ms: the same segments as the period gives
    times = -0.02 * np.arange(1, 13)
    timed = timed_segments(times, 0.0, 0.02, 0.18)
    assert [(round(a, 9), j) for a, j in timed] == \
        [(round(a, 9), j) for a, j in segments(0.2, 0.02)]
    # the last tick came 50 ms late: the command before it acted those 50 ms longer
    late = np.concatenate([[-0.07], -0.07 - 0.02 * np.arange(1, 12)])
    segs = timed_segments(late, 0.0, 0.02, 0.18)
    assert sum(a for a, _ in segs) == pytest.approx(0.2)
    assert dict((j, round(a, 9)) for a, j in segs)[1] == pytest.approx(0.07)
    look = Lookahead(AxisModel.of([(1.0, 0.0, 0.0)]), np.array([0.2]), 0.02, np.array([0.18]))
    for k, u in enumerate([1.0, 1.0, 2.0]):
        look.predict(np.zeros((1, 2)), np.zeros((1, 2)), 0.02 * k)
        look.sent(np.array([[u, 0.0]]), 0.02 * k)
    _, v_even = look.predict(np.zeros((1, 2)), np.zeros((1, 2)), 0.06)
    _, v_late = look.predict(np.zeros((1, 2)), np.zeros((1, 2)), 0.2)
    # the sample at 0.06 is valid at 0.04; the commands act from 0.18, 0.20, 0.22
    assert v_even[0, 0] == pytest.approx(0.02 * 1.0 + 0.02 * 1.0 + 0.02 * 2.0)
    # a tick at 0.2 (no command since 0.04): the last one acts all of [0.22, 0.38)
    assert v_late[0, 0] == pytest.approx(0.02 * 1.0 + 0.02 * 1.0 + 0.16 * 2.0)
