"""MAVLink 2 message signing: keys, signing outgoing frames, and a counting receive filter.

Spec: MAVLink 2 message signing. A signed frame carries link id (1 byte),
timestamp (48 bit, 10 us units since 2015-01-01 UTC) and the first 6 bytes of
SHA-256(secret_key + frame[:-6]). Outgoing signing uses pymavlink's own implementation
(``codec.signing``; pymavlink increments the timestamp by one per frame).

Incoming frames are checked here by :class:`SignatureFilter`, *not* by pymavlink, for two
reasons found by reading pymavlink's ``MAVLink.check_signature``: it records the stream
timestamp *before* verifying the signature (so one forged frame with a far-future timestamp
locks out the genuine sender until that time) and it counts replays and forgeries together
(``badsig_count``). The filter verifies the signature first, then the timestamp, and counts
each cause separately. Decode with a codec that has no secret key (pymavlink then decodes
signed frames without checking them) and pass every decoded message to ``filter.accept``.

Like PX4 with signing enabled, unsigned HEARTBEAT can be let through (``allow_unsigned``)
so that a ground station without the key still sees the vehicle.

Public API::

    key_from_hex(text) -> bytes            # 64 hex digits -> 32 bytes
    key_from_passphrase(text) -> bytes     # SHA-256 of the UTF-8 passphrase (MAVProxy's way)
    load_key(path) -> bytes                # file with 64 hex digits (or 32 raw bytes)
    parse_key(spec) -> bytes               # "hex:...", "file:PATH", "pass:..." or 64 hex digits
    signing_timestamp(unix_time=None) -> int
    SigningConfig(key, link_id=0, allow_unsigned=frozenset({"HEARTBEAT"}))   # frozen;
                                                                             # repr hides key
    enable_signing(codec, key, link_id=0, unix_time=None) -> None  # sign what codec packs
    SignatureFilter(key, allow_unsigned=("HEARTBEAT",), new_stream_window_s=60.0)
        .accept(msg, gate=None) -> bool     # True: deliver it; False: dropped and counted
                                            # gate(msg) -> bool: the caller's own check of
                                            # a verified frame, run before the replay window
                                            # moves (False: counted in ``gated``, no state
                                            # changed)
        .counts -> SigningCounts(accepted, unsigned_allowed, unsigned, bad_signature, replayed,
                                 gated)
    is_signed(msg) -> bool
"""

from __future__ import annotations

import hashlib
import hmac
import struct
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from chua_mission.errors import ConfigError

SIGNING_EPOCH = 1420070400  # 2015-01-01T00:00:00Z, Unix seconds
_IFLAG_SIGNED = 0x01
_SIG_LEN = 13


def key_from_hex(text: str, field_name: str = "signing key") -> bytes:
    t = text.strip()
    try:
        key = bytes.fromhex(t)
    except ValueError:
        raise ConfigError(field_name, "<hidden>", "must be 64 hexadecimal digits") from None
    if len(key) != 32:
        raise ConfigError(field_name, "<hidden>", f"must be 64 hexadecimal digits, not {len(t)}")
    return key


def key_from_passphrase(text: str) -> bytes:
    """32-byte key = SHA-256 of the passphrase (as MAVProxy's ``signing setup`` does)."""
    if not text:
        raise ConfigError("signing passphrase", "", "must not be empty")
    return hashlib.sha256(text.encode("utf-8")).digest()


def load_key(path: str | Path) -> bytes:
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ConfigError("signing key file", str(p), f"cannot be read: {exc.strerror}") from None
    if len(data) == 32:
        return data
    return key_from_hex(data.decode("ascii", "replace"), f"signing key file {p}")


def parse_key(spec: str) -> bytes:
    """ "hex:<64 hex>", "file:<path>", "pass:<passphrase>", or bare 64 hex digits."""
    if spec.startswith("hex:"):
        return key_from_hex(spec[4:])
    if spec.startswith("file:"):
        return load_key(spec[5:])
    if spec.startswith("pass:"):
        return key_from_passphrase(spec[5:])
    return key_from_hex(spec)


def signing_timestamp(unix_time: float | None = None) -> int:
    """MAVLink signing timestamp: 10 us units since 2015-01-01 UTC."""
    t = time.time() if unix_time is None else unix_time
    return int((t - SIGNING_EPOCH) * 100_000)


@dataclass(frozen=True)
class SigningConfig:
    """Signing setup of a link (the key is never shown in repr or logs)."""

    key: bytes = field(repr=False)
    link_id: int = 0
    allow_unsigned: frozenset[str] = frozenset({"HEARTBEAT"})

    def __post_init__(self) -> None:
        if len(self.key) != 32:
            raise ConfigError("signing key", "<hidden>", "must be 32 bytes")
        if not 0 <= self.link_id <= 255:
            raise ConfigError("signing link_id", self.link_id, "must be 0..255")


def enable_signing(
    codec: Any, key: bytes, link_id: int = 0, unix_time: float | None = None
) -> None:
    """Make ``codec`` (a pymavlink MAVLink object) sign every frame it packs."""
    if len(key) != 32:
        raise ConfigError("signing key", "<hidden>", "must be 32 bytes")
    codec.signing.secret_key = key
    codec.signing.link_id = link_id
    codec.signing.sign_outgoing = True
    codec.signing.timestamp = max(codec.signing.timestamp, signing_timestamp(unix_time))
    codec.signing.allow_unsigned_callback = None


def is_signed(msg: Any) -> bool:
    buf = msg.get_msgbuf()
    return len(buf) > 10 and buf[0] == 0xFD and bool(buf[2] & _IFLAG_SIGNED)


@dataclass
class SigningCounts:
    accepted: int = 0  # signed, verified, fresh
    unsigned_allowed: int = 0  # unsigned but in allow_unsigned (e.g. HEARTBEAT)
    unsigned: int = 0  # rejected: no signature
    bad_signature: int = 0  # rejected: signature does not verify (forged or altered)
    replayed: int = 0  # rejected: timestamp not newer than the stream's last, or too old
    gated: int = 0  # rejected by the caller's gate (e.g. a rate of another flight)

    @property
    def rejected(self) -> int:
        return self.unsigned + self.bad_signature + self.replayed + self.gated


class SignatureFilter:
    """Receive-side signing check with separate counts (see module docstring)."""

    def __init__(
        self,
        key: bytes,
        allow_unsigned: Iterable[str] = ("HEARTBEAT",),
        new_stream_window_s: float = 60.0,
    ) -> None:
        if len(key) != 32:
            raise ConfigError("signing key", "<hidden>", "must be 32 bytes")
        self._key = key
        self.allow_unsigned = frozenset(allow_unsigned)
        self.new_stream_window = int(new_stream_window_s * 100_000)
        self.counts = SigningCounts()
        self.streams: dict[tuple[int, int, int], int] = {}  # (link, sys, comp) -> timestamp
        self.timestamp = signing_timestamp()  # our notion of now, raised by accepted frames

    def __repr__(self) -> str:
        return f"SignatureFilter(counts={self.counts})"

    def accept(self, msg: Any, gate: Callable[[Any], bool] | None = None) -> bool:
        """Verify ``msg``'s signature, then (``gate``, if given) the caller's own check, then
        the timestamp; only a frame that passes all three moves the stream's replay window.
        A verified frame the gate refuses is counted in ``counts.gated`` and changes nothing
        (so a validly signed frame of another flight cannot lock out this flight's sender)."""
        buf = bytes(msg.get_msgbuf())
        if not (len(buf) > 10 + _SIG_LEN and buf[0] == 0xFD and buf[2] & _IFLAG_SIGNED):
            if msg.get_type() in self.allow_unsigned:
                self.counts.unsigned_allowed += 1
                return True
            self.counts.unsigned += 1
            return False
        sig = hashlib.sha256(self._key + buf[:-6]).digest()[:6]
        if not hmac.compare_digest(sig, buf[-6:]):
            self.counts.bad_signature += 1
            return False
        if gate is not None and not gate(msg):
            self.counts.gated += 1
            return False
        link_id = buf[-13]
        lo, hi = struct.unpack("<IH", buf[-12:-6])
        ts = lo | (hi << 32)
        key = (link_id, msg.get_srcSystem(), msg.get_srcComponent())
        last = self.streams.get(key)
        if last is not None:
            if ts <= last:
                self.counts.replayed += 1
                return False
        elif ts + self.new_stream_window < self.timestamp:
            self.counts.replayed += 1  # a new stream more than a minute in the past
            return False
        self.streams[key] = ts
        self.timestamp = max(self.timestamp, ts)
        self.counts.accepted += 1
        return True
