"""Phase 3, check: ``chua-mission check`` of the mission on every profile of the fleet.

An infeasible mission is refused, naming the failed checks, unless the flight is forced; a
forced flight is logged and its summary says so.
"""

from __future__ import annotations

from chua_mission.flight.ground.state import Flight, FlightRefused


def check(f: Flight) -> None:
    if not f.run_check:
        f.event("check", status="skipped")
        return
    from chua_mission.check import run_check

    profiles = {a.profile.name: a.profile for a in f.fleet.agents}
    for prof in profiles.values():
        f.say(f"checking the mission on {prof.name} ...")
        report = run_check(f.mission, prof, trials=f.check_trials, rate_hz=f.settings.rate_hz,
                           radio=f.fleet.radio)
        fails = [f"{r.name} ({r.run}): {r.value:.4g} {r.unit} vs {r.limit:.4g}"
                 for r in report.failures]
        f.event("check", profile=prof.name, ok=report.ok, failures=fails,
                forced=f.force and not report.ok)
        if not report.ok:
            if not f.force:
                raise FlightRefused(
                    f"the mission fails `chua-mission check` on {prof.name}: "
                    + "; ".join(fails[:3]) + ("; ..." if len(fails) > 3 else "")
                    + " (pass --force to fly anyway)")
            f.forced = True
            f.say(f"WARNING: the mission fails the check on {prof.name} "
                  f"({len(fails)} failures); flying anyway (--force, logged)")
