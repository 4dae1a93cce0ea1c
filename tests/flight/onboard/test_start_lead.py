"""The real-time START's lead covers leader 1's download of its endpoints through a lost
answer: leader 1's emulated autopilot drops the first answer to each new mission operation
(its MISSION_REQUEST_LIST's included; the agent asks again after an item's timeout, not the
spec's 1.5 s), and the transit still starts on time for every agent, over real UDP on
127.0.0.1. Before (a 1 s lead, the 1.5 s timeout) leader 1 started 0.5 s late here."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from chua_mission.demo import run_demo
from chua_mission.emulator.config import FaultConfig
from chua_mission.flight.ground.phases.distributed import START_LEAD_S
from chua_mission.mavlink.mission import MISSION_ITEM_TIMEOUT
from chua_mission.mission import load_mission
from chua_mission.report.flightlog import read_events

SMALL = Path(__file__).resolve().parents[1] / "small.toml"
pytestmark = pytest.mark.slow  # a whole real-time distributed flight


async def test_leader_1_downloads_through_a_dropped_answer_before_the_start(tmp_path):
    def configure(cfgs):
        return [replace(c, faults=FaultConfig(mission="first-response-dropped"))
                if c.system_id == 1 else c for c in cfgs]

    res = await run_demo(load_mission(SMALL), trial=2, log_dir=tmp_path / "log",
                         mission_path=SMALL, ideal=False, distributed="tasks",
                         lockstep=False, configure=configure)
    assert res.flight["complete"], res.flight["degraded"]
    ev = read_events(Path(res.log_dir) / "agents" / "L1" / "events.jsonl", [])
    start = next(e for e in ev if e["event"] == "start")
    ends = next(e for e in ev if e["event"] == "endpoints")
    took = ends["wall"] - start["wall"]
    assert took > MISSION_ITEM_TIMEOUT, took  # the dropped REQUEST_LIST answer was waited out
    assert ends["late_s"] == 0.0, (ends, START_LEAD_S)  # and it still came before the start
    for aid, a in res.agents.items():
        assert a["complete"] and a["counters"]["unheard_periods"] <= 3, (aid, a["counters"])


async def test_the_station_holds_the_acquired_vehicles_at_their_stations_until_the_start(
        tmp_path):
    """A real-time distributed flight that acquired its stations: until the start time the
    ground station streams each vehicle position targets at its station, not zero velocity
    (under which 3 PX4 SIH drifted 1-2 m in the lead, all in one direction). Read back from
    the station's own .tlog of each vehicle link: every SET_POSITION_TARGET_LOCAL_NED sent
    between the START order and the start time."""
    from pymavlink import mavutil

    from chua_mission.flight.settings import load_flight_settings
    from chua_mission.flight.vehicle.commands import MASK_POSITION

    m = load_mission(SMALL)
    settings = replace(load_flight_settings(m), start="acquire")
    res = await run_demo(m, trial=2, log_dir=tmp_path / "log", mission_path=SMALL,
                         ideal=False, distributed="tasks", lockstep=False, settings=settings)
    assert res.flight["complete"], res.flight["degraded"]
    log = Path(res.log_dir)
    start = next(e for e in read_events(log / "events.jsonl", []) if e["event"] == "start")
    t0, t1 = start["wall"], start["start_usec"] / 1e6
    assert t1 - t0 == pytest.approx(START_LEAD_S, abs=0.1)
    for tl in sorted((log / "links").glob("*-sys*.tlog")):
        mlog = mavutil.mavlink_connection(str(tl), dialect="common")
        masks = []
        while (msg := mlog.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")) is not None:
            if t0 + 0.1 < msg._timestamp < t1 - 0.1:
                masks.append(msg.type_mask)
        assert len(masks) > 50 and set(masks) == {MASK_POSITION}, (tl.name, set(masks))
