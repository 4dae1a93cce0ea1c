"""What an emulated autopilot flies from a SET_POSITION_TARGET_LOCAL_NED (PX4 and ArduPilot).

The type_mask acceptance rules are the shared ones of ``chua_mission.mavlink.offboard``
(``classify_px4``, ``classify_ardupilot``: the runner reads the same rules); this module turns
an accepted message into a :class:`Setpoint` with the values of the fields used.

PX4 (mavlink_receiver handle_message_set_position_target_local_ned + PositionControl input
check): each axis is controlled by whatever of position, velocity and acceleration it is given;
a setpoint is valid when every axis has at least one of them, x and y carry the same
components (they come in pairs), the force bit is clear and every used value is finite (and,
the emulator's own rule, within ``envelope.py``'s plausibility bounds).
Anything else is ignored: it is not a setpoint and does not keep offboard alive.

ArduPilot Copter GUIDED (GCS_MAVLINK_Copter::handle_message_set_position_target_local_ned):
position, velocity and acceleration are used only with all three axes each; the accepted
combinations are position, velocity, acceleration, position+velocity, velocity+acceleration
and position+velocity+acceleration. Any other mask stops the vehicle (it holds where it is).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

from chua_mission.emulator.envelope import plausible
from chua_mission.mavlink import offboard

MAV_FRAME_LOCAL_NED = 1

# the mask rules are pure functions of the 16-bit type_mask: remember each answer
_px4_use = functools.lru_cache(maxsize=4096)(offboard.classify_px4)
_ardupilot_use = functools.lru_cache(maxsize=4096)(offboard.classify_ardupilot)


@dataclass(frozen=True)
class Setpoint:
    """A validated setpoint; ``None`` entries are axes not given (NED, SI units)."""

    kind: str  # position | velocity | acceleration | a '+'-joined combination | mixed | stop
    pos: tuple[float | None, float | None, float | None]
    vel: tuple[float | None, float | None, float | None]
    acc: tuple[float | None, float | None, float | None]
    yaw: float | None = None  # rad
    yaw_rate: float | None = None  # rad/s

    @property
    def times_out(self) -> bool:
        """ArduPilot: velocity and acceleration targets stop after GUID_TIMEOUT."""
        return self.kind != "position"


STOP = Setpoint("stop", (None, None, None), (0.0, 0.0, 0.0), (None, None, None))


def _values(use, msg) -> Setpoint | None:
    """The used fields of ``msg`` (None where ignored); None if a used value is not finite."""
    p, v, a = use.position, use.velocity, use.acceleration
    pos = (msg.x if p[0] else None, msg.y if p[1] else None, msg.z if p[2] else None)
    vel = (msg.vx if v[0] else None, msg.vy if v[1] else None, msg.vz if v[2] else None)
    acc = (msg.afx if a[0] else None, msg.afy if a[1] else None, msg.afz if a[2] else None)
    if not plausible(pos, vel, acc):  # non-finite, or beyond envelope.py's bounds
        return None
    isfinite = math.isfinite
    yaw = msg.yaw if use.yaw and isfinite(msg.yaw) else None
    rate = msg.yaw_rate if use.yaw_rate and isfinite(msg.yaw_rate) else None
    return Setpoint(_kind(use), pos, vel, acc, yaw, rate)


@functools.lru_cache(maxsize=4096)
def _kind(use) -> str:
    return use.kind


def classify_px4(msg) -> Setpoint | None:
    """The setpoint PX4 would fly, or None if PX4 ignores this message (mask rule:
    ``mavlink.offboard.classify_px4``; also only MAV_FRAME_LOCAL_NED and finite values)."""
    if msg.coordinate_frame != MAV_FRAME_LOCAL_NED:
        return None
    use = _px4_use(msg.type_mask)
    if use is None:
        return None
    return _values(use, msg)


def classify_ardupilot(msg) -> Setpoint | None:
    """The setpoint ArduCopter GUIDED flies: a valid one, STOP for a mask it cannot use
    (``mavlink.offboard.classify_ardupilot``) or non-finite values, or None for a frame other
    than MAV_FRAME_LOCAL_NED (not handled here)."""
    if msg.coordinate_frame != MAV_FRAME_LOCAL_NED:
        return None
    use = _ardupilot_use(msg.type_mask)
    if use is None:
        return STOP
    sp = _values(use, msg)
    return STOP if sp is None else sp
