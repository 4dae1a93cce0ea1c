"""Is a vehicle still flying our setpoints, and is its telemetry a number? One rule each for
the ground station's safety watch and transit (:mod:`chua_mission.flight.ground.safety`) and
the onboard agent's transit (:mod:`chua_mission.flight.onboard.transit`)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from chua_mission.mavlink.flavour import Flavour

NON_FINITE = "implausible telemetry: non-finite LOCAL_POSITION_NED"


def non_finite_rows(tel: np.ndarray) -> np.ndarray:
    """The rows (vehicles) of ``tel`` (n, 6: LOCAL_POSITION_NED x, y, z, vx, vy, vz) with a
    value that is not a finite number: never let one into the laws."""
    return np.flatnonzero(~np.isfinite(tel).all(axis=1))


def finite_sample(local: Any) -> bool:
    """One LOCAL_POSITION_NED's side of :func:`non_finite_rows` in plain floats: True if its
    x, y, z, vx, vy, vz are all finite numbers (an agent's one vehicle, every period)."""
    return all(map(math.isfinite, (local.x, local.y, local.z, local.vx, local.vy, local.vz)))


def left_our_control(telemetry: Any, flavour: Flavour, offboard: bool = True) -> str | None:
    """Why a vehicle no longer follows our setpoints (disarmed; with ``offboard``, out of
    PX4 OFFBOARD / ArduPilot GUIDED), else None."""
    if not telemetry.armed:
        return "disarmed in flight"
    if offboard and not flavour.in_our_control(telemetry.custom_mode):
        return f"left offboard (custom_mode {telemetry.custom_mode:#x})"
    return None
