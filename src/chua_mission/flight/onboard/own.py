"""What one agent process's flight holds beside its agent: the inputs (mission, fleet, world,
settings, log, key), its own vehicle's :class:`~chua_mission.flight.vehicle.connection.
Connection` once connected, the phase and the mission time, and what closes with it."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

import numpy as np

from chua_mission.flight.control.measure import mission_layout
from chua_mission.flight.log import FlightLog
from chua_mission.flight.phase import Phase
from chua_mission.flight.vehicle.connection import Connection


class AgentFlight:
    """One agent's flight (the module). ``impair``: the links' impairment
    (mavlink.impair.ImpairSpec): in real time also on the own vehicle link."""

    def __init__(self, mission: Any, fleet: Any, world: Any, settings: Any, log: FlightLog, *,
                 key: bytes, lockstep: bool, print_fn: Callable[[str], None] | None,
                 keep_streams: bool, impair: Any) -> None:
        self.mission, self.fleet, self.world, self.settings = mission, fleet, world, settings
        self.log, self.key, self.lockstep, self.keep_streams = log, key, lockstep, keep_streams
        self.impair, self.impair_links = impair, impair is not None and not lockstep
        self.say = print_fn or (lambda s: None)
        self.layout, self.provider, self.spec = mission_layout(mission, fleet)
        self.period = settings.period
        self.conn: Connection | None = None  # the own vehicle, once its link is open
        self.phase = Phase.CONNECT
        self.t = 0.0  # mission time of the current period, s
        self.t0_ms: int | None = None
        self.read_back: tuple[np.ndarray, np.ndarray] | None = None
        self.tasks: list[asyncio.Task] = []  # background tasks closed with the flight
        self.closers: list[Callable[[], None]] = []  # sockets and transports to close

    def event(self, kind: str, **kw: Any) -> None:
        self.log.event(self.t if self.phase is Phase.TRANSIT else None, kind, **kw)

    def ms(self) -> int:
        return int(round(self.t * 1000.0))

    def close(self) -> None:
        for task in self.tasks:
            task.cancel()
        if self.conn is not None:
            self.conn.link.close()
        for closer in self.closers:
            closer()


__all__ = ["AgentFlight"]
