"""Precomputed MAVLink 2 encoder and decoder for the hot paths, byte for byte pymavlink's.

pymavlink's ``msg.pack(codec)`` builds a header object and bytearrays and runs its CRC in
Python (about 8 us a message, 40 us with the pure-Python CRC); its parser goes byte by byte.
The emulator streams LOCAL_POSITION_NED / GLOBAL_POSITION_INT / ATTITUDE every period and the
flight runner packs SET_POSITION_TARGET_LOCAL_NED for every vehicle every period, so both use
this module instead: one precompiled ``struct.Struct`` for the header, the message class's own
payload ``Struct`` (taken from the generated dialect, never typed in), and the
CRC-16/MCRF4XX (MAVLink's X.25 CRC) over
header + payload + CRC_EXTRA, computed in C (pymavlink's ``fastcrc`` if installed, else
:func:`binascii.crc_hqx` on bit-reflected bytes). Trailing zero bytes of the payload are
truncated as MAVLink 2 prescribes. Tests (tests/mavlink/test_fastcodec.py) check every
direction against pymavlink.

Scope of the encoder: MAVLink 2 frames of message classes without array fields, unsigned or signed
as pymavlink signs them (MAVLink 2 message signing: incompat flag 0x01, link id, 48-bit timestamp
advanced by one per frame, the first 6 bytes of SHA-256(key + frame + link id + timestamp)). Of the
decoder: unsigned frames, and signed ones where asked (the swarm network: its receiver verifies the
signature itself, as it does on pymavlink's messages). Everything else (messages with arrays,
datagrams that are not exactly one such frame) goes through pymavlink
(:func:`~chua_mission.mavlink.dialect.pack_message`) or :class:`~chua_mission.mavlink.framer.Framer`
as before, so behaviour never depends on which path a frame took.

Sequence numbers: like :func:`~chua_mission.mavlink.dialect.pack_message`, every frame packed
here uses ``codec.seq`` and advances it (mod 256), on the fast and the slow path alike, and
counts ``codec.total_packets_sent`` / ``total_bytes_sent`` as ``MAVLink.send`` would.

Public API::

    crc16(data, crc=0xFFFF) -> int          # CRC-16/MCRF4XX (x25crc), continuing from crc
    FastEncoder(codec)
        .pack(msg) -> bytes                  # any message, as pack_message(codec, msg)
        .packer(cls) -> (*fields) -> bytes   # fields in cls's constructor order: no
                                             # message object built (array-free classes)
    FastDecoder(mav, names=("SET_POSITION_TARGET_LOCAL_NED",), signed=False)
        .decode(data) -> msg | None          # the same message object pymavlink decodes
                                             # (signed=True: signed frames too, the signature
                                             # kept in the buffer and not verified, as
                                             # pymavlink's parser without a key)
        .fields(data) -> (msgid, src_system, src_component, values) | None
                                             # values in constructor order; no object built
    FrameCheck(mav)
        .msgid(data) -> int | None           # the message id of a datagram that is exactly
                                             # one unsigned MAVLink 2 frame of the dialect
                                             # with a good CRC (what pymavlink's decode
                                             # accepts), its payload not decoded; else None
        .split(data) -> list[bytes] | None   # the frames of a datagram of such frames only
"""

from __future__ import annotations

import binascii
import hashlib
import operator
import struct
from collections.abc import Callable
from typing import Any

from pymavlink.generator import mavcrc

from chua_mission.mavlink.dialect import pack_message

_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, id lo, hi
_CRC = struct.Struct("<H")
_SIGN = struct.Struct("<BQ")  # link id, timestamp (the first 7 bytes: 48-bit timestamp)
_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def _rev16(x: int) -> int:
    return (_REV8[x & 0xFF] << 8) | _REV8[x >> 8]


def _crc16_hqx(data: bytes, crc: int = 0xFFFF) -> int:
    # CRC-16/MCRF4XX is CRC-16/CCITT with reflected input and output
    return _rev16(binascii.crc_hqx(bytes(data).translate(_REV8), _rev16(crc)))


_mcrf4xx = mavcrc.mcrf4xx  # fastcrc's C CRC-16/MCRF4XX, or None without fastcrc
# crc16(data, crc=0xFFFF) -> CRC-16/MCRF4XX (x25crc) of data continuing from crc
crc16: Callable[..., int] = _mcrf4xx if _mcrf4xx is not None else _crc16_hqx


class FastEncoder:
    """``pack(msg)`` as ``pack_message(codec, msg)``, fast for array-free messages (signed or
    not, as the codec's signing state says)."""

    def __init__(self, codec: Any):
        self.codec = codec
        self._plans: dict[type, tuple | None] = {}

    def _plan(self, cls: type) -> tuple | None:
        plan = self._plans.get(cls, False)
        if plan is not False:
            return plan
        plan = None
        if not any(getattr(cls, "array_lengths", [1])):
            names = tuple(cls.ordered_fieldnames)
            getter = operator.attrgetter(*names)
            if len(names) == 1:
                one = getter
                getter = lambda m: (one(m),)  # noqa: E731
            # wire position j carries constructor argument wire[j]
            wire = tuple(cls.fieldnames.index(name) for name in names)
            plan = (cls.unpacker, getter, bytes((cls.crc_extra,)), cls.id & 0xFFFF,
                    cls.id >> 16, wire)
        self._plans[cls] = plan
        return plan

    def _frame(self, payload: bytes, crc_extra: bytes, id_lo16: int, id_hi: int) -> bytes:
        codec = self.codec
        if payload[-1:] == b"\0":  # MAVLink 2 drops trailing zero bytes, keeps at least one
            payload = payload.rstrip(b"\0") or payload[:1]
        n = len(payload)
        seq = codec.seq
        codec.seq = (seq + 1) % 256
        sg = codec.signing
        signed = sg.sign_outgoing
        body = _HEADER.pack(0xFD, n, 1 if signed else 0, 0, seq, codec.srcSystem,
                            codec.srcComponent, id_lo16, id_hi) + payload
        frame = body + _CRC.pack(crc16(body[1:] + crc_extra, 0xFFFF))
        if signed:  # MAVLink 2 signing: link id, 48-bit timestamp, SHA-256(key + frame)[:6]
            frame += _SIGN.pack(sg.link_id, sg.timestamp)[:7]
            frame += hashlib.sha256(sg.secret_key + frame).digest()[:6]
            sg.timestamp += 1
        codec.total_packets_sent += 1
        codec.total_bytes_sent += len(frame)
        return frame

    def pack(self, msg: Any) -> bytes:
        plan = self._plan(type(msg))
        if plan is None:
            return self._slow(msg)
        unpacker, getter, crc_extra, id_lo16, id_hi, _ = plan
        return self._frame(unpacker.pack(*getter(msg)), crc_extra, id_lo16, id_hi)

    def _slow(self, msg: Any) -> bytes:
        codec = self.codec
        frame = pack_message(codec, msg)
        codec.total_packets_sent += 1
        codec.total_bytes_sent += len(frame)
        return frame

    def packer(self, cls: type) -> Callable[..., bytes]:
        """A function ``(*fields) -> frame`` for message class ``cls`` (fields in the order of
        ``cls(...)``), the same frame ``pack(cls(*fields))`` gives without building the
        message object. ``cls`` must have no array fields (ValueError otherwise)."""
        plan = self._plan(cls)
        if plan is None:
            raise ValueError(f"{cls.__name__}: messages with arrays have no fast packer")
        unpacker, _, crc_extra, id_lo16, id_hi, wire = plan
        spack, frame = unpacker.pack, self._frame
        order = operator.itemgetter(*wire) if len(wire) > 1 else lambda v: (v[wire[0]],)

        def pack_fields(*values: Any) -> bytes:
            return frame(spack(*order(values)), crc_extra, id_lo16, id_hi)

        return pack_fields


class FastDecoder:
    """Decode a datagram that is exactly one unsigned MAVLink 2 frame of one of ``names``
    without the general framer: the same checks (length, CRC with CRC_EXTRA) and the same
    message object as pymavlink's ``decode``, several times faster. Returns None for anything
    else, which the caller then gives to ``mavlink.framer.Framer`` (which counts it if
    malformed). ``signed=True`` takes signed frames too (incompat flags exactly 0x01, the 13
    signature bytes after the CRC): decoded, not verified, like pymavlink's parser without a
    key."""

    def __init__(self, mav: Any, names: tuple[str, ...] = ("SET_POSITION_TARGET_LOCAL_NED",),
                 signed: bool = False):
        self._mav = mav
        self._plans: dict[int, tuple] = {}
        self._signed = bool(signed)
        for name in names:
            cls = getattr(mav, f"MAVLink_{name.lower()}_message")
            if any(cls.array_lengths):
                raise ValueError(f"{name}: messages with arrays are not supported")
            self._plans[cls.id] = (cls, cls.unpacker, tuple(cls.orders), bytes((cls.crc_extra,)))

    def _check(self, data: bytes) -> tuple | None:
        n = len(data)
        if n < 12 or data[0] != 0xFD:
            return None
        if data[2] == 0:
            end = n  # the end of the CRC
        elif data[2] == 1 and self._signed:
            end = n - 13
        else:
            return None
        if end != 12 + data[1]:
            return None
        plan = self._plans.get(data[7] | (data[8] << 8) | (data[9] << 16))
        if plan is None:
            return None
        if crc16(data[1:end - 2] + plan[3], 0xFFFF) != data[end - 2] | (data[end - 1] << 8):
            return None
        payload = data[10:end - 2]
        size = plan[1].size
        if len(payload) < size:
            payload = payload + bytes(size - len(payload))  # MAVLink 2 zero truncation
        elif len(payload) > size:
            payload = payload[:size]
        t = plan[1].unpack(payload)
        return plan, [t[i] for i in plan[2]], end

    def fields(self, data: bytes) -> tuple[int, int, int, list] | None:
        """(msgid, source system, source component, field values in constructor order)."""
        got = self._check(data)
        if got is None:
            return None
        return got[0][0].id, data[5], data[6], got[1]

    def decode(self, data: bytes) -> Any | None:
        got = self._check(data)
        if got is None:
            return None
        cls, end = got[0][0], got[2]
        m = cls(*got[1])
        m._signed = False  # not verified here: pymavlink's parser without a key says the same
        m._msgbuf = bytearray(data)
        m._payload = data[6:end - 2]
        m._crc = data[end - 2] | (data[end - 1] << 8)
        m._header = self._mav.MAVLink_header(cls.id, data[2], data[3], data[1], data[4],
                                             data[5], data[6])
        return m


class FrameCheck:
    """Is a datagram exactly one unsigned MAVLink 2 frame of a message of the dialect that
    pymavlink's ``decode`` would accept (length, CRC with its CRC_EXTRA)? Its id if so, else
    None; the payload is not unpacked. For a receiver that does not read some messages: such
    a frame is logged and counted as it is, and nothing is decoded (a valid-CRC frame of a
    known id always decodes, so nothing is lost)."""

    def __init__(self, mav: Any):
        self._extra = {mid: bytes((cls.crc_extra,)) for mid, cls in mav.mavlink_map.items()}

    def msgid(self, data: bytes) -> int | None:
        n = len(data)
        if n < 12 or data[0] != 0xFD or data[2] != 0 or n != 12 + data[1]:
            return None
        mid = data[7] | (data[8] << 8) | (data[9] << 16)
        extra = self._extra.get(mid)
        if extra is None or crc16(data[1:n - 2] + extra, 0xFFFF) != \
                data[n - 2] | (data[n - 1] << 8):
            return None
        return mid

    def split(self, data: bytes) -> list[bytes] | None:
        """The frames of a datagram made of nothing but such frames back to back (what the
        framer would cut out of it, in order), else None."""
        out, i, n = [], 0, len(data)
        while i < n:
            if n - i < 12 or data[i] != 0xFD:
                return None
            frame = data[i:i + 12 + data[i + 1]]
            if self.msgid(frame) is None:
                return None
            out.append(frame)
            i += len(frame)
        return out
