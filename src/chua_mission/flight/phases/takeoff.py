"""Phase 4, takeoff: arm every vehicle and climb to the mission altitude.

PX4: arm, then MAV_CMD_NAV_TAKEOFF to the mission altitude (AMSL). ArduPilot: GUIDED first,
arm, NAV_TAKEOFF to the altitude above home. Meanwhile the runner streams hold setpoints each
period and waits until every vehicle is within 0.3 m of the altitude (120 s at most).
``--airborne`` flights skip the climb but refuse any vehicle that is not armed.
"""

from __future__ import annotations

import asyncio
import math

from chua_mission.flight import commands as cmd
from chua_mission.flight.state import Flight, FlightRefused
from chua_mission.mavlink.dialect import mavlink


async def takeoff(f: Flight) -> None:
    f.phase = "takeoff"
    f.say(f"arming and taking off to {f.world.altitude:g} m ...")

    async def one(aid: str) -> None:
        fl = f.flavour[aid]
        if fl == "ardupilot":
            await f.command(aid, mavlink.MAV_CMD_DO_SET_MODE, cmd.set_mode_params(fl, "offboard"))
        await f.command(aid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
        alt = (f.world.altitude - f.frames[aid].up if fl == "ardupilot"
               else f.world.origin.alt_m + f.world.altitude)
        await f.command(aid, mavlink.MAV_CMD_NAV_TAKEOFF,
                        (math.nan, 0, 0, math.nan, math.nan, math.nan, alt))

    task = asyncio.ensure_future(f.on_all({a: one(a) for a in f.active()}))

    def up() -> bool:
        if task.done() and task.exception() is not None:
            raise task.exception()
        return task.done() and all(
            abs(f.state(a)[1] - f.world.altitude) < 0.3 for a in f.active())

    await f.ticks_until(up, 120.0, "reach the mission altitude", f.hold_setpoints)
    await task


def require_airborne(f: Flight) -> None:
    """``--airborne``: every vehicle must already be armed (and flying)."""
    grounded = [f.who(a) for a in f.active() if not f.links[a].telemetry.armed]
    if grounded:
        raise FlightRefused("--airborne, but not armed and flying: " + ", ".join(grounded[:5])
                            + (" ..." if len(grounded) > 5 else ""))
