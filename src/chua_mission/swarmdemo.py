"""The agents of a distributed demo flight on this machine: one per emulated vehicle, as
asyncio tasks in this process or as ``chua-mission agent`` processes, over a
:class:`~chua_mission.flight.swarm.hub.SwarmHub` on 127.0.0.1 (the fleet's ``[swarm] router``),
a mesh of loopback ports, a mesh of "hosts" (each participant on its own loopback address,
127.0.0.10 the ground station and 127.0.0.11.. the agents, all on one port number, as on
separate computers), loopback's broadcast address 127.255.255.255, a multicast group on
loopback or a real mavlink-routerd.

Used by :func:`chua_mission.demo.run_demo` (``distributed=``) and the tests; composed above
:mod:`chua_mission.flight` like the demo.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import socket
import sys
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

from chua_mission.fleet import Fleet, SwarmPlan, fleet_toml
from chua_mission.flight.log import FlightLog
from chua_mission.flight.onboard.agent import OnboardAgent
from chua_mission.flight.swarm.hub import SwarmHub

AGENT_EXIT_S = 30.0  # s for the agents to end after the ground station's flight


def free_ports(n: int) -> list[tuple[str, int]]:
    """``n`` UDP ports on 127.0.0.1 that are free now (bound by the OS, then released)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[:2] for s in socks]
    finally:
        for s in socks:
            s.close()


def shared_port(hosts: list[str], tries: int = 20) -> int:
    """A UDP port number free on every address of ``hosts`` now (chosen by the OS on the
    first, then tried on the others)."""
    for _ in range(tries):
        socks = []
        try:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            socks.append(s)
            s.bind((hosts[0], 0))
            port = s.getsockname()[1]
            for h in hosts[1:]:
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind((h, port))
            return port
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise OSError(f"no UDP port free on all of {hosts[0]} .. {hosts[-1]} in {tries} tries")


def host_address(i: int) -> str:
    """The loopback address of participant ``i`` of a "hosts" network (0: the station)."""
    return f"127.0.0.{10 + i}"


MULTICAST_GROUP = "239.77.0.1"
ROUTER_VAR = "CHUA_MAVLINK_ROUTER"  # network "mavlink-router": the mavlink-routerd to run


def mavlink_router_conf(endpoints: list[tuple[str, tuple[str, int]]]) -> str:
    """mavlink-routerd's configuration for the swarm network: one UDP server endpoint per
    participant (a server endpoint answers only its last sender; docs/agents.md), no TCP
    server, no statistics."""
    lines = ["[General]", "TcpServerPort = 0", "ReportStats = false", ""]
    for name, (host, port) in endpoints:
        lines += [f"[UdpEndpoint {name}]", "Mode = Server", f"Address = {host}",
                  f"Port = {port}", ""]
    return "\n".join(lines)


class SwarmDemo:
    def __init__(self) -> None:
        self.hub: SwarmHub | None = None
        self.router: asyncio.subprocess.Process | None = None  # mavlink-routerd
        self.fleet: Fleet | None = None
        self.tasks: dict[str, asyncio.Task] = {}
        self.procs: dict[str, asyncio.subprocess.Process] = {}
        self.logs: dict[str, Path] = {}
        self.results: dict[str, Any] = {}
        self._keydir: tempfile.TemporaryDirectory | None = None

    @classmethod
    async def start(cls, how: str, mission: Any, mission_path: Any, fleet: Fleet, world: Any,
                    settings: Any, key: bytes, trial: int, xi0: Any, lockstep: bool,
                    log_root: Path, network: str = "hub",
                    clock_skew: dict[str, float] | None = None, impair: Any = None
                    ) -> SwarmDemo:
        """``clock_skew``: agent id -> seconds its clock reads off (``agent --clock-skew``);
        ``impair``: the agents' links (``agent --impair``, through the fleet file)."""
        if how not in ("tasks", "processes"):
            raise ValueError(f"distributed = {how!r}: must be 'tasks' or 'processes'")
        if network not in ("hub", "mesh", "hosts", "broadcast", "multicast", "mavlink-router"):
            raise ValueError(f"network = {network!r}: must be 'hub', 'mesh', 'hosts', "
                             "'broadcast', 'multicast' or 'mavlink-router'")
        skew = dict(clock_skew or {})
        d = cls()
        await d._network(network, fleet, log_root)
        try:
            log_root.mkdir(parents=True, exist_ok=True)
            for a in d.fleet.agents:
                d.logs[a.agent_id] = log_root / a.agent_id
            if how == "tasks":
                for a in d.fleet.agents:
                    agent = OnboardAgent(mission, d.fleet, world, settings,
                                         FlightLog(d.logs[a.agent_id], mission_path),
                                         a.agent_id, key=key, xi0=xi0, lockstep=lockstep,
                                         start_timeout_s=60.0,
                                         clock_skew_s=skew.get(a.agent_id, 0.0),
                                         impair=impair)
                    d.tasks[a.agent_id] = asyncio.create_task(agent.run())
                return d
            if mission_path is None:
                raise ValueError("distributed = 'processes' needs the mission file's path")
            await d._start_processes(mission_path, settings, key, trial, lockstep, log_root,
                                     network, skew, impair)
            return d
        except BaseException:
            await d._stop_router()  # nothing else would end it
            raise

    async def _network(self, network: str, fleet: Fleet, log_root: Path) -> None:
        """The swarm network of ``network`` on 127.0.0.1: ``self.fleet`` with its
        ``[swarm]`` plan and agents' addresses (and the hub or router it needs)."""
        if network == "hub":
            self.hub = await SwarmHub.start()
            self.fleet = replace(fleet, swarm=SwarmPlan(router=self.hub.address,
                                                        interface="127.0.0.1"))
        elif network == "broadcast":  # loopback's broadcast address, one shared port
            (_, port), = free_ports(1)
            self.fleet = replace(fleet, swarm=SwarmPlan(broadcast=("127.255.255.255", port)))
        elif network == "multicast":  # an administratively scoped group on the loopback
            (_, port), = free_ports(1)  # interface (it needs lo's MULTICAST flag)
            self.fleet = replace(fleet, swarm=SwarmPlan(multicast=(MULTICAST_GROUP, port),
                                                        interface="127.0.0.1"))
        elif network == "mavlink-router":  # a real mavlink-routerd between everyone
            await self._start_router(fleet, log_root)
        elif network == "hosts":  # a mesh, one loopback address per participant, one port
            hosts = [host_address(i) for i in range(len(fleet.agents) + 1)]
            port = shared_port(hosts)
            self.fleet = replace(fleet, swarm=SwarmPlan(gcs=(hosts[0], port)), agents=tuple(
                replace(a, swarm=(h, port)) for a, h in zip(fleet.agents, hosts[1:],
                                                             strict=True)))
        else:  # a mesh on free loopback ports (chosen by the OS, then released)
            ports = free_ports(len(fleet.agents) + 1)
            self.fleet = replace(fleet, swarm=SwarmPlan(gcs=ports[0]), agents=tuple(
                replace(a, swarm=p) for a, p in zip(fleet.agents, ports[1:], strict=True)))

    async def _start_router(self, fleet: Fleet, log_root: Path) -> None:
        """A real mavlink-routerd (named by CHUA_MAVLINK_ROUTER) with one UDP server endpoint
        per participant."""
        exe = os.environ.get(ROUTER_VAR)
        if not exe:
            raise ValueError(f"network = 'mavlink-router' needs {ROUTER_VAR} naming a "
                             "mavlink-routerd executable")
        ports = free_ports(len(fleet.agents) + 1)
        names = ["gcs"] + [a.agent_id for a in fleet.agents]
        log_root.mkdir(parents=True, exist_ok=True)
        conf = log_root / "mavlink-router.conf"
        conf.write_text(mavlink_router_conf(list(zip(names, ports, strict=True))))
        out = (log_root / "mavlink-router.txt").open("wb")
        self.router = await asyncio.create_subprocess_exec(
            exe, "-c", str(conf), stdout=out, stderr=asyncio.subprocess.STDOUT)
        out.close()
        self.fleet = replace(fleet, swarm=SwarmPlan(gcs_router=ports[0],
                                                    interface="127.0.0.1"),
                             agents=tuple(replace(a, router=p) for a, p in
                                          zip(fleet.agents, ports[1:], strict=True)))

    async def _start_processes(self, mission_path: Any, settings: Any, key: bytes, trial: int,
                               lockstep: bool, log_root: Path, network: str,
                               skew: dict[str, float], impair: Any) -> None:
        """One ``chua-mission agent`` process per vehicle, reading the fleet file and the key
        (a file only this user can read) written for them."""
        fleet_path = log_root / "fleet.toml"
        fleet_path.write_text(fleet_toml(replace(self.fleet, impair=impair),
                                         "the distributed demo's fleet: agents "
                                         f"exchange on 127.0.0.1 ({network})"))
        self._keydir = tempfile.TemporaryDirectory(prefix="chua-key-")
        key_path = Path(self._keydir.name) / "mission.key"
        fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as fh:
            fh.write(key.hex())
        for a in self.fleet.agents:
            argv = [sys.executable, "-m", "chua_mission", "agent", str(mission_path),
                    "--fleet", str(fleet_path), "--agent", a.agent_id, "--key-file",
                    str(key_path), "--rate", repr(settings.rate_hz), "--seed", str(trial),
                    "--start-timeout", "60", "--log-dir", str(self.logs[a.agent_id])]
            if lockstep:
                argv.append("--lockstep")
            if skew.get(a.agent_id):
                argv += ["--clock-skew", repr(skew[a.agent_id])]
            self.logs[a.agent_id].mkdir(parents=True, exist_ok=True)
            out = (self.logs[a.agent_id] / "console.txt").open("wb")  # never a pipe nobody reads
            self.procs[a.agent_id] = await asyncio.create_subprocess_exec(
                *argv, stdout=out, stderr=asyncio.subprocess.STDOUT)
            out.close()

    async def _stop_router(self) -> None:
        if self.router is not None and self.router.returncode is None:
            self.router.terminate()
            try:
                await asyncio.wait_for(self.router.wait(), 5.0)
            except TimeoutError:
                self.router.kill()
                await self.router.wait()

    async def finish(self) -> None:
        """Wait for every agent to end (kill what is left after AGENT_EXIT_S); collect each
        agent's summary.json and exit code."""
        for aid, task in self.tasks.items():
            try:
                await asyncio.wait_for(task, AGENT_EXIT_S)
            except BaseException as exc:  # noqa: BLE001 - reported in the results
                task.cancel()
                self.results[aid] = {"error": f"{type(exc).__name__}: {exc}"}
        for aid, proc in self.procs.items():
            try:
                await asyncio.wait_for(proc.wait(), AGENT_EXIT_S)
            except TimeoutError:
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()
                await proc.wait()
            console = self.logs[aid] / "console.txt"
            self.results[aid] = {"exit_code": proc.returncode, "console": console.read_text(
                errors="replace")[-2000:] if console.exists() else ""}
        for aid, path in self.logs.items():
            with contextlib.suppress(OSError, ValueError):
                summ = json.loads((path / "summary.json").read_text())
                self.results.setdefault(aid, {}).update(summ)
        if self.hub is not None:
            self.hub.close()
        await self._stop_router()
        if self._keydir is not None:
            self._keydir.cleanup()
