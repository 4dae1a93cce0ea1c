"""The speed a SITL fleet runs at when ``sitl start`` is not told one: measured, not guessed.

A fleet of simulators and the runner that flies them share the machine's cores. Each
simulator's CPU grows with its speed (it simulates that many seconds per wall second), and so
does the runner's (its control period is in vehicle time, ``fly`` on the vehicles' clock): at
speed S the whole flight takes S times its CPU per vehicle second. So ``sitl start`` starts
the instances in real time, waits until they are ready, measures over a short window the
CPU their processes took (``/proc``) and how far their clocks advanced (time_boot_ms of
LOCAL_POSITION_NED), and picks the highest speed whose demand fits the cores with a share
left for the runner (:func:`choose_speed`, a function of the measured figures). A machine
that falls behind in real time shows it twice: the instances' clocks advance slower than the
wall clock, and their CPU, divided by that factor, is their demand per vehicle second.

Speed 1 when the demand fits: real deployments and small fleets are unchanged.

A fleet that cannot even wait on the ground in real time is measured slower: 30 PX4 SIH in
real time took both cores (load average 223) and 23 of them lost their PARAM_VALUE echoes
before anything was measured. So the measurement runs at :func:`measuring_speed`, the speed
at which the instances waiting on the ground fit the budget by their known cost
(``GROUND_CPU``); what is chosen still comes from what was measured, at whatever speed (CPU
per vehicle second is CPU over the clock factor).
"""

from __future__ import annotations

import asyncio
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

# CPU a flying instance takes per vehicle second, over what it takes ready on the ground (where
# sitl start measures it), by kind: 30 ArduCopter SITL took 3.6-4.0 % of a core per vehicle
# second each on the ground, ready, and 7.3-7.8 % hovering and in the transit; PX4 SIH
# simulates the same whether it flies or not (about 12 % on the ground, 9.6 % flying, 10 of
# them at speed 1)
FLIGHT_CPU = {"ardupilot": 2.0, "px4": 1.0}
# the runner's CPU per agent per vehicle second at 50 Hz (fly on the vehicles' clock: 0.20 of
# a core for 30 agents at speed 0.4, 0.017); it runs in one process, on one core
RUNNER_CPU = 0.02
# cores one instance takes on the ground, ready, per vehicle second (where the measurement
# starts them): PX4 SIH about 13 % of a core (shared/sitl README, two running), ArduCopter
# 3.6-4.0 % (30 running, sitl start's measurement)
GROUND_CPU = {"ardupilot": 0.04, "px4": 0.13}
CPU_BUDGET = 0.75  # share of the cores the fleet and the runner may take (the rest: jitter)
RUNNER_CORE = 0.7  # share of one core the runner may take (a single process)
SPEED_STEP = 0.05  # chosen speeds are multiples of this
SPEED_MIN = 0.1
MEASURE_S = 4.0  # s of wall time the load is measured over


@dataclass(frozen=True)
class Load:
    """What a measurement window saw: ``instances`` simulators took ``cpu[kind]`` cores (CPU s
    per wall s, all of that kind together) while their clocks advanced ``factor`` vehicle s per
    wall s (the median), at the speed they were started at."""

    instances: int
    cpu: dict[str, float]
    factor: float
    window_s: float

    def describe(self) -> str:
        cpu = " + ".join(f"{c:.2f} ({k})" for k, c in sorted(self.cpu.items()))
        return (f"{self.instances} instances took {cpu} cores over {self.window_s:.1f} s while "
                f"their clocks ran {self.factor:.3f} vehicle s per wall s")


def choose_speed(load: Load, cores: int, agents: int, *, flight: dict[str, float] = FLIGHT_CPU,
                 runner: float = RUNNER_CPU, budget: float = CPU_BUDGET,
                 runner_core: float = RUNNER_CORE) -> float:
    """The highest speed (vehicle s per wall s, a multiple of SPEED_STEP, at least SPEED_MIN)
    at which the fleet in flight and a runner of ``agents`` agents fit ``budget`` of
    ``cores`` and the runner ``runner_core`` of its one core; 1 when real time fits.

    Demand per vehicle second: the instances' measured CPU over their measured clock factor
    (a starved fleet's clocks lag: its CPU is what it got, not what it needs), times
    ``flight[kind]`` (flying ArduCopter costs more than waiting on the ground), plus
    ``runner`` per agent."""
    fleet = sum(flight.get(k, 1.0) * c for k, c in load.cpu.items()) / max(load.factor, 0.05)
    runs = runner * agents
    speed = min(budget * cores / (fleet + runs), runner_core / runs if runs else math.inf)
    if speed >= 1.0:
        return 1.0
    return round(max(SPEED_MIN, math.floor(speed / SPEED_STEP + 1e-9) * SPEED_STEP), 6)


def measuring_speed(kinds: list[str], cores: int) -> float:
    """The speed to start a fleet of ``kinds`` (one per instance) at for the measurement: the
    highest at which they wait on the ground within the budget of ``cores`` by
    ``GROUND_CPU`` (:func:`choose_speed` of that load, no runner, no flight); 1 when it fits
    (30 ArduCopter on 2 cores: 1; 30 PX4 SIH: 0.35)."""
    cpu = {k: kinds.count(k) * GROUND_CPU.get(k, max(GROUND_CPU.values())) for k in set(kinds)}
    return choose_speed(Load(len(kinds), cpu, 1.0, 0.0), cores, 0,
                        flight=dict.fromkeys(cpu, 1.0))


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


_TICK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def cpu_seconds(sessions: set[int], proc: Path = Path("/proc")) -> float:
    """User and system CPU seconds so far of every process in ``sessions`` (each instance runs
    in its own session, led by the PID ``sitl start`` recorded)."""
    total = 0
    for entry in os.scandir(proc):
        if not entry.name.isdigit():
            continue
        try:
            stat = Path(entry.path, "stat").read_text()
        except OSError:  # gone meanwhile
            continue
        f = stat[stat.rindex(")") + 2:].split()  # from field 3 (state) on
        if int(f[3]) in sessions:  # field 6: session id
            total += int(f[11]) + int(f[12])  # fields 14, 15: utime, stime
    return total / _TICK


async def measure(instances, window_s: float = MEASURE_S) -> Load:
    """Connect to every instance and measure their CPU and clock factor over ``window_s`` of
    wall time; the links are closed after."""
    from chua_mission.errors import ConfigError
    from chua_mission.flight.vehicle import commands as cmd
    from chua_mission.flight.vehicle.link import VehicleLink
    from chua_mission.mavlink.dialect import mavlink

    links = [VehicleLink(f"{i.kind}-{i.index}", i.connection, i.system_id,
                         local_port=i.connection_port) for i in instances]
    hb = None
    try:
        await asyncio.gather(*[lk.open() for lk in links])
        hb = asyncio.ensure_future(cmd.heartbeats(links))

        async def start(inst, link) -> None:
            link.send(cmd.command_long(inst.system_id, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                                       (mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1e5)))
            await link.wait_for(lambda t: t.local is not None, 10.0, "LOCAL_POSITION_NED")

        res = await asyncio.gather(*[start(i, lk) for i, lk in zip(instances, links, strict=True)],
                                   return_exceptions=True)
        errs = [str(r) for r in res if isinstance(r, BaseException)]
        if errs:
            raise ConfigError("sitl", "speed measurement", "; ".join(errs))
        kinds = sorted({i.kind for i in instances})
        sessions = {k: {i.pid for i in instances if i.kind == k} for k in kinds}
        t0, c0 = time.monotonic(), {k: cpu_seconds(sessions[k]) for k in kinds}
        ms0 = [lk.telemetry.local.time_boot_ms for lk in links]
        await asyncio.sleep(window_s)
        t1, c1 = time.monotonic(), {k: cpu_seconds(sessions[k]) for k in kinds}
        ms1 = [lk.telemetry.local.time_boot_ms for lk in links]
    finally:
        if hb is not None:
            hb.cancel()
        for lk in links:
            lk.close()
    wall = t1 - t0
    factors = sorted((b - a) / 1e3 / wall for a, b in zip(ms0, ms1, strict=True))
    return Load(len(instances), {k: (c1[k] - c0[k]) / wall for k in kinds},
                factors[len(factors) // 2], wall)
