"""The radio-blackout check (``check --impair SPEC``): the chance that some vehicle's setpoints
stop for as long as its autopilot's offboard-loss timeout, on the link impairment SPEC.

What the autopilots do when the setpoints stop (their sources, as of the SITL builds the
shipped profiles name):

- PX4, commander's offboard check: offboard control is available while ``now < t_last +
  COM_OF_LOSS_T``, ``t_last`` the time the last setpoint arrived (the MAVLink receiver stamps
  ``offboard_control_mode`` on each one); past it ``offboard_control_signal_lost`` is raised
  and the failsafe takes the vehicle out of OFFBOARD (``COM_OBL_RC_ACT``): the flight holds.
  A gap of COM_OF_LOSS_T or more.
- ArduCopter GUIDED (its velocity, acceleration and position-velocity-acceleration
  controllers): when ``millis() - update_time_ms > get_timeout_ms()`` (``max(GUID_TIMEOUT,
  0.1 s)``, default 3 s) the velocity and acceleration targets are zeroed: the vehicle brakes
  to a stop in GUIDED until the next setpoint. A gap longer than GUID_TIMEOUT.

The timeout (:func:`offboard_timeout`): the profile's value of that parameter (``[tuning]``,
what ``sitl start`` sets, else ``[parameters]``), else its ``[offboard] loss_timeout_s``.

The model is the impairment's own (:mod:`chua_mission.mavlink.impair`): one setpoint every
``h = 1/rate`` s on each vehicle link, each link its own random stream, a Gilbert-Elliott
channel per datagram (bad: lost; leave the bad state with ``r = 1/burst``, enter it with
``e = loss/(burst (1 - loss))``; independent losses are the chain with ``r = 1 - loss``,
``e = loss``), each delivered datagram ``delay + jitter (2U - 1)`` late, U uniform on [0, 1).
A run of k lost datagrams between the delivered i and j = i + k + 1 silences the link for

    gap_k = (k + 1) h + (d_j - d_i),   d_j - d_i = 2 jitter (U_j - U_i)

(the constant delay cancels: it shifts both ends; the jitter difference is triangular on
[-2 jitter, 2 jitter]), so the run stops the setpoints with probability
``q_k = P(gap_k >= T)`` (PX4; ``> T`` ArduCopter). Per link, a Markov chain over the states
good, bad with a run of k = 1 .. K - 1 so far, and stopped (absorbing), K the shortest run
with ``q_K = 1`` (the timeout passes during the run), per datagram:

    good -> bad_1: e             good -> good: 1 - e
    bad_k -> bad_k+1: 1 - r      bad_k -> stopped: r q_k      bad_k -> good: r (1 - q_k)
    (bad_K is stopped)

started good (as :class:`~chua_mission.mavlink.impair.Impairment` starts), over
``N = rate x duration`` datagrams: ``p_link`` = P(stopped); the links' streams are
independent, so ``p_flight = 1 - (1 - p_link)^n`` for n vehicle links. Left out, each of which
only makes a gap shorter (the figure errs high): a datagram before the run that arrives after
the run's first delivered one (jitter over half a period), duplicates (``dup``); and the two
jitter draws of runs one delivered datagram apart, taken as independent. A ``cut`` window at
least ``T + 2 jitter`` long stops the links it cuts for certain; shorter ones are left out.

Limits: WARN above 1 % per flight (a campaign of tens of flights then likely loses one to a
blackout: plan for it), FAIL above 10 % (one flight in ten or worse: a better radio, a higher
rate, or a longer timeout first).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from chua_mission.check.report import CheckResult, Status, Where

WARN_P = 0.01  # per flight
FAIL_P = 0.10
# the parameter that holds each autopilot family's offboard-loss timeout, s, and whether the
# timeout needs a gap longer than it (ArduCopter: ``>``) or at least as long (PX4: ``>=``)
TIMEOUT_PARAMS = {"px4": ("COM_OF_LOSS_T", False), "ardupilot": ("GUID_TIMEOUT", True)}
ARDUCOPTER_MIN_TIMEOUT_S = 0.1  # get_timeout_ms: max(GUID_TIMEOUT, 0.1 s)


@dataclass(frozen=True)
class Timeout:
    """An autopilot's offboard-loss timeout: ``seconds``, where it came from, ``strict``
    (True: the gap must exceed it)."""

    seconds: float
    source: str
    strict: bool = False


def offboard_timeout(profile: Any) -> Timeout:
    """The profile's offboard-loss timeout (the module docstring)."""
    param, strict = TIMEOUT_PARAMS.get(profile.flavour, (None, False))
    for table in ("tuning", "parameters"):
        value = getattr(profile, table, {}).get(param) if param else None
        if value is not None:
            t = float(value)
            if profile.flavour == "ardupilot":
                t = max(t, ARDUCOPTER_MIN_TIMEOUT_S)
            return Timeout(t, f"{param} {t:g} s ([{table}])", strict)
    return Timeout(float(profile.offboard_loss_timeout_s),
                   f"loss_timeout_s {profile.offboard_loss_timeout_s:g} s ([offboard])", strict)


def run_stop_probability(k: np.ndarray, h: float, jitter: float, timeout: float,
                         strict: bool = False) -> np.ndarray:
    """``q_k``: the probability that a run of ``k`` lost datagrams (array) silences the link
    for at least ``timeout`` s (more than, ``strict``): ``(k + 1) h + 2 jitter (U_j - U_i)``
    against it, ``U_j - U_i`` triangular on [-1, 1]."""
    base = (np.asarray(k, dtype=float) + 1.0) * h
    if jitter <= 0:
        eps = 1e-9 * max(h, timeout)
        return (base > timeout + eps if strict else base >= timeout - eps).astype(float)
    y = np.clip((timeout - base) / (2.0 * jitter), -1.0, 1.0)  # P(U_j - U_i >= y)
    return np.where(y >= 0, 0.5 * (1.0 - y) ** 2, 1.0 - 0.5 * (1.0 + y) ** 2)


def link_stop_probability(spec: Any, rate_hz: float, n_datagrams: int, timeout: float,
                          strict: bool = False) -> float:
    """P(one link's setpoints stop for the timeout at least once in ``n_datagrams``): the
    Markov chain of the module docstring, stepped datagram by datagram."""
    if spec.loss <= 0 or n_datagrams <= 0:
        return 0.0
    if spec.burst is None:
        leave, enter = 1.0 - spec.loss, spec.loss
    else:
        leave, enter = 1.0 / spec.burst, spec.loss / (spec.burst * (1.0 - spec.loss))
    h = 1.0 / rate_hz
    # K: the shortest run sure to stop the link (q_K = 1)
    K = max(1, math.ceil((timeout + 2.0 * spec.jitter_s) / h - 1.0 - 1e-9))
    while run_stop_probability(np.array([K]), h, spec.jitter_s, timeout, strict)[0] < 1.0:
        K += 1
    q = run_stop_probability(np.arange(1, K), h, spec.jitter_s, timeout, strict)  # (K-1,)
    stop, back = leave * q, leave * (1.0 - q)
    stay = 1.0 - leave
    good, bad = 1.0, np.zeros(K - 1)  # bad[k-1]: a run of k losses so far
    stopped = 0.0
    for _ in range(n_datagrams):
        stopped += float(bad @ stop) + (bad[-1] * stay if K > 1 else good * enter)
        back_now = float(bad @ back)
        if K > 1:
            bad[1:] = bad[:-1] * stay
            bad[0] = good * enter
        good = good * (1.0 - enter) + back_now
    return min(1.0, stopped)


def _cut_links(spec: Any, timeout: float, agents: tuple[str, ...]) -> tuple[str, ...]:
    """The vehicle links a cut window at least ``timeout + 2 jitter`` long silences."""
    long_enough = timeout + 2.0 * spec.jitter_s
    if any(b - a >= long_enough for a, b in spec.cuts):
        return agents
    cut = {who for who, a, b in spec.agent_cuts if b - a >= long_enough}
    return tuple(a for a in agents if a in cut)


def mission_agents(mission: Any) -> tuple[str, ...]:
    """The mission's agent ids (L1 .., F1.1 ..): one vehicle link each."""
    from chua_mission.model.layout import SwarmLayout

    return SwarmLayout.from_matrices(mission.leader_graph.adjacency(),
                                     mission.follower_graph.adjacency(),
                                     mission.gamma_array).agents


def blackout_check(mission: Any, profile: Any, rate_hz: float, spec: Any) -> CheckResult:
    """The row: P(some vehicle link's setpoints stop for its autopilot's offboard-loss
    timeout) over the mission's flight (``mission.T``), on the impairment ``spec``."""
    tmo = offboard_timeout(profile)
    duration, agents = float(mission.T), mission_agents(mission)
    N = int(math.ceil(rate_hz * duration))
    p_link = link_stop_probability(spec, rate_hz, N, tmo.seconds, tmo.strict)
    p = -math.expm1(len(agents) * math.log1p(-min(p_link, 1.0 - 1e-16)))  # 1 - (1 - p)^n
    cut = _cut_links(spec, tmo.seconds, agents)
    if cut:
        p = 1.0
    status = Status.FAIL if p > FAIL_P else Status.WARN if p > WARN_P else Status.PASS
    react = ("PX4 leaves OFFBOARD (the flight holds)" if profile.flavour == "px4" else
             "GUIDED zeroes the velocity target until the next setpoint (the vehicle brakes)"
             if profile.flavour == "ardupilot" else "the vehicle leaves offboard control")
    detail = (f"{len(agents)} vehicle links x {N} setpoints ({rate_hz:g} Hz x {duration:g} s)"
              f" on {spec}; timeout {tmo.source}: {react}; per link {100 * p_link:.3g} %; "
              f"WARN above {100 * WARN_P:g} %"
              + (f"; a cut window silences {', '.join(cut)}" if cut else "")
              + ("; raise the timeout or the setpoint rate, or a better radio"
                 if status is not Status.PASS else ""))
    return CheckResult("radio_blackout", "radio blackout: setpoints stop for the offboard-loss "
                       "timeout (P per flight)",
                       "static", 100.0 * p, 100.0 * FAIL_P, "%", status, Where(), detail)
