"""MAVLink 2 signing: signed accepted; unsigned, forged and replayed rejected and counted."""

from __future__ import annotations

import pytest

from chua_mission.errors import ConfigError
from chua_mission.mavlink import signing as sg
from chua_mission.mavlink.dialect import new_codec

KEY = bytes(range(32))
OTHER = bytes(reversed(range(32)))


def signed_codec(key=KEY, sysid=1, link_id=0):
    c = new_codec(sysid, 1)
    sg.enable_signing(c, key, link_id)
    return c


def decode(buf):
    return new_codec(200, 1).parse_buffer(buf)[0]


def rate(codec, seq=1):
    return codec.chua_rate_encode(1000 * seq, seq, 1.5, 0).pack(codec)


def test_signed_accepted_and_signature_present() -> None:
    tx = signed_codec()
    f = sg.SignatureFilter(KEY)
    buf = rate(tx)
    assert len(buf) == len(rate(new_codec(1, 1))) + 13
    msg = decode(buf)
    assert sg.is_signed(msg) and f.accept(msg)
    assert f.accept(decode(rate(tx, 2)))
    assert f.counts.accepted == 2 and f.counts.rejected == 0


def test_unsigned_rejected_but_heartbeat_allowed() -> None:
    plain = new_codec(1, 1)
    f = sg.SignatureFilter(KEY)
    assert not f.accept(decode(rate(plain)))
    assert f.accept(decode(plain.heartbeat_encode(2, 12, 0, 0, 0).pack(plain)))
    assert (f.counts.unsigned, f.counts.unsigned_allowed) == (1, 1)
    strict = sg.SignatureFilter(KEY, allow_unsigned=())
    assert not strict.accept(decode(plain.heartbeat_encode(2, 12, 0, 0, 0).pack(plain)))


def test_forged_rejected_and_does_not_lock_out_genuine_stream() -> None:
    genuine = signed_codec()
    forger = signed_codec(OTHER)
    forger.signing.timestamp = genuine.signing.timestamp + 10**9  # far future
    f = sg.SignatureFilter(KEY)
    assert not f.accept(decode(rate(forger)))
    assert f.counts.bad_signature == 1
    assert f.accept(decode(rate(genuine)))  # pymavlink's own check would reject this one


def test_altered_payload_rejected() -> None:
    buf = bytearray(rate(signed_codec()))
    buf[14] ^= 0x01  # inside the payload; fix nothing else -> CRC fails, so re-CRC it
    from chua_mission.mavlink.dialect import mavlink

    crc = mavlink.x25crc(bytes(buf[1 : 10 + buf[1]]))
    crc.accumulate(bytes([mavlink.MAVLink_chua_rate_message.crc_extra]))
    buf[10 + buf[1]] = crc.crc & 0xFF
    buf[11 + buf[1]] = crc.crc >> 8
    f = sg.SignatureFilter(KEY)
    assert not f.accept(decode(bytes(buf))) and f.counts.bad_signature == 1


def test_replayed_same_and_older_timestamp_rejected() -> None:
    tx = signed_codec()
    f = sg.SignatureFilter(KEY)
    first, second = rate(tx, 1), rate(tx, 2)
    assert f.accept(decode(first)) and f.accept(decode(second))
    assert not f.accept(decode(second))  # same timestamp
    assert not f.accept(decode(first))  # older
    assert f.counts.replayed == 2 and f.counts.accepted == 2
    # another link id is another stream
    tx2 = signed_codec(link_id=7)
    assert f.accept(decode(rate(tx2)))


def test_new_stream_more_than_a_minute_old_rejected() -> None:
    tx = signed_codec()
    tx.signing.timestamp -= 61 * 100_000
    f = sg.SignatureFilter(KEY)
    assert not f.accept(decode(rate(tx))) and f.counts.replayed == 1


def test_keys() -> None:
    assert sg.key_from_hex(KEY.hex()) == KEY
    assert sg.parse_key("hex:" + KEY.hex()) == KEY
    assert len(sg.key_from_passphrase("swarm")) == 32
    assert sg.parse_key("pass:swarm") == sg.key_from_passphrase("swarm")
    with pytest.raises(ConfigError, match="64 hexadecimal"):
        sg.key_from_hex("abcd")
    with pytest.raises(ConfigError, match="64 hexadecimal"):
        sg.key_from_hex("zz" * 32)
    cfg = sg.SigningConfig(KEY)
    assert KEY.hex() not in repr(cfg) and str(list(KEY)) not in repr(cfg)
    with pytest.raises(ConfigError):
        sg.SigningConfig(b"short")


def test_load_key_file(tmp_path) -> None:
    p = tmp_path / "k.hex"
    p.write_text(KEY.hex() + "\n")
    assert sg.load_key(p) == KEY
    assert sg.parse_key(f"file:{p}") == KEY
    with pytest.raises(ConfigError, match="cannot be read"):
        sg.load_key(tmp_path / "missing")


def test_a_gate_refusal_is_counted_and_moves_no_replay_state() -> None:
    """A verified frame the caller's gate refuses (e.g. a rate of another flight) must not
    advance the stream timestamp: otherwise a far-future one would lock out the sender."""
    tx = signed_codec()
    f = sg.SignatureFilter(KEY)
    tx.signing.timestamp += 10**9  # a frame stamped far in the future ...
    future = decode(rate(tx, 1))
    assert not f.accept(future, gate=lambda m: False)  # ... refused by the gate
    assert f.counts.gated == 1 and f.counts.rejected == 1 and f.streams == {}
    tx.signing.timestamp -= 10**9  # the genuine stream, now: earlier than the refused one
    assert f.accept(decode(rate(tx, 2)), gate=lambda m: True)
    assert f.counts.accepted == 1
