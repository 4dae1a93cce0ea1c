"""Progress and number formatting shared by the commands (rich on a terminal, quiet otherwise).

:func:`transit_bar` draws mission time against the horizon from the runner's ``status``
callback (``Runner(..., status=cb)``, called each control period of the transit with the
runner: ``.t``, ``.progress``, ``.rate_now``, ``.phase``). :func:`num` and :func:`qty` give
summaries 4 significant digits and a unit instead of ``0.2942896969536488 m``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any


def num(x: Any, digits: int = 4) -> str:
    """``0.2942896969536488`` -> ``0.2943``; ``13049.6`` -> ``13050``; None -> ``-``."""
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    x = float(x)
    if not math.isfinite(x):
        return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    a = abs(x)
    if a == 0:
        return "0"
    if not 1e-3 <= a < 1e6:
        return f"{x:.{digits - 1}e}"
    place = digits - 1 - math.floor(math.log10(a))  # decimal places of the last digit kept
    if place < 0:
        return f"{round(x, place):.0f}"  # 150263 -> 150300
    return f"{x:.{place}f}"


def qty(x: Any, unit: str, digits: int = 4) -> str:
    """A number with its unit: ``qty(0.29429, "m")`` -> ``0.2943 m``; None -> ``-``."""
    return "-" if x is None else f"{num(x, digits)} {unit}"


def transit_bar(console: Any, horizon: float, label: str
                ) -> tuple[Any, Callable[[Any], None]]:
    """A started rich progress bar and the ``status(runner)`` callback that drives it.

    Disabled (draws nothing) when the console is not a terminal; stop it with ``.stop()``.
    """
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(TextColumn("[progress.description]{task.description}"), BarColumn(),
                   TextColumn("{task.fields[info]}"), TimeElapsedColumn(),
                   console=console, transient=True, disable=not console.is_terminal)
    task = bar.add_task(label, total=horizon, info="")
    bar.start()

    def status(runner: Any) -> None:
        bar.update(task, completed=min(runner.t, horizon),
                   info=f"t = {runner.t:6.1f} s  sdot = {runner.rate_now:4.2f} m/s  "
                   f"route {100 * runner.progress:5.1f} %")

    return bar, status
