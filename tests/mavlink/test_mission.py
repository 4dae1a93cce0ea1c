"""Mission microservice: both sides paired through an in-memory lossy wire (sans-IO)."""

from __future__ import annotations

import math

import pytest

from chua_mission.errors import ProtocolError
from chua_mission.mavlink.dialect import mavlink
from chua_mission.mavlink.machines import Completed, Failed, Retry, run_pair
from chua_mission.mavlink.mission_client import (
    MissionClearer,
    MissionDownloader,
    MissionUploader,
    Restarted,
)
from chua_mission.mavlink.mission_item import MissionItem
from chua_mission.mavlink.mission_server import MissionCleared, MissionServer, MissionStored
from chua_mission.mavlink.mission_vehicle import MissionReceiver

from .helpers import GCS_ID, VEHICLE_ID, Wire

ITEMS = (
    MissionItem.waypoint(0, 47.3977420, 8.5455940, 10.0),
    MissionItem.waypoint(1, 47.3986420, 8.5469940, 10.0),
    MissionItem(2, command=mavlink.MAV_CMD_NAV_LAND, x=473986420, y=85469940, param4=math.nan),
)


def upload(server, items=ITEMS, up=None, down=None, **kw):
    client = MissionUploader(items, target_system=1, **kw)
    to_server, to_client = Wire(GCS_ID, up), Wire(VEHICLE_ID, down)
    c_ev, s_ev, t = run_pair(
        client, server, start=client.start(0.0), to_server=to_server, to_client=to_client
    )
    return client, c_ev, s_ev, t, to_server, to_client


def download(server, up=None, down=None, **kw):
    client = MissionDownloader(target_system=1, **kw)
    to_server, to_client = Wire(GCS_ID, up), Wire(VEHICLE_ID, down)
    c_ev, s_ev, t = run_pair(
        client, server, start=client.start(0.0), to_server=to_server, to_client=to_client
    )
    return client, c_ev, s_ev, t, to_server, to_client


def assert_same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.same_as(y), (x, y)


def test_upload_then_download_round_trip() -> None:
    server = MissionServer(1, 1)
    client, c_ev, s_ev, t, up, down = upload(server)
    assert client.done and client.result == 3 and client.failure is None
    assert c_ev[-1] == Completed("mission upload", 3)
    stored = [e for e in s_ev if isinstance(e, MissionStored)]
    assert len(stored) == 1
    assert_same(stored[0].items, ITEMS)
    assert up.log == ["MISSION_COUNT"] + ["MISSION_ITEM_INT"] * 3
    assert down.log == ["MISSION_REQUEST_INT"] * 3 + ["MISSION_ACK"]
    assert t == 0.0  # no timer needed
    client, c_ev, s_ev, t, up, down = download(server)
    assert client.done and client.failure is None
    assert_same(client.result, ITEMS)
    assert client.result[0].current == 1 and client.result[1].current == 0
    assert up.log == ["MISSION_REQUEST_LIST"] + ["MISSION_REQUEST_INT"] * 3 + ["MISSION_ACK"]
    assert [e for e in s_ev if isinstance(e, Completed)] == [
        Completed("mission download (vehicle)", True)
    ]


def test_upload_first_response_dropped_recovers_with_one_retry() -> None:
    server = MissionServer(1, 1, fault="drop_first")
    client, c_ev, s_ev, t, up, _ = upload(server)
    assert client.result == 3
    # the vehicle's own 250 ms item timer re-requests item 0 before the client's 1500 ms
    assert [e for e in s_ev if isinstance(e, Retry)] == [
        Retry("mission upload (vehicle)", 1, "MISSION_REQUEST_INT")
    ]
    assert not [e for e in c_ev if isinstance(e, Retry)]
    assert t == pytest.approx(0.25)


def test_download_first_response_dropped_recovers() -> None:
    server = MissionServer(1, 1)
    upload(server)
    server.fault = "drop_first"
    client, c_ev, _, t, _, _ = download(server)
    assert_same(client.result, ITEMS)
    assert [e.what for e in c_ev if isinstance(e, Retry)] == ["MISSION_REQUEST_LIST"]
    assert t == pytest.approx(1.5)


def test_download_item_lost_rerequested_after_250ms() -> None:
    server = MissionServer(1, 1)
    upload(server)
    # drop the first MISSION_ITEM_INT 1 the vehicle sends
    state = {"dropped": False}

    def drop(m, i):
        if m.get_type() == "MISSION_ITEM_INT" and m.seq == 1 and not state["dropped"]:
            state["dropped"] = True
            return True
        return False

    client, c_ev, _, t, _, _ = download(server, down=drop)
    assert_same(client.result, ITEMS)
    assert [e.what for e in c_ev if isinstance(e, Retry)] == ["MISSION_REQUEST_INT"]
    assert t == pytest.approx(0.25)


def test_download_wrong_sequence_is_dropped_and_rerequested() -> None:
    server = MissionServer(1, 1)
    upload(server)
    server.fault = "wrong_seq"
    client, c_ev, _, t, up, down = download(server)
    assert_same(client.result, ITEMS)
    assert not [e for e in c_ev if isinstance(e, Retry)]  # recovered without a timeout
    assert up.log.count("MISSION_REQUEST_INT") == 4  # item 0 requested twice
    assert t == 0.0


def test_no_response_times_out_after_5_retries() -> None:
    server = MissionServer(1, 1, fault="no_response")
    client, c_ev, _, t, up, _ = upload(server, restarts=0)
    assert client.done and client.result is None
    fail = c_ev[-1]
    assert isinstance(fail, Failed) and fail.code is None
    assert "after 5 retries" in fail.reason and "MISSION_COUNT" in fail.reason
    assert [e.attempt for e in c_ev if isinstance(e, Retry)] == [1, 2, 3, 4, 5]
    assert up.log == ["MISSION_COUNT"] * 6
    assert t == pytest.approx(6 * 1.5)
    with pytest.raises(ProtocolError, match="mission upload"):
        raise fail.error()
    assert server.items() == ()


def test_download_no_response_times_out() -> None:
    server = MissionServer(1, 1, fault="no_response")
    client, c_ev, _, t, _, _ = download(server, restarts=0)
    assert isinstance(c_ev[-1], Failed) and t == pytest.approx(9.0)


def test_no_response_restarts_the_transfer_twice_then_fails() -> None:
    server = MissionServer(1, 1, fault="no_response")
    client, c_ev, _, t, up, _ = upload(server)
    fail = c_ev[-1]
    assert isinstance(fail, Failed) and fail.code is None
    assert fail.reason.endswith("after 5 retries (timeout 1500 ms), after 2 restarts")
    assert [e.attempt for e in c_ev if isinstance(e, Restarted)] == [1, 2]
    # each restart cancels the vehicle's side of the old transfer, then counts again
    assert up.log == (["MISSION_COUNT"] * 6 + ["MISSION_ACK"]) * 2 + ["MISSION_COUNT"] * 6
    assert t == pytest.approx(3 * 6 * 1.5)
    client, c_ev, _, t, up, _ = download(server)
    assert isinstance(c_ev[-1], Failed) and t == pytest.approx(3 * 9.0)
    assert up.log == ["MISSION_REQUEST_LIST"] * 18

def test_error_ack_fails_upload_download_and_clear_and_keeps_plan() -> None:
    server = MissionServer(1, 1)
    upload(server)
    server.fault = "error_ack"
    client, c_ev, _, _, _, _ = upload(server, items=ITEMS[:1])
    assert c_ev[-1] == Failed("mission upload", "vehicle answered MAV_MISSION_ERROR (after 2 "
                              "restarts)", mavlink.MAV_MISSION_ERROR)
    # each MAV_MISSION_ERROR: wait 1.5 s for the vehicle to settle, then start over
    assert [e.reason for e in c_ev if isinstance(e, Restarted)] == [
        "vehicle answered MAV_MISSION_ERROR"] * 2
    assert len(server.items()) == 3  # the old plan is unchanged
    client, c_ev, _, _, _, _ = download(server)
    assert isinstance(c_ev[-1], Failed) and c_ev[-1].code == mavlink.MAV_MISSION_ERROR
    clearer = MissionClearer(target_system=1)
    c_ev, _, _ = run_pair(
        clearer,
        server,
        start=clearer.start(0.0),
        to_server=Wire(GCS_ID),
        to_client=Wire(VEHICLE_ID),
    )
    assert isinstance(c_ev[-1], Failed) and len(server.items()) == 3


def test_missing_final_ack_once_recovers_by_resending_last_item() -> None:
    server = MissionServer(1, 1)
    state = {"n": 0}

    def drop_ack(m, i):
        if m.get_type() == "MISSION_ACK" and state["n"] == 0:
            state["n"] += 1
            return True
        return False

    client, c_ev, s_ev, t, up, down = upload(server, down=drop_ack)
    assert client.result == 3
    assert [e.what for e in c_ev if isinstance(e, Retry)] == ["MISSION_ITEM_INT"]
    assert up.log[-1] == "MISSION_ITEM_INT" and down.log[-1] == "MISSION_ACK"
    assert len([e for e in s_ev if isinstance(e, MissionStored)]) == 1  # stored once


def test_missing_final_ack_always_fails_upload() -> None:
    server = MissionServer(1, 1, fault="no_final_ack")
    client, c_ev, s_ev, t, _, _ = upload(server)
    assert isinstance(c_ev[-1], Failed) and "MISSION_ITEM_INT" in c_ev[-1].reason
    # the vehicle stored the plan (it has all items); the client could not confirm it
    assert len(server.items()) == 3


def test_download_final_ack_lost_vehicle_side_times_out() -> None:
    server = MissionServer(1, 1)
    upload(server)
    client, c_ev, s_ev, t, _, _ = download(server, up=lambda m, i: m.get_type() == "MISSION_ACK")
    assert_same(client.result, ITEMS)
    assert server.active is not None  # the vehicle still waits for the final ACK
    out = server.poll(t + 1.5 * 6)
    assert out.events == [Completed("mission download (vehicle)", False)]
    assert server.active is None


def test_receiver_handles_out_of_sequence_and_duplicate_items() -> None:
    rx_codec = Wire(GCS_ID)
    r = MissionReceiver(VEHICLE_ID, GCS_ID, 3)
    out = r.start(0.0)
    assert [(m.get_type(), m.seq) for m in out.send] == [("MISSION_REQUEST_INT", 0)]
    items = [it.to_msg(1, 1) for it in ITEMS]
    # item 1 before item 0: dropped, item 0 re-requested
    out = r.receive(rx_codec([items[1]])[0], 0.01)
    assert [(m.get_type(), m.seq) for m in out.send] == [("MISSION_REQUEST_INT", 0)]
    assert r.items == []
    out = r.receive(rx_codec([items[0]])[0], 0.02)
    assert [m.seq for m in out.send] == [1]
    # duplicate item 0: dropped, item 1 re-requested
    out = r.receive(rx_codec([items[0]])[0], 0.03)
    assert [m.seq for m in out.send] == [1] and len(r.items) == 1
    # item from another system is ignored
    other = Wire((77, 1))([items[1]])[0]
    assert not r.receive(other, 0.04)
    r.receive(rx_codec([items[1]])[0], 0.05)
    out = r.receive(rx_codec([items[2]])[0], 0.06)
    assert out.send[0].get_type() == "MISSION_ACK" and out.send[0].type == 0
    assert r.done and len(r.result) == 3


def test_receiver_times_out_after_5_item_retries() -> None:
    r = MissionReceiver(VEHICLE_ID, GCS_ID, 2)
    r.start(0.0)
    sent, events, now = [], [], 0.0
    while not r.done:
        now = r.deadline
        out = r.poll(now)
        sent += out.send
        events += out.events
    assert len(sent) == 5 and now == pytest.approx(6 * 0.25)
    assert isinstance(events[-1], Failed) and "MISSION_ITEM_INT 0" in events[-1].reason


def test_server_keeps_old_plan_when_upload_times_out() -> None:
    server = MissionServer(1, 1)
    upload(server)
    # a second upload that loses every item: the vehicle gives up, plan unchanged
    client, c_ev, s_ev, _, _, _ = upload(
        server, items=ITEMS[:2], up=lambda m, i: m.get_type() == "MISSION_ITEM_INT"
    )
    assert isinstance(c_ev[-1], Failed)
    assert any(isinstance(e, Failed) and e.operation == "mission upload (vehicle)" for e in s_ev)
    assert len(server.items()) == 3


def test_legacy_mission_request_answered_with_item_int_or_nack() -> None:
    server = MissionServer(1, 1)
    upload(server)
    req = Wire(GCS_ID)([mavlink.MAVLink_mission_request_message(1, 1, 1)])[0]
    out = server.receive(req, 10.0)
    assert [(m.get_type(), m.seq) for m in out.send] == [("MISSION_ITEM_INT", 1)]
    server2 = MissionServer(1, 1, legacy_request="nack")
    out = server2.receive(req, 0.0)
    assert out.send[0].get_type() == "MISSION_ACK"
    assert out.send[0].type == mavlink.MAV_MISSION_UNSUPPORTED


def test_uploader_answers_legacy_request_with_item_int() -> None:
    client = MissionUploader(ITEMS, target_system=1)
    client.start(0.0)
    req = Wire(VEHICLE_ID)([mavlink.MAVLink_mission_request_message(255, 190, 2)])[0]
    out = client.receive(req, 0.1)
    assert [(m.get_type(), m.seq) for m in out.send] == [("MISSION_ITEM_INT", 2)]


def test_clear_all_and_empty_upload() -> None:
    server = MissionServer(1, 1)
    upload(server)
    clearer = MissionClearer(target_system=1)
    c_ev, s_ev, _ = run_pair(
        clearer,
        server,
        start=clearer.start(0.0),
        to_server=Wire(GCS_ID),
        to_client=Wire(VEHICLE_ID),
    )
    assert c_ev[-1] == Completed("mission clear", 0)
    assert MissionCleared(0) in s_ev and server.items() == ()
    upload(server)
    client, c_ev, s_ev, _, _, _ = upload(server, items=())
    assert client.result == 0 and MissionCleared(0) in s_ev and server.items() == ()
    client, *_ = download(server)
    assert client.result == ()


def test_busy_server_denies_second_peer_and_ignores_other_targets() -> None:
    server = MissionServer(1, 1)
    count = Wire(GCS_ID)([mavlink.MAVLink_mission_count_message(1, 1, 2)])[0]
    server.receive(count, 0.0)
    other = Wire((254, 190))([mavlink.MAVLink_mission_count_message(1, 1, 2)])[0]
    out = server.receive(other, 0.01)
    assert out.send[0].get_type() == "MISSION_ACK"
    assert out.send[0].type == mavlink.MAV_MISSION_DENIED
    not_me = Wire(GCS_ID)([mavlink.MAVLink_mission_count_message(2, 1, 2)])[0]
    assert not server.receive(not_me, 0.02)


def test_mission_current_and_set_current() -> None:
    server = MissionServer(1, 1)
    assert server.mission_current_msg().mission_state == mavlink.MISSION_STATE_NO_MISSION
    upload(server)
    msg = Wire(GCS_ID)([mavlink.MAVLink_mission_set_current_message(1, 1, 2)])[0]
    out = server.receive(msg, 0.0)
    assert out.send[0].get_type() == "MISSION_CURRENT" and out.send[0].seq == 2
    assert server.current_seq == 2 and out.send[0].total == 3
    bad = Wire(GCS_ID)([mavlink.MAVLink_mission_set_current_message(1, 1, 9)])[0]
    out = server.receive(bad, 0.0)
    assert out.send[0].get_type() == "STATUSTEXT" and server.current_seq == 2


def test_uploader_with_source_system_ignores_acks_for_others() -> None:
    up = MissionUploader(ITEMS[:1], target_system=1)
    up.source_system = 255
    up.start(0.0)
    w = Wire(VEHICLE_ID)
    req = w([mavlink.MAVLink_mission_request_int_message(255, 190, 0)])[0]
    assert up.receive(req, 0.1).send
    other = w([mavlink.MAVLink_mission_ack_message(254, 190, 0)])[0]
    assert not up.receive(other, 0.2) and not up.done
    mine = w([mavlink.MAVLink_mission_ack_message(255, 190, 0)])[0]
    up.receive(mine, 0.3)
    assert up.result == 1


# --- slow machines: late copies, INVALID_SEQUENCE, restarts --------------------------------


def test_duplicate_requests_ardupilot_answers_invalid_sequence_and_upload_completes() -> None:
    # ArduPilot answers each late copy MISSION_ACK INVALID_SEQUENCE and keeps the transfer
    # open; the uploader used to take that as fatal
    server = MissionServer(1, 1, fault="duplicate_request", out_of_sequence="invalid_sequence")
    client, c_ev, s_ev, t, up, down = upload(server)
    assert client.result == 3 and client.failure is None
    assert client.invalid_sequence == 2  # items 0 and 1: their copies crossed the next request
    assert not [e for e in c_ev if isinstance(e, Restarted | Retry)]
    # two INVALID_SEQUENCE, ACCEPTED, and ACCEPTED again for the last item's late copy
    assert down.log.count("MISSION_ACK") == 4
    assert_same([e for e in s_ev if isinstance(e, MissionStored)][0].items, ITEMS)


def test_duplicate_requests_px4_ignores_the_late_copies() -> None:
    server = MissionServer(1, 1, fault="duplicate_request", out_of_sequence="ignore")
    client, c_ev, _, t, up, down = upload(server)
    assert client.result == 3 and client.invalid_sequence == 0
    # ACCEPTED, and again for the last item's late copy (PX4 re-ACKs it after the transfer)
    assert up.log.count("MISSION_ITEM_INT") == 6 and down.log.count("MISSION_ACK") == 2
    assert_same(server.items(), ITEMS)


def test_invalid_sequence_without_progress_restarts_then_fails_with_its_code() -> None:
    # a vehicle that answers every item INVALID_SEQUENCE and never asks for a new one
    def nack_items(m, i):
        return False

    server = MissionServer(1, 1, out_of_sequence="invalid_sequence")
    # renumbered items cannot be out of sequence, so rewrite item 0 as item 2 on the wire
    def shift(msgs):
        return [mavlink.MAVLink_mission_item_int_message(
            m.target_system, m.target_component, 2, m.frame, m.command, m.current,
            m.autocontinue, m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z,
            m.mission_type) if m.get_type() == "MISSION_ITEM_INT" else m for m in msgs]

    client = MissionUploader(ITEMS, target_system=1, restarts=1)
    wire_up, wire_down = Wire(GCS_ID, nack_items), Wire(VEHICLE_ID)
    c_ev, _, _ = run_pair(client, server, start=client.start(0.0),
                          to_server=lambda ms: wire_up(shift(ms)), to_client=wire_down)
    fail = c_ev[-1]
    assert isinstance(fail, Failed) and fail.code == mavlink.MAV_MISSION_INVALID_SEQUENCE
    assert [e.reason for e in c_ev if isinstance(e, Restarted)] == [
        "6 MISSION_ACK MAV_MISSION_INVALID_SEQUENCE without progress"]
    assert "after 1 restarts" in fail.reason
    assert server.items() == ()


@pytest.mark.parametrize("mode", ["rerequest", "ignore", "invalid_sequence"])
def test_stalled_upload_restarts_and_completes(mode) -> None:
    server = MissionServer(1, 1, fault="stall_once", out_of_sequence=mode)
    client, c_ev, s_ev, t, up, _ = upload(server)
    assert client.result == 3
    assert [e.attempt for e in c_ev if isinstance(e, Restarted)] == [1]
    assert [e.what for e in c_ev if isinstance(e, Retry)] == ["MISSION_ITEM_INT"] * 5
    # the restart cancels the vehicle's transfer first, then counts again
    i = up.log.index("MISSION_ACK")
    assert up.log[i + 1] == "MISSION_COUNT"
    assert t == pytest.approx(6 * 1.5)
    assert_same(server.items(), ITEMS)


def test_stalled_download_restarts_and_completes() -> None:
    server = MissionServer(1, 1)
    upload(server)
    server.fault = "stall_once"
    client, c_ev, _, t, up, _ = download(server)
    assert_same(client.result, ITEMS)
    assert [e.attempt for e in c_ev if isinstance(e, Restarted)] == [1]
    assert up.log.count("MISSION_REQUEST_LIST") == 2
    assert t == pytest.approx(6 * 0.25)


def test_download_drops_late_copies_without_rerequest() -> None:
    server = MissionServer(1, 1)
    upload(server)

    def twice(msgs):  # every item arrives twice
        return [c for m in Wire(VEHICLE_ID)(msgs)
                for c in ((m, m) if m.get_type() == "MISSION_ITEM_INT" else (m,))]

    client = MissionDownloader(target_system=1)
    wire_up = Wire(GCS_ID)
    c_ev, _, t = run_pair(client, server, start=client.start(0.0), to_server=wire_up,
                          to_client=twice)
    assert_same(client.result, ITEMS)
    assert wire_up.log.count("MISSION_REQUEST_INT") == 3 and t == 0.0


def test_px4_error_answer_to_download_restarts_it() -> None:
    server = MissionServer(1, 1)
    upload(server)
    state = {"n": 0}

    def error_once(msgs):  # the vehicle's first answer is MAV_MISSION_ERROR
        if state["n"] == 0:
            state["n"] = 1
            msgs = [mavlink.MAVLink_mission_ack_message(255, 190, mavlink.MAV_MISSION_ERROR, 0)]
        return Wire(VEHICLE_ID)(msgs)

    client = MissionDownloader(target_system=1)
    c_ev, _, t = run_pair(client, server, start=client.start(0.0), to_server=Wire(GCS_ID),
                          to_client=error_once)
    assert_same(client.result, ITEMS)
    assert [e.reason for e in c_ev if isinstance(e, Restarted)] == [
        "vehicle answered MAV_MISSION_ERROR"]
    assert t == pytest.approx(1.5)


def test_receiver_rejects_unknown_out_of_sequence_mode() -> None:
    with pytest.raises(ValueError, match="out_of_sequence"):
        MissionServer(1, 1, out_of_sequence="drop")


def test_upload_cancelled_by_the_vehicle_starts_over_and_completes() -> None:
    # ArduPilot ends an upload with MISSION_ACK OPERATION_CANCELLED after 8 s without an item
    server = MissionServer(1, 1)
    state = {"n": 0}

    def cancel_once(msgs):
        out = []
        for m in msgs:
            if m.get_type() == "MISSION_REQUEST_INT" and m.seq == 1 and state["n"] == 0:
                state["n"] = 1
                m = mavlink.MAVLink_mission_ack_message(
                    255, 190, mavlink.MAV_MISSION_OPERATION_CANCELLED, 0)
            out.append(m)
        return Wire(VEHICLE_ID)(out)

    client = MissionUploader(ITEMS, target_system=1)
    wire_up = Wire(GCS_ID)
    c_ev, s_ev, t = run_pair(client, server, start=client.start(0.0), to_server=wire_up,
                             to_client=cancel_once)
    assert client.result == 3
    assert [e.reason for e in c_ev if isinstance(e, Restarted)] == [
        "vehicle answered MAV_MISSION_OPERATION_CANCELLED"]
    assert wire_up.log.count("MISSION_COUNT") == 2 and t == pytest.approx(1.5)
    assert_same(server.items(), ITEMS)
