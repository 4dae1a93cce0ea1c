"""The mission plane in the world, flight settings, and each vehicle's frame in the plane.

A mission's optional ``[world]`` table places the mission plane on the Earth; ``[flight]``
holds the runner's settings (both are extension tables of :mod:`chua_mission.mission`)::

    [world]
    origin = [47.397742, 8.545594, 488.0]  # lat deg, lon deg, alt m AMSL of the plane origin
    # or instead of origin (the origin is then the goal):
    # goal = [47.397742, 8.545594, 488.0]
    deploy = [47.398911, 8.546300]          # optional: p_s as lat/lon (D must match route.D)
    altitude = 10.0                         # m above the origin, the transit altitude

    [flight]
    rate_hz = 50.0                # control period 1/rate_hz
    rate_timeout_s = 0.5          # a leader drops its feedforward when sdot is older
    telemetry_timeout_s = 0.5     # a vehicle is marked stale when its telemetry is older
    neighbour_timeout_s = 1.0     # distributed: a neighbour's state older than this is stale;
                                  # until then it is dead-reckoned (position + velocity x age)
    failsafe = "hold"             # hold | land: what the runner does to a failed vehicle
    start = "perturbed"           # perturbed: the paper's start where the vehicles are;
                                  # acquire: fly to the stations first (`fly`'s default
                                  # when the key is absent; `demo` uses perturbed)
    station_tolerance_m = 0.5     # acquisition tolerance (a vehicle whose estimate wanders
                                  # wider: 3 x its profile's estimate_wander_m)
    acquire_timeout_s = 120.0
    settle_s = 5.0                # all inside A for this long after T_g: the transit is done
    max_time_s = 0.0              # stop the transit loop at this mission time (0 = mission T)
    connect_timeout_s = 10.0      # wall time to wait for each vehicle's first HEARTBEAT
    delay_compensation = false    # true: the laws get each agent's state predicted over the
                                  # delay to its command (model/lookahead.py); false: the
                                  # sampled states, the paper's laws exactly
    link_delay_s = 0.0            # s, the vehicle link's one-way delay (a radio's): tracking
                                  # targets are sent this far ahead, and in real time each
                                  # vehicle's telemetry is predicted over its age (this plus
                                  # the time since it arrived); 0: the states as they arrive
    extrapolate_rate = false      # true: a leader extrapolates a late sdot to its period's
                                  # time (the slope of its two newest); false: as it came

Frames (docs/architecture.md, 'Frames in one place'): every conversion calls
:mod:`chua_mission.mavlink.frames`. A vehicle
reports LOCAL_POSITION_NED about its own local origin; :class:`VehicleFrame` holds that origin's
place in the mission plane, found from HOME_POSITION (geodetic home plus the home's local
position) or, when the autopilot sends none, from simultaneous GLOBAL_POSITION_INT and
LOCAL_POSITION_NED samples. Positions then map as ``plane = offset + ENU(local)[:2]``;
velocities and accelerations only swap axes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from chua_mission.errors import ConfigError
from chua_mission.mavlink import frames
from chua_mission.tomlfields import Table

DEFAULT_ORIGIN = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home, deg, deg, m AMSL
FAILSAFES = ("hold", "land")
ON_FAILURE = ("hold-all", "continue")
STARTS = ("perturbed", "acquire")
# s of wall time. In lockstep every staleness, silence and timeout rule is measured in the
# vehicles' simulated time, which stands still while any participant is paused; only a
# participant that never answers (a killed process, a cut link) needs the wall clock. A
# lockstep wait gives up after this long: far above any pause of a loaded machine (2-core
# machines under full load were seen pausing one process for about 2 s), and counted as
# ``lockstep_watchdog`` in the summary. After one such wait, waits for the same missing
# participant are short (LOCKSTEP_LATE_S), so the flight goes on in simulated time and the
# mission's failure rules judge the silence.
LOCKSTEP_WATCHDOG_S = 10.0
LOCKSTEP_LATE_S = 0.05
# The ground station's own lockstep watchdog (its telemetry and the agents' states): in a
# distributed flight every vehicle stands still while one agent waits for a silent neighbour;
# the agents, nearest the silence, give up first and apply the failure policy, the station later.
STATION_WATCHDOG_S = 2 * LOCKSTEP_WATCHDOG_S


@dataclass(frozen=True)
class FlightSettings:
    """Runner settings ([flight] table, overridable from the command line)."""

    rate_hz: float = 50.0  # Hz
    # s: a leader holds the last sdot (it changes slowly) over a gap this long, then drops its
    # feedforward; as long as telemetry may be old before the vehicle is stale. On a lossy
    # radio (10 % in bursts of 4, 40 +- 20 ms) 0.1 s left PX4 SIH leaders 2.9 leader-seconds
    # without the rate, degraded
    rate_timeout_s: float = 0.5
    telemetry_timeout_s: float = 0.5  # s
    # s: an agent dead-reckons a neighbour's newest CHUA_STATE (position + velocity x age, by
    # its time of validity) this long, then it is stale (the failure policy). Longer than the
    # vehicle's own telemetry timeout: on a swarm radio losing 10 % in bursts of 4 (40 +- 20
    # ms), some neighbour of 1 leader + 9 followers is silent for more than 0.5 s in 86 % of
    # 40 s flights, for more than 1 s in 0.3 % (benchmarks/bench_radio.py --links-only)
    neighbour_timeout_s: float = 1.0
    failsafe: str = "hold"
    on_failure: str = "hold-all"  # a vehicle failed in the transit: the swarm holds, or continue
    start: str = "perturbed"
    station_tolerance_m: float = 0.5  # m
    takeoff_tolerance_m: float = 1.0  # m (PX4 SIH's EKF altitude wanders ~0.5 m in hover)
    abort_error_m: float = 0.0  # m, divergence bound of the transit; 0 = max(5 m, R_A / 2)
    acquire_timeout_s: float = 120.0  # s
    settle_s: float = 5.0  # s
    max_time_s: float = 0.0  # s, 0 = the mission's T
    connect_timeout_s: float = 10.0  # s (wall), wait for each vehicle's first HEARTBEAT
    delay_compensation: bool = False  # the laws fed states predicted over the delay
    # s: the vehicle link's one-way delay (flight/control/latency.py); 0: the paper's laws
    # on the states as they arrive, to the last digit
    link_delay_s: float = 0.0
    extrapolate_rate: bool = False  # a leader extrapolates a late rate (control/agents.py)

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class World:
    """Where the mission plane is: its geodetic origin and the transit altitude."""

    origin: frames.GeoOrigin
    altitude: float  # m above the origin (ENU up)
    deploy_latlon: tuple[float, float] | None = None  # p_s if given geodetically

    def plane_to_latlon(self, xy: np.ndarray) -> tuple[float, float]:
        lat, lon, _ = frames.plane_to_geodetic(np.asarray(xy, dtype=float), self.origin,
                                               self.altitude)
        return float(lat), float(lon)

    def latlon_to_plane(self, lat: float, lon: float) -> np.ndarray:
        return frames.geodetic_to_plane(lat, lon, self.origin.alt_m + self.altitude,
                                        self.origin)


def _latlon(t: Table, key: str, n: tuple[int, ...]) -> tuple[float, ...]:
    raw = t.raw(key)
    if not isinstance(raw, list) or len(raw) not in n:
        raise t.error(key, raw, f"must be [lat_deg, lon_deg{', alt_m' if 3 in n else ''}]")
    v = t.floats(key)
    if not -90 <= v[0] <= 90:
        raise t.error(key, raw, "latitude must be in [-90, 90] degrees")
    if not -180 <= v[1] <= 180:
        raise t.error(key, raw, "longitude must be in [-180, 180] degrees")
    return v


def load_world(mission: Any, altitude: float | None = None) -> World:
    """World from the mission's ``[world]`` table (defaults: PX4 SITL home, 10 m altitude).

    With ``goal = [lat, lon, alt]`` the origin is placed so that the mission's ``route.goal``
    lands on that point.
    """
    t = Table(mission.extensions.get("world", {}), "world", mission.source)
    t.reject_unknown({"origin", "goal", "deploy", "altitude"})
    if t.has("origin") and t.has("goal"):
        raise t.error("goal", t.raw("goal"), "give either world.origin or world.goal")
    if t.has("goal"):
        g = _latlon(t, "goal", (2, 3))
        goal_origin = frames.GeoOrigin(g[0], g[1], g[2] if len(g) == 3 else 0.0)
        # plane origin such that route.goal maps to the given point
        lat, lon, alt = frames.plane_to_geodetic(-np.asarray(mission.goal, dtype=float),
                                                 goal_origin)
        origin = frames.GeoOrigin(float(lat), float(lon), goal_origin.alt_m)
    else:
        o = _latlon(t, "origin", (3,)) if t.has("origin") else DEFAULT_ORIGIN
        origin = frames.GeoOrigin(*o)
    alt = altitude if altitude is not None else t.float("altitude", 10.0, gt=0)
    if not (alt > 0 and math.isfinite(alt)):
        raise ConfigError("--altitude", alt, "must be > 0 m")
    deploy = None
    if t.has("deploy"):
        d = _latlon(t, "deploy", (2,))
        deploy = (d[0], d[1])
        world = World(origin, alt, deploy)
        p_s = world.latlon_to_plane(*deploy)
        D = float(np.linalg.norm(p_s - np.asarray(mission.goal, dtype=float)))
        if abs(D - mission.D) > 0.5:
            raise t.error("deploy", list(d), f"is {D:.2f} m from the goal; route.D = "
                          f"{mission.D:g} m (must agree within 0.5 m)")
    return World(origin, alt, deploy)


def load_flight_settings(mission: Any, **overrides: Any) -> FlightSettings:
    """FlightSettings from the mission's ``[flight]`` table; ``overrides`` that are not None
    win (command-line options)."""
    t = Table(mission.extensions.get("flight", {}), "flight", mission.source)
    t.reject_unknown(set(FlightSettings.__dataclass_fields__))
    d = FlightSettings()
    kw = dict(
        rate_hz=t.float("rate_hz", d.rate_hz, gt=0, le=1000),
        rate_timeout_s=t.float("rate_timeout_s", d.rate_timeout_s, gt=0),
        telemetry_timeout_s=t.float("telemetry_timeout_s", d.telemetry_timeout_s, gt=0),
        neighbour_timeout_s=t.float("neighbour_timeout_s", d.neighbour_timeout_s, gt=0),
        failsafe=t.str("failsafe", d.failsafe, choices=FAILSAFES),
        on_failure=t.str("on_failure", d.on_failure, choices=ON_FAILURE),
        start=t.str("start", d.start, choices=STARTS),
        station_tolerance_m=t.float("station_tolerance_m", d.station_tolerance_m, gt=0),
        takeoff_tolerance_m=t.float("takeoff_tolerance_m", d.takeoff_tolerance_m, gt=0),
        abort_error_m=t.float("abort_error_m", d.abort_error_m, ge=0),
        acquire_timeout_s=t.float("acquire_timeout_s", d.acquire_timeout_s, gt=0),
        settle_s=t.float("settle_s", d.settle_s, ge=0),
        max_time_s=t.float("max_time_s", d.max_time_s, ge=0),
        connect_timeout_s=t.float("connect_timeout_s", d.connect_timeout_s, gt=0),
        delay_compensation=t.bool("delay_compensation", d.delay_compensation),
        link_delay_s=t.float("link_delay_s", d.link_delay_s, ge=0, le=1),
        extrapolate_rate=t.bool("extrapolate_rate", d.extrapolate_rate),
    )
    for k, v in overrides.items():
        if v is not None:
            kw[k] = v
    if not kw["rate_hz"] > 0:
        raise ConfigError("--rate", kw["rate_hz"], "must be > 0 Hz")
    return FlightSettings(**kw)


@dataclass(frozen=True)
class VehicleFrame:
    """A vehicle's local NED origin in the mission plane (m) and its height above the origin."""

    offset: tuple[float, float]  # plane position of the vehicle's local origin, m
    up: float  # m, ENU height of the local origin above the mission origin

    def position(self, ned: tuple[float, float, float]) -> np.ndarray:
        """Local NED position -> (x, y, up) in the mission frame, m."""
        e = frames.ned_to_enu(np.asarray(ned, dtype=float))
        return np.array([e[0] + self.offset[0], e[1] + self.offset[1], e[2] + self.up])

    def local_ned(self, plane_xy: np.ndarray, up: float) -> np.ndarray:
        """Mission plane (x, y) and height above the origin -> local NED, m."""
        enu = np.array([plane_xy[0] - self.offset[0], plane_xy[1] - self.offset[1],
                        up - self.up])
        return frames.enu_to_ned(enu)

    @staticmethod
    def velocity_enu(vel_ned: tuple[float, float, float]) -> np.ndarray:
        return frames.ned_to_enu(np.asarray(vel_ned, dtype=float))

    @staticmethod
    def to_ned(vec_enu: np.ndarray) -> np.ndarray:
        return frames.enu_to_ned(np.asarray(vec_enu, dtype=float))

    @classmethod
    def from_home(cls, origin: frames.GeoOrigin, lat_deg: float, lon_deg: float, alt_m: float,
                  home_local_ned: tuple[float, float, float]) -> VehicleFrame:
        """From HOME_POSITION: geodetic home and the home's position in the local frame."""
        home_enu = frames.geodetic_to_enu(lat_deg, lon_deg, alt_m, origin)
        loc = frames.ned_to_enu(np.asarray(home_local_ned, dtype=float))
        o = home_enu - loc
        return cls((float(o[0]), float(o[1])), float(o[2]))

    @classmethod
    def from_pairs(cls, origin: frames.GeoOrigin,
                   pairs: list[tuple[tuple[float, float, float], tuple[float, float, float]]]
                   ) -> VehicleFrame:
        """From simultaneous (GLOBAL_POSITION_INT lat/lon/alt, LOCAL_POSITION_NED) samples."""
        if not pairs:
            raise ValueError("no simultaneous GLOBAL_POSITION_INT/LOCAL_POSITION_NED samples")
        g = np.array([p[0] for p in pairs])  # (k, 3) lat, lon, alt
        loc = frames.ned_to_enu(np.array([p[1] for p in pairs]))  # (k, 3)
        enu = frames.geodetic_to_enu(g[:, 0], g[:, 1], g[:, 2], origin)
        o = (enu - loc).mean(axis=0)
        return cls((float(o[0]), float(o[1])), float(o[2]))
