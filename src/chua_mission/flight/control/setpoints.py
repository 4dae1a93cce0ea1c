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

    def __init__(self, ids: Sequence[str], nl: int, spec: dict[str, Any], offs: np.ndarray,
                 alt: float, period: float, compensated: bool = False,
                 lead_s: float = 0.0) -> None:
        self.ids, self.nl, self.n = list(ids), nl, len(ids)
        self.offs, self.alt, self.period = np.asarray(offs, dtype=float), alt, period
        self.ff = np.array([spec[x].profile.acceleration_as_velocity_feedforward
                            for x in self.ids[nl:]], dtype=bool)
        self.trk = tracked(self.ids, nl, spec)
        self.compensated = compensated
        self.lead_s = lead_s  # s, tracking targets sent this far ahead (control/latency.py)
        self.drag = np.array([profile_drag_feedforward(spec[x].profile) if compensated
                              else 0.0 for x in self.ids[nl:]])  # (n - nl,) 1/s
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
        send), None in lockstep (one period per send)."""
        if self.n == 1 and self.tracker is None:  # an agent's own vehicle
            if skip is None or not skip[0]:
                self._send_one(links[0], P[0].tolist(), V[0].tolist(), CMD[0].tolist(), ms,
                               carried)
        else:
            self._send_arrays(links, P, V, CMD, ms, skip, carried, now)

    def _send_arrays(self, links: Sequence[Any], P: np.ndarray, V: np.ndarray,
                     CMD: np.ndarray, ms: int, skip: Sequence[bool] | None,
                     carried: np.ndarray | None, now: float | None) -> None:
        """:meth:`send` on the arrays (every agent count, tracking)."""
        n, nl, ff, alt = self.n, self.nl, self.ff, self.alt
        Vc = V[:, :2] if carried is None or not self.compensated else \
            np.asarray(carried, dtype=float)
        ez = alt - P[:, 2]
        SP = np.empty((n, 3))
        SP[:, :2] = CMD
        if self.drag.any():  # the acceleration the autopilot needs against its drag
            SP[nl:, :2] += self.drag[:, None] * Vc[nl:]
        SP[:nl, 2] = climb_velocity(ez[:nl])  # leaders: velocity up
        SP[nl:, 2] = climb_acceleration(ez[nl:], V[nl:, 2])  # followers: acceleration up
        SPN = frames.enu_to_ned(SP).tolist()
        VTN = None
        if ff.any():
            VT = np.empty((n - nl, 3))
            VT[:, :2] = Vc[nl:] + CMD[nl:] * self.period
            VT[:, 2] = climb_velocity(ez[nl:])
            VTN = frames.enu_to_ned(VT).tolist()
        if self.tracker is not None:
            dt = None
            if now is not None:
                dt = None if self._last_now is None else now - self._last_now
                self._last_now = now
            XT, WT = self.tracker.step(P[:, :2], V[:, :2], CMD, dt)  # (n, 2) virtual targets
            XT, WT = lead_targets(XT, WT, CMD[nl:], nl, self.lead_s)  # where they are on arrival
            PT = np.empty((n, 3))
            PT[:, :2] = XT - self.offs[:, :2]
            PT[:, 2] = alt - self.offs[:, 2]
            PTN = frames.enu_to_ned(PT).tolist()
            WT3 = np.zeros((n, 3))
            WT3[:, :2] = WT
            WTN = frames.enu_to_ned(WT3).tolist()
            AT3 = np.zeros((n, 3))
            AT3[nl:, :2] = CMD[nl:]
            ATN = frames.enu_to_ned(AT3).tolist()
        trk = self.trk
        for j in range(n):
            if skip is not None and skip[j]:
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


    def _send_one(self, link: Any, p: list[float], v: list[float], c: list[float], ms: int,
                  carried: np.ndarray | None) -> None:
        """:meth:`send` of one agent without tracking, in plain floats (the same operations
        on the same numbers as the arrays' path; ENU -> NED: north, east, up * -1)."""
        e = self.alt - p[2]
        if self.nl:  # a leader: velocity
            link.send_setpoint(ms, cmd.MASK_VELOCITY, vel=[c[1], c[0], climb_velocity(e) * -1.0])
            return
        vc = v[:2] if carried is None or not self.compensated else \
            np.asarray(carried, dtype=float).reshape(2).tolist()
        ax, ay = c
        if self.drag.any():  # the acceleration the autopilot needs against its drag
            d = float(self.drag[0])
            ax, ay = ax + d * vc[0], ay + d * vc[1]
        acc = [ay, ax, climb_acceleration(e, v[2]) * -1.0]
        if self.ff[0]:
            vt = [vc[1] + c[1] * self.period, vc[0] + c[0] * self.period,
                  climb_velocity(e) * -1.0]
            link.send_setpoint(ms, cmd.MASK_VELOCITY_ACCELERATION, vel=vt, acc=acc)
        else:
            link.send_setpoint(ms, cmd.MASK_ACCELERATION, acc=acc)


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


def mission_states(tel: np.ndarray, offs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """LOCAL_POSITION_NED rows (n, 6: x, y, z, vx, vy, vz) and local origins (n, 3) -> (P, V),
    each (n, 3) in the mission frame (east, north, up above the mission origin)."""
    return frames.ned_to_enu(tel[:, :3]) + offs, frames.ned_to_enu(tel[:, 3:])
