"""The paper's whole swarm on real autopilots: the 3 x 10 mission (missions/sitl/3x10-60m.toml)
on 30 ArduCopter SITL instances, started by `chua-mission sitl start` with its defaults and
flown by `chua-mission fly`, both through the real command line.

This 2-core machine cannot hold 30 instances and the runner in real time, so `sitl start`
measures the ready fleet, chooses a lower speed, starts the instances again at it, writes it
into the fleet file, and `fly` flies on the vehicles' clock. Its own fleet, started and stopped in
this module (named to run before the 3-instance session fleets of the other modules, which
use ArduCopter instances 0-2's ports). Measured 2026-12-23/24, four runs, all passed: speed
0.45, 0.45, 0.4 and 0.4 chosen, 368-408 s of wall time each (`sitl start` 153-167 s, `fly`
210-242 s), formation error 0.047-0.050 m RMS (docs/flying-sitl.md). Before the mission's
station tolerance came down to 0.15 m, the last follower to arrive started the transit 0.5 m
off its slot and in one run of two diverged.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
import time

import pytest

from chua_mission.flight.log import formation_rms, read_trajectory

from .conftest import ROOT, events, fly, summary

# in CI with the rest of the SITL tests (6-7 min holding the whole machine); skipped, saying
# so, only where CHUA_SITL does not name the SITL binaries (conftest.sitl_dir)
pytestmark = pytest.mark.slow
MISSION = ROOT / "missions" / "sitl" / "3x10-60m.toml"


def test_the_paper_swarm_flies_on_thirty_arducopters_at_the_speed_sitl_start_chose(
        sitl_dir, tmp_path):
    ap = sitl_dir / "ardupilot"
    run, fleet, log = tmp_path / "run", tmp_path / "fleet.toml", tmp_path / "log"
    t0 = time.monotonic()
    try:
        started = subprocess.run(
            [sys.executable, "-m", "chua_mission", "sitl", "start", str(MISSION),
             "--autopilot", "ardupilot", "--arducopter", str(ap / "arducopter"),
             "--ardupilot-defaults", str(ap / "copter.parm"),
             "--ardupilot-defaults", str(ap / "no-fpe.parm"),
             "--fleet-out", str(fleet), "--run-dir", str(run), "--fresh"],
            capture_output=True, text=True, timeout=600)
        assert started.returncode == 0, started.stdout[-3000:] + started.stderr[-3000:]
        t1 = time.monotonic()
        out = fly(MISSION, fleet, log, timeout=1200.0)
    finally:
        subprocess.run([sys.executable, "-m", "chua_mission", "sitl", "stop", "--run-dir",
                        str(run)], capture_output=True, timeout=60)
    chose = re.search(r"runner: speed ([0-9.]+)", started.stdout)
    assert chose, started.stdout[-3000:]
    speed = float(chose.group(1))
    assert speed < 1.0, started.stdout[-3000:]  # 30 instances do not fit 2 cores in real time
    s = summary(log)
    kinds = [e["event"] for e in events(log)]
    said = "\n".join(x for x in started.stdout.splitlines() if "speed" in x.lower())
    assert out.returncode == 0 and s["complete"], (said, kinds, out.stdout[-3000:])
    assert not s["failed_vehicles"] and s["metrics"]["T_g"] is not None, s
    assert s["clock"] == "vehicle" and s["speed"] == speed, s
    assert s["realtime_factor"] == pytest.approx(speed, rel=0.1), s
    rows = read_trajectory(log / "trajectory.csv")
    assert len({r["agent"] for r in rows}) == 30
    rms = formation_rms(rows)
    assert math.isfinite(rms) and rms <= 0.3, rms
    print(said)
    print(f"speed {speed:g}: sitl start {t1 - t0:.0f} s, fly {time.monotonic() - t1:.0f} s of "
          f"wall time; formation error {rms:.3f} m RMS; {s['metrics']}")
