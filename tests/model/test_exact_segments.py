"""The sampled-data run's exact segment of the loop with a velocity integral and a position
target (check: tracking leaders behind PX4's PID) against a fine Euler integration."""

from __future__ import annotations

import numpy as np
import pytest

from chua_mission.model.exact_segments import LoopSegment, first_order


@pytest.mark.parametrize("ki,kp", [(0.0, 0.0), (0.3, 0.0), (0.0, 1.8), (0.3, 1.8)])
def test_segment_is_the_exact_solution(ki, kp):
    k, c, T = 2.0, 0.9, 0.02
    x, v, integ, u, xt, f = 0.3, -0.4, 0.05, 1.2, 0.8, 0.25
    got = LoopSegment(k, ki, c, kp)(x, v, integ, u, xt, f, T)
    n = 20000
    dt = T / n
    for _ in range(n):  # Euler, fine enough for 1e-6
        uc = u + kp * (xt - x)
        x, v, integ = x + v * dt, v + (k * (uc - v) + ki * integ - c * v + f) * dt, \
            integ + (uc - v) * dt
    assert np.allclose(got, (x, v, integ), atol=2e-6), (got, (x, v, integ))


def test_without_integral_and_target_it_is_the_first_order_closed_form():
    k, c, T = 2.0, 0.9, 0.037
    x, v, integ = LoopSegment(k, 0.0, c)(0.3, -0.4, 0.0, 1.2, 0.0, 0.25, T)
    want = first_order(np.array(0.3), np.array(-0.4), k + c, k * 1.2 + 0.25, T)
    assert (x, v) == pytest.approx(want, abs=1e-12)
