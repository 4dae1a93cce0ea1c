"""Wind in the emulator (model/wind.py through emulator/control.py): the air pushes a vehicle
through its profile's airframe drag, calm air changes nothing, and the gusts are seeded."""

from __future__ import annotations

import dataclasses
import math

import pytest

from chua_mission.emulator.config import VehicleConfig
from chua_mission.emulator.vehicle import Vehicle
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.model.wind import Wind
from chua_mission.profiles import resolve_profile

ACC = 3135  # type_mask: acceleration only
POS = 3576  # type_mask: position only
DT = 0.02


def _setpoint(target, mask, pos=(0.0, 0.0, -10.0), acc=(0.0, 0.0, 0.0)):
    msg = mav.MAVLink_set_position_target_local_ned_message(
        0, target, 1, mav.MAV_FRAME_LOCAL_NED, mask, *pos, 0, 0, 0, *acc, 0, 0)
    msg._header = mav.MAVLink_header(msg.id, 0, 0, 0, 255, 190)
    return msg


def _fly(wind: Wind, mask: int, seconds: float, drag: float = 0.05, profile="arducopter-sitl"
         ) -> list[tuple[float, float]]:
    prof = dataclasses.replace(resolve_profile(profile), air_drag_per_m=drag)
    v = Vehicle(VehicleConfig(profile=prof, start_mode="offboard", period_s=DT,
                              initial_position_ned=(0.0, 0.0, -10.0), wind=wind))
    out = []
    for i in range(int(round(seconds / DT))):
        v.receive(_setpoint(v.system_id, mask), i * DT)
        v.step()
        out.append((v.position_ned[0], v.position_ned[1]))
    return out


def test_acceleration_only_vehicle_is_blown_downwind_by_drag() -> None:
    # zero acceleration commanded, 4 m/s from the north: the drag k w^2 = 0.8 m/s^2 pushes it
    # south, less as it picks up speed and the air's speed relative to it falls
    path = _fly(Wind(speed_m_s=4.0, from_deg=0.0), ACC, 1.0)
    assert all(e == pytest.approx(0.0, abs=1e-9) for _, e in path)
    assert path[4][0] == pytest.approx(-0.5 * 0.8 * 0.1 ** 2, rel=0.1)  # a t^2 / 2 at 0.1 s
    assert -0.4 < path[-1][0] < -0.3  # after 1 s: less than 0.8 t^2 / 2
    speed = (path[-1][0] - path[-2][0]) / DT
    assert -0.8 < speed < -0.6


def test_position_hold_leans_into_the_wind() -> None:
    # a position target closed by the identified loop (no integral): a steady offset
    # downwind of d / (k K_P); from the east (90 deg) the air moves west
    k = resolve_profile("arducopter-sitl").response.velocity_loop_gain
    path = _fly(Wind(speed_m_s=4.0, from_deg=90.0), POS, 20.0)
    n, e = path[-1]
    assert n == pytest.approx(0.0, abs=1e-6)
    assert e == pytest.approx(-0.05 * 16.0 / (k * 1.0), rel=0.05)


def test_calm_air_is_the_same_flight_to_the_last_digit() -> None:
    a = _fly(Wind(), ACC, 3.0)
    b = _fly(Wind(speed_m_s=5.0, from_deg=30.0, turbulence_m_s=1.0), ACC, 3.0, drag=0.0)
    assert a == b == [(0.0, 0.0)] * len(a)


def test_turbulence_is_seeded_per_vehicle() -> None:
    w = Wind(speed_m_s=3.0, from_deg=60.0, turbulence_m_s=1.0, seed=4, length_m=3.0)
    a, b = _fly(w, POS, 5.0), _fly(w, POS, 5.0)
    c = _fly(dataclasses.replace(w, seed=5), POS, 5.0)
    assert a == b and a != c
    steady = _fly(dataclasses.replace(w, turbulence_m_s=0.0), POS, 5.0)
    assert max(math.dist(p, q) for p, q in zip(a, steady, strict=True)) > 0.01
