"""A radio's delay on the vehicle link, flown through (``[flight] link_delay_s``, 0 by default).

Over a radio a setpoint reaches the autopilot one link delay after it is sent, and a
LOCAL_POSITION_NED sample is one link delay old when it arrives (more while the loop waits
for the next: a lost burst, a late period). With the paper's laws on the states as they
arrive, a leader's position target is where its virtual state was one delay ago when the
autopilot gets it, and the laws and the formation error compare a position one delay old or
more with the reference of now: on PX4 SIH over 40 +- 20 ms both lags are about 0.1 m at
the transit's 2 m/s, along the route. A flight stack on such a link does what this module
does with ``link_delay_s`` = d:

- :func:`lead_targets`: a tracking target (``flight/control/tracking.py``) is sent predicted
  over d from the state the tracker integrated, x + w d (+ a d^2 / 2 and w + a d for a
  follower's): it is where the virtual state is when the autopilot applies it. The tracker
  itself, and every law, are unchanged.
- :func:`predict_own`: in real time each vehicle's newest sample is predicted over its age,
  d plus the time since it arrived, with its own velocity, to the period's time (the states'
  time of validity: a distributed agent's CHUA_STATE then carries the period's time). In
  lockstep the telemetry carries the vehicles' clock and is never late (docs/emulator.md),
  so its age is zero and nothing is predicted.

With d = 0 both are the identity (the arrays are not touched): a flight on clean links is the
paper's to the last digit.
"""

from __future__ import annotations

import time
from collections.abc import Iterable

import numpy as np


def lead_targets(X: np.ndarray, W: np.ndarray, A: np.ndarray | None, nl: int, d: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Tracking targets (n, 2) positions ``X`` and velocities ``W`` predicted over the
    uplink delay ``d`` (s): leaders (the first ``nl`` rows) at their constant velocity,
    followers with their commanded accelerations ``A`` (n - nl, 2; None: none). New arrays;
    with ``d`` = 0 the inputs themselves."""
    if not d > 0.0:
        return X, W
    Xd, Wd = X + W * d, W.copy()
    if A is not None and len(A):
        Xd[nl:] += 0.5 * A * d * d
        Wd[nl:] += A * d
    return Xd, Wd


def telemetry_ages(arrived: np.ndarray, now: float, d: float) -> np.ndarray:
    """Each sample's age at ``now`` (s): the link's delay ``d`` plus the time since it arrived
    (``arrived``: (n,) arrival times on the same clock as ``now``)."""
    return d + np.maximum(0.0, now - np.asarray(arrived, dtype=float))


def predict_own(P: np.ndarray, V: np.ndarray, ages: np.ndarray) -> np.ndarray:
    """Positions ``P`` (n, >= 2) predicted over ``ages`` (n,) with the horizontal velocities
    of ``V`` (n, >= 2): a new array, the vertical axis as measured."""
    out = np.array(P, dtype=float, copy=True)
    out[:, :2] += V[:, :2] * np.asarray(ages, dtype=float)[:, None]
    return out


def aged_positions(P: np.ndarray, V: np.ndarray, arrived: Iterable[float], d: float,
                   lockstep: bool) -> np.ndarray:
    """The positions the laws get: in real time with a link delay ``d`` > 0 each row of ``P``
    predicted over its sample's age to now (:func:`telemetry_ages` of the arrival times
    ``arrived``, on :func:`time.monotonic`'s clock, read only then), else ``P`` itself."""
    if lockstep or not d > 0.0:
        return P
    ages = telemetry_ages(np.fromiter(arrived, dtype=float), time.monotonic(), d)
    return predict_own(P, V, ages)


__all__ = ["aged_positions", "lead_targets", "predict_own", "telemetry_ages"]
