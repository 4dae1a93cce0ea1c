"""Figures over a whole ensemble of trials: Fig. ensemble and the arrival-time histogram."""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib as mpl
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from chua_mission.report.style import (
    COLUMN_WIDTH_IN,
    _as,
    _stride,
    _style,
    first_crossing,
)

DEFAULT_QUANTILES = (0.01, 0.05, 0.5, 0.95, 0.99)


def ensemble_figure(
    t: np.ndarray,
    s_chaotic: np.ndarray,
    s_constant: np.ndarray,
    *,
    D: float,
    R_A: float,
    v_min: float,
    v_max: float,
    t_max: float | None = None,
) -> Figure:
    """Fig. ensemble: reference distance to the goal D - s for all trials.

    t: (K,) s.  s_chaotic: (R, K) progress of the R chaotic trials, m (solid).
    s_constant: (K,) or (R0, K) constant-rate progress, m (dashed).  D, R_A: m.
    Dotted diagonals D - v t for v_min and v_max (m/s); their crossings of R_A and 0 are the
    ends of the windows of eq:windows.  Markers at each trial's reference entry into the area
    (first sample with D - s <= R_A): chaotic filled, constant open.
    t_max: right end of the time axis, s (default 1.08 D / v_min, capped by t[-1]).
    """
    t = _as(t, 1, "t")
    sc = _as(s_chaotic, 2, "s_chaotic")
    s0 = np.atleast_2d(np.asarray(s_constant, dtype=float))
    for name, a in (("s_chaotic", sc), ("s_constant", s0)):
        if a.shape[1] != t.shape[0]:
            raise ValueError(f"{name}: {a.shape[1]} samples: must match t ({t.shape[0]})")
    t_end = min(float(t[-1]), 1.08 * D / v_min) if t_max is None else float(t_max)
    k = _stride(len(t))
    cmap = mpl.colormaps["viridis"]
    with _style():
        fig = Figure(figsize=(COLUMN_WIDTH_IN, 2.7), layout="constrained")
        ax = fig.subplots()
        _window_guides(ax, D, R_A, v_min, v_max, t_end)
        _trial_curves(ax, t, sc, s0, D, R_A, k, cmap)
        handles = [
            Line2D([], [], color=cmap(0.4), lw=0.8, marker="o", ms=3.6, mec="k", mew=0.4,
                   label=f"chaotic ({len(sc)} trials), entry filled"),
            Line2D([], [], color="k", ls="--", lw=1.0, marker="o", mfc="white", ms=4.2,
                   label="constant rate, entry open"),
            Line2D([], [], color="0.3", ls=":", lw=0.9,
                   label=rf"$D-vt$, $v$ = {v_min:g}, {v_max:g} m/s"),
        ]
        ax.legend(handles=handles, loc="upper right")
        ax.set_xlim(0.0, t_end)
        ax.set_ylim(-0.03 * D, 1.05 * D)
        ax.set_xlabel("time $t$ (s)")
        ax.set_ylabel(r"reference distance to goal $D-s$ (m)")
        ax.grid(True, lw=0.3, alpha=0.5)
    return fig


def _window_guides(ax, D: float, R_A: float, v_min: float, v_max: float, t_end: float) -> None:
    """The diagonals D - v t for v_max and v_min and the line R_A, named."""
    tc = np.array([0.0, t_end])
    for v, gid, name in ((v_max, "diag-vmax", r"$v_{\max}$"), (v_min, "diag-vmin",
                                                                r"$v_{\min}$")):
        tt = np.linspace(0.0, t_end, 300)
        ax.plot(tt, np.maximum(D - v * tt, 0.0), color="0.3", ls=":", lw=0.9, gid=gid)
        ax.annotate(name, xy=(D / v, 0.0), xytext=(2, 3), textcoords="offset points",
                    fontsize=6, color="0.3")
    ax.plot(tc, [R_A, R_A], color="tab:green", ls="-.", lw=0.6, gid="R_A")
    ax.annotate(rf"$R_A$ = {R_A:g} m", xy=(t_end, R_A), xytext=(-2, 3),
                textcoords="offset points", ha="right", fontsize=6, color="tab:green")


def _trial_curves(ax, t: np.ndarray, sc: np.ndarray, s0: np.ndarray, D: float, R_A: float,
                  k: int, cmap) -> None:
    """D - s of every chaotic (coloured) and constant-rate (dashed) trial, each with a marker
    at its entry into the area."""
    entries = []
    for j, s in enumerate(sc):
        c = cmap(j / max(1, len(sc) - 1) * 0.9)
        ax.plot(t[::k], D - s[::k], color=c, lw=0.8)
        ta = first_crossing(t, D - s, R_A)
        entries.append(ta)
        ax.plot(ta, R_A, "o", color=c, mec="k", mew=0.4, ms=3.6, gid=f"entry-chaotic-{j}")
    for j, s in enumerate(s0):
        ax.plot(t[::k], D - s[::k], color="k", ls="--", lw=1.0)
        ta = first_crossing(t, D - s, R_A)
        ax.plot(ta, R_A, "o", mfc="white", mec="k", mew=0.9, ms=4.2,
                gid=f"entry-constant-{j}")


def arrival_quantiles(
    times: np.ndarray, qs: Sequence[float] = DEFAULT_QUANTILES
) -> dict[float, float]:
    """Empirical quantiles {q: time (s)} of a 1-d sample of times (s), nan-free."""
    x = _as(times, 1, "times")
    x = x[np.isfinite(x)]
    if x.size == 0:
        raise ValueError("times: no finite values: need at least one arrival")
    return {float(q): float(v) for q, v in zip(qs, np.quantile(x, qs), strict=True)}


def arrival_histogram_figure(
    T_A: np.ndarray,
    T_g: np.ndarray,
    *,
    entry_window: Sequence[float],
    arrival_window: Sequence[float],
    quantiles: Sequence[float] = DEFAULT_QUANTILES,
    bins: int = 60,
) -> Figure:
    """Histograms of reference entry T_A and arrival T_g times with the windows of eq:windows.

    T_A, T_g: (M,) s, one per trial.  entry_window, arrival_window: (lo, hi), s, the analytical
    bounds (D - R_A)/v_max..(D - R_A)/v_min and D/v_max..D/v_min, drawn as dashed vertical lines
    (gids ``entry-lo``/``entry-hi``/``arrival-lo``/``arrival-hi``).  The quantiles are marked
    with dotted lines and written in each panel, with the sample size and the observed range.
    """
    panels = (
        ("entry", "reference entry", r"$T_A$", _as(T_A, 1, "T_A"), entry_window, "tab:blue"),
        ("arrival", "reference arrival", r"$T_g$", _as(T_g, 1, "T_g"), arrival_window,
         "tab:red"),
    )
    with _style():
        fig = Figure(figsize=(COLUMN_WIDTH_IN, 4.2), layout="constrained")
        axes = fig.subplots(2, 1)
        for ax, (tag, title, sym, x, win, color) in zip(axes, panels, strict=True):
            lo, hi = (float(w) for w in win)
            x = x[np.isfinite(x)]
            qv = arrival_quantiles(x, quantiles)
            outside = int(np.count_nonzero((x < lo) | (x > hi)))
            a, b = min(lo, float(x.min())), max(hi, float(x.max()))
            pad = 0.04 * (b - a) if b - a > 1e-9 else 1.0  # kappa = 0: a point window
            edges = np.linspace(a - pad, b + pad, bins + 1)
            ax.hist(x, bins=edges, color=color, alpha=0.75, lw=0)
            for v, end in ((lo, "lo"), (hi, "hi")):
                ax.axvline(v, color="k", ls="--", lw=0.9, gid=f"{tag}-{end}")
            for q, v in qv.items():
                ax.axvline(v, color="0.2", ls=":", lw=0.7, gid=f"{tag}-q{q:g}")
            lines = [f"{sym}: M = {x.size} trials",
                     f"window {lo:.1f}-{hi:.1f} s",
                     f"observed {x.min():.1f}-{x.max():.1f} s",
                     f"outside window: {outside}",
                     "dashed: window",
                     "dotted: quantiles"]
            lines += [f"  q{100 * q:g} = {v:.1f} s" for q, v in qv.items()]
            # Text box centred in the wider empty gap between the data and a window line
            # (axes fractions), so it hides neither bars, quantile lines nor window lines.
            f_lo, f_hi, f_min, f_max = ((np.array([lo, hi, x.min(), x.max()]) - edges[0])
                                        / (edges[-1] - edges[0]))
            gaps = [(max(f_hi, f_max) - f_max, f_max, min(f_hi, 1.0)),
                    (f_min - min(f_lo, f_min), max(f_lo, 0.0), f_min)]
            width, g0, g1 = max(gaps)
            bx, ha = (0.5 * (g0 + g1), "center") if width > 0.3 else (0.98, "right")
            ax.text(bx, 0.96, "\n".join(lines), transform=ax.transAxes, ha=ha,
                    va="top", fontsize=5.5, gid=f"{tag}-text", multialignment="left",
                    bbox={"boxstyle": "round,pad=0.3", "fc": "white", "ec": "0.7", "lw": 0.5})
            ax.set_xlim(edges[0], edges[-1])
            ax.set_xlabel(f"{title} time {sym} (s)")
            ax.set_ylabel("trials per bin")
            ax.grid(True, lw=0.3, alpha=0.5)
    return fig
