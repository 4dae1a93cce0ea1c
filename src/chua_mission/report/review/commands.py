"""The command figure of a review: per agent the law's command against what the vehicle did,
the profile's limit and the share of saturated periods."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from chua_mission.report.logrecord import FlightRecord, Track
from chua_mission.report.review.common import (
    WIDTH_IN,
    agent_color,
    review_style,
    shade_spans,
    thin,
)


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
    with review_style():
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
            sl = thin(tr.t.size, 800)
            ax.plot(tr.t[sl], c["meas"][sl], color="k", lw=0.7, gid=f"measured-{aid}",
                    label="measured")
            ax.plot(tr.t[sl], c["cmd"][sl], color=agent_color(rec, aid) if tr.is_leader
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
                shade_spans(ax, tr.t, hold, "0.6", None)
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
