"""Phase 1, connect: one link per vehicle, GCS heartbeats, flavour and health, streams, frames.

Each vehicle must pass the connect checks of its
:class:`~chua_mission.flight.vehicle.connection.Connection` (the HEARTBEAT of the autopilot
family its profile names, the requested streams, healthy sensors and a non-critical state, its
place in the mission plane); here, too, every real-time vehicle's clock must advance with the
wall clock. Any vehicle that does not is named in the
:class:`~chua_mission.flight.vehicle.connection.FlightRefused`.
"""

from __future__ import annotations

import asyncio
import time

from chua_mission.flight.ground.state import Flight, FlightRefused
from chua_mission.flight.phase import Phase
from chua_mission.flight.vehicle import commands as cmd
from chua_mission.flight.vehicle.connection import Connection
from chua_mission.flight.vehicle.link import VehicleLink

CLOCK_CHECK_S = 0.5  # s of wall time over which a real-time vehicle's clock must advance
# s of wall time over which a clock measured at another speed than real time is measured again
# before the flight is refused: a station that read its sockets late for part of the short
# window (a loaded machine) measures a slow clock there, a slowed simulator measures it here too
CLOCK_CONFIRM_S = 2.0


async def open_links(f: Flight) -> None:
    """Open every vehicle's link (with its tlog) and start the 1 Hz GCS heartbeat."""
    for aid in f.layout.agents:
        a = f.spec[aid]
        tl = f.log.tlog(f"{aid}-sys{a.system_id}")
        link = VehicleLink(aid, a.connection, a.system_id, tlog=tl.write,
                           local_port=a.connection_port,
                           impair=f.impair if f.impair_links else None)
        link.on_local = lambda lk, aid=aid: f.gate.mark(aid)
        await link.open()
        f.links[aid] = link
        f.vehicles[aid] = Connection(aid, a, link, f.settings, f.world, impair=f.impair,
                                     say=f.say, event=f.event)
    f.tasks.append(asyncio.create_task(cmd.heartbeats(f.links.values())))


async def connect(f: Flight) -> None:
    """Wait for every vehicle, check it, request its streams and place it in the plane."""
    f.phase = f.phase.to(Phase.CONNECT)
    f.say(f"connecting to {len(f.links)} vehicles ...")
    clocks: dict[str, tuple[float, int]] = {}
    await f.on_all({aid: _one(f, aid, clocks) for aid in f.links})
    if not (f.lockstep or f.keep_streams):
        await f.on_all({aid: f.vehicles[aid].quiet_streams() for aid in f.links})
    if not f.lockstep:
        await measure_clocks(f, clocks)
    for aid, link in f.links.items():
        f.event("connected", agent=aid, system_id=link.system_id, flavour=f.flavour[aid].name,
                connection=link.connection, frame_offset=f.frames[aid].offset,
                timesync=f.timesync[aid])
    f.say("all vehicles connected and healthy")


async def measure_clocks(f: Flight, clocks: dict[str, tuple[float, int]]) -> None:
    """The real-time check of :func:`_check_clocks` after CLOCK_CHECK_S of wall time since
    the first vehicle's first sample; a factor it would refuse is measured again over
    CLOCK_CONFIRM_S from the same first samples, and only that measurement refuses."""
    async def since_first(s: float) -> None:
        if clocks:
            first = min(t for t, _ in clocks.values())
            await asyncio.sleep(max(0.0, s - (time.monotonic() - first)))

    await since_first(CLOCK_CHECK_S)
    why = _check_clocks(f, clocks, final=False)
    if why is not None:
        f.say(f"{why.split(':')[0]} over {CLOCK_CHECK_S:g} s; measuring it again over "
              f"{CLOCK_CONFIRM_S:g} s ...")
        await since_first(CLOCK_CONFIRM_S)
        _check_clocks(f, clocks)


def _check_clocks(f: Flight, clocks: dict[str, tuple[float, int]],
                  final: bool = True) -> str | None:
    """Real time: every vehicle's time_boot_ms must advance. A lockstep emulator's does not
    (it advances one period per setpoint): flying it in real time would run the mission on a
    clock that is not the vehicles'. The median of the vehicles' real-time factors (vehicle s
    per wall s) calibrates the flight clock; the wall clock refuses vehicles whose clock runs
    at another speed than real time (a simulator slowed down or sped up: its mission, periods
    and timeouts would not be the vehicles').

    The factor is measured between the arrivals of two samples (time_boot_ms over the wall
    time between their receipts), not up to now: on a loaded machine the newest sample may
    have been read a good part of the window ago, which read as a slow clock. Whether the
    clock advances at all is judged up to now (a lockstep emulator sends nothing new).

    Returns why the factor refuses the flight (raised instead when ``final``), or None."""
    now = time.monotonic()
    stuck, factors = [], []
    for aid, (t0, ms0) in clocks.items():
        wall = now - t0
        tel = f.links[aid].telemetry
        ms = tel.local.time_boot_ms
        if wall < 0.9 * CLOCK_CHECK_S:
            continue
        if (ms - ms0) / 1e3 / wall < f.clock.stuck_factor:
            stuck.append(f"{f.who(aid)} ({(ms - ms0) / 1e3:.3g} s in {wall:.3g} s)")
        elif tel.local_at - t0 >= 0.5 * CLOCK_CHECK_S:
            factors.append((ms - ms0) / 1e3 / (tel.local_at - t0))
    if stuck:
        raise FlightRefused("vehicle clock not advancing with the wall clock: "
                            + ", ".join(stuck[:5]) + ": a lockstep emulator? fly it with "
                            "--lockstep")
    if not factors:
        return None
    factor = float(sorted(factors)[len(factors) // 2])
    f.clock.calibrate(factor)
    # each vehicle's clock offset, taken now while every vehicle's newest sample is fresh: a
    # vehicle first read after the loop stood still (the check of a 30-agent mission: 22-25 s
    # per profile) may be read from its oldest buffered sample while another is read from its
    # newest, and joined at the same reading the two would differ by the stall (15 ArduCopter
    # 14.1 s behind 15 PX4 SIH, all failed "stale" entering offboard). The transit restarts it.
    f.clock.start()
    f.event("vehicle-clock", clock=f.clock.name, speed=f.clock.speed,
            realtime_factor=round(factor, 4))
    why = f.clock.refusal(factor)
    if why is not None and final:
        raise FlightRefused(why)
    return why


async def _one(f: Flight, aid: str, clocks: dict[str, tuple[float, int]]) -> None:
    """One vehicle's connect checks (:meth:`~chua_mission.flight.vehicle.connection.
    Connection.check`); what they learned goes into the flight's tables, also when a later
    check refuses the vehicle."""
    conn = f.vehicles[aid]
    try:
        await conn.check(clocks)
    finally:
        if conn.flavour is not None:
            f.flavour[aid] = conn.flavour
        if conn.frame is not None:
            f.frames[aid] = conn.frame
    f.timesync[aid] = conn.timesync
