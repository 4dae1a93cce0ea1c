"""The airframe drag fit of ``chua-mission identify`` (model/wind.fit_drag) and the lean it
reads (mavlink/frames.tilt_acceleration_ned)."""

from __future__ import annotations

import math
import random

import pytest

from chua_mission.mavlink.frames import G0, tilt_acceleration_ned
from chua_mission.model.wind import Gusts, Wind, fit_drag


def _thrust(c: float, k: float, r: tuple[float, float]) -> tuple[float, float]:
    s = math.hypot(*r)
    return c * r[0] + k * s * r[0], c * r[1] + k * s * r[1]


def test_the_fit_recovers_linear_and_quadratic_drag_exactly():
    rs = [(3.0, 5.2), (2.0, 3.46), (4.0, 6.9)]
    fit = fit_drag([(*r, *_thrust(0.084, 0.0081, r)) for r in rs])
    assert fit.per_s == pytest.approx(0.084, abs=1e-9)
    assert fit.per_m == pytest.approx(0.0081, abs=1e-9)
    assert fit.rms_m_s2 < 1e-9


def test_the_turbulence_term_takes_the_mean_over_the_gusts():
    """Window means of c r + k |r| r over Gauss-Markov gusts of 2 m/s: the second-order
    correction brings k back; the naive fit (no turbulence) overestimates it."""
    c, k, windows = 0.08, 0.01, []
    for speed in (4.0, 6.0, 8.0):
        g = Gusts(Wind(speed_m_s=speed, from_deg=0.0, turbulence_m_s=2.0, length_m=5.0),
                  10.0, seed=int(speed))
        sn = se = 0.0
        n = 40000
        for _ in range(n):
            wn, we = g.step(0.1)
            an, ae = _thrust(c, k, (-wn, -we))
            sn, se = sn + an, se + ae
        windows.append((speed, 0.0, sn / n, se / n))  # r = -mean wind = (speed, 0)
    fit = fit_drag(windows, turbulence_m_s=2.0)
    assert fit.per_m == pytest.approx(k, rel=0.1)
    assert fit.per_s == pytest.approx(c, abs=0.015)
    naive = fit_drag(windows)
    assert abs(naive.per_m - k) > abs(fit.per_m - k)


def test_one_airspeed_is_refused_and_the_result_stays_nonnegative():
    with pytest.raises(ValueError, match="two or more airspeeds"):
        fit_drag([(3.0, 0.0, 0.3, 0.0), (0.0, 0.0, 0.0, 0.0), (-3.0, 0.0, -0.3, 0.0)])
    rng = random.Random(1)
    fit = fit_drag([(s, 0.0, 0.1 * s + rng.gauss(0, 0.01) - 0.02 * s * s, 0.0)
                    for s in (2.0, 4.0, 6.0)])
    assert fit.per_s >= 0 and fit.per_m >= 0


@pytest.mark.parametrize("yaw", [0.0, 1.0, -2.5])
def test_the_lean_gives_the_emulators_thrust_back(yaw):
    """frames.tilt_acceleration_ned inverts the emulator's ATTITUDE (emulator/telemetry)."""
    from types import SimpleNamespace

    from chua_mission.emulator.telemetry import Telemetry

    prof = SimpleNamespace(air_drag_per_s=0.1, air_drag_per_m=0.01)
    fake = SimpleNamespace(body=SimpleNamespace(a=[0.4, -0.9, 0.0], v=[2.0, 0.0, 0.0]),
                           air=(-1.0, 0.0), profile=prof, armed=True, landed=False, yaw=yaw)
    roll, pitch = Telemetry._tilt(fake)
    an, ae = tilt_acceleration_ned(roll, pitch, yaw)
    # 3 m/s through the air: the thrust carries (0.1 + 0.03) 3 = 0.39 m/s^2 of drag
    assert (an, ae) == pytest.approx((0.79, -0.9), abs=1e-12)
    fake.landed = True
    assert tilt_acceleration_ned(*Telemetry._tilt(fake), yaw) == pytest.approx((0.4, -0.9))
    assert G0 == pytest.approx(9.80665)
