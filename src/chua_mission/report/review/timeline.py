"""The timeline figure of a review: the phases and events on wall time, and each vehicle
link's health (telemetry in, setpoints out per second, the largest telemetry gap)."""

from __future__ import annotations

import math

import numpy as np
from matplotlib.figure import Figure

from chua_mission.report.logrecord import FlightRecord, finite
from chua_mission.report.review.common import (
    WIDTH_IN,
    review_style,
)
from chua_mission.report.tlog import SETPOINT_IDS, TELEMETRY_IDS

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
    with review_style():
        nlink = len([lk for lk in rec.links.values() if lk.system_id is not None])
        h_map = 0.7 + 0.075 * max(nlink, 1)
        fig = Figure(figsize=(WIDTH_IN, 2.6 + 2 * h_map), layout="constrained")
        ax, bx, cx = fig.subplots(3, 1, sharex=True,
                                  gridspec_kw={"height_ratios": [2.6, h_map, h_map]})
        _draw_phases(ax, rec, w0, span)
        _draw_events(ax, ev, w0)
        _draw_link_health(fig, bx, cx, rec, w0)
    return fig


def _draw_phases(ax, rec: FlightRecord, w0: float, span: float) -> None:
    """The phases as bars on row 0, named where they are long enough."""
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


def _draw_events(ax, ev: list[dict], w0: float) -> None:
    """One row per event kind below the phases; failures and warnings in red."""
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


def _draw_link_health(fig, bx, cx, rec: FlightRecord, w0: float) -> None:
    """Telemetry in and setpoints out per vehicle link and second, the largest gap."""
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
