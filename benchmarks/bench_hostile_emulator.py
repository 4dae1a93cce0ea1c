"""Hostile input against the emulator: what a real client still gets.

Run: PYTHONPATH=src python benchmarks/bench_hostile_emulator.py [--seconds 5]

- flood: one PX4 vehicle streaming LOCAL_POSITION_NED at 50 Hz to a client that sends a
  HEARTBEAT every 0.5 s, while 64 other UDP ports each send a random 40-byte datagram and a
  valid HEARTBEAT every 10 ms. Reported: the client's stream rate and largest gap, and the
  peer table (learned peers, newcomers refused, peers evicted).
- hostile setpoints: two emulated-ideal vehicles in real time; vehicle 1 gets four hostile
  SET_POSITION_TARGET_LOCAL_NED every 5 ms (position 5,000 km, 900 km, velocity 1e20,
  acceleration 1e20). Reported: vehicle 2's GLOBAL_POSITION_INT rate and largest gap, whether
  vehicle 1 failed, how many setpoints it rejected, where it ended.
- the process's peak RSS.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import resource

from chua_mission.emulator.config import VehicleConfig
from chua_mission.emulator.fleet import Fleet
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.mavlink.dialect import new_codec
from chua_mission.profiles import builtin_profile_path, load_profile

VEL, POS, ACC = 0b110111000111, 0b110111111000, 0b110000111111


class Client(asyncio.DatagramProtocol):
    def __init__(self, target):
        self.codec = new_codec(255, 190)
        self.target = target
        self.arrivals: dict[str, list[float]] = {}

    def connection_made(self, transport):
        self.transport = transport

    def datagram_received(self, data, addr):
        now = asyncio.get_running_loop().time()
        for m in self.codec.parse_buffer(data) or []:
            self.arrivals.setdefault(f"{m.get_srcSystem()}:{m.get_type()}", []).append(now)

    def send(self, msg):
        self.transport.sendto(msg.pack(self.codec), self.target)

    def heartbeat(self):
        self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID,
                                                0, 0, 0, 3))

    def setpoint(self, target, mask, v):
        self.send(mav.MAVLink_set_position_target_local_ned_message(
            0, target, 1, mav.MAV_FRAME_LOCAL_NED, mask, *v, *v, *v, 0.0, 0.0))

    def rate(self, key, t0, t1):
        ts = [t for t in self.arrivals.get(key, []) if t0 <= t <= t1]
        gaps = [b - a for a, b in zip(ts, ts[1:], strict=False)]
        return len(ts) / (t1 - t0), max(gaps, default=t1 - t0)


async def client(port):
    loop = asyncio.get_running_loop()
    _, c = await loop.create_datagram_endpoint(lambda: Client(("127.0.0.1", port)),
                                               local_addr=("127.0.0.1", 0))
    return c


async def flood(seconds):
    prof = load_profile(builtin_profile_path("px4-multicopter"))
    cfg = VehicleConfig(system_id=1, profile=prof, stream_rates_hz={"LOCAL_POSITION_NED": 50.0})
    loop = asyncio.get_running_loop()
    async with Fleet([cfg]) as fleet:
        c = await client(fleet[0].port)
        spoofers = [await client(fleet[0].port) for _ in range(64)]
        t_end = loop.time() + seconds + 0.5
        sent = 0
        next_hb = 0.0
        while loop.time() < t_end:
            if loop.time() >= next_hb:
                c.heartbeat()
                next_hb = loop.time() + 0.5
            for s in spoofers:
                s.transport.sendto(os.urandom(40), s.target)
                s.heartbeat()
                sent += 2
            await asyncio.sleep(0.01)
        hz, gap = c.rate("1:LOCAL_POSITION_NED", t_end - seconds, t_end)
        p = fleet[0].peers
        print(f"flood: {sent} datagrams from 64 ports in {seconds + 0.5:.1f} s; client "
              f"LOCAL_POSITION_NED {hz:.1f} Hz (stream 50 Hz), largest gap {gap * 1e3:.0f} ms; "
              f"peers {len(p)}, newcomers refused {p.refused}, evicted {p.evicted}")


async def hostile(seconds):
    ideal = load_profile(builtin_profile_path("emulated-ideal"))
    cfgs = [VehicleConfig(system_id=i, profile=ideal, start_mode="offboard",
                          initial_position_ned=(0, 0, -10)) for i in (1, 2)]
    loop = asyncio.get_running_loop()
    async with Fleet(cfgs) as fleet:
        c1, c2 = await client(fleet[0].port), await client(fleet[1].port)
        c1.heartbeat()
        c2.heartbeat()
        t0 = loop.time()
        n = 0
        while loop.time() < t0 + seconds:
            c1.setpoint(1, POS, (5.0e6, 0.0, 0.0))
            c1.setpoint(1, POS, (9.0e5, -9.0e5, -9.0e4))
            c1.setpoint(1, VEL, (1e20, 1e20, 0.0))
            c1.setpoint(1, ACC, (1e20, -1e20, 1e20))
            n += 4
            await asyncio.sleep(0.005)
        hz, gap = c2.rate("2:GLOBAL_POSITION_INT", t0 + 0.2, loop.time())
        v1 = fleet[0].vehicle
        print(f"hostile: {n} setpoints to vehicle 1 in {seconds:.1f} s; vehicle 2 "
              f"GLOBAL_POSITION_INT {hz:.1f} Hz (stream 10 Hz), largest gap {gap * 1e3:.0f} ms; "
              f"vehicle 1 failed: {fleet[0].failed}, rejected {v1.counters.setpoints_rejected}, "
              f"at {tuple(round(x) for x in v1.position_ned)} m NED")


async def main(seconds):
    await flood(seconds)
    await hostile(seconds)
    print(f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    asyncio.run(main(ap.parse_args().seconds))
