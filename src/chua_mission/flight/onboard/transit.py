"""The transit of one agent of a distributed flight (``chua-mission agent``), period by
period: the module docstring of :mod:`chua_mission.flight.onboard.agent` describes the steps."""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np

from chua_mission.flight.control.agents import Leader
from chua_mission.flight.control.setpoints import Outputs, mission_states
from chua_mission.flight.swarm.wire import (
    HOLD,
    START,
    STATE_NEIGHBOUR_LOST,
    STATE_RATE_STALE,
    STOP,
)
from chua_mission.flight.vehicle import commands as cmd

if TYPE_CHECKING:
    from chua_mission.flight.onboard.agent import OnboardAgent


async def transit(a: OnboardAgent) -> None:
    f, aid, c, hood = a.f, a.aid, a.control, a.hood
    f.phase = "transit"
    link = f.links[aid]
    fr = f.frames[aid]
    offs = np.array([[*fr.offset, fr.up]])
    out = Outputs([aid], 1 if a.is_leader else 0, f.spec, offs, f.world.altitude,
                  f.period, f.settings.delay_compensation)
    horizon = f.settings.max_time_s or f.mission.T
    if f.lockstep:  # the first period uses the sample of the START's time
        f.t0_ms = c.t0_ms
        await link.wait_for(lambda t: t.local is not None
                            and t.local.time_boot_ms >= c.t0_ms, 5.0,
                            f"LOCAL_POSITION_NED of the START time {c.t0_ms} ms")
    gl = a.agent if a.is_gl else None
    sample = None
    if gl is not None:
        sample = gl.start_rate()
        a._send_rate(sample)
    f.say(f"{aid}: transit started ({'lockstep' if f.lockstep else 'real time'}, "
          f"{f.settings.rate_hz:g} Hz)")
    look = None
    if f.settings.delay_compensation:  # the laws get the states predicted over the delay
        from chua_mission.flight.control.compensation import AgentLookahead

        look = AgentLookahead(aid, hood.nbrs, set(f.layout.leaders), f.spec,
                              f.settings.rate_hz)

    def measured(P: np.ndarray, V: np.ndarray, t_valid: float, k: int):
        pos, vel = hood.measured(P[0, :2], V[0, :2], t_valid, k)
        return (pos, vel) if look is None else look.predict(pos, vel, hood, hood.used)
    last_cmd, last_sdot, flags = (math.nan, math.nan), math.nan, 0
    used = (-1, -1)
    k = 0
    period_start = time.perf_counter()
    while True:
        # real time: no faster than twice the rate whatever the telemetry does
        earliest = 0.0 if f.lockstep else period_start + 0.5 * f.period
        if k > 0 and not await a._own_sample(used, earliest):
            a.counters["late_periods"] += 1
            if time.monotonic() - link.telemetry.local_at > f.settings.telemetry_timeout_s:
                await a._hold("own autopilot's telemetry stale")
                return
        period_start = time.perf_counter()
        lo = link.telemetry.local
        used = (link.local_count, lo.time_boot_ms)
        a.k = k
        if f.lockstep:
            a.t = (lo.time_boot_ms - c.t0_ms) / 1000.0
            t_valid = a.t
        else:
            a.t = a.clock()
            t_valid = a.t - (time.monotonic() - link.telemetry.local_at)
            if gl is not None:  # the reference advances with elapsed time
                while sample.time < a.t - 0.5 * f.period:
                    sample = gl.advance(f.period)
                    a._send_rate(sample)
        f.t = a.t
        tel = np.array([[lo.x, lo.y, lo.z, lo.vx, lo.vy, lo.vz]], dtype=float)
        if not np.isfinite(tel).all():
            await a._hold("implausible telemetry: non-finite LOCAL_POSITION_NED")
            return
        why = _left_our_control(a)
        if why is not None:  # a failsafe, a pilot, or the station's hold after its STOP
            await a._until_control(0.3)
            if a.control.command == STOP:
                a.outcome = "stopped by the ground station"
                f.event("stop")
                return
            await a._hold(why)
            return
        P, V = mission_states(tel, offs)
        a.last = (P[0].copy(), V[0].copy())
        a.sock.send(a.sender.pack_state(t_valid, k, P[0, :2], P[0, 2], V[0, :2],
                                              last_cmd, last_sdot, flags), a.to)
        a.counters["states_sent"] += 1
        if f.lockstep:
            leader = isinstance(a.agent, Leader)

            def ready(k=k, leader=leader) -> bool:
                return hood.ready(k, a.agent.last_rate if leader else None, leader)
            await hood.wait(ready, a.changed, lambda: a.control.command != START)
            if hood.imp:
                hood.release(t_valid)
            for r in hood.due_rates(k):
                if leader:
                    a.agent.receive(r)
        ctl = a.control
        if ctl.command == STOP:
            a.outcome = "stopped by the ground station"
            f.event("stop")
            f.say(f"{aid}: STOP from the ground station at t = {a.t:.2f} s")
            return
        if ctl.command == HOLD:
            await a._hold("HOLD from the ground station")
            return
        stale = hood.stale(t_valid, f.settings.neighbour_timeout_s)
        if stale:
            why = a._policy(stale, t_valid)
            if why is not None:
                await a._hold(why)
                return
            flags |= STATE_NEIGHBOUR_LOST
        agent = a.agent
        carried = None  # a follower's setpoint: the measured velocity (Outputs.send)
        if hood.unheard():  # real time, the first periods: a neighbour's first state is
            command = np.zeros(2)  # still on its way; hold still until every one is heard
            a.counters["unheard_periods"] += 1
        elif gl is not None:
            pos, vel = measured(P, V, t_valid, k)
            cm = gl.step(f.provider.own_position(aid, pos),
                         f.provider.leader_relations(aid, pos), sample.sdot)
            command, last_sdot = cm.velocity, cm.sdot_applied
        elif isinstance(agent, Leader):
            pos, vel = measured(P, V, t_valid, k)
            cm = agent.step(a.t, f.provider.leader_relations(aid, pos))
            command, last_sdot = cm.velocity, cm.sdot_applied
            if cm.rate_stale:
                a.counters["rate_stale_periods"] += 1
                flags |= STATE_RATE_STALE
            else:
                flags &= ~STATE_RATE_STALE
        else:
            pos, vel = measured(P, V, t_valid, k)
            command = agent.step(f.provider.follower_relations(aid, pos, vel)).acceleration
            if look is not None:  # the setpoint carries the predicted velocity
                carried = np.asarray(vel[aid], dtype=float).reshape(1, 2)
        CMD = np.asarray(command, dtype=float).reshape(1, 2)
        if look is not None:
            look.sent(CMD[0])
        out.send([link], P, V, CMD, f.ms(), carried=carried,
                 now=None if f.lockstep else a.t)
        last_cmd = (float(CMD[0, 0]), float(CMD[0, 1]))
        f.log.trajectory_rows([(a.t, aid, a.sid, P[0, 0], P[0, 1], P[0, 2], V[0, 0],
                                V[0, 1], out.kinds[0], CMD[0, 0], CMD[0, 1], math.nan,
                                math.nan, "" if math.isnan(last_sdot) else
                                "%.6f" % last_sdot, "")])  # noqa: UP031
        if gl is not None:
            sample = gl.advance(f.period)
        a.counters["periods"] += 1
        k += 1
        if a.t + f.period > horizon + 1e-9:
            await a._horizon()
            return
        if gl is not None:
            a._send_rate(sample)


def _left_our_control(a: OnboardAgent) -> str | None:
    """Why the own vehicle no longer follows this agent's setpoints (disarmed, or out of
    OFFBOARD / GUIDED), else None."""
    f = a.f
    tel = f.links[a.aid].telemetry
    if not tel.armed:
        return "own vehicle disarmed in flight"
    want = cmd.offboard_mode(f.flavour[a.aid])
    if tel.custom_mode != want:
        return f"own vehicle left offboard (custom_mode {tel.custom_mode:#x})"
    return None
