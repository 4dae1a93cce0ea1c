"""The emulator flies the identified response: the SITL step tests replayed."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from chua_mission.emulator.config import VehicleConfig
from chua_mission.emulator.dynamics import InnerLoop, Limits, PointMass
from chua_mission.emulator.vehicle import Vehicle
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.model.identify import FIT_DT, parse_steps, tolerance
from chua_mission.model.response import ResponseModel, simulate
from chua_mission.profiles import resolve_profile

VEHICLES = Path(__file__).resolve().parents[2] / "vehicles"
VEL, ACC, VELACC = 3527, 3135, 3079  # the step test's type_masks


def _setpoint(target, mask, vel, acc):
    msg = mav.MAVLink_set_position_target_local_ned_message(
        0, target, 1, mav.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, vel, 0, 0, acc, 0, 0, 0, 0)
    msg._header = mav.MAVLink_header(msg.id, 0, 0, 0, 255, 190)
    return msg


@pytest.mark.parametrize("name", ["px4-sih", "arducopter-sitl"])
def test_emulated_vehicle_reproduces_the_sitl_step_test(name):
    """A Vehicle with the identified profile, hovering at 10 m in OFFBOARD/GUIDED, is sent the
    step test's SET_POSITION_TARGET_LOCAL_NED stream at 50 Hz: every measured sample within
    max(10 % of the measured speed, 0.2 m/s)."""
    prof = resolve_profile(name)
    series = parse_steps((VEHICLES / prof.response_data).read_text())
    sp = series.setpoints(FIT_DT)
    v = Vehicle(VehicleConfig(profile=prof, start_mode="offboard", period_s=FIT_DT,
                              initial_position_ned=(0.0, 0.0, -10.0),
                              initial_velocity_ned=(float(series.v[0]), 0.0, 0.0)))
    vx = np.empty(sp.vsp.size)
    for i in range(sp.vsp.size):
        if not sp.has_v[i]:
            msg = _setpoint(v.system_id, ACC, 0.0, sp.asp[i])
        elif sp.asp[i] != 0.0:
            msg = _setpoint(v.system_id, VELACC, sp.vsp[i], sp.asp[i])
        else:
            msg = _setpoint(v.system_id, VEL, sp.vsp[i], 0.0)
        v.receive(msg, i * FIT_DT)
        v.step()
        vx[i] = v.velocity_ned[0]
    pred = vx[np.round(series.t / FIT_DT).astype(int)]
    err = np.abs(pred - series.v)
    bad = np.flatnonzero(err > tolerance(series.v))
    assert bad.size == 0, [(series.phase[i], series.phase_t[i], series.v[i], pred[i])
                           for i in bad]
    assert abs(v.position_ned[2] + 10.0) < 0.05  # the altitude loop held


@pytest.mark.parametrize(("ki", "lag", "jerk"), [(0.0, 0.0, 6.0), (0.35, 0.0, 6.0),
                                                 (0.35, 0.15, 6.0), (0.0, 0.15, math.inf)])
def test_inner_loop_steps_exactly_as_the_model(ki, lag, jerk):
    """The emulator's loop and the fitted model agree step for step, with and without the
    velocity integral (which restarts with every velocity phase) and the tilt's lag."""
    m = ResponseModel(0.1, 2.5, 0.4, 0.9, 0.8, 2.0, jerk, acceleration_drag_per_s=1.3,
                      velocity_loop_integral_gain=ki, acceleration_lag_s=lag)
    rng = np.random.default_rng(3)
    K = 300
    vsp = np.repeat(rng.uniform(-2, 2, K // 30), 30)
    asp = np.repeat(rng.uniform(-1, 1, K // 30), 30)
    has_v = np.repeat(rng.random(K // 30) > 0.3, 30)
    from chua_mission.model.response import Setpoints

    ref = simulate(m.as_vector()[None], Setpoints(0.02, vsp, asp, has_v), 0.0)[:, 0]
    loop = InnerLoop(m, 0.02)
    body = PointMass((0, 0, -5), (0, 0, 0))
    got = []
    for i in range(K):
        an, ae = loop.horizontal(vsp[i] if has_v[i] else None, 0.0, asp[i], 0.0, body.v)
        body.step_acceleration(an, ae, 0.0, 0.02, Limits())
        got.append(body.v[0])
    np.testing.assert_allclose(got, ref, atol=1e-12)


@pytest.mark.parametrize("f_hz", [1.0, 3.3])
def test_the_lag_attenuates_a_sine_as_a_first_order(f_hz):
    """An acceleration-only sine through the lag of 0.15 s: the velocity's amplitude is the
    drag-free integral's times 1 / sqrt(1 + (w T)^2), its phase lags by atan(w T) more (the
    Euler step's own error: under 2 % in gain, a step's phase w dt)."""
    from chua_mission.model.response import Setpoints

    dt, T, w = 0.002, 0.15, 2 * math.pi * f_hz
    t = np.arange(0.0, 6.0, dt)
    asp = np.cos(w * t)
    m = ResponseModel(velocity_loop_gain=1.0, acceleration_lag_s=T)
    v = simulate(m.as_vector()[None], Setpoints(dt, np.zeros_like(t), asp,
                                                np.zeros_like(t, dtype=bool)), 0.0)[:, 0]
    late = t > 3.0
    M = np.c_[np.cos(w * t[late]), np.sin(w * t[late]), np.ones(late.sum())]
    c, s_, _ = np.linalg.lstsq(M, v[late], rcond=None)[0]
    gain = math.hypot(c, s_) * w  # the lag-free velocity's amplitude is 1 / w
    lag = math.atan2(-c, s_)  # phase behind sin(w t), the lag-free velocity
    assert gain == pytest.approx(1.0 / math.hypot(1.0, w * T), rel=0.02)
    assert lag == pytest.approx(math.atan(w * T), abs=w * dt + 0.01)


def test_dead_time_delays_the_response():
    loop = InnerLoop(ResponseModel(dead_time_s=0.1, velocity_loop_gain=5.0), 0.02)
    out = [loop.horizontal(1.0, 0.0, 0.0, 0.0, [0.0, 0.0, 0.0])[0] for _ in range(6)]
    assert out[:5] == [0.0] * 5 and out[5] == pytest.approx(5.0)
