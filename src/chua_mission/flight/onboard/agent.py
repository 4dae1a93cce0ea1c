"""``chua-mission agent``: one agent of a distributed flight, beside its own autopilot.

The process holds exactly its Table-info row (docs/architecture.md,
'Information allocation is structural'): its own vehicle link (UDP, TCP
or serial to the autopilot: the fleet's ``companion`` connection), the agent object of
:mod:`chua_mission.flight.control.agents` built by :func:`~..control.agents.build_agent`
(the generating leader on the endpoints it downloads from its own autopilot, and the
oscillator; a leader on the route direction u; a follower on its offsets), and the swarm
network, on which it keeps only its neighbours' CHUA_STATE (and, if a leader, leader 1's
CHUA_RATE).

The flight: connect to the autopilot (the connect phase's checks, streams and frame on this
link), wait for the ground station's signed CHUA_CONTROL START (which binds the agent to the
flight id), then per control period:

1. the vehicle's newest LOCAL_POSITION_NED, in the mission plane;
2. broadcast the agent's own CHUA_STATE (time of validity, position, velocity, the previous
   command) to the agents that measure it and the ground station;
3. the neighbours' states of the same period: in lockstep, wait for exactly that period (so a
   distributed lockstep flight is the centralised one, bit for bit); in real time take the
   newest and predict it to this agent's time of validity with its velocity;
4. the law (:mod:`chua_mission.model.laws` through the agent object), the setpoint on the
   own link (:class:`~chua_mission.flight.control.setpoints.Outputs`), and for leader 1 the next
   period's signed CHUA_RATE.

A neighbour's newest state is dead-reckoned to the period's time (position + velocity x age,
by its time of validity) for up to ``[flight] neighbour_timeout_s``; older, it is stale: with
``on_failure = "hold-all"`` the agent holds (its autopilot's hold mode) and says so in its
state's HOLD flag, which makes its neighbours hold in turn; with ``"continue"`` it drops the
neighbour from its law when :func:`~chua_mission.model.graphs.reduce_graphs` shows the rest
stays connected and anchored. The transit ends on CHUA_CONTROL STOP (the ground station then
holds the vehicles), on HOLD (the agent holds its vehicle), or at the mission horizon without
a ground station (the agent holds its vehicle).

Time base: lockstep, the vehicles' simulated time (time_boot_ms since the START's ``t0_ms``);
real time, the ground station's clock since the START's ``start_usec``: the agent measures its
offset to that clock with signed TIMESYNC round trips on the swarm network
(:mod:`chua_mission.flight.swarm.timesync`) from the moment the network opens, and refuses a START
while the offset is unknown or uncertain by more than half a control period.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import time
from typing import Any

import numpy as np

from chua_mission.errors import ProtocolError
from chua_mission.flight.collector import collect_before_control, quiet_collector
from chua_mission.flight.control.agents import build_agent, drop_neighbour
from chua_mission.flight.control.failure import cannot_continue
from chua_mission.flight.control.reference import ReferenceGenerator
from chua_mission.flight.log import FlightLog
from chua_mission.flight.onboard.network import SwarmSide
from chua_mission.flight.onboard.own import AgentFlight
from chua_mission.flight.onboard.transit import own_transit
from chua_mission.flight.phase import Phase
from chua_mission.flight.swarm import timesync
from chua_mission.flight.swarm.neighbours import Neighbourhood
from chua_mission.flight.swarm.sockets import GCS, SwarmSocket
from chua_mission.flight.swarm.timesync import ClockSync
from chua_mission.flight.swarm.wire import (
    AGENT_COMPONENT_ID,
    HOLD,
    START,
    STOP,
    ReceivedControl,
    SignedSender,
    SwarmFilter,
)
from chua_mission.flight.vehicle import commands as cmd
from chua_mission.flight.vehicle.connection import (
    Connection,
    FlightRefused,
    NotReady,
    impairment,
)
from chua_mission.flight.vehicle.endpoints import download_endpoints, plane_points
from chua_mission.flight.vehicle.link import VehicleLink
from chua_mission.mavlink.dialect import mavlink
from chua_mission.mavlink.mission import MISSION_ITEM_TIMEOUT


def companion_heartbeat() -> Any:
    """The HEARTBEAT of a companion computer (MAV_TYPE_ONBOARD_CONTROLLER, no autopilot)."""
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                             mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                             mavlink.MAV_STATE_ACTIVE, 3)


class OnboardAgent(SwarmSide):
    """One agent process (see the module). ``xi0``: the oscillator's initial state (used by
    the generating leader only)."""

    def __init__(self, mission: Any, fleet: Any, world: Any, settings: Any, log: FlightLog,
                 aid: str, *, key: bytes, xi0: np.ndarray | None, lockstep: bool = False,
                 start_timeout_s: float = 300.0, print_fn=None,
                 clock_skew_s: float = 0.0, keep_streams: bool = False,
                 impair: Any = None, clock_tolerance_s: float | None = None) -> None:
        if getattr(fleet, "clock", "wall") != "wall":
            raise FlightRefused(f"the fleet runs at speed {fleet.speed:g} on the vehicles' "
                                "clock: the agents fly on the wall clock only (fly it "
                                "centralised: fly without --distributed)")
        self.f = AgentFlight(mission, fleet, world, settings, log, key=key, lockstep=lockstep,
                             print_fn=print_fn, keep_streams=keep_streams, impair=impair)
        f = self.f
        if aid not in f.spec:
            raise FlightRefused(f"--agent {aid}: not an agent of the fleet "
                                f"({', '.join(f.layout.agents)})")
        self.aid, self.spec = aid, f.spec[aid]
        self.clock_tolerance_s = clock_tolerance_s  # None: half a control period
        self.sid = self.spec.system_id
        if aid == f.layout.generating_leader and xi0 is None:
            raise FlightRefused(f"{aid}: the generating leader needs xi(0)")
        self.xi0 = None if xi0 is None else np.asarray(xi0, dtype=float)
        self.start_timeout_s = start_timeout_s
        # this computer's clock, ns (``clock_skew_s``: a companion whose clock is that far
        # off, to try the time sync on one computer); the offset to the ground station's
        self._skew_ns = int(round(clock_skew_s * 1e9))
        self.sync = ClockSync()
        self._offset_ns = 0
        lay = f.layout
        self.is_leader = aid in lay.leaders
        self.is_gl = aid == lay.generating_leader
        # impaired links: in lockstep on the receiving side, in mission time (Neighbourhood);
        # in real time on the sending side and the vehicle link, on the wall clock
        self.hood = Neighbourhood(lay, aid, lockstep, impair if lockstep else None,
                                  horizon=settings.neighbour_timeout_s)
        self.nbrs, self.recipients = self.hood.nbrs, self.hood.to
        self.lost = self.hood.lost  # neighbour -> why it was dropped
        self.control: ReceivedControl | None = None
        self.changed = asyncio.Event()
        self.sock: SwarmSocket | None = None
        self.filter: SwarmFilter | None = None
        self.sender: SignedSender | None = None
        self.rate_sender: Any = None
        self.agent: Any = None
        self.hold_reason: str | None = None
        self.outcome = "not started"
        self.stopping = False  # an interrupt landed: the agent is holding its vehicle
        self.counters = {"periods": 0, "late_periods": 0, "states_sent": 0,
                         "neighbour_waits": 0, "rates_sent": 0, "predicted": 0,
                         "rate_stale_periods": 0, "unheard_periods": 0,
                         "lockstep_watchdog": 0}
        # the process's CPU over the transit (read twice, not per period: on some virtual
        # machines a process-clock read costs tens of microseconds)
        self.cpu_s = 0.0
        self.transit_wall_s = 0.0
        self.t = 0.0
        self.seq = 0  # the period (and CHUA_STATE seq)
        self.last: tuple[np.ndarray, np.ndarray] | None = None  # own (P, V) of the period

    # ------------------------------------------------------------------ the flight
    async def run(self) -> dict[str, Any]:
        f = self.f
        err = None
        try:
            await self._connect()
            await self._open_swarm()
            collect_before_control()  # not later: no collection pause under offboard
            await self._wait_start()
            await self._prepare()
            await self._transit()
        except (asyncio.CancelledError, KeyboardInterrupt):
            err = "interrupted"
            self.stopping = True  # cli.interrupt: the interrupt landed, let the hold go out
            await self.hold("interrupted")
            raise
        except FlightRefused as exc:
            err = str(exc)
            f.event("refused", reason=err)
            raise
        except BaseException as exc:
            err = f"{type(exc).__name__}: {exc}"
            f.event("crash", error=err)
            await self.hold(err)
            raise
        finally:
            summ = self.summary(err)
            try:
                f.log.write_summary(summ)
            finally:
                f.log.close(phase=f.phase)
                f.close()
        return summ

    async def _connect(self) -> None:
        f, aid = self.f, self.aid
        f.phase = f.phase.to(Phase.CONNECT)
        tl = f.log.tlog(f"{aid}-sys{self.sid}")
        link = VehicleLink(aid, self.spec.agent_connection, self.sid, own_system_id=self.sid,
                           own_component_id=AGENT_COMPONENT_ID, tlog=tl.write,
                           local_port=self.spec.companion_port,
                           impair=f.impair if f.impair_links else None)
        await link.open()
        conn = f.conn = Connection(aid, self.spec, link, f.settings, f.world, impair=f.impair,
                                   say=f.say, event=f.event)
        f.tasks.append(asyncio.create_task(cmd.heartbeats([link], msg=companion_heartbeat())))
        f.say(f"{aid}: connecting to system {self.sid} on {link.connection} ...")
        await self._until_ready()
        if not (f.lockstep or f.keep_streams):
            await conn.quiet_streams()
        f.event("connected", agent=aid, system_id=self.sid, flavour=conn.flavour.name,
                connection=link.connection, frame_offset=conn.frame.offset)
        if not self.is_leader:
            self._build()
        f.say(f"{aid}: connected ({conn.flavour.name}); neighbours "
              f"{', '.join(self.nbrs) or 'none'}")

    async def _until_ready(self) -> None:
        """``fly``'s connect checks on the own autopilot, retried every second while it is
        not ready (not up yet, sensors unhealthy, a stream request denied: a companion often
        boots before its autopilot, and PX4 reports its position control unhealthy for a
        while after boot), for at most ``start_timeout_s``; other refusals at once."""
        f, aid = self.f, self.aid
        deadline = time.monotonic() + self.start_timeout_s
        said = None
        while True:
            try:
                await f.conn.check({})
                return
            except (NotReady, ProtocolError) as exc:
                why = str(exc)
                if time.monotonic() + 1.0 >= deadline:
                    raise FlightRefused(f"{aid}: its autopilot was not ready within "
                                        f"{self.start_timeout_s:g} s (--start-timeout): "
                                        f"{why}") from None
                if why != said:
                    f.say(f"{aid}: autopilot not ready ({why}); trying again every second")
                    f.event("not-ready", reason=why)
                    said = why
            await asyncio.sleep(1.0)

    async def _prepare(self) -> None:
        """After START (the ground station has uploaded the endpoints by then): leader 1
        downloads them from its own autopilot and builds its reference on them; in real
        time every agent then waits for the start time."""
        f = self.f
        if self.is_gl:  # leader 1 flies the endpoints its own autopilot stores
            # a lost request costs an item's timeout, not the spec's 1.5 s (START_LEAD_S)
            back, got = await download_endpoints(f.conn, list_timeout=MISSION_ITEM_TIMEOUT)
            if len(got) != 2:
                raise FlightRefused(f"{f.conn.who()}: its mission has {len(back)} items, not "
                                    "the two endpoints (they are uploaded by `fly`)")
            p_s, p_goal = plane_points(f.world, got)
            f.read_back = (p_s, p_goal)
            m = f.mission
            ref = ReferenceGenerator(p_s, p_goal, m.oscillator, self.xi0, m.rate_params, m.dt,
                                     f.period)
            late = None if f.lockstep else max(0.0, self.clock())
            f.event("endpoints", read_back=[p_s, p_goal], late_s=late)
            if late:  # its neighbours wait neighbour_timeout_s for its first state
                f.say(f"{self.aid}: endpoints downloaded {late:.2f} s after the start time "
                      "(a slow or lossy link to its autopilot): the transit starts late")
            self._build(reference=ref)
        if not f.lockstep and self.clock() < 0:
            await asyncio.sleep(-self.clock())

    def _on_start(self, c: ReceivedControl) -> None:
        """A leader stores u: the route read back from leader 1's autopilot, sent with START
        (built at once, so the rate that follows the START finds its receiver)."""
        if self.agent is None and not self.is_gl and abs(float(np.hypot(c.u[0], c.u[1]))
                                                          - 1.0) < 1e-6:
            self._build(u=c.u)

    def _build(self, **kw) -> None:
        m = self.f.mission
        self.agent = build_agent(self.f.layout, self.aid, m.sigma_array, m.rho_array, m.gains,
                                 rate_timeout=self.f.settings.rate_timeout_s,
                                 extrapolate=self.f.settings.extrapolate_rate, **kw)

    async def _wait_start(self) -> None:
        f = self.f
        f.phase = f.phase.to(Phase.WAIT_START)
        f.say(f"{self.aid}: waiting for the ground station's START "
              f"(up to {self.start_timeout_s:g} s)")
        deadline = time.monotonic() + self.start_timeout_s
        while self.control is None:
            left = deadline - time.monotonic()
            if left <= 0:
                raise FlightRefused(f"{self.aid}: no START from the ground station within "
                                    f"{self.start_timeout_s:g} s")
            self.changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.changed.wait(), min(left, 1.0))
        c = self.control
        if c.command != START:
            raise FlightRefused(f"{self.aid}: the ground station sent {c.name} before START")
        if not f.lockstep:
            self._check_sync(c)
        f.event("start", flight_id=f"{c.flight_id:016x}", t0_ms=c.t0_ms,
                start_usec=c.start_usec, u=c.u.tolist(),
                clock_sync=None if f.lockstep else self.sync.as_dict())
        if self.agent is None and not self.is_gl:
            raise FlightRefused(f"{self.aid}: START carries u = {c.u.tolist()}: not a unit "
                                "vector")
        self.sender.flight_id = c.flight_id
        if self.is_gl:  # its own signing stream (link id 1): timestamps never interleave
            from chua_mission.flight.swarm.ratelink import RateSender

            self.rate_sender = RateSender(f.key, self.sid, AGENT_COMPONENT_ID, link_id=1,
                                          flight_id=c.flight_id)

    def _check_sync(self, c: ReceivedControl) -> None:
        """Real time: the START's time is on the ground station's clock; refuse it while
        this agent's offset to that clock is unknown or too uncertain."""
        s = self.sync
        if self.clock_tolerance_s is None:
            why = timesync.refusal(s, 0.5 * self.f.period)
            hint = " (agent --clock-tolerance MS accepts a looser bound)"
        else:
            why = timesync.refusal(s, self.clock_tolerance_s, "--clock-tolerance")
            hint = ""
        if why is not None:
            raise FlightRefused(f"{self.aid}: {why}{hint}")
        if abs(self.clock()) > 10.0:
            raise FlightRefused(f"{self.aid}: START for {c.start_usec / 1e6:.3f} s (Unix) is "
                                f"{self.clock():+.1f} s from the ground station's clock as "
                                "measured: refused")
        self.f.say(f"{self.aid}: clock {-s.offset_ns / 1e6:+.3f} ms from the ground "
                   f"station's (+-{s.error_ns / 1e6:.3f} ms, {s.replies} TIMESYNC replies)")

    def send_rate(self, sample) -> None:
        lay = self.f.layout
        self.sock.send(self.rate_sender.pack(sample.time, sample.seq, sample.sdot,
                                             sample.arrived, hold=False),
                       list(lay.leaders[1:]) + [GCS])
        self.counters["rates_sent"] += 1

    def policy(self, stale: list[str], t: float) -> str | None:
        """The failure policy for stale (or holding) neighbours: the reason to hold, or None
        once they are dropped (``continue`` on graphs that stay connected and anchored)."""
        f = self.f
        held = [j for j in stale if (s := self.hood.newest(j)) is not None and s.hold]
        names = ", ".join(stale)
        if held:
            return f"neighbour {', '.join(held)} holds"
        if f.settings.on_failure == "hold-all":
            return f"neighbour {names} stale (> {f.settings.neighbour_timeout_s:g} s): " \
                   "failure policy hold-all"
        why = cannot_continue(f.layout, f.mission, set(self.lost) | set(stale))
        if why is not None:
            return f"neighbour {names} stale and the rest cannot continue: {why}"
        for j in stale:
            self.lost[j] = "stale"
            drop_neighbour(self.agent, j)
            f.provider.drop(j)
        f.event("continue-without", agents=stale, at=t)
        f.say(f"{self.aid}: neighbour {names} stale: continuing without it")
        return None

    async def _transit(self) -> None:
        cpu0, wall0 = os.times(), time.monotonic()
        try:
            with quiet_collector():
                await own_transit(self)
        finally:
            cpu1 = os.times()
            self.cpu_s = cpu1.user + cpu1.system - cpu0.user - cpu0.system
            self.transit_wall_s = time.monotonic() - wall0

    async def horizon(self) -> None:
        """The mission's horizon: the ground station's STOP is due now; without it (the
        station is gone) the agent holds its vehicle itself, as planned (not a failure)."""
        f = self.f
        await self.until_control(2.0)
        if self.control.command == STOP:
            self.outcome = "stopped by the ground station"
            f.event("stop")
            return
        if self.control.command == HOLD:
            await self.hold("HOLD from the ground station")
            return
        self.outcome = "horizon reached without the ground station's STOP: held"
        f.event("horizon", note="no STOP from the ground station: the agent holds its vehicle")
        f.say(f"{self.aid}: mission horizon, no STOP from the ground station: holding")
        await self._hold_mode()

    async def until_control(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while self.control.command == START and time.monotonic() < deadline:
            self.changed.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.changed.wait(), deadline - time.monotonic())

    async def hold(self, why: str) -> None:
        """Stop the law: the autopilot's hold mode, and HOLD in this agent's state."""
        f, aid = self.f, self.aid
        self.hold_reason = why
        self.outcome = f"held: {why}"
        f.event("hold", reason=why, at=self.t)
        f.say(f"{aid}: {why}: holding")
        repeats = None
        with contextlib.suppress(Exception):
            repeats = self.announce_hold()  # HOLD in the state, to those who measure it
        await self._hold_mode()
        with contextlib.suppress(Exception):
            await self.hold_announced(repeats)

    async def _hold_mode(self) -> None:
        """The own vehicle to its autopilot's hold mode (best effort, 5 s)."""
        conn = self.f.conn
        if conn is not None and conn.flavour is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(conn.set_mode("hold"), 5.0)

    def _impaired_links(self) -> dict[str, VehicleLink] | None:
        """The vehicle link this process impairs (real time), for the summary."""
        f = self.f
        if not f.impair_links:
            return None
        return {} if f.conn is None else {self.aid: f.conn.link}

    def summary(self, error: str | None) -> dict[str, Any]:
        f = self.f
        degraded = []
        if self.hold_reason:
            degraded.append(f"held: {self.hold_reason}")
        if self.lost:
            degraded.append("flew without " + ", ".join(sorted(self.lost)))
        periods = max(1, self.counters["periods"])
        self.counters["neighbour_waits"] = self.hood.waits
        self.counters["lockstep_watchdog"] = self.hood.watchdog
        self.counters["predicted"] = self.hood.predicted
        return {
            "agent": self.aid, "system_id": self.sid,
            "complete": error is None and not degraded
            and self.outcome.startswith(("stopped", "horizon")),
            "outcome": self.outcome, "degraded": degraded, "error": error,
            "clock": "lockstep" if f.lockstep else "realtime",
            "rate_hz": f.settings.rate_hz, "neighbours": self.nbrs,
            "counters": self.counters,
            "swarm_filter": self.filter.counters.as_dict() if self.filter else {},
            "clock_sync": None if f.lockstep else self.sync.as_dict(),
            "impairment": impairment(f.impair, self.hood if f.lockstep else self.sock,
                                     self._impaired_links()),
            "swarm_bytes": {"out": self.sock.bytes_out if self.sock else 0,
                            "in": self.sock.bytes_in if self.sock else 0},
            "cpu_s_per_period": self.cpu_s / periods,  # the process's, over the transit
            "cpu_share": self.cpu_s / self.transit_wall_s if self.transit_wall_s else None,
            "duration_s": self.t,
        }
