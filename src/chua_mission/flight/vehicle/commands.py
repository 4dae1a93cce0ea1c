"""What the runner sends autopilots besides setpoint streams: commands, modes, type masks.

A thin layer over the MAVLink layer: commands are :class:`chua_mission.mavlink.command.
CommandClient` machines (COMMAND_LONG, the spec's retries with ``confirmation``, IN_PROGRESS);
SET_POSITION_TARGET_LOCAL_NED type masks come from :mod:`chua_mission.mavlink.offboard`;
each autopilot family's modes (the runner's offboard, hold and land) and takeoff parameters
are its :class:`chua_mission.mavlink.flavour.Flavour`.

Every mask sets all three axes of each component it uses (ArduCopter's GUIDED rejects per-axis
mixes) and ignores yaw and yaw rate.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterable
from typing import Any

from chua_mission.mavlink import offboard
from chua_mission.mavlink.command import COMMAND_RETRIES, CommandClient
from chua_mission.mavlink.dialect import mavlink

MASK_VELOCITY = offboard.MASK_VELOCITY  # 3527
MASK_ACCELERATION = offboard.MASK_ACCELERATION  # 3135
MASK_VELOCITY_ACCELERATION = offboard.MASK_VEL_ACC  # 3079
MASK_POSITION = offboard.MASK_POSITION  # 3576
FRAME_LOCAL_NED = mavlink.MAV_FRAME_LOCAL_NED

def command(target_system: int, cmd: int, params: tuple[float, ...] = (),
            retries: int = COMMAND_RETRIES) -> CommandClient:
    """A COMMAND_LONG client machine for ``cmd`` to ``target_system`` (component 1)."""
    return CommandClient(cmd, params, target_system=target_system, retries=retries)


def command_long(target_system: int, cmd: int, params: tuple[float, ...] = ()) -> Any:
    """The bare COMMAND_LONG message (fire and forget), unused params 0."""
    p = list(params) + [0.0] * (7 - len(params))
    return mavlink.MAVLink_command_long_message(target_system, 1, cmd, 0, *p[:7])


def setpoint(time_boot_ms: int, target: int, mask: int, pos=(0.0, 0.0, 0.0),
             vel=(0.0, 0.0, 0.0), acc=(0.0, 0.0, 0.0), frame: int = FRAME_LOCAL_NED) -> Any:
    """SET_POSITION_TARGET_LOCAL_NED, by default in MAV_FRAME_LOCAL_NED (NED m, m/s, m/s^2)."""
    return mavlink.MAVLink_set_position_target_local_ned_message(
        time_boot_ms & 0xFFFFFFFF, target, 1, frame, mask,
        float(pos[0]), float(pos[1]), float(pos[2]), float(vel[0]), float(vel[1]),
        float(vel[2]), float(acc[0]), float(acc[1]), float(acc[2]), 0.0, 0.0)


def gcs_heartbeat() -> Any:
    """The HEARTBEAT a ground station sends (MAV_TYPE_GCS, no autopilot, active)."""
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                             0, 0, mavlink.MAV_STATE_ACTIVE, 3)


async def heartbeats(links: Iterable[Any], period_s: float = 1.0, msg: Any = None) -> None:
    """Send the GCS heartbeat (or ``msg``) on every link of ``links`` (re-read each time: a
    dict's values view follows links opened later) at once and then every ``period_s``, until
    cancelled."""
    hb = gcs_heartbeat() if msg is None else msg
    while True:
        for link in links:
            link.send(hb)
        await asyncio.sleep(period_s)
