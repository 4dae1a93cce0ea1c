"""Phase 8, finish: every vehicle to hold (or land, if asked), and the flight's summary.

Vehicles that already failed (their failsafe was sent) get the command without waiting for the
answer; the others with the command's retries. The summary is what ``summary.json`` holds: the
paper's metrics of the flown trajectory, the failed vehicles, the swarm network's filter
counters and the timing percentiles.
"""

from __future__ import annotations

import asyncio
import contextlib
from types import SimpleNamespace
from typing import Any

import numpy as np

from chua_mission.flight.ground.state import Flight
from chua_mission.flight.phase import Phase
from chua_mission.flight.vehicle.connection import impairment as link_impairment


async def finish(f: Flight) -> None:
    """Hold every vehicle, then land if asked."""
    mode = "land" if f.land else "hold"
    f.phase = f.phase.to(Phase(mode))
    if not f.flavour:  # no vehicle ever answered: there is nothing to send anywhere
        f.event(mode, errors=[], vehicles=[])
        f.say(f"no vehicle was connected: none sent to {mode}")
        return
    for a in f.failed:
        f.vehicles[a].send_mode(mode)
    res = await asyncio.gather(*[f.vehicles[a].set_mode(mode) for a in f.links
                                 if a in f.flavour and a not in f.failed],
                               return_exceptions=True)
    errs = [str(r) for r in res if isinstance(r, BaseException)]
    f.event(mode, errors=errs)
    f.say(f"every vehicle sent to {mode}" + (f" ({len(errs)} failed)" if errs else ""))


async def emergency_stop(f: Flight) -> None:
    with contextlib.suppress(BaseException):
        await asyncio.wait_for(finish(f), 10.0)


def summary(f: Flight, complete: bool, error: str | None = None) -> dict[str, Any]:
    from chua_mission.model.simulation import run_metrics

    m = f.mission
    metrics: dict[str, Any] = {}
    if f.rows["t"]:
        res = SimpleNamespace(
            t=np.array(f.rows["t"]), s=np.array([f.rows["s"]]),
            sdot=np.array([f.rows["sdot"]]),
            leader_err=np.array([f.rows["leader_err"]]),
            follower_err=np.array([f.rows["follower_err"]]),
            all_inside=np.array([f.rows["all_inside"]]), n_runs=1,
            D=float(np.linalg.norm(f.read_back[1] - f.read_back[0])), R_A=m.R_A,
            dt=f.period)
        metrics = {k: (bool(v[0]) if v.dtype == bool else
                       (None if np.isnan(v[0]) else float(v[0])))
                   for k, v in run_metrics(res).items()}
    lat = np.array(f.latency) * 1e3
    per = np.diff(np.array(f.period_starts)) * 1e3 if len(f.period_starts) > 2 \
        else np.array([])
    degraded = degradations(f)
    return {
        "complete": complete and not degraded,
        "degraded": degraded,
        "error": error,
        "mission": m.name,
        "fleet": f.fleet.name,
        "clock": "lockstep" if f.lockstep else f.clock.summary_name,
        # vehicle s per wall s over the transit, from the vehicles' time_boot_ms (real time)
        "realtime_factor": None if f.lockstep else _rounded(f.clock.realtime_factor()),
        "speed": f.clock.speed,
        "rate_hz": f.settings.rate_hz,
        "forced": f.forced,
        "metrics": metrics,
        "failed_vehicles": f.failed,
        "rate_filter": f.net.filter_counters() if f.net is not None else {},
        "counters": f.counters,
        "impairment": impairment(f),
        "older_telemetry": {aid: lk.older_samples for aid, lk in f.links.items()
                            if getattr(lk, "older_samples", 0)},
        "latency_ms": pct(lat),
        "wakeup_ms": pct(np.array(f.wake) * 1e3),
        "period_ms": pct(per),
        "period_jitter_ms": pct(np.abs(per - 1e3 * f.period)),
        "endpoints_read_back": None if f.read_back is None else
        [list(map(float, p)) for p in f.read_back],
        "duration_s": f.rows["t"][-1] if f.rows["t"] else 0.0,
    }


def impairment(f: Flight) -> dict[str, Any] | None:
    """The links' impairment as asked for and what it did (None: clean links)."""
    return link_impairment(f.impair, f.net, f.links if f.impair_links else None,
                           f.impair_report)


RATE_STALE_DEGRADED_S = 0.5  # s of leader-time without the rate that makes a flight degraded


def degradations(f: Flight) -> list[str]:
    """Why the flight, even if it reached the goal, did not fly as planned (empty: it did)."""
    out = []
    if f.aborted:
        out.append(f"{f.aborted_in} aborted: {f.aborted}")
    for aid, why in f.failed.items():
        out.append(f"{f.who(aid)} failed: {why}")
    stale_s = f.counters["rate_stale_periods"] * f.period
    if stale_s > RATE_STALE_DEGRADED_S:
        out.append(f"leaders flew {stale_s:.2f} s (leader-seconds) without the rate (stale "
                   f"beyond {f.settings.rate_timeout_s:g} s): feedforward dropped")
    if f.forced:
        out.append("flown with --force although `chua-mission check` failed")
    return out


def _rounded(x: float | None) -> float | None:
    return None if x is None else round(float(x), 4)


def pct(a: np.ndarray) -> dict[str, float | None]:
    if a.size == 0:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max()), "n": int(a.size)}
