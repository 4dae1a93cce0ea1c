"""Each injected fault produces the protocol behaviour a client must recover from (real UDP)."""

from __future__ import annotations

import asyncio
import time

import pytest
from conftest import NAN, VEL_ONLY, heartbeat

from chua_mission.emulator.config import FaultConfig, VehicleConfig, parse_fault
from chua_mission.emulator.fleet import Fleet
from chua_mission.errors import ConfigError
from chua_mission.mavlink.dialect import mavlink as mav

ARM = mav.MAV_CMD_COMPONENT_ARM_DISARM
ITEM = (473977420, 85455940, 10.0)


async def fleet_client(client_factory, fleet):
    c = await client_factory(fleet[0].port)
    heartbeat(c)
    await c.recv("HEARTBEAT")
    return c


async def nothing(c, kind: str, within: float) -> bool:
    """True if no ``kind`` message arrives within ``within`` s (the fault's silence)."""
    try:
        await c.recv(kind, timeout=within)
    except TimeoutError:
        return True
    return False


def item(seq: int):
    return mav.MAVLink_mission_item_int_message(
        1, 1, seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_WAYPOINT, 0, 1,
        0, 0, 0, NAN, ITEM[0] + seq, ITEM[1], ITEM[2], 0)


async def upload(c, n: int) -> None:
    c.send(mav.MAVLink_mission_count_message(1, 1, n, 0))
    for _ in range(n):
        req = await c.recv("MISSION_REQUEST_INT")
        c.send(item(req.seq))


def fleet_with(**faults):
    return Fleet([VehicleConfig(system_id=1, faults=FaultConfig(**faults))], clock="lockstep")


async def test_mission_no_response(client_factory):
    async with fleet_with(mission="no-response") as fleet:
        c = await fleet_client(client_factory, fleet)
        c.send(mav.MAVLink_mission_count_message(1, 1, 2, 0))
        assert await nothing(c, "MISSION_REQUEST_INT", 0.4)
        c.send(mav.MAVLink_mission_request_list_message(1, 1, 0))
        assert await nothing(c, "MISSION_COUNT", 0.3)


async def test_mission_first_response_dropped_then_retry_works(client_factory):
    async with fleet_with(mission="first-response-dropped") as fleet:
        c = await fleet_client(client_factory, fleet)
        c.send(mav.MAVLink_mission_request_list_message(1, 1, 0))
        assert await nothing(c, "MISSION_COUNT", 0.2)
        c.send(mav.MAVLink_mission_request_list_message(1, 1, 0))  # the client's retry
        cnt = await c.recv("MISSION_COUNT")
        assert cnt.count == 0
        c.send(mav.MAVLink_mission_ack_message(1, 1, 0, 0))
        t0 = time.monotonic()
        c.send(mav.MAVLink_mission_count_message(1, 1, 1, 0))
        req = await c.recv("MISSION_REQUEST_INT")  # the retry of MISSION_COUNT or the
        assert time.monotonic() - t0 > 0.2  # vehicle's own 250 ms re-request
        c.send(item(req.seq))
        assert (await c.recv("MISSION_ACK")).type == mav.MAV_MISSION_ACCEPTED


async def test_mission_wrong_sequence_on_upload_and_download(client_factory):
    async with fleet_with(mission="wrong-sequence") as fleet:
        c = await fleet_client(client_factory, fleet)
        c.send(mav.MAVLink_mission_count_message(1, 1, 2, 0))
        reqs = []
        while True:
            m = await c.recv(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ACK"))
            if m.get_type() == "MISSION_ACK":
                break
            reqs.append(m.seq)
            c.send(item(m.seq))  # a naive client answers whatever is asked
        assert m.type == mav.MAV_MISSION_ACCEPTED
        assert reqs[0] == 1 and reqs[1:] == [0, 1]  # item 1 dropped, 0 re-requested
        c.send(mav.MAVLink_mission_request_list_message(1, 1, 0))
        assert (await c.recv("MISSION_COUNT")).count == 2
        c.send(mav.MAVLink_mission_request_int_message(1, 1, 0, 0))
        wrong = await c.recv("MISSION_ITEM_INT")
        assert wrong.seq == 1  # asked for 0
        c.send(mav.MAVLink_mission_request_int_message(1, 1, 0, 0))  # re-request
        right = await c.recv("MISSION_ITEM_INT")
        assert right.seq == 0 and right.x == ITEM[0]


async def test_mission_error_ack(client_factory):
    async with fleet_with(mission="error-ack") as fleet:
        c = await fleet_client(client_factory, fleet)
        c.send(mav.MAVLink_mission_count_message(1, 1, 2, 0))
        ack = await c.recv("MISSION_ACK")
        assert ack.type == mav.MAV_MISSION_ERROR
        assert fleet[0].vehicle.mission.items() == ()


async def test_mission_missing_final_ack_but_stored(client_factory):
    async with fleet_with(mission="missing-final-ack") as fleet:
        c = await fleet_client(client_factory, fleet)
        await upload(c, 2)
        assert await nothing(c, "MISSION_ACK", 0.4)
        c.send(mav.MAVLink_mission_request_list_message(1, 1, 0))  # read back: it arrived
        assert (await c.recv("MISSION_COUNT")).count == 2


async def test_command_no_ack(client_factory):
    async with fleet_with(command="no-ack", command_ids=(ARM,)) as fleet:
        c = await fleet_client(client_factory, fleet)
        with pytest.raises(TimeoutError):
            await c.command(1, ARM, 1, timeout=0.3)
        assert not fleet[0].vehicle.armed
        # other commands still work
        ack = await c.command(1, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION)
        assert ack.result == mav.MAV_RESULT_ACCEPTED


async def test_command_fail_once_then_retry_accepted(client_factory):
    async with fleet_with(command="fail-once") as fleet:
        c = await fleet_client(client_factory, fleet)
        first = await c.command(1, ARM, 1)
        assert first.result == mav.MAV_RESULT_TEMPORARILY_REJECTED
        assert not fleet[0].vehicle.armed
        second = await c.command(1, ARM, 1)
        assert second.result == mav.MAV_RESULT_ACCEPTED and fleet[0].vehicle.armed


async def test_command_in_progress_then_result(client_factory):
    async with fleet_with(command="in-progress", command_ids=(ARM,), in_progress_s=0.3) as fleet:
        c = await fleet_client(client_factory, fleet)
        t0 = time.monotonic()
        ack = await c.command(1, ARM, 1)
        assert ack.result == mav.MAV_RESULT_IN_PROGRESS and not fleet[0].vehicle.armed
        # a retry while in progress is answered IN_PROGRESS again, not run twice
        again = await c.command(1, ARM, 1, confirmation=1)
        assert again.result == mav.MAV_RESULT_IN_PROGRESS
        final = await c.recv(lambda m: m.get_type() == "COMMAND_ACK"
                             and m.result == mav.MAV_RESULT_ACCEPTED)
        assert final.command == ARM and time.monotonic() - t0 >= 0.3
        assert fleet[0].vehicle.armed


async def test_link_loss_percentage(client_factory):
    async with fleet_with(link_loss=0.5) as fleet:
        c = await client_factory(fleet[0].port)
        for i in range(400):
            c.send(mav.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", -1))
            if i % 10 == 9:
                await asyncio.sleep(0)  # let the vehicle read its socket
        got = 0
        try:
            while True:
                await c.recv("PARAM_VALUE", timeout=0.3)
                got += 1
        except TimeoutError:
            pass
        st = fleet[0].stats
        n = st.datagrams_in
        assert n > 200
        assert 0.4 * n < st.dropped_in < 0.6 * n
        assert 0.15 * n < got < 0.35 * n  # both directions: about a quarter gets through


async def test_link_latency(client_factory):
    async with fleet_with(link_latency_s=0.1) as fleet:
        c = await client_factory(fleet[0].port)
        t0 = time.monotonic()
        await c.command(1, mav.MAV_CMD_REQUEST_MESSAGE, mav.MAVLINK_MSG_ID_HOME_POSITION)
        assert time.monotonic() - t0 >= 0.2  # 100 ms each way


async def test_outage_window_triggers_offboard_loss_in_lockstep(client_factory):
    cfg = VehicleConfig(system_id=1, start_mode="offboard", initial_position_ned=(0, 0, -10),
                        faults=FaultConfig(outage=(0.2, 1.6)),
                        stream_rates_hz={"LOCAL_POSITION_NED": 50.0})
    async with Fleet([cfg], clock="lockstep") as fleet:
        ev = fleet[0]
        c = await client_factory(ev.port)
        for k in range(100):
            before = ev.vehicle.tick
            c.setpoint(1, VEL_ONLY, vel=(1.0, 0.0, 0.0))

            async def advanced(before=before):
                while ev.vehicle.tick == before:
                    await asyncio.sleep(0.001)

            await asyncio.wait_for(advanced(), 2.0)
            if k == 20:
                assert ev.vehicle.mode == "offboard"
        # setpoints of 0.2..1.6 s were lost: offboard lost after COM_OF_LOSS_T = 1 s
        assert ev.vehicle.mode == "hold" and ev.vehicle.counters.offboard_losses == 1
        assert ev.stats.dropped_in >= 65
        assert 0.2 <= ev.vehicle.t


def test_fault_strings_parse_and_bad_ones_are_named():
    f = parse_fault("command=fail-once@400,22")
    assert f.command == "fail-once" and f.command_ids == (400, 22)
    assert parse_fault("loss=25").link_loss == 0.25
    assert parse_fault("outage=1:2.5").outage == (1.0, 2.5)
    with pytest.raises(ConfigError, match="outage"):
        parse_fault("outage=3:1")
    with pytest.raises(ConfigError, match="loss"):
        parse_fault("loss=150")
    with pytest.raises(ConfigError, match="KIND"):
        parse_fault("jitter=3")


class _LoopClock:
    def now(self):
        return asyncio.get_running_loop().time()


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
async def test_upload_recovers_from_late_copies_and_a_stall_over_udp(flavour):
    """Real UDP: each family's answer to the late copies of a slow machine (ArduPilot:
    MISSION_ACK INVALID_SEQUENCE, transfer open; PX4: ignored), then a stalled transfer that
    the uploader starts over; both end with the plan stored and read back."""
    from chua_mission.mavlink.link import open_link, run_client
    from chua_mission.mavlink.mission_client import MissionDownloader, MissionUploader
    from chua_mission.mavlink.mission_item import MissionItem

    items = [MissionItem.waypoint(i, 47.3977 + 1e-4 * i, 8.5456, 10.0) for i in range(3)]
    for fault in ("duplicate-request", "stall-once"):
        cfg = VehicleConfig(system_id=1, flavour=flavour, faults=FaultConfig(mission=fault))
        async with Fleet([cfg], clock="realtime") as fleet:
            async with await open_link(fleet.connection_strings[0], system_id=255,
                                       component_id=190) as gcs:
                up = MissionUploader(items, target_system=1, timeout=0.3)
                assert await asyncio.wait_for(run_client(gcs, up, clock=_LoopClock()), 20) == 3
                if fault == "duplicate-request":
                    assert up.restarted == 0
                    assert (up.invalid_sequence > 0) == (flavour == "ardupilot")
                else:
                    assert up.restarted == 1
                back = await asyncio.wait_for(
                    run_client(gcs, MissionDownloader(target_system=1), clock=_LoopClock()), 20)
                first = 1 if flavour == "ardupilot" else 0  # ArduPilot keeps HOME at seq 0
                assert [(b.x, b.y) for b in back[first:]] == [(a.x, a.y) for a in items[first:]]
