"""The radio a flight's links ride on, for the link budget (``check --radio``).

A radio is its air bit rate (every direction and every radio on one channel together: the
radios named here are half duplex, taking turns on one frequency) and the largest frame it
carries. With a radio named, the check puts the flight's MAVLink bytes against the radio's,
not the profile's per-link capacity:

- centralised: each vehicle's link is its own radio pair (its own channel): the busiest link
  must fit one radio;
- distributed (``chua-mission agent`` on each vehicle): the agents' swarm radios share one
  channel (a mesh on one frequency), so the whole channel must fit one radio;
- every frame the flight sends must fit the radio's frame.

Only the MAVLink frames are counted: the radio's own framing, its time-division sync, error
correction and retransmissions take more of the air. A budget over the radio's rate cannot
fly; one under it is a lower bound, hence the check's WARN above half.

Shipped radios (``RADIOS``): ``sik`` (SiK telemetry radios at their default air speed,
64 kbit/s, frames up to 252 bytes), ``esp-now`` (1 Mbit/s, 250-byte payloads), ``wifi``
(6 Mbit/s, the lowest OFDM rate, at which multicast and broadcast frames go; a UDP payload of
1472 bytes). A spec names one and may set either figure: ``sik``, ``sik,rate=128kbit``,
``rate=19.2kbit,frame=64``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from chua_mission.errors import ConfigError


@dataclass(frozen=True)
class Radio:
    """A radio channel: ``bit_rate`` bit/s on air, frames up to ``max_frame`` bytes."""

    name: str
    bit_rate: float
    max_frame: int

    @property
    def bytes_per_s(self) -> float:
        return self.bit_rate / 8.0

    def spec(self) -> str:
        """A spec :func:`parse_radio` reads back as this radio."""
        base = RADIOS.get(self.name)
        if base == self:
            return self.name
        return f"rate={self.bit_rate:g},frame={self.max_frame}"

    def __str__(self) -> str:
        return f"{self.name} ({_rate_text(self.bit_rate)}, frames up to {self.max_frame} B)"


RADIOS = {
    "sik": Radio("sik", 64_000.0, 252),
    "esp-now": Radio("esp-now", 1_000_000.0, 250),
    "wifi": Radio("wifi", 6_000_000.0, 1472),
}

_UNITS = {"bit": 1.0, "kbit": 1e3, "mbit": 1e6}
_RATE = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:e[+-]?\d+)?)\s*(bit|kbit|mbit)?(?:/s)?\s*$", re.I)


def _rate_text(bits: float) -> str:
    for unit, scale in (("Mbit/s", 1e6), ("kbit/s", 1e3)):
        if bits >= scale:
            return f"{bits / scale:g} {unit}"
    return f"{bits:g} bit/s"


def parse_radio(text: str, field: str = "--radio", source: str | None = None) -> Radio:
    """A :class:`Radio` from a spec (module docstring); ConfigError naming what is wrong (and
    ``source``, the file it came from)."""

    def bad(why: str) -> ConfigError:
        return ConfigError(field, text, why, source)

    rule = (f"a shipped radio ({', '.join(RADIOS)}) and/or rate=BITS (e.g. 64kbit) and "
            "frame=BYTES, comma-separated")
    parts = [p.strip() for p in str(text).split(",") if p.strip()]
    if not parts:
        raise bad(f"must name {rule}")
    name, rate, frame = "custom", None, None
    for i, part in enumerate(parts):
        key, eq, value = part.partition("=")
        key = key.strip().lower()
        if not eq:
            if i or key not in RADIOS:
                raise bad(f"{part!r} is not a shipped radio: must be {rule}")
            base = RADIOS[key]
            name, rate, frame = base.name, base.bit_rate, base.max_frame
            continue
        value = value.strip()
        if key == "rate":
            m = _RATE.match(value)
            bits = float(m.group(1)) * _UNITS[(m.group(2) or "bit").lower()] if m else math.nan
            if not (math.isfinite(bits) and bits > 0):
                raise bad(f"rate={value!r}: must be a bit rate > 0 (e.g. 64kbit, 1Mbit, 19200)")
            rate = bits
        elif key == "frame":
            if not (value.isdigit() and 12 < int(value) <= 65507):
                raise bad(f"frame={value!r}: must be a whole number of bytes above a MAVLink 2 "
                          "frame's 12 bytes of overhead, up to 65507")
            frame = int(value)
        else:
            raise bad(f"unknown key {key!r}: must be {rule}")
        if name in RADIOS:
            name = f"{name} (modified)"
    if rate is None or frame is None:
        raise bad("a custom radio needs both rate= and frame= (or start from a shipped one: "
                  f"{', '.join(RADIOS)})")
    return Radio(name, rate, frame)
