"""The transit of one agent of a distributed flight (``chua-mission agent``), period by
period: the module docstring of :mod:`chua_mission.flight.onboard.agent` describes the steps."""

from __future__ import annotations

import asyncio
import math
import time
from typing import Any, Protocol

import numpy as np

from chua_mission.flight.control.agents import Leader
from chua_mission.flight.control.setpoints import Outputs, mission_states
from chua_mission.flight.settings import LOCKSTEP_WATCHDOG_S
from chua_mission.flight.swarm.wire import (
    HOLD,
    START,
    STATE_NEIGHBOUR_LOST,
    STATE_RATE_STALE,
    STOP,
)
from chua_mission.flight.vehicle.health import NON_FINITE, left_our_control, non_finite_rows


class Onboard(Protocol):
    """What the transit reads and writes of its agent process
    (:class:`~chua_mission.flight.onboard.agent.OnboardAgent`, which calls :func:`own_transit`)."""

    f: Any
    aid: str
    sid: int
    control: Any
    hood: Any
    agent: Any
    is_leader: bool
    is_gl: bool
    sock: Any
    sender: Any
    recipients: list[str]
    changed: asyncio.Event
    counters: dict[str, int]
    outcome: str
    seq: int
    t: float
    last: tuple[np.ndarray, np.ndarray] | None

    def clock(self) -> float: ...

    def send_rate(self, sample: Any) -> None: ...

    async def hold(self, why: str) -> None: ...

    async def until_control(self, timeout: float) -> None: ...

    def policy(self, stale: list[str], t: float) -> str | None: ...

    async def horizon(self) -> None: ...


async def own_transit(onboard: Onboard) -> None:
    f, aid, start, hood = onboard.f, onboard.aid, onboard.control, onboard.hood
    f.phase = "transit"
    link = f.links[aid]
    frame = f.frames[aid]
    offs = np.array([[*frame.offset, frame.up]])
    out = Outputs([aid], 1 if onboard.is_leader else 0, f.spec, offs, f.world.altitude,
                  f.period, f.settings.delay_compensation)
    horizon = f.settings.max_time_s or f.mission.T
    if f.lockstep:  # the first period uses the sample of the START's time
        f.t0_ms = start.t0_ms
        await link.wait_for(lambda t: t.local is not None
                            and t.local.time_boot_ms >= start.t0_ms, 5.0,
                            f"LOCAL_POSITION_NED of the START time {start.t0_ms} ms")
    generating = onboard.agent if onboard.is_gl else None
    sample = None
    if generating is not None:
        sample = generating.start_rate()
        onboard.send_rate(sample)
    f.say(f"{aid}: transit started ({'lockstep' if f.lockstep else 'real time'}, "
          f"{f.settings.rate_hz:g} Hz)")
    look = None
    if f.settings.delay_compensation:  # the laws get the states predicted over the delay
        from chua_mission.flight.control.compensation import AgentLookahead

        look = AgentLookahead(aid, hood.nbrs, set(f.layout.leaders), f.spec,
                              f.settings.rate_hz)

    def measured(P: np.ndarray, V: np.ndarray, t_valid: float, seq: int):
        pos, vel = hood.measured(P[0, :2], V[0, :2], t_valid, seq)
        return (pos, vel) if look is None else look.predict(pos, vel, hood, hood.used)
    last_cmd, last_sdot, flags = (math.nan, math.nan), math.nan, 0
    used = (-1, -1)
    seq = 0
    period_start = time.perf_counter()
    while True:
        # real time: no faster than twice the rate whatever the telemetry does
        earliest = 0.0 if f.lockstep else period_start + 0.5 * f.period
        if seq > 0 and not await own_sample(f, link, used, earliest):
            onboard.counters["late_periods"] += 1
            if time.monotonic() - link.telemetry.local_at > f.settings.telemetry_timeout_s:
                await onboard.hold("own autopilot's telemetry stale")
                return
        period_start = time.perf_counter()
        local = link.telemetry.local
        used = (link.local_count, local.time_boot_ms)
        onboard.seq = seq
        if f.lockstep:
            onboard.t = (local.time_boot_ms - start.t0_ms) / 1000.0
            t_valid = onboard.t
        else:
            onboard.t = onboard.clock()
            t_valid = onboard.t - (time.monotonic() - link.telemetry.local_at)
            if generating is not None:  # the reference advances with elapsed time
                while sample.time < onboard.t - 0.5 * f.period:
                    sample = generating.advance(f.period)
                    onboard.send_rate(sample)
        f.t = onboard.t
        tel = np.array([[local.x, local.y, local.z, local.vx, local.vy, local.vz]], dtype=float)
        if non_finite_rows(tel).size:
            await onboard.hold(NON_FINITE)
            return
        why = left_our_control(link.telemetry, f.flavour[aid])
        why = None if why is None else f"own vehicle {why}"
        if why is not None:  # a failsafe, a pilot, or the station's hold after its STOP
            await onboard.until_control(0.3)
            if onboard.control.command == STOP:
                onboard.outcome = "stopped by the ground station"
                f.event("stop")
                return
            await onboard.hold(why)
            return
        P, V = mission_states(tel, offs)
        onboard.last = (P[0].copy(), V[0].copy())
        onboard.sock.send(onboard.sender.pack_state(t_valid, seq, P[0, :2], P[0, 2], V[0, :2],
                                                    last_cmd, last_sdot, flags),
                          onboard.recipients)
        onboard.counters["states_sent"] += 1
        if f.lockstep:
            leader = isinstance(onboard.agent, Leader)

            def ready(seq=seq, leader=leader) -> bool:
                return hood.ready(seq, onboard.agent.last_rate if leader else None, leader)
            await hood.wait(ready, onboard.changed, lambda: onboard.control.command != START)
            if hood.imp:
                hood.release(t_valid)
            for r in hood.due_rates(seq):
                if leader:
                    onboard.agent.receive(r)
        ctl = onboard.control
        if ctl.command == STOP:
            onboard.outcome = "stopped by the ground station"
            f.event("stop")
            f.say(f"{aid}: STOP from the ground station at t = {onboard.t:.2f} s")
            return
        if ctl.command == HOLD:
            await onboard.hold("HOLD from the ground station")
            return
        stale = hood.stale(t_valid, f.settings.neighbour_timeout_s)
        if stale:
            why = onboard.policy(stale, t_valid)
            if why is not None:
                await onboard.hold(why)
                return
            flags |= STATE_NEIGHBOUR_LOST
        agent = onboard.agent
        carried = None  # a follower's setpoint: the measured velocity (Outputs.send)
        if hood.unheard():  # real time, the first periods: a neighbour's first state is
            command = np.zeros(2)  # still on its way; hold still until every one is heard
            onboard.counters["unheard_periods"] += 1
        elif generating is not None:
            pos, vel = measured(P, V, t_valid, seq)
            law = generating.step(f.provider.own_position(aid, pos),
                                  f.provider.leader_relations(aid, pos), sample.sdot)
            command, last_sdot = law.velocity, law.sdot_applied
        elif isinstance(agent, Leader):
            pos, vel = measured(P, V, t_valid, seq)
            law = agent.step(onboard.t, f.provider.leader_relations(aid, pos))
            command, last_sdot = law.velocity, law.sdot_applied
            if law.rate_stale:
                onboard.counters["rate_stale_periods"] += 1
                flags |= STATE_RATE_STALE
            else:
                flags &= ~STATE_RATE_STALE
        else:
            pos, vel = measured(P, V, t_valid, seq)
            command = agent.step(f.provider.follower_relations(aid, pos, vel)).acceleration
            if look is not None:  # the setpoint carries the predicted velocity
                carried = np.asarray(vel[aid], dtype=float).reshape(1, 2)
        CMD = np.asarray(command, dtype=float).reshape(1, 2)
        if look is not None:
            look.sent(CMD[0])
        out.send([link], P, V, CMD, f.ms(), carried=carried,
                 now=None if f.lockstep else onboard.t)
        last_cmd = (float(CMD[0, 0]), float(CMD[0, 1]))
        f.log.trajectory_rows([(onboard.t, aid, onboard.sid, P[0, 0], P[0, 1], P[0, 2], V[0, 0],
                                V[0, 1], out.kinds[0], CMD[0, 0], CMD[0, 1], math.nan,
                                math.nan, "" if math.isnan(last_sdot) else
                                "%.6f" % last_sdot, "")])  # noqa: UP031
        if generating is not None:
            sample = generating.advance(f.period)
        onboard.counters["periods"] += 1
        seq += 1
        if onboard.t + f.period > horizon + 1e-9:
            await onboard.horizon()
            return
        if generating is not None:
            onboard.send_rate(sample)


async def own_sample(f: Any, link: Any, used: tuple[int, int], earliest: float = 0.0) -> bool:
    """Wait for a LOCAL_POSITION_NED newer than ``used`` (count, time_boot_ms; lockstep:
    a later vehicle time), and not before ``earliest`` (perf_counter; real time: no
    faster than twice the rate whatever the telemetry does); False if none came in
    time. One future and at most two timer handles a period (asyncio.wait_for would wrap
    the wait in a task every period: a measurable share of an agent's CPU at 50 Hz)."""
    timeout = LOCKSTEP_WATCHDOG_S if f.lockstep else 1.5 * f.period

    def new() -> bool:
        if f.lockstep:
            return link.telemetry.local.time_boot_ms > used[1]
        return link.local_count > used[0]

    loop = asyncio.get_running_loop()
    wait_s = earliest - time.perf_counter()
    if new() and wait_s <= 0:
        return True
    fut = loop.create_future()

    def ready(value: bool) -> None:
        if not fut.done():
            fut.set_result(value)

    def arrived(lk) -> None:
        if new():
            early = earliest - time.perf_counter()
            if early > 0:
                loop.call_later(early, ready, True)
            else:
                ready(True)

    link.on_local = arrived
    timer = loop.call_later(max(timeout, wait_s), ready, False)
    if new():
        arrived(link)
    try:
        return await fut or new()
    finally:
        timer.cancel()
        link.on_local = None
