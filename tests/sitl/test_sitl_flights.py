"""Fly real PX4 SIH and ArduCopter SITL fleets end to end through `chua-mission fly`.

Each flight: connect, upload and read back the endpoints, check, arm, take off (or skip it
when already flying), OFFBOARD/GUIDED, acquire, transit, hold. Flights on different fleets
run side by side to keep the wall time down. See conftest.py for the fleets.
"""

from __future__ import annotations

import math
import os
import signal
import time
from pathlib import Path

import pytest

from chua_mission.flight.log import read_trajectory

from .conftest import ROOT, events, fleet_file, fly, summary

pytestmark = pytest.mark.slow
THREE = ROOT / "missions" / "sitl" / "3L-40m.toml"
CLUSTER = ROOT / "missions" / "sitl" / "1L2F-40m.toml"
TUNED = ROOT / "missions" / "sitl" / "1L2F-40m-tuned.toml"
PHASES = ("connected", "endpoints", "check", "offboard", "arrived", "hold")


def _flown(proc, log: Path) -> dict:
    out, _ = proc.communicate(timeout=400)
    s = summary(log)
    s["_out"], s["_rc"] = out, proc.returncode
    return s


def _assert_every_phase(s: dict, log: Path) -> None:
    kinds = [e["event"] for e in events(log)]
    for phase in PHASES:
        assert phase in kinds, f"{phase} missing in {log}: {kinds}\n{s['_out']}"
    assert s["_rc"] == 0 and s["complete"], s["_out"]
    m = s["metrics"]
    assert m["T_g"] is not None and m["all_inside"] is not None
    assert not m["left_after_inside"]


def _side_by_side(mission: Path, fleets, tmp_path: Path):
    """Fly ``mission`` on each fleet at the same time; yield (kind, summary, log dir)."""
    runs = {}
    for fleet in fleets:
        ff = fleet_file(tmp_path / f"{fleet.kind}.toml", mission, fleet.instances)
        log = tmp_path / f"log-{fleet.kind}"
        runs[fleet.kind] = (fly(mission, ff, log, background=True), log)
    for kind, (proc, log) in runs.items():
        yield kind, _flown(proc, log), log


def test_three_leaders_on_px4_and_on_arducopter(px4_fleet, ardupilot_fleet, tmp_path):
    for kind, s, log in _side_by_side(THREE, (px4_fleet, ardupilot_fleet), tmp_path):
        _assert_every_phase(s, log)
        # the read-back endpoints are the uploaded ones (HOME at seq 0 on ArduPilot)
        ev = next(e for e in events(log) if e["event"] == "endpoints")
        for up, back in zip(ev["uploaded"], ev["read_back"], strict=True):
            assert max(abs(a - b) for a, b in zip(up, back, strict=True)) < 0.02, (kind, ev)
        # leaders track position targets: within 2 m of their slots all the way (measured
        # 0.78 m on PX4 SIH, 0.34 m on ArduCopter SITL)
        rows = read_trajectory(log / "trajectory.csv")
        worst = max(math.hypot(float(r["ex"]), float(r["ey"])) for r in rows)
        assert worst < 2.0, (kind, worst)


def test_a_mixed_fleet_px4_arducopter_px4(px4_fleet, ardupilot_fleet, tmp_path):
    insts = [px4_fleet.instances[0], ardupilot_fleet.instances[1], px4_fleet.instances[2]]
    ff = fleet_file(tmp_path / "mixed.toml", THREE, insts)
    log = tmp_path / "log"
    s = _flown(fly(THREE, ff, log, background=True), log)
    _assert_every_phase(s, log)
    flavours = {e["agent"]: e["flavour"] for e in events(log) if e["event"] == "connected"}
    assert flavours == {"L1": "px4", "L2": "ardupilot", "L3": "px4"}


def test_a_cluster_with_the_checked_gains_flies_on_px4_and_on_arducopter(
        px4_fleet, ardupilot_fleet, tmp_path):
    for kind, s, log in _side_by_side(TUNED, (px4_fleet, ardupilot_fleet), tmp_path):
        _assert_every_phase(s, log)
        assert s["metrics"]["follower_peak"] < 1.5, (kind, s["metrics"])


def test_followers_that_diverge_are_aborted_never_complete(ardupilot_fleet, tmp_path):
    # the paper-like follower gains that `check --vehicle arducopter-sitl` fails: forced
    ff = fleet_file(tmp_path / "ardupilot.toml", CLUSTER, ardupilot_fleet.instances)
    log = tmp_path / "log"
    s = _flown(fly(CLUSTER, ff, log, "--force", background=True), log)
    kinds = [e["event"] for e in events(log)]
    assert "offboard" in kinds and "hold" in kinds, (kinds, s["_out"])
    if s["complete"]:  # flew after all: then it must really have kept the formation
        assert s["_rc"] == 0 and s["metrics"]["follower_peak"] < 5.0, s["metrics"]
    else:  # diverged: the guard aborted it, every vehicle held, exit 1
        assert s["_rc"] == 1 and "abort" in kinds, (s["degraded"], s["_out"])


def test_killing_a_vehicle_mid_flight_fails_it_and_degrades_the_flight(px4_fleet, tmp_path):
    ff = fleet_file(tmp_path / "px4.toml", THREE, px4_fleet.instances)
    log = tmp_path / "log"
    proc = fly(THREE, ff, log, background=True)
    victim = px4_fleet.instances[2]  # L3
    deadline = time.monotonic() + 200
    traj = log / "trajectory.csv"
    while time.monotonic() < deadline:  # wait until the transit is 8 s old
        if traj.is_file():
            lines = traj.read_text().splitlines()
            if len(lines) > 1 and float(lines[-1].split(",")[0]) > 8.0:
                break
        if proc.poll() is not None:
            pytest.fail(f"the flight ended before the kill: {proc.communicate()[0]}")
        time.sleep(0.2)
    else:
        pytest.fail("the transit never reached 8 s")
    os.killpg(victim.pid, signal.SIGKILL)
    px4_fleet.broken = True  # the next test that asks for it gets a fresh fleet
    s = _flown(proc, log)
    assert s["_rc"] == 1 and not s["complete"], s["_out"]
    assert list(s["failed_vehicles"]) == ["L3"], s["failed_vehicles"]
    assert "telemetry stale" in s["failed_vehicles"]["L3"]
    assert any("L3" in d for d in s["degraded"])


def test_sitl_prepare_sets_a_profiles_tuning_on_px4_and_reads_back(px4_fleet):
    """`sitl start` sets the fleet profile's [tuning] on real PX4 (px4-sih: MPC_XY_P = 1.8,
    MPC_XY_VEL_P_ACC = 2.5, as the session's fleet has them) and PX4 keeps them; another
    value set the same way reads back too, and the profile's is restored for the session's
    other flights. (`fly`'s
    warning about a vehicle that differs: tests/flight/ground/test_runner.py, same ParamReader.)"""
    import asyncio

    from chua_mission import sitl as launcher
    from chua_mission.flight.vehicle.link import VehicleLink
    from chua_mission.mavlink.params import ParamReader
    from chua_mission.profiles import resolve_profile

    inst = px4_fleet.instances[0]
    tuned = resolve_profile("px4-sih").tuning

    async def read(name: str = "MPC_XY_P") -> float:
        link = VehicleLink("px4-0", inst.connection, inst.system_id)
        await link.open()
        try:
            await link.wait_for(lambda t: t.heartbeat is not None, 10.0, "HEARTBEAT")
            _, value = await link.run_machine(ParamReader(name, target_system=inst.system_id))
            return value
        finally:
            link.close()

    assert tuned == {"MPC_XY_P": 1.8, "MPC_XY_VEL_P_ACC": 2.5}
    for name, value in tuned.items():  # the session fleet's prepare set them
        assert asyncio.run(read(name)) == pytest.approx(value), name
    said: list[str] = []
    try:
        asyncio.run(launcher.prepare([inst], tuning={"px4": {"MPC_XY_P": 0.95}},
                                     say=said.append))
        assert "px4 instance 0: MPC_XY_P = 0.95 (the fleet profile's tuning)" in said
        assert asyncio.run(read()) == pytest.approx(0.95)
    finally:
        asyncio.run(launcher.prepare([inst], tuning={"px4": tuned}))
    assert asyncio.run(read()) == pytest.approx(1.8)
