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

Where each part lives: this module holds the shared timings, limits, fault names and message
helpers; ``mission_item`` the item codec (:class:`MissionItem`); ``mission_client`` the client
machines (upload, download, clear) and ``Restarted``; ``mission_vehicle`` the vehicle's
machines for one transfer (receiver, sender); ``mission_server`` :class:`MissionServer` and its
events.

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

from typing import Any

from chua_mission.mavlink.dialect import enum_name, mavlink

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


def mission_result_name(code: int) -> str:
    """MAV_MISSION_RESULT code -> its enum name (or the number if unknown)."""
    return enum_name("MAV_MISSION_RESULT", code)



def source_of(msg: Any) -> tuple[int, int]:
    """(system, component) a message came from."""
    return msg.get_srcSystem(), msg.get_srcComponent()


def mission_type_of(msg: Any) -> int:
    """The message's mission_type (0, MISSION, when the message has none)."""
    return getattr(msg, "mission_type", 0)
