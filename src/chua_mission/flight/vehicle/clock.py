"""The clock a real-time flight runs on: the wall clock or the vehicles' own clock.

The centralised runner reads its time from one of these objects (``Flight.clock``): the
mission time, the pacing of the control period, the wait for a period's telemetry, the
staleness of each vehicle's telemetry and the phases' time limits. A lockstep flight runs on
the vehicles' period count instead (:mod:`~..ground.state`); protocol retries always
run on the wall clock (the peer retries on its own).

- :class:`WallClock`: the monotonic clock. Real vehicles and simulators at real-time speed.
- :class:`VehicleClock`: the vehicles' time, from the ``time_boot_ms`` of their
  LOCAL_POSITION_NED. For simulators that run slower or faster than real time (ArduCopter
  ``--speedup``, PX4 SIH ``PX4_SIM_SPEED_FACTOR``, ``chua-mission emulate --speed``): the
  mission then advances with the vehicles, not with a wall clock they cannot keep up with.
  Each vehicle's offset is taken when the clock is (re)started; the clock reads the high
  median over the active vehicles of their time elapsed since then (never backwards), so one
  stalled, late or rebooted vehicle neither stops nor jumps it. A duration the runner waits
  for (a period, the telemetry's grace) becomes wall time through the real-time factor
  measured over the last seconds, and no such wait exceeds :data:`WATCHDOG_S` of wall time;
  a vehicle silent for :data:`~chua_mission.flight.settings.STATION_WATCHDOG_S` of wall time is
  stale whatever the others' clock says.

Both measure the real-time factor (vehicle seconds per wall second) from the same
timestamps, for the summary and the log.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from chua_mission.flight.settings import LOCKSTEP_WATCHDOG_S, STATION_WATCHDOG_S

CLOCKS = ("wall", "vehicle")
WATCHDOG_S = LOCKSTEP_WATCHDOG_S  # s of wall time: the longest wait for vehicle time
FACTOR_WINDOW_S = 2.0  # s of wall time over which the recent real-time factor is measured
FACTOR_MIN = 0.01  # a slower measured factor is taken as this (a stalled clock)
# the wall clock flies vehicles whose clock runs at this many vehicle seconds per wall
# second: far wider than a real-time vehicle drifts on a loaded machine, far narrower than
# a simulator run at another speed
WALL_FACTOR_RANGE = (0.6, 1.5)
STUCK_FACTOR = 0.25  # the wall clock: a vehicle clock this slow is a lockstep emulator's
VEHICLE_STUCK_FACTOR = 0.02  # the vehicle clock: this slow does not advance at all


class _Factor:
    """The real-time factor from (wall, vehicle) readings: overall since the start and over
    the last FACTOR_WINDOW_S of wall time."""

    def __init__(self) -> None:
        self.start: tuple[float, float] | None = None
        self.recent: deque[tuple[float, float]] = deque()

    def reset(self, wall: float, vehicle: float) -> None:
        self.start = (wall, vehicle)
        self.recent = deque([(wall, vehicle)])

    def add(self, wall: float, vehicle: float) -> None:
        r = self.recent
        r.append((wall, vehicle))
        while len(r) > 2 and wall - r[1][0] >= FACTOR_WINDOW_S:
            r.popleft()

    @staticmethod
    def _ratio(a: tuple[float, float], b: tuple[float, float]) -> float | None:
        dw = b[0] - a[0]
        return (b[1] - a[1]) / dw if dw > 0 else None

    def overall(self) -> float | None:
        if self.start is None or not self.recent:
            return None
        return self._ratio(self.start, self.recent[-1])

    def window(self) -> float | None:
        r = self.recent
        if len(r) < 2 or r[-1][0] - r[0][0] < 0.25 * FACTOR_WINDOW_S:
            return None
        return self._ratio(r[0], r[-1])


class _Vehicles:
    """Per-vehicle offsets and the high median of the vehicles' elapsed time (s)."""

    def __init__(self) -> None:
        self.links: Mapping[str, Any] = {}
        self.active: Callable[[], Iterable[str]] = lambda: ()
        self.offset: dict[str, int] = {}  # time_boot_ms at the (re)start
        self.base = 0.0  # s: the reading at the (re)start (the clock never jumps back)
        self.last = 0.0

    def elapsed(self, aid: str) -> float | None:
        loc = self.links[aid].telemetry.local
        if loc is None:
            return None
        off = self.offset.get(aid)
        if off is None:  # first seen after the start: it joins at the current reading
            off = self.offset[aid] = loc.time_boot_ms - int(round(1e3 * (self.last - self.base)))
        return self.base + (loc.time_boot_ms - off) / 1e3

    def restart(self) -> None:
        self.base = self.last
        self.offset = {a: lk.telemetry.local.time_boot_ms for a, lk in self.links.items()
                       if lk.telemetry.local is not None}

    def read(self) -> float:
        vals = sorted(e for e in (self.elapsed(a) for a in self.active()) if e is not None)
        if vals:
            self.last = max(self.last, vals[len(vals) // 2])
        return self.last


class WallClock:
    """The monotonic clock; it also measures the vehicles' real-time factor."""

    name = "wall"
    summary_name = "realtime"

    def __init__(self, speed: float = 1.0) -> None:
        self.speed = speed  # what the fleet file says (1: real time)
        self._veh = _Vehicles()
        self._factor = _Factor()
        self.calibrated: float | None = None  # the factor the connect phase measured

    def bind(self, links: Mapping[str, Any], active: Callable[[], Iterable[str]]) -> None:
        """Read the vehicles of ``links`` (filled later), those ``active()`` returns."""
        self._veh.links, self._veh.active = links, active

    def calibrate(self, factor: float) -> None:
        self.calibrated = factor

    def start(self) -> None:
        """Zero the per-vehicle offsets and the factor (at connect and the transit's
        start)."""
        self._veh.restart()
        self._factor.reset(time.monotonic(), self._veh.read())

    def sample(self) -> None:
        """One reading for the real-time factor (once per control period)."""
        self._factor.add(time.monotonic(), self._veh.read())

    def realtime_factor(self) -> float | None:
        """Vehicle seconds per wall second since :meth:`start`."""
        return self._factor.overall()

    def now(self) -> float:
        return time.monotonic()

    def wall(self, dt: float) -> float:
        """Wall seconds that ``dt`` seconds of this clock take."""
        return dt

    def stalled(self) -> float:
        """Wall seconds since this clock last advanced."""
        return 0.0

    def stale(self, aid: str, timeout_s: float) -> str | None:
        """Why vehicle ``aid``'s newest telemetry is stale, or None."""
        age = time.monotonic() - self._veh.links[aid].telemetry.local_at
        return f"telemetry stale ({age:.2f} s)" if age > timeout_s else None

    def refusal(self, factor: float) -> str | None:
        """Why vehicles whose clock runs at ``factor`` cannot fly on this clock, or None."""
        lo, hi = WALL_FACTOR_RANGE
        if lo <= factor <= hi:
            return None
        return (f"the vehicles' clock runs at {factor:.2f} s per wall second (outside "
                f"{lo:g}..{hi:g}): a wall-clock flight would run the mission, its periods and "
                f"timeouts {1 / factor:.2g} times as fast as the vehicles; fly on their clock "
                "(fly --clock vehicle, or the fleet file's [fleet] speed)")

    stuck_factor = STUCK_FACTOR


class VehicleClock(WallClock):
    """The vehicles' own clock (see the module docstring)."""

    name = "vehicle"
    summary_name = "vehicle"
    stuck_factor = VEHICLE_STUCK_FACTOR

    def __init__(self, speed: float = 1.0) -> None:
        super().__init__(speed)
        self._advanced = (time.monotonic(), 0.0)  # (wall, reading) when it last advanced

    def start(self) -> None:
        super().start()
        self._advanced = (time.monotonic(), self._veh.last)

    def now(self) -> float:
        v = self._veh.read()
        if v > self._advanced[1]:
            self._advanced = (time.monotonic(), v)
        return v

    def stalled(self) -> float:
        self.now()
        return time.monotonic() - self._advanced[0]

    def factor_now(self) -> float:
        """The recent real-time factor (before one is measured: the connect phase's, else
        the fleet's speed)."""
        f = self._factor.window()
        if f is None:
            f = self.calibrated if self.calibrated is not None else self.speed
        return max(f, FACTOR_MIN)

    def wall(self, dt: float) -> float:
        return min(dt / self.factor_now(), WATCHDOG_S)

    def stale(self, aid: str, timeout_s: float) -> str | None:
        age_wall = time.monotonic() - self._veh.links[aid].telemetry.local_at
        if age_wall > STATION_WATCHDOG_S:
            return (f"telemetry stale: nothing for {age_wall:.1f} s of wall time "
                    f"(vehicle-clock watchdog {STATION_WATCHDOG_S:g} s)")
        mine = self._veh.elapsed(aid)
        age = self.now() - mine if mine is not None else 0.0
        return f"telemetry stale ({age:.2f} s vehicle time)" if age > timeout_s else None

    def refusal(self, factor: float) -> str | None:
        return None


def make_flight_clock(clock: str | WallClock | None, speed: float = 1.0) -> WallClock:
    """``"wall"`` (default), ``"vehicle"`` or a clock object."""
    if isinstance(clock, WallClock):
        return clock
    if clock is None or clock == "wall":
        return WallClock(speed)
    if clock == "vehicle":
        return VehicleClock(speed)
    raise ValueError(f"clock = {clock!r}: must be one of {', '.join(CLOCKS)}")


__all__ = ["CLOCKS", "VehicleClock", "WallClock", "make_flight_clock"]
