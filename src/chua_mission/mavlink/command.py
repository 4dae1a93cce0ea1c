"""MAVLink command microservice (COMMAND_LONG / COMMAND_INT -> COMMAND_ACK), both sides, sans-IO.

Spec: MAVLink's Command Protocol. Implemented:

- client (:class:`CommandClient`): sends COMMAND_LONG (``confirmation`` 0) or COMMAND_INT,
  waits ``timeout`` for the COMMAND_ACK of the same command from the target system and, when
  none arrives, resends it with ``confirmation`` incremented (COMMAND_INT has no confirmation
  field: resent as is), up to ``retries`` times, then ``Failed`` (code None). An ACK with
  MAV_RESULT_IN_PROGRESS reports progress (:class:`CommandProgress`) and switches to the spec's
  "much increased timeout" (``in_progress_timeout``) without resending; the final ACK ends the
  machine: MAV_RESULT_ACCEPTED -> ``Completed(result=CommandAck)``, anything else ->
  ``Failed(code=MAV_RESULT)``. Unused COMMAND_LONG params are sent as 0.
- vehicle (:class:`CommandDeduplicator`): a retransmission of a command already handled gets
  the same COMMAND_ACK again and is not executed again. The spec: "If the command drops the
  sender should increase the confirmation field", and COMMAND_LONG.confirmation is "0: First
  transmission of this command. 1-255: Confirmation transmissions". So a COMMAND_LONG is a
  retransmission when its confirmation is > 0 and it has the same source, command and params
  as one handled within ``window`` seconds of its last copy; a COMMAND_LONG with confirmation
  0 is always a new command and is executed (e.g. OFFBOARD requested again after a failsafe).
  COMMAND_INT has no confirmation field, so a vehicle cannot tell a retransmission from a new
  identical command: an identical COMMAND_INT within the window is treated as a retry (its
  previous ACK is re-sent, it is not executed again).

  Senders differ: this module's :class:`CommandClient` and PX4's own command sender
  increment confirmation on each resend. MAVSDK's command sender resends the queued message
  unchanged on each timeout, so its retransmissions keep the caller's confirmation (0 from
  MAVSDK's plugins) and a vehicle following the spec executes them again; the commands MAVSDK
  retries (arm, set mode, takeoff, message interval ...) are idempotent, so that is harmless.

The version of the spec page we could read gives no numeric timeout for commands; we use the
mission protocol's recommended values (1500 ms, 5 retries) and 5 s after IN_PROGRESS. All three
are constructor arguments.

Public API::

    COMMAND_TIMEOUT = 1.5; COMMAND_RETRIES = 5; COMMAND_IN_PROGRESS_TIMEOUT = 5.0   # s, -, s
    CommandAck(command, result, progress, result_param2)        # frozen, from a COMMAND_ACK
    CommandProgress(Event): command, progress                   # IN_PROGRESS ack (0-100, 255 ?)
    CommandClient(command, params=(), *, target_system, target_component=1, use_int=False,
                  frame=MAV_FRAME_GLOBAL_INT, timeout=1.5, retries=5, in_progress_timeout=5.0)
        .start(now) -> Output; .receive(msg, now) -> Output; .poll(now) -> Output
        .done, .result (CommandAck on success), .failure (Failed), .ack (last CommandAck seen)
        params: up to 7 floats, padded with 0 (the spec's value of a reserved param; NaN only
        where the caller gives it: ArduPilot denies NaN it compares, e.g. SET_MESSAGE_INTERVAL
        param3); with use_int, params[4], params[5] are the
        int32 x, y (e.g. degE7) and params[6] the float z.
    command_params(msg) -> tuple of 7 floats                    # COMMAND_LONG or COMMAND_INT
    command_ack_msg(msg, result, progress=0, result_param2=0) -> COMMAND_ACK addressed back
    CommandDeduplicator(window=3.0)
        .check(msg, now) -> COMMAND_ACK | None   # the ACK to re-send for a retransmission
                                                 # (COMMAND_LONG confirmation > 0, or an
                                                 # identical COMMAND_INT), else None: execute
        .record(msg, ack, now) -> None           # after handling msg: remember the ACK sent
                                                 # (call again with the final ACK of IN_PROGRESS)
        .duplicates: int                         # duplicates answered without re-executing
    mav_result_name(code) -> str
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from chua_mission.mavlink.dialect import enum_name, mavlink
from chua_mission.mavlink.machines import Event, Machine, Output

COMMAND_TIMEOUT = 1.5  # s
COMMAND_RETRIES = 5
COMMAND_IN_PROGRESS_TIMEOUT = 5.0  # s, after MAV_RESULT_IN_PROGRESS
COMMAND_MAX_RETRIES = 30  # on the lossiest link: 31 attempts, 46.5 s at most
UNANSWERED = 1e-6  # the chance of a command going unanswered that the retries are sized for


def retries_for(loss: float) -> int:
    """Resends for a link losing ``loss`` (0..1) of the datagrams each way: an attempt is
    answered when the command and its ACK both get through, (1 - loss)^2, and the attempts
    are 1.5 s apart, so on a burst-loss link (bursts of a few frames at tens of Hz) nearly
    independent; enough that all fail with chance UNANSWERED, never fewer than the
    protocol's 5, at most COMMAND_MAX_RETRIES. The protocol itself bounds neither: resend
    "with confirmation incremented" until answered."""
    if not 0.0 <= loss < 1.0:
        return COMMAND_MAX_RETRIES
    answered = (1.0 - loss) ** 2
    if answered >= 1.0:
        return COMMAND_RETRIES
    attempts = math.ceil(math.log(UNANSWERED) / math.log(1.0 - answered))
    return max(COMMAND_RETRIES, min(COMMAND_MAX_RETRIES, attempts - 1))

NAN = float("nan")


def mav_result_name(code: int) -> str:
    """MAV_RESULT code -> enum name (or the number)."""
    return enum_name("MAV_RESULT", code)


def mav_cmd_name(code: int) -> str:
    """MAV_CMD code -> enum name (or the number)."""
    return enum_name("MAV_CMD", code)


@dataclass(frozen=True)
class CommandAck:
    """A COMMAND_ACK's content."""

    command: int
    result: int
    progress: int = 0
    result_param2: int = 0

    @classmethod
    def from_msg(cls, msg: Any) -> CommandAck:
        return cls(
            int(msg.command),
            int(msg.result),
            int(getattr(msg, "progress", 0)),
            int(getattr(msg, "result_param2", 0)),
        )


@dataclass(frozen=True)
class CommandProgress(Event):
    """MAV_RESULT_IN_PROGRESS received: ``progress`` percent (255 = unknown)."""

    command: int
    progress: int


class CommandClient(Machine):
    """Client side of one command (see module docstring)."""

    def __init__(
        self,
        command: int,
        params: Sequence[float] = (),
        *,
        target_system: int,
        target_component: int = 1,
        use_int: bool = False,
        frame: int = mavlink.MAV_FRAME_GLOBAL_INT,
        timeout: float = COMMAND_TIMEOUT,
        retries: int = COMMAND_RETRIES,
        in_progress_timeout: float = COMMAND_IN_PROGRESS_TIMEOUT,
    ) -> None:
        super().__init__()
        if len(params) > 7:
            raise ValueError(f"params = {tuple(params)!r}: at most 7")
        self.command = int(command)
        self.params = tuple(float(p) for p in params) + (0.0,) * (7 - len(params))
        self.target_system, self.target_component = target_system, target_component
        self.use_int, self.frame = use_int, frame
        self.timeout, self.retries = timeout, retries
        self.in_progress_timeout = in_progress_timeout
        self.operation = f"command {mav_cmd_name(self.command)}"
        self.in_progress = False
        self.ack: CommandAck | None = None

    def _msg(self) -> Any:
        p = self.params
        if self.use_int:

            def i32(v: float) -> int:
                return 0 if math.isnan(v) else int(v)

            return mavlink.MAVLink_command_int_message(
                self.target_system, self.target_component, self.frame, self.command, 0, 0,
                p[0], p[1], p[2], p[3], i32(p[4]), i32(p[5]), p[6],
            )  # fmt: skip
        return mavlink.MAVLink_command_long_message(
            self.target_system, self.target_component, self.command, self.confirmation,
            p[0], p[1], p[2], p[3], p[4], p[5], p[6],
        )  # fmt: skip

    @property
    def confirmation(self) -> int:
        """COMMAND_LONG ``confirmation``: 0 on the first send, +1 on each resend."""
        return self._attempt

    @confirmation.setter
    def confirmation(self, value: int) -> None:
        self._attempt = value

    def start(self, now: float) -> Output:
        return self._send(Output(), [self._msg()], now, self.timeout)

    def receive(self, msg: Any, now: float) -> Output:
        out = Output()
        if self.done or msg.get_type() != "COMMAND_ACK":
            return out
        if msg.get_srcSystem() != self.target_system or msg.command != self.command:
            return out
        if not self._for_me(msg):
            return out
        self.ack = CommandAck.from_msg(msg)
        if msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
            self.in_progress = True
            self.deadline = now + self.in_progress_timeout
            out.events.append(CommandProgress(self.command, self.ack.progress))
            return out
        if msg.result == mavlink.MAV_RESULT_ACCEPTED:
            return self._complete(out, self.ack)
        return self._fail(out, f"vehicle answered {mav_result_name(msg.result)}", int(msg.result))

    def poll(self, now: float) -> Output:
        if self.in_progress and self._due(now):
            return self._fail(
                Output(),
                f"no final COMMAND_ACK from system {self.target_system} within "
                f"{self.in_progress_timeout:g} s of IN_PROGRESS",
            )
        # each resend carries the incremented confirmation (the attempt count)
        return self._retry_or_fail(
            now, self.timeout, lambda: [self._msg()],
            lambda: f"no COMMAND_ACK from system {self.target_system}",
        )  # fmt: skip


def command_params(msg: Any) -> tuple[float, ...]:
    """The 7 params of a COMMAND_LONG or COMMAND_INT (x, y of COMMAND_INT as floats)."""
    if msg.get_type() == "COMMAND_INT":
        return (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
    return (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)


def command_ack_msg(msg: Any, result: int, progress: int = 0, result_param2: int = 0) -> Any:
    """COMMAND_ACK for ``msg`` (a received command), addressed back to its sender."""
    return mavlink.MAVLink_command_ack_message(
        msg.command, result, progress, result_param2, msg.get_srcSystem(), msg.get_srcComponent()
    )


def _same(a: tuple[float, ...], b: tuple[float, ...]) -> bool:
    return all(x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b, strict=True))


class CommandDeduplicator:
    """Vehicle side: recognise client retransmissions so a command is executed once.

    A COMMAND_LONG with confirmation 0 is never a retransmission; one with confirmation > 0
    is, if an identical command from the same source was handled within ``window`` s (of its
    last copy). COMMAND_INT has no confirmation: identical within the window = retry. See
    the module docstring (including what MAVSDK sends).

    Usage in a vehicle::

        ack = dedup.check(msg, now)
        if ack is not None:
            send(ack)                    # a retry: same answer, no second execution
        else:
            ack = execute(msg)           # COMMAND_ACK built with command_ack_msg()
            dedup.record(msg, ack, now)
            send(ack)
    """

    def __init__(self, window: float = 3.0) -> None:
        self.window = window
        self.duplicates = 0
        # (src sys, src comp, command) -> (params, confirmation, time, ack)
        self._seen: dict[tuple[int, int, int], tuple[tuple[float, ...], int, float, Any]] = {}

    @staticmethod
    def _key(msg: Any) -> tuple[int, int, int]:
        return (msg.get_srcSystem(), msg.get_srcComponent(), int(msg.command))

    def check(self, msg: Any, now: float) -> Any | None:
        """The ACK to re-send if ``msg`` retransmits a command handled within the window."""
        is_long = msg.get_type() == "COMMAND_LONG"
        conf = int(msg.confirmation) if is_long else 0
        if is_long and conf == 0:  # first transmission: a new command, whatever came before
            return None
        prev = self._seen.get(self._key(msg))
        if prev is None:
            return None
        params, _confirmation, t, ack = prev
        if now - t > self.window or not _same(params, command_params(msg)):
            return None
        self._seen[self._key(msg)] = (params, conf, now, ack)  # window runs from last copy
        self.duplicates += 1
        return ack

    def record(self, msg: Any, ack: Any, now: float) -> None:
        self._seen[self._key(msg)] = (
            command_params(msg),
            int(getattr(msg, "confirmation", 0)),
            now,
            ack,
        )
        if len(self._seen) > 256:  # forget old entries
            cutoff = now - self.window
            self._seen = {k: v for k, v in self._seen.items() if v[2] >= cutoff}
