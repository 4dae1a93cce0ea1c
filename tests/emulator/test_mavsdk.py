"""MAVSDK (mavsdk 4.x, the native binding) connects to and flies emulated vehicles over UDP."""

from __future__ import annotations

import asyncio
import socket

import pytest

from chua_mission.emulator.config import VehicleConfig
from chua_mission.emulator.fleet import Fleet
from chua_mission.emulator.fleet_file import numbered_configs

mavsdk = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import (  # noqa: E402
    AccelerationNed,
    OffboardAsync,
    VelocityNedYaw,
)
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync  # noqa: E402

HOME = (47.397742, 8.545594, 488.0)


async def until(cond, timeout: float = 5.0) -> None:
    async def wait():
        while not cond():
            await asyncio.sleep(0.01)

    await asyncio.wait_for(wait(), timeout)


async def first(agen, pred, timeout: float = 5.0):
    async def wait():
        async for x in agen:
            if pred(x):
                return x

    return await asyncio.wait_for(wait(), timeout)


def gcs() -> Mavsdk:
    return Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))


@pytest.mark.slow
async def test_mavsdk_connects_arms_missions_and_flies_offboard():
    async with Fleet([VehicleConfig(system_id=1, home=HOME)]) as fleet:
        ev = fleet[0]
        async with gcs() as drone:
            await drone.add_any_connection(ev.mavsdk_url)
            system = await drone.first_autopilot(timeout_s=5.0)
            assert system is not None and await system.get_system_id() == 1
            tel, act = TelemetryAsync(system), ActionAsync(system)
            off, mission = OffboardAsync(system), MissionRawAsync(system)

            pos = await first(tel.subscribe_position(), lambda p: p.latitude_deg != 0)
            assert pos.latitude_deg == pytest.approx(HOME[0], abs=1e-6)
            assert pos.absolute_altitude_m == pytest.approx(HOME[2], abs=0.01)

            # the profile's limits as PX4 parameters; COM_OF_LOSS_T is live
            param = ParamAsync(system)
            assert await param.get_param_float("MPC_XY_VEL_MAX") == 12.0
            await param.set_param_float("COM_OF_LOSS_T", 0.5)
            assert ev.vehicle.offboard_loss_timeout_s == 0.5

            # what MAVSDK's examples wait for before arming
            await first(tel.subscribe_health(), lambda h: h.is_global_position_ok
                        and h.is_home_position_ok and h.is_armable)
            await act.arm()
            await first(tel.subscribe_armed(), lambda a: a)

            items = [MissionItem(i, 6, 16, int(i == 0), 1, 0.0, 0.0, 0.0, float("nan"),
                                 473977420 + 1000 * i, 85455940 - 700 * i, 10.0 + i, 0)
                     for i in range(3)]
            await mission.upload_mission(items)
            got = await mission.download_mission()
            assert [(g.seq, g.x, g.y, g.z) for g in got] == [
                (i.seq, i.x, i.y, i.z) for i in items]

            # offboard with velocity setpoints: MAVSDK streams them at 20 Hz
            await off.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
            await until(ev.vehicle.offboard_ready)  # PX4: a setpoint within COM_OF_LOSS_T
            await off.start()
            await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD)
            assert await tel.armed()
            await until(lambda: ev.vehicle.velocity_ned[0] > 0.8)
            # acceleration setpoints
            await off.set_acceleration_ned(AccelerationNed(0.0, 0.5, 0.0))
            await until(lambda: ev.vehicle.setpoint is not None
                        and ev.vehicle.setpoint.kind == "acceleration")
            await until(lambda: ev.vehicle.velocity_ned[1] > 0.2)
            pv = await first(tel.subscribe_position_velocity_ned(),
                             lambda p: p.velocity.east_m_s > 0.2)
            assert pv.position.north_m > 0.5
            await off.stop()
            await first(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def test_mavsdk_discovers_three_vehicles_on_one_client_port():
    port = _free_udp_port()
    configs = numbered_configs(3, VehicleConfig(), client_port=port, shared_client_port=True)
    async with gcs() as drone:
        await drone.add_any_connection(f"udpin://127.0.0.1:{port}")
        async with Fleet(configs) as fleet:
            async def three():
                while len(await drone.get_systems()) < 3:
                    await asyncio.sleep(0.05)

            await asyncio.wait_for(three(), 6.0)
            systems = {await s.get_system_id(): s for s in await drone.get_systems()}
            assert sorted(systems) == [1, 2, 3]
            # arming system 2 arms only vehicle 2
            sys2 = systems[2]
            await ActionAsync(sys2).arm()
            assert [v.vehicle.armed for v in fleet.vehicles] == [False, True, False]
