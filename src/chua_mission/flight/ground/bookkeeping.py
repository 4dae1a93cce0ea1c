"""The transit's book-keeping, seen from outside the agents: formation errors, the divergence
guard, the log rows, the stop rule. One implementation for the centralised runner (which sees
every vehicle's telemetry) and the ground station of a distributed flight (which sees every
agent's CHUA_STATE); no agent reads any of it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from chua_mission.flight.ground.state import Flight

DIVERGENCE_HOLD_S = 1.0  # s beyond the bound before the transit is aborted
# the command guard: a follower whose acceleration commands, RMS over COMMAND_WINDOW_S, exceed
# COMMAND_FACTOR x its vehicle's horizontal acceleration limit (or 1.5 x its RMS over the
# transit's first window, a start's transient, if that is more) is asking for what its vehicle
# cannot do, second after second: the law has lost it (on PX4 SIH a 3.3 Hz runaway of the
# delay-compensated law's own loop reached 15-2200 m/s^2 RMS while the shape error grew slowly;
# flights that kept their formation stayed under 0.4 x the limit: docs/vehicle-models.md)
COMMAND_WINDOW_S = 1.0
COMMAND_FACTOR = 2.0


def divergence_bound(f: Flight) -> float:
    """Formation error (m) beyond which the transit is aborted: ``[flight] abort_error_m``,
    else max(5 m, R_A / 2) (half the area's radius: an agent that far from its slot has left
    the formation; the paper's mission stays within 1.2 m, its SITL short mission 3 m). The
    book raises it to 1.5 x the error at the transit's first period + 1 m (a perturbed start
    is a transient, not a divergence)."""
    if f.settings.abort_error_m > 0:
        return f.settings.abort_error_m
    return max(5.0, 0.5 * f.mission.R_A)


class Book:
    """Errors, guard, rows and stop rule of one transit (agents ``f.layout.agents``)."""

    def __init__(self, f: Flight, kinds: Sequence[str]) -> None:
        m, lay = f.mission, f.layout
        self.f = f
        self.ids = lay.agents
        self.nl, self.n = len(lay.leaders), len(lay.agents)
        self.sids = [f.spec[a].system_id for a in self.ids]
        self.sigma = m.sigma_array  # (N_L, 2)
        self.lead_of = np.array([lay.cluster_of[x] - 1 for x in lay.followers], dtype=int)
        self.rho_of = m.rho_array[[lay.index_of[x] - 1 for x in lay.followers]]
        self.goal = f.read_back[1]
        self.RA2 = m.R_A ** 2
        self.horizon = f.settings.max_time_s or m.T
        self.bound = divergence_bound(f)
        self.over_since: float | None = None
        self.settled_since: float | None = None
        self.first = True
        self.kinds = list(kinds)
        # the command guard's window of squared follower commands (off where the limit is inf)
        self.cmd_bound = np.array([COMMAND_FACTOR * f.spec[a].profile.xy_acc_max
                                   for a in lay.followers], dtype=float)
        self.cmd_sq = np.zeros((max(1, round(COMMAND_WINDOW_S / f.period)),
                                len(lay.followers)))
        self.cmd_k = 0

    def errors(self, P: np.ndarray, r: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, float, float, bool]:
        """(E (n, 2), |E| (n,), leader max, follower max, all inside) from the mission-frame
        positions P (n, >= 2) and the reference position r (2,)."""
        nl, n = self.nl, self.n
        E = np.empty((n, 2))
        E[:nl] = P[:nl, :2] - r - self.sigma
        E[nl:] = P[nl:, :2] - P[self.lead_of, :2] - self.rho_of
        en = np.hypot(E[:, 0], E[:, 1])
        lerr, ferr = float(en[:nl].max()), float(en[nl:].max()) if n > nl else 0.0
        d2 = np.sum((P[:, :2] - self.goal) ** 2, axis=1)
        return E, en, lerr, ferr, bool(np.all(d2 <= self.RA2))

    def guard(self, en: np.ndarray, active: set[str], sends_all: bool,
              CMD: np.ndarray | None = None) -> str | None:
        """The divergence guard: the abort reason once an agent has been beyond the bound
        for DIVERGENCE_HOLD_S (failed vehicles hold where they are: not counted); then the
        command guard on the laws' commands ``CMD`` (n, 2) of the period."""
        why = self._divergence(en, active, sends_all)
        if why is None and CMD is not None:
            why = self._runaway(CMD, active, sends_all)
        return why

    def _runaway(self, CMD: np.ndarray, active: set[str], sends_all: bool) -> str | None:
        """The command guard: the abort reason once a follower's acceleration commands, RMS
        over the last COMMAND_WINDOW_S, exceed its bound (COMMAND_FACTOR x its vehicle's
        xy_acc_max, raised to 1.5 x the first window's RMS); failed vehicles and non-finite
        commands count as zero."""
        if not self.cmd_bound.size or not np.isfinite(self.cmd_bound).any():
            return None
        u = np.asarray(CMD, dtype=float)[self.nl:, :2]
        sq = np.nan_to_num(u[:, 0] * u[:, 0] + u[:, 1] * u[:, 1], nan=0.0, posinf=0.0)
        if not sends_all:
            sq = np.where([a in active for a in self.ids[self.nl:]], sq, 0.0)
        N = self.cmd_sq.shape[0]
        self.cmd_sq[self.cmd_k % N] = sq
        self.cmd_k += 1
        if self.cmd_k < N:
            return None
        rms = np.sqrt(self.cmd_sq.mean(axis=0))
        if self.cmd_k == N:  # the start's own transient is no runaway
            self.cmd_bound = np.maximum(self.cmd_bound, 1.5 * rms)
            return None
        over = rms - self.cmd_bound
        worst = int(np.argmax(over))
        if not over[worst] > 0:
            return None
        aid = self.ids[self.nl + worst]
        why = (f"{aid} acceleration command {rms[worst]:.2f} m/s^2 RMS over "
               f"{COMMAND_WINDOW_S:g} s beyond {self.cmd_bound[worst]:.2f} m/s^2 "
               f"({COMMAND_FACTOR:g} x its vehicle's limit): the law's commands run away")
        self.f.event("abort", reason=why, command_rms=dict(zip(
            self.ids[self.nl:], [round(float(x), 4) for x in rms], strict=True)))
        return why

    def _divergence(self, en: np.ndarray, active: set[str], sends_all: bool) -> str | None:
        f = self.f
        if self.first:  # the start's own error is no divergence: a stable loop shrinks it
            self.bound = max(self.bound, 1.5 * float(en.max()) + 1.0)
            self.first = False
            f.event("divergence-bound", bound_m=self.bound)
        live = en if sends_all else np.where([a in active for a in self.ids], en, 0.0)
        worst = int(np.argmax(live))
        if live[worst] > self.bound:
            self.over_since = f.t if self.over_since is None else self.over_since
            if f.t - self.over_since >= DIVERGENCE_HOLD_S:
                why = (f"{self.ids[worst]} formation error {en[worst]:.3g} m beyond the "
                       f"divergence bound {self.bound:.3g} m for {DIVERGENCE_HOLD_S:g} s")
                f.event("abort", reason=why, errors=dict(zip(self.ids, en.tolist(),
                                                             strict=True)))
                return why
        else:
            self.over_since = None
        return None

    def record(self, P, V, CMD, E, en, lerr: float, ferr: float, inside: bool, s: float,
               sdot_point: float, sdot_applied: Sequence[float], stale: Sequence[bool]) -> None:
        """One period: a trajectory row per agent, the rows of the metrics, rate-stale
        transitions of the leaders as events."""
        f = self.f
        Pl, Vl, Cl, El = P.tolist(), V.tolist(), CMD.tolist(), E.tolist()
        t = f.t
        rows = []
        for j, aid in enumerate(self.ids):
            st = f.status[aid]
            flags = st.flags
            rate = ""
            if j < self.nl:
                rate = "%.6f" % sdot_applied[j]  # noqa: UP031
                if stale[j]:
                    f.counters["rate_stale_periods"] += 1
                if stale[j] != ("rate-stale" in flags):
                    if stale[j]:
                        flags.add("rate-stale")
                        f.event("rate-stale", agent=aid,
                                last_seq=f.net.seen.get(aid) if f.net is not None else None)
                        f.say(f"{aid}: rate stale: feedforward dropped to zero")
                    else:
                        flags.discard("rate-stale")
                        f.event("rate-restored", agent=aid)
            st.error = en[j]
            st.speed = math.hypot(Vl[j][0], Vl[j][1])
            p, v, c_, e = Pl[j], Vl[j], Cl[j], El[j]
            rows.append((t, aid, self.sids[j], p[0], p[1], p[2], v[0], v[1], self.kinds[j],
                         c_[0], c_[1], e[0], e[1], rate, "|".join(sorted(flags)) if flags
                         else ""))
        f.log.trajectory_rows(rows)
        R = f.rows
        R["t"].append(t)
        R["s"].append(s)
        R["sdot"].append(sdot_point)
        R["leader_err"].append(lerr)
        R["follower_err"].append(ferr)
        R["all_inside"].append(inside)

    def progress(self, fraction: float, rate: float, T_g: float | None) -> None:
        """After a period's record: the live status (progress, rate), the arrival at T_g
        (logged and said once) and the status callback."""
        f = self.f
        f.progress, f.rate_now = fraction, rate
        if T_g is not None and f.T_g is None:
            f.T_g = T_g
            f.event("arrived", T_g=T_g)
            f.say(f"reference reached the goal at T_g = {T_g:.2f} s: rate zero")
        if f.status_cb is not None:
            f.status_cb(f)

    def stop(self, inside: bool) -> bool:
        """After a period's record: True when the transit ends (horizon, or every agent
        inside the area for ``settle_s`` after T_g)."""
        f = self.f
        t = f.t
        if f.T_g is not None and inside:
            self.settled_since = t if self.settled_since is None else self.settled_since
        else:
            self.settled_since = None
        if t + f.period > self.horizon + 1e-9:
            return True
        if (not f.horizon and self.settled_since is not None
                and t - self.settled_since >= f.settings.settle_s):
            f.say(f"every agent inside the area for {f.settings.settle_s:g} s")
            return True
        return False
