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


def _row(prev, cur, dt, lim):
    from chua_mission.flight.vehicle.plausibility import row_bounds

    new = (*cur.pos, *cur.vel)
    if prev is not None and dt > 0 and math.isfinite(dt):
        return new + (*prev.pos, *prev.vel) + (dt, 1.0) + row_bounds(lim)
    return new + new + (1.0, 0.0) + row_bounds(lim)


@pytest.mark.parametrize("lim", [LIM, ProfileLimits(0.0, math.inf, 5.0, -1.0, margin=3.0),
                                 ProfileLimits(12.0, 3.0, 0.0, math.nan, pos_slack_m=0.0)])
def test_the_numpy_batch_passes_only_samples_the_rule_accepts(lim):
    """surely_plausible over thousands of samples scattered across every bound (and some
    non-finite ones, some without a previous sample): whatever it passes, plausible()
    accepts, and it passes nearly all of those plausible() accepts (only those within its
    rounding margin of a bound go back to the rule)."""
    import numpy as np

    from chua_mission.flight.vehicle.plausibility import surely_plausible

    rng = np.random.default_rng(7)
    cases = []
    for i in range(4000):
        prev = s(tuple(rng.normal(0, 50, 3)), tuple(rng.normal(0, 8, 3)))
        dt = float(rng.choice([DT, 0.1, 0.0, -0.02, math.inf]))
        dv = rng.normal(0, 1.0, 3) * rng.choice([0.01, 0.1, 1.0])
        vel = np.array(prev.vel) + dv
        pos = np.array(prev.pos) + (vel * (dt if math.isfinite(dt) else 1.0)
                                    + rng.normal(0, 1, 3) * rng.choice([0.01, 0.5, 2.0]))
        if i % 97 == 0:
            pos[i % 3] = math.nan
        if i % 89 == 0:
            vel[i % 3] = -math.inf
        cur = s(tuple(map(float, pos)), tuple(map(float, vel)))
        cases.append((None if i % 13 == 0 else prev, cur, dt))
    sure = surely_plausible(np.array([_row(p, c, dt, lim) for p, c, dt in cases]))
    rule = np.array([plausible(p, c, dt, lim) is None for p, c, dt in cases])
    assert not (sure & ~rule).any()
    assert 0 < rule.sum() and sure.sum() == rule.sum()  # none here within 1e-9 of a bound
    assert (~rule).sum() > 100  # the scatter crosses the bounds
