"""Benchmark of `chua-mission review` on a large log: 30 vehicles, 200 s at 50 Hz.

Writes a synthetic log of the paper's 30-agent mission with the flight's own writer
(:class:`~chua_mission.flight.log.FlightLog`): 300 000 trajectory rows, one tlog per vehicle
(LOCAL_POSITION_NED in and SET_POSITION_TARGET_LOCAL_NED out at 50 Hz, HEARTBEAT at 1 Hz:
about 20 000 packets each), the CHUA_RATE tlog (10 000 signed-size frames), events and a
summary. Then prints the time to read it (target: a few seconds), to draw each figure and to
write the whole page, and the sizes.

    python benchmarks/bench_review.py [--keep DIR] [--seconds 200] [--rate 50]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from chua_mission.flight.log import FlightLog
from chua_mission.mavlink.dialect import new_codec
from chua_mission.mission import load_mission

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "missions" / "paper-30.toml"


def write_log(d: Path, seconds: float, rate: float) -> None:
    m = load_mission(MISSION)
    log = FlightLog(d, MISSION)
    goal = m.goal_array
    p_s = goal + m.D * np.array([1.0, 0.0])
    u = (goal - p_s) / m.D
    nl, nf = m.n_clusters, m.n_followers
    ids = [f"L{i + 1}" for i in range(nl)] + [f"F{i + 1}.{ell + 1}" for i in range(nl)
                                              for ell in range(nf)]
    offs = np.array([*m.sigma_array] + [m.sigma_array[i] + m.rho_array[ell]
                                        for i in range(nl) for ell in range(nf)])
    n, dt = len(ids), 1.0 / rate
    K = int(round(seconds * rate)) + 1
    rng = np.random.default_rng(1)
    t = np.arange(K) * dt
    sdot = np.clip(m.v0 * (1 + 0.4 * np.sin(t / 7.0)), 0, None)
    s = np.minimum(np.cumsum(sdot) * dt, m.D)
    err0 = rng.normal(0, 1.0, (n, 2))
    w0 = time.time()
    log.event(None, "connected", agent="L1", system_id=1)
    log.event(None, "endpoints", uploaded=[p_s.tolist(), goal.tolist()],
              read_back=[p_s.tolist(), goal.tolist()])
    log.event(None, "offboard", vehicles=ids)
    log.event(0.0, "transit", agents=ids)
    log.event(0.0, "divergence-bound", bound_m=27.5)
    codec = new_codec(245, 190)  # the ground station
    l1 = new_codec(1, 1)  # leader 1 sends the rate
    rate_log = log.tlog("swarm-rate")
    sp = codec.set_position_target_local_ned_encode(0, 1, 1, 1, 0, 0, 0, 0, 1, 1, 0, 0, 0, 0,
                                                    0, 0).pack(codec)
    hb = codec.heartbeat_encode(6, 12, 0, 0, 0).pack(codec)
    tls = []
    for k, aid in enumerate(ids):
        vc = new_codec(k + 1, 1)
        lp = vc.local_position_ned_encode(0, 1, 2, 3, 4, 5, 6).pack(vc)
        vhb = vc.heartbeat_encode(2, 12, 0, 0, 0).pack(vc)
        tls.append((log.tlog(f"{aid}-sys{k + 1}"), lp, vhb))
    t0 = time.perf_counter()
    for j in range(K):
        r = p_s + s[j] * u
        decay = np.exp(-t[j] / 20.0)
        P = r + offs + err0 * decay  # (n, 2)
        V = sdot[j] * u - err0 * decay / 20.0
        rows = [(t[j], aid, k + 1, P[k, 0], P[k, 1], 10.0, V[k, 0], V[k, 1],
                 "velocity" if k < nl else "acceleration", V[k, 0], V[k, 1],
                 err0[k, 0] * decay, err0[k, 1] * decay,
                 "%.6f" % sdot[j] if k < nl else "", "")  # noqa: UP031 - as the runner writes
                for k, aid in enumerate(ids)]
        log.trajectory_rows(rows)
        wall = w0 + j * dt
        rate_log.write(l1.chua_rate_encode(int(t[j] * 1e6), j, float(sdot[j]), 0,
                                           1).pack(l1), wall)
        for tl, lp, vhb in tls:
            tl.write(lp, wall)
            tl.write(sp, wall + 0.001)
            if j % int(rate) == 0:
                tl.write(vhb, wall)
                tl.write(hb, wall)
    log.event(None, "hold", errors=[])
    log.write_summary({"complete": True, "degraded": [], "error": None, "mission": m.name,
                       "fleet": "synthetic", "clock": "lockstep", "rate_hz": rate,
                       "metrics": {"T_A": None, "T_g": None}, "failed_vehicles": {},
                       "duration_s": seconds})
    log.close()
    print(f"wrote the log in {time.perf_counter() - t0:.1f} s: {n} agents, {K} periods")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", default=None, metavar="DIR", help="write the log here and keep it")
    ap.add_argument("--seconds", type=float, default=200.0)
    ap.add_argument("--rate", type=float, default=50.0)
    args = ap.parse_args()
    from chua_mission.report import review as R
    from chua_mission.report.flightlog import read_log
    from chua_mission.report.page import png_bytes, write_review

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(args.keep) if args.keep else Path(tmp) / "log"
        write_log(d, args.seconds, args.rate)
        size = sum(p.stat().st_size for p in d.rglob("*") if p.is_file())
        rows = (d / "trajectory.csv").read_text().count("\n") - 1
        print(f"log: {size / 1e6:.1f} MB, {rows} trajectory rows, "
              f"{len(list((d / 'links').glob('*.tlog')))} tlogs; load average "
              f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
        read_log(d)  # warm (imports, the dialect module)
        t0, c0 = time.perf_counter(), time.process_time()
        rec = read_log(d)
        assert rec.rate_sent is not None and rec.rate_sent["t"].size == rec.tracks["L1"].t.size
        print(f"read_log: {time.perf_counter() - t0:.2f} s wall, "
              f"{time.process_time() - c0:.2f} s CPU (target: a few seconds)")
        t0, c0 = time.perf_counter(), time.process_time()
        read_log(d, links=False)
        print(f"  without the tlogs: {time.perf_counter() - t0:.2f} s wall, "
              f"{time.process_time() - c0:.2f} s CPU")
        for stem, build, _ in R.FIGURES:
            t0 = time.perf_counter()
            fig = build(rec)
            t1 = time.perf_counter()
            if fig is None:
                print(f"  {stem:10s} not drawn")
                continue
            data = png_bytes(fig)
            print(f"  {stem:10s} built {t1 - t0:.2f} s, rendered {time.perf_counter() - t1:.2f} s"
                  f", {len(data) / 1e3:.0f} kB")
        t0, c0 = time.perf_counter(), time.process_time()
        r = write_review(d, Path(tmp) / "review.html")
        print(f"write_review (read, draw, write the page): {time.perf_counter() - t0:.2f} s "
              f"wall, {time.process_time() - c0:.2f} s CPU "
              f"({', '.join(f'{k} {v:.2f} s' for k, v in r.seconds.items())}); page "
              f"{r.html.stat().st_size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
