"""Phase 6, acquire: fly every agent to its station (position setpoints), then hold it there.

Stations: leader i at p_s + sigma_i, follower (i, j) at p_s + sigma_i + rho_ij, at the mission
altitude. The phase ends when every agent is within the station tolerance and at rest: its
mean speed over the last REST_WINDOW_S below REST_SPEED (``acquire_timeout_s`` at most). The
safety watch runs every period, as in the transit: a vehicle whose telemetry goes stale (or
that leaves offboard, disarms, jumps) fails, and the mission's failure policy holds the flight
(``hold-all``: ``aborted`` set, no transit) or flies on without it. Used when ``start =
"acquire"`` (the default of ``fly``); the paper's perturbed start keeps the vehicles where
they are instead.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from chua_mission.flight import commands as cmd
from chua_mission.flight.phases.offboard import enter_offboard
from chua_mission.flight.state import Flight

REST_SPEED = 0.2  # m/s
# the speed at rest is the mean over this window (the displacement over its periods), not the
# latest sample: hovering PX4 SIH reports velocity estimates jittering 0.2-0.5 m/s, and 30 of
# them were not all below 0.2 m/s in any sample over 98 s of vehicle time (11 above at a time)
REST_WINDOW_S = 1.0


def at_rest(past, period: float) -> bool:
    """Whether positions ``past`` (one per period, oldest first, a full window of
    REST_WINDOW_S) moved slower than REST_SPEED on average."""
    n = len(past) - 1
    return (n >= max(1, round(REST_WINDOW_S / period))
            and float(np.linalg.norm(past[-1] - past[0])) < REST_SPEED * n * period)


def stations(f: Flight) -> dict[str, np.ndarray]:
    sig, rho = f.mission.sigma_array, f.mission.rho_array
    out = {}
    for aid in f.layout.agents:
        st = f.p_s + sig[f.layout.cluster_of[aid] - 1]
        if aid in f.layout.followers:
            st = st + rho[f.layout.index_of[aid] - 1]
        out[aid] = st
    return out


async def acquire(f: Flight) -> None:
    f.phase = "acquire"
    station = stations(f)

    def build() -> dict[str, Any]:
        out = {}
        for aid in f.active():
            ned = f.frames[aid].local_ned(station[aid], f.world.altitude)
            out[aid] = cmd.setpoint(f.ms(), f.links[aid].system_id, cmd.MASK_POSITION,
                                    pos=tuple(ned))
        return out

    tol = f.settings.station_tolerance_m
    n = max(1, round(REST_WINDOW_S / f.period))
    seen: dict[str, deque] = {}  # each agent's positions at the last n + 1 periods

    def there() -> bool:
        done = True
        for a in f.active():
            p = np.asarray(f.state(a)[0], dtype=float)
            past = seen.setdefault(a, deque(maxlen=n + 1))
            past.append(p)
            done = done and np.linalg.norm(p - station[a]) < tol and at_rest(past, f.period)
        return done

    await enter_offboard(f, build)
    if f.aborted is not None:
        return
    f.phase = "acquire"
    f.event("acquire", tolerance_m=tol)
    f.say("acquiring the formation at the stations ...")
    await f.ticks_until(there, f.settings.acquire_timeout_s, "reach the stations", build)
