"""The agent's own LOCAL_POSITION_NED in plain floats: the same states and the same
non-finite rule as the arrays' functions the ground station uses."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from chua_mission.flight.control.setpoints import mission_states
from chua_mission.flight.onboard.transit import own_states
from chua_mission.flight.vehicle.health import finite_sample, non_finite_rows


def _local(row):
    return SimpleNamespace(**dict(zip(("x", "y", "z", "vx", "vy", "vz"), row, strict=True)))


def test_own_states_are_mission_states_to_the_last_bit():
    rng = np.random.default_rng(3)
    for _ in range(500):
        row = (rng.normal(size=6) * 10.0 ** rng.integers(-3, 4)).tolist()
        row[rng.integers(6)] = rng.choice([0.0, -0.0, row[0]])
        offs = rng.normal(size=(1, 3)) * 100.0
        P, V = own_states(_local(row), offs[0].tolist())
        P0, V0 = mission_states(np.array([row]), offs)
        assert P.tobytes() == P0.tobytes() and V.tobytes() == V0.tobytes()
        assert P.shape == P0.shape == V.shape == (1, 3)


def test_finite_sample_is_the_non_finite_rule():
    for bad in (math.nan, math.inf, -math.inf, None):
        for k in range(6):
            row = [1.0, -2.0, 0.5, 0.0, 3.0, -0.0]
            if bad is not None:
                row[k] = bad
            assert finite_sample(_local(row)) == (non_finite_rows(np.array([row])).size == 0)
    assert finite_sample(_local([1.0] * 6)) and not finite_sample(_local([math.nan] * 6))
