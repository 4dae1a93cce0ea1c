"""MAVLink mission microservice, both sides, as sans-IO machines (see machines.py).

Spec: MAVLink's Mission Protocol. Implemented:

- upload (client -> vehicle): MISSION_COUNT -> MISSION_REQUEST_INT(seq) / MISSION_ITEM_INT(seq)
  ... -> MISSION_ACK. Client: :class:`MissionUploader`; vehicle: :class:`MissionReceiver`.
- download (vehicle -> client): MISSION_REQUEST_LIST -> MISSION_COUNT -> MISSION_REQUEST_INT /
  MISSION_ITEM_INT ... -> MISSION_ACK from the client. Client: :class:`MissionDownloader`;
  vehicle: :class:`MissionSender`.
- clear: MISSION_CLEAR_ALL -> MISSION_ACK. Client: :class:`MissionClearer`.
- vehicle side in one object: :class:`MissionServer` keeps the stored plans (per mission_type),
  runs one receiver/sender at a time, answers MISSION_CLEAR_ALL and MISSION_SET_CURRENT and
  builds MISSION_CURRENT; optional fault injection (after QGroundControl's MockLink).

Rules followed (section of the spec page in brackets):

- [Timeouts and Retries] every message that needs a response is resent when the response does
  not arrive in time: 1500 ms by default, 250 ms when waiting for a mission item; after 5
  retries a client starts the whole transfer over (``Restarted``; an upload first sends
  MISSION_ACK MAV_MISSION_OPERATION_CANCELLED), at most 2 times (MISSION_RESTARTS), then the
  operation is cancelled (the machine ends with ``Failed``, code None). A MISSION_ACK in
  RESTART_RESULTS (the vehicle ended or refused the transfer) starts it over after 1500 ms.
- Slow machines (as PX4's and ArduPilot's own mission protocol code handle them): a resent
  item may cross the vehicle's next request. PX4 ignores the late copy;
  ArduPilot answers it MISSION_ACK MAV_MISSION_INVALID_SEQUENCE and keeps the transfer open,
  re-requesting its expected item every second. The uploader answers every request with the
  item it names and takes INVALID_SEQUENCE during an upload as that late copy, not as an
  error. The vehicle side models each family (``out_of_sequence``).
- [Upload] items must arrive in order: an out-of-sequence or duplicate item is dropped and the
  expected one re-requested (recoverable, not an error). A repeated MISSION_COUNT before the
  first item re-sends the pending request. After the final ACCEPTED ACK the receiver stays
  able to re-ACK a repeated last item (so a lost final ACK is recovered by the client's resend
  of that item). An upload of 0 items clears the plan. A failed upload leaves the stored plan
  unchanged (the new plan replaces it only on success).
- [Errors/Completion] a MISSION_ACK with an error type ends the operation on both sides; the
  client reports ``Failed(code=MAV_MISSION_RESULT)``.
- [Deprecated Types] legacy MISSION_REQUEST is answered with MISSION_ITEM_INT, as though it
  were MISSION_REQUEST_INT (or, with ``legacy_request="nack"``, NACKed with
  MAV_MISSION_UNSUPPORTED); legacy MISSION_ITEM (float lat/lon) is accepted and converted.
- Messages whose target_system/target_component is neither ours nor 0 are ignored; clients only
  listen to their target system.
- [Mission Types] MISSION_COUNT / MISSION_REQUEST_LIST / MISSION_CLEAR_ALL of a mission_type
  other than MISSION, FENCE, RALLY (and ALL for a clear) get MISSION_ACK MAV_MISSION_UNSUPPORTED.

Public API::

    MISSION_TIMEOUT = 1.5; MISSION_ITEM_TIMEOUT = 0.25; MISSION_RETRIES = 5     # s, s, count
    MISSION_RESTARTS = 2; RESTART_RESULTS                 # whole-transfer restarts; MISSION_ACKs
    MissionItem(seq, command=16, frame=6, x=0, y=0, z=0.0, param1..param4=0.0, current=0,
                autocontinue=1, mission_type=0)            # frozen; x/y degE7 for global frames
        MissionItem.waypoint(seq, lat_deg, lon_deg, alt_m, frame=6) -> MissionItem
        .lat_deg, .lon_deg                                  # properties
        .to_msg(target_system, target_component) -> MISSION_ITEM_INT message
        MissionItem.from_msg(msg) -> MissionItem            # MISSION_ITEM_INT or MISSION_ITEM
        .same_as(other) -> bool                             # same content, `current` ignored
    MissionUploader(items, *, target_system, target_component=1, mission_type=0,
                    timeout=1.5, retries=5, restarts=2)   result = number of items
        .restarted, .invalid_sequence                      # counts, for the log
    MissionDownloader(*, target_system, target_component=1, mission_type=0,
                      timeout=1.5, item_timeout=0.25, retries=5, restarts=2)
                                                                    result = tuple[MissionItem]
    MissionClearer(*, target_system, target_component=1, mission_type=0, timeout=1.5,
                   retries=5, restarts=2)                           result = mission_type
    MissionReceiver(own, peer, count, mission_type, *, item_timeout=0.25, retries=5,
                    out_of_sequence="rerequest")  vehicle side of one upload; result = items
        out_of_sequence: one of OUT_OF_SEQUENCE ("rerequest", "ignore", "invalid_sequence")
    MissionSender(own, peer, items, mission_type, *, timeout=1.5)
                                              vehicle side of one download; result = acked bool
    MissionServer(system_id, component_id=1, *, timeout=1.5, item_timeout=0.25, retries=5,
                  legacy_request="item_int", fault=None, out_of_sequence="rerequest")
        .receive(msg, now) -> Output; .poll(now) -> Output; .deadline
        .items(mission_type=0) -> tuple[MissionItem, ...]; .current_seq
        .mission_current_msg() -> MISSION_CURRENT message
        .fault: one of MISSION_FAULTS or None (settable at run time)

    MISSION_FAULTS = ("no_response", "drop_first", "wrong_seq", "error_ack", "no_final_ack",
                  "duplicate_request", "stall_once")
# what a vehicle does with an upload's item that is not the one it expects (MissionReceiver)
OUT_OF_SEQUENCE = ("rerequest", "ignore", "invalid_sequence")
        no_response   the vehicle ignores every mission message
        drop_first    the first message of each vehicle response to a new operation is dropped
        wrong_seq     downloads: the first item sent is the wrong one (seq + 1 if it exists)
        error_ack     uploads, downloads and clears are answered with MISSION_ACK(MAV_MISSION_ERROR)
        no_final_ack  uploads: the final ACCEPTED ACK is never sent
        duplicate_request  uploads: each item is requested twice the first time (a slow
                      vehicle's re-request crossed the item), so a second copy of every
                      item arrives after the vehicle moved on
        stall_once    the first upload or download goes silent after its first item until
                      the client starts the transfer over

Events (besides Completed/Failed/Retry from machines.py)::

    Restarted(operation, attempt, reason)   a client started its transfer over

from MissionServer::

    MissionStored(mission_type, items)      a complete upload replaced the stored plan
    MissionCleared(mission_type)            MISSION_CLEAR_ALL (or an empty upload)
    MissionCurrentChanged(seq)              MISSION_SET_CURRENT accepted
    MissionServer also forwards Failed/Retry/Completed of its receiver/sender.

Operation names in Completed/Failed: "mission upload", "mission download", "mission clear",
and "mission upload (vehicle)" / "mission download (vehicle)" for the vehicle side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from chua_mission.mavlink.dialect import enum_name, mavlink
from chua_mission.mavlink.machines import Event, Machine, Output, addressed_to

MISSION_TIMEOUT = 1.5  # s, spec "Timeout (default)"
MISSION_ITEM_TIMEOUT = 0.25  # s, spec "Timeout (mission items)"
MISSION_RETRIES = 5  # spec "Retries (max)"
MISSION_RESTARTS = 2  # whole-transfer restarts once the retries of one step ran out (ours)
# MISSION_ACK results that end a transfer which may work when started over: the vehicle
# cancelled it (ArduPilot after 8 s without an item), PX4's answer to a message it did not
# expect in its state (MAV_MISSION_ERROR), ArduPilot's to a download while an upload is open
# (DENIED), and INVALID_SEQUENCE outside an upload's items
RESTART_RESULTS = frozenset({
    mavlink.MAV_MISSION_OPERATION_CANCELLED, mavlink.MAV_MISSION_ERROR,
    mavlink.MAV_MISSION_DENIED, mavlink.MAV_MISSION_INVALID_SEQUENCE,
})

MISSION_FAULTS = ("no_response", "drop_first", "wrong_seq", "error_ack", "no_final_ack",
                  "duplicate_request", "stall_once")
# what a vehicle does with an upload's item that is not the one it expects (MissionReceiver)
OUT_OF_SEQUENCE = ("rerequest", "ignore", "invalid_sequence")

_ACCEPTED = mavlink.MAV_MISSION_ACCEPTED
_PLAN_TYPES = (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
               mavlink.MAV_MISSION_TYPE_RALLY)
_TYPE_ALL = mavlink.MAV_MISSION_TYPE_ALL
_GLOBAL_INT_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
_LEGACY_FLOAT_GLOBAL = {
    mavlink.MAV_FRAME_GLOBAL: mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}


def mission_result_name(code: int) -> str:
    """MAV_MISSION_RESULT code -> its enum name (or the number if unknown)."""
    return enum_name("MAV_MISSION_RESULT", code)


@dataclass(frozen=True)
class MissionItem:
    """One mission item as MISSION_ITEM_INT carries it (x/y are degE7 in global frames)."""

    seq: int
    command: int = mavlink.MAV_CMD_NAV_WAYPOINT
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    x: int = 0
    y: int = 0
    z: float = 0.0
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    current: int = 0
    autocontinue: int = 1
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION

    @classmethod
    def waypoint(
        cls,
        seq: int,
        lat_deg: float,
        lon_deg: float,
        alt_m: float,
        frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    ) -> MissionItem:
        """MAV_CMD_NAV_WAYPOINT at (lat_deg, lon_deg) WGS84 degrees, alt_m metres in ``frame``."""
        from chua_mission.mavlink.frames import deg_to_e7

        return cls(seq=seq, frame=frame, x=deg_to_e7(lat_deg), y=deg_to_e7(lon_deg), z=alt_m)

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    def to_msg(self, target_system: int, target_component: int) -> Any:
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.x,
            self.y, self.z, self.mission_type,
        )  # fmt: skip

    @classmethod
    def from_msg(cls, msg: Any) -> MissionItem:
        """From MISSION_ITEM_INT, or legacy MISSION_ITEM (float degrees -> degE7 and *_INT)."""
        frame, x, y = msg.frame, msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            if frame in _GLOBAL_INT_FRAMES:
                x, y = int(round(x * 1e7)), int(round(y * 1e7))
                frame = _LEGACY_FLOAT_GLOBAL.get(frame, frame)
            else:
                x, y = int(round(x * 1e4)), int(round(y * 1e4))  # local: metres x 1e4
        return cls(
            seq=msg.seq, command=msg.command, frame=frame, x=int(x), y=int(y), z=float(msg.z),
            param1=msg.param1, param2=msg.param2, param3=msg.param3, param4=msg.param4,
            current=msg.current, autocontinue=msg.autocontinue,
            mission_type=getattr(msg, "mission_type", 0),
        )  # fmt: skip

    def same_as(self, other: MissionItem) -> bool:
        """Equal content, ignoring ``current`` and treating NaN params as equal (float32
        rounding of the wire is applied to both sides)."""

        def f32(v: float) -> float:
            import struct

            return struct.unpack("<f", struct.pack("<f", v))[0]

        a, b = replace(self, current=0), replace(other, current=0)
        for name in ("param1", "param2", "param3", "param4", "z"):
            va, vb = f32(getattr(a, name)), f32(getattr(b, name))
            if not (va == vb or (math.isnan(va) and math.isnan(vb))):
                return False
        return (a.seq, a.command, a.frame, a.x, a.y, a.autocontinue, a.mission_type) == (
            b.seq, b.command, b.frame, b.x, b.y, b.autocontinue, b.mission_type
        )  # fmt: skip


@dataclass(frozen=True)
class Restarted(Event):
    """A client started its transfer over (attempt 1 = the first restart), and why."""

    operation: str
    attempt: int
    reason: str


@dataclass(frozen=True)
class MissionStored(Event):
    mission_type: int
    items: tuple[MissionItem, ...]


@dataclass(frozen=True)
class MissionCleared(Event):
    mission_type: int


@dataclass(frozen=True)
class MissionCurrentChanged(Event):
    seq: int


def _src(msg: Any) -> tuple[int, int]:
    return msg.get_srcSystem(), msg.get_srcComponent()


def _mtype(msg: Any) -> int:
    return getattr(msg, "mission_type", 0)


# ---------------------------------------------------------------------------------------------
# client side


class _Client(Machine):
    """Shared retry logic: one pending request, resent on timeout up to ``retries`` times;
    then (and on an answer in :data:`RESTART_RESULTS`) the whole transfer starts over, up to
    ``restarts`` times, before the machine fails."""

    def __init__(
        self,
        *,
        target_system: int,
        target_component: int = 1,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        timeout: float = MISSION_TIMEOUT,
        retries: int = MISSION_RETRIES,
        restarts: int = MISSION_RESTARTS,
    ) -> None:
        super().__init__()
        self.target_system = target_system
        self.target_component = target_component
        self.mission_type = mission_type
        self.timeout = timeout
        self.retries = retries
        self.restarts = restarts
        self.restarted = 0  # restarts so far
        self._pending: Any = None
        self._pending_timeout = timeout
        self._restart_why: str | None = None  # a restart is due at ``deadline``, and why
        self._restart_code: int | None = None

    def _from_target(self, msg: Any) -> bool:
        return (
            not self.done
            and msg.get_srcSystem() == self.target_system
            and _mtype(msg) == self.mission_type
            and self._for_me(msg)
            and self._restart_why is None  # waiting to start over: the old transfer is over
        )

    def _request(self, out: Output, msg: Any, now: float, timeout: float | None = None) -> Output:
        """Send a new request (resets the retry count)."""
        self._pending, self._attempt = msg, 0
        self._pending_timeout = self.timeout if timeout is None else timeout
        return self._send(out, [msg], now, self._pending_timeout)

    def _missing(self) -> str:
        return f"no response from system {self.target_system} to {self._pending.get_type()}"

    def _restart_msgs(self) -> list[Any]:  # pragma: no cover - interface
        """Reset the transfer; the messages that begin it again (the last is the request)."""
        raise NotImplementedError

    def _restart(self, out: Output, now: float, why: str) -> Output:
        self.restarted += 1
        self._restart_why = self._restart_code = None
        out.events.append(Restarted(self.operation, self.restarted, why))
        *before, request = self._restart_msgs()
        out.send.extend(before)
        return self._request(out, request, now)

    def poll(self, now: float) -> Output:
        if self._due(now) and self._restart_why is not None:  # an answer asked for it
            return self._restart(Output(), now, self._restart_why)
        if self._due(now) and self._attempt >= self.retries and self.restarted < self.restarts:
            return self._restart(Output(), now, f"{self._missing()} after {self.retries} "
                                 f"retries (timeout {self._pending_timeout * 1000:.0f} ms)")
        out = self._retry_or_fail(now, self._pending_timeout, lambda: [self._pending],
                                  self._missing)
        if self.failure is not None and self.restarted and out.events:
            self.failure = replace(self.failure, reason=f"{self.failure.reason}, "
                                   f"after {self.restarted} restarts")
            out.events[-1] = self.failure
        return out

    def _error_ack(self, out: Output, msg: Any, now: float) -> Output:
        """A MISSION_ACK with an error: the transfer starts over (after ``timeout``, so that
        the vehicle can finish or time out what it was doing) if the result is one of
        RESTART_RESULTS and restarts are left, else the machine fails with that code."""
        what = f"vehicle answered {mission_result_name(msg.type)}"
        if int(msg.type) in RESTART_RESULTS and self.restarted < self.restarts:
            self._restart_why, self._restart_code = what, int(msg.type)
            self.deadline = now + self.timeout
            return out
        if self.restarted:
            what += f" (after {self.restarted} restarts)"
        return self._fail(out, what, code=int(msg.type))


class MissionUploader(_Client):
    """Client side of mission upload (spec: "Upload a Mission to the Vehicle").

    ``items`` are re-numbered 0..n-1 in order and given ``mission_type``. Waits 1500 ms for
    each MISSION_REQUEST_INT (or the ACK) and resends its last message (MISSION_COUNT or the
    last item) up to 5 times. Every request is answered with the item it names, so a repeated
    or late request costs one item. Result: the number of items accepted.

    A slow link makes resends cross the vehicle's next request, and the two families answer
    the late copy differently: PX4 ignores an item that is not the one it expects, ArduPilot
    answers it with MISSION_ACK(MAV_MISSION_INVALID_SEQUENCE) and keeps the transfer open (it
    re-requests its expected item every second). So INVALID_SEQUENCE during an upload is not
    an error: the uploader keeps waiting for the vehicle's request; only after more than
    ``retries`` of them with no request for a new item in between does it start over. It
    starts over (MISSION_ACK(MAV_MISSION_OPERATION_CANCELLED), which ends PX4's side of the
    old transfer, then MISSION_COUNT, on which ArduPilot restarts an upload from the same
    sender) also when the retries of one step ran out or the
    vehicle ended the transfer (RESTART_RESULTS), at most ``restarts`` times.
    """

    operation = "mission upload"

    def __init__(
        self,
        items: list[MissionItem] | tuple[MissionItem, ...],
        *,
        target_system: int,
        target_component: int = 1,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        timeout: float = MISSION_TIMEOUT,
        retries: int = MISSION_RETRIES,
        restarts: int = MISSION_RESTARTS,
    ) -> None:
        super().__init__(target_system=target_system, target_component=target_component,
                         mission_type=mission_type, timeout=timeout, retries=retries,
                         restarts=restarts)
        self.items = tuple(
            replace(it, seq=i, mission_type=mission_type) for i, it in enumerate(items)
        )
        self.sent: set[int] = set()
        self.invalid_sequence = 0  # INVALID_SEQUENCE answers, all told
        self._invalid_run = 0  # ... since the last request for a new item

    def _count_msg(self) -> Any:
        return mavlink.MAVLink_mission_count_message(
            self.target_system, self.target_component, len(self.items), self.mission_type
        )

    def start(self, now: float) -> Output:
        return self._request(Output(), self._count_msg(), now)

    def _restart_msgs(self) -> list[Any]:
        self.sent.clear()
        self._invalid_run = 0
        cancel = mavlink.MAVLink_mission_ack_message(
            self.target_system, self.target_component, mavlink.MAV_MISSION_OPERATION_CANCELLED,
            self.mission_type)  # fmt: skip
        return [cancel, self._count_msg()]

    def receive(self, msg: Any, now: float) -> Output:
        out = Output()
        t = msg.get_type()
        if t not in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"):
            return out
        if not self._from_target(msg):
            return out
        if t == "MISSION_ACK":
            if msg.type == mavlink.MAV_MISSION_INVALID_SEQUENCE and self.sent:
                # ArduPilot: a late copy of an item it already has; its transfer stays open
                self.invalid_sequence += 1
                self._invalid_run += 1
                if self._invalid_run > self.retries and self.restarted < self.restarts:
                    return self._restart(out, now, f"{self._invalid_run} MISSION_ACK "
                                         "MAV_MISSION_INVALID_SEQUENCE without progress")
                if self._invalid_run <= self.retries:
                    return out
            if msg.type != _ACCEPTED:
                return self._error_ack(out, msg, now)
            if len(self.sent) < len(self.items):  # accepted without all items: not our upload
                return self._fail(
                    out, f"ACCEPTED after {len(self.sent)} of {len(self.items)} items", _ACCEPTED
                )
            return self._complete(out, len(self.items))
        seq = msg.seq
        if not 0 <= seq < len(self.items):
            return out  # a request for an item we do not have: ignore, the vehicle times out
        if seq not in self.sent:
            self._invalid_run = 0
        self.sent.add(seq)
        return self._request(out, self.items[seq].to_msg(self.target_system,
                                                         self.target_component), now)  # fmt: skip


class MissionDownloader(_Client):
    """Client side of mission download (spec: "Download a Mission from the Vehicle").

    MISSION_REQUEST_LIST (1500 ms timeout), then MISSION_REQUEST_INT per item (250 ms timeout),
    5 retries each; an item after the expected one is dropped and the expected one
    re-requested, a late copy of an item already received is dropped; ends with
    MISSION_ACK(ACCEPTED) to the vehicle. The download starts over (MISSION_REQUEST_LIST: both
    families restart a download on it) when the retries of one step ran out or the vehicle
    ended the transfer (RESTART_RESULTS: PX4 answers MAV_MISSION_ERROR to a request it did not
    expect, ArduPilot MAV_MISSION_DENIED while an upload is open), at most ``restarts`` times.
    Result: tuple of MissionItem.
    """

    operation = "mission download"

    def __init__(
        self,
        *,
        target_system: int,
        target_component: int = 1,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        timeout: float = MISSION_TIMEOUT,
        item_timeout: float = MISSION_ITEM_TIMEOUT,
        retries: int = MISSION_RETRIES,
        restarts: int = MISSION_RESTARTS,
    ) -> None:
        super().__init__(target_system=target_system, target_component=target_component,
                         mission_type=mission_type, timeout=timeout, retries=retries,
                         restarts=restarts)
        self.item_timeout = item_timeout
        self.count: int | None = None
        self.received: list[MissionItem] = []

    def _list_msg(self) -> Any:
        return mavlink.MAVLink_mission_request_list_message(
            self.target_system, self.target_component, self.mission_type
        )

    def start(self, now: float) -> Output:
        return self._request(Output(), self._list_msg(), now)

    def _restart_msgs(self) -> list[Any]:
        self.count, self.received = None, []
        return [self._list_msg()]

    def _request_item(self, out: Output, seq: int, now: float) -> Output:
        msg = mavlink.MAVLink_mission_request_int_message(
            self.target_system, self.target_component, seq, self.mission_type
        )
        return self._request(out, msg, now, self.item_timeout)

    def _finish(self, out: Output) -> Output:
        out.send.append(
            mavlink.MAVLink_mission_ack_message(
                self.target_system, self.target_component, _ACCEPTED, self.mission_type
            )
        )
        return self._complete(out, tuple(self.received))

    def receive(self, msg: Any, now: float) -> Output:
        out = Output()
        t = msg.get_type()
        if t not in ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_ACK"):
            return out
        if not self._from_target(msg):
            return out
        if t == "MISSION_ACK":
            return out if msg.type == _ACCEPTED else self._error_ack(out, msg, now)
        if t == "MISSION_COUNT":
            if self.count is None:
                self.count = int(msg.count)
                if self.count == 0:
                    return self._finish(out)
                return self._request_item(out, 0, now)
            if not self.received:  # repeated COUNT (our first request was lost): ask again
                out.send.append(self._pending)
            return out
        # an item
        if self.count is None:
            return out
        expected = len(self.received)
        if msg.seq < expected:
            return out  # a late copy (the answer to a resent request): already have it
        if msg.seq != expected:
            # [Download] out-of-sequence item dropped, expected one re-requested
            out.send.append(self._pending)
            return out
        self.received.append(MissionItem.from_msg(msg))
        if len(self.received) == self.count:
            return self._finish(out)
        return self._request_item(out, expected + 1, now)


class MissionClearer(_Client):
    """Client side of clear (spec: "Clear Missions"): MISSION_CLEAR_ALL, 1500 ms, 5 retries,
    then (like an answer in RESTART_RESULTS) started over at most ``restarts`` times.
    ``mission_type`` MAV_MISSION_TYPE_ALL (255) clears every plan. Result: mission_type."""

    operation = "mission clear"

    def _clear_msg(self) -> Any:
        return mavlink.MAVLink_mission_clear_all_message(
            self.target_system, self.target_component, self.mission_type
        )

    def start(self, now: float) -> Output:
        return self._request(Output(), self._clear_msg(), now)

    def _restart_msgs(self) -> list[Any]:
        return [self._clear_msg()]

    def receive(self, msg: Any, now: float) -> Output:
        out = Output()
        if msg.get_type() != "MISSION_ACK" or not self._from_target(msg):
            return out
        if msg.type != _ACCEPTED:
            return self._error_ack(out, msg, now)
        return self._complete(out, self.mission_type)


# ---------------------------------------------------------------------------------------------
# vehicle side


class MissionReceiver(Machine):
    """Vehicle side of one upload: requests items 0..count-1 in order with MISSION_REQUEST_INT,
    re-requesting after 250 ms (5 retries, then Failed); drops out-of-sequence items and, by
    ``out_of_sequence``, re-requests the expected one (``"rerequest"``, the spec), ignores them
    (``"ignore"``, PX4) or answers MISSION_ACK(MAV_MISSION_INVALID_SEQUENCE) and keeps the
    transfer open (``"invalid_sequence"``, ArduPilot); ends with MISSION_ACK(ACCEPTED).
    Result: tuple of items.

    ``own`` = (system_id, component_id) of the vehicle, ``peer`` = (system, component) of the
    uploader (from the MISSION_COUNT header).
    """

    operation = "mission upload (vehicle)"

    def __init__(
        self,
        own: tuple[int, int],
        peer: tuple[int, int],
        count: int,
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        *,
        item_timeout: float = MISSION_ITEM_TIMEOUT,
        retries: int = MISSION_RETRIES,
        send_final_ack: bool = True,
        out_of_sequence: str = "rerequest",
    ) -> None:
        super().__init__()
        if out_of_sequence not in OUT_OF_SEQUENCE:
            raise ValueError(f"out_of_sequence = {out_of_sequence!r}: must be one of "
                             f"{', '.join(OUT_OF_SEQUENCE)}")
        self.own, self.peer = own, peer
        self.count, self.mission_type = count, mission_type
        self.item_timeout, self.retries = item_timeout, retries
        self.send_final_ack = send_final_ack
        self.out_of_sequence = out_of_sequence
        self.items: list[MissionItem] = []

    def _request_msg(self) -> Any:
        return mavlink.MAVLink_mission_request_int_message(
            self.peer[0], self.peer[1], len(self.items), self.mission_type
        )

    def _request_next(self, out: Output, now: float) -> Output:
        """Request the expected item (number len(items)) and wait ``item_timeout``."""
        return self._send(out, [self._request_msg()], now, self.item_timeout)

    def ack_msg(self, result: int = _ACCEPTED) -> Any:
        return mavlink.MAVLink_mission_ack_message(
            self.peer[0], self.peer[1], result, self.mission_type
        )

    def start(self, now: float) -> Output:
        out = Output()
        if self.count == 0:
            if self.send_final_ack:
                out.send.append(self.ack_msg())
            return self._complete(out, ())
        return self._request_next(out, now)

    def rerequest(self, now: float) -> Output:
        """Send the pending request again (duplicate MISSION_COUNT)."""
        out = Output()
        return out if self.done else self._request_next(out, now)

    def receive(self, msg: Any, now: float) -> Output:
        out = Output()
        if self.done or msg.get_type() not in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return out
        if _src(msg) != self.peer or _mtype(msg) != self.mission_type:
            return out
        expected = len(self.items)
        if msg.seq != expected:
            if self.out_of_sequence == "ignore":  # PX4: "Item sequence not expected, ignore"
                return out
            if self.out_of_sequence == "invalid_sequence":  # ArduPilot: NACK, stay open
                out.send.append(self.ack_msg(mavlink.MAV_MISSION_INVALID_SEQUENCE))
                return out
            # [Upload] "If an item is received out-of-sequence the expected item should be
            # re-requested by the vehicle (the out-of-sequence item is dropped)."
            return self.rerequest(now)
        self.items.append(replace(MissionItem.from_msg(msg), current=0))
        self._attempt = 0
        if len(self.items) == self.count:
            if self.send_final_ack:
                out.send.append(self.ack_msg())
            return self._complete(out, tuple(self.items))
        return self._request_next(out, now)

    def poll(self, now: float) -> Output:
        return self._retry_or_fail(
            now, self.item_timeout, lambda: [self._request_msg()],
            lambda: f"no MISSION_ITEM_INT {len(self.items)} from system {self.peer[0]}",
        )  # fmt: skip


class MissionSender(Machine):
    """Vehicle side of one download: sends MISSION_COUNT, then each item requested (by
    MISSION_REQUEST_INT or legacy MISSION_REQUEST) as MISSION_ITEM_INT; ends on the client's
    MISSION_ACK. The vehicle only answers (the client drives retries): if nothing arrives from
    the client for ``timeout`` x (retries + 1) the transfer ends. Result: True if the final
    ACK arrived, False if it timed out.
    """

    operation = "mission download (vehicle)"

    def __init__(
        self,
        own: tuple[int, int],
        peer: tuple[int, int],
        items: tuple[MissionItem, ...],
        mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION,
        *,
        timeout: float = MISSION_TIMEOUT,
        retries: int = MISSION_RETRIES,
        current_seq: int = 0,
    ) -> None:
        super().__init__()
        self.own, self.peer = own, peer
        self.items, self.mission_type = tuple(items), mission_type
        self.idle_timeout = timeout * (retries + 1)
        self.current_seq = current_seq
        self.wrong_seq_once = False

    def count_msg(self) -> Any:
        return mavlink.MAVLink_mission_count_message(
            self.peer[0], self.peer[1], len(self.items), self.mission_type
        )

    def item_msg(self, seq: int) -> Any:
        it = self.items[seq]
        it = replace(it, current=int(seq == self.current_seq and self.mission_type == 0))
        return it.to_msg(self.peer[0], self.peer[1])

    def start(self, now: float) -> Output:
        return self._send(Output(), [self.count_msg()], now, self.idle_timeout)

    def receive(self, msg: Any, now: float) -> Output:
        out = Output()
        t = msg.get_type()
        if self.done or _src(msg) != self.peer or _mtype(msg) != self.mission_type:
            return out
        if t == "MISSION_ACK":
            return self._complete(out, True)
        if t == "MISSION_REQUEST_LIST":
            out.send.append(self.count_msg())
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            seq = msg.seq
            if not 0 <= seq < len(self.items):
                out.send.append(
                    mavlink.MAVLink_mission_ack_message(
                        self.peer[0], self.peer[1], mavlink.MAV_MISSION_INVALID_SEQUENCE,
                        self.mission_type,
                    )
                )  # fmt: skip
                return self._fail(out, f"request for item {seq} of {len(self.items)}",
                                  mavlink.MAV_MISSION_INVALID_SEQUENCE)  # fmt: skip
            if self.wrong_seq_once and seq + 1 < len(self.items):
                self.wrong_seq_once = False
                seq += 1
            out.send.append(self.item_msg(seq))
        else:
            return out
        self.deadline = now + self.idle_timeout
        return out

    def poll(self, now: float) -> Output:
        out = Output()
        return self._complete(out, False) if self._due(now) else out


class MissionServer:
    """Everything a vehicle does for the mission protocol, for all mission types.

    Feed it every decoded message (it picks the mission ones addressed to it); send what it
    returns; call poll(now) at ``deadline``. One transfer at a time, like PX4: a MISSION_COUNT or
    MISSION_REQUEST_LIST from another system while busy gets MISSION_ACK(MAV_MISSION_DENIED).
    """

    def __init__(
        self,
        system_id: int,
        component_id: int = 1,
        *,
        timeout: float = MISSION_TIMEOUT,
        item_timeout: float = MISSION_ITEM_TIMEOUT,
        retries: int = MISSION_RETRIES,
        legacy_request: str = "item_int",
        fault: str | None = None,
        max_items: int = 1000,
        out_of_sequence: str = "rerequest",
    ) -> None:
        if out_of_sequence not in OUT_OF_SEQUENCE:
            raise ValueError(f"out_of_sequence = {out_of_sequence!r}: must be one of "
                             f"{', '.join(OUT_OF_SEQUENCE)}")
        self.out_of_sequence = out_of_sequence
        self._requested: set[int] = set()  # duplicate_request: seqs already sent twice
        self._stall: str | None = None  # stall_once: "armed", "stalled", then "spent"
        if legacy_request not in ("item_int", "nack"):
            raise ValueError(f"legacy_request = {legacy_request!r}: must be 'item_int' or 'nack'")
        self.own = (system_id, component_id)
        self.timeout, self.item_timeout, self.retries = timeout, item_timeout, retries
        self.legacy_request = legacy_request
        self.fault = fault
        self.max_items = max_items
        self.plans: dict[int, tuple[MissionItem, ...]] = {}
        self.current_seq = 0
        self.active: MissionReceiver | MissionSender | None = None
        self._last_upload: tuple[tuple[int, int], int, int] | None = None  # peer, type, count
        self._dropped: str | None = None

    @property
    def fault(self) -> str | None:
        return self._fault

    @fault.setter
    def fault(self, value: str | None) -> None:
        if value is not None and value not in MISSION_FAULTS:
            raise ValueError(f"fault = {value!r}: must be one of {', '.join(MISSION_FAULTS)}")
        self._fault = value

    @property
    def deadline(self) -> float | None:
        return None if self.active is None else self.active.deadline

    def items(
        self, mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION
    ) -> tuple[MissionItem, ...]:
        return self.plans.get(mission_type, ())

    def mission_current_msg(self) -> Any:
        total = len(self.items())
        state = (
            mavlink.MISSION_STATE_NO_MISSION if total == 0 else mavlink.MISSION_STATE_NOT_STARTED
        )
        return mavlink.MAVLink_mission_current_message(self.current_seq, total, state, 0)

    def _ack(self, peer: tuple[int, int], result: int, mission_type: int) -> Any:
        return mavlink.MAVLink_mission_ack_message(peer[0], peer[1], result, mission_type)

    def _busy_with_other(self, peer: tuple[int, int]) -> bool:
        return self.active is not None and not self.active.done and self.active.peer != peer

    def _finish_active(self, out: Output) -> None:
        a = self.active
        if a is None or not a.done:
            return
        if isinstance(a, MissionReceiver) and a.failure is None:
            self._store(out, a.mission_type, tuple(a.result))
            self._last_upload = (a.peer, a.mission_type, a.count)
        self.active = None

    def _store(self, out: Output, mission_type: int, items: tuple[MissionItem, ...]) -> None:
        if items:
            self.plans[mission_type] = items
            out.events.append(MissionStored(mission_type, items))
        else:
            self.plans.pop(mission_type, None)
            out.events.append(MissionCleared(mission_type))
        if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self.current_seq = 0

    def _filter(self, out: Output, new_operation: str | None) -> Output:
        """drop_first: drop the first response to a new operation; its retry gets through.
        duplicate_request: every upload item is requested twice the first time (a slow
        vehicle's re-request crossing the item). stall_once: the first transfer goes silent
        after its first item until the client starts a new one."""
        if self._fault == "stall_once":
            if new_operation and self._stall == "stalled":
                self._stall = "spent"  # the client started over: answer from now on
            elif self._stall == "stalled":
                out.send.clear()
            elif self._stall is None and any(
                m.get_type() in ("MISSION_REQUEST_INT", "MISSION_ITEM_INT") and m.seq == 1
                for m in out.send
            ):
                self._stall = "stalled"
                out.send.clear()
        if self._fault == "duplicate_request":
            if new_operation == "MISSION_COUNT":
                self._requested = set()
            for m in list(out.send):
                if m.get_type() == "MISSION_REQUEST_INT" and m.seq not in self._requested:
                    self._requested.add(m.seq)
                    out.send.append(m)
        if self._fault == "drop_first" and new_operation and out.send:
            if self._dropped == new_operation:
                self._dropped = None
            else:
                self._dropped = new_operation
                out.send.pop(0)
        return out

    def receive(self, msg: Any, now: float) -> Output:
        t = msg.get_type()
        if not t.startswith("MISSION_") or not addressed_to(msg, *self.own):
            return Output()
        if self._fault == "no_response":
            return Output()
        peer = _src(msg)
        mtype = _mtype(msg)
        out = Output()
        new_op: str | None = None
        if t in ("MISSION_COUNT", "MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL") and not (
            mtype in _PLAN_TYPES or (t == "MISSION_CLEAR_ALL" and mtype == _TYPE_ALL)
        ):  # [Mission Types] a type the vehicle does not know: MAV_MISSION_UNSUPPORTED
            out.send.append(self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mtype))
            return out
        if t == "MISSION_COUNT":
            new_op = t
            a = self.active
            if (
                isinstance(a, MissionReceiver) and not a.done and a.peer == peer
                and a.count == msg.count and a.mission_type == mtype and not a.items
            ):  # fmt: skip
                return a.rerequest(now)  # repeated COUNT: our request was lost
            if self._busy_with_other(peer):
                out.send.append(self._ack(peer, mavlink.MAV_MISSION_DENIED, mtype))
            elif self._fault == "error_ack":
                out.send.append(self._ack(peer, mavlink.MAV_MISSION_ERROR, mtype))
            elif msg.count > self.max_items:
                out.send.append(self._ack(peer, mavlink.MAV_MISSION_NO_SPACE, mtype))
            else:
                self.active = MissionReceiver(
                    self.own, peer, int(msg.count), mtype, item_timeout=self.item_timeout,
                    retries=self.retries, send_final_ack=self._fault != "no_final_ack",
                    out_of_sequence=self.out_of_sequence,
                )  # fmt: skip
                out.extend(self.active.start(now))
        elif t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            a = self.active
            if isinstance(a, MissionReceiver) and not a.done:
                out.extend(a.receive(msg, now))
            elif (
                self._last_upload == (peer, mtype, msg.seq + 1) and self._fault != "no_final_ack"
            ):  # the final ACK was lost and the client resent the last item: ACK again
                out.send.append(self._ack(peer, _ACCEPTED, mtype))
        elif t == "MISSION_REQUEST_LIST":
            new_op = t
            a = self.active
            if (
                isinstance(a, MissionSender)
                and not a.done
                and a.peer == peer
                and (a.mission_type == mtype)
            ):
                out.extend(a.receive(msg, now))  # repeated list request: COUNT again
            elif self._busy_with_other(peer):
                out.send.append(self._ack(peer, mavlink.MAV_MISSION_DENIED, mtype))
            elif self._fault == "error_ack":
                out.send.append(self._ack(peer, mavlink.MAV_MISSION_ERROR, mtype))
            else:
                self.active = MissionSender(
                    self.own, peer, self.items(mtype), mtype, timeout=self.timeout,
                    retries=self.retries, current_seq=self.current_seq,
                )  # fmt: skip
                self.active.wrong_seq_once = self._fault == "wrong_seq"
                out.extend(self.active.start(now))
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            if t == "MISSION_REQUEST" and self.legacy_request == "nack":
                out.send.append(self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mtype))
            else:
                a = self.active
                if isinstance(a, MissionSender) and not a.done and a.peer == peer:
                    out.extend(a.receive(msg, now))
                else:
                    # idle: a late or repeated request; serve the stored item statelessly
                    items = self.items(mtype)
                    if 0 <= msg.seq < len(items):
                        out.send.append(items[msg.seq].to_msg(*peer))
                    else:
                        out.send.append(
                            self._ack(peer, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype)
                        )
        elif t == "MISSION_ACK":
            a = self.active
            if isinstance(a, MissionSender) and a.peer == peer:
                out.extend(a.receive(msg, now))
            elif isinstance(a, MissionReceiver) and a.peer == peer and not a.done:
                # [Canceling Operations] the uploader cancelled
                a.done, a.deadline = True, None
                a.failure = None
                self.active = None
        elif t == "MISSION_CLEAR_ALL":
            new_op = t
            if self._fault == "error_ack":
                out.send.append(self._ack(peer, mavlink.MAV_MISSION_ERROR, mtype))
            else:
                if isinstance(self.active, MissionReceiver):
                    self.active = None
                types = list(self.plans) if mtype == mavlink.MAV_MISSION_TYPE_ALL else [mtype]
                for mt in types:
                    self._store(out, mt, ())
                if not types:
                    out.events.append(MissionCleared(mtype))
                self._last_upload = None
                out.send.append(self._ack(peer, _ACCEPTED, mtype))
        elif t == "MISSION_SET_CURRENT":
            items = self.items()
            if 0 <= msg.seq < len(items):
                self.current_seq = int(msg.seq)
                out.events.append(MissionCurrentChanged(self.current_seq))
                out.send.append(self.mission_current_msg())
            else:
                text = f"mission item {msg.seq} out of range ({len(items)} items)".encode()
                out.send.append(
                    mavlink.MAVLink_statustext_message(mavlink.MAV_SEVERITY_WARNING, text[:50])
                )
        self._finish_active(out)
        return self._filter(out, new_op)

    def poll(self, now: float) -> Output:
        out = Output()
        if self.active is not None:
            out.extend(self.active.poll(now))
            if self._fault == "no_response" or self._stall == "stalled":
                out.send.clear()
            self._finish_active(out)
        return out
