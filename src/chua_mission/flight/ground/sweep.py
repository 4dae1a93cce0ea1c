"""The frequency sweep of ``chua-mission identify --sweep``: the tilt's lag.

A multicopter accelerates sideways by tilting; its tilt follows the attitude setpoint through
the attitude and rate loops, about a first order (``acceleration_lag_s`` of
:class:`~chua_mission.model.response.ResponseModel`). A step test hardly tells that lag from
the dead time; above a few hertz it is what attenuates the response, and what a
delay-compensated formation meets when it rings there (docs/vehicle-models.md).

After the step test, per frequency f in ``sweep_hz``: :data:`SWEEP_S` seconds (times
``duration_scale``) of the followers' setpoint form on the north axis, the velocity of a
double integrator driven by ``A cos(w t)`` with ``A cos(w t)`` as feedforward (``v_sp = A / w
sin(w t)``, ``A`` the test's ``accel_mps2``, ``w = 2 pi f``), then :data:`REST_S` seconds at
velocity 0. Its rows (:func:`sweep_rows`) are sampled at the setpoint rate, not at the step
test's 10 Hz: the fit (:func:`chua_mission.model.identify.fit_response`) reads the sweep at
the frequencies it has.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from chua_mission.flight.vehicle import commands as cmd
from chua_mission.model.identify import SWEEP

SWEEP_S = 6.0  # s at each frequency (times duration_scale)
REST_S = 2.0  # s at velocity 0 after each


def sweep_setpoint(accel: float, f_hz: float, t: float) -> tuple[float, float]:
    """(v_sp m/s, a_sp m/s^2) of the sweep at ``f_hz``, ``t`` s into it."""
    w = 2.0 * math.pi * f_hz
    return accel / w * math.sin(w * t), accel * math.cos(w * t)


async def run_sweep(st: Any, rec: Any, guard: Callable[[], None], streamer: Any,
                    say: Callable[[str], None]) -> None:
    """Fly the sweep (module docstring), each phase's start recorded in ``rec.sweep_phases``."""
    A = st.accel_mps2
    for f in st.sweep_hz:
        dur = SWEEP_S * st.duration_scale
        say(f"sweep: {f:g} Hz ({dur:.1f} s)")

        def sp(t: float, f: float = f) -> tuple:
            v, a = sweep_setpoint(A, f, t)
            return cmd.MASK_VELOCITY_ACCELERATION, (0, 0, 0), (v, 0, 0), (a, 0, 0)

        t0 = await streamer.run(dur, sp, guard=guard)
        rec.sweep_phases.append((f"{SWEEP}{f:g}", t0, dur, f))
        t1 = await streamer.run(REST_S, lambda t: (cmd.MASK_VELOCITY, (0, 0, 0), (0, 0, 0),
                                                   (0, 0, 0)), guard=guard)
        rec.sweep_phases.append((f"stop_{SWEEP}{f:g}", t1, REST_S, 0.0))


def sweep_rows(rec: Any, st: Any) -> list[tuple]:
    """The sweep's rows of :data:`chua_mission.model.identify.COLUMNS`, at the setpoint rate
    from each phase start (after the step test's rows, on its time axis)."""
    if not rec.sweep_phases:
        return []
    S = np.array(rec.samples)
    ts, o = S[:, 0], rec.origin
    t_seq0 = rec.phase_starts[0][1]
    out = []
    for name, start, dur, f in rec.sweep_phases:
        for j in range(int(math.floor(dur * st.rate_hz + 1e-9))):
            pt = j / st.rate_hz
            t = start + pt
            if t > ts[-1]:
                break
            x, y, z, vx, vy, vz = (float(np.interp(t, ts, S[:, c])) for c in range(1, 7))
            vsp, asp = sweep_setpoint(st.accel_mps2, f, pt) if f > 0 else (0.0, math.nan)
            out.append((name, round(dur, 3), round(t - t_seq0, 3), round(pt, 3), vsp, asp,
                        x - o[0], y - o[1], z - o[2], vx, vy, vz))
    return out
