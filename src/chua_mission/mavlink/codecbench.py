"""Codec floor and wire sizes: raw pymavlink encode/decode cost and MAVLink 2 frame sizes.

Used by ``benchmarks/bench_codec.py`` (prints the figures), by the emulator benchmark (the
codec is the floor its lockstep speed is compared with: call :func:`codec_cost` in the same
run) and by the feasibility check's link budget (:func:`wire_size`).

Encode = ``msg.pack(codec)`` of a ready message object (struct pack, CRC, and SHA-256
signature when signed) plus building the message object (``build_pack_us``). Decode =
``codec.decode`` of one frame (header, CRC, struct unpack), as the link's Framer calls it; for
signed frames, plus the SignatureFilter check (``decode_us`` includes it). Timed in this
process's CPU time (``time.process_time``), not on the wall clock: on a loaded machine the wall
time of a loop grows with what else runs, its CPU time does not, and the figures it is
compared with (a process's CPU per simulated second) are CPU times too.

Public API::

    BENCH_MESSAGES = ("HEARTBEAT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT",
                      "SET_POSITION_TARGET_LOCAL_NED", "CHUA_RATE")
    sample_message(name) -> message with realistic non-zero fields
    wire_size(msg_name, signed=False) -> int     # bytes of a full-length MAVLink 2 frame
                                                 # (10 header + payload + 2 CRC [+ 13 signature])
    payload_length(msg_name) -> int              # full payload incl. extensions, bytes
    CodecCost(name, signed, pack_us, build_pack_us, decode_us, wire_bytes)   # frozen
    codec_cost(names=BENCH_MESSAGES, *, signed=False, n=20000, repeat=3) -> list[CodecCost]
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from chua_mission.mavlink import offboard
from chua_mission.mavlink.dialect import mavlink, new_codec
from chua_mission.mavlink.signing import SignatureFilter, enable_signing

BENCH_MESSAGES = (
    "HEARTBEAT",
    "LOCAL_POSITION_NED",
    "GLOBAL_POSITION_INT",
    "SET_POSITION_TARGET_LOCAL_NED",
    "CHUA_RATE",
)
_KEY = bytes(range(32))


def _class(name: str) -> Any:
    try:
        return getattr(mavlink, f"MAVLink_{name.lower()}_message")
    except AttributeError:
        raise ValueError(f"msg_name = {name!r}: not a message of the chua dialect") from None


def _builders() -> dict[str, Callable[[], Any]]:
    m = mavlink
    return {
        "HEARTBEAT": lambda: m.MAVLink_heartbeat_message(
            m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, 157, offboard.PX4_OFFBOARD,
            m.MAV_STATE_ACTIVE, 3,
        ),
        "LOCAL_POSITION_NED": lambda: m.MAVLink_local_position_ned_message(
            123456, 12.345, -67.891, -10.02, 1.23, -0.45, 0.01
        ),
        "GLOBAL_POSITION_INT": lambda: m.MAVLink_global_position_int_message(
            123456, 473977420, 85455940, 498000, 10020, 123, -45, 1, 9000
        ),
        "SET_POSITION_TARGET_LOCAL_NED": lambda: m.MAVLink_set_position_target_local_ned_message(
            123456, 1, 1, m.MAV_FRAME_LOCAL_NED, offboard.MASK_VEL_ACC, 0.0, 0.0, 0.0,
            1.5, -0.7, 0.01, 0.2, -0.1, 0.05, 0.0, 0.0,
        ),
        "CHUA_RATE": lambda: m.MAVLink_chua_rate_message(123456789, 4242, 3.21, 1),
    }  # fmt: skip


def sample_message(name: str) -> Any:
    """A message of type ``name`` with realistic, mostly non-zero fields."""
    b = _builders().get(name.upper())
    if b is None:
        _class(name)
        raise ValueError(f"msg_name = {name!r}: no sample for it; one of {BENCH_MESSAGES}")
    return b()


def payload_length(msg_name: str) -> int:
    """Full payload length in bytes (all fields including MAVLink 2 extensions)."""
    return int(_class(msg_name.upper()).unpacker.size)


def wire_size(msg_name: str, signed: bool = False) -> int:
    """Bytes on the wire of one full-length MAVLink 2 frame of ``msg_name``.

    10 header + payload + 2 CRC, + 13 with signing. MAVLink 2 truncates trailing zero bytes of
    the payload, so a real frame can be shorter; this is the upper bound a link budget needs.
    """
    return 10 + payload_length(msg_name) + 2 + (13 if signed else 0)


@dataclass(frozen=True)
class CodecCost:
    """Per-message cost, microseconds of CPU (best of ``repeat`` runs of ``n``)."""

    name: str
    signed: bool
    pack_us: float  # msg.pack(codec)
    build_pack_us: float  # build the message object + pack
    decode_us: float  # codec.decode of one frame (+ signature check when signed)
    wire_bytes: int  # bytes of the sample frame as packed (after zero truncation)


def _best(fn: Callable[[], None], n: int, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return best / n * 1e6


def codec_cost(
    names: Iterable[str] = BENCH_MESSAGES, *, signed: bool = False, n: int = 20000, repeat: int = 3
) -> list[CodecCost]:
    """Measure raw pymavlink encode/decode cost per message type (see module docstring)."""
    out = []
    builders = _builders()
    for name in names:
        build = builders[name.upper()]
        tx = new_codec(1, 1)
        if signed:
            enable_signing(tx, _KEY)
        msg = build()
        frame = msg.pack(tx)
        rx = new_codec(255, 190)
        flt = SignatureFilter(_KEY) if signed else None

        def pack_loop(msg: Any = msg, tx: Any = tx) -> None:
            for _ in range(n):
                msg.pack(tx)

        def build_loop(build: Callable[[], Any] = build, tx: Any = tx) -> None:
            for _ in range(n):
                build().pack(tx)

        if flt is None:

            def decode_loop(rx: Any = rx, frame: bytes = frame) -> None:
                decode = rx.decode
                for _ in range(n):
                    decode(bytearray(frame))

        else:
            # fresh signed frames so the replay window accepts every one
            frames = [msg.pack(tx) for _ in range(n * repeat)]
            it = iter(frames)

            def decode_loop(rx: Any = rx, flt: SignatureFilter = flt, it: Any = it) -> None:
                decode = rx.decode
                for _ in range(n):
                    if not flt.accept(decode(bytearray(next(it)))):
                        raise AssertionError("signature filter rejected a fresh frame")

        out.append(
            CodecCost(
                name=name.upper(),
                signed=signed,
                pack_us=_best(pack_loop, n, repeat),
                build_pack_us=_best(build_loop, n, repeat),
                decode_us=_best(decode_loop, n, repeat),
                wire_bytes=len(frame),
            )
        )
    return out
