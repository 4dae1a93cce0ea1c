"""Phase 5, offboard: stream setpoints, then hand the vehicles to us (PX4 OFFBOARD, ArduPilot
GUIDED).

Setpoints are streamed for 1.2 s at the control rate first (PX4 accepts OFFBOARD only with a
setpoint newer than COM_OF_LOSS_T), then DO_SET_MODE is sent to every vehicle while the stream
goes on, until every HEARTBEAT shows the offboard mode (10 s at most).
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from typing import Any

from chua_mission.flight.ground.periods import tick, ticks_until
from chua_mission.flight.ground.state import Flight
from chua_mission.flight.phase import Phase
from chua_mission.mavlink.dialect import mavlink


async def enter_offboard(f: Flight, build: Callable[[], dict[str, Any]]) -> None:
    """Stream ``build``'s setpoints > 1 s at the control rate, then request offboard/GUIDED."""
    f.phase = f.phase.to(Phase.OFFBOARD)
    n_pre = int(math.ceil(1.2 / f.period))
    for _ in range(n_pre):
        await tick(f, build)
        f.counters["ticks"] += 1
        if not f.lockstep:
            await f.pace()
    if f.aborted is not None:  # a vehicle failed while the setpoints streamed: no mode change
        return

    async def request() -> None:  # the commands made when it runs: a task cancelled before
        # it starts (the failure policy aborting in the first period) leaves none un-awaited
        await f.on_all({a: f.command(a, mavlink.MAV_CMD_DO_SET_MODE,
                                     f.flavour[a].set_mode_params("offboard"))
                        for a in f.active()})

    task = asyncio.ensure_future(request())

    def in_offboard() -> bool:
        if task.done() and task.exception() is not None:
            raise task.exception()
        return task.done() and all(
            f.flavour[a].in_our_control(f.links[a].telemetry.custom_mode)
            for a in f.active())

    await ticks_until(f, in_offboard, 10.0, "enter offboard/GUIDED on every vehicle", build)
    if f.aborted is not None:  # a vehicle failed meanwhile: the failure policy holds
        task.cancel()
        return
    await task
    f.event("offboard", vehicles=sorted(f.active()))
    f.say("every vehicle follows our setpoints (PX4 OFFBOARD / ArduPilot GUIDED)")
