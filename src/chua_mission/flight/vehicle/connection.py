"""One vehicle's connection: its link, and what the connect checks learn of it.

A :class:`Connection` is what the ground station (``fly``: one per vehicle of the fleet,
:mod:`chua_mission.flight.ground.phases.connect`) and the onboard agent (its own autopilot,
:mod:`chua_mission.flight.onboard.agent`) both hold of a vehicle: the link, the command with
the runner's retry rule, its autopilot's modes (hold and land to finish it), and the connect
checks: the HEARTBEAT of the autopilot family the
profile names, the requested streams (LOCAL_POSITION_NED at the control rate,
GLOBAL_POSITION_INT at 1 Hz; SYS_STATUS and HOME_POSITION once), healthy sensors and a
non-critical state, the vehicle's frame in the mission plane (HOME_POSITION, cross-checked
against GLOBAL_POSITION_INT) and the profile's tuning. What they learn (the flavour, the
frame, the TIMESYNC round trip) stays on the connection.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable
from typing import Any

from chua_mission.errors import ChuaMissionError, ProtocolError
from chua_mission.flight.settings import VehicleFrame, World
from chua_mission.flight.vehicle import commands as cmd
from chua_mission.flight.vehicle.link import VehicleLink
from chua_mission.mavlink import flavour as flavours
from chua_mission.mavlink.command import COMMAND_RETRIES, retries_for
from chua_mission.mavlink.dialect import mavlink
from chua_mission.mavlink.flavour import PX4, Flavour

MSG_LOCAL = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
MSG_GLOBAL = mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
MSG_HOME = mavlink.MAVLINK_MSG_ID_HOME_POSITION
MSG_SYS_STATUS = mavlink.MAVLINK_MSG_ID_SYS_STATUS


class FlightRefused(ChuaMissionError):
    """The runner will not start: a vehicle is missing, unhealthy or the mission infeasible."""


class NotReady(FlightRefused):
    """A vehicle is not ready yet (unhealthy sensors, a critical state, a stream request
    denied): ``fly`` refuses; an agent beside its autopilot waits and tries again."""


class Connection:
    """One vehicle (``spec``: its fleet entry) on ``link``. ``impair``: the declared
    impairment of the flight (its loss adds command retries); ``say`` and ``event``: the
    flight's printed notes and log events."""

    def __init__(self, aid: str, spec: Any, link: VehicleLink, settings: Any, world: World, *,
                 impair: Any = None, say: Callable[[str], None],
                 event: Callable[..., None]) -> None:
        self.aid, self.spec, self.link = aid, spec, link
        self.settings, self.world, self.impair = settings, world, impair
        self.say, self.event = say, event
        self.flavour: Flavour | None = None  # from its HEARTBEAT
        self.frame: VehicleFrame | None = None  # its local origin in the mission plane
        self.timesync: dict[str, float] | None = None  # the TIMESYNC round trip

    def who(self) -> str:
        return f"{self.aid} (system {self.spec.system_id})"

    def retries(self) -> int:
        """A command's resends now: :func:`~chua_mission.mavlink.command.retries_for` the
        declared impairment's loss or the loss measured on the vehicle's telemetry,
        whichever is higher."""
        declared = self.impair.loss if self.impair is not None else 0.0
        return retries_for(max(declared, self.link.measured_loss()))

    async def command(self, command: int, params: tuple[float, ...] = ()) -> Any:
        """One command with the spec's retries (as many more as the link's loss needs,
        :meth:`retries`); a TEMPORARILY_REJECTED answer ("retrying later should work") is
        retried up to 3 more times, 0.5 s apart."""
        link = self.link
        retries = self.retries()
        for attempt in range(4):
            machine = cmd.command(link.system_id, command, params, retries)
            try:
                return await link.run_machine(machine)
            except ProtocolError:
                code = machine.failure.code if machine.failure is not None else None
                if attempt == 3 or code != mavlink.MAV_RESULT_TEMPORARILY_REJECTED:
                    raise
                await asyncio.sleep(0.5)

    def _mode_params(self, mode: str) -> tuple[float, ...]:
        return (self.flavour or PX4).set_mode_params(mode)

    async def set_mode(self, mode: str) -> Any:
        """The vehicle to its autopilot's ``mode`` ("hold", "land", "offboard": each flavour
        names its own), with :meth:`command`'s retries."""
        return await self.command(mavlink.MAV_CMD_DO_SET_MODE, self._mode_params(mode))

    def send_mode(self, mode: str) -> None:
        """The same command sent once, without waiting for its answer (a vehicle that has
        failed: its failsafe was already sent)."""
        self.link.send(cmd.command_long(self.link.system_id, mavlink.MAV_CMD_DO_SET_MODE,
                                        self._mode_params(mode)))

    async def check(self, clocks: dict[str, tuple[float, int]]) -> None:
        """The connect checks (the module): flavour, streams, health, frame, tuning. Records
        the first sample's (arrival, time_boot_ms) in ``clocks``."""
        link, spec = self.link, self.spec
        await link.wait_for(lambda t: t.heartbeat is not None, self.settings.connect_timeout_s,
                            "HEARTBEAT")
        ap = link.telemetry.autopilot
        want = flavours.of_profile(spec.profile.flavour)
        got = flavours.of_heartbeat(ap)
        if got is None:
            raise FlightRefused(f"{self.who()}: autopilot {ap} is neither PX4 nor ArduPilot")
        if got is not want and spec.profile.flavour != "emulated":
            raise FlightRefused(f"{self.who()}: heartbeat says {got.name}, its profile "
                                f"{spec.profile.name} is {want.name}")
        self.flavour = got
        await self._request_streams()
        await self.first_samples()
        clocks[self.aid] = (link.telemetry.local_at, link.telemetry.local.time_boot_ms)
        await self.frame_samples()
        self.timesync = await timesync(link)
        bad = link.telemetry.unhealthy
        if bad:
            raise NotReady(f"{self.who()}: unhealthy sensors (SYS_STATUS bits {bad:#x})")
        if link.telemetry.failsafe_state is not None:
            raise NotReady(f"{self.who()}: system status "
                           f"{link.telemetry.heartbeat.system_status} "
                           "(critical/emergency)")
        self.frame = self.place()
        await self.check_tuning()

    async def _request_streams(self) -> None:
        interval_us = 1e6 / self.settings.rate_hz
        for command, msg_id, arg in (
                (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, MSG_LOCAL, interval_us),
                (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, MSG_GLOBAL, 1e6),
                (mavlink.MAV_CMD_REQUEST_MESSAGE, MSG_SYS_STATUS, 0.0),
                (mavlink.MAV_CMD_REQUEST_MESSAGE, MSG_HOME, 0.0),
                (mavlink.MAV_CMD_REQUEST_MESSAGE, MSG_GLOBAL, 0.0)):
            name = mavlink.mavlink_map[msg_id].msgname if msg_id in mavlink.mavlink_map \
                else str(msg_id)
            try:  # unused params 0: ArduPilot denies a non-zero (or NaN) param3 here
                await self.command(command, (msg_id, arg))
            except ProtocolError as exc:
                if msg_id == MSG_SYS_STATUS and command == mavlink.MAV_CMD_REQUEST_MESSAGE \
                        and "MAV_RESULT_DENIED" in str(exc):
                    # PX4 denies a REQUEST_MESSAGE whose stream has nothing new since its last
                    # send (seen on a fleet of 12 PX4 SIH for SYS_STATUS, streamed at 5 Hz):
                    # the message streams; the wait below still requires it
                    self.event("request-denied", agent=self.aid, message=name)
                    continue
                raise NotReady(f"{self.who()}: {exc} (for {name})") from None

    async def first_samples(self) -> None:
        """Wait for the vehicle's first SYS_STATUS and LOCAL_POSITION_NED: 5 s, and on a lossy
        link (:meth:`command`'s retries above the protocol's 5) 1 s more per extra retry,
        asking for the missing ones (REQUEST_MESSAGE) each second after the first five (a
        lockstep vehicle streams only as its periods advance, so a lost one is not followed
        by another)."""
        link = self.link

        def seen(t) -> bool:
            return t.sys_status is not None and t.local is not None

        extra = self.retries() - COMMAND_RETRIES
        if await self._wait_asking(seen, 5.0, lambda t: [
                mid for mid, got in ((MSG_SYS_STATUS, t.sys_status), (MSG_LOCAL, t.local))
                if got is None]):
            return
        asked = f" (asked again {extra} times)" if extra > 0 else ""
        raise ProtocolError(f"{link.name} (system {link.system_id}, {link.connection}): "
                            "SYS_STATUS and LOCAL_POSITION_NED not seen within "
                            f"{5 + max(extra, 0)} s{asked}")

    async def frame_samples(self) -> None:
        """Wait 2 s for what :meth:`place` reads, HOME_POSITION and a GLOBAL_POSITION_INT
        paired with its LOCAL_POSITION_NED; on a lossy link (:meth:`retries` above the
        protocol's) ask for the missing ones again (REQUEST_MESSAGE), then wait 1 s, once per
        extra retry: the one HOME_POSITION lost, or the 1 Hz GLOBAL_POSITION_INT's pairs
        broken by reordering, refused a flight over a lossy late radio (10 ArduCopter)."""
        def seen(t) -> bool:
            return t.home is not None and bool(t.pairs)

        await self._wait_asking(seen, 2.0, lambda t: [
            mid for mid, missing in ((MSG_HOME, t.home is None), (MSG_GLOBAL, not t.pairs))
            if missing])

    async def _wait_asking(self, seen, first_s: float, missing) -> bool:
        """Wait ``first_s`` for ``seen(telemetry)``; then, once per retry above the protocol's
        (:meth:`retries`: a lossy link), ask for the messages ``missing(telemetry)`` names
        (REQUEST_MESSAGE) and wait 1 s more. True when seen."""
        link = self.link
        with contextlib.suppress(ProtocolError):
            await link.wait_for(seen, first_s, "")
            return True
        for _ in range(self.retries() - COMMAND_RETRIES):
            for mid in missing(link.telemetry):
                with contextlib.suppress(ProtocolError):
                    await self.command(mavlink.MAV_CMD_REQUEST_MESSAGE, (mid, 0.0))
            with contextlib.suppress(ProtocolError):
                await link.wait_for(seen, 1.0, "")
                return True
        return seen(link.telemetry)

    async def quiet_streams(self) -> None:
        """Turn off, on this link, the vehicle's streams the flight does not read. PX4 SIH
        streams ATTITUDE (100 Hz), HIGHRES_IMU, ODOMETRY, ATTITUDE_QUATERNION ... on its
        offboard instance (373 messages/s, 22.9 kB/s beside the 50 Hz LOCAL_POSITION_NED) and
        five at 50 Hz on its companion instance: messages parsed for nothing, and link budget
        spent. Counted over QUIET_WINDOW_S, turned off with SET_MESSAGE_INTERVAL -1 (per link
        on PX4 and ArduPilot); a refusal is logged, not fatal."""
        counts: dict[int, int] = {}

        def count(lk, m) -> None:
            if m.get_srcComponent() == 1:  # the autopilot's own
                counts[m.get_msgId()] = counts.get(m.get_msgId(), 0) + 1

        with self.link.listening(count):
            await asyncio.sleep(QUIET_WINDOW_S)
        off, kept = [], []
        for mid in unused_streams(counts, QUIET_WINDOW_S):
            name = mavlink.mavlink_map[mid].msgname if mid in mavlink.mavlink_map else str(mid)
            try:
                await self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (mid, -1.0))
                off.append(f"{name} {counts[mid] / QUIET_WINDOW_S:g} Hz")
            except ProtocolError as exc:
                kept.append(f"{name}: {exc}")
        if off or kept:
            self.event("streams-off", agent=self.aid, off=off, refused=kept)
            self.say(f"{self.who()}: turned off {len(off)} stream(s) the flight does not read"
                     + (f" ({', '.join(off)})" if off else "")
                     + (f"; refused: {'; '.join(kept)}" if kept else "")
                     + " (--keep-streams leaves them)")

    async def check_tuning(self) -> None:
        """Read each parameter of the profile's ``[tuning]`` (what its figures assume) from the
        vehicle; warn, naming the parameter and both values, where it differs or cannot be
        read. Not a refusal: the laws stay stable, the formation is only looser
        (docs/flying-sitl.md)."""
        prof = self.spec.profile
        read = await self.link.read_params(prof.tuning)
        for name, want in prof.tuning.items():
            got = read.get(name)
            if got is not None and math.isclose(got, want, rel_tol=1e-6, abs_tol=1e-6):
                continue
            seen = "could not be read" if got is None else f"= {got:g} on the vehicle"
            self.say(f"WARNING: {self.who()}: {name} {seen}; profile {prof.name} is tuned for "
                     f"{name} = {want:g} (its figures assume it): set it, or expect larger "
                     "formation errors")
            self.event("tuning_differs", agent=self.aid, parameter=name, vehicle=got,
                       profile=want)

    def place(self) -> VehicleFrame:
        """The vehicle's local origin in the mission plane: from HOME_POSITION (geodetic home
        and its local position), cross-checked against simultaneous GLOBAL_POSITION_INT /
        LOCAL_POSITION_NED samples; from those samples alone if there is no HOME_POSITION."""
        tel, origin = self.link.telemetry, self.world.origin
        from_pairs = VehicleFrame.from_pairs(origin, tel.pairs) if tel.pairs else None
        if tel.home is None:
            if from_pairs is None:
                raise FlightRefused(f"{self.who()}: neither HOME_POSITION nor "
                                    "GLOBAL_POSITION_INT received: cannot place it in the "
                                    "mission plane")
            return from_pairs
        h = tel.home
        frame = VehicleFrame.from_home(origin, h.latitude * 1e-7, h.longitude * 1e-7,
                                       h.altitude * 1e-3, (h.x, h.y, h.z))
        if from_pairs is not None:
            d = math.hypot(frame.offset[0] - from_pairs.offset[0],
                           frame.offset[1] - from_pairs.offset[1])
            if d > 2.0:
                raise FlightRefused(f"{self.who()}: HOME_POSITION and GLOBAL_POSITION_INT "
                                    f"place its local origin {d:.1f} m apart: inconsistent "
                                    "frames")
        return frame


# what the flight reads of a vehicle's streams (and the protocols' answers); a stream of
# anything else at QUIET_MIN_HZ or more is turned off on the link (Connection.quiet_streams)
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


def impairment(impair: Any, net: Any, links: dict[str, VehicleLink] | None,
               report: Callable[[], Any] | None = None) -> dict[str, Any] | None:
    """The links' impairment as asked for (``impair``) and what it did (None: clean links):
    on the swarm network ``net`` (anything with ``impair_counts``), and on the vehicle
    ``links`` where this process impairs them (else None: ``report``, if given, says what
    another part of the process did to them)."""
    if impair is None:
        return None
    counts = getattr(net, "impair_counts", None)
    out = report() if report is not None else None
    if links is not None:
        out = {aid: lk.link.impair_counts() for aid, lk in links.items() if lk.link is not None}
    return {"spec": impair.as_dict(), "swarm_network": counts() if counts else None,
            "vehicle_links": out}


__all__ = ["Connection", "FlightRefused", "NotReady", "READ_STREAMS", "impairment",
           "timesync", "unused_streams"]
