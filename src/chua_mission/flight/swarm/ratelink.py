"""The rate on the wire: signed CHUA_RATE from the generating leader to every other leader.

docs/architecture.md, 'The rate is a MAVLink message on the wire'. :class:`RateSender` (generating
leader) packs one CHUA_RATE per control period (system id of leader 1, sequence number, mission
time, sdot, flags) and signs it with the mission key (MAVLink 2 message signing: link id, 48-bit
timestamp in 10 us units since 2015-01-01, first 6 bytes of SHA-256(key + header + payload + CRC +
link id + timestamp)). Every frame advances the header sequence number
(:func:`~chua_mission.mavlink.dialect.pack_message`).

:class:`RateFilter` is the receiving side, sans-IO: bytes in, accepted samples out, every
rejection counted by cause. Framing is :class:`~chua_mission.mavlink.framer.Framer`'s and the
signature and replay check is :class:`~chua_mission.mavlink.signing.SignatureFilter`'s (which
verifies the signature *before* the replay window moves, so one forged packet with a
far-future timestamp cannot lock out the genuine sender); only what is specific to the rate
is done here, as the filter's *gate*: run after the signature verifies and before the
signing timestamp window or the rate's own ``seq`` move, so a frame refused for any of the
reasons below changes no state and cannot lock out the genuine stream.

Binding to one flight: the runner draws a random 64-bit flight id per
flight (:func:`new_flight_id`) and gives it to the sender and to every receiver; CHUA_RATE
carries it (extension field ``flight_id``, covered by the signature). A rate of another
flight, replayed within the signing window of a minute and with the same key, is therefore
rejected (``wrong_flight``) without touching the sequence state.

Counters:

- ``malformed``: a datagram with bytes that are not a frame or a frame with a wrong CRC
  (one per bad frame, at least one per datagram with garbage in it);
- ``unsigned``: no signature (MAVLink 1, or MAVLink 2 without the signed flag);
- ``bad_signature``: signature does not verify with the mission key (forged or altered);
- ``replayed``: a valid signature whose timestamp is not newer than the last accepted one of
  that (link id, system, component) stream (or a new stream more than a minute old), or a
  CHUA_RATE ``seq`` not newer than the last accepted one;
- ``wrong_sender``: validly signed but not from the generating leader's system id (another
  holder of the key cannot pose as the rate source);
- ``wrong_flight``: validly signed but carrying another flight's ``flight_id`` (a rate
  captured in an earlier flight and replayed, with the same key or any other);
- ``seq_jump``: validly signed, this flight's, but its ``seq`` is further ahead of the last
  accepted one than the sender can have advanced in the time elapsed (``max_rate_hz``);
- ``other``: validly signed messages that are not CHUA_RATE, and frames of message ids
  outside the dialect (which cannot be checked; ignored).

:class:`RateReceiverProtocol` is the thin asyncio datagram wrapper around one filter.
"""

from __future__ import annotations

import asyncio
import os
from collections.abc import Callable

from chua_mission.flight.control.records import ReceivedRate
from chua_mission.flight.swarm.wire import FilterCounters, SignedSender, SwarmFilter
from chua_mission.mavlink import dialect


def new_flight_id() -> int:
    """A fresh random flight id for CHUA_RATE (64 bits, never 0): one per flight."""
    while True:
        fid = int.from_bytes(os.urandom(8), "little")
        if fid:
            return fid


class RateSender(SignedSender):
    """Packs and signs CHUA_RATE as the generating leader (its own system id).

    ``flight_id``: this flight's id (:func:`new_flight_id`), carried in every frame; the
    receivers of the same flight are built with the same id. 0 = not bound to a flight.
    """

    def pack(self, time_s: float, seq: int, sdot: float, arrived: bool = False,
             hold: bool = False) -> bytes:
        flags = (dialect.CHUA_RATE_FLAGS_ARRIVED if arrived else 0) | (
            dialect.CHUA_RATE_FLAGS_HOLD if hold else 0)
        self._stamp()
        return self._rate(int(round(time_s * 1e6)), seq & 0xFFFFFFFF, float(sdot), flags,
                          self.flight_id)


RateCounters = FilterCounters


class RateFilter(SwarmFilter):
    """Verifies signed CHUA_RATE datagrams from one sender system id of one flight (sans-IO):
    a :class:`~chua_mission.flight.swarm.wire.SwarmFilter` that takes CHUA_RATE only.

    ``flight_id``: the flight's id (the sender's); frames of any other id are ``wrong_flight``.
    ``clock``: the receiver's clock (s), used for receive stamps and the seq-jump bound.
    ``max_rate_hz``: the fastest the sender can advance ``seq`` (the runner passes its control
    rate); a frame whose ``seq`` is ahead of the last accepted one by more than
    ``max_rate_hz * (elapsed + SEQ_SLACK_S) + SEQ_SLACK`` is ``seq_jump``: refused, counted, and
    it changes nothing, so one suspicious frame cannot lock the genuine stream out. The first
    frame is measured from seq 0 at the filter's creation (the sender's seq starts at 0 when
    the flight's rate starts, after the receivers are made).
    """

    def __init__(self, key: bytes, sender_system_id: int, clock: Callable[[], float], *,
                 flight_id: int = 0, max_rate_hz: float = 1000.0):
        self.sender = sender_system_id
        super().__init__(key, {dialect.CHUA_RATE_ID: {sender_system_id: "rate"}}, clock,
                         flight_id=flight_id, max_rate_hz=max_rate_hz)


class RateReceiverProtocol(asyncio.DatagramProtocol):
    """asyncio UDP endpoint of one leader on the swarm network; hands samples to ``deliver``.

    ``tlog``: called with every received datagram (pass ``TlogWriter.write_datagram`` so the
    tlog holds one frame per record)."""

    def __init__(self, rate_filter: RateFilter, deliver: Callable[[ReceivedRate], None],
                 tlog: Callable[[bytes], None] | None = None):
        self.filter = rate_filter
        self.deliver = deliver
        self.tlog = tlog
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport) -> None:  # type: ignore[override]
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        if self.tlog is not None:
            self.tlog(data)
        for r in self.filter.feed(data):
            self.deliver(r)
