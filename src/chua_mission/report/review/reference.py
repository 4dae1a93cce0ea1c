"""The reference figure of a review: progress s(t) against the paper's windows, the rate
leader 1 broadcast against what each leader applied, and their difference."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from chua_mission.report.logrecord import FlightRecord, finite
from chua_mission.report.review.common import (
    WIDTH_IN,
    agent_color,
    mark_events,
    review_style,
    shade_spans,
    thin,
)
from chua_mission.report.review.geometry import (
    reference_progress,
)


def reference_figure(rec: FlightRecord) -> Figure | None:
    """s(t) with D, D - R_A and T_A, T_g against the paper's windows; the rate leader 1
    broadcast against what each leader applied, with the band."""
    ref = reference_progress(rec)
    leaders = [a for a in rec.leaders if np.isfinite(rec.tracks[a].rate).any()]
    if ref is None and not leaders and rec.rate_sent is None:
        return None
    with review_style():
        fig = Figure(figsize=(WIDTH_IN, 6.6), layout="constrained")
        ax, bx, cx = fig.subplots(3, 1, sharex=True,
                                  gridspec_kw={"height_ratios": [1.2, 1.2, 0.8]})
        _draw_progress(ax, rec, ref)
        _draw_rates(bx, rec, leaders)
        _draw_rate_difference(cx, rec, leaders)
    return fig


def _draw_progress(ax, rec: FlightRecord, ref) -> None:
    """s(t) of the flight and the ideal run, D and D - R_A, the windows, T_A and T_g."""
    m = rec.mission
    metrics = (rec.summary or {}).get("metrics", {})
    if ref is not None:
        t, s, how = ref
        sl = thin(t.size)
        ax.plot(t[sl], s[sl], color="tab:blue", label=f"flight s(t) ({how})", gid="s")
    if rec.ideal is not None:
        sl = thin(rec.ideal["t"].size)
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


def _draw_rates(bx, rec: FlightRecord, leaders: list[str]) -> None:
    """The rate broadcast by leader 1, each leader's applied rate and its stale spans, the
    band."""
    m = rec.mission
    sent = rec.rate_sent
    if sent is not None:
        sl = thin(sent["t"].size)
        bx.plot(sent["t"][sl], sent["sdot"][sl], color="k", lw=1.6, alpha=0.35,
                label="broadcast by L1 (CHUA_RATE)", gid="rate-sent")
    for aid in leaders:
        tr = rec.tracks[aid]
        sl = thin(tr.t.size)
        bx.plot(tr.t[sl], tr.rate[sl], color=agent_color(rec, aid), lw=0.8,
                label=f"applied by {aid}" if len(leaders) <= 8 else None,
                gid=f"rate-{aid}")
        stale = tr.flagged("rate-stale")
        if stale.any():
            shade_spans(bx, tr.t, stale, "tab:orange", f"{aid} rate stale")
    if m is not None:
        lo, hi = m.band
        bx.axhline(lo, color="0.4", ls=":", lw=0.8, gid="band-lo",
                   label=f"band [{lo:.3g}, {hi:.3g}] m/s")
        bx.axhline(hi, color="0.4", ls=":", lw=0.8, gid="band-hi")
    mark_events(bx, rec)
    bx.set_ylabel("rate sdot (m/s)")
    bx.set_title("the rate: broadcast by leader 1 against what each leader applied")
    bx.grid(True, lw=0.3, alpha=0.5)
    bx.legend(loc="lower left", ncol=3)


def _draw_rate_difference(cx, rec: FlightRecord, leaders: list[str]) -> None:
    """Each leader's applied rate minus the broadcast one at the same mission time."""
    sent = rec.rate_sent
    if sent is not None and sent["t"].size:
        key = np.round(sent["t"] * 1e6).astype(np.int64)
        order = np.argsort(key)
        for aid in leaders:
            tr = rec.tracks[aid]
            k = np.round(tr.t * 1e6).astype(np.int64)
            pos = np.clip(np.searchsorted(key[order], k), 0, key.size - 1)
            hit = key[order][pos] == k
            diff = np.where(hit, tr.rate - sent["sdot"][order][pos], np.nan)
            sl = thin(tr.t.size)
            cx.plot(tr.t[sl], diff[sl], color=agent_color(rec, aid), lw=0.8,
                    gid=f"rate-diff-{aid}")
        cx.set_title("applied - broadcast at the same mission time (0: the leader applied "
                     "that period's rate, to the float32 the message carries)")
    else:
        cx.set_title("no CHUA_RATE in the log's tlogs: applied rates only")
    cx.set_ylabel("difference (m/s)")
    cx.set_xlabel("mission time t (s)")
    cx.grid(True, lw=0.3, alpha=0.5)
