"""wire_size (link budget) and the codec-cost helper the emulator benchmark calls."""

from __future__ import annotations

import pytest

from chua_mission.mavlink.codecbench import (
    BENCH_MESSAGES,
    codec_cost,
    payload_length,
    sample_message,
    wire_size,
)
from chua_mission.mavlink.dialect import new_codec
from chua_mission.mavlink.signing import enable_signing


def test_wire_sizes_match_packed_full_frames() -> None:
    # payload lengths from the MAVLink spec (common.xml), CHUA_RATE from chua.xml
    assert payload_length("HEARTBEAT") == 9
    assert payload_length("LOCAL_POSITION_NED") == 28
    assert payload_length("GLOBAL_POSITION_INT") == 28
    assert payload_length("SET_POSITION_TARGET_LOCAL_NED") == 53
    assert payload_length("CHUA_RATE") == 25  # 17 + the 8-byte flight_id extension
    assert wire_size("CHUA_RATE") == 37 and wire_size("CHUA_RATE", signed=True) == 50
    for name in BENCH_MESSAGES:
        for signed in (False, True):
            c = new_codec(1, 1)
            if signed:
                enable_signing(c, bytes(32))
            n = len(sample_message(name).pack(c))
            assert n <= wire_size(name, signed)
            assert n >= wire_size(name, signed) - payload_length(name)
    with pytest.raises(ValueError, match="msg_name"):
        wire_size("NOT_A_MESSAGE")


def test_codec_cost_reports_positive_times() -> None:
    for signed in (False, True):
        (c,) = codec_cost(["CHUA_RATE"], signed=signed, n=50, repeat=1)
        assert c.pack_us > 0 and c.decode_us > 0 and c.build_pack_us > 0
        assert c.wire_bytes == 29 + (13 if signed else 0)
