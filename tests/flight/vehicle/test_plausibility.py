"""Telemetry plausibility against the vehicle profile's limits."""

from __future__ import annotations

import math

import pytest

from chua_mission.flight.vehicle.plausibility import ProfileLimits, TelemetrySample, plausible
from chua_mission.profiles import builtin_profile_path, load_profile

LIM = ProfileLimits(xy_vel_max=12.0, z_vel_max=3.0, xy_acc_max=5.0, z_acc_max=4.0)
DT = 0.02


def s(pos=(0.0, 0.0, 10.0), vel=(0.0, 0.0, 0.0)):
    return TelemetrySample(pos, vel)


def test_a_flight_at_the_limits_is_plausible():
    """A vehicle accelerating at a_max up to v_max and cruising: every sample accepted."""
    prev, p, v = None, [0.0, 0.0, 10.0], [0.0, 0.0, 0.0]
    for _ in range(2000):
        v[0] = min(v[0] + 5.0 * DT, 12.0)
        p[0] += v[0] * DT
        cur = s(tuple(p), tuple(v))
        assert plausible(prev, cur, DT, LIM) is None
        prev = cur


@pytest.mark.parametrize("pos,vel,words", [
    ((math.nan, 0.0, 10.0), (0.0, 0.0, 0.0), "non-finite position"),
    ((0.0, 0.0, 10.0), (0.0, math.inf, 0.0), "non-finite velocity"),
    ((-1.07e9, 0.0, 10.0), (0.0, 0.0, 0.0), "from the mission origin"),
    ((0.0, 0.0, 10.0), (30.0, 0.0, 0.0), "horizontal speed 30"),
    ((0.0, 0.0, 10.0), (0.0, 0.0, -7.0), "vertical speed 7"),
])
def test_a_single_impossible_sample_is_named(pos, vel, words):
    why = plausible(None, s(pos, vel), DT, LIM)
    assert why is not None and words in why


def test_a_position_jump_beyond_speed_and_acceleration_is_refused():
    prev = s((0.0, 0.0, 10.0), (10.0, 0.0, 0.0))
    # 10 m/s for 20 ms: 0.2 m (+ a_max dt^2/2); noise slack 1 m, margin 2 -> ~1.4 m
    assert plausible(prev, s((1.3, 0.0, 10.0), (10.0, 0.0, 0.0)), DT, LIM) is None
    why = plausible(prev, s((1.6, 0.0, 10.0), (10.0, 0.0, 0.0)), DT, LIM)
    assert why is not None and "horizontal position jumped 1.6 m" in why
    why = plausible(prev, s((0.2, 0.0, 12.0), (10.0, 0.0, 0.0)), DT, LIM)
    assert why is not None and "vertical position jumped" in why
    # a longer gap allows more, up to the speed limit
    assert plausible(prev, s((10.0, 0.0, 10.0), (10.0, 0.0, 0.0)), 1.0, LIM) is None
    assert plausible(prev, s((30.0, 0.0, 10.0), (10.0, 0.0, 0.0)), 1.0, LIM) is not None


def test_a_velocity_jump_beyond_acceleration_is_refused():
    prev = s(vel=(0.0, 0.0, 0.0))
    assert plausible(prev, s(vel=(0.6, 0.0, 0.0)), DT, LIM) is None  # 2*5*0.02 + 0.5 = 0.7
    why = plausible(prev, s(vel=(0.0, 0.8, 0.0)), DT, LIM)
    assert why is not None and "horizontal velocity jumped 0.8" in why


def test_no_limit_means_not_checked_but_finite_always_is():
    free = ProfileLimits(0.0, math.inf, 0.0, -1.0)
    assert plausible(s(), s((500.0, 0.0, 10.0), (900.0, 0.0, 0.0)), DT, free) is None
    assert plausible(s(), s((math.nan, 0.0, 10.0)), DT, free) is not None


def test_zero_or_bad_dt_checks_only_the_sample():
    far = s((50.0, 0.0, 10.0))
    assert plausible(s(), far, 0.0, LIM) is None
    assert plausible(s(), far, math.nan, LIM) is None
    assert plausible(s(), far, DT, LIM) is not None


def test_limits_from_a_shipped_profile():
    prof = load_profile(builtin_profile_path("px4-multicopter"))
    lim = ProfileLimits.from_profile(prof, margin=3.0)
    assert lim.xy_vel_max == prof.xy_vel_max and lim.margin == 3.0
    assert lim.z_vel_max == max(prof.z_vel_max_up, prof.z_vel_max_dn)


@pytest.mark.parametrize("kw", [{"margin": 0.5}, {"pos_slack_m": -1.0},
                                {"max_distance_m": math.nan}])
def test_bad_settings_are_named(kw):
    name = next(iter(kw))
    with pytest.raises(ValueError, match=name):
        ProfileLimits(1.0, 1.0, 1.0, 1.0, **kw)
