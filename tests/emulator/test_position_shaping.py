"""An emulated ArduCopter flies to a far position target as ArduCopter's position controller
does: the error becomes a velocity through AC_P_2D's square-root law beyond a / K^2 (it brakes
in time), linearly within it, so the vehicle overshoots a far station by metres, not tens of
them, and in wind settles at it (the linear law at 10 m/s and 2.6 m/s^2 swung about it by tens
of metres)."""

from __future__ import annotations

import math

import pytest

from chua_mission.emulator.config import VehicleConfig
from chua_mission.emulator.control import sqrt_gain
from chua_mission.emulator.vehicle import Vehicle
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.model.wind import CALM, Wind
from chua_mission.profiles import resolve_profile

POS = 3576  # type_mask: position only
DT = 0.02
TARGET = (30.0, -60.0, -10.0)  # 67 m away: an acquisition's far station


def test_sqrt_gain_is_linear_near_the_target_and_brakes_in_time_beyond():
    k, a = 1.0, 2.6
    assert sqrt_gain(1.0, k, a) == k  # within a / k^2 = 2.6 m
    edge = a / k ** 2
    assert sqrt_gain(edge * (1 + 1e-9), k, a) * edge == pytest.approx(k * edge, rel=1e-6)
    e = 40.0  # far: the speed from which a brakes over e - a / (2 k^2)
    assert sqrt_gain(e, k, a) * e == pytest.approx(math.sqrt(2 * a * (e - edge / 2)))
    assert sqrt_gain(e, k, math.inf) == k  # no acceleration limit: the linear law


def _fly(wind: Wind, seconds: float, flavour: str = "ardupilot"):
    v = Vehicle(VehicleConfig(system_id=1, profile=resolve_profile("arducopter-sitl"),
                              flavour=flavour, start_mode="offboard", period_s=DT,
                              initial_position_ned=(0.0, 0.0, -10.0), wind=wind))
    out, ahead = [], []
    dist = math.hypot(TARGET[0], TARGET[1])
    un, ue = TARGET[0] / dist, TARGET[1] / dist
    for i in range(int(round(seconds / DT))):
        msg = mav.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, mav.MAV_FRAME_LOCAL_NED, POS, *TARGET, 0, 0, 0, 0, 0, 0, 0, 0)
        msg._header = mav.MAVLink_header(msg.id, 0, 0, 0, 255, 190)
        v.receive(msg, i * DT)
        v.step()
        out.append(math.hypot(v.position_ned[0] - TARGET[0], v.position_ned[1] - TARGET[1]))
        ahead.append(v.position_ned[0] * un + v.position_ned[1] * ue - dist)  # past the target
    return out, ahead


def test_arducopter_reaches_a_far_station_without_overshoot_in_still_air():
    off, ahead = _fly(CALM, 40.0)
    # the square-root law 3.5 m past it (its loop lags the braking); the linear law 16 m
    assert max(ahead) < 5.0, max(ahead)
    assert off[-1] < 0.05


@pytest.mark.parametrize("wind", [Wind(3.0, 60.0, 1.0), Wind(6.0, 60.0, 2.0)])
def test_arducopter_settles_at_a_far_station_in_wind_and_gusts(wind):
    off, _ = _fly(wind, 60.0)
    assert max(off[-int(20.0 / DT):]) < 0.5, max(off[-int(20.0 / DT):])
