"""Over real UDP: one vehicle's hostile input or fault never stops another, the push target
gets each frame once, spoofed ports do not starve a client, FTP / odd mission types / bad
PARAM_SETs are answered."""

from __future__ import annotations

import asyncio
import logging
import os
import struct

import pytest
from conftest import POS_ONLY, VEL_ONLY, heartbeat, open_client

from chua_mission.emulator.config import VehicleConfig
from chua_mission.emulator.fleet import Fleet
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.profiles import builtin_profile_path, load_profile

IDEAL = load_profile(builtin_profile_path("emulated-ideal"))
PX4 = load_profile(builtin_profile_path("px4-multicopter"))


def airborne(system_id: int, **kw) -> VehicleConfig:
    return VehicleConfig(system_id=system_id, profile=IDEAL, start_mode="offboard",
                         initial_position_ned=(0, 0, -10), **kw)


async def keeps_streaming(client, system_id: int, heartbeats: int = 2, timeout: float = 4.0):
    """``heartbeats`` HEARTBEATs and as many GLOBAL_POSITION_INT from ``system_id``."""
    client.drain()
    for kind in ("HEARTBEAT", "GLOBAL_POSITION_INT") * heartbeats:
        await client.recv(lambda m, k=kind: m.get_type() == k and m.get_srcSystem() == system_id,
                          timeout)


async def lockstep_streams(client, system_id: int) -> None:
    """A lockstep vehicle still steps on setpoints and streams (10 Hz = every 5 periods)."""
    client.drain()
    for _ in range(15):
        client.setpoint(system_id, VEL_ONLY)
    for _ in range(3):
        await client.recv(lambda m: m.get_type() == "LOCAL_POSITION_NED"
                          and m.get_srcSystem() == system_id, 4.0)


def hostile(client, target: int) -> None:
    client.setpoint(target, POS_ONLY, pos=(5.0e6, 0.0, 0.0))  # ~5,000 km
    client.setpoint(target, POS_ONLY, pos=(9.0e5, -9.0e5, -9.0e4))  # inside the bounds
    client.setpoint(target, VEL_ONLY, vel=(1e20, 1e20, 0.0))
    client.setpoint(target, 0b110000111111, acc=(1e20, -1e20, 1e20))


@pytest.mark.parametrize("clock", ["realtime", "lockstep"])
@pytest.mark.slow
async def test_hostile_setpoints_to_vehicle_1_leave_vehicle_2_streaming(client_factory, clock):
    async with Fleet([airborne(1), airborne(2)], clock=clock) as fleet:
        c1 = await client_factory(fleet[0].port)
        c2 = await client_factory(fleet[1].port)
        heartbeat(c1)
        heartbeat(c2)
        await c2.recv("HEARTBEAT")
        for _ in range(50):
            hostile(c1, 1)
            if clock == "lockstep":
                c2.setpoint(2, VEL_ONLY)  # vehicle 2 ticks too
            await asyncio.sleep(0.02)
        if clock == "realtime":
            await keeps_streaming(c2, 2)
            await keeps_streaming(c1, 1)  # vehicle 1 clamped, not dead
        else:
            await lockstep_streams(c2, 2)
            await lockstep_streams(c1, 1)
        assert fleet[0].failed is None and fleet[1].failed is None
        assert fleet[0].stats.step_errors == 0 and fleet[0].stats.handler_errors == 0


@pytest.mark.parametrize("clock", ["realtime", "lockstep"])
async def test_an_internal_error_silences_only_that_vehicle(client_factory, clock, caplog):
    async with Fleet([airborne(1), airborne(2)], clock=clock) as fleet:
        def broken():
            raise struct.error("'i' format requires -2147483648 <= number <= 2147483647")

        fleet[0].vehicle.step = broken
        c1 = await client_factory(fleet[0].port)
        c2 = await client_factory(fleet[1].port)
        heartbeat(c1)
        heartbeat(c2)
        with caplog.at_level(logging.ERROR, logger="chua_mission.emulator.fleet"):
            for _ in range(20):
                c1.setpoint(1, VEL_ONLY)
                c2.setpoint(2, VEL_ONLY)
                await asyncio.sleep(0.02)
            if clock == "realtime":
                await keeps_streaming(c2, 2)
            else:
                await lockstep_streams(c2, 2)
        assert fleet[0].failed is not None and "'i' format" in fleet[0].failed
        assert fleet[1].failed is None
        logged = [r for r in caplog.records if "vehicle 1: internal error" in r.getMessage()]
        assert len(logged) == 1  # logged once, not once per datagram or period


async def test_client_port_push_target_gets_each_frame_once():
    client = await open_client(0)
    try:
        cfg = VehicleConfig(system_id=1, profile=PX4, push_to=(("127.0.0.1", client.port),))
        async with Fleet([cfg]) as fleet:
            client.target = ("127.0.0.1", fleet[0].port)
            heartbeat(client)  # it also replies from its push port: a learned peer as well
            await client.recv("HEARTBEAT")
            client.all.clear()
            for _ in range(10):
                await client.recv("LOCAL_POSITION_NED")
            frames = [(m.get_msgId(), m.get_seq()) for m in client.all]
            assert len(frames) == len(set(frames)), "a frame arrived twice"
            assert len(fleet[0].peers.targets) == 1
    finally:
        client.close()


async def test_spoofed_ports_do_not_starve_a_real_client(client_factory):
    cfg = VehicleConfig(system_id=1, profile=PX4, stream_rates_hz={"LOCAL_POSITION_NED": 50.0})
    async with Fleet([cfg]) as fleet:
        port = fleet[0].port
        client = await client_factory(port)
        heartbeat(client)
        await client.recv("LOCAL_POSITION_NED")
        spoofers = [await client_factory(port, system_id=200) for _ in range(64)]
        stop = asyncio.Event()

        async def flood():
            while not stop.is_set():
                for s in spoofers:
                    s.send_raw(os.urandom(40))  # garbage
                    heartbeat(s)  # and valid frames
                await asyncio.sleep(0.01)

        async def keepalive():
            while not stop.is_set():
                heartbeat(client)
                await asyncio.sleep(0.5)

        tasks = [asyncio.create_task(flood()), asyncio.create_task(keepalive())]
        try:
            await asyncio.sleep(0.3)
            client.drain()
            loop = asyncio.get_running_loop()
            t0 = loop.time()
            n = 0
            while loop.time() - t0 < 1.0:
                await client.recv("LOCAL_POSITION_NED", timeout=1.0)
                n += 1
        finally:
            stop.set()
            await asyncio.gather(*tasks)
        assert n >= 40, f"{n} LOCAL_POSITION_NED in 1 s (50 Hz stream)"
        assert ("127.0.0.1", client.port) in fleet[0].peers.heard


async def test_ftp_odd_mission_type_and_bad_param_set_are_answered(client_factory):
    async with Fleet([VehicleConfig(system_id=1, profile=PX4)]) as fleet:
        c = await client_factory(fleet[0].port)
        heartbeat(c)
        req = struct.pack("<HBBBBBBI", 5, 0, 3, 1, 0, 0, 0, 0) + b"/"
        c.send(mav.MAVLink_file_transfer_protocol_message(0, 1, 1, list(req.ljust(251, b"\0"))))
        ftp = await c.recv("FILE_TRANSFER_PROTOCOL", timeout=2.0)
        seq, _, opcode, size, req_op = struct.unpack_from("<HBBBB", bytes(ftp.payload))
        assert (seq, opcode, size, req_op, ftp.payload[12]) == (6, 129, 1, 3, 10)
        c.send(mav.MAVLink_mission_count_message(1, 1, 3, 9))
        ack = await c.recv("MISSION_ACK", timeout=2.0)
        assert ack.type == mav.MAV_MISSION_UNSUPPORTED
        c.send(mav.MAVLink_param_set_message(1, 1, b"MPC_XY_VEL_MAX", 0.0,
                                             mav.MAV_PARAM_TYPE_REAL32))
        pv = await c.recv("PARAM_VALUE", timeout=2.0)
        assert pv.param_id == "MPC_XY_VEL_MAX" and pv.param_value == 12.0
        assert (await c.recv("PARAM_ERROR", timeout=2.0)).error == \
            mav.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE
