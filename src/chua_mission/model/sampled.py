"""Sampled-data closed loop: the laws computed every 1/rate s, held, applied after a latency.

What a flight does, in the paper's idealized vehicles (kinematic leaders, double-integrator
followers) but without Assumption 1's exact, delay-free information: at every sample
``t_k = k h`` (``h = 1 / rate_hz``) leader 1 evaluates the schedule (eq:schedule) on its
oscillator and route state, every leader evaluates eq:leader and every follower
eq:follower_law on the sampled states; the commands are held (zero-order hold) and take effect
``latency_s`` seconds after the sample. Between switching instants the plant is integrated
exactly (leaders: p += v dt; followers: q += w dt + a dt^2 / 2, w += a dt). The reference
(oscillator and s) is integrated with classical RK4 at a step that divides h, the rate being
evaluated by :func:`chua_mission.model.schedule.rate` at every stage, as in the ideal model.

With an identified inner loop (``response``, :mod:`chua_mission.model.response`, its linear
part: dead time in the latency, first-order velocity loop, drag, feedforward and acceleration
gains; not its acceleration and jerk limits) the vehicles are what the flight commands:
leaders track their velocity command through ``v' = k (v_cmd - v) - c v``; followers either
get the acceleration alone (``w' = g_acc a - c_acc w``) or, flown as velocity one period ahead with
the acceleration as feedforward, ``w' = k (w_k + h a - w) + g_ff a - c w``. Each segment with a
held input is integrated exactly (first-order exponentials). The followers then measure the
leaders' actual velocity, not their command.

With a ``disturbance`` (the wind's push through the airframe drag,
:class:`chua_mission.model.wind.EnsembleWind`) every follower feels it, held over each period
at its sampled velocity. Followers flown by acceleration alone see it as a deviation from the
path the same commands fly in still air; with ``reject`` (ArduCopter: the PID around the
target it shapes from every setpoint, ``emulator/dynamics.InnerLoop.reject``) the autopilot
adds ``-k e - k_i int e``, ``e = K dp + dv``, against that deviation
(:class:`~chua_mission.model.exact_segments.Deviation`, exact by superposition: the loop is linear
and the commands are the same on both paths); the recorded follower lean
(``follower_lean_max``) is then the command plus that feedback, what the thrust must give (the
command alone is ``follower_acc_max``); before t = 0 it already holds against the push of the
start (the hover the flight starts from). Followers flown as velocity feel it in their
identified loop's forcing, and their recorded lean is the command.

The laws are the model's stacked laws (:mod:`chua_mission.model.laws`; docs/architecture.md,
'One law, two uses'); this
module only decides when they are evaluated and when their outputs act.

Vectorized over trials: states carry a leading trial axis.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from chua_mission.model.exact_segments import Deviation, LoopSegment, first_order
from chua_mission.model.formation import reference as route_point
from chua_mission.model.laws import followers_acceleration_stacked, leaders_velocity_stacked
from chua_mission.model.lookahead import AxisModel, history_length, predict
from chua_mission.model.oscillator import ChuaParams, ChuaStepper
from chua_mission.model.response import MAX_LEAD_M, ResponseModel
from chua_mission.model.schedule import RateParams, rate


@dataclass(frozen=True)
class SampledSetup:
    """Everything the sampled-data loop needs, as arrays (one row per trial).

    xi0: (trials, 3) oscillator states; p_s, u: (trials, 2) deployment point (m) and route
    direction; sigma: (N_L, 2) and rho: (n-1, 2) offsets, m; M_L (N_L, N_L) 1/s, K_F (n-1, n-1)
    1/s^2, C_F (n-1, n-1) 1/s; p0: (trials, N_L, 2), q0 and qdot0: (trials, N_L, n-1, 2) initial
    positions (m) and follower velocities (m/s).
    """

    chua: ChuaParams
    rate_params: RateParams
    xi0: np.ndarray
    p_s: np.ndarray
    u: np.ndarray
    sigma: np.ndarray
    rho: np.ndarray
    M_L: np.ndarray
    K_F: np.ndarray
    C_F: np.ndarray
    p0: np.ndarray
    q0: np.ndarray
    qdot0: np.ndarray


@dataclass(frozen=True)
class SampledRun:
    """Histories at the sample instants ``t`` (K,), every array has shape (K, trials, ...).

    Commands are the values sent at ``t_k`` (they act at ``t_k + latency``):
    leader_cmd (K, trials, N_L, 2) m/s; follower_acc_max (K, trials) m/s^2, the largest
    commanded follower acceleration norm and follower_acc_arg its flat follower index
    ``cluster * (n-1) + slot``; follower_jerk_max/arg likewise for |a_k - a_{k-1}| / h (m/s^3);
    follower_speed_max/arg for |qdot| (m/s). leader_err (K, trials) max_i |p~_i| and
    follower_err (K, trials) max |e_il| (m), leader_err_arg and follower_err_arg the leader
    and the flat follower index of those maxima; s, sdot (K, trials); min_sep (K, trials) the
    smallest distance between any two agents (m) and min_sep_pair (K, trials, 2) the agents
    (numbered leaders 0..N_L-1, then followers N_L + cluster * (n-1) + slot). An unstable loop
    grows until its values overflow: they are then inf or NaN.
    """

    rate_hz: float
    latency_s: float
    t: np.ndarray
    s: np.ndarray
    sdot: np.ndarray
    leader_cmd: np.ndarray
    follower_acc_max: np.ndarray
    follower_acc_arg: np.ndarray
    follower_jerk_max: np.ndarray
    follower_jerk_arg: np.ndarray
    follower_speed_max: np.ndarray
    follower_speed_arg: np.ndarray
    leader_err: np.ndarray
    follower_err: np.ndarray
    min_sep: np.ndarray | None
    min_sep_pair: np.ndarray | None
    leader_err_arg: np.ndarray | None = None
    follower_err_arg: np.ndarray | None = None
    # with a disturbance: the largest follower lean (the command plus the autopilot's
    # rejection of the push, what the thrust must give, m/s^2) and its follower; else None
    follower_lean_max: np.ndarray | None = None
    follower_lean_arg: np.ndarray | None = None


def _reference_stepper(chua: ChuaParams, params: RateParams, dt: float):
    """RK4 step of (xi, s) with the rate evaluated at every stage (eq:chua, eq:schedule)."""
    osc = ChuaStepper(chua, dt)

    def step(t: float, xi: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xi_new, x1 = osc.step(xi)  # x1: (trials, 4) first coordinate at the RK4 stages
        k1 = rate(t, s, x1[:, 0], params)
        k2 = rate(t + 0.5 * dt, s + 0.5 * dt * k1, x1[:, 1], params)
        k3 = rate(t + 0.5 * dt, s + 0.5 * dt * k2, x1[:, 2], params)
        k4 = rate(t + dt, s + dt * k3, x1[:, 3], params)
        return xi_new, s + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)

    return step


def _clamp_lead(target: np.ndarray, measured: np.ndarray, r: float) -> np.ndarray:
    """Pull each position target to within ``r`` of the measured position (as
    :class:`~chua_mission.flight.control.tracking.Tracking` does)."""
    d = target - measured
    n = _norms(d)[..., None]
    return np.where(n > r, measured + d * (r / np.maximum(n, 1e-300)), target)


def _norms(x: np.ndarray) -> np.ndarray:
    """Euclidean norms over the last axis (planar vectors)."""
    return np.sqrt(x[..., 0] * x[..., 0] + x[..., 1] * x[..., 1])


def _pairwise_min(x: np.ndarray, iu: tuple[np.ndarray, np.ndarray]
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Smallest pairwise distance over agents. x: (trials, N, 2) -> (trials,), (trials,) pair."""
    diff = x[:, iu[0], :] - x[:, iu[1], :]  # (trials, pairs, 2)
    d2 = np.einsum("tpk,tpk->tp", diff, diff)
    j = np.argmin(d2, axis=1)
    return np.sqrt(d2[np.arange(x.shape[0]), j]), j


def simulate_sampled(setup: SampledSetup, T: float, rate_hz: float, latency_s: float,
                     dt_max: float = 0.005, separation: bool = True,
                     separation_every: int = 1,
                     reference: tuple[np.ndarray, np.ndarray] | None = None,
                     response: ResponseModel | None = None,
                     follower_velocity_ff: bool = False,
                     leader_position_gain: float | None = None,
                     lookahead: tuple[AxisModel, AxisModel] | None = None,
                     follower_compensated: float | None = None,
                     disturbance=None,
                     reject: tuple[float, float, float] | None = None) -> SampledRun:
    """Run the sampled-data loop for ``T`` seconds at ``rate_hz`` with ``latency_s`` delay.

    The vehicles are at rest before t = 0: until the first command takes effect
    (``t < latency_s``) the leaders hold still and the followers coast with zero
    acceleration. ``separation_every``: compute the pairwise minimum every that many
    samples (the rest are NaN). ``reference``: optional ``(s, sdot)`` at the sample instants,
    each (K, trials) with K = floor(T * rate_hz) + 1, e.g. taken from an ideal run on a grid
    that contains the samples (the reference runs open loop, so it is the same in both);
    otherwise the oscillator and s are integrated here. ``response``: the identified inner
    loop (module docstring; None: kinematic leaders, double-integrator followers) and
    ``follower_velocity_ff`` how followers are flown. ``leader_position_gain``: leaders flown
    with tracking setpoints (``flight/control/tracking.py``: the command integrated one period ahead
    into a position target, kept within MAX_LEAD_M of the measured position, sent with the
    command as velocity feedforward), closed by the autopilot's position gain (1/s); None:
    velocity setpoints. ``lookahead``: the laws fed the states predicted over ``latency_s``
    (:func:`chua_mission.model.lookahead.predict`) with the leaders' and the followers'
    models, from the commands already sent; None: the sampled states (the paper's laws).
    ``follower_compensated`` (1/s; with ``lookahead``): the followers' setpoints carry their
    predicted velocity (the velocity one period ahead from it) and this much acceleration per
    m/s of it (the identified drag, :func:`chua_mission.model.lookahead.drag_feedforward`), as
    flight/control/setpoints.py sends them with delay compensation; the records are what is sent.
    None: the sampled velocity, no drag.
    ``disturbance``: the wind on the followers (module docstring; an object with ``push(w)``
    and ``step(dt)``, :class:`chua_mission.model.wind.EnsembleWind`); ``reject``: (k, k_i,
    K) of the autopilot's rejection of it on acceleration-only followers (None: none).
    Returns a :class:`SampledRun`.
    """
    if rate_hz <= 0 or latency_s < 0 or T <= 0:
        raise ValueError(f"need rate_hz > 0, latency_s >= 0, T > 0 (got {rate_hz}, "
                         f"{latency_s}, {T})")
    h = 1.0 / rate_hz
    n_sub = max(1, int(math.ceil(h / dt_max - 1e-9)))
    dt = h / n_sub
    d = int(math.floor(latency_s / h + 1e-9))
    tau_r = max(0.0, latency_s - d * h)
    if tau_r < 1e-12:
        tau_r = 0.0
    K = int(math.floor(T / h + 1e-9)) + 1

    st = setup
    xi = np.array(st.xi0, dtype=float)  # (trials, 3)
    trials = xi.shape[0]
    s = np.zeros(trials)
    p = np.array(st.p0, dtype=float)  # (trials, N_L, 2)
    q = np.array(st.q0, dtype=float)  # (trials, N_L, n-1, 2)
    w = np.array(st.qdot0, dtype=float)
    N_L, nf = q.shape[1], q.shape[2]
    step_ref = _reference_stepper(st.chua, st.rate_params, dt)

    n_agents = N_L * (1 + nf)
    iu = np.triu_indices(n_agents, k=1)
    pair_index = np.stack(iu, axis=-1)  # (pairs, 2)

    out_t = np.arange(K) * h
    out_s = np.empty((K, trials))
    out_sdot = np.empty((K, trials))
    out_lc = np.empty((K, trials, N_L, 2))
    out_fa = np.empty((K, trials))
    out_fa_arg = np.empty((K, trials), dtype=np.int32)
    out_fl = np.zeros((K, trials)) if disturbance is not None else None
    out_fl_arg = np.zeros((K, trials), dtype=np.int32) if disturbance is not None else None
    out_fj = np.zeros((K, trials))
    out_fj_arg = np.zeros((K, trials), dtype=np.int32)
    out_fv = np.empty((K, trials))
    out_fv_arg = np.empty((K, trials), dtype=np.int32)
    out_le = np.empty((K, trials))
    out_fe = np.empty((K, trials))
    out_le_arg = np.zeros((K, trials), dtype=np.int32)
    out_fe_arg = np.zeros((K, trials), dtype=np.int32)
    out_sep = np.full((K, trials), np.nan) if separation else None
    out_pair = np.zeros((K, trials, 2), dtype=np.int32) if separation else None

    queue: deque[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = deque()
    vl = np.zeros_like(p)  # leaders' actual velocity (inner loop), at rest before t = 0
    # the inner loop's velocity integral (response.velocity_loop_integral_gain > 0) and the
    # leaders' position targets: the general segment (else the first-order closed form)
    kp = 0.0 if response is None or leader_position_gain is None else leader_position_gain
    ki = 0.0 if response is None else response.velocity_loop_integral_gain
    seg_l = seg_f = None
    if response is not None and (ki or kp):
        seg_l = LoopSegment(response.velocity_loop_gain, ki, response.drag_per_s, kp)
    if response is not None and ki:
        seg_f = LoopSegment(response.velocity_loop_gain, ki, response.drag_per_s)
    il = np.zeros_like(p)
    iw = np.zeros_like(w)
    xv = np.array(p, dtype=float)  # leaders' virtual positions (tracking setpoints)
    applied_x = np.array(p, dtype=float)  # leader position target acting now
    applied_vf = np.zeros_like(q)  # follower velocity setpoint acting now (velocity ff)
    applied_v = np.zeros_like(p)  # leader velocity acting now, (trials, N_L, 2)
    applied_a = np.zeros_like(q)  # follower acceleration acting now
    prev_a = np.zeros_like(q)  # the followers are not accelerating before t = 0
    rows = np.arange(trials)
    push = np.zeros_like(q)  # the wind's push on the followers over this period
    dev = None  # deviation off the still-air path of acceleration-only followers in wind
    if disturbance is not None and not (response is not None and follower_velocity_ff):
        c_acc = 0.0 if response is None else response.acc_drag
        dev = Deviation(c_acc, *(reject or (0.0, 0.0, 0.0)))
        dp, dv, di = np.zeros_like(q), np.zeros_like(q), np.zeros_like(q)
        if reject is not None:  # hovering before t = 0: already holding against the push
            f0 = disturbance.push(w)
            if reject[1] > 0:
                di = f0 / reject[1]
            elif reject[0] * reject[2] > 0:
                dp = f0 / (reject[0] * reject[2])
    if lookahead is not None:  # commands sent, newest first
        J = max(1, history_length(latency_s, h))
        past_l = np.zeros((J,) + p.shape)
        past_f = np.zeros((J,) + q.shape)
        past_w = np.zeros((J,) + q.shape)  # the followers' velocities at those samples

    for k in range(K):
        t = k * h
        if reference is not None:
            s = reference[0][k]
            sdot = reference[1][k]
        else:
            sdot = rate(t, s, xi[:, 0], st.rate_params)  # the rate leader 1 broadcasts at t_k
        r = route_point(s, st.p_s, st.u)  # (trials, 2)
        # the leader velocity a follower measures at t_k: the command acting just after t_k
        pdot_now = vl if response is not None else applied_v
        p_in, q_in, w_in = p, q, w  # what the laws get
        if lookahead is not None:
            p_in, pdot_now = predict(p, pdot_now, past_l, lookahead[0], latency_s, h)
            q_in, w_in = predict(q, w, past_f, lookahead[1], latency_s, h, past_w)
        v_cmd = leaders_velocity_stacked(p_in, r, st.sigma, st.u, sdot, st.M_L)
        if tau_r == 0.0 and response is None and lookahead is None:
            idx = len(queue) - d  # index c_{k-d} will have once c_k is queued
            if idx == len(queue):
                pdot_now = v_cmd
            elif idx >= 0:
                pdot_now = queue[idx][0]
        a_cmd = followers_acceleration_stacked(q_in, w_in, p_in, pdot_now, st.rho, st.K_F,
                                               st.C_F)
        if lookahead is not None:
            past_l = np.roll(past_l, 1, axis=0)
            past_l[0] = v_cmd
            past_f = np.roll(past_f, 1, axis=0)
            past_f[0] = a_cmd
            past_w = np.roll(past_w, 1, axis=0)
            past_w[0] = w
        if kp:  # the target one period ahead, at most MAX_LEAD_M from the measured position
            xv = _clamp_lead(xv + v_cmd * h, p, MAX_LEAD_M)
        vf = w + h * a_cmd
        if follower_compensated is not None:  # the setpoint carries the prediction
            vf = w_in + h * a_cmd
            a_cmd = a_cmd + follower_compensated * w_in
        queue.append((v_cmd, a_cmd, vf, xv))

        # records at t_k
        out_s[k] = s
        out_sdot[k] = sdot
        out_lc[k] = v_cmd
        ptilde = p - r[:, None, :] - st.sigma
        ln = _norms(ptilde)
        out_le_arg[k] = np.argmax(ln, axis=1)
        out_le[k] = ln[rows, out_le_arg[k]]
        if disturbance is not None:
            push = disturbance.push(w)
        if nf:
            an = _norms(a_cmd).reshape(trials, -1)
            out_fa_arg[k] = np.argmax(an, axis=1)
            out_fa[k] = an[rows, out_fa_arg[k]]
            if out_fl is not None:  # the lean: the command plus the autopilot's hold
                thrust = a_cmd if dev is None or reject is None else \
                    a_cmd + dev.feedback(dp, dv, di)
                ln_ = _norms(thrust).reshape(trials, -1)
                out_fl_arg[k] = np.argmax(ln_, axis=1)
                out_fl[k] = ln_[rows, out_fl_arg[k]]
            jn = _norms(a_cmd - prev_a).reshape(trials, -1) / h
            out_fj_arg[k] = np.argmax(jn, axis=1)
            out_fj[k] = jn[rows, out_fj_arg[k]]
            vn = _norms(w).reshape(trials, -1)
            out_fv_arg[k] = np.argmax(vn, axis=1)
            out_fv[k] = vn[rows, out_fv_arg[k]]
            e = q - p[:, :, None, :] - st.rho
            en = _norms(e).reshape(trials, -1)
            out_fe_arg[k] = np.argmax(en, axis=1)
            out_fe[k] = en[rows, out_fe_arg[k]]
        else:  # leaders only
            out_fa[k] = out_fv[k] = out_fe[k] = 0.0
            out_fa_arg[k] = out_fv_arg[k] = 0
        prev_a = a_cmd
        if separation and k % separation_every == 0:
            allpos = np.concatenate([p, q.reshape(trials, -1, 2)], axis=1)
            dmin, j = _pairwise_min(allpos, iu)
            out_sep[k] = dmin
            out_pair[k] = pair_index[j]

        if k == K - 1:
            break
        # advance one period: [t_k, t_k + tau') with the old command, then the new one
        segments = [(tau_r, None), (h - tau_r, len(queue) - 1 - d)] if tau_r > 0 else \
            [(h, len(queue) - 1 - d)]
        for length, idx in segments:
            if idx is not None and idx >= 0:
                applied_v, applied_a, applied_vf, applied_x = queue[idx]
            if length <= 0:
                continue
            if dev is not None:  # the wind's deviation, superposed (module docstring)
                dp1, dv1, di = dev(dp, dv, di, push, length)
                q_dev, w_dev = dp1 - dp, dv1 - dv
                dp, dv = dp1, dv1
            if response is None:
                p = p + applied_v * length
                q = q + w * length + 0.5 * applied_a * length * length
                w = w + applied_a * length
                if dev is not None:
                    q, w = q + q_dev, w + w_dev
                continue
            m = response
            lam = m.velocity_loop_gain + m.drag_per_s
            if seg_l is not None:  # velocity integral (PX4's PID) and/or position targets
                p, vl, il = seg_l(p, vl, il, applied_v, applied_x, 0.0, length)
            else:
                p, vl = first_order(p, vl, lam, m.velocity_loop_gain * applied_v, length)
            if follower_velocity_ff and seg_f is not None:
                q, w, iw = seg_f(q, w, iw, applied_vf, 0.0,
                                 m.acceleration_ff_gain * applied_a + push, length)
            elif follower_velocity_ff:
                b = m.velocity_loop_gain * applied_vf + m.acceleration_ff_gain * applied_a
                q, w = first_order(q, w, lam, b + push, length)
            else:
                q, w = first_order(q, w, m.acc_drag, m.acceleration_gain * applied_a,
                                    length)
                if dev is not None:
                    q, w = q + q_dev, w + w_dev
        if disturbance is not None:
            disturbance.step(h)
        while len(queue) > d + 1:
            queue.popleft()
        if reference is None:
            for j in range(n_sub):
                xi, s = step_ref(t + j * dt, xi, s)

    return SampledRun(rate_hz, latency_s, out_t, out_s, out_sdot, out_lc, out_fa, out_fa_arg,
                      out_fj, out_fj_arg, out_fv, out_fv_arg, out_le, out_fe, out_sep,
                      out_pair, out_le_arg, out_fe_arg, out_fl, out_fl_arg)
