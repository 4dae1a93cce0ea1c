"""What an emulated vehicle accepts and can represent: plausibility bounds on inbound values
and on its own state, so that nothing a client sends can make a message unpackable.

The wire limits: GLOBAL_POSITION_INT carries lat/lon in degE7 (int32, |lat| <= 90 deg),
alt and relative_alt in mm (int32: +-2,147 km), velocities in cm/s (int16); LOCAL_POSITION_NED
float32. The bounds below stay well inside them:

- a setpoint with a position beyond MAX_SETPOINT_POSITION_M from home, or a velocity or
  acceleration component beyond MAX_SETPOINT_RATE, is treated like a non-finite one (PX4
  ignores it, ArduCopter stops) - the emulator's own rule: no real vehicle flies to 5,000 km
  or at 1e20 m/s, and a real autopilot would saturate it at its limits, which a profile with
  no limits (emulated-ideal) does not have;
- the vehicle's own state is kept within ENVELOPE_M horizontally, ENVELOPE_ALT_M up and
  ENVELOPE_SPEED per axis (clamped after every step), so a limit-free profile cannot run away.
"""

from __future__ import annotations

import math

MAX_SETPOINT_POSITION_M = 1_000_000.0  # m from home, per axis
MAX_SETPOINT_RATE = 10_000.0  # m/s or m/s^2, per axis
ENVELOPE_M = 1_000_000.0  # m, |north|, |east| of the vehicle
ENVELOPE_ALT_M = 100_000.0  # m above home
ENVELOPE_SPEED = 1_000.0  # m/s per axis


def plausible(pos: tuple, vel: tuple, acc: tuple) -> bool:
    """Every given (not None) value finite and within the setpoint bounds."""
    for x in pos:
        if x is not None and not (math.isfinite(x) and abs(x) <= MAX_SETPOINT_POSITION_M):
            return False
    for x in vel + acc:
        if x is not None and not (math.isfinite(x) and abs(x) <= MAX_SETPOINT_RATE):
            return False
    return True


def clamp_state(p: list[float], v: list[float]) -> bool:
    """Clamp position p and velocity v (NED lists, in place) to the envelope; a velocity
    component pointing out of a face it touches is zeroed. False if a value is not finite."""
    for i in range(3):
        if not (math.isfinite(p[i]) and math.isfinite(v[i])):
            return False
    lo = (-ENVELOPE_M, -ENVELOPE_M, -ENVELOPE_ALT_M)
    hi = (ENVELOPE_M, ENVELOPE_M, math.inf)  # down: the ground is dynamics.py's
    for i in range(3):
        if p[i] < lo[i]:
            p[i] = lo[i]
            v[i] = max(v[i], 0.0)
        elif p[i] > hi[i]:
            p[i] = hi[i]
            v[i] = min(v[i], 0.0)
        if v[i] > ENVELOPE_SPEED:
            v[i] = ENVELOPE_SPEED
        elif v[i] < -ENVELOPE_SPEED:
            v[i] = -ENVELOPE_SPEED
    return True


def int32(x: float) -> int:
    """Round to int and clamp to int32 (a packing guard; the envelope keeps values inside)."""
    if not math.isfinite(x):
        return 0
    return max(-2147483648, min(2147483647, int(round(x))))
