"""Flight log directory: .tlog per link, incremental trajectory, summary.json, inputs copied.

Layout of a log directory (docs/architecture.md, 'Bad input never crashes silently and
never loses data': written as it goes, so a crash leaves it readable)::

    <dir>/mission.toml          the mission file used (copied byte for byte)
    <dir>/fleet.toml            the fleet file used (copied; `demo` writes its embedded fleet)
    <dir>/links/<name>.tlog     every MAVLink frame sent or received on that link, in the
                                pymavlink/MAVProxy .tlog format: one record per *frame* (8-byte
                                big-endian microseconds since the Unix epoch, then the frame's
                                bytes), so pymavlink's reader and mavlogdump.py see every
                                message; a datagram holding several frames is split into them,
                                and bytes that are not a valid frame (garbage, bad CRC) are not
                                written but counted (TlogWriter.garbage_bytes / .malformed;
                                the link's own LinkStats count them too). See docs/tlogs.md.
    <dir>/trajectory.csv        one row per agent per control period (header below), flushed
                                every period
    <dir>/events.jsonl          one JSON object per event (refusals, faults, mode changes)
    <dir>/summary.json          per-run metrics (same as `simulate`), written at the end and
                                rewritten by a crash handler with ``"complete": false``; if
                                the runner never wrote one (Ctrl-C during start-up),
                                :meth:`FlightLog.close` writes a minimal one:
                                ``{"complete": false, "error": "interrupted before ...",
                                "phase": ..., "events": n}``

Signing keys are never written: the .tlog holds packets as they travel (signature bytes
included, as MAVProxy writes them), and no key, passphrase or key file path goes into any file.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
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
    "flags",  # rate-stale (leader without a fresh rate), failed ... separated by '|'
)

# ideal.npz (`demo`): run 0 of the ideal simulation of the flight's initial conditions
IDEAL_KEYS = (
    "t", "s", "sdot", "leader_err", "follower_err",  # every step: s, m/s, m, m
    "t_rec", "leader_pos", "follower_pos",  # recorded: s, (Kr, N_L, 2), (Kr, N_L, F, 2) m
)

# t, agent, system_id, x, y, z, vx, vy, setpoint_type, sp_x, sp_y, ex, ey, rate (str), flags
_STAMP = struct.Struct(">Q").pack  # a .tlog record's timestamp, microseconds
_ROW = "%.6f,%s,%d,%.6f,%.6f,%.6f,%.6f,%.6f,%s,%.6f,%.6f,%.6f,%.6f,%s,%s"


class TlogWriter:
    """Append-only .tlog: ``>Q`` microsecond timestamp then one MAVLink frame, flushed often.

    ``write(frame)`` writes bytes known to be exactly one frame (what we packed, or a frame a
    framer cut out); ``write_datagram(data)`` splits a received datagram into its frames with
    :class:`~chua_mission.mavlink.framer.Framer` and writes only those, counting the rest.
    """

    __slots__ = ("path", "_fh", "_clock", "_pending", "packets", "_framer")

    def __init__(self, path: str | Path, clock=time.time):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = self.path.open("ab", buffering=64 * 1024)
        self._clock = clock
        self._pending = 0
        self.packets = 0
        self._framer: Any = None

    def write_datagram(self, data: bytes, t: float | None = None) -> int:
        """Write every valid frame of one datagram as its own record; returns how many.
        Garbage, frames with a bad CRC and frames of message ids outside the dialect are
        not written (counted in :attr:`garbage_bytes`, :attr:`malformed`, :attr:`unknown`)."""
        if self._framer is None:
            from chua_mission.mavlink.framer import Framer

            self._framer = Framer()
        msgs = self._framer.feed_datagram(data)
        ts = self._clock() if t is None else t
        for m in msgs:
            self.write(m.get_msgbuf(), ts)
        return len(msgs)

    @property
    def garbage_bytes(self) -> int:
        return 0 if self._framer is None else self._framer.stats.garbage_bytes

    @property
    def malformed(self) -> int:
        return 0 if self._framer is None else self._framer.stats.malformed_frames

    @property
    def unknown(self) -> int:
        return 0 if self._framer is None else self._framer.stats.unknown

    def write(self, packet: bytes, t: float | None = None) -> None:
        """One record: ``packet`` (bytes, bytearray or memoryview of one frame)."""
        # the runner writes ~3000 records a second at 30 vehicles: one C-level pack and one
        # buffered write each (the file's 64 kB buffer batches them; flushed every 256)
        self._fh.write(_STAMP(int((self._clock() if t is None else t) * 1e6)) + packet)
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
        self.events = 0
        self.last_event: str | None = None
        self.summary_written = False

    def tlog(self, name: str) -> TlogWriter:
        if name not in self._tlogs:
            safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
            self._tlogs[name] = TlogWriter(self.dir / "links" / f"{safe}.tlog")
        return self._tlogs[name]

    def trajectory_rows(self, rows: Iterable[tuple], flush: bool = True) -> None:
        """Append rows (in TRAJECTORY_COLUMNS order) and flush them to the file (``flush``
        False: they stay in the file's buffer until a later flush or the close).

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
        if flush:
            self._traj_fh.flush()

    def event(self, t: float | None, kind: str, **fields: Any) -> None:
        rec = {"t": t, "wall": time.time(), "event": kind}
        rec.update(fields)
        self._events_fh.write(json.dumps(rec, default=_json_default) + "\n")
        self.events += 1
        self.last_event = kind

    def write_summary(self, summary: dict[str, Any]) -> Path:
        path = self.dir / "summary.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(summary, indent=2, default=_json_default) + "\n")
        tmp.replace(path)
        self.summary_written = True
        return path

    def flush(self) -> None:
        self._traj_fh.flush()
        for t in self._tlogs.values():
            t.flush()

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self, phase: str | None = None) -> None:
        """Flush and close every file. If no summary was written (the runner was interrupted
        before it got there), write a minimal one first, so a log directory always has a
        summary.json: ``complete: false`` and an ``error`` naming how far the flight got
        (``phase``, else the last event written)."""
        if not self.summary_written:
            where = str(phase) if phase else self.last_event
            err = (f"interrupted before the flight finished (phase {where!r})" if where
                   else "interrupted before any event was logged")
            with contextlib.suppress(OSError):
                self.write_summary({"complete": False, "error": err, "phase": phase,
                                    "last_event": self.last_event, "events": self.events,
                                    "trajectory_rows": self.rows,
                                    "tlog_packets": {n: t.packets
                                                     for n, t in self._tlogs.items()}})
        for t in self._tlogs.values():
            t.close()
        if not self._traj_fh.closed:
            self._traj_fh.close()
        if not self._events_fh.closed:
            self._events_fh.close()


def write_ideal(path: str | Path, arrays: dict[str, Any], metrics: dict[str, Any]) -> Path:
    """``ideal.npz``: the arrays of :data:`IDEAL_KEYS` (one run) and the metrics as JSON."""
    import numpy as np

    path = Path(path)
    np.savez_compressed(path, metrics=np.array(json.dumps(metrics, default=_json_default)),
                        **{k: np.asarray(arrays[k]) for k in IDEAL_KEYS})
    return path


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


def trajectory_positions(path: str | Path, agents: list[str]) -> Any:
    """(K, N, 2) mission-plane positions (m) of ``agents`` at every period a trajectory.csv
    has all of them (for the shape error of a flight, ``model.formation.shape_error``)."""
    import numpy as np

    rows: dict[str, dict[str, tuple[float, float]]] = {}
    for r in read_trajectory(path):
        rows.setdefault(r["t"], {})[r["agent"]] = (float(r["x"]), float(r["y"]))
    full = [[at[a] for a in agents] for at in rows.values() if all(a in at for a in agents)]
    return np.array(full, dtype=float).reshape(-1, len(agents), 2)


def formation_rms(rows: list[dict[str, Any]], t_from: float = 0.0) -> float:
    """RMS over agents and periods of the formation error |(ex, ey)| of trajectory rows
    (:func:`read_trajectory`) from mission time ``t_from`` on, m."""
    e2 = [float(r["ex"]) ** 2 + float(r["ey"]) ** 2 for r in rows
          if float(r["t"]) >= t_from and r["ex"] not in ("", "nan")]
    return math.sqrt(sum(e2) / len(e2)) if e2 else math.nan
