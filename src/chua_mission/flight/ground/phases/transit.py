"""Phase 7, transit: the paper's laws, one control period at a time, until the goal.

Each period: the newest LOCAL_POSITION_NED of every vehicle is brought into the mission plane;
leader 1 steps its oscillator and schedule (it applies the rate it broadcast for this period);
every other leader applies eq:leader with the rate it received over the swarm network;
followers apply eq:follower_law; setpoints go out at once (leaders velocity, followers
acceleration or velocity + acceleration feedforward), the altitude held; then the period is
logged and leader 1 integrates the next period and broadcasts its rate. The rate goes to zero
at T_g; once every agent has stayed inside the area for ``settle_s`` (or at the horizon) the
transit ends.
"""

from __future__ import annotations

import asyncio
import math
import time
from typing import Any

import numpy as np

from chua_mission.flight.control.agents import GeneratingLeader, build_agents
from chua_mission.flight.control.latency import aged_positions
from chua_mission.flight.control.reference import ReferenceGenerator
from chua_mission.flight.control.setpoints import Outputs, mission_states
from chua_mission.flight.control.stepping import SwarmLaws
from chua_mission.flight.ground.bookkeeping import Book
from chua_mission.flight.ground.safety import abort, drop_failed, fail, policy, watch
from chua_mission.flight.ground.state import Flight, quiet_collector
from chua_mission.flight.phase import Phase
from chua_mission.flight.vehicle.health import NON_FINITE, finite_row, sample_row


def build(f: Flight) -> None:
    """The agents, leader 1's on the endpoints read back from its autopilot."""
    mission = f.mission
    p_s, p_goal = f.read_back
    ref = ReferenceGenerator(p_s, p_goal, mission.oscillator, f.xi0, mission.rate_params,
                             mission.dt, f.period)
    f.agents = build_agents(f.layout, mission.sigma_array, mission.rho_array, mission.gains,
                            ref, f.settings.rate_timeout_s, f.settings.extrapolate_rate)
    drop_failed(f, sorted(f.failed))  # failed before the transit, the policy let it fly on


def clock_words(f: Flight) -> str:
    """``real time`` or ``real time on the vehicles' clock (0.30 vehicle s per wall s)``."""
    if f.clock.name == "wall":
        return "real time"
    calibrated = f.clock.calibrated
    return ("real time on the vehicles' clock"
            + (f" ({calibrated:.2f} vehicle s per wall s at connect)"
               if calibrated is not None else ""))


async def transit(f: Flight) -> None:
    f.phase = f.phase.to(Phase.TRANSIT)
    f.event("transit", agents=sorted(f.active()),
            clock="lockstep" if f.lockstep else f.clock.name)
    build(f)
    with quiet_collector():
        await _loop(f)
    f.phase = f.phase.to(Phase.SETTLE)


async def _loop(f: Flight) -> None:
    lay, net = f.layout, f.net
    ids = lay.agents  # leaders first, then followers
    n = len(lay.agents)
    laws = _laws(f)
    leader1 = laws.leader1
    links = [f.links[a] for a in ids]
    origins = np.array([[*f.frames[a].offset, f.frames[a].up] for a in ids]).tolist()  # (n, 3)
    out = Outputs(ids, len(lay.leaders), f.spec, origins, f.world.altitude, f.period,
                  f.settings.delay_compensation, f.settings.link_delay_s)
    book = Book(f, out.kinds)
    sample = _start(f, leader1)
    active = f.active()
    sends_all = len(active) == n
    last_tel = [(0.0,) * 6] * n  # the last finite telemetry of each vehicle (NED rows)
    while True:
        if not f.lockstep:
            sample = _catch_up(f, leader1, sample)
        f.period_starts.append(f.clock.now())
        t_start_mono = time.monotonic()
        f.gate.snapshot(ids)
        # the newest telemetry this period uses arrived at (monotonic clock of the links)
        last_arrival = max(lk.telemetry.local_at for lk in links)
        last_tel = _telemetry(f, links, active, last_tel)
        P0, P, V = _states(f, links, last_tel, origins)  # (n, 3) mission frame, up above origin
        r, s, sdot_point = leader1.reference_position.copy(), leader1.s, leader1.point_rate()
        CMD, leader_cmds, V2 = await laws.step(P, V, sample, f.t, None if f.lockstep else f.t)
        # formation errors (for the log and the metrics; no agent sees them)
        E, en, lerr, ferr, inside = book.errors(P, r)
        why = book.guard(en, active, sends_all, CMD)
        if why is not None:
            f.aborted = why
            f.say(f"ABORT: {why}: every vehicle holds")
            break
        # setpoints: horizontal from the laws, vertical holding the altitude (ENU -> NED)
        fresh = f.gate.arm(active)
        out.send(links, P, V, CMD, f.ms(),
                 None if sends_all else [a not in active for a in ids],
                 None if laws.look is None else V2, None if f.lockstep else f.t)
        f.counters["setpoints"] += len(active)
        f.latency.append(time.monotonic() - last_arrival)
        f.wake.append(t_start_mono - last_arrival)
        # log (after the setpoints are out)
        book.record(P0, V, CMD, E, en, lerr, ferr, inside, s, sdot_point,
                    [c.sdot_applied for c in leader_cmds],
                    [c.rate_stale for c in leader_cmds])
        book.progress(s / leader1._reference.D, sample.sdot, leader1.T_g)
        # leader 1 integrates the coming period and broadcasts its rate
        sample = leader1.advance(f.period)
        f.counters["ticks"] += 1
        if book.stop(inside):
            break
        net.send(sample)
        await _next_period(f, fresh)
        why = policy(f)
        active = f.active()
        sends_all = len(active) == n
        if why is not None:
            abort(f, why)
            break


def _start(f: Flight, leader1: GeneratingLeader) -> Any:
    """The transit's time zero (vehicle time and flight clock); leader 1's first rate sent.
    Returns that rate sample."""
    f.t0_ms = f.vehicle_time_ms()
    f.clock.start()
    f.t0_clock = f.clock.now()
    f.t = 0.0
    sample = leader1.start_rate()
    f.net.send(sample)
    f.say(f"transit started: {len(f.active())} agents, {f.settings.rate_hz:g} Hz, "
          f"{'lockstep' if f.lockstep else clock_words(f)}")
    return sample


def _catch_up(f: Flight, leader1: GeneratingLeader, sample: Any) -> Any:
    """Real time: the reference and the rate advance with elapsed time, not one nominal
    period per tick (a late tick would otherwise slow the mission clock down)."""
    while sample.time < f.t - 0.5 * f.period:
        sample = leader1.advance(f.period)
        f.counters["reference_catch_up"] += 1
    return sample


def _telemetry(f: Flight, links: list[Any], active: set[str],
               last_tel: list[tuple[float, ...]]) -> list[tuple[float, ...]]:
    """The newest LOCAL_POSITION_NED of every vehicle (n rows, NED: :func:`sample_row`).
    Never a NaN into the laws: a non-finite sample fails its vehicle and the values of its
    last finite one stand in for those that are not numbers."""
    ids = f.layout.agents
    tel = [sample_row(lk.telemetry.local) for lk in links]
    for j, row in enumerate(tel):
        if not finite_row(row):
            if ids[j] in active and ids[j] not in f.failed:
                fail(f, ids[j], NON_FINITE)
            tel[j] = tuple(x if math.isfinite(x) else y
                           for x, y in zip(row, last_tel[j], strict=True))
    return tel


def _states(f: Flight, links: list[Any], tel: list[tuple[float, ...]],
            origins: list[list[float]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(P as sampled, P for the laws and the errors, V), each (n, 3) in the mission frame,
    from the telemetry rows ``tel`` (NED) and the vehicles' local ``origins``: in real time
    with ``[flight] link_delay_s`` the positions the laws get are predicted over each
    sample's age to now (:mod:`~chua_mission.flight.control.latency`), else they are the
    sampled ones."""
    P, V = mission_states(tel, origins)
    arrived = (lk.telemetry.local_at for lk in links)
    return P, aged_positions(P, V, arrived, f.settings.link_delay_s, f.lockstep), V


async def _next_period(f: Flight, fresh: Any) -> None:
    """Wait for the period's telemetry and, in real time, for its start; then the watch."""
    await f.wait_fresh(fresh)
    if not f.lockstep:
        # real time: the period starts when every vehicle has reported since the last
        # one (telemetry streams at the control rate), or 1.5 periods after the last
        # setpoints; telemetry faster than twice the rate does not speed it up (all
        # on the flight clock)
        early = f.period_starts[-1] + 0.5 * f.period - f.clock.now()
        if early > 0:
            await asyncio.sleep(f.clock.wall(early))
    f.update_time()
    watch(f)


def _laws(f: Flight) -> SwarmLaws:
    """Every agent's law (with delay compensation, on the states predicted over the delay)."""
    look = None
    if f.settings.delay_compensation:  # the laws get the states predicted over the delay
        from chua_mission.flight.control.compensation import lookahead

        look = lookahead(f.layout.agents, set(f.layout.leaders), f.spec, f.settings.rate_hz)
    return SwarmLaws(f.layout, f.agents, f.provider, f.net.wait_delivered, look)
