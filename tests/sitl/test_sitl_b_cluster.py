"""The paper's information allocation on a real autopilot: the ring of nine with anchors 1 and
5 (missions/sitl/1L9F-40m-paper-stiff.toml: springs at 3/4 of the paper's, dampers at 3/8,
delay-compensated laws) on 10 ArduCopter SITL instances. Its own fleet of 10, started and
stopped in this module (named to run before every module that uses the 3-instance
ArduCopter fleet, which takes the same ports: test_sitl_c_impaired.py is the first)."""

from __future__ import annotations

import math

import pytest

from .conftest import ROOT, _start, fleet_file, fly, follower_errors_of_a_checked_flight

pytestmark = pytest.mark.slow
PAPER = ROOT / "missions" / "sitl" / "1L9F-40m-paper-stiff.toml"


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
    every = follower_errors_of_a_checked_flight(proc, log, 9)
    rms = math.sqrt(sum(e * e for e in every) / len(every))
    # the target: 0.15 m RMS, 0.6 m max (docs/flying-sitl.md has the flights; half the
    # paper's gains, 1L9F-40m-paper.toml, flew 0.194-0.197 m RMS, 0.63-0.65 m max)
    assert rms <= 0.15 and max(every) <= 0.6, (rms, max(every))
