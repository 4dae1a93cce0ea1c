"""The garbage collector around a control loop, shared by the ground station's transit and
the onboard agent's: one full collection before the vehicles depend on our setpoints, then
collect rarely while they do."""

from __future__ import annotations

import contextlib
import gc


@contextlib.contextmanager
def quiet_collector():
    """A transit loop allocates many short-lived objects and no reference cycles: move what
    exists out of the collector's way and collect rarely, so no collection pause lands between
    telemetry and setpoints (restored afterwards). No full collection here: on a starved
    machine one takes longer than an autopilot waits for its next offboard setpoint (PX4's
    loss timeout is 1 s); :func:`collect_before_control` runs it before the vehicles depend on
    our setpoints."""
    threshold = gc.get_threshold()
    gc.freeze()
    gc.set_threshold(100_000, 50, 100)
    try:
        yield
    finally:
        gc.set_threshold(*threshold)
        gc.unfreeze()


def collect_before_control() -> None:
    """A full garbage collection now, before any vehicle depends on our setpoint stream (the
    transit's :func:`quiet_collector` then only freezes what exists)."""
    gc.collect()


__all__ = ["collect_before_control", "quiet_collector"]
