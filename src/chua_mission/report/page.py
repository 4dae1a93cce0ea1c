"""The flight review page: one self-contained HTML file (the figures embedded as base64 PNG,
no script, no outside resource: it opens offline in any browser) and the PNGs beside it.

:func:`write_review` reads a log directory (:mod:`~chua_mission.report.flightlog`), draws the
figures of :mod:`~chua_mission.report.review` and writes ``review.html`` with a headline
table (complete or degraded and why, the metrics beside the ideal run's, the wall time, the
counters), a table per agent and per link, and what the log is missing.
"""

from __future__ import annotations

import base64
import html
import io
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from PIL import Image

from chua_mission.report.flightlog import FlightRecord, finite, read_log
from chua_mission.report.review import FIGURES, REVIEW_DPI, describe, link_gaps

METRIC_UNITS = {"T_A": "s", "T_g": "s", "rate_min": "m/s", "rate_max": "m/s",
                "leader_err_entry": "m", "leader_err_after_arrival": "m",
                "follower_peak": "m", "stop_transient": "m", "all_inside": "s"}


@dataclass
class Review:
    """What :func:`write_review` wrote."""

    html: Path
    figures: dict[str, Path] = field(default_factory=dict)  # stem -> PNG
    skipped: dict[str, str] = field(default_factory=dict)  # stem -> why not drawn
    status: str = ""  # complete | degraded | incomplete
    seconds: dict[str, float] = field(default_factory=dict)  # read, draw, write


def png_bytes(fig) -> bytes:
    """The figure as a palette PNG (line art loses nothing visible; a third of the size)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=REVIEW_DPI, bbox_inches="tight", pad_inches=0.05,
                metadata={"Software": None}, facecolor="white")
    buf.seek(0)
    out = io.BytesIO()
    with Image.open(buf) as img:
        img.convert("RGB").quantize(colors=192, method=0).save(out, format="PNG",
                                                               optimize=False)
    return out.getvalue()


def status_of(rec: FlightRecord) -> tuple[str, list[str]]:
    """(complete | degraded | incomplete, the reasons) from the summary."""
    s = rec.summary
    if s is None:
        return "incomplete", ["no summary.json: the flight stopped before writing one"]
    why = [str(d) for d in s.get("degraded") or []]
    if s.get("error"):
        why.insert(0, f"error: {s['error']}")
    if "outcome" in s and not s.get("complete"):
        why.append(f"outcome: {s['outcome']}")
    if s.get("complete") and not why:
        return "complete", []
    if s.get("complete") is False and not s.get("degraded") and not s.get("error"):
        why.append("not complete")
    return ("degraded" if s.get("degraded") else "incomplete"), why


def _num(x: Any, unit: str = "") -> str:
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int | float):
        if isinstance(x, float) and not math.isfinite(x):
            return "-"
        text = f"{x:.4g}"
        return f"{text} {unit}".strip()
    return html.escape(str(x))


def _table(rows: list[list[Any]], head: list[str] | None = None, cls: str = "") -> str:
    out = [f'<table class="{cls}">' if cls else "<table>"]
    if head:
        out.append("<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>")
    for r in rows:
        out.append("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def wall_time(rec: FlightRecord) -> float | None:
    walls = [e["wall"] for e in rec.events if finite(e.get("wall"))]
    walls += [float(x) for lk in rec.links.values() if lk.t.size
              for x in (lk.t.min(), lk.t.max())]
    return (max(walls) - min(walls)) if len(walls) > 1 else None


def headline(rec: FlightRecord) -> str:
    s = rec.summary or {}
    state, why = status_of(rec)
    rows = [["status", f'<b class="{state}">{state}</b>'
             + ("".join(f"<br>{html.escape(w)}" for w in why))],
            ["mission", _num(s.get("mission") or (rec.mission.name if rec.mission else None))],
            ["fleet" if "agent" not in s else "agent",
             _num(s.get("fleet") if "agent" not in s else f"{s['agent']} (its own log)")],
            ["clock", _num(s.get("clock"))], ["control rate", _num(s.get("rate_hz"), "Hz")],
            ["mission time flown", _num(s.get("duration_s"), "s")],
            ["wall time (first to last packet or event)", _num(wall_time(rec), "s")],
            ["agents", _num(len(rec.tracks))]]
    if s.get("forced"):
        rows.append(["forced", "flown with --force although the check failed"])
    for e in rec.event_list("check"):
        if "ok" in e:
            rows.append([f"check on {html.escape(str(e.get('profile')))}",
                         "passed" if e["ok"] else "FAILED: " + html.escape(
                             "; ".join(e.get("failures", [])[:4]))])
    failed = s.get("failed_vehicles") or {}
    if failed:
        rows.append(["failed vehicles", "<br>".join(html.escape(f"{a}: {r}")
                                                     for a, r in failed.items())])
    for key in ("latency_ms", "wakeup_ms", "period_jitter_ms"):
        q = s.get(key)
        if isinstance(q, dict) and q.get("p99") is not None:
            rows.append([f"{key[:-3].replace('_', ' ')} p50 / p99 / max",
                         " / ".join(_num(q.get(k), "ms") for k in ("p50", "p99", "max"))])
    counters = s.get("counters") or {}
    if counters:
        rows.append(["counters", html.escape(", ".join(f"{k} {v}" for k, v in
                                                       counters.items()))])
    rej = {}
    for who, c in (s.get("rate_filter") or {}).items():
        if isinstance(c, dict):
            bad = {k: v for k, v in c.items() if k not in ("accepted", "not_kept", "other")
                   and v}
            if bad:
                rej[who] = bad
    rows.append(["rate messages rejected", html.escape("; ".join(
        f"{w}: {b}" for w, b in rej.items())) if rej else "none"])
    table = _table(rows, cls="headline")
    metrics = s.get("metrics") or {}
    ideal = (rec.ideal or {}).get("metrics", {})
    mrows = []
    for k in dict.fromkeys([*metrics, *ideal]):
        a, b = metrics.get(k), ideal.get(k)
        u = METRIC_UNITS.get(k, "")
        d = (a - b) if finite(a) and finite(b) else None
        mrows.append([html.escape(k), _num(a, u)] + ([_num(b, u), _num(d, u)] if ideal else []))
    mtable = _table(mrows, ["metric", "flight"] + (["ideal", "flight - ideal"] if ideal else []))
    return table + "\n<h3>Metrics</h3>\n" + mtable


def agent_table(rec: FlightRecord) -> str:
    info = describe(rec)
    rows = []
    failed = (rec.summary or {}).get("failed_vehicles") or {}
    for aid, d in info.items():
        sat = "-" if d["saturated"] is None else f"{100 * d['saturated']:.1f} % of periods " \
            f"(limit {d['limit']:.3g})"
        rows.append([html.escape(aid) + (' <b class="degraded">failed</b>' if aid in failed
                                         else ""),
                     d["system_id"], d["rows"], _num(d["error_peak"], "m"),
                     _num(d["error_end"], "m"), html.escape(d["setpoints"]), sat,
                     "-" if d["stale_rate"] is None else f"{100 * d['stale_rate']:.1f} %",
                     _num(d["telemetry_gap"], "s")])
    return _table(rows, ["agent", "system", "rows", "error peak", "error at end",
                         "setpoints (periods)", "command beyond the limit",
                         "rate stale", "largest telemetry gap (transit)"])


def link_table(rec: FlightRecord) -> str:
    gaps = link_gaps(rec)
    rows = []
    for n, lk in rec.links.items():
        inb = int(lk.inbound.sum())
        span = float(lk.t.max() - lk.t.min()) if lk.t.size > 1 else 0.0
        rows.append([html.escape(n), inb, int(lk.t.size - inb),
                     _num(lk.t.size / span if span > 0 else None, "msg/s"),
                     _num(gaps.get(n), "s")])
    return _table(rows, ["tlog", "packets from the vehicle", "packets to it",
                         "mean rate (wall)", "largest telemetry gap (transit)"])


CSS = """
body { font-family: sans-serif; margin: 1.5em auto; max-width: 900px; color: #222; }
h1 { font-size: 1.4em; } h2 { font-size: 1.15em; margin-top: 1.6em; }
table { border-collapse: collapse; font-size: 0.85em; margin: 0.4em 0; }
td, th { border: 1px solid #ccc; padding: 2px 6px; text-align: left; vertical-align: top; }
th { background: #f0f0f0; }
img { max-width: 100%; border: 1px solid #ddd; }
.complete { color: #1a7f37; } .degraded { color: #b35900; } .incomplete { color: #c00; }
.note { color: #666; font-size: 0.85em; }
"""


def page(rec: FlightRecord, images: dict[str, bytes], skipped: dict[str, str]) -> str:
    state, _ = status_of(rec)
    title = f"Flight review: {rec.dir.name}"
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             f"<title>{html.escape(title)}</title>", f"<style>{CSS}</style></head><body>",
             f"<h1>{html.escape(title)} <span class=\"{state}\">({state})</span></h1>",
             f'<p class="note">log {html.escape(str(rec.dir))}; drawn by chua-mission review '
             f"{time.strftime('%Y-%m-%d %H:%M:%S')}</p>", "<h2>Headline</h2>", headline(rec)]
    if rec.notes:
        parts.append("<h3>What the log is missing</h3><ul>" + "".join(
            f"<li>{html.escape(n)}</li>" for n in rec.notes) + "</ul>")
    for stem, _, section in FIGURES:
        if stem in images:
            data = base64.b64encode(images[stem]).decode("ascii")
            parts.append(f'<h2 id="{stem}">{html.escape(section)}</h2>')
            parts.append(f'<img id="fig-{stem}" alt="{html.escape(section)}" '
                         f'src="data:image/png;base64,{data}">')
        if stem == "velocity" and rec.tracks:
            parts += ["<h3>Per agent</h3>", agent_table(rec)]
        if stem == "timeline" and rec.links:
            parts += ["<h3>Per link</h3>", link_table(rec)]
    if skipped:
        parts.append("<h2>Not drawn</h2><ul>" + "".join(
            f"<li>{html.escape(k)}: {html.escape(v)}</li>" for k, v in skipped.items())
            + "</ul>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


WHY_NOT = {"tracks": "no trajectory rows", "formation": "no formation errors in the rows",
           "reference": "no reference, rate or CHUA_RATE in the log",
           "velocity": "no commands in the rows", "timeline": "no events and no tlogs",
           "ideal": "no ideal.npz (only `demo` writes the ideal run)"}


def write_review(log_dir: str | Path, out: str | Path | None = None) -> Review:
    """Read ``log_dir``, write the page (default ``LOG_DIR/review.html``) and, beside it,
    ``<stem>-<figure>.png`` for every figure drawn."""
    t0 = time.perf_counter()
    rec = read_log(log_dir)
    t1 = time.perf_counter()
    out = Path(out) if out is not None else rec.dir / "review.html"
    out.parent.mkdir(parents=True, exist_ok=True)
    images: dict[str, bytes] = {}
    skipped: dict[str, str] = {}
    for stem, build, _ in FIGURES:
        fig = build(rec)
        if fig is None:
            skipped[stem] = WHY_NOT[stem]
            continue
        images[stem] = png_bytes(fig)
    t2 = time.perf_counter()
    review = Review(out, status=status_of(rec)[0], skipped=skipped)
    for stem, data in images.items():
        p = out.with_name(f"{out.stem}-{stem}.png")
        p.write_bytes(data)
        review.figures[stem] = p
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(page(rec, images, skipped))
    tmp.replace(out)
    review.seconds = {"read": t1 - t0, "draw": t2 - t1, "write": time.perf_counter() - t2}
    return review
