"""A flight log's ``links/*.tlog`` read back: every packet's time, message id and sender, and
the CHUA_RATE messages leader 1 broadcast.

A .tlog is 8-byte big-endian microseconds then one MAVLink v1/v2 frame, repeated; it is cut
into packets by a loop over the frame headers only and the fields are gathered with numpy.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from chua_mission.report.logrecord import LogError

CHUA_RATE_ID = 77000  # the dialect's CHUA_RATE (mavlink/dialect/chua.xml)
TELEMETRY_IDS = (32, 33)  # LOCAL_POSITION_NED, GLOBAL_POSITION_INT
SETPOINT_IDS = (84, 86)  # SET_POSITION_TARGET_LOCAL_NED, _GLOBAL_INT



def _packets(data: bytes, path: Path) -> tuple[list[int], list[int], int]:
    """(record starts, frame sizes, bytes read) of a .tlog: 8-byte big-endian microseconds
    then one MAVLink v1/v2 frame, walking the frame headers only."""
    n = len(data)
    starts: list[int] = []
    sizes: list[int] = []
    i = 0
    while i + 10 <= n:
        m = data[i + 8]
        if m == 0xFD:
            size = 12 + data[i + 9] + (13 if data[i + 10] & 1 else 0)
        elif m == 0xFE:
            size = 8 + data[i + 9]
        else:
            raise LogError(path, f"byte {i + 8} = {m:#x}: not a MAVLink start byte "
                           "(not a .tlog, or a corrupt one)")
        if i + 8 + size > n:
            break
        starts.append(i)
        sizes.append(size)
        i += 8 + size
    return starts, sizes, i


def _headers(data: bytes, starts: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t s, msgid, sysid) of the records at ``starts``, gathered with numpy."""
    if not starts:
        z = np.zeros(0)
        return z, z.astype(int), z.astype(int)
    buf = np.frombuffer(data, dtype=np.uint8)
    at = np.array(starts, dtype=np.int64)
    t = buf[at[:, None] + np.arange(8)].copy().view(">u8").ravel() / 1e6
    j = at + 8  # the frame
    v2 = buf[j] == 0xFD
    j1 = np.where(v2, j, 0)  # v2 header fields, read only where the frame is v2
    sysid = np.where(v2, buf[j1 + 5], buf[j + 3]).astype(int)
    msgid = np.where(v2, buf[j1 + 7].astype(int) | buf[j1 + 8].astype(int) << 8
                     | buf[j1 + 9].astype(int) << 16, buf[j + 5].astype(int))
    return t, msgid, sysid


def scan_tlog(path: Path, notes: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t s, msgid, sysid) of every packet of a .tlog; a last packet cut short is noted and
    dropped."""
    data = path.read_bytes()
    starts, _, end = _packets(data, path)
    if end < len(data):
        notes.append(f"links/{path.name}: ends inside a packet ({len(data) - end} bytes "
                     "dropped)")
    return _headers(data, starts)


def rate_messages(path: Path, sender: int | None = None) -> dict[str, np.ndarray] | None:
    """Every CHUA_RATE of a tlog (from ``sender`` only, when given): mission time
    (time_usec) s, sdot m/s, seq, and the tlog's own timestamp ``wall``."""
    from chua_mission.mavlink.dialect import new_codec

    data = path.read_bytes()
    starts, sizes, _ = _packets(data, path)
    wall, msgid, sysid = _headers(data, starts)
    keep = msgid == CHUA_RATE_ID
    if sender is not None:
        keep &= sysid == sender
    codec = new_codec(255, 0)
    out: dict[str, list] = {"t": [], "sdot": [], "seq": [], "wall": []}
    for k in np.flatnonzero(keep):
        frame = data[starts[k] + 8:starts[k] + 8 + sizes[k]]
        try:
            msg = codec.decode(bytearray(frame))
        except Exception:  # noqa: BLE001 - pymavlink raises bare Exceptions on bad frames
            continue
        out["t"].append(msg.time_usec * 1e-6)
        out["sdot"].append(msg.sdot)
        out["seq"].append(msg.seq)
        out["wall"].append(wall[k])
    if not out["t"]:
        return None
    return {k: np.asarray(v, dtype=float) for k, v in out.items()}
