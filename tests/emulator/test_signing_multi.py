"""MAVLink 2 signing at the vehicle, and several vehicles sharing one client port (real UDP)."""

from __future__ import annotations

import asyncio
import hashlib

from conftest import VEL_ONLY, open_client

from chua_mission.emulator.config import VehicleConfig
from chua_mission.emulator.fleet import Fleet
from chua_mission.emulator.fleet_file import numbered_configs
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.mavlink.signing import signing_timestamp

KEY = bytes(range(32))
ARM = mav.MAV_CMD_COMPONENT_ARM_DISARM


def sign(client, key: bytes) -> None:
    s = client.codec.signing
    s.secret_key = key
    s.sign_outgoing = True
    s.link_id = 1
    s.timestamp = signing_timestamp()


def arm_msg():
    return mav.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)


async def test_signing_rejects_unsigned_forged_and_replayed(client_factory):
    async with Fleet([VehicleConfig(system_id=1, signing_key=KEY)], clock="lockstep") as fleet:
        ev = fleet[0]
        good = await client_factory(ev.port)
        forger = await client_factory(ev.port, system_id=254)
        plain = await client_factory(ev.port, system_id=253)
        # an unsigned HEARTBEAT is accepted (PX4 does), and what the vehicle sends is signed
        plain.send(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
        hb = await plain.recv("HEARTBEAT")
        buf = bytes(hb.get_msgbuf())
        assert buf[2] & 0x01  # MAVLINK_IFLAG_SIGNED
        assert hashlib.sha256(KEY + buf[:-6]).digest()[:6] == buf[-6:]
        assert ev.stats.signing.unsigned_allowed == 1

        # unsigned command: rejected, no ACK, not armed
        plain.send(arm_msg())
        await asyncio.wait_for(_until(lambda: ev.stats.signing.unsigned == 1), 2)
        assert not ev.vehicle.armed

        # signed with another key: forged
        sign(forger, bytes(32))
        forger.send(arm_msg())
        await asyncio.wait_for(_until(lambda: ev.stats.signing.bad_signature == 1), 2)
        assert not ev.vehicle.armed

        # signed with the key: accepted
        sign(good, KEY)
        raw = good.send(arm_msg())
        ack = await good.recv("COMMAND_ACK")
        assert ack.result == mav.MAV_RESULT_ACCEPTED and ev.vehicle.armed
        assert ev.stats.signing.accepted >= 1

        # the same signed bytes again: replayed, not executed (disarm would have run)
        disarm = mav.MAVLink_command_long_message(1, 1, ARM, 0, 0, 0, 0, 0, 0, 0, 0)
        raw = good.send(disarm)
        assert (await good.recv("COMMAND_ACK")).result == mav.MAV_RESULT_ACCEPTED
        assert not ev.vehicle.armed
        good.send(arm_msg())
        await good.recv("COMMAND_ACK")
        assert ev.vehicle.armed
        good.send_raw(raw)  # replay of the old disarm
        await asyncio.wait_for(_until(lambda: ev.stats.signing.replayed == 1), 2)
        assert ev.vehicle.armed


async def _until(cond):
    while not cond():
        await asyncio.sleep(0.002)


async def test_three_vehicles_on_one_client_port_and_commands_stay_with_their_target():
    client = await open_client(0)  # its port is the shared client port
    try:
        base = VehicleConfig(start_mode="offboard", initial_position_ned=(0.0, 0.0, -5.0),
                             stream_rates_hz={"LOCAL_POSITION_NED": 50.0})
        configs = numbered_configs(3, base, client_port=client.port, shared_client_port=True)
        async with Fleet(configs, clock="lockstep") as fleet:
            seen: dict[int, tuple] = {}
            while len(seen) < 3:  # every vehicle announces itself to the shared port
                m = await client.recv("HEARTBEAT")
                seen[m.get_srcSystem()] = m
            assert sorted(seen) == [1, 2, 3]
            addrs = [("127.0.0.1", v.port) for v in fleet.vehicles]
            # a client on a shared port sends to every vehicle; only the target acts
            for _ in range(50):
                for a in addrs:
                    client.send(mav.MAVLink_set_position_target_local_ned_message(
                        0, 2, 1, mav.MAV_FRAME_LOCAL_NED, VEL_ONLY, 0, 0, 0, 2.0, 0, 0,
                        0, 0, 0, 0, 0), a)
                await client.recv(lambda m: m.get_type() == "LOCAL_POSITION_NED"
                                  and m.get_srcSystem() == 2)
            for a in addrs:
                client.send(mav.MAVLink_command_long_message(
                    2, 1, mav.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0), a)
            ack = await client.recv("COMMAND_ACK")
            assert ack.get_srcSystem() == 2 and ack.result == mav.MAV_RESULT_ACCEPTED
            v1, v2, v3 = (v.vehicle for v in fleet.vehicles)
            assert v2.position_ned[0] > 1.0
            assert v1.position_ned == (0.0, 0.0, -5.0) == v3.position_ned
            assert v1.tick == 0 == v3.tick
            assert v1.counters.ignored_other_target > 0
            assert v2.mode == "land" and v1.mode == "offboard" == v3.mode
    finally:
        client.close()


async def test_malformed_bytes_are_counted_and_the_next_frame_still_handled(client_factory):
    async with Fleet([VehicleConfig(system_id=1)], clock="lockstep") as fleet:
        c = await client_factory(fleet[0].port)
        good = mav.MAVLink_command_long_message(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(c.codec)
        c.send_raw(good[:12])  # a truncated frame: counted, dropped with its datagram
        c.send_raw(b"\x01garbage" + good)
        ack = await c.recv("COMMAND_ACK")
        assert ack.result == mav.MAV_RESULT_ACCEPTED and fleet[0].vehicle.armed
        assert fleet[0].stats.malformed_bytes == 12 + 8
