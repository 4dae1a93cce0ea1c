"""The check knows the mission's [wind]: the lean the profile's airframe drag takes to hold
against the mean wind plus a 3-sd gust, against what the autopilot's lean-angle limit gives (g
tan(tilt)); a wind that takes all of it makes the mission NOT FLYABLE, naming the wind it
holds; the laws' own commands stay within xy_acc_max."""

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


def _hold(prof, peak: float) -> float:
    return prof.air_drag_per_s * peak + prof.air_drag_per_m * peak ** 2


def test_holding_takes_the_drag_of_the_mean_wind_plus_three_sd() -> None:
    r = _wind_check(_mission(speed_m_s=3.0, from_deg=60.0, turbulence_m_s=1.0), AC)
    assert r.value == pytest.approx(_hold(AC, 6.0))
    # ArduCopter's ANGLE_MAX 3000 cd: the lean limit, not the setpoints' xy_acc_max
    assert r.limit == pytest.approx(9.80665 * math.tan(math.radians(30.0)))
    assert r.status is Status.PASS, r.detail


def test_a_wind_the_vehicle_cannot_hold_in_fails_naming_the_wind_it_holds() -> None:
    r = _wind_check(_mission(speed_m_s=7.0, from_deg=60.0, turbulence_m_s=2.0), AC)
    assert r.status is Status.FAIL and r.value > r.limit
    assert "7 m/s from 60 deg, 2 m/s turbulence" in r.name
    assert "cannot hold in 7 m/s from 60 deg" in r.detail
    held = float(r.detail.split("it holds ")[1].split(" m/s")[0])
    assert _hold(AC, held) == pytest.approx(r.limit, abs=0.05)  # the airspeed it holds
    assert f"a mean wind up to {held - 6.0:.1f} m/s with 2 m/s turbulence" in r.detail


def test_a_larger_lean_limit_holds_it() -> None:
    """The same wind with ANGLE_MAX 45 deg (a parameter of the profile), or PSC_ANGLE_MAX,
    or the profile's own tilt_max_deg: g tan 45 = 9.8 m/s^2 holds the 13 m/s peak."""
    mission = _mission(speed_m_s=7.0, from_deg=60.0, turbulence_m_s=2.0)
    for prof in (dataclasses.replace(AC, parameters={**AC.parameters, "ANGLE_MAX": 4500.0}),
                 dataclasses.replace(AC, parameters={**AC.parameters, "PSC_ANGLE_MAX": 45.0}),
                 dataclasses.replace(AC, tilt_max_deg=45.0)):
        r = _wind_check(mission, prof)
        assert r.limit == pytest.approx(9.80665) and r.status is not Status.FAIL, r.detail


def test_less_than_the_setpoints_limit_left_warns() -> None:
    """What the hold leaves is less than xy_acc_max: WARN (the sampled run measures what the
    laws command on top of it)."""
    r = _wind_check(_mission(speed_m_s=5.0, from_deg=60.0, turbulence_m_s=1.0), AC)
    assert r.limit - r.value < AC.xy_acc_max < r.limit
    assert r.status is Status.WARN and "it holds" in r.detail


def test_the_tilt_limit_comes_from_the_profile_or_the_autopilot() -> None:
    from chua_mission.profiles import lean_authority, tilt_limit_deg

    assert tilt_limit_deg(resolve_profile("ardupilot-copter")) == 30.0  # ArduCopter's default
    assert tilt_limit_deg(resolve_profile("px4-sih")) == 45.0  # MPC_TILTMAX_AIR's default
    px4 = resolve_profile("px4-sih")
    assert tilt_limit_deg(dataclasses.replace(px4, parameters={"MPC_TILTMAX_AIR": 35.0})) == 35
    assert tilt_limit_deg(resolve_profile("emulated-ideal")) is None
    assert lean_authority(resolve_profile("emulated-ideal")) is None


def test_a_bad_tilt_limit_is_refused_naming_it(tmp_path) -> None:
    from chua_mission.errors import ConfigError
    from chua_mission.profiles import builtin_profile_path, load_profile

    text = builtin_profile_path("arducopter-sitl").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("[limits]\n", "[limits]\ntilt_max_deg = 95\n", 1))
    with pytest.raises(ConfigError, match="tilt_max_deg.*95.*< 90"):
        load_profile(bad)
    good = tmp_path / "good.toml"
    good.write_text(text.replace("[limits]\n", "[limits]\ntilt_max_deg = 40\n", 1))
    assert load_profile(good).tilt_max_deg == 40.0


@pytest.mark.slow
def test_a_mission_that_cannot_hold_is_not_flyable() -> None:
    from chua_mission.check.run import run_check

    data = load_toml(TUNED)
    data["wind"] = {"speed_m_s": 7.0, "from_deg": 60.0, "turbulence_m_s": 2.0}
    report = run_check(mission_from_dict(data, str(TUNED)), AC, trials=1)
    assert not report.ok
    wind = report.get("wind")
    assert wind.status is Status.FAIL and "it holds" in wind.detail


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
    """3 m/s with 1 m/s of turbulence: the followers' lean carries the drag (about
    the mean wind's hold more than in still air, and the gusts), ArduCopter's PID holds them:
    the run settles, the formation error stays within its budget, and the laws' own command
    stays what it was in still air."""
    calm, windy = _sampled(None), _sampled({"speed_m_s": 3.0, "from_deg": 60.0,
                                            "turbulence_m_s": 1.0})
    hold = _hold(AC, 3.0)
    assert "follower_lean" not in calm
    assert windy["follower_lean"].value > calm["follower_acceleration"].value + 0.8 * hold
    assert windy["follower_lean"].status is not Status.FAIL
    assert windy["follower_lean"].limit == pytest.approx(9.80665 * math.tan(math.radians(30)))
    assert windy["follower_acceleration"].value < calm["follower_acceleration"].value + 0.5
    assert windy["sampled_settles"].status is Status.PASS
    assert windy["stop_transient"].status is Status.PASS
    assert calm["sampled_settles"].value < windy["sampled_settles"].value


@pytest.mark.slow
def test_a_wind_that_saturates_the_followers_lean_is_not_flyable_naming_it() -> None:
    r = _sampled({"speed_m_s": 11.0, "from_deg": 60.0})["follower_lean"]
    assert r.status is Status.FAIL and r.value > r.limit
    assert "followers flown in 11 m/s from 60 deg" in r.detail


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
