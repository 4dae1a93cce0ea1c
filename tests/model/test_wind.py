"""The wind model (model/wind.py): the gusts' mean, variance and correlation time, the drag
through which the wind acts, and the [wind] table's validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from chua_mission.errors import ConfigError
from chua_mission.model.wind import (
    Gusts,
    Wind,
    drag_disturbance,
    dryden_length_m,
    parse_wind,
    wind_from_table,
)
from chua_mission.tomlfields import Table

DT = 0.02


def _series(wind: Wind, n: int, seed: int = 7) -> np.ndarray:
    g = Gusts(wind, 10.0, seed)
    return np.array([g.step(DT) for _ in range(n)])  # (n, 2) north, east


def test_mean_wind_blows_from_its_direction() -> None:
    w = Wind(speed_m_s=3.0, from_deg=90.0)  # from the east: the air moves west
    n, e = w.mean_ned()
    assert n == pytest.approx(0.0, abs=1e-12) and e == pytest.approx(-3.0)
    s = _series(w, 10)
    assert np.allclose(s, [0.0, -3.0])  # no turbulence: steady


def test_dryden_low_altitude_length_scale() -> None:
    # MIL-F-8785C: L = h / (0.177 + 0.000823 h)^1.2 with h in ft; 1000 ft and up: L = h
    assert dryden_length_m(304.8) == pytest.approx(304.8, rel=1e-3)
    assert dryden_length_m(10.0) == pytest.approx(67.37, rel=1e-3)
    assert Wind(speed_m_s=3.0, turbulence_m_s=1.0).correlation_time_s(10.0) == \
        pytest.approx(67.37 / 3.0, rel=1e-3)


@pytest.mark.parametrize("from_deg", [0.0, 60.0, 225.0])
def test_gust_mean_variance_and_correlation_time(from_deg: float) -> None:
    sigma, length = 1.5, 6.0  # tau = 6 m / 3 m/s = 2 s: 100 000 samples = 1000 tau
    w = Wind(speed_m_s=3.0, from_deg=from_deg, turbulence_m_s=sigma, length_m=length)
    tau = w.correlation_time_s(10.0)
    assert tau == pytest.approx(2.0)
    s = _series(w, 100000)
    gust = s - np.array(w.mean_ned())
    a = math.radians(from_deg)
    along = gust @ np.array([-math.cos(a), -math.sin(a)])
    cross = gust @ np.array([math.sin(a), -math.cos(a)])
    for x in (along, cross):
        # mean within ~3 standard errors of a correlated series (sd * sqrt(2 tau / T))
        assert abs(x.mean()) < 3 * sigma * math.sqrt(2 * tau / (len(x) * DT))
        assert x.std() == pytest.approx(sigma, rel=0.1)  # ~3 standard errors
        lag = int(round(tau / DT))  # autocorrelation at one tau: exp(-1)
        r = np.corrcoef(x[:-lag], x[lag:])[0, 1]
        assert r == pytest.approx(math.exp(-1.0), abs=0.1)
        r2 = np.corrcoef(x[:-2 * lag], x[2 * lag:])[0, 1]
        assert r2 == pytest.approx(math.exp(-2.0), abs=0.1)
    assert abs(np.corrcoef(along, cross)[0, 1]) < 0.1  # independent axes


def test_gusts_are_seeded() -> None:
    w = Wind(speed_m_s=2.0, turbulence_m_s=1.0)
    assert np.array_equal(_series(w, 50, seed=3), _series(w, 50, seed=3))
    assert not np.array_equal(_series(w, 50, seed=3), _series(w, 50, seed=4))


def test_drag_acts_on_the_velocity_relative_to_the_air() -> None:
    k = 0.05
    assert drag_disturbance(0.1, k, [0.0, 0.0, 0.0], (0.0, 0.0)) == (0.0, 0.0)
    assert drag_disturbance(0.1, k, [2.0, -1.0, 0.0], (0.0, 0.0)) == (0.0, 0.0)  # still air
    # at rest in 4 m/s from the north (air moving south): pushed south by k w^2
    assert drag_disturbance(0.0, k, [0.0, 0.0, 0.0], (-4.0, 0.0)) == pytest.approx((-0.8, 0.0))
    # flying with the air at its speed: no relative wind, only the still-air drag removed
    n, e = drag_disturbance(0.0, k, [-4.0, 0.0, 0.0], (-4.0, 0.0))
    assert (n, e) == pytest.approx((-0.8, 0.0))
    # linear drag: c w whatever the vehicle's velocity
    assert drag_disturbance(0.1, 0.0, [1.0, 3.0, 0.0], (-4.0, 2.0)) == pytest.approx((-0.4, 0.2))
    assert drag_disturbance(0.1, k, [0.0, 0.0, 0.0], (0.0, 3.0)) == pytest.approx((0.0, 0.75))
    assert drag_disturbance(0.0, 0.0, [1.0, 1.0, 0.0], (5.0, 5.0)) == (0.0, 0.0)


def test_bad_wind_names_field_and_rule() -> None:
    with pytest.raises(ConfigError, match=r"wind.speed_m_s = -1: must be >= 0"):
        wind_from_table(Table({"speed_m_s": -1}, "wind"))
    with pytest.raises(ConfigError, match=r"wind.from_deg = 400: must be <= 360"):
        wind_from_table(Table({"from_deg": 400}, "wind"))
    with pytest.raises(ConfigError, match=r"wind.gust = 1: is not a known field"):
        wind_from_table(Table({"gust": 1}, "wind"))
    with pytest.raises(ConfigError, match=r"--wind = '3': must be SPEED,FROM_DEG"):
        parse_wind("3")
    with pytest.raises(ConfigError, match=r"--wind = '3,60,-1'.*turbulence_m_s must be >= 0"):
        parse_wind("3,60,-1")
    assert parse_wind("3,60,1,5") == Wind(3.0, 60.0, 1.0, seed=5)
