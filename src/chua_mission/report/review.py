"""The figures of a flight review: one matplotlib Figure per question a reader asks of a log.

Each ``*_figure(rec)`` takes a :class:`~chua_mission.report.flightlog.FlightRecord` and
returns a :class:`matplotlib.figure.Figure`, or None when the log holds nothing to draw it
from (a flight stopped before its transit has no tracks). All positions are mission-plane
metres (x east, y north); transit times are mission time, s; the timeline and the link
health are wall time since the log's first event (a lockstep flight's mission time runs as
fast as the emulators go). Artists carrying a number a reader must trust (bounds, windows,
limits, the band) have a ``gid`` for the tests.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import matplotlib as mpl
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from chua_mission.report.flightlog import (
    SETPOINT_IDS,
    TELEMETRY_IDS,
    FlightRecord,
    Track,
    finite,
)
from chua_mission.report.style import FOLLOWER_COLOR, _leader_color, _stride

WIDTH_IN = 7.5  # page figures: 7.5 in at REVIEW_DPI, about 830 px
REVIEW_DPI = 110
_RC = {"font.size": 8, "axes.titlesize": 8.5, "axes.labelsize": 8, "legend.fontsize": 7,
       "xtick.labelsize": 7, "ytick.labelsize": 7, "lines.linewidth": 0.9,
       "axes.linewidth": 0.6, "legend.framealpha": 0.85}
MARKED_EVENTS = {  # event -> (colour, label) drawn as vertical lines on transit plots
    "vehicle-failed": ("tab:red", "vehicle failed"),
    "abort": ("darkred", "abort"),
    "continue-without": ("tab:purple", "continue without"),
    "rate-stale": ("tab:orange", "rate stale"),
    "arrived": ("tab:green", "arrived"),
}


@contextmanager
def _rc() -> Iterator[None]:
    with mpl.rc_context(_RC):
        yield


def _color(rec: FlightRecord, aid: str) -> str:
    if aid.startswith("L"):
        return _leader_color(rec.leaders.index(aid))
    return FOLLOWER_COLOR


def _thin(n: int, most: int = 2000) -> slice:
    return slice(None, None, _stride(n, most))


# ---------------------------------------------------------------------------- geometry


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


def _mark_events(ax, rec: FlightRecord, seen: set[str] | None = None) -> None:
    seen = set() if seen is None else seen
    for e in rec.events:
        kind = e.get("event")
        if kind in MARKED_EVENTS and finite(e.get("t")):
            col, label = MARKED_EVENTS[kind]
            ax.axvline(e["t"], color=col, lw=0.8, ls=":", label=None if label in seen
                       else label, gid=f"event-{kind}")
            seen.add(label)


# ---------------------------------------------------------------------------- figures


def tracks_figure(rec: FlightRecord, snapshots: int = 4) -> Figure | None:
    """The 2-D tracks of every agent, the stations at p_s and at the goal, the route, the
    goal and the area R_A, the formation at ``snapshots`` instants; the ideal run dashed."""
    if not rec.tracks:
        return None
    with _rc():
        fig = Figure(figsize=(WIDTH_IN, 6.0), layout="constrained")
        ax = fig.add_subplot(1, 1, 1)
        ends = endpoints(rec)
        offs = station_offsets(rec)
        m = rec.mission
        if ends is not None:
            p_s, goal = ends
            ax.plot([p_s[0], goal[0]], [p_s[1], goal[1]], color="0.5", lw=0.8, ls="--",
                    label="route", gid="route")
            ax.plot(*goal, marker="*", color="k", ms=9, ls="none", label="goal", gid="goal")
            ax.plot(*p_s, marker="s", color="k", ms=5, ls="none", label="p_s")
            if m is not None:
                ax.add_patch(Circle(goal, m.R_A, fill=False, color="tab:green", lw=1.0,
                                    ls="-", label=f"R_A = {m.R_A:g} m", gid="R_A"))
                st0 = np.array([p_s + o for o in offs.values()])
                st1 = np.array([goal + o for o in offs.values()])
                ax.plot(st0[:, 0], st0[:, 1], "o", mfc="none", mec="0.4", ms=5,
                        label="stations at p_s", gid="stations-start")
                ax.plot(st1[:, 0], st1[:, 1], "o", mfc="none", mec="tab:green", ms=5,
                        label="stations at the goal", gid="stations-goal")
        if rec.ideal is not None:
            lp, fp = rec.ideal["leader_pos"], rec.ideal["follower_pos"]
            for i in range(lp.shape[1]):
                ax.plot(lp[:, i, 0], lp[:, i, 1], color=_leader_color(i), lw=0.7, ls="--",
                        alpha=0.8, label="ideal run" if i == 0 else None, gid="ideal-track")
            for i in range(fp.shape[1]):
                for ell in range(fp.shape[2]):
                    ax.plot(fp[:, i, ell, 0], fp[:, i, ell, 1], color="0.75", lw=0.5,
                            ls="--")
        for aid, tr in rec.tracks.items():
            sl = _thin(tr.t.size)
            lead = tr.is_leader
            ax.plot(tr.x[sl], tr.y[sl], color=_color(rec, aid), lw=1.1 if lead else 0.6,
                    label=aid if lead and len(rec.leaders) <= 8 else None, gid=f"track-{aid}")
            if aid in (rec.summary or {}).get("failed_vehicles", {}):
                ax.plot(tr.x[-1], tr.y[-1], "x", color="tab:red", ms=8, mew=1.5,
                        label="failed vehicle" if aid == next(iter(
                            rec.summary["failed_vehicles"])) else None, gid=f"failed-{aid}")
        t, idx = common_time(rec)
        if t.size:
            # spread over the transit up to the arrival (where logged), then the last row
            t_g = (rec.summary or {}).get("metrics", {}).get("T_g")
            upto = int(np.searchsorted(t, t_g)) if finite(t_g) else t.size - 1
            picks = np.unique(np.append(np.linspace(0, min(upto, t.size - 1), snapshots - 1),
                                        t.size - 1).round().astype(int))
            last = None
            for n, k in enumerate(picks):
                pts = np.array([[rec.tracks[a].x[idx[a][k]], rec.tracks[a].y[idx[a][k]]]
                                for a in rec.tracks])
                ax.plot(pts[:, 0], pts[:, 1], "o", color="k", ms=2.5, alpha=0.8,
                        label="formation snapshots" if n == 0 else None,
                        gid="snapshot")
                lead = np.array([[rec.tracks[a].x[idx[a][k]], rec.tracks[a].y[idx[a][k]]]
                                 for a in rec.leaders])
                if len(lead) > 2:
                    lead = np.vstack([lead, lead[:1]])
                if len(lead) > 1:
                    ax.plot(lead[:, 0], lead[:, 1], "-", color="k", lw=0.4, alpha=0.5)
                centre = pts.mean(axis=0)
                if last is None or np.linalg.norm(centre - last) > 1.0:  # not on the last
                    ax.annotate(f"t = {t[k]:.0f} s", pts.max(axis=0), fontsize=6.5,
                                xytext=(3, 3), textcoords="offset points", color="0.25")
                last = centre
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x east (m)")
        ax.set_ylabel("y north (m)")
        ax.set_title("tracks in the mission plane")
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.legend(loc="best", ncol=2)
    return fig


def formation_figure(rec: FlightRecord) -> Figure | None:
    """Formation error |p~_i| / |e_il| per agent over mission time with the transit's
    divergence bound, and the shape error from the pairwise distances."""
    have = [a for a, tr in rec.tracks.items() if np.isfinite(tr.ex).any()]
    if not have:
        return None
    with _rc():
        fig = Figure(figsize=(WIDTH_IN, 5.2), layout="constrained")
        ax, bx = fig.subplots(2, 1, sharex=True)
        for aid in have:
            tr = rec.tracks[aid]
            sl = _thin(tr.t.size)
            lead = tr.is_leader
            ax.plot(tr.t[sl], tr.error[sl], color=_color(rec, aid), lw=1.0 if lead else 0.6,
                    label=aid if lead and len(rec.leaders) <= 8 else None,
                    gid=f"error-{aid}")
        if rec.followers:
            ax.plot([], [], color=FOLLOWER_COLOR, lw=0.6, label="followers")
        bound = divergence_bound(rec)
        if bound is not None:
            ax.axhline(bound, color="darkred", ls="--", lw=0.9,
                       label=f"divergence bound {bound:.3g} m", gid="divergence-bound")
        if rec.mission is not None:
            ax.axhline(rec.mission.R_A, color="tab:green", ls=":", lw=0.8,
                       label=f"R_A {rec.mission.R_A:g} m", gid="R_A")
        _mark_events(ax, rec)
        ax.set_yscale("symlog", linthresh=0.01)
        ax.set_ylim(bottom=0)
        ax.set_ylabel("formation error (m)")
        ax.set_title("formation error per agent: leaders |p~_i|, followers |e_il|"
                     + ("" if bound is not None else " (no divergence bound logged)"))
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.legend(loc="upper right", ncol=3)
        sh = shape_error(rec)
        if sh is not None:
            t, mx, ms = sh
            sl = _thin(t.size)
            bx.plot(t[sl], mx[sl], color="k", label="max over pairs", gid="shape-max")
            bx.plot(t[sl], ms[sl], color="0.5", label="rms over pairs", gid="shape-rms")
            bx.legend(loc="upper right")
        bx.set_yscale("symlog", linthresh=0.01)
        bx.set_ylim(bottom=0)
        bx.set_ylabel("shape error (m)")
        bx.set_xlabel("mission time t (s)")
        bx.set_title("shape error: | |p_i - p_j| - |c_i - c_j| | over agent pairs "
                     "(c: stations)")
        bx.grid(True, lw=0.3, alpha=0.5)
    return fig


def reference_figure(rec: FlightRecord) -> Figure | None:
    """s(t) with D, D - R_A and T_A, T_g against the paper's windows; the rate leader 1
    broadcast against what each leader applied, with the band."""
    ref = reference_progress(rec)
    leaders = [a for a in rec.leaders if np.isfinite(rec.tracks[a].rate).any()]
    if ref is None and not leaders and rec.rate_sent is None:
        return None
    m = rec.mission
    metrics = (rec.summary or {}).get("metrics", {})
    with _rc():
        fig = Figure(figsize=(WIDTH_IN, 6.6), layout="constrained")
        ax, bx, cx = fig.subplots(3, 1, sharex=True,
                                  gridspec_kw={"height_ratios": [1.2, 1.2, 0.8]})
        if ref is not None:
            t, s, how = ref
            sl = _thin(t.size)
            ax.plot(t[sl], s[sl], color="tab:blue", label=f"flight s(t) ({how})", gid="s")
        if rec.ideal is not None:
            sl = _thin(rec.ideal["t"].size)
            ax.plot(rec.ideal["t"][sl], rec.ideal["s"][sl], color="k", ls="--", lw=0.8,
                    label="ideal s(t)", gid="s-ideal")
        if m is not None:
            ax.axhline(m.D, color="tab:green", lw=0.8, label=f"D = {m.D:g} m", gid="D")
            ax.axhline(m.D - m.R_A, color="tab:green", lw=0.8, ls=":",
                       label=f"D - R_A = {m.D - m.R_A:g} m", gid="D-R_A")
            w = m.windows
            for key, name, col in (("entry", "T_A", "tab:orange"),
                                   ("arrival", "T_g", "tab:green")):
                lo, hi = w[key]
                ax.axvspan(lo, hi, color=col, alpha=0.12, gid=f"window-{key}",
                           label=f"window of {name} [{lo:.1f}, {hi:.1f}] s")
        for key, col in (("T_A", "tab:orange"), ("T_g", "tab:green")):
            if finite(metrics.get(key)):
                ax.axvline(metrics[key], color=col, lw=1.1,
                           label=f"{key} = {metrics[key]:.2f} s", gid=key)
        ax.set_ylabel("s (m)")
        ax.set_title("the reference: progress s(t), entry T_A and arrival T_g against the "
                     "windows (eq:windows)")
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.legend(loc="upper left", ncol=2)
        sent = rec.rate_sent
        if sent is not None:
            sl = _thin(sent["t"].size)
            bx.plot(sent["t"][sl], sent["sdot"][sl], color="k", lw=1.6, alpha=0.35,
                    label="broadcast by L1 (CHUA_RATE)", gid="rate-sent")
        for aid in leaders:
            tr = rec.tracks[aid]
            sl = _thin(tr.t.size)
            bx.plot(tr.t[sl], tr.rate[sl], color=_color(rec, aid), lw=0.8,
                    label=f"applied by {aid}" if len(leaders) <= 8 else None,
                    gid=f"rate-{aid}")
            stale = tr.flagged("rate-stale")
            if stale.any():
                _spans(bx, tr.t, stale, "tab:orange", f"{aid} rate stale")
        if m is not None:
            lo, hi = m.band
            bx.axhline(lo, color="0.4", ls=":", lw=0.8, gid="band-lo",
                       label=f"band [{lo:.3g}, {hi:.3g}] m/s")
            bx.axhline(hi, color="0.4", ls=":", lw=0.8, gid="band-hi")
        _mark_events(bx, rec)
        bx.set_ylabel("rate sdot (m/s)")
        bx.set_title("the rate: broadcast by leader 1 against what each leader applied")
        bx.grid(True, lw=0.3, alpha=0.5)
        bx.legend(loc="lower left", ncol=3)
        if sent is not None and sent["t"].size:
            key = np.round(sent["t"] * 1e6).astype(np.int64)
            order = np.argsort(key)
            for aid in leaders:
                tr = rec.tracks[aid]
                k = np.round(tr.t * 1e6).astype(np.int64)
                pos = np.clip(np.searchsorted(key[order], k), 0, key.size - 1)
                hit = key[order][pos] == k
                diff = np.where(hit, tr.rate - sent["sdot"][order][pos], np.nan)
                sl = _thin(tr.t.size)
                cx.plot(tr.t[sl], diff[sl], color=_color(rec, aid), lw=0.8,
                        gid=f"rate-diff-{aid}")
            cx.set_title("applied - broadcast at the same mission time (0: the leader applied "
                         "that period's rate, to the float32 the message carries)")
        else:
            cx.set_title("no CHUA_RATE in the log's tlogs: applied rates only")
        cx.set_ylabel("difference (m/s)")
        cx.set_xlabel("mission time t (s)")
        cx.grid(True, lw=0.3, alpha=0.5)
    return fig


def _spans(ax, t: np.ndarray, mask: np.ndarray, color: str, label: str | None) -> None:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    for n, (a, b) in enumerate(zip(edges[::2], edges[1::2], strict=True)):
        ax.axvspan(t[a], t[min(b, t.size - 1)], color=color, alpha=0.2,
                   label=label if n == 0 else None, lw=0)


def command_series(tr: Track) -> dict[str, Any]:
    """Commanded and measured magnitudes of one agent. The logged command is the law's
    (eq:leader / eq:follower_law): a velocity for a leader, against the measured speed
    (m/s); an acceleration for a follower, against the measured |dv/dt| (m/s^2). The
    setpoint types say how it went to the autopilot (a follower's acceleration may travel
    as a velocity target with the acceleration as feedforward)."""
    cmd = np.hypot(tr.sp_x, tr.sp_y)
    if tr.is_leader:
        meas = np.hypot(tr.vx, tr.vy)
    elif tr.t.size > 1:
        meas = np.hypot(np.gradient(tr.vx, tr.t), np.gradient(tr.vy, tr.t))
    else:
        meas = np.zeros_like(cmd)
    kinds, counts = np.unique(tr.sp_type, return_counts=True)
    main = str(kinds[np.argmax(counts)]) if kinds.size else "-"
    return {"cmd": cmd, "meas": meas, "kind": "velocity" if tr.is_leader else "acceleration",
            "sent": main, "unit": "m/s" if tr.is_leader else "m/s^2",
            "types": dict(zip(kinds.tolist(), counts.tolist(), strict=True))}


def saturation(rec: FlightRecord, aid: str) -> tuple[float | None, float | None]:
    """(limit, share of periods whose command exceeds it) for one agent, None without a
    profile or where the limit is infinite."""
    prof = rec.profiles.get(aid)
    tr = rec.tracks[aid]
    if prof is None or tr.t.size == 0:
        return None, None
    c = command_series(tr)
    lim = prof.xy_acc_max if c["kind"] == "acceleration" else prof.xy_vel_max
    if not math.isfinite(lim):
        return None, None
    ok = np.isfinite(c["cmd"])
    return float(lim), float(np.mean(c["cmd"][ok] > lim)) if ok.any() else None


SHORT = {"velocity": "v", "acceleration": "a", "velocity+acceleration": "v+a"}


def velocity_figure(rec: FlightRecord) -> Figure | None:
    """Per agent: the command against what the vehicle did (setpoint type in the title),
    the profile's limit and the share of saturated periods."""
    ids = [a for a, tr in rec.tracks.items() if np.isfinite(tr.sp_x).any()]
    if not ids:
        return None
    ncol = min(len(ids), 3 if len(ids) <= 9 else 6)
    nrow = math.ceil(len(ids) / ncol)
    with _rc():
        # no layout engine: constrained layout of 30 panels costs more than drawing them
        height = 1.5 + 1.45 * nrow
        fig = Figure(figsize=(WIDTH_IN, height))
        axes = np.atleast_1d(fig.subplots(nrow, ncol, sharex=True, squeeze=False)).ravel()
        fig.subplots_adjust(left=0.06, right=0.99, bottom=0.45 / height,
                            top=1 - 0.7 / height, hspace=0.75 if ncol <= 3 else 0.55,
                            wspace=0.3)
        for ax, aid in zip(axes, ids, strict=False):
            tr = rec.tracks[aid]
            c = command_series(tr)
            sl = _thin(tr.t.size, 800)
            ax.plot(tr.t[sl], c["meas"][sl], color="k", lw=0.7, gid=f"measured-{aid}",
                    label="measured")
            ax.plot(tr.t[sl], c["cmd"][sl], color=_color(rec, aid) if tr.is_leader
                    else "tab:blue", lw=0.7, alpha=0.85, gid=f"commanded-{aid}",
                    label="commanded")
            lim, share = saturation(rec, aid)
            sat = (f", beyond {100 * share:.0f} %" if lim is not None and share is not None
                   else "")
            if ncol <= 3:
                title = f"{aid}: {c['kind']} ({c['unit']})\nsent as {c['sent']}{sat}"
            else:
                title = f"{aid}: {SHORT.get(c['kind'])} ({c['unit']}){sat}"
            if lim is not None:
                ax.axhline(lim, color="darkred", ls="--", lw=0.7, gid=f"limit-{aid}")
            hold = tr.sp_type == "hold"
            if hold.any():
                _spans(ax, tr.t, hold, "0.6", None)
            ax.set_title(title, fontsize=7)
            ax.grid(True, lw=0.3, alpha=0.5)
            ax.tick_params(labelsize=6)
            ax.locator_params(nbins=4)
        for ax in axes[len(ids):]:
            ax.set_visible(False)
        axes[0].legend(loc="upper right", fontsize=6)
        fig.suptitle("the law's command against what the vehicle did: leaders' velocity (v) "
                     "against the speed, followers' acceleration (a) against |dv/dt|; "
                     "dashed: the profile's limit; grey: hold", fontsize=8)
        fig.supxlabel("mission time t (s)", fontsize=8)
    return fig


PHASE_ENDS = {  # event logged when a phase is done -> that phase
    "connected": "connect", "endpoints": "upload", "check": "check", "takeoff": "takeoff",
    "takeoff-skipped": "takeoff", "offboard": "offboard"}
PHASE_STARTS = {  # event logged when a phase begins -> that phase
    "acquire": "acquire", "transit": "transit", "start": "transit", "arrived": "settle",
    "abort": "hold", "hold": "hold", "land": "land", "stop": "stopped",
    "refused": "refused", "crash": "crash"}


def phases(rec: FlightRecord, w0: float | None = None, end: float | None = None
           ) -> list[tuple[str, float, float]]:
    """(phase, start, end) in wall seconds since ``w0`` (default the first event): the
    phases the runner logs at their end (connect: up to the last ``connected``, upload,
    check, takeoff, offboard) and at their start (acquire, transit, settle after
    ``arrived``, hold, land); the last phase lasts to the last event (or to ``end``, the
    last packet, when later)."""
    ev = [e for e in rec.events if finite(e.get("wall"))]
    if not ev:
        return []
    w0 = ev[0]["wall"] if w0 is None else w0
    out: list[tuple[str, float, float]] = []
    conn = [e["wall"] - w0 for e in ev if e["event"] == "connected"]
    start, cur = 0.0, None
    if conn:
        out.append(("connect", 0.0, conn[-1]))
        start = conn[-1]
    for e in ev:
        k, t = e["event"], e["wall"] - w0
        if k in PHASE_ENDS and k != "connected":
            out.append((PHASE_ENDS[k], start, t))
            start, cur = t, None
        elif k in PHASE_STARTS and PHASE_STARTS[k] != cur:
            if cur is not None:
                out.append((cur, start, t))
            start, cur = t, PHASE_STARTS[k]
    if cur is not None:
        last = ev[-1]["wall"] - w0
        out.append((cur, start, max(start, last, (end - w0) if end is not None else last)))
    return out


PHASE_COLORS = {"connect": "tab:gray", "upload": "tab:cyan", "check": "tab:olive",
                "takeoff": "tab:brown", "offboard": "tab:pink", "acquire": "tab:purple",
                "transit": "tab:blue", "settle": "tab:green", "hold": "tab:red",
                "land": "tab:red", "stopped": "tab:green", "refused": "tab:red",
                "crash": "tab:red"}


def link_rates(rec: FlightRecord, ids: tuple[int, ...], inbound: bool, w0: float,
               width: float | None = None) -> tuple[np.ndarray, list[str], np.ndarray]:
    """(bin starts s, link names, (links, bins) messages/s) of the messages ``ids`` each
    vehicle link carried in (telemetry) or out (setpoints), in bins of ``width`` s."""
    names = [n for n, lk in rec.links.items() if lk.system_id is not None]
    if not names:
        return np.zeros(0), [], np.zeros((0, 0))
    t_end = max(float(rec.links[n].t.max()) for n in names if rec.links[n].t.size) \
        if any(rec.links[n].t.size for n in names) else w0
    if width is None:  # about 150 bins, at least 0.1 s
        width = max(0.1, float(np.round((t_end - w0) / 150, 1)))
    edges = np.arange(0.0, max(t_end - w0, width) + width, width)
    grid = np.zeros((len(names), edges.size - 1))
    for k, n in enumerate(names):
        lk = rec.links[n]
        keep = np.isin(lk.msgid, ids) & (lk.inbound if inbound else ~lk.inbound)
        grid[k] = np.histogram(lk.t[keep] - w0, bins=edges)[0] / width
    return edges[:-1], names, grid


def transit_wall(rec: FlightRecord) -> float | None:
    """Wall time the transit started (event ``transit`` or, distributed, ``start``)."""
    for e in rec.events:
        if e.get("event") in ("transit", "start") and finite(e.get("wall")):
            return float(e["wall"])
    return None


def link_gaps(rec: FlightRecord) -> dict[str, float]:
    """Largest gap between telemetry position messages of each vehicle link during the
    transit (the whole log where no transit start is logged), s of wall time, counting the
    silence from the last one to the link's last packet (a vehicle that went quiet while we
    kept sending). Before the transit a lockstep emulator is quiet while nothing steps it,
    and `fly` turns streams off and on: no failure."""
    since = transit_wall(rec)
    out = {}
    for n, lk in rec.links.items():
        if lk.system_id is None:
            continue
        keep = np.isin(lk.msgid, TELEMETRY_IDS) & lk.inbound
        if since is not None:
            keep &= lk.t >= since
        t = np.sort(lk.t[keep])
        out[n] = (float(np.max(np.diff(np.append(t, lk.t.max())))) if t.size else math.nan)
    return out


def timeline_figure(rec: FlightRecord) -> Figure | None:
    """The phases and events on wall time, and each vehicle link's health: telemetry in and
    setpoints out per second, the largest telemetry gap."""
    ev = [e for e in rec.events if finite(e.get("wall"))]
    if not ev and not rec.links:
        return None
    w0 = min([e["wall"] for e in ev[:1]] + [float(lk.t.min()) for lk in rec.links.values()
                                            if lk.t.size])
    span = max([1.0] + [e["wall"] - w0 for e in ev[-1:]])
    with _rc():
        nlink = len([lk for lk in rec.links.values() if lk.system_id is not None])
        h_map = 0.7 + 0.075 * max(nlink, 1)
        fig = Figure(figsize=(WIDTH_IN, 2.6 + 2 * h_map), layout="constrained")
        ax, bx, cx = fig.subplots(3, 1, sharex=True,
                                  gridspec_kw={"height_ratios": [2.6, h_map, h_map]})
        seen: set[str] = set()
        t_end = max([float(lk.t.max()) for lk in rec.links.values() if lk.t.size],
                    default=None)
        for name, a, b in phases(rec, w0, t_end):
            ax.barh(0, max(b - a, 1e-3), left=a, height=0.8,
                    color=PHASE_COLORS.get(name, "0.7"), alpha=0.8, gid=f"phase-{name}",
                    label=None if name in seen else name)
            seen.add(name)
            if b - a > 0.08 * span:  # short phases: named in the legend only
                ax.text(a + 0.5 * (b - a), 0, name, ha="center", va="center", fontsize=6.5)
        if seen:
            ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=6,
                      title="phases", title_fontsize=6)
        kinds = []
        for e in ev:
            if e["event"] not in kinds:
                kinds.append(e["event"])
        for e in ev:
            y = 1 + kinds.index(e["event"])
            bad = e["event"] in ("vehicle-failed", "abort", "refused", "crash", "rate-stale",
                                 "not-ready", "tuning_differs", "continue-without")
            ax.plot(e["wall"] - w0, y, "o", ms=4, color="tab:red" if bad else "tab:blue",
                    gid=f"event-{e['event']}")
        ax.set_yticks(range(len(kinds) + 1), ["phase", *kinds])
        ax.set_ylim(-0.6, len(kinds) + 0.6)
        ax.invert_yaxis()
        ax.set_title("phases and events (red: failures, policy actions, aborts, warnings)")
        ax.grid(True, axis="x", lw=0.3, alpha=0.5)
        for axis, ids, inbound, what in ((bx, TELEMETRY_IDS, True, "telemetry in"),
                                         (cx, SETPOINT_IDS, False, "setpoints out")):
            t, names, grid = link_rates(rec, ids, inbound, w0)
            if names:
                im = axis.imshow(grid, aspect="auto", interpolation="nearest",
                                 extent=(t[0] if t.size else 0, (t[-1] + 1) if t.size else 1,
                                         len(names) - 0.5, -0.5), cmap="viridis",
                                 gid=f"links-{what.split()[0]}")
                axis.set_yticks(range(len(names)), names, fontsize=5.5 if len(names) > 12
                                else 6.5)
                fig.colorbar(im, ax=axis, pad=0.01, fraction=0.03, label="msg/s")
            axis.set_title(f"{what} per vehicle link (messages per second of wall time)")
        gaps = link_gaps(rec)
        if gaps:
            worst = max(gaps, key=lambda n: -1 if math.isnan(gaps[n]) else gaps[n])
            during = " in the transit" if transit_wall(rec) is not None else ""
            bx.set_title(bx.get_title() + f"; largest gap{during} {gaps[worst]:.2f} s "
                         f"({worst})")
        cx.set_xlabel("wall time since the log's first packet or event (s)")
    return fig


def ideal_figure(rec: FlightRecord) -> Figure | None:
    """Flight against the ideal simulation of the same initial conditions (`demo`): the
    progress s(t) and its difference, the leader and follower formation errors."""
    if rec.ideal is None:
        return None
    ref = reference_progress(rec)
    ideal = rec.ideal
    with _rc():
        fig = Figure(figsize=(WIDTH_IN, 4.6), layout="constrained")
        ax, bx = fig.subplots(2, 1, sharex=True)
        if ref is not None:
            t, s, _ = ref
            s_id = np.interp(t, ideal["t"], ideal["s"])
            sl = _thin(t.size)
            ax.plot(t[sl], (s - s_id)[sl], color="tab:blue", gid="s-difference",
                    label="s flight - s ideal")
        ax.axhline(0, color="0.5", lw=0.6)
        ax.set_ylabel("progress (m)")
        ax.set_title("flight against the ideal simulation of the same initial conditions")
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.legend(loc="upper left")
        t, idx = common_time(rec)
        sl = _thin(ideal["t"].size)
        for key, ids, col in (("leader_err", rec.leaders, "tab:blue"),
                              ("follower_err", rec.followers, "0.4")):
            have = [a for a in ids if np.isfinite(rec.tracks[a].ex).any()]
            if have and t.size:
                e = np.max([rec.tracks[a].error[idx[a]] for a in have], axis=0)
                fl = _thin(t.size)
                bx.plot(t[fl], e[fl], color=col, label=f"{key.split('_')[0]}s, flight (max)",
                        gid=f"{key}-flight")
                bx.plot(ideal["t"][sl], ideal[key][sl], color=col, ls="--", lw=0.8,
                        label=f"{key.split('_')[0]}s, ideal", gid=f"{key}-ideal")
        bx.set_yscale("symlog", linthresh=1e-3)
        bx.set_ylim(bottom=0)
        bx.set_ylabel("formation error (m)")
        bx.set_xlabel("mission time t (s)")
        bx.grid(True, lw=0.3, alpha=0.5)
        bx.legend(loc="upper right", ncol=2)
    return fig


FIGURES = (  # file stem, builder, section title
    ("tracks", tracks_figure, "Tracks"),
    ("formation", formation_figure, "Formation error"),
    ("reference", reference_figure, "The reference and the rate"),
    ("velocity", velocity_figure, "Commanded against measured"),
    ("timeline", timeline_figure, "Timeline and link health"),
    ("ideal", ideal_figure, "Flight against the ideal simulation"),
)


def describe(rec: FlightRecord) -> dict[str, Any]:
    """Per-agent figures for the page's table: error peak and end, saturation, stale rate."""
    out = {}
    gaps = link_gaps(rec)
    link_of = {lk.system_id: n for n, lk in rec.links.items() if lk.system_id is not None}
    for aid, tr in rec.tracks.items():
        e = tr.error
        lim, share = saturation(rec, aid)
        c = command_series(tr) if tr.t.size else {"types": {}}
        out[aid] = {
            "system_id": tr.system_id, "rows": int(tr.t.size),
            "error_peak": float(np.nanmax(e)) if np.isfinite(e).any() else None,
            "error_end": float(e[-1]) if e.size and np.isfinite(e[-1]) else None,
            "setpoints": ", ".join(f"{k} {v}" for k, v in c["types"].items()),
            "saturated": share, "limit": lim,
            "stale_rate": float(np.mean(tr.flagged("rate-stale"))) if tr.is_leader
            and tr.t.size else None,
            "telemetry_gap": gaps.get(link_of.get(tr.system_id, ""), None),
        }
    return out
