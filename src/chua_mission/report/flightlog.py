"""A flight log directory read back into arrays: what `review` draws from.

Reads what `fly`, `demo` and `agent` write (docs/formats.md, "Flight logs"): ``summary.json``,
``events.jsonl``, ``trajectory.csv``, ``mission.toml``, ``fleet.toml``, the ``links/*.tlog``
and, for a distributed flight, the agents' own logs under ``agents/<agent>/``; and the ideal
simulation ``demo`` writes beside its flight (``ideal.npz``).

A crash leaves a partial log (the writers flush as they go): a missing file, a last line cut
short, a tlog that ends inside a packet are noted in :attr:`FlightRecord.notes` and the rest
is read. What a crash cannot produce (a directory with none of the log's files, a trajectory
with another header, a bad number or JSON line before the last, a summary that is not JSON,
a tlog with bytes that are not MAVLink) raises :class:`LogError` naming the file and the line.

The record types are :mod:`chua_mission.report.logrecord`'s, the tlog reader
:mod:`chua_mission.report.tlog`'s; every name stays importable from here.

Speed: a 30-vehicle, 200 s, 50 Hz log (300 000 trajectory rows, 30 vehicle tlogs) is read in
about a second (benchmarks/bench_review.py): the CSV is split by the csv module and converted
column by column with numpy, the tlogs are cut into packets by a loop over their headers only
and the fields are gathered with numpy.
"""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from chua_mission.errors import ChuaMissionError
from chua_mission.flight.log import IDEAL_KEYS, TRAJECTORY_COLUMNS
from chua_mission.report.logrecord import (  # noqa: F401 (re-exported)
    FlightRecord,
    LinkTrace,
    LogError,
    Track,
    agent_key,
    finite,
)
from chua_mission.report.tlog import (  # noqa: F401 (re-exported)
    CHUA_RATE_ID,
    SETPOINT_IDS,
    TELEMETRY_IDS,
    rate_messages,
    scan_tlog,
)

LOG_FILES = ("summary.json", "events.jsonl", "trajectory.csv")
_FLOATS = ("t", "x", "y", "z", "vx", "vy", "sp_x", "sp_y", "ex", "ey", "rate")


# ---------------------------------------------------------------------------- the files


def read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise LogError(path, f"not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise LogError(path, f"a JSON {type(data).__name__}: must be an object")
    return data


def read_events(path: Path, notes: list[str]) -> list[dict[str, Any]]:
    """events.jsonl: one object per line; a cut last line (a crash) is dropped and noted."""
    try:
        lines = path.read_text().splitlines()
    except UnicodeDecodeError:
        raise LogError(path, "not UTF-8 text: not an events.jsonl") from None
    out = []
    for k, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as exc:
            if k == len(lines):
                notes.append(f"{path.name}: last line cut short (dropped)")
                break
            raise LogError(path, f"not a JSON object ({exc.msg})", k) from None
        if not isinstance(rec, dict) or "event" not in rec:
            raise LogError(path, "not an event object (no 'event' key)", k)
        out.append(rec)
    return out


def read_tracks(path: Path, notes: list[str]) -> dict[str, Track]:
    """trajectory.csv -> one :class:`Track` per agent (rows in file order)."""
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise LogError(path, "not UTF-8 text: not a trajectory.csv") from None
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    if not lines:
        notes.append(f"{path.name}: empty (the flight stopped before its transit)")
        return {}
    header = lines[0].strip().split(",")
    if tuple(header) != TRAJECTORY_COLUMNS:
        raise LogError(path, f"header {','.join(header)!r}: must be "
                       f"{','.join(TRAJECTORY_COLUMNS)!r}", 1)
    ncol = len(TRAJECTORY_COLUMNS)
    if len(lines) > 1 and lines[-1].count(",") != ncol - 1:  # being written when it stopped
        lines.pop()
        notes.append(f"{path.name}: last row cut short (dropped)")
    if len(lines) < 2:
        notes.append(f"{path.name}: no rows (the flight stopped before its transit)")
        return {}
    cols = _fast_columns(lines)
    if cols is None:  # empty fields or a bad row: the careful reader names it
        cols = _careful_columns(lines, path)
    num, agent, sid, sp_type, flags = cols
    names, inv = np.unique(agent, return_inverse=True)
    order = np.argsort(inv, kind="stable")
    bounds = np.searchsorted(inv[order], np.arange(names.size + 1))
    out: dict[str, Track] = {}
    for k in sorted(range(names.size), key=lambda k: agent_key(str(names[k]))):
        idx = order[bounds[k]:bounds[k + 1]]
        out[str(names[k])] = Track(
            str(names[k]), int(sid[idx[0]]), *(num[c][idx] for c in _FLOATS[:6]),
            sp_type[idx], num["sp_x"][idx], num["sp_y"][idx], num["ex"][idx],
            num["ey"][idx], num["rate"][idx], flags[idx])
    return out


_NUM = tuple(TRAJECTORY_COLUMNS.index(c) for c in _FLOATS)
_TEXT = tuple(TRAJECTORY_COLUMNS.index(c) for c in ("agent", "setpoint_type", "flags"))
_SID = TRAJECTORY_COLUMNS.index("system_id")


def _fast_columns(lines: list[str]):
    """numpy's C reader: the numbers (an empty field, as the followers' rate, is nan), then
    the text columns; None if a field is not a number. Only the last column (flags) is
    text that may be empty, so ",," is always an empty number."""
    body = lines[1:]
    filled = "\n".join(body).replace(",,", ",nan,").replace(",,", ",nan,").split("\n")
    try:
        x = np.loadtxt(filled, delimiter=",", usecols=(*_NUM, _SID), ndmin=2, comments=None)
        text = np.loadtxt(body, delimiter=",", usecols=_TEXT, dtype=str, ndmin=2,
                          comments=None)
    except ValueError:
        return None
    num = {c: x[:, k] for k, c in enumerate(_FLOATS)}
    sid = x[:, -1].astype(int)
    return num, text[:, 0], sid, text[:, 1], text[:, 2]


def _careful_columns(lines: list[str], path: Path):
    ncol = len(TRAJECTORY_COLUMNS)
    rows = list(csv.reader(lines[1:]))
    bad = next((k for k, r in enumerate(rows) if len(r) != ncol), None)
    if bad is not None:
        raise LogError(path, f"{len(rows[bad])} fields: must be {ncol}", bad + 2)
    cols = dict(zip(TRAJECTORY_COLUMNS, zip(*rows, strict=True), strict=True))
    num = {c: _floats(cols[c], c, path) for c in _FLOATS}
    try:
        sid = np.array(cols["system_id"], dtype=int)
    except ValueError:
        k = _bad_row(cols["system_id"], int)
        raise LogError(path, f"system_id = {cols['system_id'][k - 2]!r}: not an integer",
                       k) from None
    return (num, np.array(cols["agent"]), sid, np.array(cols["setpoint_type"]),
            np.array(cols["flags"]))


def _floats(col: tuple[str, ...], name: str, path: Path) -> np.ndarray:
    try:
        return np.array(col, dtype=float)
    except ValueError:
        pass
    fixed = [v if v else "nan" for v in col]  # empty fields: a value the row did not have
    try:
        return np.array(fixed, dtype=float)
    except ValueError:
        k = _bad_row(fixed, float)
        raise LogError(path, f"{name} = {col[k - 2]!r}: not a number", k) from None


def _bad_row(col, kind) -> int:
    for k, v in enumerate(col):
        try:
            kind(v)
        except ValueError:
            return k + 2  # 1-based, after the header
    return 0


# ---------------------------------------------------------------------------- the directory


def read_log(directory: str | Path, *, links: bool = True) -> FlightRecord:
    """Read a log directory (see the module docstring for what is refused and what is noted)."""
    d = Path(directory)
    if not d.exists():
        raise LogError(d, "does not exist")
    if not d.is_dir():
        raise LogError(d, "is not a directory: give a flight log directory (what fly, demo "
                       "or agent write: trajectory.csv, events.jsonl, summary.json)")
    present = [f for f in LOG_FILES if (d / f).is_file()]
    if not present:
        raise LogError(d, "not a flight log directory: none of " + ", ".join(LOG_FILES))
    notes: list[str] = []
    summary = read_json(d / "summary.json") if (d / "summary.json").is_file() else None
    if summary is None:
        notes.append("summary.json: missing (the flight was cut off before it wrote one)")
    events = read_events(d / "events.jsonl", notes) if (d / "events.jsonl").is_file() else []
    if not (d / "events.jsonl").is_file():
        notes.append("events.jsonl: missing")
    tracks = (read_tracks(d / "trajectory.csv", notes) if (d / "trajectory.csv").is_file()
              else {})
    if not (d / "trajectory.csv").is_file():
        notes.append("trajectory.csv: missing")
    rec = FlightRecord(d, summary, events, tracks, notes=notes)
    rec.mission = _mission(d / "mission.toml", notes)
    rec.profiles = _profiles(d / "fleet.toml", notes)
    _agents(rec)
    if links:
        _links(rec)
    ideal = d / "ideal.npz"
    if ideal.is_file():
        rec.ideal = read_ideal(ideal)
    return rec


def _mission(path: Path, notes: list[str]) -> Any:
    if not path.is_file():
        notes.append("mission.toml: missing (no stations, route, area or windows drawn)")
        return None
    import warnings

    from chua_mission.mission import load_mission

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return load_mission(path)
        except ChuaMissionError as exc:
            raise LogError(path, f"not a valid mission ({exc})") from None


def _profiles(path: Path, notes: list[str]) -> dict[str, Any]:
    """agent -> VehicleProfile from fleet.toml's [[agent]] profiles (the limits drawn)."""
    if not path.is_file():
        return {}
    import tomllib

    from chua_mission.profiles import resolve_profile

    try:
        data = tomllib.loads(path.read_text())
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise LogError(path, f"not TOML ({exc})") from None
    default = data.get("fleet", {}).get("profile")
    out, cache = {}, {}
    for a in data.get("agent", []):
        name = a.get("profile", default)
        role, cluster = a.get("role"), a.get("cluster")
        if name is None or cluster is None:
            continue
        aid = f"L{cluster}" if role != "follower" else f"F{cluster}.{a.get('follower')}"
        if name not in cache:
            try:
                cache[name] = resolve_profile(str(name), base=path.parent)
            except ChuaMissionError as exc:
                notes.append(f"fleet.toml: profile {name!r} not found here ({exc}): no "
                             "limits drawn")
                cache[name] = None
        if cache[name] is not None:
            out[aid] = cache[name]
    return out


def _agents(rec: FlightRecord) -> None:
    """A distributed flight: the agents' summaries, and their commands and applied rates
    (the ground station's rows have none) merged into the tracks."""
    root = rec.dir / "agents"
    if not root.is_dir():
        return
    for sub in sorted(root.iterdir(), key=lambda p: agent_key(p.name)):
        if not sub.is_dir():
            continue
        notes: list[str] = []
        if (sub / "summary.json").is_file():
            rec.agents[sub.name] = read_json(sub / "summary.json")
        else:
            rec.notes.append(f"agents/{sub.name}/summary.json: missing")
        if not (sub / "trajectory.csv").is_file():
            continue
        theirs = read_tracks(sub / "trajectory.csv", notes).get(sub.name)
        rec.notes.extend(f"agents/{sub.name}/{n}" for n in notes)
        ours = rec.tracks.get(sub.name)
        if theirs is None:
            continue
        if ours is None:
            rec.tracks[sub.name] = theirs
            continue
        key = np.round(theirs.t * 1e6).astype(np.int64)
        pos = np.searchsorted(key, np.round(ours.t * 1e6).astype(np.int64))
        pos = np.clip(pos, 0, max(key.size - 1, 0))
        hit = key[pos] == np.round(ours.t * 1e6).astype(np.int64)
        for name in ("sp_x", "sp_y", "rate"):
            mine = getattr(ours, name)
            fill = np.isnan(mine) & hit
            mine[fill] = getattr(theirs, name)[pos[fill]]
        nan_sp = hit & np.isnan(ours.sp_x)
        ours.sp_type = np.where(hit & ~nan_sp, theirs.sp_type[pos], ours.sp_type)
    rec.tracks = dict(sorted(rec.tracks.items(), key=lambda kv: agent_key(kv[0])))


def _links(rec: FlightRecord) -> None:
    root = rec.dir / "links"
    if not root.is_dir():
        rec.notes.append("links/: missing (no link health drawn)")
        return
    for p in sorted(root.glob("*.tlog"), key=lambda p: agent_key(p.stem)):
        m = re.fullmatch(r"(.+)-sys(\d+)", p.stem)
        t, msgid, sysid = scan_tlog(p, rec.notes)
        rec.links[p.stem] = LinkTrace(p.stem, int(m.group(2)) if m else None, t, msgid, sysid)
    l1 = rec.tracks.get("L1")
    sender = l1.system_id if l1 is not None else None
    for name in ("swarm-rate", "swarm"):
        if (root / f"{name}.tlog").is_file():
            rec.rate_sent = rate_messages(root / f"{name}.tlog", sender)
            if rec.rate_sent is not None:
                break
    if rec.rate_sent is None and (rec.dir / "agents" / "L1" / "links" / "swarm.tlog").is_file():
        rec.rate_sent = rate_messages(rec.dir / "agents" / "L1" / "links" / "swarm.tlog",
                                      sender)


# ---------------------------------------------------------------------------- the ideal run


def read_ideal(path: Path) -> dict[str, Any]:
    try:
        with np.load(path, allow_pickle=False) as z:
            out: dict[str, Any] = {k: np.asarray(z[k]) for k in IDEAL_KEYS}
            out["metrics"] = json.loads(str(z["metrics"]))
    except (OSError, ValueError, KeyError) as exc:
        raise LogError(path, f"not the ideal run `demo` writes ({exc})") from None
    return out


