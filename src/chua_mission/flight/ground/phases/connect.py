"""Phase 1, connect: one link per vehicle, GCS heartbeats, flavour and health, streams, frames.

Each vehicle must send a HEARTBEAT of the autopilot family its profile names, accept the
requested streams (LOCAL_POSITION_NED at the control rate, GLOBAL_POSITION_INT at 1 Hz;
SYS_STATUS and HOME_POSITION once), report healthy sensors and a non-critical state, and be
placed in the mission plane (HOME_POSITION, cross-checked against GLOBAL_POSITION_INT). Any
vehicle that does not is named in the :class:`~chua_mission.flight.ground.state.FlightRefused`.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from typing import Any

from chua_mission.errors import ProtocolError
from chua_mission.flight.ground.state import Flight, FlightRefused, NotReady
from chua_mission.flight.phase import Phase
from chua_mission.flight.settings import VehicleFrame
from chua_mission.flight.vehicle import commands as cmd
from chua_mission.flight.vehicle.link import VehicleLink
from chua_mission.mavlink import flavour
from chua_mission.mavlink.command import COMMAND_RETRIES
from chua_mission.mavlink.dialect import mavlink

MSG_LOCAL = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_GLOBAL = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MSG_HOME = mavlink.MAVLINK_MSG_ID_HOME_POSITION
MSG_SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS
CLOCK_CHECK_S = 0.5  # s of wall time over which a real-time vehicle's clock must advance


async def open_links(f: Flight) -> None:
    """Open every vehicle's link (with its tlog) and start the 1 Hz GCS heartbeat."""
    for aid in f.layout.agents:
        a = f.spec[aid]
        tl = f.log.tlog(f"{aid}-sys{a.system_id}")
        link = VehicleLink(aid, a.connection, a.system_id, tlog=tl.write,
                           local_port=a.connection_port,
                           impair=f.impair if f.impair_links else None)
        link.on_local = lambda lk, aid=aid: f.gate.mark(aid)
        await link.open()
        f.links[aid] = link
    f.tasks.append(asyncio.create_task(cmd.heartbeats(f.links.values())))


async def connect(f: Flight) -> None:
    """Wait for every vehicle, check it, request its streams and place it in the plane."""
    f.phase = f.phase.to(Phase.CONNECT)
    f.say(f"connecting to {len(f.links)} vehicles ...")
    clocks: dict[str, tuple[float, int]] = {}
    await f.on_all({aid: _one(f, aid, clocks) for aid in f.links})
    if not (f.lockstep or f.keep_streams):
        await f.on_all({aid: quiet_streams(f, aid) for aid in f.links})
    if not f.lockstep:
        await asyncio.sleep(max(0.0, CLOCK_CHECK_S - (time.monotonic() - min(
            t for t, _ in clocks.values()))) if clocks else 0.0)
        _check_clocks(f, clocks)
    for aid, link in f.links.items():
        f.event("connected", agent=aid, system_id=link.system_id, flavour=f.flavour[aid].name,
                connection=link.connection, frame_offset=f.frames[aid].offset,
                timesync=f.timesync[aid])
    f.say("all vehicles connected and healthy")


def _check_clocks(f: Flight, clocks: dict[str, tuple[float, int]]) -> None:
    """Real time: every vehicle's time_boot_ms must advance. A lockstep emulator's does not
    (it advances one period per setpoint): flying it in real time would run the mission on a
    clock that is not the vehicles'. The median of the vehicles' real-time factors (vehicle s
    per wall s) calibrates the flight clock; the wall clock refuses vehicles whose clock runs
    at another speed than real time (a simulator slowed down or sped up: its mission, periods
    and timeouts would not be the vehicles').

    The factor is measured between the arrivals of two samples (time_boot_ms over the wall
    time between their receipts), not up to now: on a loaded machine the newest sample may
    have been read a good part of the window ago, which read as a slow clock. Whether the
    clock advances at all is judged up to now (a lockstep emulator sends nothing new)."""
    now = time.monotonic()
    stuck, factors = [], []
    for aid, (t0, ms0) in clocks.items():
        wall = now - t0
        tel = f.links[aid].telemetry
        ms = tel.local.time_boot_ms
        if wall < 0.9 * CLOCK_CHECK_S:
            continue
        if (ms - ms0) / 1e3 / wall < f.clock.stuck_factor:
            stuck.append(f"{f.who(aid)} ({(ms - ms0) / 1e3:.3g} s in {wall:.3g} s)")
        elif tel.local_at - t0 >= 0.5 * CLOCK_CHECK_S:
            factors.append((ms - ms0) / 1e3 / (tel.local_at - t0))
    if stuck:
        raise FlightRefused("vehicle clock not advancing with the wall clock: "
                            + ", ".join(stuck[:5]) + ": a lockstep emulator? fly it with "
                            "--lockstep")
    if not factors:
        return
    factor = float(sorted(factors)[len(factors) // 2])
    f.clock.calibrate(factor)
    # each vehicle's clock offset, taken now while every vehicle's newest sample is fresh: a
    # vehicle first read after the loop stood still (the check of a 30-agent mission: 22-25 s
    # per profile) may be read from its oldest buffered sample while another is read from its
    # newest, and joined at the same reading the two would differ by the stall (15 ArduCopter
    # 14.1 s behind 15 PX4 SIH, all failed "stale" entering offboard). The transit restarts it.
    f.clock.start()
    f.event("vehicle-clock", clock=f.clock.name, speed=f.clock.speed,
            realtime_factor=round(factor, 4))
    why = f.clock.refusal(factor)
    if why is not None:
        raise FlightRefused(why)


async def _one(f: Flight, aid: str, clocks: dict[str, tuple[float, int]]) -> None:
    link = f.links[aid]
    await link.wait_for(lambda t: t.heartbeat is not None, f.settings.connect_timeout_s,
                        "HEARTBEAT")
    ap = link.telemetry.autopilot
    want = flavour.of_profile(f.spec[aid].profile.flavour)
    got = flavour.of_heartbeat(ap)
    if got is None:
        raise FlightRefused(f"{f.who(aid)}: autopilot {ap} is neither PX4 nor ArduPilot")
    if got is not want and f.spec[aid].profile.flavour != "emulated":
        raise FlightRefused(f"{f.who(aid)}: heartbeat says {got.name}, its profile "
                            f"{f.spec[aid].profile.name} is {want.name}")
    f.flavour[aid] = got
    interval_us = 1e6 / f.settings.rate_hz
    for command, msg_id, arg in ((mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, MSG_LOCAL, interval_us),
                                 (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, MSG_GLOBAL, 1e6),
                                 (mavlink.MAV_CMD_REQUEST_MESSAGE, MSG_SYS_STATUS, 0.0),
                                 (mavlink.MAV_CMD_REQUEST_MESSAGE, MSG_HOME, 0.0),
                                 (mavlink.MAV_CMD_REQUEST_MESSAGE, MSG_GLOBAL, 0.0)):
        name = mavlink.mavlink_map[msg_id].msgname if msg_id in mavlink.mavlink_map \
            else str(msg_id)
        try:  # unused params 0: ArduPilot denies a non-zero (or NaN) param3 here
            await f.command(aid, command, (msg_id, arg))
        except ProtocolError as exc:
            if msg_id == MSG_SYS_STATUS and command == mavlink.MAV_CMD_REQUEST_MESSAGE \
                    and "MAV_RESULT_DENIED" in str(exc):
                # PX4 denies a REQUEST_MESSAGE whose stream has nothing new since its last
                # send (seen on a fleet of 12 PX4 SIH for SYS_STATUS, streamed at 5 Hz): the
                # message streams; the wait below still requires it
                f.event("request-denied", agent=aid, message=name)
                continue
            raise NotReady(f"{f.who(aid)}: {exc} (for {name})") from None
    await first_samples(f, aid)
    clocks[aid] = (link.telemetry.local_at, link.telemetry.local.time_boot_ms)
    with contextlib.suppress(ProtocolError):
        await link.wait_for(lambda t: t.home is not None and t.pairs, 2.0,
                            "HOME_POSITION and GLOBAL_POSITION_INT")
    f.timesync[aid] = await timesync(link)
    bad = link.telemetry.unhealthy
    if bad:
        raise NotReady(f"{f.who(aid)}: unhealthy sensors (SYS_STATUS bits {bad:#x})")
    if link.telemetry.failsafe_state is not None:
        raise NotReady(f"{f.who(aid)}: system status "
                            f"{link.telemetry.heartbeat.system_status} "
                            "(critical/emergency)")
    f.frames[aid] = vehicle_frame(f, aid, link)
    await check_tuning(f, aid)


async def first_samples(f: Flight, aid: str) -> None:
    """Wait for the vehicle's first SYS_STATUS and LOCAL_POSITION_NED: 5 s, and on a lossy
    link (``Flight.command``'s retries above the protocol's 5) 1 s more per extra retry, asking
    for the missing ones (REQUEST_MESSAGE) each second after the first five (a lockstep vehicle
    streams only as its periods advance, so a lost one is not followed by another)."""
    link = f.links[aid]

    def seen(t) -> bool:
        return t.sys_status is not None and t.local is not None

    extra = f.retries(aid) - COMMAND_RETRIES
    with contextlib.suppress(ProtocolError):
        await link.wait_for(seen, 5.0, "")
        return
    for _ in range(extra):
        for mid, got in ((MSG_SYS_STATUS, link.telemetry.sys_status),
                         (MSG_LOCAL, link.telemetry.local)):
            if got is None:
                with contextlib.suppress(ProtocolError):
                    await f.command(aid, mavlink.MAV_CMD_REQUEST_MESSAGE, (mid, 0.0))
        with contextlib.suppress(ProtocolError):
            await link.wait_for(seen, 1.0, "")
            return
    if seen(link.telemetry):
        return
    asked = f" (asked again {extra} times)" if extra > 0 else ""
    raise ProtocolError(f"{link.name} (system {link.system_id}, {link.connection}): SYS_STATUS "
                        f"and LOCAL_POSITION_NED not seen within {5 + max(extra, 0)} s{asked}")


# what the flight reads of a vehicle's streams (and the protocols' answers); a stream of
# anything else at QUIET_MIN_HZ or more is turned off on the link (quiet_streams)
READ_STREAMS = frozenset(getattr(mavlink, f"MAVLINK_MSG_ID_{n}") for n in (
    "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "HEARTBEAT", "SYS_STATUS", "HOME_POSITION",
    "EXTENDED_SYS_STATE", "STATUSTEXT", "MISSION_CURRENT", "TIMESYNC", "COMMAND_ACK",
    "PARAM_VALUE", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_REQUEST_INT", "MISSION_ACK"))
QUIET_MIN_HZ = 2.0
QUIET_WINDOW_S = 1.0


def unused_streams(counts: dict[int, int], seconds: float,
                   read: frozenset[int] = READ_STREAMS) -> list[int]:
    """Message ids that arrived at QUIET_MIN_HZ or more in ``seconds`` and that the flight
    does not read."""
    return sorted(mid for mid, n in counts.items()
                  if mid not in read and n >= QUIET_MIN_HZ * seconds)


async def quiet_streams(f: Flight, aid: str) -> None:
    """Turn off, on this link, the vehicle's streams the flight does not read. PX4 SIH
    streams ATTITUDE (100 Hz), HIGHRES_IMU, ODOMETRY, ATTITUDE_QUATERNION ... on its offboard
    instance (373 messages/s, 22.9 kB/s beside the 50 Hz LOCAL_POSITION_NED) and five at 50 Hz
    on its companion instance: messages parsed for nothing, and link budget spent. Counted
    over QUIET_WINDOW_S, turned off with SET_MESSAGE_INTERVAL -1 (per link on PX4 and
    ArduPilot); a refusal is logged, not fatal."""
    link = f.links[aid]
    counts: dict[int, int] = {}

    def count(lk, m) -> None:
        if m.get_srcComponent() == 1:  # the autopilot's own
            counts[m.get_msgId()] = counts.get(m.get_msgId(), 0) + 1

    with link.listening(count):
        await asyncio.sleep(QUIET_WINDOW_S)
    off, kept = [], []
    for mid in unused_streams(counts, QUIET_WINDOW_S):
        name = mavlink.mavlink_map[mid].msgname if mid in mavlink.mavlink_map else str(mid)
        try:
            await f.command(aid, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (mid, -1.0))
            off.append(f"{name} {counts[mid] / QUIET_WINDOW_S:g} Hz")
        except ProtocolError as exc:
            kept.append(f"{name}: {exc}")
    if off or kept:
        f.event("streams-off", agent=aid, off=off, refused=kept)
        f.say(f"{f.who(aid)}: turned off {len(off)} stream(s) the flight does not read"
              + (f" ({', '.join(off)})" if off else "")
              + (f"; refused: {'; '.join(kept)}" if kept else "")
              + " (--keep-streams leaves them)")


async def check_tuning(f: Flight, aid: str) -> None:
    """Read each parameter of the profile's ``[tuning]`` (what its figures assume) from the
    vehicle; warn, naming the parameter and both values, where it differs or cannot be read.
    Not a refusal: the laws stay stable, the formation is only looser (docs/flying-sitl.md)."""
    link, prof = f.links[aid], f.spec[aid].profile
    read = await link.read_params(prof.tuning)
    for name, want in prof.tuning.items():
        got = read.get(name)
        if got is not None and math.isclose(got, want, rel_tol=1e-6, abs_tol=1e-6):
            continue
        seen = "could not be read" if got is None else f"= {got:g} on the vehicle"
        f.say(f"WARNING: {f.who(aid)}: {name} {seen}; profile {prof.name} is tuned for "
              f"{name} = {want:g} (its figures assume it): set it, or expect larger "
              "formation errors")
        f.event("tuning_differs", agent=aid, parameter=name, vehicle=got, profile=want)


def vehicle_frame(f: Flight, aid: str, link: VehicleLink) -> VehicleFrame:
    """The vehicle's local origin in the mission plane: from HOME_POSITION (geodetic home
    and its local position), cross-checked against simultaneous GLOBAL_POSITION_INT /
    LOCAL_POSITION_NED samples; from those samples alone if there is no HOME_POSITION."""
    tel = link.telemetry
    from_pairs = VehicleFrame.from_pairs(f.world.origin, tel.pairs) if tel.pairs else None
    if tel.home is None:
        if from_pairs is None:
            raise FlightRefused(f"{f.who(aid)}: neither HOME_POSITION nor GLOBAL_POSITION_INT "
                                "received: cannot place it in the mission plane")
        return from_pairs
    h = tel.home
    fr = VehicleFrame.from_home(f.world.origin, h.latitude * 1e-7, h.longitude * 1e-7,
                                h.altitude * 1e-3, (h.x, h.y, h.z))
    if from_pairs is not None:
        d = math.hypot(fr.offset[0] - from_pairs.offset[0], fr.offset[1] - from_pairs.offset[1])
        if d > 2.0:
            raise FlightRefused(f"{f.who(aid)}: HOME_POSITION and GLOBAL_POSITION_INT place its "
                                f"local origin {d:.1f} m apart: inconsistent frames")
    return fr


async def timesync(link: VehicleLink) -> dict[str, float] | None:
    """TIMESYNC round trip (MAVLink's time synchronisation): RTT and the
    vehicle clock's offset from ours, logged (the control loop uses the vehicles' own
    time_boot_ms in lockstep and the monotonic clock otherwise). None if unanswered."""
    ts1 = time.monotonic_ns()
    got: asyncio.Future = asyncio.get_running_loop().create_future()

    def hook(lk: VehicleLink, m: Any) -> None:
        if m.get_type() == "TIMESYNC" and m.ts1 == ts1 and not got.done():  # our request back
            got.set_result((m, time.monotonic_ns()))

    with link.listening(hook):
        link.send(mavlink.MAVLink_timesync_message(0, ts1))
        try:
            m, t_back = await asyncio.wait_for(got, 1.0)
        except TimeoutError:
            return None
    rtt = (t_back - ts1) * 1e-9
    return {"rtt_ms": rtt * 1e3, "offset_s": m.tc1 * 1e-9 - (ts1 * 1e-9 + rtt / 2)}
