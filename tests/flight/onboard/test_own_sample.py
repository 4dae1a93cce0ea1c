"""A LOCAL_POSITION_NED into the mission frame and the non-finite rule: one set of functions
in plain floats, one vehicle at a time, for an agent's own vehicle and the ground station's
thirty; the same numbers as the arrays' rule of frames.ned_to_enu, to the last bit."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from chua_mission.flight.control.setpoints import mission_states
from chua_mission.flight.vehicle.health import finite_row, sample_row
from chua_mission.mavlink import frames

FIELDS = ("x", "y", "z", "vx", "vy", "vz")


def _local(row):
    return SimpleNamespace(time_boot_ms=1, **dict(zip(FIELDS, row, strict=True)))


def test_mission_states_are_the_arrays_rule_to_the_last_bit():
    rng = np.random.default_rng(3)
    for k in range(300):
        n = (1, 2, 30)[k % 3]
        tel = rng.normal(size=(n, 6)) * 10.0 ** rng.integers(-3, 4, size=(n, 1))
        tel[rng.integers(n), rng.integers(6)] = rng.choice([0.0, -0.0, 1e300])
        offs = rng.normal(size=(n, 3)) * 100.0
        rows = [sample_row(_local(r)) for r in tel.tolist()]
        assert np.array(rows).tobytes() == tel.tobytes()  # the fields in their order
        P, V = mission_states(rows, offs.tolist())
        P0 = frames.ned_to_enu(tel[:, :3]) + offs
        V0 = frames.ned_to_enu(tel[:, 3:])
        assert P.tobytes() == P0.tobytes() and V.tobytes() == V0.tobytes()
        assert P.shape == V.shape == (n, 3) and P.dtype == V.dtype == np.float64


def test_float_swap_is_the_arrays_swap_to_the_last_bit():
    special = [0.0, -0.0, 1.0, -2.5, 1e-310, -1e308, math.inf, -math.inf, math.nan]
    rng = np.random.default_rng(4)
    vs = np.array([[a, b, c] for a in special for b in special[:3] for c in special]
                  + rng.normal(size=(200, 3)).tolist())
    for to_ned, arrays in ((frames.enu_to_ned_floats, frames.enu_to_ned),
                           (frames.ned_to_enu_floats, frames.ned_to_enu)):
        got = np.array([to_ned(*v) for v in vs.tolist()])
        assert got.tobytes() == arrays(vs).tobytes()


def test_finite_row_is_the_non_finite_rule():
    for bad in (math.nan, math.inf, -math.inf, None):
        for k in range(6):
            row = [1.0, -2.0, 0.5, 0.0, 3.0, -0.0]
            if bad is not None:
                row[k] = bad
            assert finite_row(sample_row(_local(row))) == bool(np.isfinite(row).all())
    assert finite_row([1e308] * 6) and not finite_row([math.nan] * 6)
