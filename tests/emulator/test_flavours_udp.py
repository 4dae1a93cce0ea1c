"""Over real UDP: the ArduPilot and PX4 flavours answer as the real autopilots did in SITL
(SET_MESSAGE_INTERVAL params, HOME at mission seq 0, takeoff cancelled by setpoints, PX4's
OFFBOARD entry with MAVSDK's usual set_velocity_ned() then offboard.start())."""

from __future__ import annotations

import asyncio

import pytest
from conftest import NAN, VEL_ONLY, heartbeat

from chua_mission.emulator.config import FaultConfig, VehicleConfig
from chua_mission.emulator.fleet import Fleet
from chua_mission.emulator.vehicle import AP_GUIDED
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.profiles import builtin_profile_path, load_profile

AP = load_profile(builtin_profile_path("ardupilot-copter"))
PX4 = load_profile(builtin_profile_path("px4-multicopter"))
HOME = (47.397742, 8.545594, 488.0)
LPN = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
SMI = mav.MAV_CMD_SET_MESSAGE_INTERVAL


async def test_set_message_interval_nan_params_per_flavour(client_factory):
    configs = [VehicleConfig(system_id=1, profile=AP), VehicleConfig(system_id=2, profile=PX4)]
    async with Fleet(configs) as fleet:
        ap = await client_factory(fleet[0].port)
        px4 = await client_factory(fleet[1].port)
        heartbeat(ap)
        heartbeat(px4)
        # the conftest client fills unused params with NaN, as the runner used to
        assert (await ap.command(1, SMI, LPN, 20000)).result == mav.MAV_RESULT_DENIED
        assert (await ap.command(1, SMI, LPN, 20000, 0, 0, 0, 0, 0)).result == \
            mav.MAV_RESULT_ACCEPTED
        assert (await px4.command(2, SMI, LPN, 20000)).result == mav.MAV_RESULT_ACCEPTED
        hb = await px4.command(2, SMI, mav.MAVLINK_MSG_ID_HEARTBEAT, 100000, 0, 0, 0, 0, 0)
        assert hb.result == mav.MAV_RESULT_FAILED


async def test_ardupilot_fpe_trap_vehicle_goes_silent_over_udp(client_factory):
    cfg = VehicleConfig(system_id=1, profile=AP, faults=FaultConfig(fpe_trap=True))
    async with Fleet([cfg]) as fleet:
        c = await client_factory(fleet[0].port)
        heartbeat(c)
        await c.recv("HEARTBEAT")
        c.send(mav.MAVLink_command_long_message(1, 1, SMI, 0, LPN, 20000, NAN, 0, 0, 0, 0))
        await asyncio.wait_for(_until(lambda: fleet[0].vehicle.crashed), 5.0)
        c.drain()
        with pytest.raises(asyncio.TimeoutError):
            await c.recv(lambda m: True, timeout=1.5)  # not even a heartbeat


async def _until(cond) -> None:
    while not cond():
        await asyncio.sleep(0.01)


async def test_ardupilot_mission_round_trip_has_home_at_seq_0(client_factory):
    async with Fleet([VehicleConfig(system_id=1, profile=AP, home=HOME)]) as fleet:
        c = await client_factory(fleet[0].port)
        heartbeat(c)
        items = [(473977420 + 1000 * i, 85455940 + 500 * i, 10.0 + i) for i in range(3)]
        c.send(mav.MAVLink_mission_count_message(1, 1, len(items), 0))
        for seq, (x, y, z) in enumerate(items):
            req = await c.recv("MISSION_REQUEST_INT")
            assert req.seq == seq
            c.send(mav.MAVLink_mission_item_int_message(
                1, 1, seq, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_WAYPOINT, 0, 1,
                0, 0, 0, 0, x, y, z, 0))
        assert (await c.recv("MISSION_ACK")).type == mav.MAV_MISSION_ACCEPTED
        c.send(mav.MAVLink_mission_request_list_message(1, 1, 0))
        assert (await c.recv("MISSION_COUNT")).count == 3
        got = []
        for seq in range(3):
            c.send(mav.MAVLink_mission_request_int_message(1, 1, seq, 0))
            got.append(await c.recv("MISSION_ITEM_INT"))
        c.send(mav.MAVLink_mission_ack_message(1, 1, mav.MAV_MISSION_ACCEPTED, 0))
        assert (got[0].frame, got[0].x, got[0].y) == (mav.MAV_FRAME_GLOBAL, 473977420, 85455940)
        assert got[0].z == pytest.approx(HOME[2])
        assert [(g.frame, g.x, g.y, g.z) for g in got[1:]] == [
            (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, x, y, z) for x, y, z in items[1:]]


async def test_ardupilot_takeoff_cancelled_by_streamed_setpoints(client_factory):
    async with Fleet([VehicleConfig(system_id=1, profile=AP)]) as fleet:
        v = fleet[0].vehicle
        c = await client_factory(fleet[0].port)
        heartbeat(c)
        zero = (0, 0, 0, 0, 0)
        assert (await c.command(1, mav.MAV_CMD_DO_SET_MODE, 1, AP_GUIDED, *zero)).result == 0
        assert (await c.command(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, *zero)).result == 0
        ack = await c.command(1, mav.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        t0 = v.t
        while v.t - t0 < 1.5:  # 20 Hz zero-velocity setpoints from right after the ACK
            c.setpoint(1, VEL_ONLY)
            await asyncio.sleep(0.05)
        assert v.mode == "offboard" and v.armed and v.custom_mode == AP_GUIDED
        lpn = await c.recv("LOCAL_POSITION_NED")
        assert lpn.z > -0.05  # stayed on the ground


async def test_mavsdk_set_velocity_then_offboard_start_is_accepted_at_once():
    mavsdk = pytest.importorskip("mavsdk.asyncio")
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw
    from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync

    cfg = VehicleConfig(system_id=1, profile=PX4, home=HOME)
    async with Fleet([cfg]) as fleet:
        ev = fleet[0]
        config = mavsdk.Configuration.create_with_component_type(
            mavsdk.ComponentType.GROUND_STATION)
        async with mavsdk.Mavsdk(config) as drone:
            await drone.add_any_connection(ev.mavsdk_url)
            system = await drone.first_autopilot(timeout_s=5.0)
            tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

            async def armed():
                async for a in tel.subscribe_armed():
                    if a:
                        return

            await act.arm()
            await asyncio.wait_for(armed(), 5.0)
            # MAVSDK's offboard example: one setpoint, then start at once (< 1 s of stream)
            await off.set_velocity_ned(VelocityNedYaw(0.5, 0.0, 0.0, 0.0))
            await off.start()  # raises OffboardError if the vehicle refuses

            async def offboard_mode():
                async for m in tel.subscribe_flight_mode():
                    if m == FlightMode.OFFBOARD:
                        return

            await asyncio.wait_for(offboard_mode(), 5.0)
            assert ev.vehicle.mode == "offboard"
            await off.stop()
