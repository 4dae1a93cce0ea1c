"""The mission runner: fly the paper's swarm on MAVLink vehicles (``chua-mission fly``).

:meth:`Runner.run` is the flight, phase by phase (each phase a module of
:mod:`.phases`, working on the :class:`~.state.Flight`
passed to it):

1. :mod:`~.phases.connect`: one link per vehicle, GCS heartbeats; each vehicle's HEARTBEAT,
   flavour, health, streams and frame in the mission plane;
2. :mod:`~.phases.upload`: the endpoints (p_s, p_goal) to the generating leader's autopilot as
   a two-item mission, read back; leader 1's agent is built on what was read back;
3. :mod:`~.phases.precheck`: ``chua-mission check`` on every profile of the fleet;
4. :mod:`~.phases.takeoff`: arm and climb to the mission altitude (unless airborne);
5. :mod:`~.phases.offboard` and :mod:`~.phases.acquire`: reach the stations (or keep the
   paper's perturbed start) and hand every vehicle to our setpoints (OFFBOARD / GUIDED);
6. :mod:`~.phases.transit`: the laws, one period at a time, with the signed CHUA_RATE on the
   swarm network (:mod:`~chua_mission.flight.ground.rate_network`) and the safety watch
   (:mod:`~chua_mission.flight.ground.safety`); in a distributed flight :mod:`~.phases.distributed`
   instead: the agents (``chua-mission agent``) fly the laws, this process starts the transit
   and watches;
7. :mod:`~.phases.finish`: hold (or land) and the summary.

Everything is logged as it happens (:mod:`chua_mission.flight.log`); on an exception or Ctrl-C
every vehicle is sent hold (then land if asked) and the log is closed readable.
"""

from __future__ import annotations

import asyncio
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from chua_mission.errors import ProtocolError
from chua_mission.flight.ground.phases import (
    acquire,
    connect,
    distributed,
    finish,
    offboard,
    precheck,
    takeoff,
    transit,
    upload,
)
from chua_mission.flight.ground.rate_network import SwarmNetwork
from chua_mission.flight.ground.state import (
    AgentStatus,
    Flight,
    FlightRefused,
    collect_before_control,
)
from chua_mission.flight.phase import Phase


@dataclass
class FlightResult:
    """What :meth:`Runner.run` returns (and what summary.json holds)."""

    summary: dict[str, Any]
    log_dir: str
    ok: bool


class Runner(Flight):
    """Fly ``mission`` with ``fleet``; the arguments are :class:`Flight`'s. The runner is the
    flight's state (every phase reads and writes it) plus :meth:`run`, the sequence."""

    async def run(self, xi0: np.ndarray) -> FlightResult:
        """Fly. ``xi0``: the oscillator's initial state (stored in leader 1's agent)."""
        self.xi0 = np.asarray(xi0, dtype=float)
        err = None
        try:
            await connect.open_links(self)
            await connect.connect(self)
            await upload.upload_endpoints(self)
            precheck.check(self)
            self.net = distributed.Monitor(self) if self.distributed else SwarmNetwork(self)
            await self.net.open()
            collect_before_control()  # not later: no collection pause under offboard
            if self.airborne:
                takeoff.require_airborne(self)
            else:
                await takeoff.takeoff(self)
            if self.settings.start == "acquire":
                await acquire.acquire(self)
            else:
                await offboard.enter_offboard(self, self.hold_setpoints)
            if self.aborted is None:  # not held by the failure policy before the transit
                await (distributed if self.distributed else transit).transit(self)
            await finish.finish(self)
            if self.distributed:  # the agents' last orders out before the network closes
                await self.net.drain()
        except (asyncio.CancelledError, KeyboardInterrupt):
            err = "interrupted"
            self.stopping = True  # cli.interrupt: the interrupt landed, let the hold go out
            await finish.emergency_stop(self)
            raise
        except (FlightRefused, ProtocolError) as exc:
            # refused (a vehicle missing, unhealthy, the mission infeasible) or failed (a
            # vehicle's protocol gave up: an upload, a command): a failed flight, not bad input
            err = str(exc)
            self.event("refused" if isinstance(exc, FlightRefused) else "failed", reason=err)
            if self.phase not in (Phase.CONNECT, Phase.UPLOAD):
                await finish.emergency_stop(self)
            raise
        except BaseException as exc:
            err = f"{type(exc).__name__}: {exc}"
            self.event("crash", error=err)
            await finish.emergency_stop(self)
            raise
        finally:
            try:
                summ = finish.summary(self, complete=err is None, error=err)
                self.log.write_summary(summ)
            finally:  # whatever happens, the log closes readable, with a summary.json
                self.log.close(phase=self.phase)
                if self.net is not None:
                    self.net.close()
                self.close()
        return FlightResult(summ, str(self.log.dir), bool(summ["complete"]))

    # what tests and tools look at
    @property
    def rate_sender(self) -> Any:
        return self.net.sender

    @property
    def _receivers(self) -> dict[str, Any]:
        return self.net.receivers


def new_key() -> bytes:
    """A fresh 32-byte mission signing key (for one flight; never written to the log)."""
    return os.urandom(32)


__all__ = ["Runner", "FlightRefused", "FlightResult", "AgentStatus", "new_key"]
