"""Turn the laws' commands into setpoints an autopilot's own loops track (``setpoints =
"tracking"`` in a profile's ``[offboard]`` table).

The paper commands leaders by velocity (eq:leader) and followers by acceleration
(eq:follower_law). A real velocity loop lags and, on PX4 SIH, reaches only ~0.78 of a step
(drag; the profile's identified ``[response]``); fed a pure velocity, the leader falls behind
its slot by that deficit times the speed over the pinning gain. "tracking" sends instead, for
each agent, a *virtual* state that integrates its command exactly as the paper's model does:

- leader: x_v <- x_v + v T, setpoint position x_v with velocity v as feedforward;
- follower: x_v <- x_v + w T + a T^2 / 2, w <- w + a T, setpoint position x_v, velocity w,
  acceleration a.

T is the time since the previous setpoint: the nominal period in lockstep, the elapsed flight
time in real time, where a period stretches whenever a vehicle's telemetry is late (the loop
waits up to 1.5 periods for it): integrating a nominal period per tick there would move the
targets slower than the commands (on links with 40 +- 20 ms of delay the periods ran at 33 ms
p50, and the leaders fell 5 m behind until the divergence guard aborted).

The autopilot's position controller then closes the loop on x_v (PX4: MPC_XY_P with velocity
and acceleration feedforward; ArduCopter GUIDED likewise), removing the steady-state deficit.
The laws still see only the measured states: the virtual state is never fed back into them,
and it is kept within ``max_lead_m`` of the measured position (and its velocity within
``max_lead_m_s`` of the measured one) so a vehicle that cannot follow (limits, a gust) is not
dragged towards an ever farther target.
"""

from __future__ import annotations

import numpy as np

from chua_mission.model.response import MAX_LEAD_M, MAX_LEAD_M_S  # the check models them too


class Tracking:
    """Virtual states of ``n`` agents (``nl`` leaders first), updated once per period."""

    def __init__(self, nl: int, period: float, max_lead_m: float = MAX_LEAD_M,
                 max_lead_m_s: float = MAX_LEAD_M_S) -> None:
        self.nl, self.T = nl, period
        self.max_lead_m, self.max_lead_m_s = max_lead_m, max_lead_m_s
        self.x: np.ndarray | None = None  # (n, 2) virtual positions, mission plane, m
        self.w: np.ndarray | None = None  # (n, 2) virtual velocities, m/s

    def step(self, P: np.ndarray, V: np.ndarray, CMD: np.ndarray, dt: float | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
        """Measured positions P and velocities V (n, 2), commands CMD (n, 2: leaders m/s,
        followers m/s^2) -> (position, velocity) targets (n, 2) for the coming period.
        ``dt``: s since the previous step (default: the period)."""
        nl = self.nl
        T = self.T if dt is None else max(0.0, float(dt))
        if self.x is None:
            self.x, self.w = P.astype(float).copy(), V.astype(float).copy()
        x, w = self.x, self.w
        x[:nl] += CMD[:nl] * T
        w[:nl] = CMD[:nl]
        a = CMD[nl:]
        x[nl:] += w[nl:] * T + 0.5 * a * T * T
        w[nl:] += a * T
        _clamp(x, P, self.max_lead_m)
        _clamp(w[nl:], V[nl:], self.max_lead_m_s)
        return x.copy(), w.copy()


def _clamp(target: np.ndarray, measured: np.ndarray, r: float) -> None:
    """Pull each row of ``target`` to within ``r`` of ``measured`` (in place)."""
    d = target - measured
    n = np.hypot(d[:, 0], d[:, 1])
    far = n > r
    if far.any():
        target[far] = measured[far] + d[far] * (r / n[far])[:, None]
