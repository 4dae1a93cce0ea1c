"""Vehicle-limit arithmetic: braking distance and time, link budget per link.

Braking (Section IV-E: "real braking takes finite time and distance"): from speed ``v`` at zero
acceleration, the shortest stop with ``|a| <= A`` and ``|da/dt| <= J`` ramps the deceleration
up at J, holds A and ramps it down at J. If ``v >= A^2 / J`` the deceleration reaches A and the
stop takes ``T = v / A + A / J``; otherwise it peaks at ``sqrt(v J)`` and takes
``T = 2 sqrt(v / J)``. The profile is symmetric, so the mean speed is v / 2 and the distance
is ``v T / 2``. A latency ``tau`` adds ``tau`` to the time and ``v tau`` to the distance.

Link budget: MAVLink 2 frames are 10 header bytes + payload + 2 checksum bytes (+ 13 signature
bytes when signed); the payload is the message's full wire length (MAVLink 2 may truncate
trailing zeros, so this is the worst case).

Swarm radio of a distributed flight (``chua-mission agent``, :func:`swarm_radio`): per control
period each agent sends its signed CHUA_STATE, leader 1 also its signed CHUA_RATE (to the other
leaders and the ground station), and every participant a signed HEARTBEAT each second. In a
mesh each message is one datagram per receiver (a state goes to the agents that measure the
sender, :func:`~chua_mission.model.layout.keepers`, plus the ground station) and an agent
receives only what is addressed to it; through a router or on multicast each message leaves
once and every frame reaches every endpoint (the receivers' filters drop what their row does
not allow, after the radio has carried it); a router also sends each frame once per endpoint.
CHUA_CONTROL goes only at START, STOP and HOLD (not budgeted); the companion <-> autopilot link
(setpoints and telemetry) is local to the vehicle, not radio. Real time: in lockstep an agent
also sends to the neighbours that do not measure it (an emulator-only clock).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from chua_mission.model.layout import SwarmLayout, keepers, neighbours

MAVLINK2_OVERHEAD = 12  # bytes: 10 header + 2 CRC
MAVLINK2_SIGNATURE = 13  # bytes: link id (1) + timestamp (6) + signature (6)


def braking(v: float, a_max: float, jerk_max: float | None = None,
            latency_s: float = 0.0) -> tuple[float, float]:
    """(distance m, time s) to stop from ``v`` m/s at the limits (module docstring)."""
    v = abs(float(v))
    if v == 0:
        return 0.0, 0.0
    if not math.isfinite(a_max):
        T = 0.0
    elif jerk_max is None or not math.isfinite(jerk_max):
        T = v / a_max
    elif v >= a_max**2 / jerk_max:
        T = v / a_max + a_max / jerk_max
    else:
        T = 2.0 * math.sqrt(v / jerk_max)
    return v * T / 2.0 + v * latency_s, T + latency_s


@lru_cache(maxsize=1)
def _payload_lengths() -> Mapping[str, int]:
    """Full MAVLink 2 payload length of every common.xml message and of the chua dialect."""
    from pymavlink.dialects.v20 import common
    from pymavlink.generator import mavparse

    out: dict[str, int] = {}
    for name in dir(common):
        cls = getattr(common, name)
        if (isinstance(cls, type) and name.startswith("MAVLink_") and name.endswith("_message")
                and hasattr(cls, "unpacker") and hasattr(cls, "msgname")):
            out[cls.msgname] = cls.unpacker.size
    xml = Path(__file__).resolve().parents[1] / "mavlink" / "dialect" / "chua.xml"
    if xml.exists():  # read the dialect's XML (data), not the mavlink layer (above this one)
        for msg in mavparse.MAVXML(str(xml), mavparse.PROTOCOL_2_0).message:
            out[msg.name] = msg.wire_length
    return out


def default_wire_size(msg_name: str, signed: bool) -> int:
    """Bytes of one MAVLink 2 frame of ``msg_name`` (worst case, full payload)."""
    lengths = _payload_lengths()
    if msg_name not in lengths:
        raise KeyError(f"unknown MAVLink message {msg_name!r}")
    return lengths[msg_name] + MAVLINK2_OVERHEAD + (MAVLINK2_SIGNATURE if signed else 0)


WireSize = Callable[[str, bool], int]


@dataclass(frozen=True)
class Stream:
    """One message stream on a link: ``rate_hz`` frames per second of ``msg`` (signed or not)."""

    msg: str
    rate_hz: float
    signed: bool
    direction: str  # "to vehicle" | "from vehicle"
    purpose: str


def link_bytes_per_s(streams: tuple[Stream, ...], wire_size: WireSize = default_wire_size
                     ) -> float:
    """Sum of rate * frame size over the streams, bytes/s."""
    return float(sum(s.rate_hz * wire_size(s.msg, s.signed) for s in streams))


SWARM_DEPLOYMENTS = ("mesh", "router", "multicast", "broadcast")  # the last two cost alike


@dataclass(frozen=True)
class SwarmRadio:
    """Swarm-radio bytes/s of a distributed flight in one deployment (module docstring).

    tx, rx: agent id -> bytes/s its radio sends and receives; channel: bytes/s of every
    transmission on one shared channel (the ground station's included)."""

    deployment: str
    tx: Mapping[str, float]
    rx: Mapping[str, float]
    channel: float

    def load(self, aid: str) -> float:
        """tx + rx of ``aid``'s radio, bytes/s."""
        return self.tx[aid] + self.rx[aid]

    @property
    def busiest(self) -> str:
        """The agent whose radio carries the most (the first of equals in layout order)."""
        return max(self.tx, key=self.load)


def swarm_radio(layout: SwarmLayout, rate_hz: float, deployment: str = "mesh",
                wire_size: WireSize = default_wire_size) -> SwarmRadio:
    """The swarm radio's bytes/s per agent and in all at control rate ``rate_hz``."""
    if deployment not in SWARM_DEPLOYMENTS:
        raise ValueError(f"deployment {deployment!r}: must be one of {SWARM_DEPLOYMENTS}")
    state = rate_hz * wire_size("CHUA_STATE", True)
    rate = rate_hz * wire_size("CHUA_RATE", True)
    hb = 1.0 * wire_size("HEARTBEAT", True)
    ts = 1.0 * wire_size("TIMESYNC", True)  # 1 Hz: each agent's request, the station's reply
    agents, gl, n_l = layout.agents, layout.generating_leader, len(layout.leaders)
    tx: dict[str, float] = {}
    rx: dict[str, float] = {}
    if deployment == "mesh":
        for a in agents:
            tx[a] = state * (len(keepers(layout, a)) + 1) + hb + ts + \
                (rate * n_l if a == gl else 0.0)
            rx[a] = state * len(neighbours(layout, a)) + hb + ts + \
                (rate if a in layout.leaders and a != gl else 0.0)
        # the ground station's heartbeats and TIMESYNC replies, one datagram to each agent
        channel = sum(tx.values()) + (hb + ts) * len(agents)
        return SwarmRadio(deployment, tx, rx, channel)
    for a in agents:
        tx[a] = state + hb + ts + (rate if a == gl else 0.0)
    # every message once: the ground station's heartbeat too, and its reply to each agent
    sent = sum(tx.values()) + hb + ts * len(agents)
    for a in agents:
        rx[a] = sent - tx[a]
    # a router forwards each frame to every endpoint but its sender (agents and ground station)
    channel = sent * (1 + len(agents)) if deployment == "router" else sent
    return SwarmRadio(deployment, tx, rx, channel)
