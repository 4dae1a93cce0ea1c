"""``run_check``: is this mission flyable on this vehicle? (paper Sections IV-E,
V-A).

The paper's own warnings become measured checks: the band constrains the reference, not the
vehicles; an anchored follower at rest behind a moving leader is commanded c_p |pdot| by its
damper alone; the stop at T_g is ideal; fixed offsets give no collision avoidance; and the
analysis assumes exact, delay-free information. The mission's ensemble is run twice:

* ``ideal``: the paper's equations (:func:`chua_mission.model.simulation.simulate`, RK4);
* ``sampled``: the same laws evaluated every 1/rate s, held and applied after the profile's
  latency (:func:`chua_mission.model.sampled.simulate_sampled`).

Vehicles are taken to be at rest before t = 0 (a multicopter hovering at its start point):
a leader whose first command is v is asked for a velocity step v at the first setpoint.
Commanded leader acceleration and jerk are the derivatives of the velocity setpoints (ideal:
the exact derivatives of eq:leader along the solution; sampled: differences of consecutive
setpoints over 1/rate). Follower acceleration is the eq:follower_law command; follower jerk
its derivative (ideal) or setpoint difference (sampled).

The work is split by concept: :mod:`chua_mission.check.ensemble` flies the two runs,
:mod:`chua_mission.check.measured` measures them, :mod:`chua_mission.check.static` holds the
checks that need no simulation; this module validates the arguments, runs the ensemble in
chunks of :data:`CHUNK_TRIALS` trials, merges the chunks and assembles the
:class:`~chua_mission.check.report.CheckReport`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING

from threadpoolctl import threadpool_limits

from chua_mission.check.blackout import blackout_check
from chua_mission.check.ensemble import Progress, _ensemble, _simulated_checks
from chua_mission.check.inner import delay, follower_velocity_ff, identified
from chua_mission.check.limits import WireSize, default_wire_size
from chua_mission.check.report import CheckReport, CheckResult
from chua_mission.check.static import (
    _geometry_check,
    _link_checks,
    _setpoint_types_check,
    _stability_checks,
    _wind_check,
)
from chua_mission.errors import ConfigError
from chua_mission.mavlink.flavour import autopilot_of
from chua_mission.profiles import VehicleProfile

if TYPE_CHECKING:
    from chua_mission.check.radio import Radio
    from chua_mission.mavlink.impair import ImpairSpec
    from chua_mission.mission import Mission
    from chua_mission.model.trials import InitialState

CHUNK_TRIALS = 16  # trials simulated together (peak RSS ~350 MB for paper-30, any count)


def run_check(mission: Mission, profile: VehicleProfile, *, trials: int | None = None,
              rate_hz: float | None = None, latency_s: float | None = None,
              wire_size: WireSize | None = None, progress: Progress | None = None,
              radio: Radio | None = None, impair: ImpairSpec | None = None) -> CheckReport:
    """Check ``mission`` (a :class:`chua_mission.mission.Mission`) against ``profile``.

    trials: ensemble size (default the mission's ``trials.count``); rate_hz, latency_s: the
    setpoint rate and latency of the sampled-data run and the stability analysis (default
    the profile's); wire_size: ``(msg_name, signed) -> bytes`` of one MAVLink frame (default
    computed from pymavlink's message definitions and the chua dialect XML); progress:
    optional ``f(stage, fraction)``, told each stage and the fraction of the work done (0..1,
    or None); radio: the :class:`~chua_mission.check.radio.Radio` the links ride on (default:
    the profile's per-link capacity); impair: the vehicle links' impairment
    (:class:`~chua_mission.mavlink.impair.ImpairSpec`) for the radio-blackout check
    (:mod:`chua_mission.check.blackout`; none without it). Returns a
    :class:`CheckReport`; ``report.ok`` is False when any check FAILs.
    """
    t0 = time.perf_counter()
    rate_hz, latency_s = _rate_and_latency(profile, rate_hz, latency_s, trials)
    wire_size = wire_size or default_wire_size
    say = progress or (lambda _msg, _done: None)
    notes = []

    dl = delay(profile, rate_hz, latency_s)
    if identified(profile):
        notes.append(_identified_note(profile, dl.text()))
    # the stability analysis (LAPACK, which releases the GIL) runs in a thread beside the
    # ensemble (Python-bound), and with one BLAS thread: on a shared 2-core machine OpenBLAS's
    # threads spin against the other processes (the 30-agent stability checks on px4-sih took
    # 38.8 s wall, 16.2 s CPU with OpenBLAS's 2 threads, 6.1 s and 2.9 s with one; load 13)
    init = _ensemble(mission, trials)
    R = init.n_runs
    with threadpool_limits(limits=1, user_api="blas"), ThreadPoolExecutor(1) as pool:
        stab = pool.submit(_stability_checks, mission, profile, rate_hz, dl.total)
        results = _ensemble_checks(mission, profile, init, rate_hz, dl.total, say)
        results += stab.result()
    results += _link_checks(mission, profile, rate_hz, wire_size, radio)
    if impair is not None:
        results.append(blackout_check(mission, profile, rate_hz, impair))
    results.append(_setpoint_types_check(mission, profile))
    results.append(_geometry_check(mission))
    wind = _wind_check(mission, profile)
    if wind is not None:
        results.append(wind)
    say("done", 1.0)
    if radio is not None:
        notes.append(f"link budget on the radio {radio}: MAVLink frames only, the radio's own "
                     "framing and sync take more of the air")
    family = autopilot_of(profile.flavour)
    if family is not None and family.offboard_acceleration_unlimited and mission.n_followers:
        notes.append("PX4 does not limit offboard acceleration setpoints by MPC_ACC_HOR_MAX: "
                     "the follower acceleration check is the only limit")
    if profile.acceleration_as_velocity_feedforward and not identified(profile):
        notes.append(f"{profile.name}: followers are flown as velocity setpoints with the "
                     "acceleration as feedforward; the checks model the paper's ideal inner "
                     "loops (kinematic leaders, double-integrator followers)")
    return CheckReport(mission.name, profile.name, rate_hz, latency_s, R, tuple(results),
                       time.perf_counter() - t0, tuple(notes))


def _rate_and_latency(profile: VehicleProfile, rate_hz: float | None, latency_s: float | None,
                      trials: int | None) -> tuple[float, float]:
    """The setpoint rate and latency to check (default the profile's), after checking them
    and ``trials``."""
    rate_hz = float(profile.setpoint_rate_hz if rate_hz is None else rate_hz)
    latency_s = float(profile.latency_s if latency_s is None else latency_s)
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError("rate_hz", rate_hz, "must be a number > 0 (Hz)")
    if not (math.isfinite(latency_s) and latency_s >= 0):
        raise ConfigError("latency_s", latency_s, "must be a number >= 0 (s)")
    if trials is not None and (isinstance(trials, bool) or int(trials) != trials or trials < 1):
        raise ConfigError("trials", trials, "must be an integer >= 1")
    return rate_hz, latency_s


def _identified_note(profile: VehicleProfile, delay_text: str) -> str:
    """The report's note on the identified inner loop the checks use."""
    r = profile.response
    return (
        f"{profile.name}: identified inner loop (dead time {r.dead_time_s:g} s, velocity "
        f"loop {r.velocity_loop_gain:.3g} 1/s"
        + (f" with integral {r.velocity_loop_integral_gain:.3g} 1/s^2"
           if r.velocity_loop_integral_gain else "")
        + f", drag {r.drag_per_s:.3g} 1/s, feedforward "
        f"gain {r.acceleration_ff_gain:.3g}, acceleration gain {r.acceleration_gain:.3g}) "
        f"in the stability analysis and the sampled-data run; followers flown as "
        + ("velocity one period ahead with acceleration feedforward"
           if follower_velocity_ff(profile) else "acceleration setpoints")
        + f"; delay from a sample to its effect: {delay_text}")


def _ensemble_checks(mission: Mission, profile: VehicleProfile, init: InitialState,
                     rate_hz: float, delay_s: float, say: Progress) -> list[CheckResult]:
    """The ideal and sampled-data runs of the ensemble ``init``, in chunks of CHUNK_TRIALS
    trials (bounded memory), merged: per check the worst chunk."""
    R = init.n_runs
    results: list[CheckResult] = []
    for lo in range(0, R, CHUNK_TRIALS):
        hi = min(R, lo + CHUNK_TRIALS)
        def chunk_say(msg: str, f: float | None, lo: int = lo, hi: int = hi) -> None:
            say(msg, None if f is None else (lo + (hi - lo) * f) / R)  # f: of this chunk

        chunk_say(f"trials {lo + 1}-{hi} of {R}", 0.0)
        part = _simulated_checks(mission, profile, init.select(slice(lo, hi)), rate_hz,
                                 delay_s, chunk_say, lo)
        part = [r if r.where.trial is None else dataclasses.replace(
            r, where=dataclasses.replace(r.where, trial=r.where.trial + lo)) for r in part]
        results = part if not results else _merge(results, part)
    return results


def _merge(a: list[CheckResult], b: list[CheckResult]) -> list[CheckResult]:
    """Per (key, run), the worse of two chunks' results (larger value for an upper limit)."""
    out = []
    other = {(r.key, r.run): r for r in b}
    for r in a:
        s = other.get((r.key, r.run))
        if s is None:
            out.append(r)
            continue
        rv = r.value if math.isfinite(r.value) else math.inf
        sv = s.value if math.isfinite(s.value) else math.inf
        worse = (sv > rv) if r.upper else (sv < rv)
        if math.isnan(s.value) and not math.isnan(r.value):
            worse = True
        out.append(s if worse else r)
    seen = {(r.key, r.run) for r in a}
    out += [r for r in b if (r.key, r.run) not in seen]
    return out
