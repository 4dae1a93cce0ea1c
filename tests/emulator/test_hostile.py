"""Sans-IO: hostile input never makes the emulated vehicle raise or send an unpackable message,
and every protocol abuse gets an answer; the peer table."""

from __future__ import annotations

import math
import struct

import pytest
from conftest import ACC_ONLY, NAN, POS_ONLY, VEL_ONLY, cmd, from_client

from chua_mission.emulator.config import VehicleConfig
from chua_mission.emulator.envelope import ENVELOPE_ALT_M, ENVELOPE_M, ENVELOPE_SPEED
from chua_mission.emulator.ftp import ftp_reply
from chua_mission.emulator.peers import PeerTable
from chua_mission.emulator.vehicle import AP_GUIDED, Vehicle
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.mavlink.dialect import new_codec
from chua_mission.mavlink.fastcodec import FastEncoder
from chua_mission.profiles import builtin_profile_path, load_profile

PX4 = load_profile(builtin_profile_path("px4-multicopter"))
AP = load_profile(builtin_profile_path("ardupilot-copter"))
IDEAL = load_profile(builtin_profile_path("emulated-ideal"))
ALL_STREAMS = {name: 50.0 for name in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE",
                                       "HOME_POSITION")}



def sp(mask: int, value: float):
    v = (value, -value, value)
    return from_client(mav.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mav.MAV_FRAME_LOCAL_NED, mask, *v, *v, *v, 0.0, 0.0))


def param_set(name: str, value: float):
    return from_client(mav.MAVLink_param_set_message(1, 1, name.encode(), value,
                                                     mav.MAV_PARAM_TYPE_REAL32))


def sent(v: Vehicle, kind: str) -> list:
    return [m for m in v.take() if m.get_type() == kind]


HOSTILE = [(POS_ONLY, 5.0e6), (POS_ONLY, -5.0e6), (VEL_ONLY, 1e20), (ACC_ONLY, 1e20),
           (ACC_ONLY, -1e20), (POS_ONLY, 9.0e5), (VEL_ONLY, 9.0e3), (ACC_ONLY, 9.0e3),
           (VEL_ONLY, 3.0e38)]


@pytest.mark.parametrize("profile", [IDEAL, PX4, AP], ids=["ideal", "px4", "ardupilot"])
@pytest.mark.parametrize("mask,value", HOSTILE)
def test_extreme_finite_setpoints_never_make_packing_raise(profile, mask, value):
    v = Vehicle(VehicleConfig(profile=profile, start_mode="offboard",
                              initial_position_ned=(0, 0, -10), stream_rates_hz=ALL_STREAMS))
    # a limit <= 0 or inf would remove the limit: refused (see below), so the limits stay
    for name in ("MPC_XY_VEL_MAX", "MPC_ACC_HOR_MAX", "WPNAV_SPEED", "WPNAV_ACCEL"):
        v.receive(param_set(name, 0.0), 0.0)
        v.receive(param_set(name, math.inf), 0.0)
    enc = FastEncoder(new_codec(1, 1))
    for _ in range(500):  # 10 s
        v.receive(sp(mask, value), 0.0)
        v.step()
        for m in v.take():
            enc.pack(m)  # struct.error / OverflowError before the bounds
    p, vel = v.position_ned, v.velocity_ned
    assert all(math.isfinite(x) for x in p + vel) and not v.crashed
    assert max(abs(p[0]), abs(p[1])) <= ENVELOPE_M and -p[2] <= ENVELOPE_ALT_M
    assert max(abs(x) for x in vel) <= ENVELOPE_SPEED


def test_implausible_setpoints_are_not_setpoints():
    v = Vehicle(VehicleConfig(profile=IDEAL, start_mode="offboard",
                              initial_position_ned=(0, 0, -10)))
    v.receive(sp(POS_ONLY, 5.0e6), 0.0)
    v.receive(sp(VEL_ONLY, 1e20), 0.0)
    assert v.counters.setpoints_rejected == 2 and v.setpoint is None


# ----------------------------------------------------------------------- PARAM_SET limits
@pytest.mark.parametrize("name,value", [
    ("MPC_XY_VEL_MAX", 0.0), ("MPC_XY_VEL_MAX", -1.0), ("MPC_XY_VEL_MAX", math.inf),
    ("MPC_ACC_HOR_MAX", 0.0), ("MPC_ACC_HOR_MAX", NAN), ("COM_OF_LOSS_T", 0.0),
    ("COM_OF_LOSS_T", math.inf), ("MIS_TAKEOFF_ALT", math.inf)])
def test_param_set_of_a_bad_limit_is_refused_with_the_unchanged_value(name, value):
    v = Vehicle(VehicleConfig(profile=PX4))
    before = v.params.values[name]
    limits = v.limits
    v.receive(param_set(name, value), 0.0)
    out = v.take()
    echo = [m for m in out if m.get_type() == "PARAM_VALUE"]
    assert len(echo) == 1 and echo[0].param_value == before  # as PX4: unchanged value
    err = [m for m in out if m.get_type() == "PARAM_ERROR"]
    assert err and err[0].error == mav.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
    assert v.params.values[name] == before and v.limits == limits


def test_param_set_of_a_good_limit_still_works():
    v = Vehicle(VehicleConfig(profile=PX4))
    v.receive(param_set("MPC_XY_VEL_MAX", 3.0), 0.0)
    assert sent(v, "PARAM_VALUE")[0].param_value == 3.0 and v.limits.xy_vel_max == 3.0


# ----------------------------------------------------------------------- NAV_TAKEOFF
TAKEOFF = mav.MAV_CMD_NAV_TAKEOFF


def test_px4_takeoff_to_absurd_altitudes_is_denied():
    for alt, result in [(math.inf, mav.MAV_RESULT_DENIED), (1e30, mav.MAV_RESULT_DENIED),
                        (488.0 + 10_001.0, mav.MAV_RESULT_DENIED),
                        (-math.inf, mav.MAV_RESULT_DENIED),
                        (NAN, mav.MAV_RESULT_ACCEPTED),  # PX4: NaN = MIS_TAKEOFF_ALT
                        (498.0, mav.MAV_RESULT_ACCEPTED)]:
        v = Vehicle(VehicleConfig(profile=PX4))
        v.receive(cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1), 0.0)
        v.take()
        v.receive(cmd(TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, alt), 0.0)
        assert sent(v, "COMMAND_ACK")[0].result == result, alt
        assert (v.mode == "takeoff") == (result == mav.MAV_RESULT_ACCEPTED)


def test_ardupilot_takeoff_needs_a_finite_plausible_altitude():
    for alt, result in [(math.inf, mav.MAV_RESULT_DENIED), (NAN, mav.MAV_RESULT_DENIED),
                        (1e30, mav.MAV_RESULT_DENIED), (10_001.0, mav.MAV_RESULT_DENIED),
                        (10.0, mav.MAV_RESULT_ACCEPTED)]:
        v = Vehicle(VehicleConfig(profile=AP))
        v.receive(cmd(mav.MAV_CMD_DO_SET_MODE, 1, AP_GUIDED), 0.0)
        v.receive(cmd(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1), 0.0)
        v.take()
        v.receive(cmd(TAKEOFF, 0, 0, 0, 0, 0, 0, alt), 0.0)
        assert sent(v, "COMMAND_ACK")[0].result == result, alt


# ----------------------------------------------------------------------- MISSION_COUNT type
@pytest.mark.parametrize("profile", [PX4, AP], ids=["px4", "ardupilot"])
def test_mission_count_of_an_undefined_mission_type_is_unsupported(profile):
    v = Vehicle(VehicleConfig(profile=profile))
    for t in (3, 7, 254):
        v.receive(from_client(mav.MAVLink_mission_count_message(1, 1, 2, t)), 0.0)
        out = v.take()
        acks = [m for m in out if m.get_type() == "MISSION_ACK"]
        assert [(a.type, a.mission_type) for a in acks] == [(mav.MAV_MISSION_UNSUPPORTED, t)]
        assert not [m for m in out if m.get_type() == "MISSION_REQUEST_INT"]
    v.receive(from_client(mav.MAVLink_mission_count_message(1, 1, 1, 1)), 0.0)  # fence: fine
    assert sent(v, "MISSION_REQUEST_INT")[0].mission_type == 1


# ----------------------------------------------------------------------- FTP
FTP_HEADER = struct.Struct("<HBBBBBBI")


def ftp_request(seq: int, opcode: int, path: bytes = b"", session: int = 0) -> bytes:
    return (FTP_HEADER.pack(seq, session, opcode, len(path), 0, 0, 0, 0) + path).ljust(251,
                                                                                      b"\0")


@pytest.mark.parametrize("opcode,code,error", [
    (3, 129, 10), (4, 129, 10), (6, 129, 10), (14, 129, 10),  # path: FileNotFound
    (5, 129, 4), (1, 129, 4), (15, 129, 4),  # session: InvalidSession
    (99, 129, 7),  # UnknownCommand
    (0, 128, None), (2, 128, None)])  # None, ResetSessions: ACK
def test_ftp_requests_get_an_immediate_answer(opcode, code, error):
    reply = ftp_reply(ftp_request(41, opcode, b"@PARAM/param.pck", session=3))
    seq, session, op, size, req, _, _, _ = FTP_HEADER.unpack_from(reply)
    assert (seq, session, op, req) == (42, 3, code, opcode) and len(reply) == 251
    if error is None:
        assert size == 0
    else:
        assert size == 1 and reply[FTP_HEADER.size] == error


def test_ftp_responses_and_short_payloads_are_not_answered():
    assert ftp_reply(ftp_request(1, 128)) is None and ftp_reply(b"\x01\x02") is None


def test_vehicle_answers_ftp_to_the_sender():
    v = Vehicle(VehicleConfig(profile=PX4))
    v.receive(from_client(mav.MAVLink_file_transfer_protocol_message(
        0, 1, 1, list(ftp_request(7, 3, b"/")))), 0.0)
    (m,) = sent(v, "FILE_TRANSFER_PROTOCOL")
    assert (m.target_system, m.target_component) == (255, 190)
    assert FTP_HEADER.unpack_from(bytes(m.payload))[:3] == (8, 0, 129)
    v.receive(from_client(mav.MAVLink_file_transfer_protocol_message(
        0, 2, 1, list(ftp_request(7, 3, b"/")))), 0.0)  # for system 2: not ours
    assert not sent(v, "FILE_TRANSFER_PROTOCOL")


# ----------------------------------------------------------------------- peer table
def test_peer_table_dedupes_push_targets_and_learned_peers():
    t = PeerTable((("127.0.0.1", 14540),))
    assert t.heard_from(("127.0.0.1", 14540), 0.0)  # the push target replying: greeted once
    assert not t.heard_from(("127.0.0.1", 14540), 1.0)  # and only once
    assert t.targets == [("127.0.0.1", 14540)]
    assert t.heard_from(("127.0.0.1", 5000), 0.0)
    assert t.targets == [("127.0.0.1", 14540), ("127.0.0.1", 5000)]


def test_peer_table_evicts_only_stale_peers():
    t = PeerTable(capacity=2, stale_s=5.0)
    client = ("127.0.0.1", 1)
    assert t.heard_from(client, 0.0)
    for port in range(100, 164):  # 64 spoofed ports with valid frames, client heard at 1 Hz
        now = (port - 100) * 0.1
        if int(now * 10) % 10 == 0:
            t.heard_from(client, now)
        t.heard_from(("127.0.0.1", port), now)
    assert client in t.heard and len(t) == 2 and t.refused > 0
    # a client silent for longer than stale_s may be replaced
    evicted = t.evicted
    assert t.heard_from(("127.0.0.1", 999), 100.0) and t.evicted == evicted + 1
    with pytest.raises(ValueError, match="capacity"):
        PeerTable(capacity=0)
