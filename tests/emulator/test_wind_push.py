"""Wind in the emulator (model/wind.py through emulator/control.py): the air pushes a vehicle
through its profile's airframe drag; ArduCopter holds against it with the PID around the target
it shapes from every setpoint (an acceleration-only one too), PX4 only through its identified
loop; calm air changes nothing; the gusts are seeded."""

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
K = resolve_profile("arducopter-sitl").response.velocity_loop_gain  # 1/s
FROM_EAST = Wind(speed_m_s=4.0, from_deg=90.0)  # the air moves west: drag k w^2 = 0.8 m/s^2


def _setpoint(target, mask, pos=(0.0, 0.0, -10.0), acc=(0.0, 0.0, 0.0)):
    msg = mav.MAVLink_set_position_target_local_ned_message(
        0, target, 1, mav.MAV_FRAME_LOCAL_NED, mask, *pos, 0, 0, 0, *acc, 0, 0)
    msg._header = mav.MAVLink_header(msg.id, 0, 0, 0, 255, 190)
    return msg


def _fly(wind: Wind, mask: int, seconds: float, drag: float = 0.05, flavour: str = "ardupilot",
         integral: float = 0.0, sid: int = 1, tilt: float | None = None
         ) -> list[tuple[float, float]]:
    prof = dataclasses.replace(resolve_profile("arducopter-sitl"), air_drag_per_s=0.0,
                               air_drag_per_m=drag, disturbance_integral_gain=integral,
                               tilt_max_deg=tilt)
    v = Vehicle(VehicleConfig(system_id=sid, profile=prof, flavour=flavour, start_mode="offboard",
                              period_s=DT, initial_position_ned=(0.0, 0.0, -10.0), wind=wind))
    out = []
    for i in range(int(round(seconds / DT))):
        v.receive(_setpoint(v.system_id, mask), i * DT)
        v.step()
        out.append((v.position_ned[0], v.position_ned[1]))
    return out


def test_px4_acceleration_only_vehicle_is_blown_downwind_by_drag() -> None:
    # zero acceleration commanded, 4 m/s from the north: pushed south at k w^2 = 0.8 m/s^2,
    # less as it picks up speed and the air's speed relative to it falls; nothing holds it
    path = _fly(Wind(speed_m_s=4.0, from_deg=0.0), ACC, 1.0, flavour="px4")
    assert all(e == pytest.approx(0.0, abs=1e-9) for _, e in path)
    assert path[4][0] == pytest.approx(-0.5 * 0.8 * 0.1 ** 2, rel=0.1)  # a t^2 / 2 at 0.1 s
    assert -0.4 < path[-1][0] < -0.3  # after 1 s: less than 0.8 t^2 / 2
    speed = (path[-1][0] - path[-2][0]) / DT
    assert -0.8 < speed < -0.6


@pytest.mark.parametrize("mask", [ACC, POS])
def test_arducopter_holds_its_target_against_the_wind(mask: int) -> None:
    # position gain K_P 1 (PSC_POSXY_P): without the integral a steady offset d / (k K_P)
    # downwind, both for a position target and for the target ArduCopter integrates an
    # acceleration-only setpoint into; with the integral none
    p = _fly(FROM_EAST, mask, 20.0)[-1]
    assert p[0] == pytest.approx(0.0, abs=1e-6)
    assert p[1] == pytest.approx(-0.8 / K, rel=0.02)
    q = _fly(FROM_EAST, mask, 40.0, integral=1.0)[-1]
    assert abs(q[1]) < 0.005


def test_arducopter_cannot_lean_past_its_angle_limit() -> None:
    """12 m/s from the east, drag k w^2 = 7.2 m/s^2: more than g tan 30 = 5.66 m/s^2 (the
    profile's ANGLE_MAX 3000 cd), so the hold saturates and the vehicle is blown west at the
    rest (the integral not winding up meanwhile); with a 45 deg limit (9.81 m/s^2) it holds."""
    strong = Wind(speed_m_s=12.0, from_deg=90.0)
    blown = _fly(strong, POS, 6.0, integral=1.0)
    assert blown[-1][1] < -10.0  # (7.2 - 5.66) t^2 / 2 = 28 m at 6 s, less as it picks up speed
    held = _fly(strong, POS, 40.0, integral=1.0, tilt=45.0)[-1]
    assert abs(held[1]) < 0.05


def test_calm_air_is_the_same_flight_to_the_last_digit() -> None:
    a = _fly(Wind(), ACC, 3.0, integral=1.0)
    b = _fly(Wind(speed_m_s=5.0, from_deg=30.0, turbulence_m_s=1.0), ACC, 3.0, drag=0.0,
             integral=1.0)
    assert a == b == [(0.0, 0.0)] * len(a)


def test_turbulence_is_seeded_and_shared_or_per_vehicle() -> None:
    w = Wind(speed_m_s=3.0, from_deg=60.0, turbulence_m_s=1.0, seed=4, length_m=3.0)
    a, b = _fly(w, POS, 5.0), _fly(w, POS, 5.0)
    c = _fly(dataclasses.replace(w, seed=5), POS, 5.0)
    assert a == b and a != c
    steady = _fly(dataclasses.replace(w, turbulence_m_s=0.0), POS, 5.0)
    assert max(math.dist(p, q) for p, q in zip(a, steady, strict=True)) > 0.01
    assert _fly(w, POS, 5.0, sid=2) == a  # shared: every vehicle the same gusts
    own = dataclasses.replace(w, shared=False)
    assert _fly(own, POS, 5.0, sid=2) != _fly(own, POS, 5.0, sid=1)
