"""What a flight log directory is read back into: :class:`FlightRecord` of per-agent
:class:`Track` rows and per-link :class:`LinkTrace` packets, and :class:`LogError` for a file
that is not what the flight writers write. :mod:`chua_mission.report.flightlog` reads them."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from chua_mission.errors import ChuaMissionError


class LogError(ChuaMissionError):
    """A log file that is not what the flight writers write: names the file (and line)."""

    def __init__(self, path: str | Path, rule: str, line: int | None = None):
        self.path = str(path)
        where = f"{path}" + (f", line {line}" if line is not None else "")
        super().__init__(f"{where}: {rule}")


@dataclass
class Track:
    """One agent's trajectory rows (one per control period), mission-plane units."""

    agent: str
    system_id: int
    t: np.ndarray  # (K,) s, mission time
    x: np.ndarray  # (K,) m
    y: np.ndarray
    z: np.ndarray
    vx: np.ndarray  # (K,) m/s
    vy: np.ndarray
    sp_type: np.ndarray  # (K,) str: velocity | acceleration | velocity+acceleration | hold
    sp_x: np.ndarray  # (K,) m/s or m/s^2 (by sp_type)
    sp_y: np.ndarray
    ex: np.ndarray  # (K,) m, formation error
    ey: np.ndarray
    rate: np.ndarray  # (K,) m/s, sdot applied (leaders), nan for followers
    flags: np.ndarray  # (K,) str, '|'-separated

    @property
    def is_leader(self) -> bool:
        return self.agent.startswith("L")

    @property
    def error(self) -> np.ndarray:
        return np.hypot(self.ex, self.ey)

    def flagged(self, flag: str) -> np.ndarray:
        """(K,) bool: the rows whose flags name ``flag``."""
        return np.char.find(self.flags.astype(str), flag) >= 0


@dataclass
class LinkTrace:
    """Every packet of one vehicle link's tlog: when, which message, from whom."""

    name: str  # the tlog's stem, e.g. L2-sys2
    system_id: int | None  # the vehicle's (from the name), None for swarm tlogs
    t: np.ndarray  # (P,) s, the tlog's timestamps (wall clock)
    msgid: np.ndarray  # (P,) int
    sysid: np.ndarray  # (P,) int, the sender's system id

    @property
    def inbound(self) -> np.ndarray:
        """(P,) bool: sent by the vehicle (telemetry), else by us (commands, setpoints)."""
        return self.sysid == (self.system_id if self.system_id is not None else -1)


@dataclass
class FlightRecord:
    """Everything a log directory holds, read back (None / empty where a file is absent)."""

    dir: Path
    summary: dict[str, Any] | None
    events: list[dict[str, Any]]
    tracks: dict[str, Track]  # leaders L1.. first, then followers F1.1 ..
    mission: Any = None  # chua_mission.mission_types.Mission from mission.toml
    profiles: dict[str, Any] = field(default_factory=dict)  # agent -> VehicleProfile
    links: dict[str, LinkTrace] = field(default_factory=dict)
    rate_sent: dict[str, np.ndarray] | None = None  # CHUA_RATE of leader 1: t, sdot, seq
    ideal: dict[str, Any] | None = None  # ideal.npz of `demo`
    agents: dict[str, dict[str, Any]] = field(default_factory=dict)  # agent -> its summary
    notes: list[str] = field(default_factory=list)  # what is missing or cut short

    def event_list(self, *kinds: str) -> list[dict[str, Any]]:
        return [e for e in self.events if e.get("event") in kinds]

    @property
    def leaders(self) -> list[str]:
        return [a for a in self.tracks if a.startswith("L")]

    @property
    def followers(self) -> list[str]:
        return [a for a in self.tracks if not a.startswith("L")]


def agent_key(aid: str) -> tuple:
    nums = tuple(int(x) for x in re.findall(r"\d+", aid))
    return (0 if aid.startswith("L") else 1, nums, aid)


def finite(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
