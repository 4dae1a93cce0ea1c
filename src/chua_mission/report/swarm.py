"""Figs. swarm2d and poscons: the swarm in the mission plane, raw and formation-compensated.

poscons places its inset in the emptiest corner or edge of the axes.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from chua_mission.report.style import (
    COLUMN_WIDTH_IN,
    FOLLOWER_COLOR,
    _as,
    _leader_color,
    _positions,
    _same_len,
    _stride,
    _style,
)


def _route_and_area(ax: Axes, p_s: np.ndarray, goal: np.ndarray, R_A: float) -> None:
    ax.plot([p_s[0], goal[0]], [p_s[1], goal[1]], color="k", ls="--", lw=0.8, gid="route",
            label="route")
    ax.add_patch(Circle(tuple(goal), R_A, fill=False, ls=":", lw=0.9, color="k", gid="area"))
    ax.plot([], [], color="k", ls=":", lw=0.9, label=rf"$\partial\mathcal{{A}}$, $R_A$={R_A:g} m")


def swarm2d_figure(
    leaders: np.ndarray,
    followers: np.ndarray,
    *,
    p_s: Sequence[float],
    goal: Sequence[float],
    R_A: float,
) -> Figure:
    """Fig. swarm2d: mission-plane trajectories of the large-displacement demonstration.

    leaders: (K, N_L, 2) m.  followers: (K, N_L, F, 2) m (follower l of cluster i).
    p_s, goal: (2,) route endpoints, m (route drawn dashed).  R_A: area radius, m (dotted).
    Leaders in colour, followers grey; open markers initial, filled markers final positions.
    """
    lp, fp = _positions(leaders, followers)
    p_s = _as(p_s, 1, "p_s", last=2)
    goal = _as(goal, 1, "goal", last=2)
    K, N_L, F, _ = fp.shape
    k = _stride(K)
    with _style():
        fig = Figure(figsize=(COLUMN_WIDTH_IN, 3.4), layout="constrained")
        ax = fig.subplots()
        fol = fp[::k].reshape(-1, N_L * F, 2)  # (K', N_L*F, 2)
        ax.plot(fol[:, :, 0], fol[:, :, 1], color=FOLLOWER_COLOR, lw=0.3, alpha=0.8)
        f0, f1 = fp[0].reshape(-1, 2), fp[-1].reshape(-1, 2)
        ax.plot(f0[:, 0], f0[:, 1], "o", ms=2.2, mfc="none", mec="0.45", mew=0.5,
                gid="followers-initial")
        ax.plot(f1[:, 0], f1[:, 1], "o", ms=2.2, color="0.45", gid="followers-final")
        for i in range(N_L):
            c = _leader_color(i)
            ax.plot(lp[::k, i, 0], lp[::k, i, 1], color=c, lw=0.9, label=f"leader {i + 1}")
            ax.plot(*lp[0, i], "o", ms=4.5, mfc="white", mec=c, mew=1.0, gid=f"leader{i+1}-initial")
            ax.plot(*lp[-1, i], "o", ms=4.5, color=c, mec="k", mew=0.4, gid=f"leader{i+1}-final")
        ax.plot([], [], color=FOLLOWER_COLOR, lw=0.8, label="followers")
        _route_and_area(ax, p_s, goal, R_A)
        ax.plot([], [], "o", ms=3.5, mfc="none", mec="k", mew=0.7, label="initial")
        ax.plot([], [], "o", ms=3.5, color="k", label="final")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("$x$ east (m)")
        ax.set_ylabel("$y$ north (m)")
        ax.grid(True, lw=0.3, alpha=0.5)
        fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncols=4,
                   fontsize=5.5, columnspacing=1.0)
    return fig


INSET_SIZE = (0.34, 0.32)  # inset width, height in axes fractions


def _occupied_cells(ax: Axes, pts: np.ndarray, n: int = 40) -> np.ndarray:
    """Centres (axes fractions) of the cells of an n x n grid that contain any of ``pts``.

    Cells, not samples, are counted: a swarm parked at the goal for minutes must not outweigh
    a long trajectory crossing a corner.
    """
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    frac = (pts - [x0, y0]) / [x1 - x0, y1 - y0]  # (P, 2) in axes fractions
    return (np.unique(np.floor(frac * n), axis=0) + 0.5) / n


def _covered(cells: np.ndarray, box: tuple[float, float, float, float]) -> int:
    """Number of ``cells`` inside box (left, bottom, width, height), axes fractions."""
    bx, by, w, h = box
    return int(np.count_nonzero((cells[:, 0] > bx) & (cells[:, 0] < bx + w)
                                & (cells[:, 1] > by) & (cells[:, 1] < by + h)))


def _emptiest_box(cells: np.ndarray, w: float, h: float, pad: float = 0.02
                  ) -> tuple[float, float, float, float]:
    """The corner or edge-centre box (left, bottom, w, h) covering fewest ``cells`` (axes
    fractions); ties go to the first of upper right, upper left, lower left, lower right."""
    lo, hi_x, hi_y = pad, 1.0 - pad - w, 1.0 - pad - h
    mid_x, mid_y = 0.5 - w / 2, 0.5 - h / 2
    corners = [(hi_x, hi_y), (lo, hi_y), (lo, lo), (hi_x, lo), (lo, mid_y), (hi_x, mid_y),
               (mid_x, lo), (mid_x, hi_y)]
    return min(((x, y, w, h) for x, y in corners), key=lambda b: _covered(cells, b))


def poscons_figure(
    t: np.ndarray,
    leaders: np.ndarray,
    followers: np.ndarray,
    *,
    sigma: np.ndarray,
    rho: np.ndarray,
    reference: np.ndarray,
    inset_until: float = 60.0,
) -> Figure:
    """Fig. poscons: the swarm2d flight after subtracting the formation offsets.

    t: (K,) s.  leaders: (K, N_L, 2) m.  followers: (K, N_L, F, 2) m.
    sigma: (N_L, 2) leader station offsets, m; rho: (F, 2) follower offsets, m; leaders are
    drawn as p_i - sigma_i and followers as q_il - sigma_i - rho_l (both equal r at zero error).
    reference: (K, 2) r(t), m (dashed).  inset_until: the inset shows x-deviations of the
    compensated positions from r_x over [t0, inset_until], s.
    """
    t = _as(t, 1, "t")
    lp, fp = _positions(leaders, followers)
    sigma = _as(sigma, 2, "sigma", last=2)
    rho = _as(rho, 2, "rho", last=2)
    ref = _as(reference, 2, "reference", last=2)
    _same_len(t, leaders=lp, reference=ref)
    K, N_L, F, _ = fp.shape
    if sigma.shape[0] != N_L or rho.shape[0] != F:
        raise ValueError(f"sigma {sigma.shape} / rho {rho.shape}: must be ({N_L}, 2) / ({F}, 2)")
    lc = lp - sigma[None]  # (K, N_L, 2)
    fc = fp - sigma[None, :, None] - rho[None, None]  # (K, N_L, F, 2)
    k = _stride(K)
    with _style():
        fig = Figure(figsize=(COLUMN_WIDTH_IN, 3.4), layout="constrained")
        ax = fig.subplots()
        fol = fc[::k].reshape(-1, N_L * F, 2)
        ax.plot(fol[:, :, 0], fol[:, :, 1], color=FOLLOWER_COLOR, lw=0.3, alpha=0.8)
        for i in range(N_L):
            ax.plot(lc[::k, i, 0], lc[::k, i, 1], color=_leader_color(i), lw=0.9,
                    label=rf"leader {i + 1} $-\sigma_{i + 1}$")
        ax.plot([], [], color=FOLLOWER_COLOR, lw=0.8, label=r"followers $-\sigma_i-\rho_\ell$")
        ax.plot(ref[::k, 0], ref[::k, 1], color="k", ls="--", lw=1.0, label="reference $r$",
                gid="reference")
        ax.plot(*ref[-1], "*", color="k", ms=5, label="goal")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("compensated $x$ east (m)")
        ax.set_ylabel("compensated $y$ north (m)")
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.margins(0.08)
        fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncols=3,
                   fontsize=5.5, columnspacing=1.0)

        _deviation_inset(fig, ax, t, lc, fc, fol, ref, k, inset_until)
    return fig


def _deviation_inset(fig, ax, t: np.ndarray, lc: np.ndarray, fc: np.ndarray, fol: np.ndarray,
                     ref: np.ndarray, k: int, inset_until: float) -> None:
    """The inset: x-deviation of the compensated positions from the reference over the first
    ``inset_until`` seconds, in the emptiest corner of ``ax``."""
    fig.canvas.draw()  # fixes the data limits so the emptiest corner can be chosen
    pts = np.concatenate([lc[::k].reshape(-1, 2), fol.reshape(-1, 2), ref[::k]])
    cells = _occupied_cells(ax, pts)
    # The inset's frame plus room for its tick labels (left, bottom) must be empty.
    lab_l, lab_b = 0.11, 0.10
    bx, by, _, _ = _emptiest_box(cells, INSET_SIZE[0] + lab_l, INSET_SIZE[1] + lab_b)
    inset_box = (bx + lab_l, by + lab_b, *INSET_SIZE)
    ins = ax.inset_axes(inset_box, gid="inset")
    w = t <= t[0] + inset_until
    kw = _stride(int(w.sum()), 1500)
    tw = t[w][::kw]
    dfx = (fc[w][::kw, :, :, 0] - ref[w][::kw, None, None, 0]).reshape(len(tw), -1)
    ins.plot(tw, dfx, color=FOLLOWER_COLOR, lw=0.3)
    for i in range(lc.shape[1]):  # N_L
        ins.plot(tw, lc[w][::kw, i, 0] - ref[w][::kw, 0], color=_leader_color(i), lw=0.7)
    ins.axhline(0.0, color="k", ls="--", lw=0.6)
    ins.set_xlim(tw[0], tw[-1])
    ins.tick_params(labelsize=5, length=2, pad=1)
    ins.set_xlabel("$t$ (s)", fontsize=5, labelpad=0)
    ins.set_ylabel(r"$x-r_x$ (m)", fontsize=5, labelpad=0)
    ins.patch.set_alpha(0.9)
