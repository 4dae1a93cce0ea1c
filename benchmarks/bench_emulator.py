"""Emulator speed: 30 vehicles in real time (CPU share, stream jitter) and in lockstep (sim s/s).

Run: /work/venv/bin/python benchmarks/bench_emulator.py [--count 30] [--duration 10]

The emulator runs in a child process (``--child``) so that its CPU share is its own
(``resource.getrusage`` of that process over the measured window); this process is the client:

- real time: every vehicle streams LOCAL_POSITION_NED and GLOBAL_POSITION_INT at 50 Hz and the
  client sends each a velocity setpoint at 50 Hz (absolute deadlines). Reported: the emulator's
  CPU share of one core, the stream period jitter |interval - 20 ms| of LOCAL_POSITION_NED as
  received by the client (p50, p99, over all vehicles), and the emulator's own step-loop
  lateness (wall time of each fleet step after its deadline).
- lockstep: per period the client sends one setpoint to every vehicle and waits for every
  vehicle's LOCAL_POSITION_NED and GLOBAL_POSITION_INT of the new period (what the runner
  does). Reported: simulated seconds per wall second, emulator CPU per simulated second, and
  the raw pymavlink codec cost of the same messages measured in this run
  (``chua_mission.mavlink.codecbench.codec_cost``, in the emulator process right after the
  lockstep window): the emulator side (decode a setpoint, build and pack both streams) and
  both sides together.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import resource
import subprocess
import sys
import time

from chua_mission.emulator.config import VehicleConfig
from chua_mission.emulator.fleet import Fleet
from chua_mission.emulator.fleet_file import numbered_configs
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.mavlink.dialect import new_codec

PERIOD = 0.02
RATES = {"LOCAL_POSITION_NED": 50.0, "GLOBAL_POSITION_INT": 50.0, "ATTITUDE": 0.0,
         "HOME_POSITION": 0.0, "MISSION_CURRENT": 0.0, "SYS_STATUS": 1.0,
         "EXTENDED_SYS_STATE": 1.0}
LPN = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED
GPI = mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
VEL_MASK = 0b110111000111


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, int(q / 100.0 * len(s)))]


# ------------------------------------------------------------------------------ child (emulator)
async def child(count: int, lockstep: bool) -> None:
    base = VehicleConfig(start_mode="offboard", initial_position_ned=(0.0, 0.0, -10.0),
                         period_s=PERIOD, stream_rates_hz=RATES)
    fleet = Fleet(numbered_configs(count, base), clock="lockstep" if lockstep else "realtime")
    await fleet.start()
    late: list[float] = []
    if not lockstep:
        fleet.lateness = late
    print(json.dumps({"ports": [v.port for v in fleet.vehicles]}), flush=True)
    reader = asyncio.StreamReader()
    await asyncio.get_running_loop().connect_read_pipe(
        lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
    assert (await reader.readline()).strip() == b"start"
    c0, w0, n0 = cpu_s(), time.perf_counter(), len(late)
    ticks0 = sum(v.vehicle.tick for v in fleet.vehicles)
    assert (await reader.readline()).strip() == b"stop"
    c1, w1 = cpu_s(), time.perf_counter()
    ticks = sum(v.vehicle.tick for v in fleet.vehicles) - ticks0
    lat = late[n0:]
    await fleet.stop()
    floor = codec_floor(count) if lockstep else None  # in this process, right after
    print(json.dumps({"floor": floor, "cpu_s": c1 - c0, "wall_s": w1 - w0, "ticks": ticks,
                      "late_p50_ms": pct(lat, 50) * 1e3, "late_p99_ms": pct(lat, 99) * 1e3,
                      "dropped_out": sum(v.stats.dropped_out for v in fleet.vehicles),
                      "datagrams_in": sum(v.stats.datagrams_in for v in fleet.vehicles)}),
          flush=True)


# ------------------------------------------------------------------------------ client
class Client(asyncio.DatagramProtocol):
    """Reads only the frame headers it needs (msgid, sysid, time_boot_ms): the client must not
    be the bottleneck of the measurement."""

    def __init__(self) -> None:
        self.arrivals: dict[int, list[float]] = {}
        self.last_ms: dict[tuple[int, int], int] = {}
        self.waiter: asyncio.Future | None = None
        self.want: set[tuple[int, int]] = set()
        self.want_ms = 0
        self.record = False
        self.transport = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        now = time.perf_counter()
        i, n = 0, len(data)
        while i + 12 <= n and data[i] == 0xFD:
            plen = data[i + 1]
            flen = 12 + plen + (13 if data[i + 2] & 1 else 0)
            msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
            sysid = data[i + 5]
            if msgid in (LPN, GPI):
                ms = int.from_bytes(data[i + 10:i + 14], "little")
                self.last_ms[(sysid, msgid)] = ms
                if msgid == LPN and self.record:
                    self.arrivals.setdefault(sysid, []).append(now)
                if self.waiter is not None and ms >= self.want_ms:
                    self.want.discard((sysid, msgid))
                    if not self.want and not self.waiter.done():
                        self.waiter.set_result(None)
            i += flen


async def timer_baseline(duration: float) -> tuple[float, float]:
    """Lateness p50, p99 (ms) of a bare 50 Hz asyncio timer loop on this machine now: the
    floor of any real-time jitter figure (other processes' load shows here too)."""
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    late = []
    for k in range(1, int(duration / PERIOD)):
        delay = t0 + k * PERIOD - loop.time()
        if delay > 0:
            await asyncio.sleep(delay)
        late.append((loop.time() - (t0 + k * PERIOD)) * 1e3)
    return pct(late, 50), pct(late, 99)


def spawn(count: int, lockstep: bool) -> tuple[subprocess.Popen, list[int]]:
    args = [sys.executable, __file__, "--child", "lockstep" if lockstep else "realtime",
            "--count", str(count)]
    proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    ports = json.loads(proc.stdout.readline())["ports"]
    return proc, ports


def finish(proc: subprocess.Popen) -> dict:
    proc.stdin.write("stop\n")
    proc.stdin.flush()
    res = json.loads(proc.stdout.readline())
    proc.stdin.close()
    proc.wait(timeout=10)
    return res


def setpoint_frames(codec, count: int) -> list[bytes]:
    return [mav.MAVLink_set_position_target_local_ned_message(
        0, i + 1, 1, mav.MAV_FRAME_LOCAL_NED, VEL_MASK, 0, 0, 0, 1.0, 0.5, 0.0, 0, 0, 0, 0, 0
    ).pack(codec) for i in range(count)]


async def realtime(count: int, duration: float, warmup: float) -> dict:
    proc, ports = spawn(count, lockstep=False)
    loop = asyncio.get_running_loop()
    tr, cl = await loop.create_datagram_endpoint(Client, local_addr=("127.0.0.1", 0))
    codec = new_codec(255, 190)
    addrs = [("127.0.0.1", p) for p in ports]
    t0 = loop.time()
    k = 0
    started = False
    end = t0 + warmup + duration
    while True:
        k += 1
        deadline = t0 + k * PERIOD
        if deadline > end:
            break
        delay = deadline - loop.time()
        if delay > 0:
            await asyncio.sleep(delay)
        for a, buf in zip(addrs, setpoint_frames(codec, count), strict=True):
            tr.sendto(buf, a)
        if not started and loop.time() - t0 >= warmup:
            started = True
            cl.record = True
            proc.stdin.write("start\n")
            proc.stdin.flush()
    cl.record = False
    res = finish(proc)
    tr.close()
    jit = []
    for times in cl.arrivals.values():
        jit += [abs((b - a) - PERIOD) * 1e3 for a, b in zip(times, times[1:], strict=False)]
    res.update(cpu_share=res["cpu_s"] / res["wall_s"], jitter_p50_ms=pct(jit, 50),
               jitter_p99_ms=pct(jit, 99), intervals=len(jit),
               vehicles_heard=len(cl.arrivals))
    return res


async def lockstep(count: int, duration: float) -> dict:
    proc, ports = spawn(count, lockstep=True)
    loop = asyncio.get_running_loop()
    tr, cl = await loop.create_datagram_endpoint(Client, local_addr=("127.0.0.1", 0))
    codec = new_codec(255, 190)
    addrs = [("127.0.0.1", p) for p in ports]
    # first contact: every vehicle learns our address and sends its t = 0 state
    hb = mav.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(codec)
    for a in addrs:
        tr.sendto(hb, a)
    await asyncio.sleep(0.2)
    proc.stdin.write("start\n")
    proc.stdin.flush()
    w0 = time.perf_counter()
    ticks = 0
    while time.perf_counter() - w0 < duration:
        ticks += 1
        cl.want = {(i + 1, m) for i in range(count) for m in (LPN, GPI)}
        cl.want_ms = int(round(ticks * PERIOD * 1000))
        cl.waiter = loop.create_future()
        for a, buf in zip(addrs, setpoint_frames(codec, count), strict=True):
            tr.sendto(buf, a)
        await asyncio.wait_for(cl.waiter, 5.0)
    wall = time.perf_counter() - w0
    res = finish(proc)
    tr.close()
    sim = ticks * PERIOD
    res.update(periods=ticks, sim_s=sim, sim_per_wall=sim / wall,
               emulator_cpu_per_sim_s=res["cpu_s"] / sim, client_wall_s=wall)
    return res


def codec_floor(count: int) -> dict:
    from chua_mission.mavlink.codecbench import codec_cost

    cost = {c.name: c for c in codec_cost(
        ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "SET_POSITION_TARGET_LOCAL_NED"),
        n=20000, repeat=3)}
    lpn, gpi, sp = (cost[n] for n in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
                                      "SET_POSITION_TARGET_LOCAL_NED"))
    per_tick_emu = sp.decode_us + lpn.build_pack_us + gpi.build_pack_us  # one vehicle, us
    per_tick_cli = sp.build_pack_us + lpn.decode_us + gpi.decode_us
    ticks_per_sim_s = 1.0 / PERIOD
    return {
        "emulator_side_s_per_sim_s": per_tick_emu * 1e-6 * count * ticks_per_sim_s,
        "both_sides_s_per_sim_s": (per_tick_emu + per_tick_cli) * 1e-6 * count * ticks_per_sim_s,
        "us": {n: (c.build_pack_us, c.decode_us) for n, c in cost.items()},
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=30)
    ap.add_argument("--duration", type=float, default=10.0, help="measured seconds per part")
    ap.add_argument("--warmup", type=float, default=2.0)
    ap.add_argument("--nice", type=int, default=0,
                    help="niceness increment for both processes (negative needs privileges): "
                         "shows how much of the jitter is other processes' load")
    ap.add_argument("--child", choices=("realtime", "lockstep"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.nice and not args.child:
        os.nice(args.nice)  # the child inherits it
    if args.child:
        asyncio.run(child(args.count, args.child == "lockstep"))
        return 0
    print(f"emulator benchmark: {args.count} vehicles, period {PERIOD * 1e3:.0f} ms, "
          f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.2f} (other processes share the machine), nice "
          f"{os.nice(0)}")
    b50, b99 = asyncio.run(timer_baseline(min(args.duration, 5.0)))
    print(f"bare asyncio 50 Hz timer on this machine now: lateness p50 {b50:.2f} ms, "
          f"p99 {b99:.2f} ms")
    rt = asyncio.run(realtime(args.count, args.duration, args.warmup))
    print(f"real time, {args.duration:g} s: LOCAL_POSITION_NED + GLOBAL_POSITION_INT at 50 Hz "
          f"each, 50 Hz setpoints in")
    print(f"  emulator CPU share: {rt['cpu_share'] * 100:.1f} % of one core "
          f"(target <= 50 %)")
    print(f"  LOCAL_POSITION_NED period jitter at the client: p50 {rt['jitter_p50_ms']:.2f} ms, "
          f"p99 {rt['jitter_p99_ms']:.2f} ms ({rt['intervals']} intervals, "
          f"{rt['vehicles_heard']} vehicles)")
    print(f"  emulator step lateness: p50 {rt['late_p50_ms']:.2f} ms, "
          f"p99 {rt['late_p99_ms']:.2f} ms; setpoints received {rt['datagrams_in']}")
    ls = asyncio.run(lockstep(args.count, args.duration))
    floor = ls["floor"]  # measured in the emulator process right after the lockstep run
    print(f"lockstep, {args.duration:g} s wall: {ls['periods']} periods of {args.count} "
          f"vehicles (setpoint in, LOCAL_POSITION_NED + GLOBAL_POSITION_INT out)")
    print(f"  simulated seconds per wall second: {ls['sim_per_wall']:.2f}")
    print(f"  emulator CPU per simulated second: {ls['emulator_cpu_per_sim_s'] * 1e3:.1f} ms; "
          f"pymavlink codec floor of the same messages (emulator side): "
          f"{floor['emulator_side_s_per_sim_s'] * 1e3:.1f} ms -> "
          f"{ls['emulator_cpu_per_sim_s'] / floor['emulator_side_s_per_sim_s']:.1f} x the floor")
    both = floor["both_sides_s_per_sim_s"]
    print(f"  wall per simulated second {1e3 / ls['sim_per_wall']:.1f} ms vs codec floor of "
          f"both sides {both * 1e3:.1f} ms -> {1 / ls['sim_per_wall'] / both:.1f} x")
    print(f"  load average at the end: {os.getloadavg()[0]:.2f}")
    print("  codec us (build+pack, decode): " + ", ".join(
        f"{n} {a:.1f}/{b:.1f}" for n, (a, b) in floor["us"].items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
