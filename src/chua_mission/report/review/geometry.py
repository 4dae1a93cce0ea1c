"""What the review reads off a flight's geometry: the route's endpoints, the stations, the
common time grid of the agents, the reference's progress s(t), the shape error and the
divergence bound. Mission-plane metres, mission time s."""

from __future__ import annotations

import numpy as np

from chua_mission.report.logrecord import FlightRecord, finite


def endpoints(rec: FlightRecord) -> tuple[np.ndarray, np.ndarray] | None:
    """(p_s, p_goal) as read back from leader 1 (events or summary), else as uploaded."""
    for e in rec.event_list("endpoints"):
        pts = e.get("read_back") or e.get("uploaded")
        if pts and len(pts) == 2:
            return np.asarray(pts[0], float), np.asarray(pts[1], float)
    pts = (rec.summary or {}).get("endpoints_read_back")
    if pts and len(pts) == 2:
        return np.asarray(pts[0], float), np.asarray(pts[1], float)
    return None


def station_offsets(rec: FlightRecord) -> dict[str, np.ndarray]:
    """agent -> its station about the reference: sigma_i, or sigma_i + rho_l (m)."""
    m = rec.mission
    if m is None:
        return {}
    sig, rho = m.sigma_array, m.rho_array
    out = {f"L{i + 1}": sig[i] for i in range(m.n_clusters)}
    for i in range(m.n_clusters):
        for ell in range(m.n_followers):
            out[f"F{i + 1}.{ell + 1}"] = sig[i] + rho[ell]
    return out


def common_time(rec: FlightRecord) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The mission times every agent has a row at, and per agent the indices of those rows."""
    keys = {a: np.round(tr.t * 1e6).astype(np.int64) for a, tr in rec.tracks.items()}
    common = None
    for k in keys.values():
        common = k if common is None else np.intersect1d(common, k, assume_unique=False)
    if common is None or common.size == 0:
        return np.zeros(0), {}
    common = np.unique(common)
    idx = {a: np.searchsorted(k, common) for a, k in keys.items()}
    return common / 1e6, idx


def reference_progress(rec: FlightRecord) -> tuple[np.ndarray, np.ndarray, str] | None:
    """(t, s, how): the reference's progress s(t) along the route, m.

    From leader 1's row, the reference position is r = p_1 - sigma_1 - p~_1 (its logged
    formation error), so s = (r - p_s) . u exactly; a log without the error (an agent's own
    log) integrates leader 1's applied rate instead."""
    l1 = rec.tracks.get("L1")
    ends = endpoints(rec)
    offs = station_offsets(rec)
    if l1 is None or l1.t.size == 0:
        return None
    if ends is not None and "L1" in offs and np.isfinite(l1.ex).any():
        p_s, goal = ends
        u = (goal - p_s) / max(np.linalg.norm(goal - p_s), 1e-9)
        r = np.stack([l1.x, l1.y], axis=1) - offs["L1"] - np.stack([l1.ex, l1.ey], axis=1)
        return l1.t, (r - p_s) @ u, "from leader 1's position and formation error"
    if np.isfinite(l1.rate).any():
        dt = np.diff(l1.t, prepend=l1.t[0])
        rate = np.nan_to_num(l1.rate)
        s = np.concatenate([[0.0], np.cumsum(rate[:-1] * dt[1:])])
        return l1.t, s, "integrated from leader 1's applied rate"
    return None


def shape_error(rec: FlightRecord) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(t, max, rms) over agent pairs of | |p_i - p_j| - |c_i - c_j| | (m), c the stations:
    the formation's shape error, blind to where the swarm is and how it is turned."""
    offs = station_offsets(rec)
    ids = [a for a in rec.tracks if a in offs]
    if len(ids) < 2:
        return None
    t, idx = common_time(rec)
    if t.size == 0:
        return None
    P = np.stack([np.stack([rec.tracks[a].x[idx[a]], rec.tracks[a].y[idx[a]]], axis=1)
                  for a in ids], axis=1)  # (K, n, 2)
    C = np.stack([offs[a] for a in ids])  # (n, 2)
    iu, ju = np.triu_indices(len(ids), 1)
    want = np.linalg.norm(C[iu] - C[ju], axis=1)  # (pairs,)
    mx = np.empty(t.size)
    ms = np.empty(t.size)
    step = max(1, 2_000_000 // max(iu.size, 1))
    for lo in range(0, t.size, step):  # bounded memory: (chunk, pairs)
        d = np.linalg.norm(P[lo:lo + step, iu] - P[lo:lo + step, ju], axis=2)
        err = np.abs(d - want)
        mx[lo:lo + step] = err.max(axis=1)
        ms[lo:lo + step] = np.sqrt(np.mean(err * err, axis=1))
    return t, mx, ms


def divergence_bound(rec: FlightRecord) -> float | None:
    """The transit's divergence bound as the runner logged it (event divergence-bound)."""
    for e in rec.event_list("divergence-bound"):
        if finite(e.get("bound_m")):
            return float(e["bound_m"])
    return None
