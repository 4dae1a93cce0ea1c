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
