"""Fig. chua: the attractor projection and the driving coordinate xi_1(t) (eq:chua)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from chua_mission.report.style import (
    COLUMN_WIDTH_IN,
    _as,
    _same_len,
    _stride,
    _style,
)


def chua_figure(
    t: np.ndarray,
    xi: np.ndarray,
    B1: float,
    *,
    attractor: np.ndarray | None = None,
    projection: tuple[int, int] = (0, 1),
) -> Figure:
    """Fig. chua: attractor projection and the driving coordinate xi_1(t) (eq:chua).

    t: (K,) mission time, s.  xi: (K, 3) oscillator state over that time (dimensionless).
    B1: clipping threshold of eq:schedule (dimensionless); drawn dashed at +-B1 on both panels.
    attractor: optional (M, 3) longer orbit, or (R, M, 3) several orbits drawn as separate
        curves, for the projection (default: ``xi``).
    projection: indices of the two coordinates shown in the top panel (default xi_1, xi_2).
    """
    t = _as(t, 1, "t")
    xi = _as(xi, 2, "xi", last=3)
    _same_len(t, xi=xi)
    if attractor is None:
        orbits = xi[None]
    else:
        orbits = np.asarray(attractor, dtype=float)
        orbits = orbits[None] if orbits.ndim == 2 else orbits
        _as(orbits, 3, "attractor", last=3)
    a, b = projection
    with _style():
        fig = Figure(figsize=(COLUMN_WIDTH_IN, 4.0), layout="constrained")
        ax1, ax2 = fig.subplots(2, 1, height_ratios=(1.25, 1.0))
        k = _stride(orbits.shape[0] * orbits.shape[1], 9000)
        ax1.plot(orbits[:, ::k, a].T, orbits[:, ::k, b].T, color="tab:blue", lw=0.3, alpha=0.8)
        names = (r"$\xi_1$", r"$\xi_2$", r"$\xi_3$")
        ax1.set_xlabel(names[a] + " (dimensionless)")
        ax1.set_ylabel(names[b] + " (dimensionless)")
        if a == 0:
            for sign, gid in ((1, "clip-hi"), (-1, "clip-lo")):
                ax1.axvline(sign * B1, color="k", ls="--", lw=0.7, gid=f"proj-{gid}")
            wide = 1.08 * max(B1, float(np.max(np.abs(orbits[..., 0]))))
            ax1.set_xlim(-wide, wide)
        n_orb = orbits.shape[0]
        ax1.set_title("attractor projection" + (f" ({n_orb} runs)" if n_orb > 1 else "")
                      + r", dashed: $\pm B_1$", pad=2)

        _driving_panel(ax2, t, xi, B1, orbits)
    return fig


def _driving_panel(ax2, t: np.ndarray, xi: np.ndarray, B1: float, orbits: np.ndarray) -> None:
    """The driving coordinate xi_1(t) against +-B1, with its peak (and all orbits' peak)."""
    n_orb = orbits.shape[0]
    k = _stride(len(t))
    ax2.plot(t[::k], xi[::k, 0], color="tab:blue", lw=0.7)
    for sign, gid in ((1, "clip-hi"), (-1, "clip-lo")):
        ax2.axhline(sign * B1, color="k", ls="--", lw=0.7, gid=gid)
        ax2.annotate(rf"${'+' if sign > 0 else '-'}B_1 = {sign * B1:g}$", xy=(1.0, sign * B1),
                     xycoords=("axes fraction", "data"), xytext=(-2, 2 if sign > 0 else -2),
                     textcoords="offset points", ha="right",
                     va="bottom" if sign > 0 else "top", fontsize=6)
    ax2.set_xlabel("time $t$ (s)")
    ax2.set_ylabel(r"$\xi_1$ (dimensionless)")
    ax2.set_xlim(t[0], t[-1])
    peak = float(np.max(np.abs(xi[:, 0])))
    peak_all = float(np.max(np.abs(orbits[..., 0])))
    ax2.set_ylim(-1.3 * max(B1, peak), 1.3 * max(B1, peak))
    title = rf"driving coordinate $\xi_1(t)$: max $|\xi_1|$ = {peak:.2f}"
    if n_orb > 1:
        title += f" (all runs {peak_all:.2f})"
    ax2.set_title(title, pad=2)
