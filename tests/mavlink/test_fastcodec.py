"""The hot-path codec is byte for byte pymavlink's, advances seq, and refuses what it does not
handle (that goes to pymavlink / the Framer)."""

from __future__ import annotations

import random

from pymavlink.generator.mavcrc import x25crc

from chua_mission.mavlink import fastcodec
from chua_mission.mavlink.dialect import mavlink, new_codec, pack_message
from chua_mission.mavlink.fastcodec import FastDecoder, FastEncoder
from chua_mission.mavlink.signing import enable_signing

VEL_ONLY = 0b0000_1100_0111  # ignore position and acceleration
SP = mavlink.MAVLink_set_position_target_local_ned_message


def test_crc_matches_pymavlink_x25_on_both_implementations():
    rng = random.Random(1)
    for n in (0, 1, 7, 64, 255):
        data = bytes(rng.randrange(256) for _ in range(n))
        assert fastcodec.crc16(data, 0xFFFF) == x25crc(data).crc
        assert fastcodec._crc16_hqx(data) == x25crc(data).crc  # the fallback without fastcrc


def test_encoder_frames_equal_pymavlink_and_advance_seq():
    msgs = [mavlink.MAVLink_local_position_ned_message(1234, 1.5, -2.25, -3.0, 0.1, 0.2, 0.0),
            mavlink.MAVLink_global_position_int_message(1, 473977420, 85455940, 488000, 0, 5,
                                                        -6, 0, 9000),
            mavlink.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3),
            mavlink.MAVLink_command_ack_message(400, 0, 100, 0, 255, 190),
            mavlink.MAVLink_statustext_message(4, b"hello", 0, 0)]  # arrays: pymavlink path
    a = new_codec(3, 1)
    enc = FastEncoder(a)
    for seq, m in enumerate(msgs):
        ref = new_codec(3, 1)
        ref.seq = seq
        assert enc.pack(m) == m.pack(ref)
    assert a.seq == len(msgs) and a.total_packets_sent == len(msgs)
    back = new_codec(255, 0).parse_buffer(enc.pack(msgs[0]))[0]
    assert (back.x, back.y, back.get_seq()) == (1.5, -2.25, len(msgs))


def test_packer_is_identical_to_pymavlink_and_wraps_seq():
    rng = random.Random(2)
    a, b = new_codec(245, 190), new_codec(245, 190)
    pack = FastEncoder(b).packer(SP)
    for k in range(300):
        vals = [rng.uniform(-50, 50) if rng.random() < 0.8 else 0.0 for _ in range(9)]
        mask = rng.choice([3527, 3135, 3079, 3576, 0])
        ms, tgt = rng.randrange(2**32), rng.randrange(256)
        ref = pack_message(a, SP(ms, tgt, 1, 1, mask, *vals, 0.0, 0.0))
        assert pack(ms, tgt, 1, 1, mask, *vals, 0.0, 0.0) == ref, k
    assert a.seq == b.seq == 300 % 256


def test_signing_codec_goes_through_pymavlink_and_still_advances_seq():
    key = bytes(range(32))
    a, b = new_codec(1, 1), new_codec(1, 1)
    enable_signing(a, key, unix_time=1.7e9)
    enable_signing(b, key, unix_time=1.7e9)
    enc = FastEncoder(b)
    m = mavlink.MAVLink_local_position_ned_message(5, 1.0, 2.0, 3.0, 0, 0, 0)
    assert enc.pack(m) == pack_message(a, m)
    assert enc.packer(SP)(1, 1, 1, 1, VEL_ONLY, 0, 0, 0, 1, 2, 3, 0, 0, 0, 0, 0) == \
        pack_message(a, SP(1, 1, 1, 1, VEL_ONLY, 0, 0, 0, 1, 2, 3, 0, 0, 0, 0, 0))
    assert a.seq == b.seq == 2


def test_decoder_matches_pymavlink_and_leaves_the_rest_to_the_framer():
    c = new_codec(255, 190)
    dec = FastDecoder(mavlink)
    for i in range(3):
        m = SP(1234 + i, 1, 1, 1, VEL_ONLY, 0.5, 0, 0, 1.0 + i, 0.5, 0, 0, 0, 0, 0.25, 0)
        buf = pack_message(c, m)
        fast, ref = dec.decode(buf), new_codec(1, 1).decode(bytearray(buf))
        assert fast.to_dict() == ref.to_dict() and fast.get_msgbuf() == ref.get_msgbuf()
        assert (fast.get_srcSystem(), fast.get_srcComponent(), fast.get_seq()) == (255, 190, i)
    bad = bytearray(buf)
    bad[15] ^= 1
    assert dec.decode(bytes(bad)) is None  # CRC: the framer will count it
    assert dec.decode(buf + buf) is None  # two frames: the framer's job
    assert dec.decode(b"\xfd") is None
    hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(c)
    assert dec.decode(hb) is None


def test_fields_of_local_position_match_pymavlink():
    tx, rx = new_codec(7, 1), new_codec(255, 0)
    dec = FastDecoder(mavlink, ("LOCAL_POSITION_NED",))
    rng = random.Random(3)
    for _ in range(200):
        v = [rng.uniform(-100, 100) if rng.random() < 0.8 else 0.0 for _ in range(6)]
        buf = pack_message(tx, mavlink.MAVLink_local_position_ned_message(
            rng.randrange(2**32), *v))
        (ref,) = rx.parse_buffer(buf)
        msgid, src, comp, values = dec.fields(buf)
        assert (msgid, src, comp) == (32, 7, 1)
        assert values == [getattr(ref, f) for f in ref.fieldnames]
        bad = bytearray(buf)
        bad[12] ^= 0x40
        assert dec.fields(bytes(bad)) is None  # CRC
    signed = new_codec(7, 1)
    enable_signing(signed, bytes(32), unix_time=1.7e9)
    assert dec.fields(pack_message(signed, ref)) is None  # signed: the slow path


def test_signed_frames_equal_pymavlinks_byte_for_byte():
    key = bytes(range(32))
    fast_codec, ref = new_codec(2, 191), new_codec(2, 191)
    for c in (fast_codec, ref):
        enable_signing(c, key, 3)
        c.signing.timestamp = 123_456_789
    enc = FastEncoder(fast_codec)
    state = enc.packer(mavlink.MAVLink_chua_state_message)
    msgs = [mavlink.MAVLink_chua_state_message(20000, 77, -17.5412, 4.4742, 5.0, 1.5, -0.25,
                                               0.75, 0.5, 2.25, 1, 1),
            mavlink.MAVLink_chua_rate_message(20000, 1, 2.5514, 0, 77),
            mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3),
            SP(20, 1, 1, 1, VEL_ONLY, 0, 0, 0, 1.0, -2.0, 0.5, 0, 0, 0, 0, 0)]
    for m in msgs:
        assert enc.pack(m) == pack_message(ref, m)
    fields = (40000, 77, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 2, 0)
    assert state(*fields) == pack_message(ref, mavlink.MAVLink_chua_state_message(*fields))
    assert fast_codec.signing.timestamp == ref.signing.timestamp == 123_456_789 + 5
    # and a receiver that checks signatures takes them
    from chua_mission.mavlink.signing import SignatureFilter, signing_timestamp

    rx = new_codec(9, 9)
    flt = SignatureFilter(key, allow_unsigned=())
    fast_codec.signing.timestamp = max(fast_codec.signing.timestamp, signing_timestamp())
    (m,) = rx.parse_buffer(state(*fields))
    assert flt.accept(m)


def test_signed_swarm_frames_decode_as_pymavlink_parses_them_without_a_key():
    """The swarm filter's fast path: a signed frame decodes to pymavlink's own message (fields,
    buffer with the signature, header), nothing is verified; a flipped payload bit fails the
    CRC and an unsigned decoder refuses signed frames (both left to the Framer)."""
    key = bytes(range(32))
    tx = new_codec(2, 191)
    enable_signing(tx, key, 3, unix_time=1.7e9)
    dec = FastDecoder(mavlink, ("CHUA_STATE", "HEARTBEAT"), signed=True)
    rng = random.Random(4)
    for k in range(100):
        m = mavlink.MAVLink_chua_state_message(rng.randrange(2**63), rng.randrange(2**63), *(
            rng.uniform(-50, 50) if rng.random() < 0.8 else 0.0 for _ in range(8)),
            rng.randrange(2**32), rng.randrange(256))
        buf = pack_message(tx, m)
        (ref,) = new_codec(255, 190).parse_buffer(buf)
        fast = dec.decode(buf)
        assert fast.to_dict() == ref.to_dict() and fast.get_msgbuf() == ref.get_msgbuf()
        assert fast._signed is ref._signed is False and fast._payload == ref._payload
        h, r = fast.get_header(), ref.get_header()
        assert (h.incompat_flags, h.seq, h.srcSystem, h.srcComponent, h.mlen) == (
            r.incompat_flags, r.seq, r.srcSystem, r.srcComponent, r.mlen) == (1, k, 2, 191,
                                                                           r.mlen)
        assert fast.get_crc() == ref.get_crc()
    bad = bytearray(buf)
    bad[12] ^= 0x01
    assert dec.decode(bytes(bad)) is None  # CRC
    assert dec.decode(buf[:-1]) is None  # the signature cut short
    assert FastDecoder(mavlink, ("CHUA_STATE",)).decode(buf) is None  # unsigned decoder
    hb = pack_message(tx, mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 4, 3))
    assert dec.decode(hb).get_type() == "HEARTBEAT"


def test_frame_check_names_what_pymavlinks_decode_accepts_and_nothing_else():
    from chua_mission.mavlink.fastcodec import FrameCheck

    chk = FrameCheck(mavlink).msgid
    codec = new_codec(7, 1)
    att = pack_message(codec, codec.attitude_encode(1234, 0.1, -0.2, 1.5, 0.01, 0.0, -0.03))
    hb = pack_message(codec, codec.heartbeat_encode(2, 12, 129, 6 << 16, 4, 3))
    for frame in (att, hb):
        assert chk(frame) == new_codec(255, 0).decode(bytearray(frame)).get_msgId()
    bad = bytearray(att)
    bad[12] ^= 0x40  # a payload bit: the CRC no longer matches
    unknown = bytearray(att)
    unknown[7] = 0xF0  # a message id outside the dialect
    signed = new_codec(7, 1)
    enable_signing(signed, bytes(range(32)))
    for data in (bytes(bad), bytes(unknown), att + hb, att[:-1], b"",
                 pack_message(signed, signed.attitude_encode(1, 0, 0, 0, 0, 0, 0))):
        assert chk(data) is None


def test_trailing_zero_bytes_are_truncated_as_pymavlink_does_down_to_one():
    """MAVLink 2 drops a payload's trailing zero bytes and keeps at least one: an all-zero
    payload, one ending in zeros, one ending in a non-zero byte, as pymavlink frames them."""
    msgs = [mavlink.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 0),
            mavlink.MAVLink_local_position_ned_message(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            mavlink.MAVLink_local_position_ned_message(7, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0),
            mavlink.MAVLink_local_position_ned_message(7, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0)]
    enc = FastEncoder(new_codec(3, 1))
    for seq, m in enumerate(msgs):
        ref = new_codec(3, 1)
        ref.seq = seq
        assert enc.pack(m) == m.pack(ref), m
    assert [len(enc.pack(m)) for m in msgs[1:]] == [13, 20, 40]
