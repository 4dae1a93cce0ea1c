"""Phase 7, transit: the paper's laws, one control period at a time, until the goal.

Each period: the newest LOCAL_POSITION_NED of every vehicle is brought into the mission plane;
leader 1 steps its oscillator and schedule (it applies the rate it broadcast for this period);
every other leader applies eq:leader with the rate it received over the swarm network;
followers apply eq:follower_law; setpoints go out at once (leaders velocity, followers
acceleration or velocity + acceleration feedforward), the altitude held; then the period is
logged and leader 1 integrates the next period and broadcasts its rate. The rate goes to zero
at T_g; once every agent has stayed inside the area for ``settle_s`` (or at the horizon) the
transit ends.
"""

from __future__ import annotations

import asyncio
import gc
import math
import time

import numpy as np

from chua_mission.flight import commands as cmd
from chua_mission.flight.agents import GeneratingLeader, build_agents, drop_neighbour
from chua_mission.flight.reference import ReferenceGenerator
from chua_mission.flight.safety import fail, watch
from chua_mission.flight.setpoints import Tracking
from chua_mission.flight.state import K_ALT_D, K_ALT_P, K_ALT_V, Flight
from chua_mission.mavlink import frames
from chua_mission.mavlink.offboard import MASK_POS_VEL, MASK_POS_VEL_ACC


def build(f: Flight) -> None:
    """The agents, leader 1's on the endpoints read back from its autopilot."""
    m = f.mission
    p_s, p_goal = f.read_back
    ref = ReferenceGenerator(p_s, p_goal, m.oscillator, f.xi0, m.rate_params, m.dt, f.period)
    f.agents = build_agents(f.layout, m.sigma_array, m.rho_array, m.gains, ref,
                            f.settings.rate_timeout_s)


def apply_failure_policy(f: Flight, new: list[str]) -> str | None:
    """Vehicles ``new`` just failed. ``hold-all``: the reason to abort the transit.
    ``continue``: drop them from their neighbours' laws if the remaining leader graph stays
    connected and every follower component anchored (model.graphs.reduce_graphs), else the
    reason to abort."""
    names = ", ".join(f"{a} ({f.failed[a]})" for a in new)
    if f.settings.on_failure == "hold-all":
        return f"{names} failed: failure policy hold-all"
    from chua_mission.model.graphs import reduce_graphs

    lay, m = f.layout, f.mission
    fl = [lay.index_of[a] - 1 for a in f.failed if a in lay.leaders]
    ff = [(lay.cluster_of[a] - 1, lay.index_of[a] - 1) for a in f.failed if a in lay.followers]
    red = reduce_graphs(m.leader_graph, m.follower_graph, m.gamma_array, fl, ff)
    if not red.ok:
        return f"{names} failed and the rest cannot continue: {'; '.join(red.reasons)}"
    for a in new:
        f.provider.drop(a)
        for agent in f.agents.values():
            drop_neighbour(agent, a)
    f.event("continue-without", agents=new)
    f.say(f"{names} failed: the others continue without it (graphs still connected and "
          "anchored)")
    return None


DIVERGENCE_HOLD_S = 1.0  # s beyond the bound before the transit is aborted


def divergence_bound(f: Flight) -> float:
    """Formation error (m) beyond which the transit is aborted: ``[flight] abort_error_m``,
    else max(5 m, R_A / 2) (half the area's radius: an agent that far from its slot has left
    the formation; the paper's mission stays within 1.2 m, its SITL short mission 3 m). The
    loop raises it to 1.5 x the error at the transit's first period + 1 m (a perturbed start
    is a transient, not a divergence)."""
    if f.settings.abort_error_m > 0:
        return f.settings.abort_error_m
    return max(5.0, 0.5 * f.mission.R_A)


async def transit(f: Flight) -> None:
    f.phase = "transit"
    build(f)
    # the loop allocates many short-lived objects and no reference cycles: move what exists
    # out of the collector's way and collect rarely, so no collection pause lands between
    # telemetry and setpoints (restored after the transit)
    gc_threshold = gc.get_threshold()
    gc.collect()
    gc.freeze()
    gc.set_threshold(100_000, 50, 100)
    try:
        await _loop(f)
    finally:
        gc.set_threshold(*gc_threshold)
        gc.unfreeze()
    f.phase = "settle"


async def _loop(f: Flight) -> None:
    m, lay, net = f.mission, f.layout, f.net
    ids = lay.agents  # leaders first, then followers
    nl, n = len(lay.leaders), len(lay.agents)
    gl_id = lay.generating_leader
    gl: GeneratingLeader = f.agents[gl_id]  # type: ignore[assignment]
    others = [(lid, f.agents[lid]) for lid in lay.leaders[1:]]
    followers = [(fid, f.agents[fid]) for fid in lay.followers]
    links = [f.links[a] for a in ids]
    sids = [lk.system_id for lk in links]
    offs = np.array([[*f.frames[a].offset, f.frames[a].up] for a in ids])  # (n, 3)
    sigma = m.sigma_array  # (N_L, 2)
    lead_of = np.array([lay.cluster_of[x] - 1 for x in lay.followers], dtype=int)
    rho_of = m.rho_array[[lay.index_of[x] - 1 for x in lay.followers]]  # (F_total, 2)
    ff = np.array([f.spec[x].profile.acceleration_as_velocity_feedforward
                   for x in lay.followers])
    goal = f.read_back[1]
    RA2 = m.R_A ** 2
    horizon = f.settings.max_time_s or m.T
    alt = f.world.altitude
    f.t0_ms = f.vehicle_time_ms()
    f.t0_wall = time.monotonic()
    f.t = 0.0
    sample = gl.start_rate()
    net.send(sample)
    settled_since: float | None = None
    f.say(f"transit started: {len(f.active())} agents, {f.settings.rate_hz:g} Hz, "
          f"{'lockstep' if f.lockstep else 'real time'}")
    active = f.active()
    sends_all = len(active) == n
    kinds = ["velocity"] * nl + ["velocity+acceleration" if x else "acceleration" for x in ff]
    # tracking: every agent; tracking-leaders: leaders only (followers keep the paper's)
    trk = [f.spec[a].profile.setpoints == "tracking"
           or (j < nl and f.spec[a].profile.setpoints == "tracking-leaders")
           for j, a in enumerate(ids)]
    tracker = Tracking(nl, f.period) if any(trk) else None
    for j, t_ in enumerate(trk):
        if t_:
            kinds[j] = "position+velocity" if j < nl else "position+velocity+acceleration"
    bound = divergence_bound(f)
    over_since: float | None = None
    ticks0 = f.counters["ticks"]
    last_tel = np.zeros((n, 6))  # the last finite telemetry of each vehicle (NED)
    while True:
        if not f.lockstep:
            # real time: the reference and the rate advance with elapsed time, not one nominal
            # period per tick (a late tick would otherwise slow the mission clock down)
            while sample.time < f.t - 0.5 * f.period:
                sample = gl.advance(f.period)
                f.counters["reference_catch_up"] += 1
        f.period_starts.append(time.perf_counter())
        t_start_mono = time.monotonic()
        f.gate.snapshot(ids)
        # the newest telemetry this period uses arrived at (monotonic clock of the links)
        last_arrival = max(lk.telemetry.local_at for lk in links)
        tel = np.array([(lo.x, lo.y, lo.z, lo.vx, lo.vy, lo.vz)
                        for lo in (lk.telemetry.local for lk in links)])  # (n, 6) NED
        finite = np.isfinite(tel)
        if not finite.all():  # never let a NaN into the laws: fail the vehicle, reuse its last
            for j in np.flatnonzero(~finite.all(axis=1)):
                if ids[j] in active and ids[j] not in f.failed:
                    fail(f, ids[j], "implausible telemetry: non-finite LOCAL_POSITION_NED")
            tel = np.where(finite, tel, last_tel)
        last_tel = tel
        P = frames.ned_to_enu(tel[:, :3]) + offs  # (n, 3) mission frame, up above origin
        V = frames.ned_to_enu(tel[:, 3:])  # (n, 3)
        pos = dict(zip(ids, P[:, :2], strict=True))
        vel2 = dict(zip(ids, V[:, :2], strict=True))
        r = gl.reference_position.copy()
        s = gl.s
        sdot_point = gl.point_rate()
        # leader 1 applies the rate it broadcast for this period
        c1 = gl.step(f.provider.own_position(gl_id, pos),
                     f.provider.leader_relations(gl_id, pos), sample.sdot)
        await net.wait_delivered()
        lc = [c1] + [a.step(f.t, f.provider.leader_relations(lid, pos)) for lid, a in others]
        fa = [a.step(f.provider.follower_relations(fid, pos, vel2)).acceleration
              for fid, a in followers]
        CMD = np.array([c.velocity for c in lc] + fa)  # (n, 2)
        # formation errors (for the log and the metrics; no agent sees them)
        E = np.empty((n, 2))
        E[:nl] = P[:nl, :2] - r - sigma
        E[nl:] = P[nl:, :2] - P[lead_of, :2] - rho_of
        en = np.hypot(E[:, 0], E[:, 1])
        lerr, ferr = float(en[:nl].max()), float(en[nl:].max()) if n > nl else 0.0
        d2 = np.sum((P[:, :2] - goal) ** 2, axis=1)
        inside = bool(np.all(d2 <= RA2))
        # divergence guard: an agent beyond the bound for DIVERGENCE_HOLD_S aborts the transit
        if f.counters["ticks"] == ticks0:  # the start's own error is no divergence: a stable
            bound = max(bound, 1.5 * float(en.max()) + 1.0)  # loop only shrinks it
        live = en if sends_all else np.where([a in active for a in ids], en, 0.0)
        worst = int(np.argmax(live))  # failed vehicles hold where they are: not counted
        if live[worst] > bound:
            over_since = f.t if over_since is None else over_since
            if f.t - over_since >= DIVERGENCE_HOLD_S:
                f.aborted = (f"{ids[worst]} formation error {en[worst]:.3g} m beyond the "
                             f"divergence bound {bound:.3g} m for {DIVERGENCE_HOLD_S:g} s")
                f.event("abort", reason=f.aborted, errors=dict(zip(ids, en.tolist(), strict=True)))
                f.say(f"ABORT: {f.aborted}: every vehicle holds")
                break
        else:
            over_since = None
        # setpoints: horizontal from the laws, vertical holding the altitude (ENU -> NED)
        ez = alt - P[:, 2]
        SP = np.empty((n, 3))
        SP[:, :2] = CMD
        SP[:nl, 2] = K_ALT_V * ez[:nl]  # leaders: velocity up
        SP[nl:, 2] = K_ALT_P * ez[nl:] - K_ALT_D * V[nl:, 2]  # followers: acceleration up
        SPN = frames.enu_to_ned(SP).tolist()
        VTN = None
        if ff.any():
            VT = np.empty((n - nl, 3))
            VT[:, :2] = V[nl:, :2] + CMD[nl:] * f.period
            VT[:, 2] = K_ALT_V * ez[nl:]
            VTN = frames.enu_to_ned(VT).tolist()
        if tracker is not None:
            XT, WT = tracker.step(P[:, :2], V[:, :2], CMD)  # (n, 2) virtual targets
            PT = np.empty((n, 3))
            PT[:, :2] = XT - offs[:, :2]
            PT[:, 2] = alt - offs[:, 2]
            PTN = frames.enu_to_ned(PT).tolist()
            WT3 = np.zeros((n, 3))
            WT3[:, :2] = WT
            WTN = frames.enu_to_ned(WT3).tolist()
            AT3 = np.zeros((n, 3))
            AT3[nl:, :2] = CMD[nl:]
            ATN = frames.enu_to_ned(AT3).tolist()
        ms = f.ms()
        fut = f.gate.arm(active)
        for j in range(n):
            if not sends_all and ids[j] not in active:
                continue
            if trk[j]:
                if j < nl:
                    links[j].send_setpoint(ms, MASK_POS_VEL, pos=PTN[j], vel=WTN[j])
                else:
                    links[j].send_setpoint(ms, MASK_POS_VEL_ACC, pos=PTN[j], vel=WTN[j],
                                           acc=ATN[j])
            elif j < nl:
                links[j].send_setpoint(ms, cmd.MASK_VELOCITY, vel=SPN[j])
            elif ff[j - nl]:
                links[j].send_setpoint(ms, cmd.MASK_VELOCITY_ACCELERATION, vel=VTN[j - nl],
                                       acc=SPN[j])
            else:
                links[j].send_setpoint(ms, cmd.MASK_ACCELERATION, acc=SPN[j])
        f.counters["setpoints"] += len(active)
        t_sent = time.monotonic()
        f.latency.append(t_sent - last_arrival)
        f.wake.append(t_start_mono - last_arrival)
        # log (after the setpoints are out)
        _log_period(f, ids, sids, nl, lc, kinds, P, V, CMD, E, en)
        R = f.rows
        R["t"].append(f.t)
        R["s"].append(s)
        R["sdot"].append(sdot_point)
        R["leader_err"].append(lerr)
        R["follower_err"].append(ferr)
        R["all_inside"].append(inside)
        f.rate_now = sample.sdot
        f.progress = s / gl._reference.D
        if gl.T_g is not None and f.T_g is None:
            f.T_g = gl.T_g
            f.event("arrived", T_g=gl.T_g)
            f.say(f"reference reached the goal at T_g = {gl.T_g:.2f} s: rate zero")
        if f.status_cb is not None:
            f.status_cb(f)
        # leader 1 integrates the coming period and broadcasts its rate
        sample = gl.advance(f.period)
        f.counters["ticks"] += 1
        # stop?
        t = f.t
        if f.T_g is not None and inside:
            settled_since = t if settled_since is None else settled_since
        else:
            settled_since = None
        if t + f.period > horizon + 1e-9:
            break
        if (not f.horizon and settled_since is not None
                and t - settled_since >= f.settings.settle_s):
            f.say(f"every agent inside the area for {f.settings.settle_s:g} s")
            break
        net.send(sample)
        await f.wait_fresh(fut)
        if not f.lockstep:
            # real time: the period starts when every vehicle has reported since the last
            # one (telemetry streams at the control rate), or 1.5 periods after the last
            # setpoints; telemetry faster than twice the rate does not speed it up
            early = f.period_starts[-1] + 0.5 * f.period - time.perf_counter()
            if early > 0:
                await asyncio.sleep(early)
        f.update_time()
        watch(f)
        if len(f.failed) != n - len(active):
            new = sorted(set(active) - f.active())
            active = f.active()
            sends_all = len(active) == n
            why = apply_failure_policy(f, new)
            if why is not None:
                f.aborted = why
                f.event("abort", reason=why)
                f.say(f"ABORT: {why}: every vehicle holds")
                break


def _log_period(f: Flight, ids, sids, nl, lc, kinds, P, V, CMD, E, en) -> None:
    """One trajectory row per agent; rate-stale transitions of the leaders as events."""
    Pl, Vl, Cl, El = P.tolist(), V.tolist(), CMD.tolist(), E.tolist()
    t = f.t
    rows = []
    for j, aid in enumerate(ids):
        st = f.status[aid]
        flags = st.flags
        rate = ""
        if j < nl:
            c = lc[j]
            rate = "%.6f" % c.sdot_applied  # noqa: UP031
            if c.rate_stale:
                f.counters["rate_stale_periods"] += 1
            if c.rate_stale != ("rate-stale" in flags):
                if c.rate_stale:
                    flags.add("rate-stale")
                    f.event("rate-stale", agent=aid, last_seq=f.net.seen.get(aid))
                    f.say(f"{aid}: rate stale: feedforward dropped to zero")
                else:
                    flags.discard("rate-stale")
                    f.event("rate-restored", agent=aid)
        st.error = en[j]
        st.speed = math.hypot(Vl[j][0], Vl[j][1])
        p, v, c_, e = Pl[j], Vl[j], Cl[j], El[j]
        rows.append((t, aid, sids[j], p[0], p[1], p[2], v[0], v[1], kinds[j], c_[0], c_[1],
                     e[0], e[1], rate, "|".join(sorted(flags)) if flags else ""))
    f.log.trajectory_rows(rows)
