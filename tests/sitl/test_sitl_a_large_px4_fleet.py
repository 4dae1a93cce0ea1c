"""A PX4 SIH fleet beyond 10 instances: started and made ready by `sitl start`'s launcher, flown.

PX4's startup script sends every instance from 10 up to one port (14549, also instance 9's),
so instances 9 and up are reached by sending to their 14580+I from a fixed local port; before,
`sitl start` refused more than 10. This module's name sorts before the other SITL modules: it
runs before their session fleets start PX4 instances 0-2 (PX4 instance numbers are
machine-wide).

Twelve PX4 SIH instances at real-time speed take nearly both cores of this machine (about 13 %
of a core each): in real time one of them, starved, once went 0.65 s without telemetry and the
flight held. So they run at half speed (`sitl start --speed 0.5`: PX4_SIM_SPEED_FACTOR), and
`fly` flies on their clock (the fleet file says so), as a user of a small machine would.
"""

from __future__ import annotations

import asyncio

import pytest

from chua_mission import sitl as launcher
from chua_mission.profiles import resolve_profile

from .conftest import PROFILES, ROOT, fleet_file, fly, summary

pytestmark = pytest.mark.slow
N = 12
SPEED = 0.5
MISSION = ROOT / "missions" / "sitl" / "2x6-40m.toml"


def test_twelve_px4_instances_are_ready_on_their_own_ports_and_fly(sitl_dir, tmp_path):
    run = tmp_path / "px4-12"
    insts = launcher.start(["px4"] * N, run, px4=str(sitl_dir / "px4" / "bin" / "px4"),
                           fresh=True, speed=SPEED)
    said: list[str] = []
    try:
        assert [i.connection_port for i in insts[9:]] == [15809, 15810, 15811]
        # every instance ready: HEARTBEAT, LOCAL_POSITION_NED, the no-RC parameters echoed
        # (12 instances' unused streams used to drown the echoes), healthy sensors; the fleet
        # profile's [tuning] set, as `sitl start` sets it (the flight's figures assume it)
        tuning = {"px4": resolve_profile(PROFILES["px4"]).tuning}
        asyncio.run(launcher.prepare(insts, timeout_s=150.0, say=said.append, tuning=tuning))
        ready = [s for s in said if "ready after" in s]
        assert len(ready) == N, said
        # the fleet file's fixed local ports take PX4 9-11 through `fly` (PX4 answers only
        # the port that sent first: the readiness wait's, the same)
        fleet = fleet_file(tmp_path / "fleet.toml", MISSION, insts, speed=SPEED)
        out = fly(MISSION, fleet, tmp_path / "log", timeout=900.0)
    finally:
        launcher.stop(run)
    assert out.returncode == 0, out.stdout + out.stderr
    s = summary(tmp_path / "log")
    assert s["complete"] and not s["failed_vehicles"] and s["metrics"]["T_g"] is not None
    assert s["clock"] == "vehicle" and s["realtime_factor"] == pytest.approx(SPEED, rel=0.1), s
