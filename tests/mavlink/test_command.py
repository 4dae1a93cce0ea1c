"""Command microservice: client retries/IN_PROGRESS/results and vehicle-side deduplication."""

from __future__ import annotations

import math

import pytest

from chua_mission.mavlink.command import (
    CommandAck,
    CommandClient,
    CommandDeduplicator,
    CommandProgress,
    command_ack_msg,
    command_params,
)
from chua_mission.mavlink.dialect import mavlink
from chua_mission.mavlink.machines import Completed, Failed, Retry, run_pair

from .helpers import GCS_ID, VEHICLE_ID, Wire

ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM


class Vehicle:
    """A tiny vehicle: executes commands through the deduplicator, counts executions."""

    def __init__(self, result=mavlink.MAV_RESULT_ACCEPTED, in_progress=False):
        self.dedup = CommandDeduplicator()
        self.executed: list[tuple[int, tuple[float, ...]]] = []
        self.result, self.in_progress = result, in_progress
        self.deadline = None
        self._pending = None

    def receive(self, msg, now):
        from chua_mission.mavlink.machines import Output

        out = Output()
        if msg.get_type() not in ("COMMAND_LONG", "COMMAND_INT"):
            return out
        ack = self.dedup.check(msg, now)
        if ack is None:
            self.executed.append((msg.command, command_params(msg)))
            if self.in_progress:
                ack = command_ack_msg(msg, mavlink.MAV_RESULT_IN_PROGRESS, 10)
                self._pending = msg
                self.deadline = now + 2.0
            else:
                ack = command_ack_msg(msg, self.result)
            self.dedup.record(msg, ack, now)
        out.send.append(ack)
        return out

    def poll(self, now):
        from chua_mission.mavlink.machines import Output

        out = Output()
        if self._pending is not None and now >= self.deadline:
            ack = command_ack_msg(self._pending, mavlink.MAV_RESULT_ACCEPTED)
            self.dedup.record(self._pending, ack, now)
            out.send.append(ack)
            self._pending, self.deadline = None, None
        return out


def run(client, vehicle, up=None, down=None):
    return run_pair(
        client,
        vehicle,
        start=client.start(0.0),
        to_server=Wire(GCS_ID, up),
        to_client=Wire(VEHICLE_ID, down),
    )


def test_command_long_pads_unused_params_with_zero() -> None:
    # 0 is the spec's value of a reserved param; ArduPilot denies NaN in SET_MESSAGE_INTERVAL
    # param3 (and SITL traps it), measured on ArduCopter SITL
    v = Vehicle()
    c = CommandClient(ARM, [1.0], target_system=1)
    c_ev, _, t = run(c, v)
    assert c_ev == [Completed("command MAV_CMD_COMPONENT_ARM_DISARM", CommandAck(ARM, 0))]
    assert c.result.result == mavlink.MAV_RESULT_ACCEPTED and t == 0.0
    ((cmd, params),) = v.executed
    assert params[0] == 1.0 and all(p == 0.0 for p in params[1:])


def test_lost_ack_retried_with_incrementing_confirmation_and_not_reexecuted() -> None:
    v = Vehicle()
    confirmations = []

    def up(m, i):
        confirmations.append(m.confirmation)
        return False

    lost = {"n": 0}

    def down(m, i):
        lost["n"] += 1
        return lost["n"] <= 2  # the first two ACKs are lost

    c = CommandClient(ARM, [1.0], target_system=1)
    c_ev, _, t = run(c, v, up=up, down=down)
    assert c.result is not None and c.failure is None
    assert confirmations == [0, 1, 2]
    assert [e.attempt for e in c_ev if isinstance(e, Retry)] == [1, 2]
    assert len(v.executed) == 1 and v.dedup.duplicates == 2
    assert t == pytest.approx(3.0)


def test_no_ack_fails_after_5_retries() -> None:
    v = Vehicle()
    c = CommandClient(ARM, [1.0], target_system=1)
    c_ev, _, t = run(c, v, down=lambda m, i: True)
    assert isinstance(c_ev[-1], Failed) and c_ev[-1].code is None
    assert "after 5 retries" in c_ev[-1].reason
    assert t == pytest.approx(6 * 1.5)
    assert len(v.executed) == 1  # every retry recognised as a duplicate


def test_in_progress_then_final_result() -> None:
    v = Vehicle(in_progress=True)
    c = CommandClient(mavlink.MAV_CMD_NAV_TAKEOFF, [], target_system=1)
    c_ev, _, t = run(c, v)
    assert CommandProgress(mavlink.MAV_CMD_NAV_TAKEOFF, 10) in c_ev
    assert isinstance(c_ev[-1], Completed) and t == pytest.approx(2.0)
    assert not [e for e in c_ev if isinstance(e, Retry)]  # no resend while in progress


def test_in_progress_without_final_times_out() -> None:
    c = CommandClient(mavlink.MAV_CMD_NAV_TAKEOFF, [], target_system=1, in_progress_timeout=4)
    c.start(0.0)
    ack = Wire(VEHICLE_ID)([mavlink.MAVLink_command_ack_message(22, 5, 50, 0, 255, 190)])[0]
    c.receive(ack, 0.1)
    assert c.deadline == pytest.approx(4.1)
    out = c.poll(4.2)
    assert isinstance(out.events[-1], Failed) and "IN_PROGRESS" in out.events[-1].reason


@pytest.mark.parametrize(
    "result",
    [mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_FAILED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED],
)
def test_error_results_fail_with_code(result) -> None:
    c = CommandClient(ARM, [1.0], target_system=1)
    c_ev, _, _ = run(c, Vehicle(result=result))
    assert isinstance(c_ev[-1], Failed) and c_ev[-1].code == result
    assert mavlink.enums["MAV_RESULT"][result].name in c_ev[-1].reason


def test_ack_for_other_command_or_system_ignored() -> None:
    c = CommandClient(ARM, [1.0], target_system=1)
    c.start(0.0)
    other_cmd = Wire(VEHICLE_ID)([mavlink.MAVLink_command_ack_message(22, 0)])[0]
    other_sys = Wire((2, 1))([mavlink.MAVLink_command_ack_message(ARM, 0)])[0]
    assert not c.receive(other_cmd, 0.1) and not c.receive(other_sys, 0.1) and not c.done


def test_command_int_carries_integer_position() -> None:
    v = Vehicle()
    sent = []
    c = CommandClient(
        mavlink.MAV_CMD_DO_REPOSITION,
        [-1, 1, 0, math.nan, 473977420, 85455940, 20.0],
        target_system=1,
        use_int=True,
    )
    run(c, v, up=lambda m, i: sent.append(m) and False)
    assert sent[0].get_type() == "COMMAND_INT"
    assert (sent[0].x, sent[0].y, sent[0].z) == (473977420, 85455940, 20.0)
    assert c.result is not None


def test_dedup_new_command_after_window_or_param_change_executes() -> None:
    d = CommandDeduplicator(window=3.0)
    w = Wire(GCS_ID)
    m0 = w([mavlink.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)])[0]
    ack = command_ack_msg(m0, 0)
    assert d.check(m0, 0.0) is None
    d.record(m0, ack, 0.0)
    m1 = w([mavlink.MAVLink_command_long_message(1, 1, ARM, 1, 1, 0, 0, 0, 0, 0, 0)])[0]
    assert d.check(m1, 0.5) is ack  # retry
    m_disarm = w([mavlink.MAVLink_command_long_message(1, 1, ARM, 0, 0, 0, 0, 0, 0, 0, 0)])[0]
    assert d.check(m_disarm, 0.6) is None  # different params: a new command
    assert d.check(m1, 10.0) is None  # outside the window
    assert ack.target_system == GCS_ID[0] and ack.target_component == GCS_ID[1]


def test_source_system_filters_acks_meant_for_another_gcs() -> None:
    c = CommandClient(ARM, [1.0], target_system=1)
    c.source_system = 255
    c.start(0.0)
    w = Wire(VEHICLE_ID)
    for_qgc = w([mavlink.MAVLink_command_ack_message(ARM, 0, 0, 0, 254, 190)])[0]
    assert not c.receive(for_qgc, 0.1) and not c.done
    broadcast = w([mavlink.MAVLink_command_ack_message(ARM, 0, 0, 0, 0, 0)])[0]
    c.receive(broadcast, 0.2)
    assert c.done and c.result is not None


SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
OFFBOARD = (1.0, 6.0, 0.0)  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4 main mode OFFBOARD


def test_new_command_long_with_confirmation_0_within_window_is_executed() -> None:
    """OFFBOARD requested again after a failsafe (a new command: confirmation 0) must run."""
    v = Vehicle()
    first = CommandClient(SET_MODE, OFFBOARD, target_system=1)
    run(first, v)
    assert first.result is not None and len(v.executed) == 1
    again = CommandClient(SET_MODE, OFFBOARD, target_system=1)  # same params, within 3 s
    run(again, v)
    assert again.result is not None
    assert len(v.executed) == 2 and v.dedup.duplicates == 0
    third = CommandClient(SET_MODE, OFFBOARD, target_system=1)
    run(third, v, down=lambda m, i: i == 0)  # its first ACK lost: a retry, confirmation 1
    assert third.result is not None
    assert len(v.executed) == 3 and v.dedup.duplicates == 1  # the retry was not executed


def test_dedup_confirmation_rules_and_command_int_within_window() -> None:
    d = CommandDeduplicator(window=3.0)
    w = Wire(GCS_ID)
    nan = math.nan

    def long(conf):
        return w([mavlink.MAVLink_command_long_message(1, 1, SET_MODE, conf, *OFFBOARD,
                                                       nan, nan, nan, nan)])[0]  # fmt: skip

    m0 = long(0)
    ack = command_ack_msg(m0, 0)
    d.record(m0, ack, 0.0)
    assert d.check(long(0), 0.5) is None  # confirmation 0: a new command, execute it
    assert d.check(long(1), 0.6) is ack  # a retransmission of the one handled
    assert d.check(long(3), 0.7) is ack  # later retransmissions too (some may be lost)
    reposition = mavlink.MAVLink_command_int_message(
        1, 1, 0, mavlink.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, nan, 473977420, 85455940, 20.0
    )
    ci = w([reposition])[0]
    ci_ack = command_ack_msg(ci, 0)
    d.record(ci, ci_ack, 1.0)
    # COMMAND_INT has no confirmation field: an identical copy within the window is a retry
    assert d.check(ci, 2.5) is ci_ack
    assert d.check(ci, 6.0) is None  # outside the window (from the last copy at 2.5)
    assert d.duplicates == 3
