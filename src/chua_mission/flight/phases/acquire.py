"""Phase 6, acquire: fly every agent to its station (position setpoints), then hold it there.

Stations: leader i at p_s + sigma_i, follower (i, j) at p_s + sigma_i + rho_ij, at the mission
altitude. The phase ends when every agent is within the station tolerance and slower than
0.2 m/s (``acquire_timeout_s`` at most). The safety watch runs every period, as in the
transit: a vehicle whose telemetry goes stale (or that leaves offboard, disarms, jumps) fails,
and the mission's failure policy holds the flight (``hold-all``: ``aborted`` set, no transit)
or flies on without it. Used when ``start = "acquire"`` (the default of
``fly``); the paper's perturbed start keeps the vehicles where they are instead.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from chua_mission.flight import commands as cmd
from chua_mission.flight.phases.offboard import enter_offboard
from chua_mission.flight.state import Flight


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

    def there() -> bool:
        return all(np.linalg.norm(f.state(a)[0] - station[a]) < tol
                   and np.linalg.norm(f.state(a)[2][:2]) < 0.2 for a in f.active())

    await enter_offboard(f, build)
    if f.aborted is not None:
        return
    f.phase = "acquire"
    f.event("acquire", tolerance_m=tol)
    f.say("acquiring the formation at the stations ...")
    await f.ticks_until(there, f.settings.acquire_timeout_s, "reach the stations", build)
