"""Phase 3, check: ``chua-mission check`` of the mission on every profile of the fleet.

An infeasible mission is refused, naming the failed checks, unless the flight is forced; a
forced flight is logged and its summary says so. Over impaired vehicle links (``fly
--impair`` in real time) the check runs at the radio's latency too: the profile's plus the
delay both ways (telemetry in, setpoints out), and with the radio-blackout row. Ten
ArduCopter SITL followers flown over ``delay=40ms,jitter=20ms`` with 10 % burst loss diverged
twice, which the check passes at the profile's 20 ms and refuses at 100 ms.
"""

from __future__ import annotations

from chua_mission.flight.ground.state import Flight, FlightRefused


def check(f: Flight) -> None:
    if not f.run_check:
        f.event("check", status="skipped")
        return
    from chua_mission.check import run_check

    profiles = {a.profile.name: a.profile for a in f.fleet.agents}
    impaired = f.impair if f.impair_links else None  # the vehicle links' impairment
    for prof in profiles.values():
        latency = None if impaired is None else prof.latency_s + 2.0 * impaired.delay_s
        f.say(f"checking the mission on {prof.name}"
              + ("" if impaired is None else
                 f" at the radio's latency, {latency * 1e3:.0f} ms")
              + " ...")
        report = run_check(f.mission, prof, trials=f.check_trials, rate_hz=f.settings.rate_hz,
                           latency_s=latency, radio=f.fleet.radio, impair=impaired)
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
