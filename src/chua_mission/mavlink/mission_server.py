"""Everything a vehicle does for the mission protocol (:class:`MissionServer`): the stored
plans, one transfer at a time, clear and set-current, fault injection; and the events it
reports. Rules and timings: ``mavlink/mission.py``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from chua_mission.mavlink.dialect import mavlink
from chua_mission.mavlink.machines import Event, Output, addressed_to
from chua_mission.mavlink.mission import (
    MISSION_FAULTS,
    MISSION_ITEM_TIMEOUT,
    MISSION_RETRIES,
    MISSION_TIMEOUT,
    OUT_OF_SEQUENCE,
    mission_type_of,
    source_of,
)
from chua_mission.mavlink.mission_item import MissionItem
from chua_mission.mavlink.mission_vehicle import MissionReceiver, MissionSender

_ACCEPTED = mavlink.MAV_MISSION_ACCEPTED
_PLAN_TYPES = (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
               mavlink.MAV_MISSION_TYPE_RALLY)
_TYPE_ALL = mavlink.MAV_MISSION_TYPE_ALL
# messages that begin a new operation (fault drop_first drops the first answer to one)
_NEW_OPERATIONS = ("MISSION_COUNT", "MISSION_REQUEST_LIST", "MISSION_CLEAR_ALL")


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
        peer = source_of(msg)
        mtype = mission_type_of(msg)
        out = Output()
        if t in _NEW_OPERATIONS and not (
            mtype in _PLAN_TYPES or (t == "MISSION_CLEAR_ALL" and mtype == _TYPE_ALL)
        ):  # [Mission Types] a type the vehicle does not know: MAV_MISSION_UNSUPPORTED
            out.send.append(self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mtype))
            return out
        if t == "MISSION_COUNT":
            rerequested = self._on_count(out, msg, peer, mtype, now)
            if rerequested is not None:
                return rerequested
        elif t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._on_item(out, msg, peer, mtype, now)
        elif t == "MISSION_REQUEST_LIST":
            self._on_request_list(out, msg, peer, mtype, now)
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._on_request(out, msg, peer, mtype, now)
        elif t == "MISSION_ACK":
            self._on_ack(out, msg, peer, now)
        elif t == "MISSION_CLEAR_ALL":
            self._on_clear_all(out, peer, mtype)
        elif t == "MISSION_SET_CURRENT":
            self._on_set_current(out, msg)
        self._finish_active(out)
        return self._filter(out, t if t in _NEW_OPERATIONS else None)

    def _on_count(
        self, out: Output, msg: Any, peer: tuple[int, int], mtype: int, now: float
    ) -> Output | None:
        """MISSION_COUNT: start an upload (or refuse it). Returns the whole answer when the
        COUNT repeats one whose first request was lost, else None (``out`` holds it)."""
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
        return None

    def _on_item(
        self, out: Output, msg: Any, peer: tuple[int, int], mtype: int, now: float
    ) -> None:
        a = self.active
        if isinstance(a, MissionReceiver) and not a.done:
            out.extend(a.receive(msg, now))
        elif (
            self._last_upload == (peer, mtype, msg.seq + 1) and self._fault != "no_final_ack"
        ):  # the final ACK was lost and the client resent the last item: ACK again
            out.send.append(self._ack(peer, _ACCEPTED, mtype))

    def _on_request_list(
        self, out: Output, msg: Any, peer: tuple[int, int], mtype: int, now: float
    ) -> None:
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

    def _on_request(
        self, out: Output, msg: Any, peer: tuple[int, int], mtype: int, now: float
    ) -> None:
        if msg.get_type() == "MISSION_REQUEST" and self.legacy_request == "nack":
            out.send.append(self._ack(peer, mavlink.MAV_MISSION_UNSUPPORTED, mtype))
            return
        a = self.active
        if isinstance(a, MissionSender) and not a.done and a.peer == peer:
            out.extend(a.receive(msg, now))
            return
        # idle: a late or repeated request; serve the stored item statelessly
        items = self.items(mtype)
        if 0 <= msg.seq < len(items):
            out.send.append(items[msg.seq].to_msg(*peer))
        else:
            out.send.append(self._ack(peer, mavlink.MAV_MISSION_INVALID_SEQUENCE, mtype))

    def _on_ack(self, out: Output, msg: Any, peer: tuple[int, int], now: float) -> None:
        a = self.active
        if isinstance(a, MissionSender) and a.peer == peer:
            out.extend(a.receive(msg, now))
        elif isinstance(a, MissionReceiver) and a.peer == peer and not a.done:
            # [Canceling Operations] the uploader cancelled
            a.done, a.deadline = True, None
            a.failure = None
            self.active = None

    def _on_clear_all(self, out: Output, peer: tuple[int, int], mtype: int) -> None:
        if self._fault == "error_ack":
            out.send.append(self._ack(peer, mavlink.MAV_MISSION_ERROR, mtype))
            return
        if isinstance(self.active, MissionReceiver):
            self.active = None
        types = list(self.plans) if mtype == mavlink.MAV_MISSION_TYPE_ALL else [mtype]
        for mt in types:
            self._store(out, mt, ())
        if not types:
            out.events.append(MissionCleared(mtype))
        self._last_upload = None
        out.send.append(self._ack(peer, _ACCEPTED, mtype))

    def _on_set_current(self, out: Output, msg: Any) -> None:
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

    def poll(self, now: float) -> Output:
        out = Output()
        if self.active is not None:
            out.extend(self.active.poll(now))
            if self._fault == "no_response" or self._stall == "stalled":
                out.send.clear()
            self._finish_active(out)
        return out
