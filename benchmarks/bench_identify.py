"""Runtime of the response fit (``chua-mission identify``'s last step) and of one model run.

Run: PYTHONPATH=src python benchmarks/bench_identify.py [--repeat R]
Prints wall-clock and process CPU seconds for fit_response on the shipped step-test data of
each identified profile (the dead-time grid with Levenberg-Marquardt at each point) and for
one simulation of the 23 s step test at 50 Hz.
"""

from __future__ import annotations

import argparse
import platform
from pathlib import Path

from chua_mission.model.identify import FIT_DT, fit_response, parse_steps
from chua_mission.model.response import simulate
from chua_mission.profiles import resolve_profile
from timing import timed

VEHICLES = Path(__file__).resolve().parents[1] / "vehicles"



def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    print(f"python {platform.python_version()} on {platform.machine()}")
    for name in ("px4-sih", "arducopter-sitl"):
        prof = resolve_profile(name)
        series = parse_steps((VEHICLES / prof.response_data).read_text())
        fixed = {k: getattr(prof.response, k) for k in ("drag_per_s", "acc_max", "jerk_max")
                 if k not in prof.response_free}
        w, c = timed(lambda s=series, f=prof.response_free, x=fixed: fit_response(s, f, x),
                     args.repeat)
        print(f"{name}: fit_response ({len(prof.response_free)} free + dead time, "
              f"{series.t.size} samples): {w:.2f} s wall, {c:.2f} s CPU")
        sp = series.setpoints(FIT_DT)
        P = prof.response.as_vector()[None]
        w, c = timed(lambda P=P, sp=sp: simulate(P, sp, 0.0), max(3, args.repeat))
        print(f"{name}: one simulation ({sp.vsp.size} steps): {w * 1e3:.1f} ms wall, "
              f"{c * 1e3:.1f} ms CPU")


if __name__ == "__main__":
    main()
