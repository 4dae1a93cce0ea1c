"""The check knows the mission's [wind]: the acceleration the profile's airframe drag takes to
hold against the mean wind plus a 3-sd gust, against the profile's acceleration limit; a wind
that takes all of it makes the mission NOT FLYABLE, naming the wind."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from chua_mission.check.report import Status
from chua_mission.check.static import _wind_check
from chua_mission.mission import mission_from_dict
from chua_mission.profiles import resolve_profile
from chua_mission.tomlfields import load_toml

ROOT = Path(__file__).resolve().parents[2]
TUNED = ROOT / "missions" / "sitl" / "1L2F-40m-tuned.toml"
AC = resolve_profile("arducopter-sitl")


def _mission(**wind):
    data = load_toml(TUNED)
    if wind:
        data["wind"] = wind
    return mission_from_dict(data, str(TUNED))


def test_calm_air_adds_no_check() -> None:
    assert _wind_check(_mission(), AC) is None


def test_holding_takes_the_drag_of_the_mean_wind_plus_three_sd() -> None:
    r = _wind_check(_mission(speed_m_s=3.0, from_deg=60.0, turbulence_m_s=1.0), AC)
    peak = 6.0
    assert r.value == pytest.approx(AC.air_drag_per_s * peak + AC.air_drag_per_m * peak ** 2)
    assert r.limit == AC.xy_acc_max and r.status is Status.PASS


def test_a_wind_the_vehicle_cannot_hold_in_fails_naming_it() -> None:
    r = _wind_check(_mission(speed_m_s=12.0, from_deg=60.0, turbulence_m_s=2.0), AC)
    assert r.status is Status.FAIL and r.value > r.limit
    assert "12 m/s from 60 deg, 2 m/s turbulence" in r.name
    assert "cannot hold in 12 m/s from 60 deg" in r.detail


def test_a_profile_without_drag_cannot_say() -> None:
    prof = dataclasses.replace(AC, air_drag_per_s=0.0, air_drag_per_m=0.0)
    r = _wind_check(_mission(speed_m_s=3.0), prof)
    assert r.status is Status.WARN and math.isnan(r.value)
    assert "no airframe drag" in r.detail


# -- the sampled-data ensembles flown in the wind ------------------------------------------

MARGIN = ROOT / "missions" / "sitl" / "1L2F-40m-margin.toml"


def _sampled(wind: dict | None, prof=AC) -> dict:
    from chua_mission.check.run import run_check

    data = load_toml(MARGIN)
    if wind:
        data["wind"] = wind
    report = run_check(mission_from_dict(data, str(MARGIN)), prof, trials=2)
    return {r.key: r for r in report.results if r.run == "sampled"}


@pytest.mark.slow
def test_the_sampled_run_holds_the_followers_against_the_wind() -> None:
    """6 m/s with 2 m/s of turbulence: the followers' thrust carries the drag (about
    0.8 m/s^2 more than in still air, and the gusts), ArduCopter's PID holds them: the run
    settles and the formation error stays within its budget."""
    calm, windy = _sampled(None), _sampled({"speed_m_s": 6.0, "from_deg": 60.0,
                                            "turbulence_m_s": 2.0})
    hold = AC.air_drag_per_s * 6.0 + AC.air_drag_per_m * 36.0
    assert windy["follower_acceleration"].value > calm["follower_acceleration"].value + \
        0.8 * hold
    assert windy["follower_acceleration"].status is not Status.FAIL
    assert windy["sampled_settles"].status is Status.PASS
    assert windy["stop_transient"].status is Status.PASS
    assert calm["sampled_settles"].value < windy["sampled_settles"].value


@pytest.mark.slow
def test_a_wind_that_saturates_the_followers_is_not_flyable_naming_it() -> None:
    r = _sampled({"speed_m_s": 14.0, "from_deg": 60.0})["follower_acceleration"]
    assert r.status is Status.FAIL and r.value > AC.xy_acc_max
    assert "followers flown in 14 m/s from 60 deg" in r.detail


def test_the_ensemble_push_is_the_drag_law_per_follower() -> None:
    import numpy as np

    from chua_mission.model.wind import EnsembleWind, Wind, drag_disturbance

    wind = Wind(speed_m_s=5.0, from_deg=30.0, turbulence_m_s=1.0, seed=3, shared=False)
    ens = EnsembleWind(wind, 0.08, 0.01, (2, 1, 3), 10.0)
    ens.step(0.02)
    w = np.arange(12, dtype=float).reshape(2, 1, 3, 2) / 5.0
    got = ens.push(w)
    assert got.shape == w.shape
    for j in range(6):
        t, f = divmod(j, 3)
        want = drag_disturbance(0.08, 0.01, tuple(w[t, 0, f]), tuple(ens.air[j]))
        assert tuple(got[t, 0, f]) == pytest.approx(want)
    shared = EnsembleWind(dataclasses.replace(wind, shared=True), 0.08, 0.01, (2, 1, 3), 10.0)
    assert len(shared.gusts) == 2 and shared.push(w).shape == w.shape
