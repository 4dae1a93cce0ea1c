"""The two clocks of the emulator: real time and lockstep (docs/architecture.md,
'Time is injected').

Both give the wall time (``now()``, s, monotonic) that protocol timers use, since the client
on the other end retries on the wall clock. They differ in what advances a vehicle:

- :class:`RealTimeClock`: the fleet steps every vehicle once per ``period_s / speed`` of wall
  time (deadlines are absolute, so periods do not drift); vehicle time follows the wall clock,
  ``speed`` vehicle seconds per wall second (1 by default; like a simulator run slower or
  faster than real time, e.g. ArduCopter ``--speedup`` or PX4 ``PX4_SIM_SPEED_FACTOR``:
  time_boot_ms, the streams, the physics and the offboard-loss timeout all run on vehicle
  time, the protocol timers on the wall clock).
- :class:`LockstepClock`: a vehicle advances exactly one period each time a
  SET_POSITION_TARGET_LOCAL_NED addressed to it (target_system = its id or 0) arrives, whether
  the autopilot rules accept the setpoint or not, and also when an injected link fault (loss,
  outage) drops it; one that fails the signature check does not count; nothing else advances it
  (besides ``EmulatedVehicle.advance`` in process). A run is therefore deterministic and as
  fast as client and emulator can exchange messages, and time_boot_ms / time_usec are
  vehicle time.
"""

from __future__ import annotations

import time

from chua_mission.fleet import SPEED_RANGE  # vehicle s per wall s


class RealTimeClock:
    """Vehicles advance with the wall clock, ``speed`` vehicle seconds per wall second."""

    lockstep = False

    def __init__(self, speed: float = 1.0) -> None:
        lo, hi = SPEED_RANGE
        if not lo <= speed <= hi:
            raise ValueError(f"speed = {speed!r}: must be in {lo:g}..{hi:g} vehicle s per "
                             "wall s")
        self.speed = float(speed)

    def now(self) -> float:
        return time.monotonic()


class LockstepClock:
    """Vehicles advance one period per setpoint received (see the module docstring)."""

    lockstep = True
    speed = 1.0  # unused: lockstep vehicles have no wall-clock speed

    def now(self) -> float:
        return time.monotonic()


Clock = RealTimeClock | LockstepClock


def make_clock(clock: str | Clock | None, speed: float = 1.0) -> Clock:
    """``"realtime"`` (at ``speed``), ``"lockstep"``, a clock object, or None (real time)."""
    if clock is None or clock == "realtime":
        return RealTimeClock(speed)
    if clock == "lockstep":
        return LockstepClock()
    if isinstance(clock, RealTimeClock | LockstepClock):
        return clock
    raise ValueError(f"clock = {clock!r}: must be 'realtime', 'lockstep' or a clock object")
