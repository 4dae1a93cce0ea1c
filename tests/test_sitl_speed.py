"""`sitl start`'s choice of speed (sitl_speed.choose_speed): a function from the measured
figures (the instances' CPU and clock factor in real time, the cores, the agents) to the
speed the machine holds; real time whenever it fits."""

from __future__ import annotations

import pytest

from chua_mission import sitl_speed
from chua_mission.sitl_speed import Load, choose_speed, cpu_seconds

CPU_BUDGET, FLIGHT_CPU = sitl_speed.CPU_BUDGET, sitl_speed.FLIGHT_CPU
RUNNER_CPU, SPEED_MIN = sitl_speed.RUNNER_CPU, sitl_speed.SPEED_MIN


AP = FLIGHT_CPU["ardupilot"]


def load(n: int, per_instance: float, factor: float = 1.0, kind: str = "ardupilot") -> Load:
    return Load(instances=n, cpu={kind: n * per_instance}, factor=factor, window_s=4.0)


def test_small_fleets_and_fleets_that_fit_stay_in_real_time():
    assert choose_speed(load(3, 0.05), cores=2, agents=3) == 1.0
    assert choose_speed(load(10, 0.05), cores=2, agents=10) == 1.0
    # exactly at the budget: still real time
    per = (CPU_BUDGET * 2 - RUNNER_CPU * 10) / AP / 10
    assert choose_speed(load(10, per), cores=2, agents=10) == 1.0


def test_a_fleet_beyond_the_cores_runs_slower_in_proportion():
    # 30 instances at 5 % of a core each on the ground, 2 cores
    demand = AP * 30 * 0.05 + RUNNER_CPU * 30
    s = choose_speed(load(30, 0.05), cores=2, agents=30)
    assert s < 1.0 and s <= CPU_BUDGET * 2 / demand < s + 0.05
    assert round(s / 0.05, 9) == int(round(s / 0.05))  # a multiple of the step
    # a fleet twice as heavy: (about) half the speed
    assert choose_speed(load(30, 0.10), cores=2, agents=30) < s
    half = choose_speed(load(30, 0.10), cores=2, agents=30, runner=0.0)
    assert half == pytest.approx(choose_speed(load(30, 0.05), cores=2, agents=30,
                                              runner=0.0) / 2, abs=0.05)


def test_a_starved_fleet_is_judged_by_its_lagging_clocks_not_by_the_cpu_it_got():
    # saturated: 30 instances got the 2 cores, but their clocks ran at 0.6 of real time
    starved = choose_speed(load(30, 1.9 / 30, factor=0.6), cores=2, agents=30)
    as_if_held = choose_speed(load(30, 1.9 / 30), cores=2, agents=30)
    assert starved < as_if_held < 1.0


def test_flying_arducopters_cost_more_than_waiting_px4_sih_the_same():
    # the same CPU measured on the ground: the ArduCopter fleet will take more in flight
    assert FLIGHT_CPU["ardupilot"] > FLIGHT_CPU["px4"] == 1.0
    assert choose_speed(load(10, 0.12, kind="ardupilot"), cores=2, agents=10) < \
        choose_speed(load(10, 0.12, kind="px4"), cores=2, agents=10)
    mixed = Load(20, {"px4": 1.2, "ardupilot": 0.4}, 1.0, 4.0)
    demand = 1.2 + AP * 0.4 + RUNNER_CPU * 20
    assert choose_speed(mixed, cores=2, agents=20) <= CPU_BUDGET * 2 / demand


def test_the_runner_alone_can_set_the_speed_and_the_speed_has_a_floor():
    # instances that cost nothing: the runner's one core limits 100 agents
    s = choose_speed(load(100, 0.0), cores=64, agents=100, runner=0.02, runner_core=0.7)
    assert s == pytest.approx(0.35)
    assert choose_speed(load(1000, 1.0), cores=1, agents=1000) == SPEED_MIN


def test_cpu_seconds_sums_the_sessions_processes(tmp_path):
    import os

    tick = os.sysconf("SC_CLK_TCK")

    def proc(pid: int, session: int, utime: int, stime: int, comm: str = "arducopter") -> None:
        d = tmp_path / str(pid)
        d.mkdir()
        # fields: pid (comm) state ppid pgrp session tty tpgid flags minflt cminflt majflt
        # cmajflt utime stime ...
        (d / "stat").write_text(f"{pid} ({comm}) S 1 {session} {session} 0 -1 0 0 0 0 0 "
                                f"{utime} {stime} 0 0 20 0 1 0 0\n")

    proc(100, 100, 5 * tick, 1 * tick, comm="python3")  # the waiter, session leader
    proc(101, 100, 10 * tick, 2 * tick, comm="a (b) c")  # its instance: a comm with ') '
    proc(200, 200, 7 * tick, 0)  # another instance
    proc(300, 300, 99 * tick, 0)  # not ours
    (tmp_path / "self").mkdir()  # not a PID
    assert cpu_seconds({100}, proc=tmp_path) == pytest.approx(18.0)
    assert cpu_seconds({100, 200}, proc=tmp_path) == pytest.approx(25.0)


@pytest.mark.slow
async def test_measure_reads_the_clocks_of_emulated_vehicles_over_udp():
    import os
    from dataclasses import dataclass

    from chua_mission.emulator.config import VehicleConfig
    from chua_mission.emulator.fleet import Fleet as EmulatedFleet
    from chua_mission.profiles import builtin_profile_path, load_profile
    from chua_mission.sitl_speed import measure

    @dataclass
    class Inst:  # what measure reads of a sitl.Instance
        kind: str
        index: int
        system_id: int
        pid: int
        connection: str
        connection_port: int | None = None

    ap = load_profile(builtin_profile_path("ardupilot-copter"))
    configs = [VehicleConfig(system_id=k, profile=ap, start_mode="landed") for k in (1, 2)]
    async with EmulatedFleet(configs, clock="realtime", speed=0.5) as emu:
        insts = [Inst("px4", k, k + 1, os.getsid(0), c)  # px4: no SIM_SPEEDUP to set
                 for k, c in enumerate(emu.connection_strings)]
        got = await measure(insts, window_s=1.5)
    assert got.instances == 2 and got.window_s >= 1.5
    # 0.5 on a quiet machine; a starved emulator's clock falls behind its speed, never ahead
    assert 0.3 <= got.factor <= 0.6, got
    assert got.cpu["px4"] > 0.0  # this process's session: the emulator runs in it



def test_a_fleet_that_cannot_wait_in_real_time_is_measured_slower_small_ones_in_real_time():
    measuring_speed, ground = sitl_speed.measuring_speed, sitl_speed.GROUND_CPU
    assert measuring_speed(["ardupilot"] * 30, cores=2) == 1.0  # 1.2 cores on the ground
    assert measuring_speed(["px4"] * 10, cores=2) == 1.0
    px4 = measuring_speed(["px4"] * 30, cores=2)  # 3.9 cores in real time
    waiting = 30 * ground["px4"]
    assert px4 < 1.0 and px4 * waiting <= CPU_BUDGET * 2 < (px4 + 0.05) * waiting
    mixed = measuring_speed(["px4", "ardupilot"] * 15, cores=2)
    assert px4 < mixed < 1.0
    assert measuring_speed(["px4"] * 30, cores=4) > px4
