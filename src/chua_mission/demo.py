"""``chua-mission demo``: the real runner on an embedded emulated fleet, beside the ideal model.

Composed above both :mod:`chua_mission.flight` (which flies any MAVLink vehicle) and
:mod:`chua_mission.emulator` (which provides vehicles); neither imports the other.

Spawns one emulated vehicle per agent (emulator :class:`~chua_mission.emulator.fleet.Fleet`,
lockstep clock by default) at the initial conditions of trial ``seed`` of the mission's recipe
(the same draw `simulate` makes: bearing, oscillator state, perturbed leaders, followers at
rest), all with their home at the mission origin and airborne at the mission altitude in hold;
flies them with :class:`~chua_mission.flight.ground.runner.Runner` over real UDP on 127.0.0.1; runs
the ideal simulation (:func:`chua_mission.model.simulation.simulate`) of the same initial
conditions; and returns both summaries and their differences.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from chua_mission.emulator.config import VehicleConfig
from chua_mission.emulator.fleet import Fleet as EmulatedFleet
from chua_mission.errors import ConfigError
from chua_mission.fleet import Fleet, FleetAgent, fleet_toml
from chua_mission.flight.ground.runner import Runner, new_key
from chua_mission.flight.log import IDEAL_KEYS, FlightLog, write_ideal
from chua_mission.flight.settings import FlightSettings, World
from chua_mission.mavlink import frames
from chua_mission.model.simulation import simulate
from chua_mission.model.trials import InitialState, draw_ensemble
from chua_mission.model.wind import Wind, load_wind
from chua_mission.profiles import VehicleProfile, resolve_profile

# metrics compared with the ideal simulation, with the tolerances of compare()
COMPARED = ("T_A", "T_g", "rate_min", "rate_max", "leader_err_entry", "follower_peak",
            "stop_transient", "all_inside", "left_after_inside")


@dataclass
class DemoResult:
    flight: dict[str, Any]  # the flight's summary.json
    ideal: dict[str, Any]  # the ideal simulation's metrics of the same trial
    log_dir: str
    init: InitialState
    trial: int
    agents: dict[str, Any] = field(default_factory=dict)  # distributed: agent -> its summary


def trial_state(mission: Any, trial: int) -> InitialState:
    """Initial state of trial ``trial`` (1-based) of the mission's recipe (chaotic run)."""
    if trial < 1:
        raise ValueError("trial must be >= 1")
    chaotic, _ = draw_ensemble(mission, trials=trial)
    return chaotic.select(slice(trial - 1, trial))


def ideal_metrics(mission: Any, init: InitialState, T: float | None = None,
                  save: str | Path | None = None) -> dict[str, Any]:
    """Metrics of the ideal simulation of ``init`` (run 0); with ``save``, also its histories
    as ``ideal.npz`` there (positions every 0.1 s of mission time, for `review`)."""
    every = max(1, int(round(0.1 / mission.dt))) if save is not None else 200
    res = simulate(mission, init, T=T, record_every=every)
    metrics = {k: (bool(v[0]) if v.dtype == bool else (None if np.isnan(v[0]) else
                                                     float(v[0])))
               for k, v in res.metrics.items()}
    if save is not None:
        write_ideal(save, {k: (getattr(res, k) if k in ("t", "t_rec") else getattr(res, k)[0])
                           for k in IDEAL_KEYS}, metrics)
    return metrics


Role = tuple[str, str, int, int | None]  # agent id, role, cluster, follower number


def emulated_fleet(mission: Any, init: InitialState, world: World, profile: VehicleProfile,
                   period: float, wind: Wind | None = None
                   ) -> tuple[list[VehicleConfig], list[Role]]:
    """Vehicle configs (home at the mission origin, airborne, holding, in ``wind``, default
    the mission's ``[wind]``) and agent roles."""
    home = (world.origin.lat_deg, world.origin.lon_deg, world.origin.alt_m)
    wind = load_wind(mission) if wind is None else wind
    lp = init.leader_pos[0]  # (N_L, 2)
    fp = init.follower_pos[0]  # (N_L, F, 2)
    fv = init.follower_vel[0]
    configs, roles = [], []
    sid = 0
    nl, nf = mission.n_clusters, mission.n_followers
    entries: list[tuple[str, str, int, int | None, np.ndarray, np.ndarray]] = []
    for i in range(nl):
        role = "generating-leader" if i == 0 else "leader"
        entries.append((f"L{i + 1}", role, i + 1, None, lp[i], np.zeros(2)))
    for i in range(nl):
        for ell in range(nf):
            entries.append((f"F{i + 1}.{ell + 1}", "follower", i + 1, ell + 1, fp[i, ell],
                            fv[i, ell]))
    for aid, role, cluster, follower, p, v in entries:
        sid += 1
        ned = frames.enu_to_ned(np.array([p[0], p[1], world.altitude]))
        vned = frames.enu_to_ned(np.array([v[0], v[1], 0.0]))
        configs.append(VehicleConfig(
            system_id=sid, profile=profile, home=home,
            initial_position_ned=tuple(float(x) for x in ned),
            initial_velocity_ned=tuple(float(x) for x in vned),
            start_mode="hold", period_s=period, seed=sid, wind=wind,
            stream_rates_hz={"LOCAL_POSITION_NED": 1.0 / period, "GLOBAL_POSITION_INT": 1.0,
                             "ATTITUDE": 0.0, "HOME_POSITION": 0.0, "SYS_STATUS": 1.0}))
        roles.append((aid, role, cluster, follower))
    return configs, roles


async def run_demo(mission: Any, *, trial: int = 1, lockstep: bool = True,
                   log_dir: str | Path = "flight-logs/demo",
                   profile: str | VehicleProfile = "emulated-ideal",
                   settings: FlightSettings | None = None, world: World | None = None,
                   horizon: bool = True, mission_path: str | Path | None = None,
                   status=None, print_fn=None, T: float | None = None,
                   configure=None, during=None, ideal: bool = True, reconnect=None,
                   distributed: str | None = None, network: str = "hub",
                   wind: Wind | None = None,
                   companions=None, clock_skew: dict[str, float] | None = None,
                   speed: float = 1.0, impair: Any = None,
                   impair_vehicle_links: bool = True, **runner_kw: Any) -> DemoResult:
    """Fly trial ``trial`` on an embedded emulated fleet and simulate it ideally.

    configure: optional ``f(list[VehicleConfig]) -> list[VehicleConfig]`` (fault injection);
    during: optional ``async f(emulated_fleet, runner)`` run beside the flight (tests);
    reconnect: optional ``async f(connection strings) -> connection strings`` (bridges);
    distributed: ``"tasks"`` (one :class:`~chua_mission.flight.onboard.agent.OnboardAgent` per
    vehicle in this process) or ``"processes"`` (one ``chua-mission agent`` process per
    vehicle; needs ``mission_path``): the agents fly the transit over a swarm hub on
    127.0.0.1 (:mod:`chua_mission.swarmdemo`) and the runner starts and watches; network:
    ``"hub"`` (a router: every participant gets every frame), ``"mesh"`` (each sends to the
    participants that keep its messages), ``"broadcast"`` (everyone on loopback's broadcast
    address, one datagram per message), ``"multicast"`` (a group on loopback) or
    ``"mavlink-router"`` (a real mavlink-routerd named by CHUA_MAVLINK_ROUTER, one UDP server
    endpoint per participant) or ``"hosts"`` (a mesh with every participant on its own
    loopback address and one port number); clock_skew: agent id -> s its clock reads off
    (real time: the agents' TIMESYNC takes it out); companions: optional ``async
    f(connection strings) -> {agent id: companion connection}`` (an agent's own link, e.g. a
    serial bridge); speed: real time, the emulators' vehicle seconds per wall second (the
    embedded fleet says so: != 1 flies on the vehicles' clock unless ``clock`` says otherwise);
    impair: a :class:`~chua_mission.mavlink.impair.ImpairSpec` for every
    vehicle link (the emulator's side; not with ``impair_vehicle_links=False``) and the swarm
    network (the summary's ``impairment`` says what it did);
    runner_kw: passed to :class:`Runner` (airborne, land, ...).
    """
    return await _DemoFlight(
        mission, trial, lockstep, log_dir, profile, settings, world, horizon, mission_path,
        status, print_fn, T, configure, during, ideal, reconnect, distributed, network, wind,
        companions, clock_skew, speed, impair, impair_vehicle_links, runner_kw).fly()


@dataclass
class _DemoFlight:
    """One demo flight: :func:`run_demo`'s arguments and its steps."""

    mission: Any
    trial: int
    lockstep: bool
    log_dir: str | Path
    profile: str | VehicleProfile
    settings: FlightSettings | None
    world: World | None
    horizon: bool
    mission_path: str | Path | None
    status: Any
    print_fn: Any
    T: float | None
    configure: Any
    during: Any
    ideal: bool
    reconnect: Any
    distributed: str | None
    network: str
    wind: Wind | None
    companions: Any
    clock_skew: dict[str, float] | None
    speed: float
    impair: Any
    impair_vehicle_links: bool
    runner_kw: dict[str, Any]

    async def fly(self) -> DemoResult:
        from chua_mission.flight.settings import load_flight_settings, load_world

        mission = self.mission
        settings = self.settings or load_flight_settings(mission)
        world = self.world or load_world(mission)
        if self.T is not None:
            settings = replace(settings, max_time_s=self.T)
        prof = (self.profile if isinstance(self.profile, VehicleProfile)
                else resolve_profile(self.profile, field="--profile"))
        init = trial_state(mission, self.trial)
        configs, roles = self._vehicles(init, world, prof, settings.period)
        log = FlightLog(self.log_dir, self.mission_path)
        self._runner_defaults()
        impair = self.impair
        async with EmulatedFleet(configs, clock="lockstep" if self.lockstep else "realtime",
                                 speed=self.speed,
                                 impair=impair if self.impair_vehicle_links else None,
                                 agents={c.system_id: r[0] for c, r in zip(configs, roles,
                                                                              strict=True)}) as emu:
            if impair is not None and self.impair_vehicle_links:
                self.runner_kw["impair_report"] = emu.impair_counts
            fleet, conns = await self._embedded_fleet(emu, configs, roles, prof)
            result, swarm = await self._fly(emu, fleet, conns, world, settings, log, init)
        T_ideal = settings.max_time_s or mission.T
        ideal_m = (await asyncio.to_thread(ideal_metrics, mission, init, T_ideal,
                                           Path(result.log_dir) / "ideal.npz")
                   if self.ideal else {})
        return DemoResult(result.summary, ideal_m, result.log_dir, init, self.trial,
                          swarm.results if swarm is not None else {})

    def _vehicles(self, init: InitialState, world: World, prof: VehicleProfile,
                  period: float) -> tuple[list[VehicleConfig], list[tuple]]:
        """The emulated vehicles of the trial (after ``configure``); says the wind."""
        configs, roles = emulated_fleet(self.mission, init, world, prof, period, self.wind)
        wind = configs[0].wind
        if not wind.calm and self.print_fn is not None:
            drag = prof.air_drag_per_s or prof.air_drag_per_m
            self.print_fn(f"wind: {wind.describe()}" + ("" if drag else f" (profile "
                          f"{prof.name} has no [emulator] air drag: the wind does not push "
                          "its vehicles)"))
        if self.configure is not None:
            configs = self.configure(configs)
        return configs, roles

    def _runner_defaults(self) -> None:
        kw = self.runner_kw
        kw.setdefault("airborne", True)
        # the demo flies the paper's idealized vehicles: the check runs (one trial) and is
        # reported, but does not stop the demo
        kw.setdefault("force", True)
        kw.setdefault("check_trials", 1)
        if self.impair is not None:
            if self.distributed is not None and not self.lockstep:
                raise ConfigError("--impair", str(self.impair), "is not available on the "
                                  "real-time distributed demo (its agents would impair the "
                                  "vehicle links a second time): use `fly --distributed "
                                  "--impair` and `agent --impair` in real time, or the "
                                  "lockstep demo")
            kw["impair"] = self.impair

    async def _embedded_fleet(self, emu, configs: list[VehicleConfig], roles: list[tuple],
                              prof: VehicleProfile) -> tuple[Fleet, list[str]]:
        """The fleet of the emulated vehicles (and their connection strings)."""
        conns = [emu.vehicle(c.system_id).connection_string for c in configs]
        if self.reconnect is not None:
            conns = await self.reconnect(conns)
        agents = tuple(FleetAgent(aid, role, cluster, follower, c.system_id, conn, prof)
                       for (aid, role, cluster, follower), c, conn
                       in zip(roles, configs, conns, strict=True))
        fleet = Fleet(f"embedded-{'lockstep' if self.lockstep else 'realtime'}", agents,
                      speed=self.speed, clock="vehicle" if self.speed != 1.0 else "wall")
        return fleet, conns

    async def _fly(self, emu, fleet: Fleet, conns: list[str], world: World,
                   settings: FlightSettings, log: FlightLog, init: InitialState):
        """Fly the runner (and, distributed, the agents) with ``during`` beside it."""
        b = float(init.bearing[0])
        p_goal = self.mission.goal_array
        p_s = p_goal + self.mission.D * np.array([np.cos(b), np.sin(b)])
        key = new_key()
        swarm = None
        if self.distributed is not None:
            fleet, swarm = await self._start_swarm(fleet, conns, world, settings, key, init,
                                                   log)
            self.runner_kw["distributed"] = True
        (log.dir / "fleet.toml").write_text(fleet_toml(fleet, "the demo's embedded emulated "
                                                       "fleet, as flown (OS-chosen ports)"))
        runner = Runner(self.mission, fleet, world, settings, log, p_s=p_s, p_goal=p_goal,
                        key=key, lockstep=self.lockstep, horizon=self.horizon,
                        status=self.status, print_fn=self.print_fn, **self.runner_kw)
        during = self.during
        side = None if during is None else asyncio.ensure_future(
            during(emu, runner) if swarm is None else during(emu, runner, swarm))
        try:
            result = await runner.run(init.xi0[0])
        finally:
            if side is not None:
                if side.done():
                    side.result()  # re-raise a failure of the side task
                else:
                    side.cancel()
            if swarm is not None:
                await swarm.finish()
        return result, swarm

    async def _start_swarm(self, fleet: Fleet, conns: list[str], world: World,
                           settings: FlightSettings, key, init: InitialState, log: FlightLog):
        """Start the agents of a distributed demo (:mod:`chua_mission.swarmdemo`)."""
        from chua_mission.swarmdemo import SwarmDemo

        if self.companions is not None:
            comp = await self.companions(conns)
            fleet = replace(fleet, agents=tuple(replace(a, companion=comp.get(
                a.agent_id)) for a in fleet.agents))
        swarm = await SwarmDemo.start(self.distributed, self.mission, self.mission_path, fleet,
                                      world, settings, key, self.trial, init.xi0[0],
                                      self.lockstep, log.dir / "agents", self.network,
                                      self.clock_skew, self.impair)
        return swarm.fleet, swarm


def compare(flight: dict[str, Any], ideal: dict[str, Any], period: float
            ) -> list[tuple[str, Any, Any, Any, bool | None]]:
    """Rows (metric, flight, ideal, difference, within tolerance) for the printed table.

    Tolerances: T_A and T_g within one control period; follower error peak within
    20 % or 1 cm; all-inside time within 1 s; nobody leaving.
    """
    fm = flight.get("metrics", {})
    rows = []
    for k in COMPARED:
        a, b = fm.get(k), ideal.get(k)
        if isinstance(a, bool) or isinstance(b, bool):
            rows.append((k, a, b, None, (a == b) if k != "left_after_inside" else
                         (a is False and b is False)))
            continue
        d = None if a is None or b is None else a - b
        ok: bool | None = None
        if d is not None:
            if k in ("T_A", "T_g"):
                ok = abs(d) <= period + 1e-9
            elif k == "follower_peak":
                ok = abs(d) <= max(0.2 * abs(b), 0.01)
            elif k == "all_inside":
                ok = abs(d) <= 1.0
        rows.append((k, a, b, d, ok))
    return rows
