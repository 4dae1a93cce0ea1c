"""Fixed-step RK4 simulation of the whole closed loop (eq:chua, eq:schedule, eq:reference,
eq:leader, eq:follower_law), vectorized over runs and agents, and its per-run metrics.

The closed loop is a cascade: the oscillator and the progress s run open loop; given the rate
at the four RK4 stages, the swarm is linear. :func:`simulate` integrates the oscillator with
RK4 (:class:`~chua_mission.model.oscillator.ChuaStepper`), evaluates the rate with
:func:`~chua_mission.model.schedule.rate` at every stage, and advances the swarm with the
exact RK4 step matrices of its error dynamics, written in the route frame (axes u and u
rotated by +90 degrees, in which the stacked laws are identical because every matrix is
``A (x) I_2``). The leader block is ``T4(-h M_L)``; the follower block is block-diagonal over
clusters (``T4(h A_F)``, eq:follower_state) and its coupling to the leaders is a sum of four
Kronecker products, so one step costs O(agents) (:class:`SwarmStepper`: dense matrices for
small swarms, this structure for medium ones, neighbour lists above 200 leaders). Small swarms
advance 16 steps per numpy call with precomputed powers of the step maps (the Chua RK4 step is
affine inside each linear region of f), falling back to single steps where a stage crosses
|xi_1| = 1 or a run arrives. All of this is algebraically the RK4 step of eq:leader and
eq:follower_law; it differs from the textbook evaluation only by rounding
(``tests/model/test_simulation.py`` checks 1e-9 m against ``model/direct.py``'s
``simulate_direct``). Reference timing alone is ``model/timing.py``; the large-displacement
demonstration ``model/convergence.py``; the swarm step ``model/swarm_stepper.py``.

Stop rule (eq:schedule): the rate is evaluated with the s of the last sample, so it is
applied for the whole step in which s reaches D; s overshoots D by at most v_max dt, is then
set to D (r = p_goal for t >= T_g) and the leaders, which moved with the rate through that
step, start with the overshoot as a small leader error (the paper's "small step at the
stop"). T_g is the first sample at which s >= D.

Units: s, m, m/s. Shapes are in comments: R runs, N_L clusters, F = n - 1 followers.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chua_mission.model.formation import route
from chua_mission.model.oscillator import ChuaStepper
from chua_mission.model.schedule import RateParams, rate
from chua_mission.model.swarm_stepper import SwarmStepper
from chua_mission.model.trials import InitialState

Progress = Callable[[int, int], None]
RK4_STAGE_TIMES = np.array([0.0, 0.5, 0.5, 1.0])  # RK4 stage times (fractions of the step)
RK4_WEIGHTS = np.array([1.0, 2.0, 2.0, 1.0]) / 6.0  # RK4 weights
# s within this of a level counts as reaching it (m): rounding must not move a crossing to the
# next sample (the constant rate reaches D = 130 m exactly at step 13000 of 5 ms).
ARRIVAL_TOL = 1e-9



@dataclass(eq=False)
class SimResult:
    """Everything a table or a figure needs from one batch of runs (R runs).

    Full-resolution histories (every step, ``t``): s, sdot (the rate at each sample),
    leader_err = max_i |ptilde_i|, follower_err = max_il |e_il|, all_inside (every agent in the
    area), leader1 (the noiseless position of leader 1, for the predictor). Recorded histories
    (every ``record_every`` steps, ``t_rec``): xi, r, leader_pos, follower_pos (mission plane,
    goal-centred as the mission defines), leader_err_each (|ptilde_i| per leader).
    ``metrics`` maps the per-run metric names of :func:`run_metrics` to (R,) arrays.
    """

    t: np.ndarray  # (K+1,)
    s: np.ndarray  # (R, K+1)
    sdot: np.ndarray  # (R, K+1)
    leader_err: np.ndarray  # (R, K+1)
    follower_err: np.ndarray  # (R, K+1)
    all_inside: np.ndarray  # (R, K+1) bool
    leader1: np.ndarray  # (R, K+1, 2)
    t_rec: np.ndarray  # (Kr,)
    xi: np.ndarray  # (R, Kr, 3)
    r: np.ndarray  # (R, Kr, 2)
    leader_pos: np.ndarray  # (R, Kr, N_L, 2)
    follower_pos: np.ndarray  # (R, Kr, N_L, F, 2)
    leader_err_each: np.ndarray  # (R, Kr, N_L)
    init: InitialState
    p_s: np.ndarray  # (R, 2)
    u: np.ndarray  # (R, 2)
    overshoot: np.ndarray  # (R,) s - D within the arrival step, m (nan if not arrived)
    dt: float
    record_every: int
    R_A: float
    D: float
    goal: np.ndarray  # (2,)
    metrics: dict[str, np.ndarray] = field(default_factory=dict)
    follower_vel: np.ndarray | None = None  # (R, Kr, N_L, F, 2) recorded velocities, m/s

    @property
    def n_runs(self) -> int:
        return int(self.s.shape[0])

    def select(self, idx: Any) -> SimResult:
        """The runs ``idx`` (a slice or index array) as a new result."""
        per_run = ("s", "sdot", "leader_err", "follower_err", "all_inside", "leader1", "xi",
                   "r", "leader_pos", "follower_pos", "leader_err_each", "p_s", "u",
                   "overshoot", "follower_vel")
        kw = {f: getattr(self, f)[idx] for f in per_run}
        return SimResult(t=self.t, t_rec=self.t_rec, init=self.init.select(idx), dt=self.dt,
                         record_every=self.record_every, R_A=self.R_A, D=self.D,
                         goal=self.goal, metrics={k: v[idx] for k, v in self.metrics.items()},
                         **kw)


def _frame(u: np.ndarray) -> np.ndarray:
    """Rotation with rows (u, u_perp): world -> route frame. (R, 2) -> (R, 2, 2)."""
    perp = np.stack([-u[:, 1], u[:, 0]], axis=-1)
    return np.stack([u, perp], axis=1)


def mission_rate_params(mission, kappa: np.ndarray, column: bool = True) -> RateParams:
    """The mission's schedule (with any extension fields) with per-run kappa (R, 1) or (R,)."""
    k = np.asarray(kappa, dtype=float)
    return dataclasses.replace(mission.rate_params, kappa=k[:, None] if column else k)


def simulate(mission, init: InitialState, *, T: float | None = None, record_every: int = 20,
             chunk: int | None = None, block: int | None = 16,
             progress: Progress | None = None) -> SimResult:
    """Integrate R runs of the closed loop over [0, T] (default the mission's T) with step dt.

    ``init`` gives each run's bearing, oscillator state, leader and follower positions and
    velocities, and kappa. Returns a :class:`SimResult` with :func:`run_metrics` filled in.
    ``block``: steps advanced per numpy call where exact (small swarms, no finite braking;
    steps with an oscillator region crossing or an arrival are taken one by one); 1 or None
    forces single steps. Both give RK4 to rounding.
    """
    h = mission.dt
    T = mission.T if T is None else float(T)
    K = int(round(T / h))
    R, nl, nf = init.n_runs, mission.n_clusters, mission.n_followers
    goal = mission.goal_array
    p_s, u = route(goal, mission.D, init.bearing)  # (R, 2)
    Rot = _frame(u)  # (R, 2, 2)
    sigma, rho = mission.sigma_array, mission.rho_array
    sig_rf = np.einsum("rab,ib->rai", Rot, sigma)  # (R, 2, N_L) station offsets, route frame
    rho_rf = np.einsum("rab,lb->ral", Rot, rho)  # (R, 2, F)
    # initial error state in the route frame
    pt0 = init.leader_pos - p_s[:, None, :] - sigma  # (R, N_L, 2)
    e0 = init.follower_pos - init.leader_pos[:, :, None, :] - rho  # (R, N_L, F, 2)
    sw = SwarmStepper(mission.M_L, mission.K_F, mission.C_F, h)
    dim = sw.dim
    Z0 = np.empty((R, 2, dim))
    Z0[:, :, :nl] = np.einsum("rab,rib->rai", Rot, pt0)
    Z0[:, :, nl:] = np.concatenate([np.einsum("rab,rilb->rail", Rot, e0),
                                    np.einsum("rab,rilb->rail", Rot, init.follower_vel)],
                                   axis=-1).reshape(R, 2, nl * 2 * nf)
    osc = ChuaStepper(mission.oscillator, h)
    rp = mission_rate_params(mission, init.kappa, column=False)  # kappa (R,) against stages (4, R)
    D, R_A = mission.D, mission.R_A
    Rg = mission.R_geom
    perp = Rot[:, 1]  # (R, 2)

    t = np.arange(K + 1) * h
    rec_idx = np.arange(0, K + 1, record_every)
    Kr = rec_idx.size
    out = dict(
        s=np.empty((R, K + 1)), sdot=np.empty((R, K + 1)), leader_err=np.empty((R, K + 1)),
        follower_err=np.zeros((R, K + 1)), all_inside=np.empty((R, K + 1), bool),
        leader1=np.empty((R, K + 1, 2)), xi=np.empty((R, Kr, 3)), r=np.empty((R, Kr, 2)),
        leader_pos=np.empty((R, Kr, nl, 2)), follower_pos=np.empty((R, Kr, nl, nf, 2)),
        follower_vel=np.empty((R, Kr, nl, nf, 2)), leader_err_each=np.empty((R, Kr, nl)))
    overshoot = np.full(R, np.nan)
    per_step = R * 2 * dim
    # several steps per numpy call where that is exact: dense swarm matrices and a rate that
    # depends on s only through the stop (no finite braking)
    blockable = sw.mode == "dense" and not np.any(np.asarray(rp.brake_distance) > 0)
    block = int(block) if blockable and block is not None else 1
    C = chunk or int(max(16, min(2000, 2_000_000 // max(per_step, 1))))
    C = max(block, C - C % block)
    bufZ = np.empty((C + 1, R, 2, dim))
    bufL = bufZ[..., :nl]  # (C+1, R, 2, N_L) views
    bufF = bufZ[..., nl:].reshape(C + 1, R, 2, nl, 2 * nf)
    bufS = np.empty((C + 1, R))
    bufX = np.empty((C + 1, 3, R))  # oscillator state, transposed layout
    bufSD = np.empty((C + 1, R))
    bufZ[0], bufS[0], bufX[0] = Z0, 0.0, np.asarray(init.xi0, dtype=float).T

    def positions(L, F, S, r_idx):
        """Route-frame positions about the goal: leaders (m, 2, N_L), followers (m, 2, N_L, F)."""
        lead = L + sig_rf[r_idx]
        lead[:, 0] += (S - D)[:, None]
        fol = lead[..., None] + rho_rf[r_idx][:, :, None, :] + F[..., :nf]
        return lead, fol

    def flush(k0: int, n: int) -> None:
        """Metrics and records of samples k0 .. k0+n-1 from the chunk buffers."""
        L, F, S = bufL[:n], bufF[:n], bufS[:n]  # (n, R, 2, N_L), (n, R, 2, N_L, 2F), (n, R)
        sl = slice(k0, k0 + n)
        out["s"][:, sl] = S.T
        out["sdot"][:, sl] = bufSD[:n].T
        lsq = L[:, :, 0] ** 2 + L[:, :, 1] ** 2  # (n, R, N_L)
        lmax = np.sqrt(lsq.max(axis=-1))  # (n, R)
        out["leader_err"][:, sl] = lmax.T
        fmax = np.zeros_like(lmax)
        if nf:
            E = F[..., :nf]  # (n, R, 2, N_L, F)
            fmax = np.sqrt((E[:, :, 0] ** 2 + E[:, :, 1] ** 2).max(axis=(-1, -2)))
            out["follower_err"][:, sl] = fmax.T
        # every agent inside the area? decided by bounds where possible, exactly otherwise
        dist = np.abs(S - D)
        slack = Rg + lmax + fmax
        inside = dist + slack <= R_A  # (n, R)
        amb = ~inside & (dist - slack <= R_A)
        if amb.any():
            ki, ri = np.nonzero(amb)
            lead, fol = positions(L[ki, ri], F[ki, ri], S[ki, ri], ri)
            ok = (lead[:, 0] ** 2 + lead[:, 1] ** 2 <= R_A**2).all(axis=-1)
            if nf:
                ok &= (fol[:, 0] ** 2 + fol[:, 1] ** 2 <= R_A**2).all(axis=(-1, -2))
            inside[ki, ri] = ok
        out["all_inside"][:, sl] = inside.T
        # noiseless leader 1 in the mission plane (for the predictor)
        along = (S - D + L[:, :, 0, 0])[..., None]  # (n, R, 1)
        out["leader1"][:, sl] = (goal + sigma[0] + along * u + L[:, :, 1, 0][..., None] * perp
                                 ).transpose(1, 0, 2)
        sel = np.flatnonzero((np.arange(k0, k0 + n) % record_every) == 0)
        if sel.size:
            j = (k0 + sel) // record_every
            m = sel.size
            ks = np.repeat(sel, R)
            rs = np.tile(np.arange(R), m)
            lead, fol = positions(L[ks, rs], F[ks, rs], S[ks, rs], rs)
            lead = lead.reshape(m, R, 2, nl)
            fol = fol.reshape(m, R, 2, nl, nf)
            out["xi"][:, j] = bufX[sel].transpose(2, 0, 1)
            out["r"][:, j] = (((S[sel] - D)[:, :, None] * u) + goal).transpose(1, 0, 2)
            out["leader_pos"][:, j] = (np.einsum("nrai,rab->nrib", lead, Rot)
                                       + goal).transpose(1, 0, 2, 3)
            if nf:
                out["follower_pos"][:, j] = (np.einsum("nrail,rab->nrilb", fol, Rot)
                                             + goal).transpose(1, 0, 2, 3, 4)
                out["follower_vel"][:, j] = np.einsum(  # w = qdot, route frame -> plane
                    "nrail,rab->nrilb", F[sel][..., nf:], Rot).transpose(1, 0, 2, 3, 4)
            out["leader_err_each"][:, j] = np.sqrt(lsq[sel]).transpose(1, 0, 2)

    tcol = (RK4_STAGE_TIMES * h)[:, None]  # (4, 1) stage time offsets
    wts = RK4_WEIGHTS * h

    def one_step(k: int, nb: int) -> None:
        """Advance sample k (buffer slot nb) by one RK4 step into slot nb + 1."""
        s = bufS[nb]
        xnew, st = osc.step_T(bufX[nb])  # st: (4, R) xi_1 at the stages
        SD = rate(k * h + tcol, s, st, rp)  # (4, R): eq:schedule at the stages
        bufSD[nb] = SD[0]
        s_new = bufS[nb + 1]
        np.add(s, wts @ SD, out=s_new)
        sw.step(bufZ[nb], SD.T, bufZ[nb + 1])
        arrived = (s < D) & (s_new >= D - ARRIVAL_TOL)
        if arrived.any():
            over = s_new[arrived] - D
            overshoot[arrived] = over
            s_new[arrived] = D
            ar = np.flatnonzero(arrived)
            bufZ[nb + 1, ar, 0, :nl] += over[:, None]  # r jumps back to the goal
        bufX[nb + 1] = xnew

    tblk = (np.arange(block)[:, None] + RK4_STAGE_TIMES[None, :])[:, :, None] * h  # (B, 4, 1)

    def block_steps(k: int, nb: int) -> bool:
        """Advance ``block`` steps at once; False (nothing written) if a run's oscillator
        stages cross |xi_1| = 1 or a run arrives inside the block (then step one by one)."""
        xs, st, ok = osc.block_T(bufX[nb], block)  # (B, 3, R), (B, 4, R)
        if not ok.all():
            return False
        s = bufS[nb]
        SD = rate(k * h + tblk, s, st, rp)  # (B, 4, R): the stop test uses s_k, see below
        path = np.cumsum(np.concatenate([s[None], np.tensordot(wts, SD, (0, 1))]), axis=0)
        if np.any((s < D) & (path[-1] >= D - ARRIVAL_TOL)):
            return False  # an arrival: the per-step stop rule handles it
        # no run crosses D inside the block, so s_k < D <=> s_{k+j} < D: same rates as per step
        bufS[nb + 1:nb + 1 + block] = path[1:]
        bufX[nb + 1:nb + 1 + block] = xs
        bufSD[nb:nb + block] = SD[:, 0]
        sw.block(bufZ[nb], SD, bufZ[nb + 1:nb + 1 + block])
        return True

    nb = 0
    k0 = 0
    k = 0
    while k < K:
        n = 1
        if block > 1 and k + block <= K and nb + block <= C:
            if block_steps(k, nb):
                k += block
                nb += block
                n = 0
            else:
                n = block
        for _ in range(min(n, K - k, C - nb)):
            one_step(k, nb)
            k += 1
            nb += 1
        if nb == C:
            flush(k0, C)
            k0 += C
            for buf in (bufZ, bufS, bufX):
                buf[0] = buf[C]
            nb = 0
            if progress is not None:
                progress(k, K)
    bufSD[nb] = rate(K * h, bufS[nb], bufX[nb][0], rp)
    flush(k0, nb + 1)
    if progress is not None:
        progress(K, K)
    res = SimResult(t=t, t_rec=t[rec_idx], init=init, p_s=p_s, u=u, overshoot=overshoot,
                    dt=h, record_every=record_every, R_A=mission.R_A, D=mission.D, goal=goal,
                    **out)
    res.metrics = run_metrics(res)
    return res


def _first(mask: np.ndarray) -> np.ndarray:
    """Index of the first True along the last axis, -1 where none. (R, K) -> (R,)."""
    idx = mask.argmax(axis=-1)
    return np.where(mask.any(axis=-1), idx, -1)


def run_metrics(res: SimResult, settle: float = 5.0) -> dict[str, np.ndarray]:
    """Per-run metrics of Section V-B, (R,) arrays (nan where undefined within the horizon).

    T_A: first sample with D - s <= R_A (reference inside the area); T_g: first sample with
    s >= D (both to within ``ARRIVAL_TOL``). rate_min/rate_max: the rate at the samples
    before T_g. leader_err_entry, leader_err_after_arrival: max_i |ptilde_i| at T_A and at
    the first sample after arrival (the T_g sample, which includes the overshoot step).
    follower_peak: max_il |e_il| over [settle, T_g). stop_transient: max_il |e_il| from T_g
    on. all_inside: first sample at which every agent is in the area; left_after_inside: some
    agent is outside at a later sample.
    """
    t = res.t
    R = res.n_runs
    iA = _first(res.s >= res.D - res.R_A - ARRIVAL_TOL)
    ig = _first(res.s >= res.D)
    m: dict[str, np.ndarray] = {k: np.full(R, np.nan) for k in (
        "T_A", "T_g", "rate_min", "rate_max", "leader_err_entry", "leader_err_after_arrival",
        "follower_peak", "stop_transient", "all_inside")}
    m["left_after_inside"] = np.zeros(R, bool)
    i_in = _first(res.all_inside)
    ks = int(np.ceil(settle / res.dt - 1e-9))
    for j in range(R):
        if iA[j] >= 0:
            m["T_A"][j] = t[iA[j]]
            m["leader_err_entry"][j] = res.leader_err[j, iA[j]]
        end = ig[j] if ig[j] >= 0 else t.size
        if ig[j] >= 0:
            m["T_g"][j] = t[ig[j]]
            m["leader_err_after_arrival"][j] = res.leader_err[j, ig[j]]
            m["stop_transient"][j] = res.follower_err[j, ig[j]:].max()
        if end > 0:
            m["rate_min"][j] = res.sdot[j, :end].min()
            m["rate_max"][j] = res.sdot[j, :end].max()
        if end > ks:
            m["follower_peak"][j] = res.follower_err[j, ks:end].max()
        if i_in[j] >= 0:
            m["all_inside"][j] = t[i_in[j]]
            m["left_after_inside"][j] = not res.all_inside[j, i_in[j]:].all()
    return m
