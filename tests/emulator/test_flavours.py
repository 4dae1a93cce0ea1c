"""Sans-IO tests: the PX4 and ArduPilot flavours answer as the real autopilots did in SITL
(docs/fly.md, 'PX4 and ArduPilot differences', and ArduPilot's mission code)."""

from __future__ import annotations

import math

import pytest
from conftest import NAN, VEL_ONLY, cmd, from_client

from chua_mission.emulator.config import FaultConfig, VehicleConfig, parse_fault
from chua_mission.emulator.vehicle import (
    AP_BRAKE,
    AP_GUIDED,
    AP_LOITER,
    PX4_HOLD,
    PX4_OFFBOARD,
    Vehicle,
)
from chua_mission.errors import ConfigError
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.mavlink.mission_item import MissionItem
from chua_mission.profiles import builtin_profile_path, load_profile

PX4 = load_profile(builtin_profile_path("px4-multicopter"))
AP = load_profile(builtin_profile_path("ardupilot-copter"))
HOME = (47.397742, 8.545594, 488.0)
LPN = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
SMI = mav.MAV_CMD_SET_MESSAGE_INTERVAL



def sp(mask: int = VEL_ONLY, vel=(0.0, 0.0, 0.0)):
    return from_client(mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask, 0, 0, 0, *vel, 0, 0, 0, 0.0, 0.0))


def ack_of(v: Vehicle, msg) -> int | None:
    v.receive(msg, 0.0)
    acks = [m.result for m in v.take() if m.get_type() == "COMMAND_ACK"]
    return acks[-1] if acks else None


def run(v: Vehicle, seconds: float, every: int = 0, **kw) -> None:
    """Step ``seconds`` of vehicle time, a setpoint every ``every`` periods (0: none)."""
    for k in range(int(round(seconds / v.dt))):
        if every and k % every == 0:
            v.receive(sp(**kw), 0.0)
        v.step()


# --------------------------------------------------------------- SET_MESSAGE_INTERVAL params
def test_ardupilot_set_message_interval_denies_nonzero_or_nan_param3():
    v = Vehicle(VehicleConfig(profile=AP))
    before = v.intervals[LPN]
    assert ack_of(v, cmd(SMI, LPN, 20000, NAN, NAN, NAN, NAN, NAN)) == mav.MAV_RESULT_DENIED
    assert ack_of(v, cmd(SMI, LPN, 20000, NAN)) == mav.MAV_RESULT_DENIED
    assert ack_of(v, cmd(SMI, LPN, 20000, 1.0)) == mav.MAV_RESULT_DENIED
    assert v.intervals[LPN] == before  # rate unchanged
    # param4..7 are ignored: NaN there is fine
    assert ack_of(v, cmd(SMI, LPN, 20000, 0.0, NAN, NAN, NAN, NAN)) == mav.MAV_RESULT_ACCEPTED
    assert v.intervals[LPN] == pytest.approx(0.02)


def test_px4_accepts_nan_in_unused_set_message_interval_params():
    v = Vehicle(VehicleConfig(profile=PX4))
    assert ack_of(v, cmd(SMI, LPN, 20000, NAN, NAN, NAN, NAN, NAN)) == mav.MAV_RESULT_ACCEPTED
    assert v.intervals[LPN] == pytest.approx(0.02)


def test_px4_heartbeat_interval_cannot_be_set():
    v = Vehicle(VehicleConfig(profile=PX4))
    assert ack_of(v, cmd(SMI, mav.MAVLINK_MSG_ID_HEARTBEAT, 100000)) == mav.MAV_RESULT_FAILED
    v.take()
    run(v, 1.9)
    assert [m.get_type() for m in v.take()].count("HEARTBEAT") == 2  # still 1 Hz


def test_ardupilot_fpe_trap_fault_silences_the_vehicle():
    assert parse_fault("fpe=trap").fpe_trap and not parse_fault("fpe=off").fpe_trap
    with pytest.raises(ConfigError, match="fpe=maybe"):
        parse_fault("fpe=maybe")
    v = Vehicle(VehicleConfig(profile=AP, faults=FaultConfig(fpe_trap=True)))
    assert ack_of(v, cmd(SMI, LPN, 20000, 0.0, NAN)) == mav.MAV_RESULT_ACCEPTED  # not compared
    assert ack_of(v, cmd(SMI, LPN, 20000, NAN)) is None  # no ACK: the process is gone
    run(v, 2.0)
    assert v.crashed and v.take() == [] and v.initial_messages() == []


# --------------------------------------------------------------- ArduPilot mission protocol
def upload(v: Vehicle, items: list[MissionItem]) -> int:
    """Upload through the vehicle's mission server; returns the final MISSION_ACK type."""
    v.receive(from_client(mav.MAVLink_mission_count_message(1, 1, len(items), 0)), 0.0)
    for _ in range(len(items) + 1):
        out = v.take()
        acks = [m.type for m in out if m.get_type() == "MISSION_ACK"]
        if acks:
            return acks[-1]
        req = [m for m in out if m.get_type() == "MISSION_REQUEST_INT"][0]
        v.receive(from_client(items[req.seq].to_msg(1, 1)), 0.0)
    raise AssertionError("no MISSION_ACK")


def download(v: Vehicle) -> list:
    v.receive(from_client(mav.MAVLink_mission_request_list_message(1, 1, 0)), 0.0)
    count = [m for m in v.take() if m.get_type() == "MISSION_COUNT"][0].count
    got = []
    for seq in range(count):
        v.receive(from_client(mav.MAVLink_mission_request_int_message(1, 1, seq, 0)), 0.0)
        got.append([m for m in v.take() if m.get_type() == "MISSION_ITEM_INT"][0])
    v.receive(from_client(mav.MAVLink_mission_ack_message(1, 1, 0, 0)), 0.0)
    return got


def endpoints() -> list[MissionItem]:
    return [MissionItem.waypoint(i, 47.3977 + 1e-4 * i, 8.5456 - 1e-4 * i, 10.0 + 0.123 * i)
            for i in range(3)]  # frame 6, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


def test_ardupilot_stores_home_as_item_0_and_reports_its_own_frames():
    v = Vehicle(VehicleConfig(profile=AP, home=HOME))
    items = endpoints()
    assert upload(v, items) == mav.MAV_MISSION_ACCEPTED
    got = download(v)
    assert len(got) == 3
    home = got[0]  # seq 0 is HOME, whatever was uploaded there
    assert (home.seq, home.command, home.frame) == (0, 16, mav.MAV_FRAME_GLOBAL)
    assert (home.x, home.y) == (473977420, 85455940) and home.z == pytest.approx(488.0)
    for sent, back in zip(items[1:], got[1:], strict=True):
        assert back.seq == sent.seq and (back.x, back.y) == (sent.x, sent.y)
        assert back.frame == mav.MAV_FRAME_GLOBAL_RELATIVE_ALT  # 3 for what was sent as 6
        assert back.z == pytest.approx(int(sent.z * 100) / 100, abs=1e-5)  # whole cm
    assert v.mission.items()[0].frame == mav.MAV_FRAME_GLOBAL


def test_px4_mission_reads_back_as_uploaded():
    v = Vehicle(VehicleConfig(profile=PX4, home=HOME))
    items = endpoints()
    assert upload(v, items) == mav.MAV_MISSION_ACCEPTED
    got = download(v)
    assert [(g.seq, g.frame, g.x, g.y) for g in got] == [(i.seq, i.frame, i.x, i.y) for i in items]


# --------------------------------------------------------------- ArduPilot takeoff, disarm
def armed_guided(profile=AP) -> Vehicle:
    v = Vehicle(VehicleConfig(profile=profile))
    assert ack_of(v, cmd(mav.MAV_CMD_DO_SET_MODE, 1, AP_GUIDED)) == mav.MAV_RESULT_ACCEPTED
    assert ack_of(v, cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)) == mav.MAV_RESULT_ACCEPTED
    return v


def test_ardupilot_setpoints_during_the_takeoff_cancel_it_and_it_disarms_after_10_s():
    v = armed_guided()
    assert ack_of(v, cmd(mav.MAV_CMD_NAV_TAKEOFF, *[0.0] * 6, 10.0)) == mav.MAV_RESULT_ACCEPTED
    run(v, 9.9, every=1)  # 50 Hz zero-velocity setpoints from right after the ACK
    assert v.armed and v.position_ned[2] > -0.05  # altitude stays ~0
    assert v.custom_mode == AP_GUIDED
    run(v, 5.1, every=1)
    assert not v.armed and v.position_ned[2] == 0.0  # "Disarming motors" 10 s after arming
    assert "Disarming motors" in v.statustexts


def test_ardupilot_takeoff_without_setpoints_then_setpoints_holds():
    v = armed_guided()
    assert ack_of(v, cmd(mav.MAV_CMD_NAV_TAKEOFF, *[0.0] * 6, 10.0)) == mav.MAV_RESULT_ACCEPTED
    for _ in range(3000):
        v.step()
        if v.position_ned[2] < -9.5:
            break
    run(v, 10.0, every=1)
    assert v.armed and v.custom_mode == AP_GUIDED
    assert -10.5 < v.position_ned[2] < -9.3


def test_ardupilot_auto_disarms_10_s_after_arming_without_takeoff():
    v = armed_guided()
    run(v, 9.9)
    assert v.armed
    run(v, 0.2)
    assert not v.armed


# --------------------------------------------------------------- ArduPilot hold modes
def airborne(mode_number: int) -> Vehicle:
    v = Vehicle(VehicleConfig(profile=AP, start_mode="offboard", initial_position_ned=(3, 4, -10)))
    assert ack_of(v, cmd(mav.MAV_CMD_DO_SET_MODE, 1, mode_number)) == mav.MAV_RESULT_ACCEPTED
    assert v.custom_mode == mode_number
    return v


def test_ardupilot_loiter_without_rc_descends_lands_and_disarms_within_a_minute():
    v = airborne(AP_LOITER)
    run(v, 3.0)
    assert v.position_ned[2] > -7.0  # descending
    run(v, 57.0)
    assert not v.armed and v.position_ned[2] == 0.0
    assert v.position_ned[:2] == pytest.approx((3, 4), abs=0.05)


@pytest.mark.parametrize("mode_number", [AP_BRAKE, AP_GUIDED])
def test_ardupilot_brake_and_guided_without_setpoints_hold_position(mode_number):
    v = airborne(mode_number)
    run(v, 60.0)
    assert v.armed and v.custom_mode == mode_number
    assert v.position_ned == pytest.approx((3, 4, -10), abs=0.05)


def test_force_mode_brake_is_ardupilot_only():
    v = airborne(AP_GUIDED)
    v.force_mode("brake")
    assert v.custom_mode == AP_BRAKE
    with pytest.raises(ValueError, match="brake"):
        Vehicle(VehicleConfig(profile=PX4)).force_mode("brake")


# --------------------------------------------------------------- PX4 OFFBOARD entry
def px4_hovering() -> Vehicle:
    return Vehicle(VehicleConfig(profile=PX4, start_mode="hold", initial_position_ned=(0, 0, -10)))


OFFBOARD = (mav.MAV_CMD_DO_SET_MODE, 1, 6, 0)


def test_px4_offboard_rejected_temporarily_with_no_setpoint_ever():
    v = px4_hovering()
    run(v, 1.0)
    assert ack_of(v, cmd(*OFFBOARD)) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert v.custom_mode == PX4_HOLD


def test_px4_offboard_rejected_temporarily_when_setpoints_are_stale():
    v = px4_hovering()
    run(v, 2.0, every=1)
    run(v, 4.0)  # none in the last 4 s
    assert ack_of(v, cmd(*OFFBOARD)) == mav.MAV_RESULT_TEMPORARILY_REJECTED
    assert v.custom_mode == PX4_HOLD


def test_px4_offboard_accepted_after_one_setpoint_then_lost_to_hold_after_com_of_loss_t():
    v = px4_hovering()
    v.receive(sp(), 0.0)
    run(v, 0.1)
    assert ack_of(v, cmd(*OFFBOARD)) == mav.MAV_RESULT_ACCEPTED
    assert v.custom_mode == PX4_OFFBOARD
    run(v, 0.8)
    assert v.custom_mode == PX4_OFFBOARD
    run(v, 0.3)  # no setpoint for more than COM_OF_LOSS_T = 1.0 s: offboard-loss failsafe
    assert v.custom_mode == PX4_HOLD and v.counters.offboard_losses == 1


@pytest.mark.parametrize("stream_s", [0.05, 0.3, 1.5])
def test_px4_offboard_accepted_after_a_short_stream_and_stays(stream_s):
    v = px4_hovering()
    run(v, stream_s, every=2, vel=(1.0, 0.0, 0.0))  # 25 Hz
    assert ack_of(v, cmd(*OFFBOARD)) == mav.MAV_RESULT_ACCEPTED
    run(v, 3.0, every=2, vel=(1.0, 0.0, 0.0))
    assert v.custom_mode == PX4_OFFBOARD and v.velocity_ned[0] > 0.8


def test_landed_vehicle_takeoff_still_works_on_both_flavours():
    px4 = Vehicle(VehicleConfig(profile=PX4))
    ack_of(px4, cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1))
    assert ack_of(px4, cmd(mav.MAV_CMD_NAV_TAKEOFF, *[NAN] * 6, 498.0)) == mav.MAV_RESULT_ACCEPTED
    ap = armed_guided()
    assert ack_of(ap, cmd(mav.MAV_CMD_NAV_TAKEOFF, *[0.0] * 6, 10.0)) == mav.MAV_RESULT_ACCEPTED
    run(px4, 12.0)
    run(ap, 12.0)
    assert px4.position_ned[2] == pytest.approx(-10.0, abs=0.1)
    assert ap.position_ned[2] == pytest.approx(-10.0, abs=0.1) and ap.armed
    assert math.isfinite(ap.position_ned[0])


def test_ardupilot_ignores_setpoints_in_other_frames_so_lockstep_can_tick_a_takeoff():
    """ArduCopter handles SET_POSITION_TARGET_LOCAL_NED only in local/body frames; one in a
    global frame is dropped before GUIDED sees it, so it neither cancels a takeoff nor moves
    the vehicle - but in lockstep it still ends the period (clock.py)."""
    v = armed_guided()
    assert ack_of(v, cmd(mav.MAV_CMD_NAV_TAKEOFF, *[0.0] * 6, 5.0)) == mav.MAV_RESULT_ACCEPTED
    tick = from_client(mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_GLOBAL_INT, 0b111111111111, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    for _ in range(500):
        v.receive(tick, 0.0)
        assert v.is_setpoint_for_me(tick)
        v.step()
    assert v.position_ned[2] == pytest.approx(-5.0, abs=0.1) and v.armed
    # an all-ignored mask in LOCAL_NED is an invalid GUIDED target: it re-inits GUIDED (stop)
    w = armed_guided()
    ack_of(w, cmd(mav.MAV_CMD_NAV_TAKEOFF, *[0.0] * 6, 5.0))
    w.receive(sp(mask=0b111111111111), 0.0)
    assert w.mode == "offboard"  # the takeoff is cancelled


def test_ardupilot_drops_setpoints_outside_guided_and_enters_guided_holding():
    v = airborne(AP_BRAKE)
    run(v, 1.0, every=1, vel=(2.0, 0.0, 0.0))  # in BRAKE: dropped, never flown later
    assert v.counters.setpoints_rejected == 50
    assert ack_of(v, cmd(mav.MAV_CMD_DO_SET_MODE, 1, AP_GUIDED)) == mav.MAV_RESULT_ACCEPTED
    run(v, 1.0)
    assert v.position_ned == pytest.approx((3, 4, -10), abs=0.05)  # GUIDED starts in hold
    run(v, 1.0, every=1, vel=(2.0, 0.0, 0.0))
    assert v.velocity_ned[0] > 1.5  # setpoints in GUIDED are flown


def test_ardupilot_guided_requested_again_during_the_takeoff_does_not_cancel_it():
    v = armed_guided()
    ack_of(v, cmd(mav.MAV_CMD_NAV_TAKEOFF, *[0.0] * 6, 5.0))
    run(v, 1.0)
    assert ack_of(v, cmd(mav.MAV_CMD_DO_SET_MODE, 1, AP_GUIDED)) == mav.MAV_RESULT_ACCEPTED
    assert v.mode == "takeoff"
    run(v, 8.0)
    assert v.position_ned[2] == pytest.approx(-5.0, abs=0.1)
