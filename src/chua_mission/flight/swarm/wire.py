"""The swarm network's messages on the wire: signed, flight-bound, sans-IO.

docs/architecture.md, 'The rate is a MAVLink message on the wire'.

Three messages of our dialect travel on the swarm network:

- ``CHUA_RATE`` (leader 1 -> leaders): the rate, :mod:`chua_mission.flight.swarm.ratelink`;
- ``CHUA_STATE`` (every agent -> its neighbours and the ground station, distributed flights):
  the agent's position and velocity in the mission plane with their time of validity;
- ``CHUA_CONTROL`` (ground station -> agents): START (binds the agents to the flight), HOLD,
  STOP.

All are MAVLink 2 frames signed with the mission key and carry the flight's random
``flight_id``. :class:`SwarmFilter` is the one receiving side for all three: bytes in,
accepted records out, every rejection counted by cause. Framing is
:class:`~chua_mission.mavlink.framer.Framer`'s and the signature/replay check
:class:`~chua_mission.mavlink.signing.SignatureFilter`'s, which runs the filter's *gate*
after the signature verifies and before any replay state moves, so a refused frame changes no
state and cannot lock out a genuine stream. A signed HEARTBEAT (an agent announcing itself
before the flight exists) and a signed TIMESYNC (:mod:`chua_mission.flight.swarm.timesync`: an
agent measuring its clock against the ground station's) pass the sender check and the
signature's replay check only. The gate, per message:

- ``not_kept``: from a participant of the swarm (``known`` system ids) but not what this
  receiver's Table-info row keeps (a leader keeps only its leader neighbours' states);
  router and multicast networks deliver everything to everyone. Not a rejection: a
  one-frame datagram is dropped on its header, unverified (it could change nothing);
- ``other``: a message id this receiver does not take, from an unknown system;
- ``wrong_sender``: validly signed but not from a system id this receiver keeps for that
  message, nor a participant's;
- ``wrong_flight``: another flight's id (replayed from an earlier flight, any key);
- ``replayed``: ``seq`` not newer than the last accepted one of that (message, sender);
- ``seq_jump``: ``seq`` further ahead than the sender can have advanced in the elapsed time
  (``max_rate_hz``).

``flight_id=None`` accepts any flight id (an agent before the START that binds it; it then
calls :meth:`SwarmFilter.bind`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from chua_mission.flight.swarm.timesync import TIMESYNC_ID, ReceivedTimesync
from chua_mission.mavlink import dialect
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.mavlink.dialect import new_codec
from chua_mission.mavlink.fastcodec import FastDecoder, FastEncoder
from chua_mission.mavlink.framer import Framer
from chua_mission.mavlink.signing import SignatureFilter, enable_signing, signing_timestamp

AGENT_COMPONENT_ID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER: an agent on its companion computer
GCS_SYSTEM_ID, GCS_COMPONENT_ID = 245, 190  # the ground station (as on its vehicle links)

STATE_HOLD = dialect.mavlink.CHUA_STATE_FLAGS_HOLD
STATE_RATE_STALE = dialect.mavlink.CHUA_STATE_FLAGS_RATE_STALE
STATE_NEIGHBOUR_LOST = dialect.mavlink.CHUA_STATE_FLAGS_NEIGHBOUR_LOST
START = dialect.mavlink.CHUA_CONTROL_START
HOLD = dialect.mavlink.CHUA_CONTROL_HOLD
STOP = dialect.mavlink.CHUA_CONTROL_STOP
CONTROL_NAMES = {START: "start", HOLD: "hold", STOP: "stop"}
HEARTBEAT_ID = dialect.mavlink.MAVLINK_MSG_ID_HEARTBEAT
SWARM_MESSAGES = ("CHUA_STATE", "CHUA_CONTROL", "CHUA_RATE", "HEARTBEAT", "TIMESYNC")
UNBOUND = frozenset((HEARTBEAT_ID, TIMESYNC_ID))  # no flight id or seq: signing's replay check


@dataclass(frozen=True, slots=True)
class ReceivedState:
    """One verified CHUA_STATE: an agent's state at its time of validity."""

    agent: str  # agent id of the sender
    seq: int
    t: float  # s, time of validity (mission time)
    pos: np.ndarray  # (2,) m, mission plane
    z: float  # m, up
    vel: np.ndarray  # (2,) m/s
    cmd: np.ndarray  # (2,) the command applied in the previous period (NaN before the first)
    sdot: float  # leaders: rate applied in the previous period; NaN for followers
    flags: int
    received_at: float  # s, receiver's clock

    @property
    def hold(self) -> bool:
        return bool(self.flags & STATE_HOLD)


@dataclass(frozen=True, slots=True)
class ReceivedHeartbeat:
    """A verified (signed) HEARTBEAT of a participant: it is on the swarm network."""

    agent: str
    received_at: float


@dataclass(frozen=True, slots=True)
class ReceivedControl:
    """One verified CHUA_CONTROL order of the ground station."""

    command: int  # START | HOLD | STOP
    flight_id: int
    start_usec: int  # real time: transit start on the shared clock (Unix us)
    t0_ms: int  # lockstep: the vehicles' time_boot_ms at the start
    seq: int
    received_at: float
    u: np.ndarray  # START: the route's unit direction (from the read-back)

    @property
    def name(self) -> str:
        return CONTROL_NAMES.get(self.command, str(self.command))


class SignedSender:
    """Packs and signs our dialect's swarm messages as one endpoint (system, component)."""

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
        enc = FastEncoder(self.codec)  # signed frames byte for byte pymavlink's, ~5x faster
        self._pack_msg = enc.pack
        self._state = enc.packer(mav.MAVLink_chua_state_message)
        self._rate = enc.packer(mav.MAVLink_chua_rate_message)

    def _stamp(self) -> None:
        # the signing timestamp must increase and track wall time (receivers accept new
        # streams at most a minute old)
        s = self.codec.signing
        s.timestamp = max(s.timestamp, signing_timestamp())
        self.sent += 1

    def _pack(self, msg: Any) -> bytes:
        self._stamp()
        return self._pack_msg(msg)

    def pack_state(self, t: float, seq: int, pos, z: float, vel, cmd=(math.nan, math.nan),
                   sdot: float = math.nan, flags: int = 0) -> bytes:
        """CHUA_STATE at time of validity ``t`` (s, mission time; a sample taken just before
        the start is stamped 0); pos, vel: (2,)."""
        self._stamp()
        return self._state(
            max(0, int(round(t * 1e6))), self.flight_id, float(pos[0]), float(pos[1]), float(z),
            float(vel[0]), float(vel[1]), float(cmd[0]), float(cmd[1]), float(sdot),
            seq & 0xFFFFFFFF, flags)

    def pack_heartbeat(self) -> bytes:
        """A signed HEARTBEAT (companion computer) announcing this endpoint on the network."""
        return self._pack(self.codec.heartbeat_encode(
            dialect.mavlink.MAV_TYPE_ONBOARD_CONTROLLER, dialect.mavlink.MAV_AUTOPILOT_INVALID,
            0, 0, dialect.mavlink.MAV_STATE_ACTIVE))

    def pack_timesync(self, tc1: int, ts1: int) -> bytes:
        """A signed TIMESYNC (ns; :mod:`chua_mission.flight.swarm.timesync`)."""
        return self._pack(self.codec.timesync_encode(int(tc1), int(ts1)))

    def pack_control(self, command: int, seq: int, start_usec: int = 0, t0_ms: int = 0,
                     u=(0.0, 0.0)) -> bytes:
        return self._pack(self.codec.chua_control_encode(
            self.flight_id, int(start_usec), float(u[0]), float(u[1]),
            int(t0_ms) & 0xFFFFFFFF, seq & 0xFFFFFFFF, int(command)))


@dataclass
class FilterCounters:
    accepted: int = 0
    malformed: int = 0
    unsigned: int = 0
    bad_signature: int = 0
    replayed: int = 0
    wrong_sender: int = 0
    wrong_flight: int = 0
    seq_jump: int = 0
    other: int = 0
    not_kept: int = 0  # validly signed, from a participant, but not in this receiver's row

    @property
    def rejected(self) -> int:
        return (self.malformed + self.unsigned + self.bad_signature + self.replayed
                + self.wrong_sender + self.wrong_flight + self.seq_jump)

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class SwarmFilter:
    """Verifies signed swarm messages of one flight (sans-IO). See the module docstring.

    ``accept``: message id -> {sender system id: name} this receiver keeps (the name is the
    agent id the record carries). ``clock``: the receiver's clock (s), for receive stamps and
    the seq-jump bound. The first frame of each stream is measured from seq 0 at the filter's
    creation.
    """

    SEQ_SLACK_S = 1.0  # s of clock jitter/outage granted on top of the elapsed time
    SEQ_SLACK = 16  # frames

    def __init__(self, key: bytes, accept: Mapping[int, Mapping[int, str]],
                 clock: Callable[[], float], *, flight_id: int | None = 0,
                 max_rate_hz: float = 1000.0, known: Collection[int] = ()):
        if len(key) != 32:
            raise ValueError("signing key must be 32 bytes")
        if not (max_rate_hz > 0 and math.isfinite(max_rate_hz)):
            raise ValueError(f"max_rate_hz = {max_rate_hz!r}: must be a positive number")
        self.accept = {int(k): dict(v) for k, v in accept.items()}
        self.known = frozenset(known)
        self.flight_id = flight_id
        self.max_rate_hz = float(max_rate_hz)
        self._clock = clock
        self._framer = Framer(new_codec(255, 190))  # decoder only: no key in the codec
        # a datagram of one signed frame of ours (every participant sends those) skips the
        # framer; its signature is verified below like any other's
        self._fast = FastDecoder(mav, SWARM_MESSAGES, signed=True).decode
        self._signature = SignatureFilter(key, allow_unsigned=())
        t0 = clock()
        self._last: dict[tuple[int, int], tuple[int, float]] = {
            (mid, sid): (-1, t0) for mid, senders in self.accept.items() for sid in senders}
        self._why = ""
        self.counters = FilterCounters()

    def bind(self, flight_id: int) -> None:
        """Accept only ``flight_id`` from now on (an agent, on the START that names it)."""
        self.flight_id = flight_id

    def feed(self, data: bytes) -> list[Any]:
        """All frames in one datagram -> accepted records (rejections are counted)."""
        if self._not_kept(data):
            return []
        one = self._fast(data)
        if one is not None:
            msgs = [one]
        else:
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
            rec = self._frame(msg)
            if rec is not None:
                out.append(rec)
        return out

    def _not_kept(self, data: bytes) -> bool:
        """A datagram of exactly one MAVLink 2 frame from a participant, of a message this
        receiver's row does not keep: dropped on its header, before any decoding or signature
        check (through a router every agent gets every participant's frames; decoding and
        verifying them all cost a third of an agent's CPU). Counted ``not_kept``."""
        if len(data) < 10 or data[0] != 0xFD:
            return False
        if len(data) != 12 + data[1] + (13 if data[2] & 1 else 0):
            return False  # several frames, or garbage: the full path
        sid = data[5]
        senders = self.accept.get(data[7] | data[8] << 8 | data[9] << 16)
        if (senders is None or sid not in senders) and sid in self.known:
            self.counters.not_kept += 1
            return True
        return False

    def _gate(self, msg) -> bool:
        """The swarm's own checks of a frame whose signature verified; pure (no state)."""
        mid = msg.get_msgId()
        senders = self.accept.get(mid)
        key = (mid, msg.get_srcSystem())
        if senders is None or key[1] not in senders:
            # a participant's message this receiver does not keep (router and multicast
            # networks deliver everything to everyone), else an outsider's or unknown one
            self._why = "not_kept" if key[1] in self.known else (
                "other" if senders is None else "wrong_sender")
        elif mid in UNBOUND:  # no flight id or seq: the signature's replay check only
            return True
        elif self.flight_id is not None and msg.flight_id != self.flight_id:
            self._why = "wrong_flight"
        elif msg.seq <= self._last[key][0]:
            self._why = "replayed"
        elif msg.seq - self._last[key][0] > self._allowed_jump(self._last[key][1]):
            self._why = "seq_jump"
        else:
            return True
        return False

    def _allowed_jump(self, last_at: float) -> float:
        elapsed = max(0.0, self._clock() - last_at)
        return self.max_rate_hz * (elapsed + self.SEQ_SLACK_S) + self.SEQ_SLACK

    def _frame(self, msg) -> Any:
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
        mid, sid = msg.get_msgId(), msg.get_srcSystem()
        if mid not in UNBOUND:
            self._last[(mid, sid)] = (msg.seq, now)
        c.accepted += 1
        return self.decode(msg, self.accept[mid][sid], now)

    def decode(self, msg, name: str, now: float) -> Any:
        """The record of one accepted frame."""
        mid = msg.get_msgId()
        if mid == dialect.CHUA_STATE_ID:  # t: the exact quotient (us are integers)
            return ReceivedState(name, int(msg.seq), msg.time_usec / 1e6,
                                 np.array([msg.x, msg.y]), float(msg.z),
                                 np.array([msg.vx, msg.vy]), np.array([msg.cmd_x, msg.cmd_y]),
                                 float(msg.sdot), int(msg.flags), now)
        if mid == HEARTBEAT_ID:
            return ReceivedHeartbeat(name, now)
        if mid == TIMESYNC_ID:
            return ReceivedTimesync(name, int(msg.tc1), int(msg.ts1))
        if mid == dialect.CHUA_CONTROL_ID:
            return ReceivedControl(int(msg.command), int(msg.flight_id), int(msg.start_usec),
                                   int(msg.t0_ms), int(msg.seq), now,
                                   np.array([msg.u_x, msg.u_y]))
        from chua_mission.flight.control.records import ReceivedRate

        return ReceivedRate(float(msg.sdot), int(msg.seq), msg.time_usec * 1e-6, now,
                            bool(msg.flags & dialect.CHUA_RATE_FLAGS_ARRIVED),
                            bool(msg.flags & dialect.CHUA_RATE_FLAGS_HOLD))
