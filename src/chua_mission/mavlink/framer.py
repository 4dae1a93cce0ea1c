"""Cutting MAVLink frames out of bytes (:class:`Framer`, sans-IO) and the counts a link keeps
(:class:`LinkStats`).

Malformed input never raises: bytes that are not part of a valid frame are counted in
``stats.garbage_bytes``, frames whose CRC (or header) is wrong in ``stats.malformed_frames``,
frames of unknown message ids in ``stats.unknown``; inside a datagram or stream the framer
resynchronises one byte after a rejected candidate, so garbage cannot swallow a valid frame
that follows it. (pymavlink's own ``parse_buffer`` can lose valid frames that follow a bogus
length byte; see tests/mavlink/test_framer.py.)

Public API::

    Framer(codec=None, stats=None)   .feed(data) -> list[msg]   (stream: keeps a partial tail)
          .feed_datagram(data) -> list[msg]   (one whole datagram; keeps nothing)
          .end_datagram() -> list[msg]   (finish what feed kept); .stats (LinkStats)
    LinkStats: datagrams, bytes_in, messages_in, messages_out, garbage_bytes,
               malformed_frames, unknown, rejected_signature (+ .signing SigningCounts | None)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from chua_mission.mavlink.dialect import mavlink, new_codec
from chua_mission.mavlink.signing import SigningCounts


@dataclass
class LinkStats:
    datagrams: int = 0
    bytes_in: int = 0
    messages_in: int = 0
    messages_out: int = 0
    garbage_bytes: int = 0
    malformed_frames: int = 0
    unknown: int = 0
    rejected_signature: int = 0
    signing: SigningCounts | None = field(default=None)


class Framer:
    """Cut MAVLink 1/2 frames out of bytes, decode them, count and skip what is not a frame.

    Sans-IO. ``feed`` may be called with partial data (TCP: an incomplete frame at the end is
    kept for the next call); ``feed_datagram`` frames one whole datagram (UDP: frames never
    span datagrams, so an incomplete candidate is not a frame). ``end_datagram`` finishes
    what ``feed`` kept, for a transport whose packets hold whole frames.

    Resynchronisation. A magic byte (0xFD, 0xFE) only starts a *candidate*; the length byte
    says where it would end. A candidate that fails validation (bad header, bad CRC, longer
    than its datagram) is counted in ``malformed_frames`` / ``garbage_bytes`` and the search
    for the next magic byte resumes one byte after the candidate's start, not after its end,
    so a valid frame inside the rejected span is still found (after the manner of
    rust-mavlink's backtracking parser; the C library's byte-wise parser can lose frames the
    same way pymavlink's ``parse_buffer`` does). A candidate of an unknown message id cannot
    be checked at all (its CRC_EXTRA is unknown: MAVLink's serialization adds a
    per-message seed to the CRC), so it is *held*: if a frame
    that passes its CRC starts inside its span, the candidate was garbage (counted malformed,
    and the bytes before that frame as garbage); otherwise it is a well-formed message of a
    dialect we do not have and is counted in ``unknown``, its bytes neither garbage nor
    searched. An unknown candidate whose source system or component id is 0 is malformed
    (the spec forbids 0 as a source address). Over TCP, a held candidate may delay the frames
    after it until enough bytes arrived to check every candidate inside it (at most 280).
    """

    def __init__(self, codec: Any | None = None, stats: LinkStats | None = None) -> None:
        self.codec = codec if codec is not None else new_codec(255, 0)
        self.stats = stats if stats is not None else LinkStats()
        self._buf = b""

    def feed(self, data: bytes) -> list[Any]:
        """Frames completed by ``data`` (stream mode); an incomplete tail is kept."""
        buf = self._buf + data if self._buf else bytes(data)
        out, keep = self._scan(buf, final=False)
        self._buf = buf[keep:]
        return out

    def feed_datagram(self, data: bytes) -> list[Any]:
        """Frames of one datagram (with anything ``feed`` kept before it); keeps nothing."""
        buf = self._buf + data if self._buf else bytes(data)
        self._buf = b""
        return self._scan(buf, final=True)[0]

    def end_datagram(self) -> list[Any]:
        """The bytes ``feed`` kept are final: frame them, count the rest as garbage."""
        if not self._buf:
            return []
        return self.feed_datagram(b"")

    def _scan(self, buf: bytes, final: bool) -> tuple[list[Any], int]:
        """(messages, index of the first byte to keep for the next call)."""
        n, i = len(buf), 0
        out: list[Any] = []
        decode = self.codec.decode
        st = self.stats
        held, held_end = -1, 0  # an unknown-id candidate not yet confirmed (-1: none): span
        while True:
            if held >= 0 and i >= held_end:
                st.unknown += 1  # no valid frame starts inside it: a message we cannot decode
                held = -1
            if i >= n:
                return out, n
            b = buf[i]
            if b != 0xFD and b != 0xFE:
                j = _next_magic(buf, i + 1)
                if held >= 0:
                    j = min(j, held_end)
                else:
                    st.garbage_bytes += j - i
                i = j
                continue
            flen = _candidate_length(buf, i, n)
            if flen == 0:  # an incompatibility flag we do not know: not a frame
                if held < 0:
                    st.garbage_bytes += 1
                i += 1
                continue
            if flen < 0 or n - i < flen:
                if not final:
                    return out, (held if held >= 0 else i)
                if held < 0:  # cut off by the end of the datagram: not a frame
                    st.garbage_bytes += 1
                i += 1
                continue
            try:
                msg = decode(bytearray(buf[i : i + flen]))
            except Exception:  # bad CRC, bad header, bad payload: never crash on input
                if held < 0:
                    st.malformed_frames += 1
                    st.garbage_bytes += 1
                i += 1
                continue
            if isinstance(msg, mavlink.MAVLink_unknown):
                if held < 0:
                    src = (buf[i + 5], buf[i + 6]) if b == 0xFD else (buf[i + 3], buf[i + 4])
                    if 0 in src:
                        st.malformed_frames += 1
                        st.garbage_bytes += 1
                    else:
                        held, held_end = i, i + flen
                i += 1  # search inside the candidate for a frame that can be checked
                continue
            if held >= 0:  # a CRC-checked frame starts inside the held candidate: garbage
                st.malformed_frames += 1
                st.garbage_bytes += 1
                i, held = held + 1, -1  # rescan from there, counting as usual
                continue
            out.append(msg)
            i += flen


def _candidate_length(buf: bytes, i: int, n: int) -> int:
    """Length of the frame candidate whose magic byte is ``buf[i]`` (``n`` = len(buf)): -1 when
    there are not enough bytes to know, 0 when its MAVLink 2 incompatibility flags hold one we
    do not know (not a frame)."""
    if buf[i] == 0xFD:
        if n - i < 10:
            return -1
        inc = buf[i + 2]
        if inc & ~0x01:
            return 0
        return 12 + buf[i + 1] + (13 if inc & 0x01 else 0)
    return 8 + buf[i + 1] if n - i >= 6 else -1


def _next_magic(buf: bytes, start: int) -> int:
    a = buf.find(b"\xfd", start)
    b = buf.find(b"\xfe", start)
    if a < 0:
        return len(buf) if b < 0 else b
    return a if b < 0 else min(a, b)
