"""The paper's figures as PNG files, drawn with matplotlib's Agg canvas from plain arrays.

Each ``*_figure`` function takes numpy arrays (shapes and units in its docstring) and returns a
:class:`matplotlib.figure.Figure`; :func:`save_figure` writes it as a PNG. No pyplot state and
no display are used: figures are built on ``matplotlib.figure.Figure`` directly, whose default
canvas is Agg. The figures follow the captions of the paper (Figs. chua, transit, swarm2d,
poscons, ensemble) plus an arrival-time histogram for large timing ensembles. All positions
are mission-plane metres (x east, y north), times are seconds.

Artists that carry a number a reader must be able to trust (the analytical windows, the band,
the thresholds) have a ``gid`` so that tests can find them and compare their data with the
values passed in.

This module gathers the figures of the package, one module per figure family:
:mod:`~chua_mission.report.chua`, :mod:`~chua_mission.report.transit`,
:mod:`~chua_mission.report.swarm` (swarm2d, poscons), :mod:`~chua_mission.report.ensemble`
(ensemble, arrival histogram); :mod:`~chua_mission.report.style` holds what they share and
:mod:`~chua_mission.report.adapter` draws them from simulation results (:func:`write_figures`).
"""

from __future__ import annotations

from chua_mission.report.adapter import (  # noqa: F401 (re-exported)
    FIGURE_FILES,
    _band_and_windows,
    _chaotic_kappa,
    chua_from_result,
    ensemble_from_results,
    poscons_from_result,
    representative_run,
    swarm2d_from_result,
    trace_from_result,
    transit_from_results,
    write_figures,
)
from chua_mission.report.chua import chua_figure
from chua_mission.report.ensemble import (  # noqa: F401 (re-exported)
    DEFAULT_QUANTILES,
    arrival_histogram_figure,
    arrival_quantiles,
    ensemble_figure,
)
from chua_mission.report.style import (  # noqa: F401 (re-exported)
    COLUMN_WIDTH_IN,
    DPI,
    FOLLOWER_COLOR,
    FOLLOWER_FLOOR_M,
    LEADER_COLORS,
    LEADER_FLOOR_M,
    MAX_POINTS,
    _stride,
    first_crossing,
    save_figure,
)
from chua_mission.report.swarm import INSET_SIZE, poscons_figure, swarm2d_figure  # noqa: F401
from chua_mission.report.transit import TransitTrace, transit_figure, transit_trace

__all__ = [
    "COLUMN_WIDTH_IN",
    "LEADER_FLOOR_M",
    "FOLLOWER_FLOOR_M",
    "TransitTrace",
    "arrival_histogram_figure",
    "arrival_quantiles",
    "chua_figure",
    "ensemble_figure",
    "first_crossing",
    "poscons_figure",
    "save_figure",
    "swarm2d_figure",
    "transit_figure",
    "transit_trace",
    "FIGURE_FILES",
    "write_figures",
]
