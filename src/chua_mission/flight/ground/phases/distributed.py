"""Phase 7 of a distributed flight (``fly --distributed``): the ground station starts the
transit and watches; the agents (``chua-mission agent``, one per vehicle) fly it.

:class:`Monitor` is the ground station's side of the swarm network. Before the takeoff it
waits for every agent's signed HEARTBEAT on the swarm network (an agent that is not running
refuses the flight while the vehicles are still on the ground), and from then on answers every
agent's signed TIMESYNC request at once with its own clock, which times the real-time flight
(:mod:`chua_mission.flight.swarm.timesync`). At the transit it stops its
own setpoints and sends the signed CHUA_CONTROL START (the flight id, the start time), then
per control period reads every agent's CHUA_STATE and leader 1's CHUA_RATE and does what the
centralised runner does with its telemetry, minus the laws: the formation errors (against its
own copy of the reference, advanced with the rate's sequence number), the divergence guard,
the log rows and the stop rule (:class:`~..bookkeeping.Book`), and the safety watch
of its own vehicle links. It ends the transit with STOP (the swarm settled; the finish phase
holds the vehicles) or HOLD (abort, a failed or silent agent under ``hold-all``, an agent
that holds).

In lockstep the period's states are those of the same sequence number (every agent counts
periods from the START), so the ground station's rows and metrics are the centralised
runner's, to the last digit. In real time it samples the newest states every period,
predicted to its own time with their velocities.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from typing import Any

import numpy as np

from chua_mission.flight.control.records import ReceivedRate
from chua_mission.flight.control.reference import ReferenceGenerator
from chua_mission.flight.control.setpoints import setpoint_kinds
from chua_mission.flight.ground.bookkeeping import Book
from chua_mission.flight.ground.periods import tick
from chua_mission.flight.ground.phases.acquire import station_setpoints
from chua_mission.flight.ground.safety import abort, fail, policy, watch
from chua_mission.flight.ground.state import Flight, FlightRefused
from chua_mission.flight.phase import Phase
from chua_mission.flight.settings import LOCKSTEP_LATE_S, STATION_WATCHDOG_S
from chua_mission.flight.swarm.neighbours import MAX_PREDICT_S
from chua_mission.flight.swarm.ratelink import new_flight_id
from chua_mission.flight.swarm.sockets import GCS, SwarmSocket, keepers, repeat_each_period
from chua_mission.flight.swarm.timesync import TIMESYNC_ID, ReceivedTimesync, answer
from chua_mission.flight.swarm.wire import (
    GCS_COMPONENT_ID,
    GCS_SYSTEM_ID,
    HEARTBEAT_ID,
    HOLD,
    START,
    STOP,
    ReceivedHeartbeat,
    ReceivedState,
    SignedSender,
    SwarmFilter,
)
from chua_mission.mavlink import dialect

AGENTS_READY_S = 30.0  # s to wait for every agent's heartbeat on the swarm network
START_S = 5.0  # s for every agent to answer START (at the start time) with its first state
# s from the START order to the transit's start, real time: leader 1 downloads its endpoints
# from its autopilot meanwhile (three round trips on a clean link; a lost request costs an
# item's 0.25 s timeout, a burst of them one each). 1 s let a leader 1 whose START and first
# request a lossy radio (10 % in bursts of 4, 40 +- 20 ms) both dropped start 1.1 s late (its
# request then waited the spec's 1.5 s), its neighbours holding on it at 1 s ([flight]
# neighbour_timeout_s); 3 s covers the START's and the requests' bursts with room to spare
START_LEAD_S = 3.0
# real time: STOP again each period, this long's worth of periods (counted in copies:
# sockets.repeat_each_period), while the finish holds the vehicles, so an agent whose first
# copies a lossy radio dropped (a burst takes consecutive datagrams) still learns that the
# hold it sees is the station's (it waits STOP_WAIT_S for it); the flight's end waits for
# the repeats (Monitor.drain)
STOP_REPEAT_S = 1.0


class Monitor:
    """The ground station on the swarm network of a distributed flight (see the module)."""

    def __init__(self, f: Flight) -> None:
        self.f = f
        self.flight_id = new_flight_id()
        # agent -> {seq: state} of the periods not yet booked (agents run up to the graph's
        # diameter apart in lockstep); the newest of each agent
        self.hist: dict[str, dict[int, ReceivedState]] = {a: {} for a in f.layout.agents}
        self.last: dict[str, ReceivedState] = {}
        self.alive: dict[str, float] = {}  # agent -> monotonic time of its last heartbeat
        self.rate: ReceivedRate | None = None
        self.seen: dict[str, int] = {}  # leader -> newest rate seq it reported applying
        self.changed = asyncio.Event()
        self.sock: SwarmSocket | None = None
        self.sender = SignedSender(f.key, GCS_SYSTEM_ID, GCS_COMPONENT_ID,
                                   flight_id=self.flight_id)
        lay = f.layout
        sids = {f.spec[a].system_id: a for a in lay.agents}
        self.filter = SwarmFilter(
            f.key, {dialect.CHUA_STATE_ID: sids, HEARTBEAT_ID: sids, TIMESYNC_ID: sids,
                    dialect.CHUA_RATE_ID: {f.spec[lay.generating_leader].system_id: "rate"}},
            f.mission_clock, flight_id=self.flight_id, max_rate_hz=f.settings.rate_hz,
            known=set(sids) | {GCS_SYSTEM_ID})  # multicast loops our own frames back
        self.control_seq = 0
        self.repeating: asyncio.Task | None = None  # the STOP repeats (real time)

    def _datagram(self, data: bytes) -> None:
        for rec in self.filter.feed(data):
            if isinstance(rec, ReceivedState):
                self.hist[rec.agent][rec.seq] = rec
                if rec.agent not in self.last or rec.seq > self.last[rec.agent].seq:
                    self.last[rec.agent] = rec
            elif isinstance(rec, ReceivedHeartbeat):
                self.alive[rec.agent] = time.monotonic()
            elif isinstance(rec, ReceivedTimesync):  # the agents time the flight by our clock
                reply = answer(rec, time.time_ns())
                if reply is not None:
                    self.sock.send(self.sender.pack_timesync(*reply), [rec.agent])
            elif self.rate is None or rec.seq > self.rate.seq:
                self.rate = rec
        self.changed.set()

    async def open(self) -> None:
        """Open the socket and wait until every agent is on the swarm network."""
        f = self.f
        # impaired links: real time here (wall clock); in lockstep the agents impair what
        # they receive from each other (flight.neighbours), the station's links stay whole
        self.sock = SwarmSocket(f.fleet, GCS, self._datagram, tlog=f.log.tlog("swarm").write,
                                impair=None if f.lockstep else f.impair)
        await self.sock.open()
        f.tasks.append(asyncio.create_task(self._heartbeats()))
        f.event("swarm-network", mode="distributed", flight_id=f"{self.flight_id:016x}",
                address=list(self.sock.local_address))
        want = set(f.layout.agents)
        f.say(f"waiting for {len(want)} agents on the swarm network ...")
        if not await self._until(lambda: want <= set(self.alive), AGENTS_READY_S):
            missing = sorted(want - set(self.alive))
            raise FlightRefused(f"agents not on the swarm network after {AGENTS_READY_S:g} s: "
                                f"{', '.join(missing)} (start `chua-mission agent MISSION "
                                f"--fleet FLEET --agent {missing[0]}` beside its autopilot)")
        f.say("every agent is on the swarm network")

    async def _until(self, cond, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not cond():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self.changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.changed.wait(), left)
        return True

    def control(self, command: int, start_usec: int = 0, t0_ms: int = 0,
                times: int = 1, u=(0.0, 0.0)) -> None:
        for _ in range(times):
            self.control_seq += 1
            self.sock.send(self.sender.pack_control(command, self.control_seq, start_usec,
                                                    t0_ms, u), self.f.layout.agents)

    def stop_agents(self) -> None:
        """STOP to every agent: three copies now; in real time one more each period for
        STOP_REPEAT_S (lockstep links are whole: nothing repeats there)."""
        self.control(STOP, times=3)
        if not self.f.lockstep:
            self.repeating = asyncio.create_task(repeat_each_period(
                lambda: self.control(STOP), self.f.period, STOP_REPEAT_S))
            self.f.tasks.append(self.repeating)

    async def _heartbeats(self) -> None:
        """A signed HEARTBEAT every second (a router learns this endpoint from it)."""
        while True:
            self.sock.send(self.sender.pack_heartbeat(), self.f.layout.agents)
            await asyncio.sleep(1.0)

    async def drain(self) -> None:
        """The flight's end, before :meth:`close`: the STOP repeats run their STOP_REPEAT_S
        and the orders the impaired radio still holds for their delay go out. (Closing
        cancels both: the finish's hold takes about 0.1 s, so only a handful of STOP copies
        left, consecutive on a link that carries little else and so inside one loss burst,
        and the last ones, held for their delay, never did; an agent could miss them all.)"""
        if self.repeating is not None:
            await asyncio.wait([self.repeating])  # ends by itself; cancelled on interrupt
        if self.sock is not None:
            await self.sock.drain()

    def newest(self, aid: str, seq: int | None = None) -> ReceivedState | None:
        """The state of period ``seq`` of ``aid`` (its newest with None)."""
        return self.last.get(aid) if seq is None else self.hist[aid].get(seq)

    def booked(self, seq: int) -> None:
        """Period ``seq`` is in the book: forget the states up to it."""
        for states in self.hist.values():
            for old in [old for old in states if old <= seq]:
                del states[old]

    def filter_counters(self) -> dict[str, dict[str, int]]:
        return {GCS: self.filter.counters.as_dict()}

    def impair_counts(self) -> dict[str, Any] | None:
        return None if self.sock is None else self.sock.impair_counts()

    def send(self, sample: Any) -> None:  # the centralised network's API: nothing to send
        pass

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()


async def transit(f: Flight) -> None:
    f.phase = f.phase.to(Phase.TRANSIT)
    f.event("transit", agents=sorted(f.active()))
    mon: Monitor = f.net
    if f.failed:  # failed before the transit, the failure policy let the others fly on
        _abort(f, mon, f"{', '.join(sorted(f.failed))} failed before the transit: the agents "
               "start with every vehicle")
        return
    mission = f.mission
    lay = f.layout
    ids, nl = lay.agents, len(lay.leaders)
    p_s, p_goal = f.read_back
    ref = ReferenceGenerator(p_s, p_goal, mission.oscillator, f.xi0, mission.rate_params,
                             mission.dt, f.period)
    ref_seq = 0
    book = Book(f, setpoint_kinds(ids, nl, f.spec))
    await _start_agents(f, mon, ref)
    active = f.active()
    seq = 0
    period_start = time.perf_counter()
    late = False  # lockstep: the last wait for the agents' states gave up
    kept_by = {a: list(keepers(f.layout, a)) for a in ids}
    while True:
        f.period_starts.append(time.perf_counter())
        if f.lockstep:
            states, late = await _lockstep_states(f, mon, active, seq, late, kept_by)
        else:
            f.update_time()
            states = {a: mon.newest(a) for a in ids}
        ref_seq, t_clock = _follow_rate(f, mon, ref, ref_seq, seq)
        P, V, CMD, sdot_applied, stale = _period_states(f, states, active, t_clock)
        E, en, lerr, ferr, inside = book.errors(P, ref.r)
        why = _why_abort(f, mon, book, en, active, CMD)
        if why is not None:
            _abort(f, mon, why)
            break
        book.record(P, V, CMD, E, en, lerr, ferr, inside, ref.s, ref.point_rate(),
                    sdot_applied, stale)
        book.progress(ref.s / ref.D, mon.rate.sdot if mon.rate is not None else 0.0,
                      ref.T_g)
        f.counters["ticks"] += 1
        mon.booked(seq)
        seq += 1
        # the stop rule on the shared clock: the reference's time stops with leader 1's last
        # rate, at the horizon, where the agents wait for this STOP without sending states
        f.t = max(f.t, t_clock)
        if book.stop(inside):
            mon.stop_agents()
            f.event("stop")
            break
        if not f.lockstep:
            period_start += f.period
            await asyncio.sleep(max(0.0, period_start - time.perf_counter()))
        watch(f)
        why = policy(f)
        active = f.active()
        if why is not None:
            _abort(f, mon, why)
            break
    f.phase = f.phase.to(Phase.SETTLE)


def _follow_rate(f: Flight, mon: Monitor, ref: ReferenceGenerator, ref_seq: int,
                 seq: int) -> tuple[int, float]:
    """The reference copy follows leader 1's rate (lockstep: to period ``seq``; real time: to
    the newest rate): its period count, and the period's time on the flight clock. Real
    time: the period's time (``f.t``) becomes the reference's (the newest rate's), and every
    state is predicted to it, so the errors compare positions and r of one instant."""
    target = seq if f.lockstep else (mon.rate.seq if mon.rate is not None else ref_seq)
    while ref_seq < target:
        ref.advance(f.period)
        ref_seq += 1
    t_clock = f.t
    if not f.lockstep and mon.rate is not None:
        f.t = ref.t
    return ref_seq, t_clock


def _why_abort(f: Flight, mon: Monitor, book: Book, en: Any, active: set[str],
               CMD: Any = None) -> str | None:
    """Why the transit aborts this period: the divergence and command guards, or agents
    that hold."""
    ids = f.layout.agents
    holding = [a for a in ids if a in active and mon.newest(a).hold]
    why = book.guard(en, active, len(active) == len(ids), CMD)
    if why is None and holding:
        why = f"{', '.join(holding)} hold" + _behind(mon, ids, f.period)
    return why


async def _start_agents(f: Flight, mon: Monitor, ref: ReferenceGenerator) -> None:
    """START to the agents (resent every 0.1 s until each has sent a state: a START may be
    lost, the first one counts); real time: the hold setpoints until the start time."""
    n, ids = len(f.layout.agents), f.layout.agents
    f.t0_ms = f.vehicle_time_ms()
    # real time: the transit starts START_LEAD_S after the order (leader 1 downloads its
    # endpoints meanwhile); this station holds the vehicles until then: at their stations
    # when the flight acquired them (zero velocity let 3 PX4 SIH drift 1-2 m in the lead),
    # else where they are
    start_usec = 0 if f.lockstep else time.time_ns() // 1000 + int(START_LEAD_S * 1e6)
    hold = station_setpoints(f) if f.settings.start == "acquire" else f.hold_setpoints
    f.event("start", flight_id=f"{mon.flight_id:016x}", t0_ms=f.t0_ms, start_usec=start_usec)
    mon.control(START, start_usec, f.t0_ms, u=ref.u)
    t_resend = time.monotonic()
    if not f.lockstep:
        while time.time_ns() // 1000 < start_usec - int(f.period * 1e6):
            await tick(f, hold)
            if time.monotonic() - t_resend > 0.1:  # a START may be lost: the first counts
                mon.control(START, start_usec, f.t0_ms, u=ref.u)
                t_resend = time.monotonic()
            await asyncio.sleep(max(0.0, f.period - 0.002))
    f.t0_clock = f.clock.now() + max(0.0, start_usec / 1e6 - time.time())
    f.t = 0.0
    f.say(f"transit started: {n} agents fly it, {f.settings.rate_hz:g} Hz, "
          f"{'lockstep' if f.lockstep else 'real time'}; the ground station watches")
    wait0 = time.monotonic()
    while not all(mon.newest(a) is not None for a in ids):
        if time.monotonic() - wait0 > START_S:
            silent = [a for a in ids if mon.newest(a) is None]
            mon.control(HOLD, times=3)
            raise FlightRefused(f"agents did not start within {START_S:g} s: "
                                f"{', '.join(silent)}")
        if time.monotonic() - t_resend > 0.1:  # a START may be lost: the first one counts
            mon.control(START, start_usec, f.t0_ms, u=ref.u)
            t_resend = time.monotonic()
        await mon._until(lambda: False, 0.02)


async def _lockstep_states(f: Flight, mon: Monitor, active: set[str], seq: int, late: bool,
                           kept_by: dict[str, list[str]]) -> tuple[dict[str, Any], bool]:
    """Lockstep: every agent's state of period ``seq`` (its newest for one that is paused or
    dropped), and whether the wait for them gave up (``late``: the previous one did)."""
    ids, n = f.layout.agents, len(f.layout.agents)

    def dropped(a: str, seq: int, active=active) -> bool:
        # the agents that measure ``a`` went on without it: in lockstep agents stay
        # within the graph's diameter (< n periods) of each other, so their states n
        # periods beyond a's newest mean they dropped it (their failure policy), not
        # that it is paused; they judge a silence first, the station follows
        alive_keepers = ([j for j in kept_by[a] if j in active]
                         or [j for j in active if j != a])
        newest = mon.last[a].seq if a in mon.last else -1
        return bool(alive_keepers) and all(
            j in mon.last and mon.last[j].seq >= newest + n for j in alive_keepers)

    def missing(seq: int, active=active) -> list[str]:
        return [a for a in active if mon.newest(a, seq) is None]

    def ready(seq=seq) -> bool:
        rate = mon.rate
        return (rate is not None and rate.seq >= seq) and all(
            dropped(a, seq) for a in missing(seq))
    # simulated time stands still while an agent is paused: wait for it (a watchdog
    # in wall time for one that never answers, then short waits while still late)
    if not await mon._until(ready, LOCKSTEP_LATE_S if late else STATION_WATCHDOG_S):
        f.counters["late_ticks"] += 1
        f.counters["lockstep_watchdog"] += not late
        late = True
    else:
        late = bool(missing(seq))
        f.counters["late_ticks"] += late
    states = {a: mon.newest(a, seq) or mon.newest(a) for a in ids}
    f.t = max(s.t for s in states.values())  # the vehicles' time of period ``seq``
    return states, late


def _period_states(f: Flight, states: dict[str, Any], active: set[str],
                   t_clock: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, list, list]:
    """(P, V, CMD, the leaders' applied rates, their rate-stale flags) of the agents'
    ``states``, each predicted to the period's time in real time; an active agent silent
    longer than ``neighbour_timeout_s`` (by ``t_clock``) fails."""
    ids, nl, n = f.layout.agents, len(f.layout.leaders), len(f.layout.agents)
    timeout_s = f.settings.neighbour_timeout_s  # an agent silent longer on the swarm network
    P = np.empty((n, 3))
    V = np.zeros((n, 3))
    CMD = np.empty((n, 2))
    sdot_applied, stale = [], []
    for j, a in enumerate(ids):
        state = states[a]
        dt = 0.0 if f.lockstep else min(max(f.t - state.t, -MAX_PREDICT_S), timeout_s)
        P[j, :2] = state.pos + state.vel * dt if dt else state.pos
        P[j, 2] = state.z
        V[j, :2] = state.vel
        CMD[j] = state.cmd
        if j < nl:
            sdot_applied.append(state.sdot)
            stale.append(bool(state.flags & dialect.mavlink.CHUA_STATE_FLAGS_RATE_STALE))
        if a in active and (t_clock - state.t > timeout_s):
            fail(f, a, f"silent on the swarm network (no CHUA_STATE for "
                 f"{t_clock - state.t:.2f} s)")
    return P, V, CMD, sdot_applied, stale


def _behind(mon: Monitor, ids, period: float) -> str:
    """Agents whose newest state lags the others' by more than 5 periods (silent: what the
    holding agents are most likely holding for)."""
    t_max = max(mon.last[a].t for a in ids)
    late = [f"{a} ({t_max - mon.last[a].t:.2f} s)" for a in ids
            if t_max - mon.last[a].t > 5 * period]
    return f"; silent the longest: {', '.join(late)}" if late else ""


def _abort(f: Flight, mon: Monitor, why: str) -> None:
    abort(f, why, "every agent and vehicle holds")
    mon.control(HOLD, times=3)
