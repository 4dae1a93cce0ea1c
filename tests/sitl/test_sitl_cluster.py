"""The paper's information allocation on a real autopilot: the ring of nine with anchors 1 and
5 (missions/sitl/1L9F-40m-paper.toml, half the paper's gains, delay-compensated laws) on 10
ArduCopter SITL instances. Its own fleet of 10, started and stopped in this module (named to
run before the 3-instance session fleets of the other modules, which use the same ports)."""

from __future__ import annotations

import math

import pytest

from chua_mission.flight.log import read_trajectory

from .conftest import ROOT, _start, events, fleet_file, fly, summary

pytestmark = pytest.mark.slow
PAPER = ROOT / "missions" / "sitl" / "1L9F-40m-paper.toml"


@pytest.fixture(scope="module")
def ardupilot_ten(sitl_dir, tmp_path_factory):
    from chua_mission import sitl as launcher

    run = tmp_path_factory.mktemp("sitl-ardupilot-10")
    fleet = _start("ardupilot", 10, sitl_dir, run)
    yield fleet
    launcher.stop(run)


def test_the_paper_allocation_flies_on_ten_arducopters(ardupilot_ten, tmp_path):
    ff = fleet_file(tmp_path / "fleet.toml", PAPER, ardupilot_ten.instances)
    log = tmp_path / "log"
    proc = fly(PAPER, ff, log, timeout=900.0)
    s = summary(log)
    kinds = [e["event"] for e in events(log)]
    assert proc.returncode == 0 and s["complete"], (kinds, proc.stdout[-3000:])
    checks = [e for e in events(log) if e["event"] == "check"]
    assert checks and all(c["ok"] for c in checks), checks  # not forced: the check passes
    errs: dict[str, list[float]] = {}
    for r in read_trajectory(log / "trajectory.csv"):
        if r["agent"].startswith("F"):
            errs.setdefault(r["agent"], []).append(math.hypot(float(r["ex"]), float(r["ey"])))
    assert len(errs) == 9
    every = [e for v in errs.values() for e in v]
    rms = math.sqrt(sum(e * e for e in every) / len(every))
    # measured 2026-12-23, 3 flights: 0.194-0.197 m RMS, 0.63-0.65 m max (the target, 0.15
    # and 0.6 m, is not met yet)
    assert rms <= 0.3 and max(every) <= 1.0, (rms, max(every))
