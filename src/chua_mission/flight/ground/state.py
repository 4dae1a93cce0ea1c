"""The state one flight shares between its phases, and the per-period plumbing they all use.

A :class:`Flight` is what :class:`~.runner.Runner` passes explicitly to each
phase of :mod:`.phases` (connect, upload, check, takeoff, offboard, acquire,
transit, finish). It holds the inputs (mission, fleet, world, settings, log), what the phases
learn (links, frames, flavours, endpoints read back, agents), the live status and the counters
of the summary. Its methods are the few operations every phase needs: a command with the
runner's retry rule, one control period outside the transit, waiting for the period's
telemetry, the altitude-holding setpoints and the vehicles' clock.

Clocks: protocol retries always run on the wall clock (the peer retries on its wall clock); the
control loop's time is the vehicles' simulated time in lockstep (time_boot_ms of the telemetry)
and otherwise the flight's clock (:mod:`chua_mission.flight.vehicle.clock`): the monotonic clock, or
the vehicles' own clock for simulators that do not run at real-time speed.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chua_mission.fleet import Fleet
from chua_mission.flight.collector import collect_before_control, quiet_collector
from chua_mission.flight.control.measure import mission_layout
from chua_mission.flight.control.setpoints import hold_setpoint
from chua_mission.flight.log import FlightLog
from chua_mission.flight.phase import Phase
from chua_mission.flight.settings import (
    LOCKSTEP_LATE_S,
    LOCKSTEP_WATCHDOG_S,
    FlightSettings,
    VehicleFrame,
    World,
)
from chua_mission.flight.vehicle.clock import WallClock, make_flight_clock
from chua_mission.flight.vehicle.connection import Connection, FlightRefused, NotReady
from chua_mission.flight.vehicle.link import VehicleLink
from chua_mission.mavlink.flavour import Flavour


@dataclass
class AgentStatus:
    """Live state of one agent (for the status table and the summary)."""

    agent: str
    system_id: int
    mode: str = "?"
    error: float = math.nan  # m, |formation error|
    speed: float = math.nan  # m/s
    flags: set[str] = field(default_factory=set)


class Gate:
    """Completes when every vehicle of the period has reported a LOCAL_POSITION_NED newer than
    the one the previous period used (counted per link, so telemetry that arrives while the
    previous period is still being computed counts)."""

    def __init__(self, links: dict[str, VehicleLink]) -> None:
        self.links = links
        self.used: dict[str, int] = {}
        self.pending: set[str] = set()
        self.future: asyncio.Future | None = None

    def snapshot(self, ids) -> None:
        """Remember which sample of each vehicle this period uses."""
        for a in ids:
            self.used[a] = self.links[a].local_count

    def arm(self, ids: set[str]) -> asyncio.Future:
        self.pending = {a for a in ids if self.links[a].local_count <= self.used.get(a, -1)}
        self.future = asyncio.get_running_loop().create_future()
        if not self.pending:
            self.future.set_result(None)
        return self.future

    def mark(self, aid: str) -> None:
        if aid in self.pending:
            self.pending.discard(aid)
            if not self.pending and self.future is not None and not self.future.done():
                self.future.set_result(None)


class Flight:
    """Everything one flight's phases share. See the module docstring.

    p_s, p_goal: (2,) mission-plane endpoints to upload (m). key: 32-byte mission signing key
    for CHUA_RATE (never logged). lockstep: the vehicles advance one period per setpoint.
    horizon: keep flying until the mission horizon T instead of stopping once settled.
    clock: what a real-time flight's time is (:mod:`chua_mission.flight.vehicle.clock`): ``"wall"``,
    ``"vehicle"`` or a clock object; default the fleet's (``fleet.clock``).
    """

    def __init__(self, mission: Any, fleet: Fleet, world: World, settings: FlightSettings,
                 log: FlightLog, *, p_s: np.ndarray, p_goal: np.ndarray, key: bytes,
                 lockstep: bool = False, airborne: bool = False, land: bool = False,
                 force: bool = False, horizon: bool = False,
                 status: Callable[[Flight], None] | None = None,
                 print_fn: Callable[[str], None] | None = None,
                 rate_loss: Callable[[str, float], bool] | None = None,
                 check: bool = True, check_trials: int | None = None,
                 distributed: bool = False, keep_streams: bool = False,
                 clock: str | WallClock | None = None,
                 impair: Any = None, impair_links: bool = False,
                 impair_report: Callable[[], Any] | None = None):
        self.mission, self.fleet, self.world, self.settings = mission, fleet, world, settings
        self.keep_streams = keep_streams  # leave streams the flight does not read on
        self.log = log
        self.p_s = np.asarray(p_s, dtype=float)
        self.p_goal = np.asarray(p_goal, dtype=float)
        self.key = key
        self.lockstep, self.airborne, self.land, self.force = lockstep, airborne, land, force
        self.horizon = horizon
        # the agents fly the transit (`chua-mission agent`); this process starts and watches
        self.distributed = distributed
        self.status_cb = status
        # swarm-network loss model (tests, what-if runs): (leader id, mission time) -> dropped
        self.rate_loss = rate_loss
        # impaired links (mavlink.impair.ImpairSpec): this process's swarm network, and with
        # impair_links its vehicle links (wall clock); impair_report: what the impairment
        # of the vehicle links did when another part of the process impairs them (the demo's
        # emulator)
        self.impair, self.impair_links = impair, impair_links
        self.impair_report = impair_report
        self.run_check, self.check_trials = check, check_trials
        self.say = print_fn or (lambda s: None)
        self._init_vehicles(mission, fleet)
        self._init_clock(fleet, clock)
        self._init_progress()
        self._init_transit()

    def _init_vehicles(self, mission: Any, fleet: Fleet) -> None:
        """The swarm layout and the per-vehicle tables (links, frames, status, failures)."""
        self.layout, self.provider, self.spec = mission_layout(mission, fleet)
        self.links: dict[str, VehicleLink] = {}
        self.vehicles: dict[str, Connection] = {}  # each link's connection (connect phase)
        self.frames: dict[str, VehicleFrame] = {}
        self.flavour: dict[str, Flavour] = {}
        self.timesync: dict[str, dict[str, float] | None] = {}
        self.status: dict[str, AgentStatus] = {
            a: AgentStatus(a, self.spec[a].system_id) for a in self.layout.agents}
        self.failed: dict[str, str] = {}  # agent -> reason (failsafe applied)
        self.policed: set[str] = set()  # failed agents the failure policy was applied to
        # agent -> (time_boot_ms, (x, y, z, vx, vy, vz) ENU) of its last plausible sample
        self.plausibility: dict[str, tuple[int, Any]] = {}
        self.limits: dict[str, Any] = {}  # agent -> plausibility.ProfileLimits
        self.gate = Gate(self.links)
        self.missing: set[str] = set()  # vehicles whose telemetry missed the last period

    def _init_clock(self, fleet: Fleet, clock: str | WallClock | None) -> None:
        """The period, the mission time and the flight clock."""
        self.period = self.settings.period
        self.t = 0.0  # mission time of the current period, s
        self.t0_ms: int | None = None
        self.clock = make_flight_clock(clock or fleet.clock, fleet.speed)
        self.clock.bind(self.links, self.active)
        if self.clock.name == "vehicle" and (self.lockstep or self.distributed):
            raise ValueError("the vehicle clock flies centralised real-time flights only "
                             "(lockstep flights run on the vehicles' periods; the agents of "
                             "a distributed flight run on the wall clock)")
        self.t0_clock: float | None = None  # the flight clock at the transit's start

    def _init_progress(self) -> None:
        """The phase, counters, abort state and timing figures the flight reports."""
        self.phase = Phase.CONNECT
        self.progress = 0.0
        self.rate_now = 0.0
        self.counters = {"ticks": 0, "late_ticks": 0, "lockstep_watchdog": 0, "setpoints": 0,
                         "rate_missing": 0,
                         "rate_stale_periods": 0, "reference_catch_up": 0}
        self.aborted: str | None = None  # why the flight was aborted (divergence guard, ...)
        self.aborted_in = Phase.TRANSIT  # the phase it was aborted in
        self.stopping = False  # an interrupt landed: the flight is holding its vehicles
        self.latency: list[float] = []  # s, newest telemetry used arrived -> setpoints sent
        self.wake: list[float] = []  # s, newest telemetry used arrived -> period starts
        self.period_starts: list[float] = []  # s, perf_counter at each transit tick

    def _init_transit(self) -> None:
        """What the transit builds once it starts, its rows, and what closes with it."""
        self.xi0: np.ndarray | None = None
        self.net: Any = None  # the swarm network (rate_network.SwarmNetwork) once open
        self.agents: dict[str, Any] = {}
        self.read_back: tuple[np.ndarray, np.ndarray] | None = None
        self.rows: dict[str, list] = {k: [] for k in ("t", "s", "sdot", "leader_err",
                                                      "follower_err", "all_inside")}
        self.T_g: float | None = None
        self.forced = False
        self.tasks: list[asyncio.Task] = []  # background tasks closed with the flight
        self.closers: list[Callable[[], None]] = []  # sockets and transports to close

    # ------------------------------------------------------------------ log and commands
    def event(self, kind: str, **kw: Any) -> None:
        self.log.event(self.t if self.phase is Phase.TRANSIT else None, kind, **kw)

    def mission_clock(self) -> float:
        """Mission time for receive stamps: the period's (vehicle) time in lockstep, the
        flight clock in real time."""
        if self.lockstep or self.t0_clock is None:
            return self.t
        return self.clock.now() - self.t0_clock

    async def command(self, aid: str, command: int, params: tuple[float, ...] = ()) -> Any:
        """One command to ``aid`` with the runner's retry rule
        (:meth:`~chua_mission.flight.vehicle.connection.Connection.command`)."""
        return await self.vehicles[aid].command(command, params)

    def retries(self, aid: str) -> int:
        """A command's resends to ``aid`` now (:meth:`~chua_mission.flight.vehicle.connection.
        Connection.retries`)."""
        return self.vehicles[aid].retries()

    async def on_all(self, coros: dict[str, Any]) -> dict[str, Any]:
        """Run one coroutine per vehicle; refuse the flight naming every vehicle that failed."""
        keys = list(coros)
        res = await asyncio.gather(*coros.values(), return_exceptions=True)
        out = dict(zip(keys, res, strict=True))
        errs = [f"{k}: {v}" for k, v in out.items() if isinstance(v, BaseException)]
        if errs:
            raise FlightRefused("; ".join(errs[:5]) + (" ..." if len(errs) > 5 else ""))
        return out

    def who(self, aid: str) -> str:
        return f"{aid} (system {self.spec[aid].system_id})"

    # ------------------------------------------------------------------ state
    def state(self, aid: str) -> tuple[np.ndarray, float, np.ndarray]:
        """(plane xy, height above the origin, plane velocity) of a vehicle, from telemetry."""
        m = self.links[aid].telemetry.local
        pos = self.frames[aid].position((m.x, m.y, m.z))
        vel = VehicleFrame.velocity_enu((m.vx, m.vy, m.vz))
        return pos[:2], float(pos[2]), vel

    def active(self) -> set[str]:
        return {a for a in self.layout.agents if a not in self.failed}

    def vehicle_time_ms(self) -> int:
        ms = [self.links[a].telemetry.local.time_boot_ms for a in self.active()
              if self.links[a].telemetry.local is not None]
        return max(ms) if ms else 0

    def update_time(self) -> None:
        if self.lockstep:
            ms = self.vehicle_time_ms()
            if self.t0_ms is not None:
                self.t = (ms - self.t0_ms) / 1000.0
        else:
            self.t = self.clock.now() - self.t0_clock if self.t0_clock is not None else 0.0
            self.clock.sample()

    # ------------------------------------------------------------------ one period
    async def wait_fresh(self, fut: asyncio.Future) -> None:
        """Wait for the period's telemetry. Real time: up to 1.5 periods of the flight clock.
        Lockstep: up to LOCKSTEP_WATCHDOG_S of wall time (a lockstep vehicle always answers a
        setpoint, so a shorter wait would only mix samples of two periods when the machine
        stalls), but only LOCKSTEP_LATE_S while a vehicle that already missed the previous
        period is still missing (a lost link)."""
        if self.lockstep:
            late = bool(self.missing & self.gate.pending)
            timeout = LOCKSTEP_LATE_S if late else LOCKSTEP_WATCHDOG_S
        else:
            timeout = self.clock.wall(1.5 * self.period)
        try:
            await asyncio.wait_for(asyncio.shield(fut), timeout)
            self.missing = set()
        except TimeoutError:
            self.counters["late_ticks"] += 1
            if self.lockstep and not late:
                self.counters["lockstep_watchdog"] += 1
            self.missing = set(self.gate.pending)

    def ms(self) -> int:
        return int(round(self.t * 1000.0))

    def send(self, msgs: dict[str, Any]) -> None:
        for aid, m in msgs.items():
            self.links[aid].send(m)
        self.counters["setpoints"] += len(msgs)

    async def pace(self) -> None:
        """Real time, outside the transit: wait out one control period of the flight
        clock."""
        await asyncio.sleep(max(0.0, self.clock.wall(self.period) - 0.002))

    # ------------------------------------------------------------------ setpoints
    def hold_setpoints(self) -> dict[str, Any]:
        """Zero horizontal velocity (leaders) / acceleration (followers), altitude held."""
        out = {}
        for aid in self.active():
            if self.links[aid].telemetry.local is None:
                continue
            _, up, vel = self.state(aid)
            out[aid] = hold_setpoint(self.ms(), self.links[aid].system_id,
                                     aid in self.layout.leaders, up, vel, self.world.altitude,
                                     self.spec[aid].profile.acceleration_as_velocity_feedforward)
        return out

    def close(self) -> None:
        for task in self.tasks:
            task.cancel()
        for link in self.links.values():
            link.close()
        for closer in self.closers:
            closer()


__all__ = ["Flight", "FlightRefused", "NotReady", "AgentStatus", "Gate",
           "collect_before_control", "quiet_collector"]
