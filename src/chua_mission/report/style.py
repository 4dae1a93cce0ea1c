"""The house style of the report figures and what every figure shares.

The rc settings and sizes (one IEEE column, 200 dpi), the leader colours, stride decimation of
long curves, the shape checks of the input arrays, the paper's crossing rule, and
:func:`save_figure`, which writes a figure as a small palette PNG.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import matplotlib as mpl
import numpy as np
from matplotlib.figure import Figure
from PIL import Image

COLUMN_WIDTH_IN = 3.5  # IEEE two-column width of one column (inches)
LEADER_FLOOR_M = 1e-12  # display floor of the leader-error panel (Fig. transit), m
FOLLOWER_FLOOR_M = 5e-4  # display floor of the follower-error panel: 0.05 cm, in m
DPI = 200  # 3.5 in -> 700 px wide
MAX_POINTS = 4000  # line samples drawn per curve (plain stride decimation)

LEADER_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")
FOLLOWER_COLOR = "0.6"

_STYLE = {
    "font.size": 7,
    "axes.labelsize": 7,
    "axes.titlesize": 7,
    "legend.fontsize": 6,
    "xtick.labelsize": 6.5,
    "ytick.labelsize": 6.5,
    "lines.linewidth": 0.9,
    "axes.linewidth": 0.6,
    "legend.frameon": True,
    "legend.framealpha": 0.85,
    "legend.borderpad": 0.3,
    "legend.handlelength": 1.8,
    "savefig.dpi": DPI,
}


@contextmanager
def _style() -> Iterator[None]:
    with mpl.rc_context(_STYLE):
        yield


def _leader_color(i: int) -> str:
    return LEADER_COLORS[i % len(LEADER_COLORS)]


def _stride(n: int, max_points: int = MAX_POINTS) -> int:
    return max(1, int(np.ceil(n / max_points)))


def _as(a: object, ndim: int, name: str, last: int | None = None) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim != ndim or (last is not None and arr.shape[-1] != last):
        want = f"{ndim}-d" + (f" with last axis {last}" if last is not None else "")
        raise ValueError(f"{name}: shape {arr.shape}: must be {want}")
    return arr


def _same_len(t: np.ndarray, **arrays: np.ndarray) -> None:
    for name, a in arrays.items():
        if a.shape[0] != t.shape[0]:
            raise ValueError(f"{name}: {a.shape[0]} samples: must match t ({t.shape[0]} samples)")


def save_figure(fig: Figure, path: str | Path, *, colors: int = 192) -> Path:
    """Write ``fig`` as a PNG at ``path`` (parent directories created) and return the path.

    The Agg rendering is stored as an optimized palette PNG of at most ``colors`` colours
    (line art loses nothing visible and the files stay small enough for a README); pass
    ``colors=0`` for full RGBA.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight", pad_inches=0.03,
                metadata={"Software": None}, facecolor="white")
    if colors <= 0:
        path.write_bytes(buf.getvalue())
        return path
    buf.seek(0)
    with Image.open(buf) as img:
        pal = img.convert("RGB").quantize(colors=colors, method=0)  # 0: median cut
        pal.save(path, format="PNG", optimize=True)
    return path


def first_crossing(t: np.ndarray, distance: np.ndarray, level: float) -> float:
    """Time of the first sample with ``distance <= level`` (the paper's crossing rule), else nan.

    t: (K,) s; distance: (K,) m; level: m.
    """
    hit = np.flatnonzero(np.asarray(distance) <= level)
    return float(np.asarray(t)[hit[0]]) if hit.size else float("nan")


def _positions(leaders: object, followers: object) -> tuple[np.ndarray, np.ndarray]:
    lp = _as(leaders, 3, "leaders", last=2)  # (K, N_L, 2)
    fp = _as(followers, 4, "followers", last=2)  # (K, N_L, F, 2)
    if fp.shape[:2] != lp.shape[:2]:
        raise ValueError(
            f"followers: shape {fp.shape}: first two axes must match leaders {lp.shape[:2]}")
    return lp, fp
