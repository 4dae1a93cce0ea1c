"""The acquisition tolerance is the mission's, widened per vehicle to the radius its position
estimate keeps at rest (flight/ground/phases/acquire.py station_tolerance)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from chua_mission.demo import run_demo
from chua_mission.flight.ground.phases.acquire import HOLD_SIGMAS, station_tolerance
from chua_mission.flight.ground.runner import FlightRefused
from chua_mission.flight.settings import load_flight_settings
from chua_mission.mission import load_mission
from chua_mission.profiles import resolve_profile

ROOT = Path(__file__).resolve().parents[3]
SWARM = ROOT / "missions" / "sitl" / "3x10-60m.toml"
SMALL = Path(__file__).resolve().parents[1] / "small.toml"


def events(log_dir) -> list[dict]:
    return [json.loads(x) for x in (Path(log_dir) / "events.jsonl").read_text().splitlines()]


def test_each_profile_gets_the_mission_tolerance_or_the_radius_its_estimate_keeps():
    px4, ardu = resolve_profile("px4-sih"), resolve_profile("arducopter-sitl")
    ideal = resolve_profile("emulated-ideal")
    # PX4 SIH's EKF2 wanders 0.12 m per axis: 0.15 m is inside its hold noise, 0.36 m is not
    assert station_tolerance(0.15, px4) == pytest.approx(HOLD_SIGMAS * 0.12) == 0.36
    # ArduCopter (no wander) and an ideal vehicle hold the mission's tolerance
    assert station_tolerance(0.15, ardu) == 0.15
    assert station_tolerance(0.15, ideal) == 0.15
    # a mission asking for more than the hold noise keeps it
    assert station_tolerance(0.5, px4) == 0.5
    # the radius holds 1 - exp(-k^2 / 2) of a two-axis Gaussian error: 98.9 % at 3 sigma
    rng = np.random.default_rng(3)
    e = np.hypot(*rng.normal(0.0, px4.estimate_wander_m, (2, 200_000)))
    assert np.mean(e < station_tolerance(0.0, px4)) == pytest.approx(0.989, abs=0.002)


@pytest.mark.slow
async def test_thirty_emulated_px4_sih_acquire_the_shipped_swarm_mission(tmp_path):
    """The 3 x 10 mission (station_tolerance_m 0.15) on 30 emulated PX4 SIH, whose position
    estimates wander as EKF2's: each reported position is 0.15 m off its station about half
    the time, so at 0.15 m the thirty are never all there at once; at their own 0.36 m they
    are within 20 s of vehicle time."""
    m = load_mission(SWARM)
    settings = replace(load_flight_settings(m), start="acquire", acquire_timeout_s=20.0)
    assert settings.station_tolerance_m == 0.15
    res = await run_demo(m, trial=1, log_dir=tmp_path / "log", T=0.5, ideal=False,
                         profile="px4-sih", settings=settings)
    assert res.flight["complete"]
    ev = events(res.log_dir)
    acq = next(e for e in ev if e["event"] == "acquire")
    assert acq["tolerance_m"] == 0.15 and acq["profile_tolerance_m"] == {"px4-sih": 0.36}
    assert any(e["event"] == "transit" for e in ev)


async def test_a_timed_out_acquisition_names_who_was_not_there(tmp_path):
    settings = replace(load_flight_settings(load_mission(SMALL)), start="acquire",
                       acquire_timeout_s=3.0)

    # vehicle 2 hovers 600 m from the stations, the others on theirs (3 s: a full rest
    # window of vehicle time for them on a busy machine too; at 0.5 s the others were
    # "still moving" there, their window not yet full). Not 60 m: lockstep gives
    # up only when the limit has passed in vehicle time and in wall time, and a quiet machine
    # flies 0.5 s of wall time as several seconds of vehicle time, enough to close 60 m
    def configure(cfgs):
        return [replace(c, initial_position_ned=(c.initial_position_ned[0] + 600.0,
                                                 *c.initial_position_ned[1:]))
                if c.system_id == 2 else c for c in cfgs]

    with pytest.raises(FlightRefused, match=r"could not reach the stations within 3 s: "
                       r"1 not there at the end \(L2 \d+\.\d\d m off \(tolerance 0\.50 m\)\)"):
        await run_demo(load_mission(SMALL), trial=1, log_dir=tmp_path / "log", T=0.5,
                       ideal=False, settings=settings, configure=configure,
                       profile="px4-multicopter")


def test_a_vehicle_back_inside_after_an_overshoot_is_not_yet_acquired():
    """Real ArduCopter SITL flown back from a goal overshot its station and was slow over the
    rest window while it came back: the window's mean speed alone passed it 0.5 m off,
    still moving. Inside the tolerance over the whole window is required as well."""
    from chua_mission.flight.ground.phases.acquire import at_rest, inside

    station, period = np.zeros(2), 0.02
    # 1 s: out to 0.62 m past the station and back to 0.49 m (turned around at 0.3 s)
    t = np.arange(0.0, 1.0 + 1e-9, period)
    y = np.where(t < 0.3, 0.55 + 0.25 * t, 0.625 - 0.135 * (t - 0.3) / 0.7)
    past = [np.array([0.0, v]) for v in y]
    assert at_rest(past, period)  # the mean speed over the window is under 0.2 m/s
    assert not inside(past, station, 0.5)  # but it was outside for part of it
    settled = [np.array([0.0, 0.3 + 0.01 * np.sin(k)]) for k in range(len(t))]
    assert at_rest(settled, period) and inside(settled, station, 0.5)
