"""Phase 4, takeoff: arm every vehicle and climb to the mission altitude.

PX4: arm, then MAV_CMD_NAV_TAKEOFF to the mission altitude (AMSL). ArduCopter: GUIDED first,
arm, NAV_TAKEOFF to the altitude above home. No setpoint is sent while a vehicle climbs: on
ArduCopter a setpoint in GUIDED cancels the takeoff (the vehicle stays on the ground and
disarms 10 s after arming, measured on ArduCopter SITL); PX4's AUTO.TAKEOFF ignores them.
The phase ends when every vehicle is within ``takeoff_tolerance_m`` of the altitude and
climbing slower than 0.3 m/s (120 s at most); a vehicle that disarms on the way, or whose
HEARTBEAT says MAV_STATE_CRITICAL / EMERGENCY (a failsafe: PX4 SIH showed one, sensors lost
just after takeoff, the vehicle landing at 0.1 m and refusing mode changes), or whose
telemetry goes stale (``telemetry_timeout_s``, as the safety watch judges it later: the
vehicles climb on their own, but a vehicle we cannot hear is not flown into the formation),
refuses the flight at once, with what its autopilot said (STATUSTEXT). A timeout names the
vehicles below the altitude, with what they said.

A vehicle already armed and at the altitude (a second flight after a hold) is not asked to
take off again. ``--airborne`` flights skip the phase but refuse any vehicle not armed.

Lockstep emulators advance one period per setpoint; there the climb is paced by setpoints that
carry no target (every field ignored, in MAV_FRAME_GLOBAL_INT, a frame ArduCopter's
SET_POSITION_TARGET_LOCAL_NED handler drops), which no real autopilot is sent.
"""

from __future__ import annotations

import asyncio
from typing import Any

from chua_mission.flight.ground.periods import ticks_until
from chua_mission.flight.ground.safety import stale
from chua_mission.flight.ground.state import Flight, FlightRefused
from chua_mission.flight.phase import Phase
from chua_mission.flight.vehicle import commands as cmd
from chua_mission.mavlink import offboard
from chua_mission.mavlink.dialect import mavlink

TAKEOFF_LIMIT_S = 120.0
CLIMB_DONE_M_S = 0.3  # m/s, vertical speed below which the climb is over
MASK_NO_TARGET = offboard.type_mask()  # every field ignored: a lockstep tick, not a setpoint


def _up(f: Flight, aid: str) -> tuple[float, float]:
    """(height above the mission origin, vertical speed up) of a vehicle."""
    _, up, vel = f.state(aid)
    return up, float(vel[2])


def at_altitude(f: Flight, aid: str) -> bool:
    if f.links[aid].telemetry.local is None:
        return False
    up, vz = _up(f, aid)
    return abs(up - f.world.altitude) < f.settings.takeoff_tolerance_m and abs(vz) < CLIMB_DONE_M_S


async def _take_off(f: Flight, aid: str, armed: set[str]) -> None:
    """Arm one vehicle and send it NAV_TAKEOFF (ArduPilot: in GUIDED first); ``armed`` then
    holds it."""
    fl = f.flavour[aid]
    if fl.takeoff_in_offboard:
        await f.command(aid, mavlink.MAV_CMD_DO_SET_MODE, fl.set_mode_params("offboard"))
    await f.command(aid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,))
    alt = (f.world.altitude - f.frames[aid].up if fl.takeoff_above_home
           else f.world.origin.alt_m + f.world.altitude)
    await f.command(aid, mavlink.MAV_CMD_NAV_TAKEOFF, fl.takeoff_params(alt))
    armed.add(aid)


def _said(f: Flight, aid: str) -> str:
    return "; ".join(f.links[aid].telemetry.statustext[-3:]) or "no STATUSTEXT"


def _refuse_a_lost_climb(f: Flight, aid: str, seen_armed: set[str]) -> None:
    """Refuse the flight if a vehicle that took off disarmed (after a HEARTBEAT showed it
    armed, recorded in ``seen_armed``) or reports a failsafe."""
    tel = f.links[aid].telemetry
    if tel.armed:
        seen_armed.add(aid)
    elif aid in seen_armed:  # armed in a HEARTBEAT after the ACK, now disarmed
        raise FlightRefused(f"{f.who(aid)}: disarmed during the takeoff (it said: "
                            f"{_said(f, aid)})")
    if tel.failsafe_state is not None:
        raise FlightRefused(f"{f.who(aid)}: failsafe during the takeoff (HEARTBEAT "
                            f"system_status {tel.failsafe_state}; it said: "
                            f"{_said(f, aid)})")


def _no_setpoints(f: Flight) -> dict[str, Any]:
    """Lockstep only: a tick for every vehicle that carries no target."""
    if not f.lockstep:
        return {}
    return {a: cmd.setpoint(f.ms(), f.links[a].system_id, MASK_NO_TARGET,
                            frame=mavlink.MAV_FRAME_GLOBAL_INT) for a in f.active()}


async def takeoff(f: Flight) -> None:
    f.phase = f.phase.to(Phase.TAKEOFF)
    f.say(f"arming and taking off to {f.world.altitude:g} m ...")
    flying = {a for a in f.active() if f.links[a].telemetry.armed and at_altitude(f, a)}
    if flying:
        f.event("takeoff-skipped", agents=sorted(flying), reason="armed at the altitude")
    climbing = f.active() - flying
    armed: set[str] = set()  # NAV_TAKEOFF accepted
    first_tick = f.counters["ticks"]
    seen_armed: set[str] = set()  # and a HEARTBEAT showed it armed since

    async def all_of_them() -> None:  # each coroutine made when this runs (a task cancelled
        # before it starts leaves no coroutine un-awaited)
        await f.on_all({a: _take_off(f, a, armed) for a in climbing})

    task = asyncio.ensure_future(all_of_them())

    def done() -> bool:
        if task.done() and task.exception() is not None:
            raise task.exception()
        for a in armed:
            _refuse_a_lost_climb(f, a, seen_armed)
        # the vehicles climb on their own, but we must still hear them: judged from the
        # phase's first period on, once what arrived meanwhile is read (the pre-flight check
        # before it reads nothing for seconds: 5.3 s on 10 ArduCopter SITL)
        if f.counters["ticks"] > first_tick:
            for a in f.active():
                why = stale(f, a)
                if why is not None:
                    raise FlightRefused(f"{f.who(a)}: {why} during the takeoff")
        return task.done() and all(at_altitude(f, a) for a in f.active())

    try:
        await ticks_until(f, done, TAKEOFF_LIMIT_S, "reach the mission altitude",
                          lambda: _no_setpoints(f))
    except FlightRefused as exc:
        low = [f"{f.who(a)} at {_up(f, a)[0]:.2f} m (it said: {_said(f, a)})"
               for a in f.active()
               if f.links[a].telemetry.local is not None and not at_altitude(f, a)]
        if low and "within" in str(exc):
            raise FlightRefused(f"{exc} (tolerance {f.settings.takeoff_tolerance_m:g} m): "
                                + ", ".join(low[:5])) from None
        raise
    await task
    f.event("takeoff", heights={a: _up(f, a)[0] for a in f.active()})


def require_airborne(f: Flight) -> None:
    """``--airborne``: every vehicle must already be armed (and flying)."""
    grounded = [f.who(a) for a in f.active() if not f.links[a].telemetry.armed]
    if grounded:
        raise FlightRefused("--airborne, but not armed and flying: " + ", ".join(grounded[:5])
                            + (" ..." if len(grounded) > 5 else ""))
