"""Flight log directory: .tlog per link, incremental trajectory, summary.json, inputs copied.

Layout of a log directory (DESIGN rule 7: written as it goes, so a crash leaves it readable)::

    <dir>/mission.toml          the mission file used (copied byte for byte)
    <dir>/fleet.toml            the fleet file used (copied; `demo` writes its embedded fleet)
    <dir>/links/<name>.tlog     every MAVLink packet sent or received on that link, in the
                                pymavlink/MAVProxy .tlog format: 8-byte big-endian microseconds
                                since the Unix epoch, then the raw packet bytes
    <dir>/trajectory.csv        one row per agent per control period (header below), flushed
                                every period
    <dir>/events.jsonl          one JSON object per event (refusals, faults, mode changes)
    <dir>/summary.json          per-run metrics (same as `simulate`), written at the end and
                                rewritten by a crash handler with ``"complete": false``

Signing keys are never written: the .tlog holds packets as they travel (signature bytes
included, as MAVProxy writes them), and no key, passphrase or key file path goes into any file.
"""

from __future__ import annotations

import csv
import json
import shutil
import struct
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

TRAJECTORY_COLUMNS = (
    "t",  # s, mission time (simulated time in lockstep)
    "agent",  # L{i} / F{i}.{l}
    "system_id",
    "x", "y", "z",  # m, mission plane ENU (z up, above the mission origin)
    "vx", "vy",  # m/s, mission plane
    "setpoint_type",  # velocity | acceleration | velocity+acceleration | hold
    "sp_x", "sp_y",  # m/s or m/s^2, the command of eq:leader / eq:follower_law
    "ex", "ey",  # m, formation error: tilde p_i (leaders) or e_il (followers)
    "rate",  # m/s, sdot applied by a leader (received, or generated for L1); empty for followers
    "flags",  # stale-rate, stale-telemetry, not-offboard ... separated by '|'
)


# t, agent, system_id, x, y, z, vx, vy, setpoint_type, sp_x, sp_y, ex, ey, rate (str), flags
_ROW = "%.6f,%s,%d,%.6f,%.6f,%.6f,%.6f,%.6f,%s,%.6f,%.6f,%.6f,%.6f,%s,%s"


class TlogWriter:
    """Append-only .tlog: ``>Q`` microsecond timestamp then the raw packet, flushed often."""

    __slots__ = ("path", "_fh", "_clock", "_pending", "packets")

    def __init__(self, path: str | Path, clock=time.time):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = self.path.open("ab", buffering=64 * 1024)
        self._clock = clock
        self._pending = 0
        self.packets = 0

    def write(self, packet: bytes, t: float | None = None) -> None:
        ts = int((self._clock() if t is None else t) * 1e6)
        self._fh.write(struct.pack(">Q", ts) + bytes(packet))
        self.packets += 1
        self._pending += 1
        if self._pending >= 256:
            self.flush()

    def flush(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            self._pending = 0

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            self._fh.close()


def read_tlog(path: str | Path) -> list[tuple[float, bytes]]:
    """Split a .tlog into (timestamp s, packet bytes) using the MAVLink framing (v1 and v2)."""
    data = Path(path).read_bytes()
    out, i = [], 0
    while i + 8 < len(data):
        (ts,) = struct.unpack_from(">Q", data, i)
        j = i + 8
        magic = data[j]
        if magic == 0xFD:
            n = data[j + 1]
            signed = data[j + 2] & 0x01
            size = 10 + n + 2 + (13 if signed else 0)
        elif magic == 0xFE:
            size = 6 + data[j + 1] + 2
        else:
            raise ValueError(f"{path}: byte {j} = {magic:#x}: not a MAVLink start byte")
        out.append((ts / 1e6, data[j:j + size]))
        i = j + size
    return out


def _fmt(x: Any) -> str:
    if x.__class__ is float:
        return "%.6f" % x if x == x else ""  # noqa: UP031 - fastest float formatting
    if x is None:
        return ""
    return str(x)


class FlightLog:
    """A log directory written incrementally during a flight."""

    def __init__(self, directory: str | Path, mission_path: str | Path | None = None,
                 fleet_path: str | Path | None = None):
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        if mission_path is not None:
            shutil.copyfile(mission_path, self.dir / "mission.toml")
        if fleet_path is not None:
            shutil.copyfile(fleet_path, self.dir / "fleet.toml")
        self._traj_fh = (self.dir / "trajectory.csv").open("w", newline="",
                                                           buffering=256 * 1024)
        self._traj = csv.writer(self._traj_fh)
        self._traj.writerow(TRAJECTORY_COLUMNS)
        self._traj_fh.flush()
        self._events_fh = (self.dir / "events.jsonl").open("a", buffering=1)
        self._tlogs: dict[str, TlogWriter] = {}
        self.rows = 0

    def tlog(self, name: str) -> TlogWriter:
        if name not in self._tlogs:
            safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
            self._tlogs[name] = TlogWriter(self.dir / "links" / f"{safe}.tlog")
        return self._tlogs[name]

    def trajectory_rows(self, rows: Iterable[tuple]) -> None:
        """Append rows (in TRAJECTORY_COLUMNS order) and flush them to the file.

        Fields are numbers and plain identifiers (no commas or quotes), so rows are joined
        directly (csv quoting is not needed and costs most of the time at 1500 rows/s).
        """
        fmt = _fmt
        lines = []
        for r in rows:
            try:
                lines.append(_ROW % r)  # the runner's rows: one C-level format per row
            except TypeError:
                lines.append(",".join([fmt(x) for x in r]))
        self.rows += len(lines)
        if lines:
            self._traj_fh.write("\n".join(lines) + "\n")
        self._traj_fh.flush()

    def event(self, t: float | None, kind: str, **fields: Any) -> None:
        rec = {"t": t, "wall": time.time(), "event": kind}
        rec.update(fields)
        self._events_fh.write(json.dumps(rec, default=_json_default) + "\n")

    def write_summary(self, summary: dict[str, Any]) -> Path:
        path = self.dir / "summary.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
        tmp.replace(path)
        return path

    def flush(self) -> None:
        self._traj_fh.flush()
        for t in self._tlogs.values():
            t.flush()

    def close(self) -> None:
        for t in self._tlogs.values():
            t.close()
        if not self._traj_fh.closed:
            self._traj_fh.close()
        if not self._events_fh.closed:
            self._events_fh.close()


def _json_default(x: Any) -> Any:
    try:
        import numpy as np

        if isinstance(x, np.ndarray):
            return x.tolist()
        if isinstance(x, np.generic):
            return x.item()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serializable: {type(x).__name__}")


def read_trajectory(path: str | Path) -> list[dict[str, str]]:
    """Rows of a trajectory.csv as dicts (for reports and tests)."""
    with Path(path).open(newline="") as fh:
        return list(csv.DictReader(fh))
