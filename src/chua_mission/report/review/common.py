"""What every review figure shares: the page width and resolution, the matplotlib style, the
agents' colours, thinning long series, and the marks for events and flagged spans."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import matplotlib as mpl
import numpy as np

from chua_mission.report.logrecord import FlightRecord, finite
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
def review_style() -> Iterator[None]:
    with mpl.rc_context(_RC):
        yield


def agent_color(rec: FlightRecord, aid: str) -> str:
    if aid.startswith("L"):
        return _leader_color(rec.leaders.index(aid))
    return FOLLOWER_COLOR


def thin(n: int, most: int = 2000) -> slice:
    return slice(None, None, _stride(n, most))


def mark_events(ax, rec: FlightRecord, seen: set[str] | None = None) -> None:
    seen = set() if seen is None else seen
    for e in rec.events:
        kind = e.get("event")
        if kind in MARKED_EVENTS and finite(e.get("t")):
            col, label = MARKED_EVENTS[kind]
            ax.axvline(e["t"], color=col, lw=0.8, ls=":", label=None if label in seen
                       else label, gid=f"event-{kind}")
            seen.add(label)


def shade_spans(ax, t: np.ndarray, mask: np.ndarray, color: str, label: str | None) -> None:
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    for n, (a, b) in enumerate(zip(edges[::2], edges[1::2], strict=True)):
        ax.axvspan(t[a], t[min(b, t.size - 1)], color=color, alpha=0.2,
                   label=label if n == 0 else None, lw=0)
