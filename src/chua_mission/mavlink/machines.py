"""The sans-IO machine convention every MAVLink microservice here follows (after h11/aioquic).

docs/architecture.md, 'Sans-IO protocols' and 'Time is injected'. A *machine* is a plain object
that implements one side of one MAVLink protocol exchange (mission upload, command/ack, ...). It
never touches sockets, asyncio or the wall clock:

- it is fed *decoded* pymavlink messages and the current time ``now`` (seconds, float, from an
  injected clock: real monotonic time for autopilots, simulated time in lockstep);
- it returns an :class:`Output`: the messages to send (``send``, pymavlink message objects, not
  yet packed: the I/O layer packs them with its own codec, so sequence numbers and signing stay
  with the link) and what happened (``events``, frozen dataclasses);
- timers are the caller's job: after every call, ``machine.deadline`` is the time at which
  ``poll(now)`` must be called next (or ``None`` if the machine waits for nothing); calling
  ``poll`` earlier or more often is harmless.

Methods and attributes every machine has::

    receive(msg, now: float) -> Output   # feed one decoded message (others are ignored)
    poll(now: float) -> Output           # fire timers whose time has come (retries, timeouts)
    deadline: float | None               # when poll() is next needed
    done: bool                           # finished, successfully or not (client machines)
    result: Any                          # the successful result once done (else None)
    failure: Failed | None               # why it failed, once done with an error
    source_system: int | None            # clients: own system id; if set, replies whose
                                         # target_system is another system are ignored

Timeouts and retries, one rule for every client (the MAVLink services' "Timeouts and Retries"):
a request is sent with :meth:`Machine._send` (which arms ``deadline``); when ``poll`` finds the
deadline passed, :meth:`Machine._retry_or_fail` resends the request and reports ``Retry``, or,
once ``retries`` resends have gone unanswered, ends the machine with ``Failed`` (code None,
reason "<what is missing> after N retries (timeout T ms)").

Client machines (uploader, command client, ...) also have ``start(now) -> Output`` that emits
the first request. Vehicle-side servers are long-lived: they never become ``done``.

Events shared by all machines (module-specific ones subclass :class:`Event`)::

    Completed(operation: str, result: Any)                 # success, last event of a client
    Failed(operation: str, reason: str, code: int | None)  # failure, last event of a client;
                                                           # .error() -> ProtocolError
    Retry(operation: str, attempt: int, what: str)         # a timeout fired, request resent

Clocks (docs/architecture.md, 'Time is injected')::

    Clock            # protocol: now() -> float seconds
    MonotonicClock() # time.monotonic
    ManualClock(t=0) # tests and lockstep: now(), set(t), advance(dt)

Helpers: :func:`addressed_to` (is a message for this system/component: target 0 = broadcast),
:func:`run_pair` (drive two machines against each other in memory, for tests).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Protocol

from chua_mission.errors import ProtocolError


class Event:
    """Base class of everything a machine reports (subclasses are frozen dataclasses)."""

    __slots__ = ()


@dataclass(frozen=True)
class Completed(Event):
    """The operation finished successfully with ``result``."""

    operation: str
    result: Any = None


@dataclass(frozen=True)
class Failed(Event):
    """The operation failed: peer error (``code`` is its MAV_RESULT/MAV_MISSION_RESULT) or
    timeout after all retries (``code`` None)."""

    operation: str
    reason: str
    code: int | None = None

    def error(self) -> ProtocolError:
        return ProtocolError(f"{self.operation}: {self.reason}")


@dataclass(frozen=True)
class Retry(Event):
    """A response did not arrive in time; ``what`` was sent again (attempt 1 = first resend)."""

    operation: str
    attempt: int
    what: str


@dataclass
class Output:
    """What a machine returns: messages to send and events, in order."""

    send: list[Any] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)

    def extend(self, other: Output) -> Output:
        self.send.extend(other.send)
        self.events.extend(other.events)
        return self

    def __bool__(self) -> bool:
        return bool(self.send or self.events)


class Machine:
    """Base class with the shared bookkeeping; subclasses implement receive/poll."""

    operation = "machine"
    retries = 0  # resends of an unanswered request before giving up (clients set their own)

    def __init__(self) -> None:
        self.deadline: float | None = None
        self.done = False
        self.result: Any = None
        self.failure: Failed | None = None
        # clients: set to the client's own system id to ignore replies addressed to another
        # system sharing the port (messages with target_system 0 or without one still pass)
        self.source_system: int | None = None
        self._attempt = 0  # resends of the pending request so far (see _retry_or_fail)

    def _for_me(self, msg: Any) -> bool:
        return self.source_system is None or addressed_to(msg, self.source_system)

    def receive(self, msg: Any, now: float) -> Output:  # pragma: no cover - interface
        raise NotImplementedError

    def poll(self, now: float) -> Output:  # pragma: no cover - interface
        raise NotImplementedError

    # helpers for subclasses
    def _complete(self, out: Output, result: Any) -> Output:
        self.done, self.result, self.deadline = True, result, None
        out.events.append(Completed(self.operation, result))
        return out

    def _fail(self, out: Output, reason: str, code: int | None = None) -> Output:
        self.done, self.deadline = True, None
        self.failure = Failed(self.operation, reason, code)
        out.events.append(self.failure)
        return out

    def _due(self, now: float) -> bool:
        """True if the machine is still running and its deadline has come."""
        return not self.done and self.deadline is not None and now >= self.deadline

    def _send(self, out: Output, msgs: list[Any], now: float, timeout: float) -> Output:
        """Send ``msgs`` and wait ``timeout`` seconds for the answer (arms ``deadline``)."""
        out.send.extend(msgs)
        self.deadline = now + timeout
        return out

    def _retry_or_fail(
        self,
        now: float,
        timeout: float,
        resend: Callable[[], list[Any]],
        missing: Callable[[], str],
    ) -> Output:
        """The timeout/retry rule of every client's ``poll``.

        Before the deadline (or once done) nothing happens. At the deadline, if ``retries``
        resends were already made, the machine fails with "``missing()`` after N retries
        (timeout T ms)"; otherwise it counts one more attempt, reports ``Retry`` (``what`` =
        the type of the first message resent), sends ``resend()`` (at least one message; called
        after the count, so a message may carry it) and waits ``timeout`` seconds again.
        """
        out = Output()
        if not self._due(now):
            return out
        if self._attempt >= self.retries:
            return self._fail(
                out,
                f"{missing()} after {self.retries} retries (timeout {timeout * 1000:.0f} ms)",
            )
        self._attempt += 1
        msgs = resend()
        out.events.append(Retry(self.operation, self._attempt, msgs[0].get_type()))
        return self._send(out, msgs, now, timeout)


class Clock(Protocol):
    """Anything with ``now() -> float`` seconds (monotonic within a run)."""

    def now(self) -> float: ...


class MonotonicClock:
    """Real time: ``time.monotonic()``."""

    def now(self) -> float:
        return time.monotonic()


class ManualClock:
    """A clock that moves only when told to (tests, lockstep simulation)."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = float(t)

    def now(self) -> float:
        return self.t

    def set(self, t: float) -> None:
        self.t = float(t)

    def advance(self, dt: float) -> float:
        self.t += float(dt)
        return self.t


def addressed_to(msg: Any, system_id: int, component_id: int | None = None) -> bool:
    """True if ``msg`` has no target fields, or targets this system (or 0 = all) and, when
    ``component_id`` is given, this component (or 0 = all)."""
    ts = getattr(msg, "target_system", 0)
    if ts not in (0, system_id):
        return False
    if component_id is None:
        return True
    tc = getattr(msg, "target_component", 0)
    return tc in (0, component_id)


Wire = Callable[[list[Any]], Iterable[Any]]


def run_pair(
    client: Any,
    server: Any,
    *,
    start: Output,
    to_server: Wire | None = None,
    to_client: Wire | None = None,
    t0: float = 0.0,
    max_time: float = 120.0,
    max_steps: int = 100_000,
) -> tuple[list[Event], list[Event], float]:
    """Run ``client`` against ``server`` in memory until the client is done.

    ``start`` is the client's first Output (from ``client.start(t0)``). ``to_server`` and
    ``to_client`` transform each batch of messages in flight (drop, reorder, corrupt, pack and
    parse through a codec, ...); by default they pass through. Time jumps to the earliest
    deadline whenever nothing is in flight. Returns (client events, server events, end time).
    """
    ident: Wire = lambda msgs: msgs  # noqa: E731
    to_server = to_server or ident
    to_client = to_client or ident
    now = t0
    c_events: list[Event] = list(start.events)
    s_events: list[Event] = []
    c2s: list[Any] = list(start.send)
    s2c: list[Any] = []

    def deliver(machine: Any, batch: list[Any], events: list[Event], replies: list[Any]) -> None:
        for m in batch:
            o = machine.receive(m, now)
            events.extend(o.events)
            replies.extend(o.send)

    for _ in range(max_steps):
        if client.done and not c2s:
            break
        if c2s:
            batch, c2s = list(to_server(c2s)), []
            deliver(server, batch, s_events, s2c)
            if client.done:
                break
            continue
        if s2c:
            batch, s2c = list(to_client(s2c)), []
            deliver(client, batch, c_events, c2s)
            continue
        due = _earliest_deadline(client, server)
        if due is None:
            break
        now = max(now, due)
        if now - t0 > max_time:
            break
        o = client.poll(now)
        c_events += o.events
        c2s += o.send
        o = server.poll(now)
        s_events += o.events
        s2c += o.send
    return c_events, s_events, now


def _earliest_deadline(client: Any, server: Any) -> float | None:
    """The earlier of the client's and the server's deadline (None: neither has one)."""
    deadlines = [d for d in (client.deadline, getattr(server, "deadline", None)) if d is not None]
    return min(deadlines) if deadlines else None
