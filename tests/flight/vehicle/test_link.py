"""A vehicle shared by the ground station and its companion's agent (found on PX4
SITL): the autopilot forwards the companion's HEARTBEAT (same system id, no autopilot) to the
ground station and sends its COMMAND_ACKs on every link. Neither may be taken for the
vehicle's own: real UDP on 127.0.0.1, a scripted vehicle."""

from __future__ import annotations

import asyncio
import socket

import pytest

from chua_mission.errors import ProtocolError
from chua_mission.flight.vehicle import commands as cmd
from chua_mission.flight.vehicle.link import VehicleLink
from chua_mission.mavlink.dialect import mavlink, new_codec, pack_message


@pytest.fixture
async def vehicle():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    link = VehicleLink("L1", f"udpout:127.0.0.1:{s.getsockname()[1]}", 1)
    await link.open()
    yield s, link
    link.close()
    s.close()


async def _from(s, timeout=5.0):
    loop = asyncio.get_running_loop()
    return await asyncio.wait_for(loop.sock_recvfrom(s, 4096), timeout)


def _frame(sid: int, comp: int, msg) -> bytes:
    return bytes(pack_message(new_codec(sid, comp), msg))


async def test_a_companions_forwarded_heartbeat_is_not_the_vehicles(vehicle):
    s, link = vehicle
    link.send(cmd.gcs_heartbeat())
    _, addr = await _from(s)
    companion = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                                  mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
    s.sendto(_frame(1, 191, companion), addr)
    marker = mavlink.MAVLink_sys_status_message(0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    s.sendto(_frame(1, 1, marker), addr)  # arrives after the companion's heartbeat
    await link.wait_for(lambda t: t.sys_status is not None, 5.0, "SYS_STATUS")
    assert link.telemetry.heartbeat is None  # the companion's was not taken
    autopilot = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR,
                                                  mavlink.MAV_AUTOPILOT_PX4, 0, 0, 4, 3)
    s.sendto(_frame(1, 1, autopilot), addr)
    await link.wait_for(lambda t: t.heartbeat is not None, 5.0, "HEARTBEAT")
    assert link.telemetry.autopilot == mavlink.MAV_AUTOPILOT_PX4


async def test_a_command_ack_addressed_to_the_companion_does_not_answer_the_station(vehicle):
    s, link = vehicle
    task = asyncio.create_task(link.run_machine(
        cmd.command(1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (32, 20000))))
    data, addr = await _from(s)
    (req,) = new_codec(1, 1).parse_buffer(data)
    assert req.get_type() == "COMMAND_LONG"

    def ack(result, target):
        return _frame(1, 1, mavlink.MAVLink_command_ack_message(
            req.command, result, 0, 0, target, 191 if target == 1 else 190))

    s.sendto(ack(mavlink.MAV_RESULT_DENIED, 1), addr)  # the agent's (system 1, comp 191)
    s.sendto(ack(mavlink.MAV_RESULT_ACCEPTED, 245), addr)  # ours
    await asyncio.wait_for(task, 5.0)
    # and the other way round: a denial addressed to us fails the command
    task = asyncio.create_task(link.run_machine(
        cmd.command(1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (32, 20000))))
    data, addr = await _from(s)
    s.sendto(ack(mavlink.MAV_RESULT_ACCEPTED, 1), addr)
    s.sendto(ack(mavlink.MAV_RESULT_DENIED, 245), addr)
    with pytest.raises(ProtocolError, match="DENIED"):
        await asyncio.wait_for(task, 5.0)


async def test_telemetry_older_than_the_newest_is_dropped_a_reboot_is_not(vehicle):
    # a link that reorders (radio jitter, a late duplicate) delivers an older
    # LOCAL_POSITION_NED after a newer one: it must not replace the newer state, nor count as
    # the period's news; a jump back of more than 10 s is a rebooted autopilot
    s, link = vehicle
    link.send(cmd.gcs_heartbeat())
    _, addr = await _from(s)

    def local(ms: int, x: float):
        return _frame(1, 1, mavlink.MAVLink_local_position_ned_message(ms, x, 0, -10, 1, 0, 0))

    for k, (ms, x) in enumerate(((20_000, 2.0), (19_980, 1.0), (20_020, 3.0)), 1):
        s.sendto(local(ms, x), addr)
        await link.wait_for(lambda t, k=k: link.local_count + link.older_samples >= k, 5.0,
                            "LOCAL_POSITION_NED")
    assert (link.telemetry.local.time_boot_ms, link.telemetry.local.x) == (20_020, 3.0)
    assert (link.local_count, link.older_samples) == (2, 1)
    s.sendto(local(500, 9.0), addr)  # 19.5 s back: the autopilot restarted
    await link.wait_for(lambda t: t.local.time_boot_ms == 500, 5.0, "LOCAL_POSITION_NED")
    assert (link.local_count, link.older_samples) == (3, 1)
