"""Soft start and finite braking: runs fall inside the derived windows and stop exactly at D."""

import numpy as np
import pytest

from chua_mission.errors import ConfigError
from chua_mission.mission import load_mission, mission_from_dict
from chua_mission.model.oscillator import ChuaParams, state_bank
from chua_mission.model.sampled import _reference_stepper
from chua_mission.model.schedule import (
    RateParams,
    brake_distance_for_deceleration,
    brake_factor,
    brake_integral,
    flyable_windows,
    rate,
    start_factor,
    start_time_for_acceleration,
    windows,
)
from chua_mission.tomlfields import load_toml

CHUA = ChuaParams(15.6, 28.0, -1.143, -0.714, 12.0)


@pytest.fixture(scope="module")
def bank():
    return state_bank(CHUA, (0.7, 0.0, 0.0), 100.0, 40, 50.0, 0.01)


def _run(rp: RateParams, xi0: np.ndarray, T: float = 170.0, dt: float = 0.02):
    """(t, s, sdot) histories of the reference, shapes (K,), (K, trials), (K, trials)."""
    step = _reference_stepper(CHUA, rp, dt)
    xi, s = xi0.copy(), np.zeros(len(xi0))
    ts, ss, sds = [], [], []
    for k in range(int(round(T / dt)) + 1):
        t = k * dt
        ts.append(t)
        ss.append(s)
        sds.append(rate(t, s, xi[:, 0], rp))
        xi, s = step(t, xi, s)
    return np.array(ts), np.array(ss), np.array(sds)


def _first(t, cond):
    idx = np.argmax(cond, axis=0)
    assert cond[idx, np.arange(cond.shape[1])].all(), "level never reached"
    return t[idx]


def test_defaults_reproduce_the_paper():
    paper = RateParams(2.0, 0.5, 2.5, 130.0)
    ext = RateParams(2.0, 0.5, 2.5, 130.0, start_time=0.0, brake_distance=0.0)
    xi1 = np.linspace(-4, 4, 81)
    for t, s in ((0.0, 0.0), (10.0, 129.99), (50.0, 130.0)):
        np.testing.assert_array_equal(rate(t, s, xi1, paper), rate(t, s, xi1, ext))
    # the generalized windows reduce to eq:windows
    w = flyable_windows(paper, 55.0)
    np.testing.assert_allclose(w["entry"], (25.0, 75.0))
    np.testing.assert_allclose(w["arrival"], (130 / 3, 130.0))


def test_shapes():
    x = np.linspace(0, 1, 101)
    for shape in ("linear", "smooth"):
        f = start_factor(x, shape)
        assert f[0] == 0 and f[-1] == 1 and np.all(np.diff(f) >= 0)
        np.testing.assert_allclose(np.trapezoid(f, x), 0.5, atol=1e-4)  # int phi = 1/2
    for shape in ("constant", "smooth"):
        h = brake_factor(x, shape)
        assert h[0] == 0 and h[-1] == 1 and np.all(np.diff(h) > 0)
    assert brake_integral(0.0, "constant") == pytest.approx(2.0)
    # smooth: compare the substituted Gauss rule with a fine midpoint rule away from 0
    y = np.linspace(0.2, 1.0, 200001)
    mid = 0.5 * (y[1:] + y[:-1])
    expect = np.sum(np.diff(y) / brake_factor(mid, "smooth"))
    assert brake_integral(0.2, "smooth") == pytest.approx(expect, rel=1e-6)
    # acceleration/deceleration helpers give the stated peaks at constant rate v_max
    v = 3.0
    d_b = brake_distance_for_deceleration(1.0, v, "smooth")
    yy = np.linspace(1e-6, 1, 200001)
    hh = brake_factor(yy, "smooth")
    peak = (v**2 / d_b) * np.max(hh * np.gradient(hh, yy))
    assert peak == pytest.approx(1.0, rel=1e-3)
    assert start_time_for_acceleration(0.3, v, "smooth") == pytest.approx(15.0)


@pytest.mark.parametrize("start_shape,brake_shape", [("smooth", "smooth"),
                                                     ("linear", "constant")])
@pytest.mark.slow
def test_runs_fall_inside_flyable_windows_and_stop_at_D(bank, start_shape, brake_shape):
    D, R_A, b = 130.0, 55.0, 1.0
    rp = RateParams(2.0, 0.5, 2.5, D, start_time=12.0, start_shape=start_shape,
                    brake_distance=brake_distance_for_deceleration(b, 3.0, brake_shape),
                    brake_shape=brake_shape)
    t, s, sdot = _run(rp, bank[::2])  # 20 distinct oscillator states
    w = windows(rp, R_A)
    T_A = _first(t, s >= D - R_A)
    T_g = _first(t, s >= D - 1e-4)
    dt = t[1]
    assert (T_A >= w["entry"][0] - dt).all() and (T_A <= w["entry"][1] + dt).all()
    assert (T_g >= w["arrival"][0] - dt).all() and (T_g <= w["arrival"][1] + dt).all()
    # the paper's windows do not hold any more: the soft start delays every entry
    assert T_A.min() > (D - R_A) / 3.0
    # stops exactly at D (no overshoot beyond rounding) and the rate is 0 there
    assert np.abs(s[-1] - D).max() < 1e-4
    assert np.abs(sdot[-1]).max() < 1e-3
    # the rate starts at 0 and ramps; the deceleration stays near the set b
    assert (sdot[0] == 0).all()
    acc = np.diff(sdot, axis=0) / dt
    assert -acc.min() < b + 0.15
    assert acc.max() < 1.5 * 3.0 / 12.0 + 0.15


def _paper_dict():
    return load_toml("missions/paper-30.toml")


def test_mission_schedule_fields():
    data = _paper_dict()
    data["schedule"].update(start_acceleration=0.5, brake_deceleration=1.0,
                            brake_shape="constant")
    m = mission_from_dict(data, "x.toml")
    assert m.start_time == pytest.approx(1.5 * 3.0 / 0.5)
    assert m.brake_distance == pytest.approx(0.5 * 9.0 / 1.0)
    assert m.rate_params.brake_shape == "constant"
    assert m.windows["entry"][0] > 25.0
    paper = load_mission("missions/paper-30.toml")
    assert paper.start_time == 0.0 and paper.brake_distance == 0.0


@pytest.mark.parametrize("change,field", [
    ({"start_time": 5.0, "start_acceleration": 1.0}, "schedule.start_acceleration"),
    ({"brake_shape": "abrupt"}, "schedule.brake_shape"),
    ({"brake_distance": 500.0}, "schedule.brake_distance"),
    ({"start_time": -1.0}, "schedule.start_time"),
])
def test_bad_schedule_fields_are_named(change, field):
    data = _paper_dict()
    data["schedule"].update(change)
    with pytest.raises(ConfigError, match=field):
        mission_from_dict(data, "x.toml")
