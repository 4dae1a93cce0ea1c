"""Phase 6, acquire: fly every agent to its station (position setpoints), then hold it there.

Stations: leader i at p_s + sigma_i, follower (i, j) at p_s + sigma_i + rho_ij, at the mission
altitude. The phase ends when every agent is within its station tolerance and at rest: its
mean speed over the last REST_WINDOW_S below REST_SPEED, inside its tolerance over all of it
(``acquire_timeout_s`` at most). An agent's tolerance is the mission's ``station_tolerance_m``
or, where its vehicle cannot hold that, the radius its reported position keeps at rest
(:func:`station_tolerance`). The safety watch runs every period, as in the transit: a vehicle
whose telemetry goes stale (or that leaves offboard, disarms, jumps) fails, and the mission's
failure policy holds the flight (``hold-all``: ``aborted`` set, no transit) or flies on
without it. Used when ``start = "acquire"`` (the default of ``fly``); the paper's perturbed
start keeps the vehicles where they are instead.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from chua_mission.flight.ground.periods import ticks_until
from chua_mission.flight.ground.phases.offboard import enter_offboard
from chua_mission.flight.ground.state import Flight, FlightRefused
from chua_mission.flight.phase import Phase
from chua_mission.flight.vehicle import commands as cmd
from chua_mission.profiles import VehicleProfile

REST_SPEED = 0.2  # m/s
# the speed at rest is the mean over this window (the displacement over its periods), not the
# latest sample: hovering PX4 SIH reports velocity estimates jittering 0.2-0.5 m/s, and 30 of
# them were not all below 0.2 m/s in any sample over 98 s of vehicle time (11 above at a time)
REST_WINDOW_S = 1.0
# a vehicle's reported position wanders about where it holds, as its estimator does (the
# profile's estimate_wander_m, per horizontal axis): a two-axis Gaussian error of that sigma is
# inside HOLD_SIGMAS of it 1 - exp(-HOLD_SIGMAS^2 / 2) = 98.9 % of the time. Thirty PX4 SIH
# holding their stations at speed 0.35 reported 0.147 m from them at the median, 0.344 m at
# the 95th percentile (sigma 0.133 m per axis; px4-sih: 0.12 m): within 0.15 m all at once
# in none of 1052 samples over 210 s, within 0.36 m in 64 % of them
HOLD_SIGMAS = 3.0


def station_tolerance(mission_m: float, profile: VehicleProfile) -> float:
    """The acquisition tolerance of a vehicle of ``profile``: the mission's, or the radius its
    position estimate keeps at rest where that is wider."""
    return max(mission_m, HOLD_SIGMAS * profile.estimate_wander_m)


def at_rest(past, period: float) -> bool:
    """Whether positions ``past`` (one per period, oldest first, a full window of
    REST_WINDOW_S) moved slower than REST_SPEED on average."""
    n = len(past) - 1
    return (n >= max(1, round(REST_WINDOW_S / period))
            and float(np.linalg.norm(past[-1] - past[0])) < REST_SPEED * n * period)


def inside(past, station: np.ndarray, tol: float) -> bool:
    """Whether every position of ``past`` is within ``tol`` of ``station``: a vehicle that
    overshot its station and is coming back is slow over the window, but not settled (real
    ArduCopter SITL, back from a flight's goal, entered the transit 0.5 m off, still moving
    at 0.25 m/s, its first 5 s flown at 3x the error of a flight from the ground)."""
    return bool((np.linalg.norm(np.asarray(past) - station, axis=1) < tol).all())


def stations(f: Flight) -> dict[str, np.ndarray]:
    sig, rho = f.mission.sigma_array, f.mission.rho_array
    out = {}
    for aid in f.layout.agents:
        st = f.p_s + sig[f.layout.cluster_of[aid] - 1]
        if aid in f.layout.followers:
            st = st + rho[f.layout.index_of[aid] - 1]
        out[aid] = st
    return out


def station_setpoints(f: Flight, station: dict[str, np.ndarray] | None = None
                      ) -> Callable[[], dict[str, Any]]:
    """The setpoints that fly every active agent to its station (``station``: the flight's
    :func:`stations`, None: computed here) and hold it there (position targets at the
    flight's altitude): the acquisition's, and a distributed flight's until its start time
    (zero velocity there let 3 PX4 SIH drift 1-2 m in the 3 s lead)."""
    station = stations(f) if station is None else station

    def build() -> dict[str, Any]:
        out = {}
        for aid in f.active():
            ned = f.frames[aid].local_ned(station[aid], f.world.altitude)
            out[aid] = cmd.setpoint(f.ms(), f.links[aid].system_id, cmd.MASK_POSITION,
                                    pos=tuple(ned))
        return out

    return build


async def acquire(f: Flight) -> None:
    f.phase = f.phase.to(Phase.ACQUIRE)
    station = stations(f)
    build = station_setpoints(f, station)

    mission_tol = f.settings.station_tolerance_m
    tol = {a: station_tolerance(mission_tol, f.spec[a].profile) for a in f.layout.agents}
    n = max(1, round(REST_WINDOW_S / f.period))
    seen: dict[str, deque] = {}  # each agent's positions at the last n + 1 periods
    off: dict[str, str] = {}  # the agents not there at the latest period, and why

    def there() -> bool:
        off.clear()
        for a in f.active():
            p = np.asarray(f.state(a)[0], dtype=float)
            past = seen.setdefault(a, deque(maxlen=n + 1))
            past.append(p)
            d = float(np.linalg.norm(p - station[a]))
            if d >= tol[a]:
                off[a] = f"{d:.2f} m off (tolerance {tol[a]:.2f} m)"
            elif not at_rest(past, f.period) or not inside(past, station[a], tol[a]):
                off[a] = "still moving"
        return not off

    await enter_offboard(f, build)
    if f.aborted is not None:
        return
    f.phase = f.phase.to(Phase.ACQUIRE)
    wider = {f.spec[a].profile.name: t for a, t in tol.items() if t > mission_tol}
    f.event("acquire", tolerance_m=mission_tol, profile_tolerance_m=wider)
    f.say("acquiring the formation at the stations (within "
          + ", ".join([f"{mission_tol:g} m"] + [
              f"{name}'s {t:.2f} m: its position estimate wanders" for name, t
              in sorted(wider.items())]) + ") ...")
    try:
        await ticks_until(f, there, f.settings.acquire_timeout_s, "reach the stations", build)
    except FlightRefused as exc:
        worst = sorted(off.items())
        raise FlightRefused(f"{exc}: {len(worst)} not there at the end ("
                            + "; ".join(f"{a} {why}" for a, why in worst[:6])
                            + (" ..." if len(worst) > 6 else "") + ")") from None
