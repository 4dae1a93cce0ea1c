"""Real PX4 SIH and ArduCopter SITL over impaired links, in real time (`fly --impair`,
mavlink/impair.py on every UDP vehicle link both ways and on the swarm network): burst loss
with delay and jitter. (One vehicle cut off in the
transit is failed within the stale timeout: docs/emulator.md; a cut timed from the link's
opening lands in the transit only by the fleet's state, so it is not a test here.)"""

from __future__ import annotations

import pytest

from chua_mission.flight.log import formation_rms, read_trajectory

from .conftest import ROOT, fleet_file, fly, summary

pytestmark = pytest.mark.slow
THREE = ROOT / "missions" / "sitl" / "3L-40m.toml"
RADIO = "loss=10%,burst=4,delay=40ms,jitter=20ms,seed=2"
# the radio's 40 ms flown through (flight/control/latency.py): tracking targets sent ahead
# over it, each sample predicted over its age, a late rate extrapolated to the period; and a
# telemetry timeout for this radio, as the distributed radio test has: at the default 0.5 s
# a run of its bursts left ArduCopter L1's LOCAL_POSITION_NED stale 0.51 s while entering
# GUIDED (2026-12-25, 300 of 2503 datagrams lost on that link), failing the flight before
# its transit
RADIO_FLIGHT = "link_delay_s = 0.04\nextrapolate_rate = true\ntelemetry_timeout_s = 1.0\n"
CLEAN_MAX_RMS = (0.29, 0.42, 0.48)  # m, L1-L3 on clean links, the most measured on PX4 SIH


def _radio_flight(fleet, flight_settings: str, tmp_path) -> tuple[dict, list]:
    """`fly --impair RADIO` of the three leaders on ``fleet`` with ``flight_settings`` added
    to the mission's [flight]: complete, not degraded. (Its summary, its trajectory rows.)"""
    mission = tmp_path / "3L-40m-radio.toml"
    mission.write_text(THREE.read_text().replace("[flight]\n", "[flight]\n" + flight_settings))
    ff = fleet_file(tmp_path / f"{fleet.kind}.toml", mission, fleet.instances)
    log = tmp_path / "log"
    r = fly(mission, ff, log, "--impair", RADIO)
    s = summary(log)
    assert r.returncode == 0 and s["complete"] and not s["degraded"], r.stdout + r.stderr
    return s, read_trajectory(log / "trajectory.csv")


def test_three_px4_leaders_fly_a_lossy_late_reordering_radio_complete(px4_fleet, tmp_path):
    # clean, these leaders fly 0.14-0.26 m formation RMS (README); over the radio the
    # periods stretch to ~32 ms (the loop waits for late telemetry) and reordered samples
    # are dropped: 0.27-0.34 m in the runs measured for docs/emulator.md without the
    # settings below, 0.222 m with them (L1-L3 0.196 / 0.237 / 0.231 m, 2026-12-24)
    s, rows = _radio_flight(px4_fleet, RADIO_FLIGHT, tmp_path)
    links = s["impairment"]["vehicle_links"]
    assert all(v["in"]["lost"] > 0 and v["in"]["reordered"] > 0 for v in links.values())
    assert sum(s["older_telemetry"].values()) > 0  # reordered samples were never used
    # each leader within the clean centralised flights' measured maximum (the distributed
    # tests' CENTRAL_RMS; before the settings above this test held the whole RMS under 0.5 m)
    for a, bound in zip(("L1", "L2", "L3"), CLEAN_MAX_RMS, strict=True):
        assert formation_rms([r for r in rows if r["agent"] == a]) < bound, a


# ArduCopter: the session fleet's vehicle links are UDP (`sitl start --ardupilot-link udp`),
# so the radio impairs them both ways, as PX4's, and leader 1's signed rate on the swarm network
ARDU_CLEAN_MAX_RMS = (0.088, 0.117, 0.134)  # m, L1-L3, the most measured on clean links


def test_three_arducopter_leaders_fly_a_lossy_late_radio_on_every_link(ardupilot_fleet,
                                                                       tmp_path):
    # measured 2026-12-24 on a fresh fleet with UDP links, seed 3: clean 0.078 / 0.114 /
    # 0.129 m, over this radio 0.114 / 0.166 / 0.189 m (the rate alone on the radio, TCP
    # vehicle links: 0.077 / 0.111 / 0.127 m)
    s, rows = _radio_flight(ardupilot_fleet, RADIO_FLIGHT, tmp_path)
    links = s["impairment"]["vehicle_links"]
    assert all(v["in"]["lost"] > 0 and v["out"]["lost"] > 0 for v in links.values()), links
    net = s["impairment"]["swarm_network"]
    assert net["total"]["lost"] > 0 and net["total"]["reordered"] > 0, net
    for a, bound in zip(("L1", "L2", "L3"), ARDU_CLEAN_MAX_RMS, strict=True):
        assert formation_rms([r for r in rows if r["agent"] == a]) < 1.5 * bound, a
