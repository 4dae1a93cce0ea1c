"""The safety watch marks a vehicle whose telemetry is physically impossible as failed."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from chua_mission.flight.ground import safety
from chua_mission.flight.settings import VehicleFrame
from chua_mission.profiles import resolve_profile


def _flight(samples):
    """A stand-in Flight with one vehicle whose telemetry is the next of ``samples``."""
    tel = SimpleNamespace(local=None)
    f = SimpleNamespace(links={"L1": SimpleNamespace(telemetry=tel)}, plausibility={},
                        limits={}, spec={"L1": SimpleNamespace(
                            profile=resolve_profile("px4-multicopter"))},
                        frames={"L1": VehicleFrame((0.0, 0.0), 0.0)})
    it = iter(samples)

    def advance():  # pos, vel: mission plane (east, north, up); telemetry NED
        ms, pos, vel = next(it)
        (n, e, d), (vn, ve, vd) = (VehicleFrame.to_ned(np.array(v, float)).tolist()
                                   for v in (pos, vel))
        tel.local = SimpleNamespace(time_boot_ms=ms, x=n, y=e, z=d, vx=vn, vy=ve, vz=vd)

    return f, advance


def test_a_position_jump_beyond_the_profile_is_implausible():
    f, advance = _flight([(0, (0, 0, 10), (1, 0, 0)), (20, (0.02, 0, 10), (1, 0, 0)),
                          (40, (500.0, 0, 10), (1, 0, 0))])
    advance()
    assert safety._implausible(f, "L1") is None
    advance()
    assert safety._implausible(f, "L1") is None
    advance()
    why = safety._implausible(f, "L1")
    assert why is not None and "position jumped" in why


def test_non_finite_telemetry_is_implausible_and_an_old_sample_is_not_rechecked():
    f, advance = _flight([(0, (0, 0, 10), (0, 0, 0)), (20, (float("nan"), 0, 10), (0, 0, 0))])
    advance()
    assert safety._implausible(f, "L1") is None
    assert safety._implausible(f, "L1") is None  # same time_boot_ms: nothing new
    advance()
    assert "non-finite" in safety._implausible(f, "L1")
