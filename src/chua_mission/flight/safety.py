"""The in-flight safety watch: stale telemetry, lost offboard or disarm mark a vehicle failed.

A failed vehicle is reported, logged and sent to its failsafe mode (hold, or land if the
flight settings say so); the other vehicles continue. Called once per control period.
"""

from __future__ import annotations

import asyncio
import contextlib
import time

from chua_mission.errors import ChuaMissionError
from chua_mission.flight import commands as cmd
from chua_mission.flight.state import Flight
from chua_mission.mavlink.dialect import mavlink


def watch(f: Flight) -> None:
    """Stale telemetry, lost offboard, disarm: mark, report, failsafe; others continue."""
    if f.phase not in ("transit", "settle"):
        return
    now_wall = time.monotonic()
    now_ms = f.vehicle_time_ms() if f.lockstep else 0
    for aid in list(f.active()):
        link = f.links[aid]
        tel = link.telemetry
        reason = None
        if f.lockstep:
            age = (now_ms - tel.local.time_boot_ms) / 1000.0
            age_wall = now_wall - tel.local_at
            if age > f.settings.telemetry_timeout_s or age_wall > 2.0:
                reason = f"telemetry stale ({max(age, 0):.2f} s vehicle time)"
        elif now_wall - tel.local_at > f.settings.telemetry_timeout_s:
            reason = f"telemetry stale ({now_wall - tel.local_at:.2f} s)"
        if reason is None and not tel.armed:
            reason = "disarmed in flight"
        if reason is None and tel.custom_mode != cmd.offboard_mode(f.flavour[aid]):
            reason = f"left offboard (custom_mode {tel.custom_mode:#x})"
        if reason is not None:
            fail(f, aid, reason)


def fail(f: Flight, aid: str, reason: str) -> None:
    """Mark ``aid`` failed for ``reason``, log and say it, and send it to its failsafe."""
    link = f.links[aid]
    f.failed[aid] = reason
    f.status[aid].flags.add("failed")
    f.event("vehicle-failed", agent=aid, system_id=link.system_id, reason=reason,
            failsafe=f.settings.failsafe)
    f.say(f"{aid} (system {link.system_id}): {reason}: failsafe {f.settings.failsafe}; "
          "the others continue")
    f.tasks.append(asyncio.create_task(failsafe(f, aid)))


async def failsafe(f: Flight, aid: str) -> None:
    mode = "land" if f.settings.failsafe == "land" else "hold"
    with contextlib.suppress(ChuaMissionError, OSError):
        await f.command(aid, mavlink.MAV_CMD_DO_SET_MODE,
                        cmd.set_mode_params(f.flavour[aid], mode))
