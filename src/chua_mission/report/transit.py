"""Fig. transit: one chaotic and one constant-rate run, rate, distance and errors over time.

:class:`TransitTrace` holds one run's histories; :func:`transit_trace` builds it from position
histories (simulation output or a flight log).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from chua_mission.report.style import (
    COLUMN_WIDTH_IN,
    FOLLOWER_COLOR,
    FOLLOWER_FLOOR_M,
    LEADER_FLOOR_M,
    _as,
    _leader_color,
    _positions,
    _same_len,
    _stride,
    _style,
    first_crossing,
)


@dataclass(frozen=True)
class TransitTrace:
    """One run's histories for Fig. transit.

    t: (K,) s.  s: (K,) reference progress along the route, m.  sdot: (K,) commanded rate, m/s.
    leader_speed: (K, N_L) m/s.  follower_speed: (K, F) m/s (any F >= 0, e.g. all followers).
    leader_err: (K,) max_i ||p~_i||, m.  follower_err: (K,) max_{i,l} ||e_il||, m.
    """

    t: np.ndarray
    s: np.ndarray
    sdot: np.ndarray
    leader_speed: np.ndarray
    follower_speed: np.ndarray
    leader_err: np.ndarray
    follower_err: np.ndarray

    def checked(self, name: str) -> TransitTrace:
        t = _as(self.t, 1, f"{name}.t")
        out = TransitTrace(
            t=t,
            s=_as(self.s, 1, f"{name}.s"),
            sdot=_as(self.sdot, 1, f"{name}.sdot"),
            leader_speed=_as(self.leader_speed, 2, f"{name}.leader_speed"),
            follower_speed=_as(self.follower_speed, 2, f"{name}.follower_speed"),
            leader_err=_as(self.leader_err, 1, f"{name}.leader_err"),
            follower_err=_as(self.follower_err, 1, f"{name}.follower_err"),
        )
        _same_len(t, **{f"{name}.{k}": getattr(out, k) for k in
                        ("s", "sdot", "leader_speed", "follower_speed", "leader_err",
                         "follower_err")})
        return out


def transit_trace(
    t: np.ndarray,
    s: np.ndarray,
    sdot: np.ndarray,
    leaders: np.ndarray,
    followers: np.ndarray,
    *,
    p_s: Sequence[float],
    u: Sequence[float],
    sigma: np.ndarray,
    rho: np.ndarray,
    leader_vel: np.ndarray | None = None,
    follower_vel: np.ndarray | None = None,
) -> TransitTrace:
    """A :class:`TransitTrace` from position histories (simulation output or a flight log).

    t: (K,) s.  s: (K,) m.  sdot: (K,) m/s.  leaders: (K, N_L, 2) m.  followers:
    (K, N_L, F, 2) m.  p_s, u: (2,) deployment point (m) and unit route direction, so that
    r = p_s + u s (eq:reference).  sigma: (N_L, 2), rho: (F, 2) offsets, m.
    leader_vel, follower_vel: velocities of the same shapes, m/s; when omitted they are
    finite differences of the positions (np.gradient), which smooths the jump at T_g over one
    sample.  Errors: leader max_i ||p_i - r - sigma_i|| and follower
    max_{i,l} ||q_il - p_i - rho_l||, m.
    """
    t = _as(t, 1, "t")
    lp, fp = _positions(leaders, followers)
    _same_len(t, leaders=lp)
    r = np.asarray(p_s, dtype=float) + np.asarray(u, dtype=float) * np.asarray(s)[:, None]
    lead_e = lp - r[:, None] - np.asarray(sigma, dtype=float)[None]  # (K, N_L, 2)
    fol_e = fp - lp[:, :, None] - np.asarray(rho, dtype=float)[None, None]  # (K, N_L, F, 2)
    lv = np.gradient(lp, t, axis=0) if leader_vel is None else np.asarray(leader_vel, float)
    fv = np.gradient(fp, t, axis=0) if follower_vel is None else np.asarray(follower_vel, float)
    K = t.shape[0]
    return TransitTrace(
        t=t,
        s=np.asarray(s, dtype=float),
        sdot=np.asarray(sdot, dtype=float),
        leader_speed=np.linalg.norm(lv, axis=-1),  # (K, N_L)
        follower_speed=np.linalg.norm(fv, axis=-1).reshape(K, -1),  # (K, N_L*F)
        leader_err=np.linalg.norm(lead_e, axis=-1).max(axis=-1),
        follower_err=np.linalg.norm(fol_e, axis=-1).reshape(K, -1).max(axis=-1),
    ).checked("trace")


def transit_figure(
    chaotic: TransitTrace,
    constant: TransitTrace,
    *,
    D: float,
    R_A: float,
    v_min: float,
    v_max: float,
    t_max: float | None = None,
) -> Figure:
    """Fig. transit: a chaotic and a constant-rate (dashed) run in four stacked panels.

    From top: commanded rate sdot and agent speeds (m/s) with the band [v_min, v_max]
    (eq:band); reference distance to the goal D - s (m) with the v_min/v_max cone and the
    entry window of eq:windows shaded; leader error max_i ||p~_i|| (m, log, floor 1e-12 m);
    follower error max ||e|| (cm, log, floor 0.05 cm).  D, R_A in m; v_min, v_max in m/s;
    t_max: right end of the time axis, s (default: end of the chaotic run).
    """
    ch = chaotic.checked("chaotic")
    co = constant.checked("constant")
    t_end = float(ch.t[-1]) if t_max is None else float(t_max)
    entry = ((D - R_A) / v_max, (D - R_A) / v_min)
    with _style():
        fig = Figure(figsize=(COLUMN_WIDTH_IN, 6.2), layout="constrained")
        axes = fig.subplots(4, 1, sharex=True, height_ratios=(1.2, 1.1, 0.9, 0.9))
        a_rate, a_dist, a_lead, a_fol = axes

        _rate_panel(a_rate, ch, co, v_min, v_max)
        _distance_panel(a_dist, ch, co, D, R_A, v_min, v_max, entry, t_end)
        _error_panels(a_lead, a_fol, ch, co, t_end)
        for ax in axes:
            ax.grid(True, lw=0.3, alpha=0.5)
    return fig


def _rate_panel(a_rate, ch: TransitTrace, co: TransitTrace, v_min: float, v_max: float) -> None:
    """Panel 1: the rate and the speeds against the band."""
    for tr, ls, tag in ((co, "--", "constant"), (ch, "-", "chaotic")):
        k = _stride(len(tr.t))
        tt = tr.t[::k]
        if tr.follower_speed.shape[1]:
            a_rate.plot(tt, tr.follower_speed[::k], color=FOLLOWER_COLOR, lw=0.35, ls=ls,
                        alpha=0.7 if tag == "chaotic" else 0.45)
        for i in range(tr.leader_speed.shape[1]):
            a_rate.plot(tt, tr.leader_speed[::k, i], color=_leader_color(i), lw=0.8, ls=ls)
        a_rate.plot(tt, tr.sdot[::k], color="k", lw=0.9, ls=ls, gid=f"sdot-{tag}")
    for v, gid in ((v_min, "band-lo"), (v_max, "band-hi")):
        a_rate.axhline(v, color="k", ls=":", lw=0.7, gid=gid)
    top = max(1.6 * v_max, 1.05 * float(np.max(ch.sdot)))
    a_rate.set_ylim(0.0, top)
    a_rate.set_ylabel("rate, speed (m/s)")
    handles = [
        Line2D([], [], color="k", lw=0.9, label=r"$\dot s$ chaotic"),
        Line2D([], [], color="k", lw=0.9, ls="--", label=r"$\dot s$ constant"),
        Line2D([], [], color=_leader_color(0), lw=0.8, label="leaders"),
        Line2D([], [], color=FOLLOWER_COLOR, lw=0.8, label="followers"),
        Line2D([], [], color="k", ls=":", lw=0.7,
               label=rf"band [{v_min:g}, {v_max:g}] m/s"),
    ]
    a_rate.legend(handles=handles, loc="upper right", ncols=3, fontsize=5.5,
                  columnspacing=0.8)


def _distance_panel(a_dist, ch: TransitTrace, co: TransitTrace, D: float, R_A: float,
                    v_min: float, v_max: float, entry: tuple[float, float],
                    t_end: float) -> None:
    """Panel 2: reference distance to the goal, cone and entry window."""
    tc = np.linspace(0.0, t_end, 400)
    a_dist.axvspan(*entry, color="tab:green", alpha=0.13, lw=0, gid="entry-window",
                   label=f"entry window [{entry[0]:.1f}, {entry[1]:.1f}] s")
    for v, gid in ((v_max, "cone-vmax"), (v_min, "cone-vmin")):
        a_dist.plot(tc, np.maximum(D - v * tc, 0.0), color="0.35", ls=":", lw=0.7, gid=gid)
    a_dist.axhline(R_A, color="tab:green", ls="-.", lw=0.6, gid="R_A")
    for tr, ls, tag in ((ch, "-", "chaotic"), (co, "--", "constant")):
        k = _stride(len(tr.t))
        a_dist.plot(tr.t[::k], D - tr.s[::k], color="k", ls=ls, lw=0.9,
                    label=f"{tag}, $T_A$ = {first_crossing(tr.t, D - tr.s, R_A):.1f} s")
    a_dist.plot([], [], color="0.35", ls=":", lw=0.7,
                label=rf"cone $D-v t$, $v$ = {v_min:g}, {v_max:g} m/s")
    a_dist.plot([], [], color="tab:green", ls="-.", lw=0.6, label=rf"$R_A$ = {R_A:g} m")
    a_dist.set_ylim(-0.03 * D, 1.05 * D)
    a_dist.set_ylabel(r"ref. distance to goal $D-s$ (m)")
    a_dist.legend(loc="upper right", fontsize=5.5)


def _error_panels(a_lead, a_fol, ch: TransitTrace, co: TransitTrace, t_end: float) -> None:
    """Panels 3-4: leader and follower errors on log axes with display floors."""
    for tr, ls, tag in ((ch, "-", "chaotic"), (co, "--", "constant")):
        k = _stride(len(tr.t))
        a_lead.semilogy(tr.t[::k], np.maximum(tr.leader_err[::k], LEADER_FLOOR_M),
                        color="tab:blue", ls=ls, lw=0.8, label=tag, gid=f"lead-{tag}")
        a_fol.semilogy(tr.t[::k], 100.0 * np.maximum(tr.follower_err[::k], FOLLOWER_FLOOR_M),
                       color="tab:red", ls=ls, lw=0.8, label=tag, gid=f"fol-{tag}")
    # Axes reach down to the display floor only if the data do (the floors are applied to
    # the data above), so no decades are wasted on empty axis.
    lead_min = min(float(np.max([tr.leader_err.min(), LEADER_FLOOR_M])) for tr in (ch, co))
    a_lead.set_ylim(bottom=max(0.5 * LEADER_FLOOR_M, 0.2 * lead_min))
    a_fol.set_ylim(bottom=0.5 * 100.0 * FOLLOWER_FLOOR_M)
    a_lead.set_ylabel(r"$\max_i\|\tilde p_i\|$ (m)")
    a_fol.set_ylabel(r"$\max\|e_{i\ell}\|$ (cm)")
    a_lead.legend(loc="upper right", ncols=2)
    a_fol.legend(loc="upper right", ncols=2)
    a_fol.set_xlabel("time $t$ (s)")
    a_fol.set_xlim(0.0, t_end)
