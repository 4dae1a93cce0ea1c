"""From the laws' commands to the setpoint messages each autopilot gets (one implementation for
the centralised runner, which sends every vehicle's, and for ``chua-mission agent``, which
sends its own vehicle's).

Per agent, by its profile's ``[offboard] setpoints``:

- ``paper``: leaders a velocity (eq:leader), followers an acceleration (eq:follower_law), or,
  where the profile says ``acceleration_as_velocity_feedforward``, the velocity one period
  ahead with the acceleration as feedforward;
- ``tracking`` (every agent) / ``tracking-leaders`` (leaders only): the command integrated to
  a position target with its velocity (and acceleration) as feedforward
  (:class:`~chua_mission.flight.control.tracking.Tracking`).

With ``compensated`` (the flight's delay compensation) a follower's setpoint carries the
velocity predicted to when it acts (the one the laws got) instead of the measured one: the
velocity one period ahead is ``v^ + h a``, and the acceleration carries the identified drag
at ``v^`` (:func:`~chua_mission.model.lookahead.drag_feedforward`). The autopilot's output is
then ``g a`` (its velocity loop no longer pulls the vehicle back to the velocity of a sample
one delay old, and the law need not hold an error against the drag).

The vertical axis holds the transit altitude (:mod:`.altitude`): leaders by velocity, followers
by acceleration. Mission plane ENU in, NED on the wire.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from chua_mission.flight.control.altitude import climb_acceleration, climb_velocity
from chua_mission.flight.control.latency import lead_targets
from chua_mission.flight.control.tracking import Tracking
from chua_mission.flight.vehicle import commands as cmd
from chua_mission.mavlink import frames
from chua_mission.mavlink.frames import enu_to_ned_floats, ned_to_enu_floats
from chua_mission.mavlink.offboard import MASK_POS_VEL, MASK_POS_VEL_ACC
from chua_mission.model.lookahead import profile_drag_feedforward


def tracked(ids: Sequence[str], nl: int, spec: dict[str, Any]) -> list[bool]:
    """Which agents get tracking targets: ``tracking`` every agent, ``tracking-leaders``
    leaders only (followers keep the paper's)."""
    return [spec[a].profile.setpoints == "tracking"
            or (j < nl and spec[a].profile.setpoints == "tracking-leaders")
            for j, a in enumerate(ids)]


def setpoint_kinds(ids: Sequence[str], nl: int, spec: dict[str, Any]) -> list[str]:
    """The setpoint each agent gets, as the log's ``setpoint_type`` names it."""
    out = []
    for j, (a, trk) in enumerate(zip(ids, tracked(ids, nl, spec), strict=True)):
        if trk:
            out.append("position+velocity" if j < nl else "position+velocity+acceleration")
        elif j < nl:
            out.append("velocity")
        else:
            out.append("velocity+acceleration"
                       if spec[a].profile.acceleration_as_velocity_feedforward
                       else "acceleration")
    return out


class Outputs:
    """The setpoints of agents ``ids`` (``nl`` leaders first), one period at a time.

    spec: agent id -> :class:`~chua_mission.fleet.FleetAgent`; offs: (n, 3) each vehicle's
    local origin in the mission frame (east, north, up); alt: transit altitude (m above the
    mission origin); period: control period (s); compensated: followers' setpoints carry
    the predicted velocity and the drag (module docstring).
    """

    def __init__(self, ids: Sequence[str], nl: int, spec: dict[str, Any], offs: Any,
                 alt: float, period: float, compensated: bool = False,
                 lead_s: float = 0.0) -> None:
        self.ids, self.nl, self.n = list(ids), nl, len(ids)
        self.origins = np.asarray(offs, dtype=float).reshape(-1, 3).tolist()  # (n, 3) floats
        self.alt, self.period = alt, period
        self.ff = [spec[x].profile.acceleration_as_velocity_feedforward for x in self.ids[nl:]]
        self.trk = tracked(self.ids, nl, spec)
        self.compensated = compensated
        self.lead_s = lead_s  # s, tracking targets sent this far ahead (control/latency.py)
        self.drag = [float(profile_drag_feedforward(spec[x].profile)) if compensated else 0.0
                     for x in self.ids[nl:]]  # (n - nl,) 1/s
        self.drags = any(self.drag)  # the followers' accelerations carry their drag
        self.kinds = setpoint_kinds(self.ids, nl, spec)
        self.tracker = Tracking(nl, period) if any(self.trk) else None
        self._last_now: float | None = None  # real time: the flight time of the last send

    def send(self, links: Sequence[Any], P: np.ndarray, V: np.ndarray, CMD: np.ndarray,
             ms: int, skip: Sequence[bool] | None = None,
             carried: np.ndarray | None = None, now: float | None = None) -> None:
        """Send each agent's setpoint on ``links`` (same order as ids). P, V: (n, 3) mission
        frame; CMD: (n, 2) the laws' commands; skip[j]: send nothing to agent j; carried:
        (n, 2) the horizontal velocities the followers' setpoints carry when compensated (the
        predicted ones, module docstring; None or not compensated: V's); now: the flight time
        of a real-time flight (the tracking targets advance by the time since the previous
        send), None in lockstep (one period per send).

        One agent at a time in plain floats (ENU -> NED by
        :func:`~chua_mission.mavlink.frames.enu_to_ned_floats`), for one agent (an agent's
        own vehicle) as for thirty; the tracking targets come from :class:`Tracking`'s
        arrays."""
        nl, alt, h, ff, drag = self.nl, self.alt, self.period, self.ff, self.drag
        p, v, c = P.tolist(), V.tolist(), CMD.tolist()
        vc = v if carried is None or not self.compensated else \
            np.asarray(carried, dtype=float).reshape(-1, 2).tolist()
        xt = wt = None
        if self.tracker is not None:
            xt, wt = self._targets(P, V, CMD, now)
        for j in range(self.n):
            if skip is not None and skip[j]:
                continue
            e = alt - p[j][2]
            cx, cy = c[j]
            if xt is not None and self.trk[j]:
                o = self.origins[j]
                pos = enu_to_ned_floats(xt[j][0] - o[0], xt[j][1] - o[1], alt - o[2])
                vel = enu_to_ned_floats(wt[j][0], wt[j][1], 0.0)
                if j < nl:
                    links[j].send_setpoint(ms, MASK_POS_VEL, pos=pos, vel=vel)
                else:
                    links[j].send_setpoint(ms, MASK_POS_VEL_ACC, pos=pos, vel=vel,
                                           acc=enu_to_ned_floats(cx, cy, 0.0))
            elif j < nl:  # a leader: velocity, up holding the altitude
                links[j].send_setpoint(ms, cmd.MASK_VELOCITY,
                                       vel=enu_to_ned_floats(cx, cy, climb_velocity(e)))
            else:  # a follower: acceleration
                wx, wy = vc[j][0], vc[j][1]
                ax, ay = cx, cy
                if self.drags:  # the acceleration the autopilot needs against its drag
                    d = drag[j - nl]
                    ax, ay = ax + d * wx, ay + d * wy
                acc = enu_to_ned_floats(ax, ay, climb_acceleration(e, v[j][2]))
                if ff[j - nl]:  # with the velocity one period ahead
                    vel = enu_to_ned_floats(wx + cx * h, wy + cy * h, climb_velocity(e))
                    links[j].send_setpoint(ms, cmd.MASK_VELOCITY_ACCELERATION, vel=vel,
                                           acc=acc)
                else:
                    links[j].send_setpoint(ms, cmd.MASK_ACCELERATION, acc=acc)

    def _targets(self, P: np.ndarray, V: np.ndarray, CMD: np.ndarray, now: float | None
                 ) -> tuple[list[list[float]], list[list[float]]]:
        """The period's tracking targets, (n, 2) positions and velocities (mission plane),
        where they are when the setpoints arrive."""
        dt = None
        if now is not None:
            dt = None if self._last_now is None else now - self._last_now
            self._last_now = now
        XT, WT = self.tracker.step(P[:, :2], V[:, :2], CMD, dt)  # (n, 2) virtual targets
        XT, WT = lead_targets(XT, WT, CMD[self.nl:], self.nl, self.lead_s)
        return XT.tolist(), WT.tolist()


def hold_setpoint(ms: int, sid: int, leader: bool, up: float, vel: np.ndarray, alt: float,
                  feedforward: bool) -> Any:
    """The setpoint that holds a vehicle where it is (``up``, ``vel``: its height and (3,)
    velocity, mission plane ENU), the altitude ``alt`` held: a leader zero horizontal
    velocity, a follower zero horizontal acceleration (``feedforward``: its profile's
    ``acceleration_as_velocity_feedforward``, the velocity one period ahead with it)."""
    e = alt - up
    if leader:
        v_ned = frames.enu_to_ned(np.array([0.0, 0.0, climb_velocity(e)])).tolist()
        return cmd.setpoint(ms, sid, cmd.MASK_VELOCITY, vel=v_ned)
    a_ned = frames.enu_to_ned(np.array([0.0, 0.0, climb_acceleration(e, float(vel[2]))])).tolist()
    if feedforward:
        vt = vel[:2] + 0.0  # the velocity one period ahead under zero acceleration
        v_ned = frames.enu_to_ned(np.array([vt[0], vt[1], climb_velocity(e)])).tolist()
        return cmd.setpoint(ms, sid, cmd.MASK_VELOCITY_ACCELERATION, vel=v_ned, acc=a_ned)
    return cmd.setpoint(ms, sid, cmd.MASK_ACCELERATION, acc=a_ned)


def mission_state(row: Sequence[float], origin: Sequence[float]) -> tuple[float, ...]:
    """One LOCAL_POSITION_NED row (x, y, z, vx, vy, vz: :func:`~chua_mission.flight.vehicle.
    health.sample_row`) and its vehicle's local origin (east, north, up) -> (east, north, up,
    v_east, v_north, v_up) in the mission frame (up above the mission origin), plain floats:
    :func:`~chua_mission.mavlink.frames.ned_to_enu_floats`, then the origin added."""
    e, n, u = ned_to_enu_floats(row[0], row[1], row[2])
    return (e + origin[0], n + origin[1], u + origin[2], *ned_to_enu_floats(row[3], row[4], row[5]))


def mission_states(rows: Sequence[Sequence[float]], origins: Sequence[Sequence[float]]
                   ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`mission_state` of each row with its origin -> (P, V), each (n, 3) in the mission
    frame: per vehicle in plain floats, one array each at the end (an agent's one vehicle and
    the station's thirty alike)."""
    P, V = [], []
    for r, o in zip(rows, origins, strict=True):
        s = mission_state(r, o)
        P.append(s[:3])
        V.append(s[3:])
    return np.array(P, dtype=float), np.array(V, dtype=float)
