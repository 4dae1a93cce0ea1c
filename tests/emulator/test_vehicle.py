"""Sans-IO tests of the emulated vehicle: dynamics, type_mask rules, modes, flavours, config."""

from __future__ import annotations

import math

import pytest
from conftest import ACC_ONLY, NAN, POS_ONLY, VEL_ONLY

from chua_mission.emulator.config import VehicleConfig
from chua_mission.emulator.dynamics import Limits, PointMass
from chua_mission.emulator.fleet_file import load_fleet
from chua_mission.emulator.setpoints import STOP, classify_ardupilot, classify_px4
from chua_mission.emulator.vehicle import AP_GUIDED, PX4_OFFBOARD, Vehicle, px4_custom_mode
from chua_mission.errors import ConfigError
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.profiles import builtin_profile_path, load_profile

PX4 = load_profile(builtin_profile_path("px4-multicopter"))
AP = load_profile(builtin_profile_path("ardupilot-copter"))
IDEAL = load_profile(builtin_profile_path("emulated-ideal"))


class _Src:
    """Give a message a source system/component as if decoded from a client."""


def from_client(msg, sysid: int = 255, compid: int = 190):
    msg._header = mav.MAVLink_header(msg.id, 0, 0, 0, sysid, compid)
    return msg


def sp(target: int, mask: int, pos=(0, 0, 0), vel=(0, 0, 0), acc=(0, 0, 0), frame=1):
    return from_client(mav.MAVLink_set_position_target_local_ned_message(
        0, target, 1, frame, mask, *pos, *vel, *acc, 0.0, 0.0))


def cmd(target: int, command: int, *params, confirmation=0):
    p = list(params) + [NAN] * (7 - len(params))
    return from_client(mav.MAVLink_command_long_message(target, 1, command, confirmation, *p))


def acks(v: Vehicle):
    return [m for m in v.take() if m.get_type() == "COMMAND_ACK"]


# ---------------------------------------------------------------------------------- dynamics
def test_acceleration_step_is_the_exact_double_integrator():
    b = PointMass((1.0, 2.0, -3.0), (0.5, -0.25, 0.0))
    b.step_acceleration(0.3, -0.2, 0.1, 0.1, Limits())
    assert b.p == pytest.approx([1.0 + 0.05 + 0.5 * 0.3 * 0.01, 2.0 - 0.025 - 0.5 * 0.2 * 0.01,
                                 -3.0 + 0.5 * 0.1 * 0.01], abs=1e-15)
    assert b.v == pytest.approx([0.53, -0.27, 0.01], abs=1e-15)


def test_saturation_at_profile_limits():
    lim = Limits(xy_vel_max=2.0, z_vel_max_up=1.0, z_vel_max_dn=0.5, xy_acc_max=1.0,
                 z_acc_max=1.0)
    b = PointMass((0, 0, -10), (0, 0, 0))
    b.step_acceleration(3.0, 4.0, 0.0, 0.1, lim)  # |a| = 5 -> 1 along (0.6, 0.8)
    assert b.a[:2] == pytest.approx([0.6, 0.8])
    b.step_velocity(30.0, 40.0, -5.0, 0.1, lim)
    assert math.hypot(b.v[0], b.v[1]) == pytest.approx(2.0) and b.v[2] == -1.0
    b.step_velocity(0.0, 0.0, 5.0, 0.1, lim)
    assert b.v[2] == 0.5


def test_ground_stops_descent():
    b = PointMass((0, 0, -0.01), (0, 0, 1.0))
    b.step_velocity(0, 0, 1.0, 0.1, Limits())
    assert b.p[2] == 0.0 and b.v[2] == 0.0


# ---------------------------------------------------------------------------------- type_mask
@pytest.mark.parametrize("mask,kind", [
    (POS_ONLY, "position"), (VEL_ONLY, "velocity"), (ACC_ONLY, "acceleration"),
    (0b110111000000, "position+velocity"), (0b110000000000, "position+velocity+acceleration"),
    (0b110000000111, "velocity+acceleration"),
])
def test_px4_accepts_its_combinations(mask, kind):
    assert classify_px4(sp(1, mask)).kind == kind


def test_px4_rejects_force_unpaired_xy_missing_axis_and_other_frames():
    assert classify_px4(sp(1, ACC_ONLY | 512)) is None
    assert classify_px4(sp(1, VEL_ONLY | 8)) is None  # vx ignored, vy used
    assert classify_px4(sp(1, 0b111111111111)) is None
    assert classify_px4(sp(1, VEL_ONLY, frame=mav.MAV_FRAME_BODY_NED)) is None
    # velocity in x, y with position z is a valid PX4 mix
    assert classify_px4(sp(1, 0b110111100011)).kind == "mixed"


def test_ardupilot_needs_all_three_axes_else_stops():
    assert classify_ardupilot(sp(1, VEL_ONLY)).kind == "velocity"
    assert classify_ardupilot(sp(1, ACC_ONLY)).kind == "acceleration"
    assert classify_ardupilot(sp(1, 0b110111100011)) is STOP  # vz as position: partial
    assert classify_ardupilot(sp(1, 0b110000111000)) is STOP  # position + acceleration


# ---------------------------------------------------------------------------------- modes
def stream(v: Vehicle, n: int, mask=VEL_ONLY, every: int = 1, **kw):
    for k in range(n):
        if k % every == 0:
            v.receive(sp(v.system_id, mask, **kw), 0.0)
        v.step()


# PX4's OFFBOARD entry rule (a setpoint within COM_OF_LOSS_T): test_flavours.py


def test_px4_offboard_loss_goes_to_hold_after_com_of_loss_t():
    v = Vehicle(VehicleConfig(profile=PX4, start_mode="offboard",
                              initial_position_ned=(0, 0, -5)))
    stream(v, 10)
    for _ in range(50):
        v.step()
    assert v.mode == "offboard"  # last setpoint at t = 0.18 s; checked at 1.18 s: age 1.0 s
    v.step()  # checked at 1.20 s: age 1.02 s > COM_OF_LOSS_T
    assert v.mode == "hold" and v.custom_mode == px4_custom_mode(4, 3)
    assert v.counters.offboard_losses == 1


def test_messages_for_other_systems_are_ignored():
    v = Vehicle(VehicleConfig(system_id=2, profile=PX4))
    v.receive(cmd(3, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1), 0.0)
    assert not v.armed and not acks(v) and v.counters.ignored_other_target == 1
    v.receive(cmd(0, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1), 0.0)  # broadcast
    assert v.armed


def test_command_retry_is_not_executed_twice():
    v = Vehicle(VehicleConfig(profile=PX4))
    v.receive(cmd(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1), 0.0)
    v.receive(cmd(1, mav.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, 488.0 + 10.0), 0.0)
    for _ in range(100):
        v.step()
    z = v.position_ned[2]
    # a retry of the takeoff (confirmation 1) must not restart it from here
    v.take()
    v.receive(cmd(1, mav.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, 488.0 + 10.0, confirmation=1), 0.0)
    assert acks(v)[0].result == mav.MAV_RESULT_ACCEPTED
    assert v.counters.command_duplicates == 1 and v.target[2] == -10.0 and z < -1.0


def test_unused_params_are_nan_and_unknown_commands_unsupported():
    v = Vehicle(VehicleConfig(profile=PX4))
    v.receive(cmd(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1), 0.0)  # params 2..7 NaN
    assert acks(v)[0].result == mav.MAV_RESULT_ACCEPTED
    v.receive(cmd(1, mav.MAV_CMD_DO_FLIGHTTERMINATION, 1), 0.0)
    assert acks(v)[0].result == mav.MAV_RESULT_UNSUPPORTED


def test_command_int_takeoff():
    v = Vehicle(VehicleConfig(profile=PX4))
    v.receive(cmd(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1), 0.0)
    v.receive(from_client(mav.MAVLink_command_int_message(
        1, 1, 0, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, NAN, NAN, NAN, NAN, 0, 0, 498.0)), 0.0)
    assert acks(v)[-1].result == mav.MAV_RESULT_ACCEPTED and v.target[2] == -10.0


def test_set_message_interval_changes_stream_rate():
    v = Vehicle(VehicleConfig(profile=PX4))
    v.receive(cmd(1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 32, 20000), 0.0)
    v.receive(cmd(1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1), 0.0)
    v.take()
    for _ in range(50):
        v.step()
    out = [m.get_type() for m in v.take()]
    assert out.count("LOCAL_POSITION_NED") == 50 and out.count("ATTITUDE") == 0
    assert out.count("GLOBAL_POSITION_INT") == 11  # default 10 Hz: t = 0.02, 0.1, ..., 1.0


def test_px4_companion_streams_are_off_until_asked_and_agree_with_the_state():
    """PX4 SIH's companion instance streams five attitude/target/servo messages at 50 Hz
    (measured on an agent's link); the emulator sends them only when asked for."""
    from chua_mission.emulator.telemetry import PX4_COMPANION_STREAMS_HZ

    def types(v, steps=50):
        v.take()
        for _ in range(steps):
            v.step()
        return [m for m in v.take()]

    quiet = types(Vehicle(VehicleConfig(profile=PX4, start_mode="offboard")))
    assert not {m.get_type() for m in quiet} & (set(PX4_COMPANION_STREAMS_HZ) - {"ATTITUDE"})
    v = Vehicle(VehicleConfig(profile=PX4, start_mode="offboard", period_s=0.02,
                              stream_rates_hz=PX4_COMPANION_STREAMS_HZ))
    stream(v, 25, mask=ACC_ONLY, acc=(2.0, 0.0, 0.0))  # tilt the body: pitch forward
    v.take()
    stream(v, 50, mask=ACC_ONLY, acc=(2.0, 0.0, 0.0))
    out = v.take()
    for name in PX4_COMPANION_STREAMS_HZ:
        assert sum(m.get_type() == name for m in out) == 50, name  # 50 Hz over 1 s
    att = next(m for m in reversed(out) if m.get_type() == "ATTITUDE")
    q = next(m for m in reversed(out) if m.get_type() == "ATTITUDE_QUATERNION")
    # the quaternion is the same attitude: pitch = asin(2 (w y - z x)) for ZYX angles
    assert math.isclose(math.asin(2 * (q.q1 * q.q3 - q.q4 * q.q2)), att.pitch, abs_tol=1e-6)
    assert math.isclose(q.q1 ** 2 + q.q2 ** 2 + q.q3 ** 2 + q.q4 ** 2, 1.0, rel_tol=1e-6)
    assert att.pitch < -0.05  # accelerating north pitches the nose down


def test_kinematic_profile_follows_velocity_exactly():
    v = Vehicle(VehicleConfig(profile=IDEAL, start_mode="offboard", period_s=0.01,
                              initial_position_ned=(0, 0, -2)))
    stream(v, 100, vel=(1.5, -0.5, 0.0))
    assert v.position_ned == pytest.approx((1.5, -0.5, -2.0), abs=1e-12)
    assert v.velocity_ned == (1.5, -0.5, 0.0)


def test_latency_delays_setpoints_by_whole_periods():
    v = Vehicle(VehicleConfig(profile=IDEAL, start_mode="offboard", latency_s=0.1,
                              initial_position_ned=(0, 0, -2)))
    stream(v, 5, vel=(1.0, 0.0, 0.0))
    assert v.position_ned[0] == 0.0  # 5 periods of 20 ms = the latency
    stream(v, 1, vel=(1.0, 0.0, 0.0))
    assert v.position_ned[0] == pytest.approx(0.02)


def test_noise_is_seeded():
    def positions(seed):
        v = Vehicle(VehicleConfig(profile=PX4, position_noise_m=0.1, seed=seed,
                                  stream_rates_hz={"LOCAL_POSITION_NED": 50.0}))
        for _ in range(10):
            v.step()
        return [m.x for m in v.take() if m.get_type() == "LOCAL_POSITION_NED"]

    assert positions(1) == positions(1) != positions(2)
    assert 0 < max(abs(x) for x in positions(1)) < 1.0


def test_param_set_changes_the_limit():
    v = Vehicle(VehicleConfig(profile=PX4, start_mode="offboard",
                              initial_position_ned=(0, 0, -5)))
    v.receive(from_client(mav.MAVLink_param_set_message(1, 1, b"MPC_XY_VEL_MAX", 1.0, 9)), 0.0)
    stream(v, 200, vel=(5.0, 0.0, 0.0))
    assert v.velocity_ned[0] == pytest.approx(1.0)


# ---------------------------------------------------------------------------------- ArduPilot
def test_ardupilot_flavour_guided_takeoff_and_guid_timeout():
    v = Vehicle(VehicleConfig(profile=AP))
    hb = v._heartbeat()
    assert hb.autopilot == mav.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.custom_mode == 0
    v.receive(cmd(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1), 0.0)
    v.receive(cmd(1, mav.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, 5.0), 0.0)
    assert acks(v)[-1].result == mav.MAV_RESULT_TEMPORARILY_REJECTED  # GUIDED only
    v.receive(cmd(1, mav.MAV_CMD_DO_SET_MODE, 1, AP_GUIDED), 0.0)  # no stream needed
    v.receive(cmd(1, mav.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, 5.0), 0.0)  # relative altitude
    assert acks(v)[-1].result == mav.MAV_RESULT_ACCEPTED and v.custom_mode == AP_GUIDED
    for _ in range(1500):
        v.step()
        if v.mode == "offboard":
            break
    assert v.position_ned[2] == pytest.approx(-5.0, abs=0.05)
    stream(v, 100, vel=(1.0, 0.0, 0.0))
    assert v.velocity_ned[0] > 0.9
    for _ in range(140):  # GUID_TIMEOUT = 3 s: still flying the target at 2.8 s
        v.step()
    assert v.setpoint.kind == "velocity"
    for _ in range(20):  # at 3.2 s it has stopped, and stays in GUIDED
        v.step()
    assert v.setpoint.kind == "stop" and v.mode == "offboard" and v.custom_mode == AP_GUIDED
    for _ in range(300):
        v.step()
    assert abs(v.velocity_ned[0]) < 0.05


def test_ardupilot_partial_mask_stops_the_vehicle():
    v = Vehicle(VehicleConfig(profile=AP, start_mode="offboard", initial_position_ned=(0, 0, -5),
                              initial_velocity_ned=(2.0, 0.0, 0.0)))
    stream(v, 200, mask=0b110111100011, vel=(2.0, 0.0, 0.0))
    assert abs(v.velocity_ned[0]) < 0.05 and v.counters.setpoints_rejected == 200


# ---------------------------------------------------------------------------------- config
def test_config_errors_name_field_value_and_rule():
    with pytest.raises(ConfigError, match="system_id = 0"):
        VehicleConfig(system_id=0)
    with pytest.raises(ConfigError, match="initial_position_ned"):
        VehicleConfig(initial_position_ned=(0, 0, -5))  # landed in the air
    with pytest.raises(ConfigError, match="start_mode"):
        VehicleConfig(start_mode="flying")


def test_fleet_file(tmp_path):
    f = tmp_path / "fleet.toml"
    f.write_text("""
[defaults]
profile = "px4-multicopter"
start_mode = "hold"
initial_position_ned = [0.0, 0.0, -10.0]
[[vehicle]]
[[vehicle]]
flavour = "ardupilot"
profile = "ardupilot-copter"
initial_velocity_ned = [1.0, 0.0, 0.0]
faults = ["command=fail-once@400", "loss=10"]
streams = { LOCAL_POSITION_NED = 50.0 }
""")
    a, b = load_fleet(f)
    assert (a.system_id, b.system_id) == (1, 2)
    assert b.resolved_flavour == "ardupilot" and b.faults.link_loss == 0.1
    assert b.stream_rates_hz["LOCAL_POSITION_NED"] == 50.0
    f.write_text("[[vehicle]]\nstart_mode = 'hold'\nperiod_s = -1.0\n")
    with pytest.raises(ConfigError, match=r"vehicle\[0\].period_s = -1.0: must be > 0"):
        load_fleet(f)


def test_global_position_agrees_with_frames_everywhere_along_a_flight():
    from chua_mission.mavlink import frames

    v = Vehicle(VehicleConfig(profile=IDEAL, start_mode="offboard", home=(47.4, 8.5, 488.0),
                              initial_position_ned=(0, 0, -10),
                              stream_rates_hz={"GLOBAL_POSITION_INT": 50.0}))
    worst = [0, 0, 0]
    for k in range(600):  # 12 s at up to 40 m/s: about 400 m, many reference moves
        v.receive(sp(1, VEL_ONLY, vel=(30.0, -25.0 + k * 0.05, -0.5)), 0.0)
        v.step()
        g = [m for m in v.take() if m.get_type() == "GLOBAL_POSITION_INT"][-1]
        lat, lon, alt = frames.ned_to_geodetic(v.position_ned, v.home)
        worst = [max(worst[0], abs(g.lat - round(lat * 1e7))),
                 max(worst[1], abs(g.lon - round(lon * 1e7))),
                 max(worst[2], abs(g.alt - round(alt * 1000)))]
    assert v.position_ned[0] > 300
    assert worst[0] <= 1 and worst[1] <= 1 and worst[2] <= 1  # rounding of degE7 and mm


def test_shipped_fleet_file_loads():
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "vehicles" / "fleets" / "emulated-mixed.toml"
    a, b, c = load_fleet(path)
    assert [x.system_id for x in (a, b, c)] == [1, 2, 3]
    assert b.start_mode == "hold" and b.faults.command == "fail-once"
    assert b.faults.command_ids == (176,) and c.resolved_flavour == "ardupilot"
    assert a.stream_rates_hz["LOCAL_POSITION_NED"] == 50.0


def test_commands_with_bad_numbers_are_denied_not_crashing():
    v = Vehicle(VehicleConfig(profile=PX4, start_mode="hold", initial_position_ned=(0, 0, -5)))
    v.receive(cmd(1, mav.MAV_CMD_SET_MESSAGE_INTERVAL, NAN, 20000), 0.0)
    v.receive(cmd(1, mav.MAV_CMD_DO_SET_MODE, math.inf, 6), 0.0)
    v.receive(cmd(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, NAN), 0.0)  # not a disarm
    assert [a.result for a in acks(v)] == [mav.MAV_RESULT_DENIED] * 3
    assert v.armed and v.mode == "hold"


def test_forced_mode_and_disarm_show_in_the_heartbeat():
    v = Vehicle(VehicleConfig(profile=PX4, start_mode="offboard", initial_position_ned=(0, 0, -5)))
    assert v._heartbeat().custom_mode == PX4_OFFBOARD
    v.force_mode("hold")
    assert v._heartbeat().custom_mode == px4_custom_mode(4, 3)
    v.force_disarm()
    assert not v._heartbeat().base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED
    with pytest.raises(ValueError, match="mode"):
        v.force_mode("acro")


def test_the_position_gain_parameter_sets_the_horizontal_position_loop():
    """PX4 MPC_XY_P: the emulator's horizontal position loop gain, from the profile's
    [tuning] at start and from a PARAM_SET at once (vertical keeps K_P); without it, K_P."""
    from dataclasses import replace

    from chua_mission.emulator.control import K_P

    def first_velocity(profile, param=None):
        v = Vehicle(VehicleConfig(profile=profile, start_mode="offboard",
                                  initial_position_ned=(0, 0, -2)))
        if param is not None:
            v.receive(from_client(mav.MAVLink_param_set_message(1, 1, b"MPC_XY_P", param, 9)),
                      0.0)
        stream(v, 1, mask=POS_ONLY, pos=(2.0, -1.0, -3.0))  # kinematic: v = the command
        return v.velocity_ned

    assert first_velocity(IDEAL) == pytest.approx((2.0 * K_P, -1.0 * K_P, -K_P))
    tuned = replace(IDEAL, tuning={"MPC_XY_P": 1.8})
    assert first_velocity(tuned) == pytest.approx((3.6, -1.8, -K_P))
    assert first_velocity(tuned, 0.5) == pytest.approx((1.0, -0.5, -K_P))
    assert first_velocity(tuned, -1.0) == pytest.approx((3.6, -1.8, -K_P))  # refused: <= 0


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_a_sensor_failsafe_says_so_lands_and_on_px4_refuses_mode_changes(flavour):
    """What PX4 SIH did when an instance's simulated sensors stalled just after takeoff."""
    v = Vehicle(VehicleConfig(profile=PX4, flavour=flavour, start_mode="hold",
                              initial_position_ned=(0, 0, -0.5)))
    assert v._heartbeat().system_status == mav.MAV_STATE_ACTIVE
    v.force_failsafe()
    texts = [m for m in v.take() if m.get_type() == "STATUSTEXT"]
    assert [t.severity for t in texts] == [mav.MAV_SEVERITY_CRITICAL] * 2
    assert texts[-1].text == "Failsafe activated"
    assert v._heartbeat().system_status == mav.MAV_STATE_CRITICAL
    assert v.mode == "land" and v.armed
    v.receive(cmd(1, mav.MAV_CMD_DO_SET_MODE, 1.0, 4.0, 3.0), 0.0)  # AUTO.LOITER / STABILIZE
    want = mav.MAV_RESULT_TEMPORARILY_REJECTED if flavour == "px4" else mav.MAV_RESULT_ACCEPTED
    assert [a.result for a in acks(v)] == [want]
