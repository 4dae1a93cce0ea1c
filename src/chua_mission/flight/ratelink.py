"""The rate on the wire: signed CHUA_RATE from the generating leader to every other leader.

DESIGN rule 3. :class:`RateSender` (generating leader) packs one CHUA_RATE per control period
(system id of leader 1, sequence number, mission time, sdot, flags) and signs it with the
mission key (MAVLink 2 message signing: link id, 48-bit timestamp in 10 us units since
2015-01-01, first 6 bytes of SHA-256(key + header + payload + CRC + link id + timestamp)).
Every frame advances the header sequence number
(:func:`~chua_mission.mavlink.dialect.pack_message`).

:class:`RateFilter` is the receiving side, sans-IO: bytes in, accepted samples out, every
rejection counted by cause. Framing is :class:`~chua_mission.mavlink.link.Framer`'s and the
signature and replay check is :class:`~chua_mission.mavlink.signing.SignatureFilter`'s (which
verifies the signature *before* the replay window moves, so one forged packet with a
far-future timestamp cannot lock out the genuine sender); only what is specific to the rate
is done here, as the filter's *gate*: run after the signature verifies and before the
signing timestamp window or the rate's own ``seq`` move, so a frame refused for any of the
reasons below changes no state and cannot lock out the genuine stream.

Binding to one flight (issue 11, item 2): the runner draws a random 64-bit flight id per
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
import math
import os
from collections.abc import Callable
from dataclasses import dataclass

from chua_mission.flight.inputs import ReceivedRate
from chua_mission.mavlink import dialect
from chua_mission.mavlink.dialect import new_codec, pack_message
from chua_mission.mavlink.link import Framer
from chua_mission.mavlink.signing import SignatureFilter, enable_signing, signing_timestamp


def new_flight_id() -> int:
    """A fresh random flight id for CHUA_RATE (64 bits, never 0): one per flight."""
    while True:
        fid = int.from_bytes(os.urandom(8), "little")
        if fid:
            return fid


class RateSender:
    """Packs and signs CHUA_RATE as the generating leader (its own system id).

    ``flight_id``: this flight's id (:func:`new_flight_id`), carried in every frame; the
    receivers of the same flight are built with the same id. 0 = not bound to a flight.
    """

    def __init__(self, key: bytes, system_id: int, component_id: int = 1, link_id: int = 0,
                 *, flight_id: int = 0):
        if len(key) != 32:
            raise ValueError("signing key must be 32 bytes")
        if not 0 <= flight_id < 2**64:
            raise ValueError(f"flight_id = {flight_id!r}: must be 0 .. 2**64 - 1")
        self.codec = new_codec(system_id, component_id)
        enable_signing(self.codec, key, link_id)
        self.flight_id = flight_id
        self.sent = 0

    def pack(self, time_s: float, seq: int, sdot: float, arrived: bool = False,
             hold: bool = False) -> bytes:
        flags = (dialect.CHUA_RATE_FLAGS_ARRIVED if arrived else 0) | (
            dialect.CHUA_RATE_FLAGS_HOLD if hold else 0)
        # the signing timestamp must increase and track wall time (receivers accept new
        # streams at most a minute old)
        s = self.codec.signing
        s.timestamp = max(s.timestamp, signing_timestamp())
        msg = self.codec.chua_rate_encode(int(round(time_s * 1e6)), seq & 0xFFFFFFFF,
                                          float(sdot), flags, self.flight_id)
        self.sent += 1
        return bytes(pack_message(self.codec, msg))


@dataclass
class RateCounters:
    accepted: int = 0
    malformed: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0
    wrong_sender: int = 0
    wrong_flight: int = 0
    seq_jump: int = 0
    other: int = 0

    @property
    def rejected(self) -> int:
        return (self.malformed + self.unsigned + self.bad_signature + self.replayed
                + self.wrong_sender + self.wrong_flight + self.seq_jump)

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class RateFilter:
    """Verifies signed CHUA_RATE datagrams from one sender system id of one flight (sans-IO).

    ``flight_id``: the flight's id (the sender's); frames of any other id are ``wrong_flight``.
    ``clock``: the receiver's clock (s), used for receive stamps and the seq-jump bound.
    ``max_rate_hz``: the fastest the sender can advance ``seq`` (the runner passes its control
    rate); a frame whose ``seq`` is ahead of the last accepted one by more than
    ``max_rate_hz * (elapsed + SEQ_SLACK_S) + SEQ_SLACK`` is ``seq_jump``: refused, counted, and
    it changes nothing, so one suspicious frame cannot lock the genuine stream out. The first
    frame is measured from seq 0 at the filter's creation (the sender's seq starts at 0 when
    the flight's rate starts, after the receivers are made).
    """

    SEQ_SLACK_S = 1.0  # s of clock jitter/outage granted on top of the elapsed time
    SEQ_SLACK = 16  # frames

    def __init__(self, key: bytes, sender_system_id: int, clock: Callable[[], float], *,
                 flight_id: int = 0, max_rate_hz: float = 1000.0):
        if len(key) != 32:
            raise ValueError("signing key must be 32 bytes")
        if not (max_rate_hz > 0 and math.isfinite(max_rate_hz)):
            raise ValueError(f"max_rate_hz = {max_rate_hz!r}: must be a positive number")
        self.sender = sender_system_id
        self.flight_id = flight_id
        self.max_rate_hz = float(max_rate_hz)
        self._clock = clock
        self._framer = Framer(new_codec(255, 190))  # decoder only: no key in the codec
        self._signature = SignatureFilter(key, allow_unsigned=())
        self._last_seq = -1  # as if seq 0 were due when the filter is made (flight start)
        self._last_at = clock()
        self._why = ""
        self.counters = RateCounters()

    def feed(self, data: bytes) -> list[ReceivedRate]:
        """All frames in one datagram -> accepted rate samples (rejections are counted)."""
        fs = self._framer.stats
        garbage, bad, unknown = fs.garbage_bytes, fs.malformed_frames, fs.unknown
        msgs = self._framer.feed_datagram(data)
        c = self.counters
        if fs.malformed_frames != bad:
            c.malformed += fs.malformed_frames - bad
        elif fs.garbage_bytes != garbage:
            c.malformed += 1
        c.other += fs.unknown - unknown
        out = []
        for msg in msgs:
            rate = self._frame(msg)
            if rate is not None:
                out.append(rate)
        return out

    def _gate(self, msg) -> bool:
        """The rate's own checks of a frame whose signature verified; pure (no state)."""
        if msg.get_msgId() != dialect.CHUA_RATE_ID:
            self._why = "other"
        elif msg.get_srcSystem() != self.sender:
            self._why = "wrong_sender"
        elif msg.flight_id != self.flight_id:
            self._why = "wrong_flight"
        elif msg.seq <= self._last_seq:
            self._why = "replayed"
        elif msg.seq - self._last_seq > self._allowed_jump():
            self._why = "seq_jump"
        else:
            return True
        return False

    def _allowed_jump(self) -> float:
        elapsed = max(0.0, self._clock() - self._last_at)
        return self.max_rate_hz * (elapsed + self.SEQ_SLACK_S) + self.SEQ_SLACK

    def _frame(self, msg) -> ReceivedRate | None:
        c = self.counters
        sc = self._signature.counts
        unsigned, bad_signature, gated = sc.unsigned, sc.bad_signature, sc.gated
        if not self._signature.accept(msg, self._gate):
            if sc.unsigned != unsigned:
                c.unsigned += 1
            elif sc.bad_signature != bad_signature:
                c.bad_signature += 1
            elif sc.gated != gated:
                setattr(c, self._why, getattr(c, self._why) + 1)
            else:
                c.replayed += 1  # signing timestamp not newer (or a stale new stream)
            return None
        now = self._clock()
        self._last_seq = msg.seq
        self._last_at = now
        c.accepted += 1
        return ReceivedRate(float(msg.sdot), int(msg.seq), msg.time_usec * 1e-6, now,
                            bool(msg.flags & dialect.CHUA_RATE_FLAGS_ARRIVED),
                            bool(msg.flags & dialect.CHUA_RATE_FLAGS_HOLD))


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
