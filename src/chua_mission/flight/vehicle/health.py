"""Is a vehicle still flying our setpoints, and is its telemetry a number? One rule each for
the ground station's safety watch and transit (:mod:`chua_mission.flight.ground.safety`) and
the onboard agent's transit (:mod:`chua_mission.flight.onboard.transit`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from chua_mission.mavlink.flavour import Flavour

NON_FINITE = "implausible telemetry: non-finite LOCAL_POSITION_NED"


def sample_row(local: Any) -> tuple[float, float, float, float, float, float]:
    """A LOCAL_POSITION_NED's x, y, z, vx, vy, vz (NED): the row :func:`finite_row` and the
    mission-frame states (:func:`~chua_mission.flight.control.setpoints.mission_states`)
    read, for the ground station's vehicles and an agent's own alike."""
    return (local.x, local.y, local.z, local.vx, local.vy, local.vz)


def finite_row(row: Sequence[float]) -> bool:
    """True if every value of ``row`` (a :func:`sample_row`) is a finite number: never let
    one that is not into the laws. Plain floats, one vehicle at a time (an agent's one
    vehicle and the station's thirty alike: no array to build)."""
    return all(map(math.isfinite, row))


def left_our_control(telemetry: Any, flavour: Flavour, offboard: bool = True) -> str | None:
    """Why a vehicle no longer follows our setpoints (disarmed; with ``offboard``, out of
    PX4 OFFBOARD / ArduPilot GUIDED), else None."""
    if not telemetry.armed:
        return "disarmed in flight"
    if offboard and not flavour.in_our_control(telemetry.custom_mode):
        return f"left offboard (custom_mode {telemetry.custom_mode:#x})"
    return None
