"""Vehicle side of one mission transfer as sans-IO machines: an upload
(:class:`MissionReceiver`) and a download (:class:`MissionSender`). :class:`MissionServer`
(``mission_server.py``) runs them; rules and timings: ``mavlink/mission.py``."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from chua_mission.mavlink.dialect import mavlink
from chua_mission.mavlink.machines import Machine, Output
from chua_mission.mavlink.mission import (
    MISSION_ITEM_TIMEOUT,
    MISSION_RETRIES,
    MISSION_TIMEOUT,
    OUT_OF_SEQUENCE,
    mission_type_of,
    source_of,
)
from chua_mission.mavlink.mission_item import MissionItem

_ACCEPTED = mavlink.MAV_MISSION_ACCEPTED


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
        if source_of(msg) != self.peer or mission_type_of(msg) != self.mission_type:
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
        if self.done or source_of(msg) != self.peer or mission_type_of(msg) != self.mission_type:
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
