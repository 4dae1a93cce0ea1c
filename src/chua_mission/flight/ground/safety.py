"""The in-flight safety watch: stale or implausible telemetry, lost offboard or a disarm mark a
vehicle failed; the mission's failure policy then decides whether the others fly on.

One watch for every phase in which our setpoints fly the vehicles (:data:`FLYING`): the
offboard hand-over, the acquisition of the stations, the transit and its settling. In the
hand-over the vehicles are not yet in offboard, so leaving it is not checked there. The
autopilots keep their own failsafes beside it (the emulator models them, `mavlink/offboard.py`):
PX4 leaves OFFBOARD for Hold when no setpoint came for COM_OF_LOSS_T, ArduPilot stops a
velocity or acceleration target after GUID_TIMEOUT and holds a position target (the
acquisition's) without a timeout; neither knows that the ground station's telemetry went stale.

Implausible: non-finite, or a position/velocity jump beyond what the vehicle's profile limits
allow between two samples (:mod:`chua_mission.flight.vehicle.plausibility`, margin 3).

A failed vehicle is reported, logged and sent to its failsafe mode (hold, or land if the
flight settings say so); the other vehicles continue. Called once per control period.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time

import numpy as np

from chua_mission.errors import ChuaMissionError
from chua_mission.flight.control.failure import cannot_continue
from chua_mission.flight.control.setpoints import mission_state
from chua_mission.flight.ground.state import Flight
from chua_mission.flight.phase import Phase
from chua_mission.flight.settings import STATION_WATCHDOG_S
from chua_mission.flight.vehicle.health import left_our_control, sample_row
from chua_mission.flight.vehicle.plausibility import (
    ProfileLimits,
    TelemetrySample,
    plausible,
    surely_plausible,
)

FLYING = (Phase.OFFBOARD, Phase.ACQUIRE, Phase.TRANSIT, Phase.SETTLE)  # the phases the watch covers


def watch(f: Flight) -> None:
    """Stale telemetry, lost offboard, disarm: mark, report, failsafe; others continue."""
    if f.phase not in FLYING:
        return
    now_ms = f.vehicle_time_ms() if f.lockstep else 0
    active = list(f.active())
    reasons = {aid: stale(f, aid, now_ms) for aid in active}
    reasons.update(_implausible_all(f, [a for a in active if reasons[a] is None]))
    for aid in active:
        reason = reasons[aid]
        if reason is None:
            reason = left_our_control(f.links[aid].telemetry, f.flavour[aid],
                                      offboard=f.phase is not Phase.OFFBOARD)
        if reason is not None:
            fail(f, aid, reason)


def stale(f: Flight, aid: str, now_ms: int | None = None) -> str | None:
    """Why ``aid``'s telemetry is stale (older than ``telemetry_timeout_s``: of vehicle time
    in lockstep, with a wall-clock watchdog; of the flight clock in real time), or None.
    ``now_ms``: the vehicles' time in lockstep (default: read it)."""
    tel = f.links[aid].telemetry
    if not f.lockstep:
        return f.clock.stale(aid, f.settings.telemetry_timeout_s)
    if tel.local is None:
        return None  # not heard yet: connect waits for the first sample
    now_ms = f.vehicle_time_ms() if now_ms is None else now_ms
    age = (now_ms - tel.local.time_boot_ms) / 1000.0
    age_wall = time.monotonic() - tel.local_at
    if age <= f.settings.telemetry_timeout_s and age_wall <= STATION_WATCHDOG_S:
        return None
    if age_wall <= STATION_WATCHDOG_S:
        return f"telemetry stale ({max(age, 0):.2f} s vehicle time)"
    return (f"telemetry stale: nothing for {age_wall:.1f} s of wall time "
            f"(lockstep watchdog {STATION_WATCHDOG_S:g} s)")


PLAUSIBILITY_MARGIN = 3.0


def _implausible(f: Flight, aid: str) -> str | None:
    """Check the vehicle's newest LOCAL_POSITION_NED against the one before (by its own
    time_boot_ms); the reason if it is not physically possible, else None."""
    return _implausible_all(f, [aid]).get(aid)


def _implausible_all(f: Flight, aids: list[str]) -> dict[str, str]:
    """Check each vehicle's newest LOCAL_POSITION_NED against the one before (by its own
    time_boot_ms), every new sample of the period in one numpy pass
    (:func:`~chua_mission.flight.vehicle.plausibility.surely_plausible`), a sample it does
    not pass by :func:`plausible`; the reasons of those that are not physically possible."""
    todo, rows = [], []
    links, memos, frames, limits = f.links, f.plausibility, f.frames, f.limits
    for aid in aids:
        loc = links[aid].telemetry.local
        t_ms = loc.time_boot_ms
        memo = memos.get(aid)
        if memo is not None and memo[0] == t_ms:
            continue  # no new sample since the last period
        # f.state(aid) in plain floats (the transit's mission_state: the same numbers),
        # without four small arrays per vehicle and period
        fr = frames[aid]
        new = mission_state(sample_row(loc), (fr.offset[0], fr.offset[1], fr.up))
        lim = limits.get(aid) or _limits(f, aid)
        dt = 0.0 if memo is None else (t_ms - memo[0]) / 1e3
        rows += new
        if dt > 0 and math.isfinite(dt):
            rows += memo[1]
            rows += (dt, 1.0)
        else:
            rows += new
            rows += (1.0, 0.0)
        rows += lim.row
        todo.append((aid, t_ms, new, memo, dt))
    if not todo:
        return {}
    sure = surely_plausible(np.array(rows, dtype=float).reshape(len(todo), -1))
    reasons = {}
    for (aid, t_ms, new, memo, dt), ok in zip(todo, sure.tolist(), strict=True):
        why = None if ok else plausible(
            None if memo is None else TelemetrySample(memo[1][:3], memo[1][3:]),
            TelemetrySample(new[:3], new[3:]), dt, limits[aid])
        if why is None:
            memos[aid] = (t_ms, new)
        else:
            reasons[aid] = f"implausible telemetry: {why}"
    return reasons


def _limits(f: Flight, aid: str) -> ProfileLimits:
    lim = f.limits[aid] = ProfileLimits.from_profile(f.spec[aid].profile,
                                                     margin=PLAUSIBILITY_MARGIN)
    return lim


def apply_failure_policy(f: Flight, new: list[str]) -> str | None:
    """Vehicles ``new`` just failed. ``hold-all``: the reason to abort the flight.
    ``continue``: drop them from their neighbours' laws if the remaining leader graph stays
    connected and every follower component anchored (control/failure.py), else the
    reason to abort. Before the transit the laws are not built yet: the transit drops every
    vehicle failed by then (:func:`drop_failed`)."""
    names = ", ".join(f"{a} ({f.failed[a]})" for a in new)
    if f.settings.on_failure == "hold-all":
        return f"{names} failed: failure policy hold-all"
    why = cannot_continue(f.layout, f.mission, f.failed)
    if why is not None:
        return f"{names} failed and the rest cannot continue: {why}"
    for a in new:
        f.provider.drop(a)
    drop_failed(f, new)
    f.event("continue-without", agents=new)
    f.say(f"{names} failed: the others continue without it (graphs still connected and "
          "anchored)")
    return None


def drop_failed(f: Flight, which: list[str]) -> None:
    """Take the vehicles ``which`` out of every agent's laws."""
    from chua_mission.flight.control.agents import drop_neighbour

    for a in which:
        for agent in f.agents.values():
            drop_neighbour(agent, a)


def policy(f: Flight) -> str | None:
    """Apply the failure policy to the vehicles failed since the last call; the reason to
    abort the flight, or None (fly on). Every phase the watch covers calls it each period."""
    new = sorted(set(f.failed) - f.policed)
    if not new:
        return None
    f.policed.update(new)
    return apply_failure_policy(f, new)


def abort(f: Flight, why: str, who: str = "every vehicle holds") -> None:
    """Abort the flight for ``why`` (the finish phase holds every vehicle)."""
    f.aborted, f.aborted_in = why, f.phase
    f.event("abort", reason=why)
    f.say(f"ABORT: {why}: {who}")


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
        await f.vehicles[aid].set_mode(mode)
