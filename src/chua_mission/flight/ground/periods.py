"""The ground station's control periods outside the transit: setpoints out, fresh telemetry
in, the safety watch (:func:`tick`), and periods until a condition holds with the failure
policy applied each one (:func:`ticks_until`). Beside :class:`~.state.Flight`, not in it: the
flight's state does not import the watch that reads it."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from chua_mission.flight.ground.safety import abort, policy, watch
from chua_mission.flight.ground.state import Flight, FlightRefused
from chua_mission.flight.vehicle.clock import WATCHDOG_S


async def tick(f: Flight, build: Callable[[], dict[str, Any]]) -> None:
    """One period outside the transit: send what ``build`` makes, wait for telemetry."""
    f.gate.snapshot(f.active())
    fut = f.gate.arm(f.active())
    f.send(build())
    await f.wait_fresh(fut)
    f.update_time()
    watch(f)


async def ticks_until(f: Flight, cond: Callable[[], bool], limit_s: float, what: str,
                      build: Callable[[], dict[str, Any]]) -> None:
    """Periods of ``build``'s setpoints until ``cond()``; refuse after ``limit_s`` (of
    the flight clock in real time; a vehicle clock that stands still gives up after its
    wall-clock watchdog). A vehicle that fails meanwhile goes to the failure policy
    (:func:`~chua_mission.flight.ground.safety.policy`); if that aborts the flight, the periods
    end there with ``aborted`` set."""
    start_wall = time.monotonic()
    start = f.clock.now()
    start_ticks = f.counters["ticks"]
    while True:
        why = policy(f)
        if why is not None:
            abort(f, why)
            return
        if cond():
            return
        await tick(f, build)
        f.counters["ticks"] += 1
        done_ticks = f.counters["ticks"] - start_ticks
        if f.lockstep:
            # give up only when both vehicle time and wall time (protocol retries run on
            # the wall clock) have passed the limit
            over = (time.monotonic() - start_wall > limit_s
                    and done_ticks * f.period > limit_s)
        else:
            over = f.clock.now() - start > limit_s
            if f.clock.stalled() > WATCHDOG_S:
                raise FlightRefused(f"could not {what}: the vehicles' clock stood still "
                                    f"for {WATCHDOG_S:g} s of wall time")
        if over:
            raise FlightRefused(f"could not {what} within {limit_s:g} s")
        if not f.lockstep:
            await f.pace()
