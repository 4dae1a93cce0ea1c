"""N emulated vehicles in one asyncio process, each on its own UDP port (``async with Fleet``).

Like PX4 SITL: vehicle i listens on its port (``base_port + i`` from the CLI, OS-chosen in
tests), answers the addresses that have sent it a valid MAVLink frame, and can also push to
fixed addresses (``VehicleConfig.push_to``, like PX4's 14540 + i for the offboard API); each
address gets each frame once (``peers.PeerTable``: the learning and eviction rule). Each
vehicle is one :class:`asyncio.DatagramProtocol` (:class:`EmulatedVehicle`) around the
sans-IO :class:`~chua_mission.emulator.vehicle.Vehicle` (``udp_vehicle.py``: the data path in
and out, impairment, isolation); this module starts them and runs their clocks.

Real time (:class:`~chua_mission.emulator.clock.RealTimeClock`): one task steps every vehicle
at absolute deadlines t0 + k period. Lockstep: vehicles step only on setpoints; a slow task
(20 Hz wall) runs protocol timers and sends a heartbeat to a vehicle's peers whenever its
last one is over a wall second old, so clients do not declare an idle lockstep vehicle lost.

Example::

    async with Fleet([VehicleConfig(system_id=1), VehicleConfig(system_id=2)],
                     clock="lockstep") as fleet:
        print(fleet.connection_strings)     # ['udpout:127.0.0.1:40123', ...]
        v = fleet.vehicle(1).vehicle        # the sans-IO core: .position_ned, .mode, .armed
"""

from __future__ import annotations

import asyncio
from collections.abc import Mapping, Sequence
from typing import Any

from chua_mission.emulator.clock import Clock, make_clock
from chua_mission.emulator.config import VehicleConfig
from chua_mission.emulator.udp_vehicle import EmulatedVehicle
from chua_mission.mavlink.impair import ImpairCounts, ImpairSpec

LOCKSTEP_TIMER_S = 0.05  # s, wall period of protocol timers in lockstep


class Fleet:
    """Emulated vehicles in this process: ``async with Fleet(configs, clock=...) as fleet``.

    configs: one :class:`VehicleConfig` per vehicle (system ids must be unique).
    clock: ``"realtime"`` (default), ``"lockstep"`` or a clock object (``clock.py``); speed:
    vehicle seconds per wall second of a ``"realtime"`` clock (1: real time). impair: every
    vehicle link impaired; agents: system id -> the agent id it flies (that agent's cuts).
    """

    def __init__(self, configs: Sequence[VehicleConfig], *, clock: str | Clock | None = None,
                 speed: float = 1.0, impair: ImpairSpec | None = None,
                 agents: Mapping[int, str] | None = None):
        ids = [c.system_id for c in configs]
        if len(set(ids)) != len(ids):
            raise ValueError(f"system ids {ids}: must be unique")
        self.configs = list(configs)
        self.clock = make_clock(clock, speed)
        self.impair = impair
        self.agents = dict(agents or {})
        self.vehicles: list[EmulatedVehicle] = []
        self._tasks: list[asyncio.Task] = []
        # real time: set to a list to record how late (s) each fleet step ran after its deadline
        self.lateness: list[float] | None = None

    # ------------------------------------------------------------------ lookup
    def vehicle(self, system_id: int) -> EmulatedVehicle:
        for v in self.vehicles:
            if v.system_id == system_id:
                return v
        raise KeyError(f"no vehicle with system id {system_id}")

    def __getitem__(self, index: int) -> EmulatedVehicle:
        return self.vehicles[index]

    def __len__(self) -> int:
        return len(self.vehicles)

    @property
    def connection_strings(self) -> list[str]:
        return [v.connection_string for v in self.vehicles]

    @property
    def lockstep(self) -> bool:
        return self.clock.lockstep

    def impair_counts(self) -> dict[str, Any] | None:
        """What the impairment did on each vehicle's link ("sysN": up, down) and in all."""
        if self.impair is None:
            return None
        out: dict[str, Any] = {}
        total = ImpairCounts()
        for v in self.vehicles:
            c = v.impair_counts() or {}
            out[f"sys{v.system_id}"] = c
            for key in ("up", "down"):
                if key in c:
                    total.add(ImpairCounts(**c[key]))
        out["total"] = total.as_dict()
        return out

    # ------------------------------------------------------------------ life cycle
    async def start(self) -> Fleet:
        loop = asyncio.get_running_loop()
        for cfg in self.configs:
            try:
                _, proto = await loop.create_datagram_endpoint(
                    lambda cfg=cfg: EmulatedVehicle(cfg, self.clock, self.impair,
                                                    self.agents.get(cfg.system_id)),
                    local_addr=(cfg.host, cfg.port))
            except OSError as exc:
                await self.stop()
                raise OSError(exc.errno, f"vehicle {cfg.system_id}: cannot listen on UDP "
                                         f"{cfg.host}:{cfg.port}: {exc.strerror}") from exc
            self.vehicles.append(proto)
        for v in self.vehicles:  # announce to push addresses (PX4 SITL style)
            v._send_to(v.push_to, v.vehicle.initial_messages())
        body = self._lockstep_timers if self.clock.lockstep else self._realtime
        self._tasks.append(asyncio.create_task(body(), name="emulator-fleet"))
        return self

    async def stop(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            try:
                await t
            except asyncio.CancelledError:
                pass
        self._tasks = []
        for v in self.vehicles:
            if v.transport is not None:
                v.transport.close()
        for v in self.vehicles:
            if v.transport is not None:
                await v.closed.wait()

    async def __aenter__(self) -> Fleet:
        return await self.start()

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def run_forever(self) -> None:
        """Serve until cancelled."""
        await asyncio.Event().wait()

    # ------------------------------------------------------------------ clocks
    async def _realtime(self) -> None:
        """Step every vehicle at absolute deadlines t0 + k dt / speed (vehicles may differ
        in dt)."""
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        vs = self.vehicles
        scale = 1.0 / self.clock.speed  # wall s per vehicle s
        while True:
            # the next deadline of each vehicle is t0 + (tick + 1) dt / speed
            nxt = min(t0 + (v.vehicle.tick + 1) * v.vehicle.dt * scale for v in vs)
            delay = nxt - loop.time()
            if delay > 0:
                await asyncio.sleep(delay)
            now_loop = loop.time()
            now = self.clock.now()
            if self.lateness is not None:
                self.lateness.append(now_loop - nxt)
            for v in vs:
                core = v.vehicle
                step = core.dt * scale
                due = t0 + (core.tick + 1) * step
                n = 0
                while due <= now_loop + 1e-4 and n < 5:
                    if v.failed is None:
                        v.guarded(core.step)
                    else:
                        core.tick += 1  # a silenced vehicle's clock still runs
                    n += 1
                    due += step
                if n == 5 and due <= now_loop:  # far behind (suspended?): resynchronise
                    core.tick = int((now_loop - t0) / step)
                v.guarded(core.poll, now)
                v.flush()

    async def _lockstep_timers(self) -> None:
        while True:
            await asyncio.sleep(LOCKSTEP_TIMER_S)
            now = self.clock.now()
            for v in self.vehicles:
                v.poll(now)
