"""Real PX4 SIH over impaired links, in real time (`fly --impair`, mavlink/impair.py on every
UDP vehicle link both ways): burst loss with delay and jitter, and one vehicle cut off."""

from __future__ import annotations

import pytest

from chua_mission.flight.log import formation_rms, read_trajectory

from .conftest import ROOT, events, fleet_file, fly, summary

pytestmark = pytest.mark.slow
THREE = ROOT / "missions" / "sitl" / "3L-40m.toml"
RADIO = "loss=10%,burst=4,delay=40ms,jitter=20ms,seed=2"


def test_three_px4_leaders_fly_a_lossy_late_reordering_radio_complete(px4_fleet, tmp_path):
    # clean, these leaders fly 0.14-0.26 m formation RMS (README); over the radio the
    # periods stretch to ~32 ms (the loop waits for late telemetry) and reordered samples
    # are dropped: 0.27-0.34 m in the runs measured for docs/emulator.md
    ff = fleet_file(tmp_path / "px4.toml", THREE, px4_fleet.instances)
    log = tmp_path / "log"
    r = fly(THREE, ff, log, "--impair", RADIO)
    s = summary(log)
    assert r.returncode == 0 and s["complete"] and not s["degraded"], r.stdout + r.stderr
    links = s["impairment"]["vehicle_links"]
    assert all(v["in"]["lost"] > 0 and v["in"]["reordered"] > 0 for v in links.values())
    assert sum(s["older_telemetry"].values()) > 0  # reordered samples were never used
    assert formation_rms(read_trajectory(log / "trajectory.csv")) < 0.5


def test_one_px4_vehicle_cut_off_is_failed_within_the_stale_timeout(px4_fleet, tmp_path):
    # L3's link cut from 12 s to 16 s after it opened (taking off or acquiring the formation):
    # its telemetry goes stale after telemetry_timeout_s (0.5 s), it is failed, the policy
    # (hold-all) holds every vehicle, and only L3's link counted cuts
    ff = fleet_file(tmp_path / "px4.toml", THREE, px4_fleet.instances)
    log = tmp_path / "log"
    r = fly(THREE, ff, log, "--impair", "cut=L3:12s-16s")
    s = summary(log)
    assert r.returncode == 1 and not s["complete"], r.stdout + r.stderr
    failed = [e for e in events(log) if e["event"] == "vehicle-failed"]
    assert [e["agent"] for e in failed] == ["L3"], failed
    reason = failed[0]["reason"]
    assert reason.startswith("telemetry stale (")
    assert 0.5 < float(reason.split("(")[1].split(" s")[0]) <= 0.6, reason
    links = s["impairment"]["vehicle_links"]
    assert links["L3"]["in"]["cut"] > 0 and links["L3"]["out"]["cut"] > 0
    assert all(v["in"]["cut"] == v["out"]["cut"] == 0 for a, v in links.items() if a != "L3")
