"""Flights on the vehicles' clock: the clock itself, the fleet file's speed, and emulated fleets
slower and faster than real time flown as the lockstep flight of the same mission."""

from __future__ import annotations

import json
import re
import subprocess
import time
from dataclasses import replace
from types import SimpleNamespace

import pytest

from chua_mission.demo import run_demo
from chua_mission.errors import ConfigError
from chua_mission.fleet import load_fleet
from chua_mission.flight.ground.state import FlightRefused
from chua_mission.flight.settings import load_flight_settings
from chua_mission.flight.vehicle import clock as fclock
from chua_mission.flight.vehicle.clock import VehicleClock, WallClock, make_flight_clock
from chua_mission.mission import load_mission

from ..test_cli_flight import CLI, SMALL, fleet_file, start_emulator

# ---------------------------------------------------------------------------------------------
# the clock


class FakeLink:
    def __init__(self, ms: int) -> None:
        self.telemetry = SimpleNamespace(local=SimpleNamespace(time_boot_ms=ms),
                                         local_at=time.monotonic())

    def report(self, ms: int) -> None:
        self.telemetry.local.time_boot_ms = ms
        self.telemetry.local_at = time.monotonic()


def clock_on(boot_ms: dict[str, int]) -> tuple[VehicleClock, dict[str, FakeLink]]:
    links = {a: FakeLink(ms) for a, ms in boot_ms.items()}
    c = VehicleClock()
    c.bind(links, lambda: links.keys())
    c.start()
    return c, links


def test_the_vehicle_clock_is_the_median_of_each_vehicles_time_since_its_start():
    # vehicles booted at different times: each one's offset is taken at the start
    c, links = clock_on({"A": 1000, "B": 50_000, "C": 7})
    assert c.now() == 0.0
    for a, ms in (("A", 1500), ("B", 50_400), ("C", 607)):
        links[a].report(ms)
    assert c.now() == pytest.approx(0.5)  # elapsed 0.5, 0.4, 0.6: the median
    # C stalls, A and B go on: the clock goes on with them
    for k in range(1, 4):
        links["A"].report(1500 + 200 * k)
        links["B"].report(50_400 + 200 * k)
    assert c.now() == pytest.approx(1.0)  # the high median of (1.1, 1.0, 0.6)
    links["A"].report(2500)
    links["B"].report(51_300)
    assert c.now() == pytest.approx(1.3)
    assert c.stale("A", 0.5) is None
    assert "telemetry stale (0.70 s vehicle time)" in c.stale("C", 0.5)
    links["B"].report(10)  # B rebooted: its elapsed time is negative, the clock does not jump
    assert c.now() == pytest.approx(1.3)


def test_the_vehicle_clock_never_runs_backwards_and_restarts_where_it_was():
    c, links = clock_on({"A": 0, "B": 0})
    links["A"].report(3000)
    links["B"].report(3000)
    assert c.now() == pytest.approx(3.0)
    links["A"].report(100)  # both rebooted
    links["B"].report(100)
    assert c.now() == pytest.approx(3.0)
    c.start()  # the transit's start: new offsets, the reading carries on from 3 s
    links["A"].report(600)
    links["B"].report(600)
    assert c.now() == pytest.approx(3.5)


def test_waits_convert_to_wall_time_through_the_measured_factor_and_are_bounded():
    c, links = clock_on({"A": 0, "B": 0, "C": 0})
    assert c.wall(0.03) == pytest.approx(0.03)  # nothing measured yet: the fleet's speed 1
    c.calibrate(0.3)  # what the connect phase measured
    assert c.wall(0.03) == pytest.approx(0.1)
    # a window of readings: 0.6 s of vehicle time in 2 s of wall time
    c._factor.reset(100.0, 0.0)
    c._factor.add(102.0, 0.6)
    assert c.factor_now() == pytest.approx(0.3)
    assert c.realtime_factor() == pytest.approx(0.3)
    c._factor.add(104.0, 0.6)  # the vehicles stood still for 2 s: no wait beyond the watchdog
    assert c.wall(1.0) == fclock.WATCHDOG_S


def test_a_vehicle_silent_for_the_wall_watchdog_is_stale_whatever_the_clock_says():
    c, links = clock_on({"A": 0, "B": 0})
    links["A"].telemetry.local_at -= fclock.STATION_WATCHDOG_S + 1
    assert "nothing for" in c.stale("A", 0.5) and c.stale("B", 0.5) is None


def test_the_wall_clock_refuses_vehicles_at_another_speed_and_is_unchanged_otherwise():
    w = make_flight_clock("wall")
    assert type(w) is WallClock and w.wall(0.02) == 0.02
    assert w.refusal(1.0) is None and w.refusal(0.8) is None
    why = w.refusal(0.3)
    assert "0.30 s per wall second" in why and "--clock vehicle" in why
    assert w.refusal(2.5) is not None
    assert make_flight_clock("vehicle").refusal(0.3) is None
    with pytest.raises(ValueError, match="must be one of wall, vehicle"):
        make_flight_clock("sundial")


def _connect_check(clock, links: dict[str, FakeLink], clocks: dict) -> None:
    from chua_mission.flight.ground.phases.connect import _check_clocks

    f = SimpleNamespace(clock=clock, links=links, who=str, event=lambda *a, **k: None)
    _check_clocks(f, clocks)


def test_the_connect_check_times_the_clock_between_sample_arrivals_not_up_to_now():
    # a loaded machine: the newest sample (500 ms on) arrived 0.5 s after the first and was
    # read 0.4 s before the check; up to now the clock would read 0.56 and be refused
    t0 = time.monotonic() - 0.9
    link = FakeLink(1500)
    link.telemetry.local_at = t0 + 0.5
    wall = WallClock()
    _connect_check(wall, {"L1": link}, {"L1": (t0, 1000)})
    assert wall.calibrated == pytest.approx(1.0, abs=0.01)
    link.telemetry.local.time_boot_ms = 1250  # a clock at half speed is still refused
    with pytest.raises(FlightRefused, match="runs at 0.50 s per wall second"):
        _connect_check(WallClock(), {"L1": link}, {"L1": (t0, 1000)})


async def _measure(rate: float, late: bool) -> tuple[WallClock, list[str], float]:
    """measure_clocks on one vehicle whose clock runs at ``rate``; ``late``: the station read
    its socket late for the short window (its newest sample there is 0.35 s old on arrival)."""
    import asyncio

    from chua_mission.flight.ground.phases.connect import measure_clocks

    t0 = time.monotonic()
    link, said, wall = FakeLink(1000), [], WallClock()
    link.telemetry.local_at = t0

    async def vehicle() -> None:
        while True:
            await asyncio.sleep(0.02)
            age = time.monotonic() - t0
            if late and age < 0.55:
                link.report(1000 + int(1000 * rate * max(0.0, age - 0.35)))
            else:
                link.report(1000 + int(1000 * rate * age))

    task = asyncio.ensure_future(vehicle())
    f = SimpleNamespace(clock=wall, links={"L1": link}, who=str, say=said.append,
                        event=lambda *a, **k: None)
    try:
        await measure_clocks(f, {"L1": (t0, 1000)})
    finally:
        task.cancel()
    return wall, said, time.monotonic() - t0


async def test_a_clock_read_late_once_is_measured_again_and_a_slowed_simulator_still_refused():
    # a station that read its socket late measures 0.3 over the short window: measured again
    # over the long one, the clock is real time and the flight goes on
    wall, said, took = await _measure(1.0, late=True)
    assert said and "measuring it again over 2 s" in said[0]
    assert wall.calibrated == pytest.approx(1.0, abs=0.05) and took >= 2.0
    # in time: no second measurement, half a second
    wall, said, took = await _measure(1.0, late=False)
    assert not said and wall.calibrated == pytest.approx(1.0, abs=0.05) and took < 1.0
    # a simulator at half speed is slow over both windows: refused after the second
    with pytest.raises(FlightRefused, match=r"runs at 0\.5\d s per wall second"):
        await _measure(0.5, late=False)


def test_the_connect_check_takes_each_vehicles_clock_offset_while_every_sample_is_fresh():
    links = {"P": FakeLink(49_800), "A": FakeLink(49_300)}
    c = VehicleClock(0.3)
    c.bind(links, lambda: links.keys())
    t0 = time.monotonic() - 0.9
    _connect_check(c, links, {"P": (t0, 49_530), "A": (t0, 49_030)})  # 0.3 s per wall s
    # then the runner's loop stood still (a long pre-flight check): the first samples read
    # after it are P's oldest buffered one and A's newest
    links["P"].report(49_860)
    links["A"].report(63_270)
    c.now()
    # P's newest arrive: both advanced 14 s since connect, neither is stale (offsets taken
    # at this first read instead would put A 13.9 s behind P)
    links["P"].report(63_800)
    links["A"].report(63_300)
    assert c.now() == pytest.approx(14.0)
    assert c.stale("P", 0.5) is None and c.stale("A", 0.5) is None


def test_the_connect_check_calls_a_clock_that_sends_nothing_new_stuck():
    t0 = time.monotonic() - 0.9
    link = FakeLink(1000)  # no sample since the first: a lockstep emulator
    link.telemetry.local_at = t0
    with pytest.raises(FlightRefused, match="not advancing with the wall clock"):
        _connect_check(WallClock(), {"L1": link}, {"L1": (t0, 1000)})


# ---------------------------------------------------------------------------------------------
# the fleet file


FLEET_HEAD = '[fleet]\nname = "one"\n'
FLEET_AGENT = ('[[agent]]\nrole = "generating-leader"\ncluster = 1\nsystem_id = 1\n'
               'connection = "udpout:127.0.0.1:1"\nprofile = "emulated-ideal"\n')


@pytest.mark.parametrize("fields, speed, clock", [
    ("", 1.0, "wall"), ("speed = 0.5\n", 0.5, "vehicle"), ("speed = 2\n", 2.0, "vehicle"),
    ('clock = "vehicle"\n', 1.0, "vehicle")])
def test_a_fleet_at_another_speed_flies_on_the_vehicle_clock(tmp_path, fields, speed, clock):
    p = tmp_path / "f.toml"
    p.write_text(FLEET_HEAD + fields + FLEET_AGENT)
    f = load_fleet(p)
    assert (f.speed, f.clock) == (speed, clock)
    from chua_mission.emulator.fleet_file import read_fleet_file
    from chua_mission.fleet import fleet_toml

    assert read_fleet_file(p).speed == speed  # `emulate --fleet` runs at the same speed
    again = tmp_path / "again.toml"
    again.write_text(fleet_toml(f))
    assert (load_fleet(again).speed, load_fleet(again).clock) == (speed, clock)


@pytest.mark.parametrize("fields, message", [
    ("speed = 0\n", "fleet.speed = 0: must be >= 0.01"),
    ("speed = 1000\n", "fleet.speed = 1000: must be <= 100"),
    ('speed = "slow"\n', "fleet.speed = 'slow': must be a number"),
    ('clock = "sundial"\n', "fleet.clock = 'sundial': must be one of wall, vehicle"),
    ('speed = 0.5\nclock = "wall"\n', "fleet.clock = 'wall': the fleet runs at speed 0.5")])
def test_bad_fleet_clock_fields_are_named(tmp_path, fields, message):
    p = tmp_path / "f.toml"
    p.write_text(FLEET_HEAD + fields + FLEET_AGENT)
    with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
        load_fleet(p)


# ---------------------------------------------------------------------------------------------
# emulated fleets slower and faster than real time, flown on their clock


def small():
    return load_mission(SMALL)


async def lockstep_and(tmp_path, speed: float, rate_hz: float):
    settings = replace(load_flight_settings(small()), rate_hz=rate_hz)
    common = dict(trial=2, ideal=False, horizon=False, settings=settings)
    ref = await run_demo(small(), log_dir=tmp_path / "lockstep", **common)
    res = await run_demo(small(), log_dir=tmp_path / f"x{speed:g}", lockstep=False,
                         speed=speed, **common)
    return ref.flight, res.flight


def same_transit(flight: dict, ref: dict, period: float) -> None:
    """The transit metrics of a flight on the vehicles' clock against the lockstep flight.

    T_A and T_g: within one control period (the mission time is the vehicles' and every
    period a whole one; a period whose telemetry is late moves a crossing by at most one).
    The followers' peak error: within 30 % + 5 mm (a late period in real time widens it a
    little; measured 0.7 % at 0.3x and 0 at 2x on this 2-core machine under load 14-30)."""
    assert flight["complete"], flight["degraded"]
    m, r = flight["metrics"], ref["metrics"]
    assert abs(m["T_A"] - r["T_A"]) <= period + 1e-9, (m["T_A"], r["T_A"])
    assert abs(m["T_g"] - r["T_g"]) <= period + 1e-9, (m["T_g"], r["T_g"])
    assert abs(m["follower_peak"] - r["follower_peak"]) <= 0.3 * r["follower_peak"] + 0.005
    assert abs(m["all_inside"] - r["all_inside"]) <= 0.25


@pytest.mark.slow
async def test_an_emulator_at_a_third_of_real_time_flies_the_lockstep_metrics(tmp_path):
    ref, f = await lockstep_and(tmp_path, 0.3, 50.0)
    same_transit(f, ref, 0.02)
    assert f["clock"] == "vehicle" and f["speed"] == 0.3
    assert f["realtime_factor"] == pytest.approx(0.3, rel=0.1)
    # the periods are the mission's in vehicle time (at 0.3x, 67 ms of wall time each)
    assert f["period_ms"]["p50"] == pytest.approx(20.0, abs=1.0)
    assert f["counters"]["reference_catch_up"] <= 5
    ev = [json.loads(x) for x in (tmp_path / "x0.3" / "events.jsonl").read_text().splitlines()]
    clock = [e for e in ev if e["event"] == "vehicle-clock"]
    assert clock and clock[0]["clock"] == "vehicle"
    assert clock[0]["realtime_factor"] == pytest.approx(0.3, rel=0.2)


@pytest.mark.slow
async def test_an_emulator_at_twice_real_time_flies_the_lockstep_metrics(tmp_path):
    # 25 Hz of vehicle time is 50 Hz of wall time: the wall-clock load of every real-time
    # test, so the test measures the clock and not the machine's spare CPU
    ref, f = await lockstep_and(tmp_path, 2.0, 25.0)
    same_transit(f, ref, 0.04)
    assert f["clock"] == "vehicle" and f["realtime_factor"] == pytest.approx(2.0, rel=0.1)
    assert f["period_ms"]["p50"] == pytest.approx(40.0, abs=2.0)


async def test_a_wall_clock_flight_of_a_slowed_emulator_is_refused_at_connect(tmp_path):
    # refused, not degraded: on the wall clock the mission, its periods and every timeout
    # would run 3.3 times as fast as the vehicles (the laws' gains, the schedule and the
    # arrival windows would all be wrong), and nothing has taken off yet
    with pytest.raises(FlightRefused, match=r"runs at 0\.\d\d s per wall second .*--clock "
                       "vehicle"):
        await run_demo(small(), trial=2, log_dir=tmp_path / "log", lockstep=False,
                       speed=0.3, clock="wall", ideal=False)
    ev = [json.loads(x) for x in (tmp_path / "log" / "events.jsonl").read_text().splitlines()]
    # measured twice (the short window, then the long one that confirms it), nothing flown
    assert [e["event"] for e in ev if e["event"] in ("vehicle-clock", "takeoff",
                                                     "transit")] == ["vehicle-clock"] * 2


# ---------------------------------------------------------------------------------------------
# as a user runs it: `chua-mission emulate --speed` and `chua-mission fly`


@pytest.mark.slow
def test_fly_takes_the_fleet_files_speed_and_says_which_clock_flew(tmp_path):
    proc, conns = start_emulator("--count", "6", "--profile", "vehicles/emulated-ideal.toml",
                                 "--speed", "2")
    try:
        fleet = fleet_file(tmp_path / "fleet.toml", conns, "emulated-ideal")
        wall = tmp_path / "wall.toml"
        wall.write_text(fleet.read_text())
        fleet.write_text(fleet.read_text().replace('name = "six"', 'name = "six"\nspeed = 2.0'))
        refused = subprocess.run(CLI + ["fly", str(SMALL), "--fleet", str(wall), "--start",
                                        "perturbed", "--bearing", "0", "--log-dir",
                                        str(tmp_path / "a")],
                                 capture_output=True, text=True, timeout=120)
        out = subprocess.run(CLI + ["fly", str(SMALL), "--fleet", str(fleet), "--start",
                                    "perturbed", "--bearing", "0", "--rate", "25",
                                    "--log-dir", str(tmp_path / "b")],
                             capture_output=True, text=True, timeout=180)
    finally:
        proc.terminate()
        proc.wait(10)
    assert refused.returncode == 1, refused.stdout + refused.stderr
    # the factor measured at connect: 2.00 on a quiet machine, less where the emulator's
    # process is starved (1.93 in one CI run), always outside the wall clock's 0.6..1.5
    measured = re.search(r"runs at (\d+\.\d\d) s per wall second", refused.stdout)
    assert measured and float(measured.group(1)) > 1.5, refused.stdout
    assert "--clock vehicle" in refused.stdout
    assert out.returncode == 0, out.stdout + out.stderr
    assert "on the vehicles' clock" in out.stdout
    s = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert s["complete"] and s["clock"] == "vehicle" and s["speed"] == 2.0
    assert f"clock: vehicle, {s['realtime_factor']:.3f} vehicle s per wall s (fleet speed 2)" \
        in out.stdout
    assert s["realtime_factor"] == pytest.approx(2.0, rel=0.15)


def test_fly_and_emulate_reject_clock_options_that_cannot_fly(tmp_path, capsys):
    from chua_mission.cli import main

    fleet = fleet_file(tmp_path / "f.toml", {k: f"udpout:127.0.0.1:{k}" for k in range(1, 7)},
                       "emulated-ideal")
    fleet.write_text(fleet.read_text().replace('name = "six"', 'name = "six"\nspeed = 0.5'))
    for extra, message in ((["--clock", "wall"], "--clock = 'wall': the fleet runs at speed "
                            "0.5"),
                           (["--lockstep"], "--lockstep already flies on the vehicles' time"),
                           (["--distributed", "--key", "ab" * 32],
                            "the agents of a distributed flight run on the wall clock")):
        assert main(["fly", str(SMALL), "--fleet", str(fleet), "--bearing", "0",
                     "--log-dir", str(tmp_path / "l"), *extra]) == 2
        assert message in capsys.readouterr().err
    assert main(["emulate", "--speed", "0", "--count", "1"]) == 2
    assert "--speed = 0.0: must be in 0.01..100" in capsys.readouterr().err
    assert main(["emulate", "--speed", "0.5", "--lockstep", "--count", "1"]) == 2
    assert "give --speed or --lockstep" in capsys.readouterr().err
