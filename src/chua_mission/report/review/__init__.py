"""The figures of a flight review: one matplotlib Figure per question a reader asks of a log.

Each ``*_figure(rec)`` takes a :class:`~chua_mission.report.flightlog.FlightRecord` and
returns a :class:`matplotlib.figure.Figure`, or None when the log holds nothing to draw it
from (a flight stopped before its transit has no tracks). All positions are mission-plane
metres (x east, y north); transit times are mission time, s; the timeline and the link
health are wall time since the log's first event (a lockstep flight's mission time runs as
fast as the emulators go). Artists carrying a number a reader must trust (bounds, windows,
limits, the band) have a ``gid`` for the tests.

The figures live by family: :mod:`.formation` (tracks, formation error, the ideal run),
:mod:`.reference` (progress and rate), :mod:`.commands` (commanded against measured) and
:mod:`.timeline` (phases, events, link health), on what :mod:`.geometry` reads off the log and
the style of :mod:`.common`. This module lists them in page order (:data:`FIGURES`) and
describes each agent for the page's table.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from chua_mission.report.logrecord import FlightRecord
from chua_mission.report.review.commands import command_series, saturation, velocity_figure
from chua_mission.report.review.common import REVIEW_DPI  # noqa: F401 (re-exported)
from chua_mission.report.review.formation import (
    formation_figure,
    ideal_figure,
    tracks_figure,
)
from chua_mission.report.review.reference import reference_figure
from chua_mission.report.review.timeline import (  # noqa: F401 (re-exported)
    link_gaps,
    link_rates,
    phases,
    timeline_figure,
)
from chua_mission.report.tlog import TELEMETRY_IDS  # noqa: F401 (re-exported)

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
