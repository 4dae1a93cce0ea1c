"""Distributed flights on real PX4 SIH and ArduCopter SITL: one `chua-mission agent`
process per vehicle (PX4: on its onboard-mode instance 14540+I, the ground station on its
GCS-link instance 18570+I, as `sitl start --distributed` writes them; ArduCopter: SERIAL1), the
swarm network a mesh on 127.0.0.1, `fly --distributed` starting and watching.

Formation errors are held to the centralised runner's measured spread on the same mission
(docs/agents.md: PX4 SIH L1-L3 RMS 0.25-0.48 m, ArduCopter 0.09-0.13 m), with a margin of 1.3.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from chua_mission.flight.log import read_trajectory

from .conftest import ROOT, fleet_file, fly, started, summary

pytestmark = pytest.mark.slow
THREE = ROOT / "missions" / "sitl" / "3L-40m.toml"
HORIZON_S = 25.0
CENTRAL_RMS = {"px4": (0.29, 0.42, 0.48), "ardupilot": (0.088, 0.117, 0.134)}  # max measured


def _key(tmp_path: Path) -> Path:
    k = tmp_path / "mission.key"
    fd = os.open(k, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(os.urandom(32).hex())
    return k


def _agents(mission: Path, fleet: Path, key: Path, tmp_path: Path, tag: str,
            ids=("L1", "L2", "L3")) -> dict[str, subprocess.Popen]:
    return {a: started(subprocess.Popen(
        [sys.executable, "-m", "chua_mission", "agent", str(mission), "--fleet", str(fleet),
         "--agent", a, "--key-file", str(key), "--start-timeout", "200",
         "--log-dir", str(tmp_path / f"{tag}-{a}")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)) for a in ids}


def _finish(procs: dict[str, subprocess.Popen], timeout: float = 120.0) -> dict:
    out = {}
    for a, p in procs.items():
        try:
            text, _ = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            text, _ = p.communicate()
        out[a] = (p.returncode, text)
    return out


def _rms(log: Path) -> dict[str, float]:
    err: dict[str, list[float]] = {}
    for r in read_trajectory(log / "trajectory.csv"):
        err.setdefault(r["agent"], []).append(math.hypot(float(r["ex"]), float(r["ey"])))
    return {a: math.sqrt(sum(x * x for x in v) / len(v)) for a, v in err.items()}


def _wait_transit(log: Path, proc, after_s: float, limit_s: float = 200.0) -> None:
    traj = log / "trajectory.csv"
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        if traj.is_file():
            lines = traj.read_text().splitlines()
            if len(lines) > 1 and float(lines[-1].split(",")[0]) > after_s:
                return
        if proc.poll() is not None:
            pytest.fail(f"the flight ended early: {proc.communicate()[0]}")
        time.sleep(0.2)
    pytest.fail(f"the transit never reached {after_s} s")


def test_three_leaders_fly_distributed_on_px4_and_on_arducopter(px4_fleet, ardupilot_fleet,
                                                                  tmp_path):
    key = _key(tmp_path)
    runs = {}
    for fleet in (px4_fleet, ardupilot_fleet):
        ff = fleet_file(tmp_path / f"{fleet.kind}.toml", THREE, fleet.instances, distributed=True)
        if fleet.kind == "ardupilot":  # its own swarm ports beside the PX4 flight's
            ff.write_text(ff.read_text().replace('127.0.0.1:147', '127.0.0.1:148'))
        agents = _agents(THREE, ff, key, tmp_path, fleet.kind)
        log = tmp_path / f"gcs-{fleet.kind}"
        runs[fleet.kind] = (agents, fly(THREE, ff, log, "--distributed",
                                        "--key-file", str(key), background=True), log)
    for kind, (agents, gcs, log) in runs.items():
        text, _ = gcs.communicate(timeout=400)
        ends = _finish(agents)
        s = summary(log)
        assert gcs.returncode == 0 and s["complete"], (kind, text, ends)
        for a, (rc, out) in ends.items():
            assert rc == 0 and "stopped by the ground station" in out, (kind, a, out)
            agent = summary(tmp_path / f"{kind}-{a}")
            assert agent["complete"] and agent["counters"]["periods"] > 1500, agent
            f = agent["swarm_filter"]
            assert f["bad_signature"] == f["replayed"] == f["wrong_flight"] == 0, f
        assert s["rate_filter"]["gcs"]["accepted"] > 3 * 1500
        rms = _rms(log)
        for a, bound in zip(("L1", "L2", "L3"), CENTRAL_RMS[kind], strict=True):
            assert rms[a] < 1.3 * bound, (kind, rms)


RADIO = "loss=10%,burst=4,delay=40ms,jitter=20ms,seed=3"


def test_three_px4_leaders_fly_distributed_over_a_lossy_late_radio(px4_fleet, tmp_path):
    """Every agent's vehicle link (UDP to its PX4) and what it sends on the swarm network, and
    the ground station's links, through 10 % loss in bursts of 4 and 40 +- 20 ms: the flight
    completes, no agent holds, each leader's formation error within 1.5x of the clean
    centralised flights' measured maximum (CENTRAL_RMS: a guard, not the figure; measured
    2026-12-24: 0.27 / 0.35 / 0.39 m, against 0.13-0.23 m distributed on clean links), and
    each agent's summary says what its impairment did. TIMESYNC's round trip over this
    radio is never under 40 ms, so the agents accept a clock known to +-50 ms (`agent
    --clock-tolerance 50`)."""
    key = _key(tmp_path)
    # a mission for this radio: its bursts (mean 4 datagrams, geometric) reach 0.5 s of
    # telemetry (about 22 in a row at PX4's 45 Hz) a few times an hour per link; 1 s (45 in a
    # row) is beyond them. The default 0.5 s once refused a takeoff here at load 21.
    radio = tmp_path / "3L-40m-radio.toml"
    radio.write_text(THREE.read_text().replace("[flight]\n", "[flight]\n"
                                               "telemetry_timeout_s = 1.0\n"))
    ff = fleet_file(tmp_path / "px4.toml", radio, px4_fleet.instances, distributed=True)
    agents = {a: started(subprocess.Popen(
        [sys.executable, "-m", "chua_mission", "agent", str(radio), "--fleet", str(ff),
         "--agent", a, "--key-file", str(key), "--start-timeout", "200", "--impair", RADIO,
         "--clock-tolerance", "50",
         "--log-dir", str(tmp_path / f"px4-{a}")],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)) for a in ("L1", "L2", "L3")}
    log = tmp_path / "gcs"
    gcs = fly(radio, ff, log, "--distributed", "--key-file", str(key),
              "--impair", RADIO, background=True)
    text, _ = gcs.communicate(timeout=400)
    ends = _finish(agents)
    s = summary(log)
    assert gcs.returncode == 0 and s["complete"], (text, ends)
    for a, (rc, out) in ends.items():
        assert rc == 0 and "stopped by the ground station" in out, (a, out)
        agent = summary(tmp_path / f"px4-{a}")
        assert agent["complete"], agent
        imp = agent["impairment"]  # what the radio did to this agent's own links
        assert all(v["in"]["lost"] > 0 for v in imp["vehicle_links"].values()), imp
        assert imp["swarm_network"]["total"]["lost"] > 0, imp
    rms = _rms(log)
    for a, bound in zip(("L1", "L2", "L3"), CENTRAL_RMS["px4"], strict=True):
        assert rms[a] < 1.5 * bound, rms


def test_a_killed_agent_on_px4_holds_the_swarm_and_a_dead_station_on_arducopter_does_not(
        px4_fleet, ardupilot_fleet, tmp_path):
    """Side by side: L3's companion dies on the PX4 fleet (the swarm holds, the flight fails);
    the ground station dies on the ArduCopter fleet (the agents fly on to the horizon and
    put their vehicles in hold themselves)."""
    key = _key(tmp_path)
    px4 = fleet_file(tmp_path / "px4.toml", THREE, px4_fleet.instances, distributed=True)
    ap = fleet_file(tmp_path / "ap.toml", THREE, ardupilot_fleet.instances, distributed=True)
    ap.write_text(ap.read_text().replace('127.0.0.1:147', '127.0.0.1:148'))
    # the orphaned swarm flies to a 25 s horizon ([flight] max_time_s) instead of T = 60 s
    short = tmp_path / "3L-40m-25s.toml"
    short.write_text(THREE.read_text().replace("[flight]\n", f"[flight]\nmax_time_s = "
                                               f"{HORIZON_S}\n"))
    px4_agents = _agents(THREE, px4, key, tmp_path, "px4")
    ap_agents = _agents(short, ap, key, tmp_path, "ap")
    px4_log, ap_log = tmp_path / "gcs-px4", tmp_path / "gcs-ap"
    px4_gcs = fly(THREE, px4, px4_log, "--distributed", "--key-file", str(key),
                  background=True)
    ap_gcs = fly(short, ap, ap_log, "--distributed", "--key-file", str(key), background=True)
    _wait_transit(px4_log, px4_gcs, 8.0)
    px4_agents["L3"].kill()  # the companion computer of L3 dies; its autopilot flies on
    _wait_transit(ap_log, ap_gcs, 8.0)
    ap_gcs.kill()  # no STOP, no HOLD, no hold commands: the ground station is gone
    ap_gcs.communicate()
    text, _ = px4_gcs.communicate(timeout=200)
    ends = _finish(px4_agents)
    s = summary(px4_log)
    assert px4_gcs.returncode == 1 and not s["complete"], text
    (why,) = [d for d in s["degraded"] if d.startswith("transit aborted")]
    assert "L3" in why, why
    assert ends["L3"][0] == -signal.SIGKILL
    assert ends["L2"][0] == 1 and "neighbour L3" in ends["L2"][1], ends["L2"]  # L2 measures L3
    assert ends["L1"][0] == 1, ends["L1"]
    for a, (rc, out) in _finish(ap_agents, timeout=150.0).items():
        assert rc == 0 and "horizon" in out, (a, out)
        agent = summary(tmp_path / f"ap-{a}")
        assert agent["complete"] and agent["duration_s"] > HORIZON_S - 1.0, agent
        rows = read_trajectory(tmp_path / f"ap-{a}" / "trajectory.csv")
        assert float(rows[-1]["t"]) > HORIZON_S - 1.0
