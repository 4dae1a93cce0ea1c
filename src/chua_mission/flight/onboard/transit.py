"""The transit of one agent of a distributed flight (``chua-mission agent``), period by
period: the module docstring of :mod:`chua_mission.flight.onboard.agent` describes the steps."""

from __future__ import annotations

import asyncio
import math
import time
from typing import Any, Protocol

import numpy as np

from chua_mission.flight.control.agents import Leader
from chua_mission.flight.control.latency import aged_positions
from chua_mission.flight.control.records import FollowerCommand
from chua_mission.flight.control.setpoints import Outputs, mission_states
from chua_mission.flight.control.stepping import step_agent
from chua_mission.flight.phase import Phase
from chua_mission.flight.settings import LOCKSTEP_WATCHDOG_S
from chua_mission.flight.swarm.wire import (
    HOLD,
    START,
    STATE_NEIGHBOUR_LOST,
    STATE_RATE_STALE,
    STOP,
)
from chua_mission.flight.vehicle.health import (
    NON_FINITE,
    finite_row,
    left_our_control,
    sample_row,
)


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
    f, aid, start = onboard.f, onboard.aid, onboard.control
    f.phase = f.phase.to(Phase.TRANSIT)
    link, frame = f.conn.link, f.conn.frame
    offs = np.array([[*frame.offset, frame.up]])
    origins = offs.tolist()
    out = Outputs([aid], 1 if onboard.is_leader else 0, f.spec, offs, f.world.altitude,
                  f.period, f.settings.delay_compensation, f.settings.link_delay_s)
    horizon, delay = f.settings.max_time_s or f.mission.T, f.settings.link_delay_s
    generating, sample = await _begin(onboard, link, start)
    look = _lookahead(onboard)
    last_cmd, last_sdot, flags = (math.nan, math.nan), math.nan, 0
    used, seq, waiter, period_start = (-1, -1), 0, OwnSample(f, link), time.perf_counter()
    while True:
        # real time: no faster than twice the rate whatever the telemetry does
        earliest = 0.0 if f.lockstep else period_start + 0.5 * f.period
        if seq > 0 and await _late_sample(onboard, link, waiter, used, earliest):
            return
        period_start = time.perf_counter()
        local = link.telemetry.local
        used = (link.local_count, local.time_boot_ms)
        onboard.seq = seq
        t_valid, sample = _period_time(onboard, local, start, generating, sample)
        f.t = onboard.t
        row = sample_row(local)
        if await _own_vehicle_lost(onboard, row):
            return
        P, V = mission_states((row,), origins)  # over a radio: P predicted to now
        P = aged_positions(P, V, (link.telemetry.local_at,), delay, f.lockstep)
        onboard.last = (P[0].copy(), V[0].copy())
        onboard.sock.send(onboard.sender.pack_state(t_valid, seq, P[0, :2], P[0, 2], V[0, :2],
                                                    last_cmd, last_sdot, flags),
                          onboard.recipients)
        onboard.counters["states_sent"] += 1
        if f.lockstep:
            await _lockstep_neighbours(onboard, seq, t_valid)
        if await _ground_stops(onboard):
            return
        lost = await _stale_neighbours(onboard, t_valid)
        if lost is None:
            return
        flags |= lost
        command, last_sdot, carried, flags = _law(onboard, generating, look, P, V, t_valid, seq,
                                                  sample, last_sdot, flags)
        CMD = np.asarray(command, dtype=float).reshape(1, 2)
        if look is not None:
            look.sent(CMD[0])
        out.send([link], P, V, CMD, f.ms(), carried=carried,
                 now=None if f.lockstep else onboard.t)
        last_cmd = (float(CMD[0, 0]), float(CMD[0, 1]))
        _log_period(onboard, P, V, out.kinds[0], CMD, last_sdot)
        if generating is not None:
            sample = generating.advance(f.period)
        onboard.counters["periods"] += 1
        seq += 1
        if onboard.t + f.period > horizon + 1e-9:
            await onboard.horizon()
            return
        if generating is not None:
            onboard.send_rate(sample)


async def _begin(onboard: Onboard, link: Any, start: Any) -> tuple[Any, Any]:
    """The transit's start: in lockstep the sample of the START's time; leader 1 sends its
    first rate. (Leader 1's agent or None, its rate sample or None.)"""
    f = onboard.f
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
    f.say(f"{onboard.aid}: transit started ({'lockstep' if f.lockstep else 'real time'}, "
          f"{f.settings.rate_hz:g} Hz)")
    return generating, sample


def _lookahead(onboard: Onboard) -> Any:
    """With delay compensation, the predictor of the states the laws get over the delay."""
    f = onboard.f
    if not f.settings.delay_compensation:
        return None
    from chua_mission.flight.control.compensation import AgentLookahead

    return AgentLookahead(onboard.aid, onboard.hood.nbrs, set(f.layout.leaders), f.spec,
                          f.settings.rate_hz)


async def _late_sample(onboard: Onboard, link: Any, waiter: OwnSample,
                       used: tuple[int, int], earliest: float) -> bool:
    """No newer own sample in time: the period is late (it reuses the last one); True, after
    holding, once the own autopilot's telemetry is stale."""
    f = onboard.f
    if await waiter.wait(used, earliest):
        return False
    onboard.counters["late_periods"] += 1
    if time.monotonic() - link.telemetry.local_at > f.settings.telemetry_timeout_s:
        await onboard.hold("own autopilot's telemetry stale")
        return True
    return False


def _period_time(onboard: Onboard, local: Any, start: Any, generating: Any,
                 sample: Any) -> tuple[float, Any]:
    """The period's mission time (set as ``onboard.t``) and the own sample's time of
    validity, with leader 1's rate sample (real time: its reference advances with elapsed
    time, every rate sent)."""
    f, link = onboard.f, onboard.f.conn.link
    if f.lockstep:
        onboard.t = (local.time_boot_ms - start.t0_ms) / 1000.0
        return onboard.t, sample
    onboard.t = onboard.clock()
    t_valid = onboard.t - (time.monotonic() - link.telemetry.local_at)
    if f.settings.link_delay_s > 0.0:  # the own sample is predicted to now
        t_valid = onboard.t
    if generating is not None:  # the reference advances with elapsed time
        while sample.time < onboard.t - 0.5 * f.period:
            sample = generating.advance(f.period)
            onboard.send_rate(sample)
    return t_valid, sample


# s an agent whose vehicle left its control waits for the station's STOP (which the station
# repeats for a second: flight/ground/phases/distributed.py, STOP_REPEAT_S)
STOP_WAIT_S = 1.0


async def _own_vehicle_lost(onboard: Onboard, row: tuple[float, ...]) -> bool:
    """True (the transit ends) if the own telemetry (``row``: its LOCAL_POSITION_NED's
    :func:`sample_row`) is not a number (the agent holds) or the vehicle left our control (a
    failsafe, a pilot, or the station's hold after its STOP)."""
    f = onboard.f
    if not finite_row(row):
        await onboard.hold(NON_FINITE)
        return True
    why = left_our_control(f.conn.link.telemetry, f.conn.flavour)
    if why is None:
        return False
    await onboard.until_control(STOP_WAIT_S)
    if onboard.control.command == STOP:
        onboard.outcome = "stopped by the ground station"
        f.event("stop")
        return True
    await onboard.hold(f"own vehicle {why}")
    return True


async def _lockstep_neighbours(onboard: Onboard, seq: int, t_valid: float) -> None:
    """Lockstep: wait for the neighbours' states (and a leader's rate) of period ``seq``,
    then apply the rates due in it."""
    hood = onboard.hood
    leader = isinstance(onboard.agent, Leader)

    def ready(seq=seq, leader=leader) -> bool:
        return hood.ready(seq, onboard.agent.last_rate if leader else None, leader)
    await hood.wait(ready, onboard.changed, lambda: onboard.control.command != START)
    if hood.imp:
        hood.release(t_valid)
    for r in hood.due_rates(seq):
        if leader:
            onboard.agent.receive(r)


async def _ground_stops(onboard: Onboard) -> bool:
    """True if the ground station sent STOP (the transit ends) or HOLD (the agent holds)."""
    f, ctl = onboard.f, onboard.control
    if ctl.command == STOP:
        onboard.outcome = "stopped by the ground station"
        f.event("stop")
        f.say(f"{onboard.aid}: STOP from the ground station at t = {onboard.t:.2f} s")
        return True
    if ctl.command == HOLD:
        await onboard.hold("HOLD from the ground station")
        return True
    return False


async def _stale_neighbours(onboard: Onboard, t_valid: float) -> int | None:
    """The failure policy on neighbours gone stale: None once the agent holds, else the
    CHUA_STATE flag to set (STATE_NEIGHBOUR_LOST while it flies on without them, or 0)."""
    stale = onboard.hood.stale(t_valid, onboard.f.settings.neighbour_timeout_s)
    if not stale:
        return 0
    why = onboard.policy(stale, t_valid)
    if why is not None:
        await onboard.hold(why)
        return None
    return STATE_NEIGHBOUR_LOST


def _law(onboard: Onboard, generating: Any, look: Any, P: np.ndarray, V: np.ndarray,
         t_valid: float, seq: int, sample: Any, last_sdot: float,
         flags: int) -> tuple[Any, float, np.ndarray | None, int]:
    """The period's command of the agent's law (leaders a velocity, followers an
    acceleration), the rate a leader applied, the velocity a follower's setpoint carries
    (None: the measured one, Outputs.send) and the CHUA_STATE flags."""
    f, aid, hood, agent = onboard.f, onboard.aid, onboard.hood, onboard.agent
    if hood.unheard():  # real time, the first periods: a neighbour's first state is
        onboard.counters["unheard_periods"] += 1  # still on its way; hold still until
        return np.zeros(2), last_sdot, None, flags  # every one is heard
    pos, vel = hood.measured(P[0, :2], V[0, :2], t_valid, seq)
    if look is not None:  # the laws get the states predicted over the delay
        pos, vel = look.predict(pos, vel, hood, hood.used)
    law = step_agent(f.provider, aid, agent, pos, vel, onboard.t,
                     None if generating is None else sample.sdot)
    if isinstance(law, FollowerCommand):
        # with delay compensation the setpoint carries the predicted velocity
        carried = None if look is None else np.asarray(vel[aid], dtype=float).reshape(1, 2)
        return law.acceleration, last_sdot, carried, flags
    if generating is None:  # a leader on the rate delivered to it
        if law.rate_stale:
            onboard.counters["rate_stale_periods"] += 1
            flags |= STATE_RATE_STALE
        else:
            flags &= ~STATE_RATE_STALE
    return law.velocity, law.sdot_applied, None, flags


# periods between flushes of the agent's trajectory.csv (half a second at 50 Hz: one write
# system call instead of 25; the rows reach the file at the latest when the log closes)
FLUSH_PERIODS = 25


def _log_period(onboard: Onboard, P: np.ndarray, V: np.ndarray, kind: str, CMD: np.ndarray,
                last_sdot: float) -> None:
    """The period's trajectory row."""
    onboard.f.log.trajectory_rows([
        (onboard.t, onboard.aid, onboard.sid, P[0, 0], P[0, 1], P[0, 2], V[0, 0], V[0, 1], kind,
         CMD[0, 0], CMD[0, 1], math.nan, math.nan,
         "" if math.isnan(last_sdot) else "%.6f" % last_sdot, "")],  # noqa: UP031
        flush=onboard.seq % FLUSH_PERIODS == 0)


class OwnSample:
    """Waits for the own vehicle's next LOCAL_POSITION_NED (:meth:`wait`); made once per
    transit, so a period makes one future and at most two timer handles, nothing else
    (asyncio.wait_for would wrap the wait in a task every period: a measurable share of an
    agent's CPU at 50 Hz)."""

    __slots__ = ("link", "lockstep", "timeout", "used", "earliest", "fut", "_arrived_cb")

    def __init__(self, f: Any, link: Any) -> None:
        self.link, self.lockstep = link, f.lockstep
        self.timeout = LOCKSTEP_WATCHDOG_S if f.lockstep else 1.5 * f.period
        self.used, self.earliest, self.fut = (-1, -1), 0.0, None
        self._arrived_cb = self._arrived

    def _new(self) -> bool:
        if self.lockstep:
            return self.link.telemetry.local.time_boot_ms > self.used[1]
        return self.link.local_count > self.used[0]

    @staticmethod
    def _ready(fut: asyncio.Future, value: bool) -> None:
        if not fut.done():
            fut.set_result(value)

    def _arrived(self, lk: Any) -> None:
        if self._new():
            early = self.earliest - time.perf_counter()
            if early > 0:
                asyncio.get_running_loop().call_later(early, self._ready, self.fut, True)
            else:
                self._ready(self.fut, True)

    async def wait(self, used: tuple[int, int], earliest: float = 0.0) -> bool:
        """A LOCAL_POSITION_NED newer than ``used`` (count, time_boot_ms; lockstep: a later
        vehicle time), and not before ``earliest`` (perf_counter; real time: no faster than
        twice the rate whatever the telemetry does); False if none came in time."""
        self.used, self.earliest = used, earliest
        wait_s = earliest - time.perf_counter()
        if wait_s <= 0 and self._new():
            return True
        loop = asyncio.get_running_loop()
        fut = self.fut = loop.create_future()
        link = self.link
        link.on_local = self._arrived_cb
        timer = loop.call_later(max(self.timeout, wait_s), self._ready, fut, False)
        if self._new():
            self._arrived(link)
        try:
            return await fut or self._new()
        finally:
            timer.cancel()
            link.on_local = None
            self.fut = None
