"""The paper's information allocation on PX4 SIH: the ring of nine with anchors 1 and 5
(missions/sitl/1L9F-40m-paper.toml, half the paper's gains, delay-compensated laws whose
followers' setpoints carry their predicted velocity and identified drag) on 10 PX4 SIH
instances. Its own fleet, started and stopped here; the module's name sorts before the
3-instance session fleets of the other modules (PX4 instance numbers are machine-wide)."""

from __future__ import annotations

import asyncio
import math

import pytest

from chua_mission import sitl as launcher
from chua_mission.profiles import resolve_profile

from .conftest import PROFILES, ROOT, fleet_file, fly, follower_errors_of_a_checked_flight

pytestmark = pytest.mark.slow
PAPER = ROOT / "missions" / "sitl" / "1L9F-40m-paper.toml"
SPEED = 1.0  # real time: at half speed `fly` took over 5 min of wall time (3 min here at
# load 8-10, most of it the pre-flight check; 13 min at load 11-22)


def test_the_paper_allocation_flies_on_ten_px4_sih(sitl_dir, tmp_path):
    run = tmp_path / "px4-10"
    insts = launcher.start(["px4"] * 10, run, px4=str(sitl_dir / "px4" / "bin" / "px4"),
                           fresh=True, speed=SPEED)
    try:
        tuning = {"px4": resolve_profile(PROFILES["px4"]).tuning}
        asyncio.run(launcher.prepare(insts, timeout_s=150.0, say=lambda _m: None,
                                     tuning=tuning))
        fleet = fleet_file(tmp_path / "fleet.toml", PAPER, insts, speed=SPEED)
        log = tmp_path / "log"
        proc = fly(PAPER, fleet, log, timeout=900.0)
    finally:
        launcher.stop(run)
    every = follower_errors_of_a_checked_flight(proc, log, 9)
    rms = math.sqrt(sum(e * e for e in every) / len(every))
    # measured 2026-12-23 (docs/flying-sitl.md), 4 flights: 0.29-0.37 m RMS, 0.69-0.91 m
    # max; before
    # the setpoints carried the prediction and the drag the check failed this mission on
    # px4-sih and a forced flight lagged 0.96 m RMS, 2.2 m max (the 0.15 / 0.6 m aimed at
    # is not met: the paper's laws on ideal vehicles fly this route at 0.13-0.15 m, 0.52 m)
    assert rms <= 0.5 and max(every) <= 1.2, (rms, max(every))
