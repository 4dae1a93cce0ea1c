"""The formation figures of a review: the tracks in the mission plane, the formation and shape
errors over mission time, and the flight against the ideal simulation of the same start."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from chua_mission.report.logrecord import FlightRecord, finite
from chua_mission.report.review.common import (
    WIDTH_IN,
    agent_color,
    mark_events,
    review_style,
    thin,
)
from chua_mission.report.review.geometry import (
    common_time,
    divergence_bound,
    endpoints,
    reference_progress,
    shape_error,
    station_offsets,
)
from chua_mission.report.style import FOLLOWER_COLOR, _leader_color


def tracks_figure(rec: FlightRecord, snapshots: int = 4) -> Figure | None:
    """The 2-D tracks of every agent, the stations at p_s and at the goal, the route, the
    goal and the area R_A, the formation at ``snapshots`` instants; the ideal run dashed."""
    if not rec.tracks:
        return None
    with review_style():
        fig = Figure(figsize=(WIDTH_IN, 6.0), layout="constrained")
        ax = fig.add_subplot(1, 1, 1)
        _draw_route(ax, rec)
        if rec.ideal is not None:
            _draw_ideal_tracks(ax, rec.ideal)
        _draw_tracks(ax, rec)
        _draw_snapshots(ax, rec, snapshots)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x east (m)")
        ax.set_ylabel("y north (m)")
        ax.set_title("tracks in the mission plane")
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.legend(loc="best", ncol=2)
    return fig


def _draw_route(ax, rec: FlightRecord) -> None:
    """The route from p_s to the goal, the area R_A and the stations at both ends."""
    ends = endpoints(rec)
    offs = station_offsets(rec)
    m = rec.mission
    if ends is None:
        return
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


def _draw_ideal_tracks(ax, ideal: dict) -> None:
    """The ideal run's leader and follower tracks, dashed."""
    lp, fp = ideal["leader_pos"], ideal["follower_pos"]
    for i in range(lp.shape[1]):
        ax.plot(lp[:, i, 0], lp[:, i, 1], color=_leader_color(i), lw=0.7, ls="--",
                alpha=0.8, label="ideal run" if i == 0 else None, gid="ideal-track")
    for i in range(fp.shape[1]):
        for ell in range(fp.shape[2]):
            ax.plot(fp[:, i, ell, 0], fp[:, i, ell, 1], color="0.75", lw=0.5,
                    ls="--")


def _draw_tracks(ax, rec: FlightRecord) -> None:
    """Every agent's flown track; a cross where a failed vehicle was last seen."""
    for aid, tr in rec.tracks.items():
        sl = thin(tr.t.size)
        lead = tr.is_leader
        ax.plot(tr.x[sl], tr.y[sl], color=agent_color(rec, aid), lw=1.1 if lead else 0.6,
                label=aid if lead and len(rec.leaders) <= 8 else None, gid=f"track-{aid}")
        if aid in (rec.summary or {}).get("failed_vehicles", {}):
            ax.plot(tr.x[-1], tr.y[-1], "x", color="tab:red", ms=8, mew=1.5,
                    label="failed vehicle" if aid == next(iter(
                        rec.summary["failed_vehicles"])) else None, gid=f"failed-{aid}")


def _draw_snapshots(ax, rec: FlightRecord, snapshots: int) -> None:
    """The formation at ``snapshots`` instants of the common time grid."""
    t, idx = common_time(rec)
    if not t.size:
        return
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


def formation_figure(rec: FlightRecord) -> Figure | None:
    """Formation error |p~_i| / |e_il| per agent over mission time with the transit's
    divergence bound, and the shape error from the pairwise distances."""
    have = [a for a, tr in rec.tracks.items() if np.isfinite(tr.ex).any()]
    if not have:
        return None
    with review_style():
        fig = Figure(figsize=(WIDTH_IN, 5.2), layout="constrained")
        ax, bx = fig.subplots(2, 1, sharex=True)
        for aid in have:
            tr = rec.tracks[aid]
            sl = thin(tr.t.size)
            lead = tr.is_leader
            ax.plot(tr.t[sl], tr.error[sl], color=agent_color(rec, aid), lw=1.0 if lead else 0.6,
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
        mark_events(ax, rec)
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
            sl = thin(t.size)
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


def ideal_figure(rec: FlightRecord) -> Figure | None:
    """Flight against the ideal simulation of the same initial conditions (`demo`): the
    progress s(t) and its difference, the leader and follower formation errors."""
    if rec.ideal is None:
        return None
    ref = reference_progress(rec)
    ideal = rec.ideal
    with review_style():
        fig = Figure(figsize=(WIDTH_IN, 4.6), layout="constrained")
        ax, bx = fig.subplots(2, 1, sharex=True)
        if ref is not None:
            t, s, _ = ref
            s_id = np.interp(t, ideal["t"], ideal["s"])
            sl = thin(t.size)
            ax.plot(t[sl], (s - s_id)[sl], color="tab:blue", gid="s-difference",
                    label="s flight - s ideal")
        ax.axhline(0, color="0.5", lw=0.6)
        ax.set_ylabel("progress (m)")
        ax.set_title("flight against the ideal simulation of the same initial conditions")
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.legend(loc="upper left")
        t, idx = common_time(rec)
        sl = thin(ideal["t"].size)
        for key, ids, col in (("leader_err", rec.leaders, "tab:blue"),
                              ("follower_err", rec.followers, "0.4")):
            have = [a for a in ids if np.isfinite(rec.tracks[a].ex).any()]
            if have and t.size:
                e = np.max([rec.tracks[a].error[idx[a]] for a in have], axis=0)
                fl = thin(t.size)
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
