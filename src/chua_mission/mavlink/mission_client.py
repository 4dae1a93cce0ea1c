"""Client side of the mission protocol as sans-IO machines: upload (:class:`MissionUploader`),
download (:class:`MissionDownloader`) and clear (:class:`MissionClearer`), with the shared
retry-and-restart logic. Rules and timings: ``mavlink/mission.py``."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from chua_mission.mavlink.dialect import mavlink
from chua_mission.mavlink.machines import Event, Machine, Output
from chua_mission.mavlink.mission import (
    MISSION_ITEM_TIMEOUT,
    MISSION_RESTARTS,
    MISSION_RETRIES,
    MISSION_TIMEOUT,
    RESTART_RESULTS,
    mission_result_name,
    mission_type_of,
)
from chua_mission.mavlink.mission_item import MissionItem

_ACCEPTED = mavlink.MAV_MISSION_ACCEPTED


@dataclass(frozen=True)
class Restarted(Event):
    """A client started its transfer over (attempt 1 = the first restart), and why."""

    operation: str
    attempt: int
    reason: str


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
            and mission_type_of(msg) == self.mission_type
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
