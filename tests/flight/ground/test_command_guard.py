"""The transit's command guard (flight/ground/bookkeeping.py): a follower whose acceleration
commands, RMS over a second, exceed twice its vehicle's acceleration limit aborts the transit
(what PX4 SIH showed at stiff gains: the commands ran away at 3.3 Hz while the formation error
grew slowly, docs/vehicle-models.md); commands within the limit, vehicles without a limit and
failed vehicles never trip it. The whole flight: tests/flight/ground/test_runner.py."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from chua_mission.flight.ground.bookkeeping import COMMAND_FACTOR, COMMAND_WINDOW_S, Book
from chua_mission.flight.settings import load_flight_settings
from chua_mission.mission import load_mission
from chua_mission.model.layout import SwarmLayout
from chua_mission.profiles import builtin_profile_path, load_profile

SMALL = Path(__file__).resolve().parents[1] / "small.toml"
PERIOD = 0.02
N_WINDOW = round(COMMAND_WINDOW_S / PERIOD)


def _book(acc_max: float = 5.0) -> tuple[Book, list]:
    m = load_mission(SMALL)
    lay = SwarmLayout.from_matrices(m.leader_graph.adjacency(), m.follower_graph.adjacency(),
                                    m.gamma_array)
    prof = replace(load_profile(builtin_profile_path("px4-sih")), xy_acc_max=acc_max)
    said: list = []
    f = SimpleNamespace(mission=m, layout=lay, period=PERIOD, read_back=(None, (0.0, 0.0)),
                        settings=load_flight_settings(m), t=0.0,
                        spec={a: SimpleNamespace(system_id=k + 1, profile=prof)
                              for k, a in enumerate(lay.agents)},
                        event=lambda kind, **kw: said.append((kind, kw)))
    return Book(f, ["velocity"] * len(lay.agents)), said


def _cmd(book: Book, follower: str, u: tuple[float, float]) -> np.ndarray:
    C = np.zeros((book.n, 2))
    C[book.ids.index(follower)] = u
    return C


def _run(book: Book, commands, active=None) -> str | None:
    en = np.zeros(book.n)
    everyone = set(book.ids)
    for k, C in enumerate(commands):
        book.f.t = k * PERIOD
        why = book.guard(en, everyone if active is None else active, active is None, C)
        if why is not None:
            return why
    return None


def _window_rms(u: np.ndarray, k: int) -> float:
    return float(np.sqrt(np.mean(u[k + 1 - N_WINDOW:k + 1] ** 2)))


def test_commands_that_run_away_at_3_hz_abort_once_their_rms_over_a_second_passes_the_bound():
    book, said = _book(acc_max=5.0)
    f1 = book.ids[book.nl]
    t = np.arange(6 * N_WINDOW) * PERIOD  # RMS 1 m/s^2 growing 1.5 1/s, at 3.3 Hz
    u = math.sqrt(2) * np.exp(1.5 * t) * np.sin(2 * math.pi * 3.3 * t)
    why = _run(book, [_cmd(book, f1, (x, 0.0)) for x in u])
    bound = COMMAND_FACTOR * 5.0
    assert why is not None and why.startswith(f"{f1} acceleration command "), why
    assert f"beyond {bound:.2f} m/s^2" in why and "run away" in why
    k = book.cmd_k - 1  # the period it aborted on: the first whose window passed the bound
    assert _window_rms(u, k) > bound >= _window_rms(u, k - 1)
    (kw,) = [kw for kind, kw in said if kind == "abort"]
    assert kw["reason"] == why
    assert kw["command_rms"][f1] == pytest.approx(_window_rms(u, k), rel=1e-3)


def test_commands_at_the_limit_a_start_transient_no_limit_or_a_failed_vehicle_never_trip_it():
    bound = COMMAND_FACTOR * 5.0
    book, _ = _book(acc_max=5.0)
    f1 = book.ids[book.nl]
    at_limit = [_cmd(book, f1, (5.0, 5.0 * (k % 2))) for k in range(5 * N_WINDOW)]
    assert _run(book, at_limit) is None  # |u| <= 7.1 m/s^2: RMS under 2 x 5
    book, _ = _book(acc_max=5.0)
    kick = [_cmd(book, f1, (40.0, 0.0))] * (N_WINDOW // 5) + \
        [_cmd(book, f1, (1.0, 0.0))] * (4 * N_WINDOW)
    assert _run(book, kick) is None  # 0.2 s at 40 m/s^2 as the transit starts: RMS 17.9
    assert book.cmd_bound[0] > bound  # over the first second raised the bound
    book, _ = _book(acc_max=math.inf)
    assert _run(book, [_cmd(book, f1, (1.0, 0.0))] * N_WINDOW +
                [_cmd(book, f1, (1e4, 0.0))] * (2 * N_WINDOW)) is None
    book, _ = _book(acc_max=5.0)
    others = set(book.ids) - {f1}
    assert _run(book, [_cmd(book, f1, (1.0, 0.0))] * N_WINDOW +
                [_cmd(book, f1, (1e4, 0.0))] * (2 * N_WINDOW), active=others) is None
    book, _ = _book(acc_max=5.0)  # the same commands from a live vehicle do trip it
    assert _run(book, [_cmd(book, f1, (1.0, 0.0))] * N_WINDOW +
                [_cmd(book, f1, (1e4, 0.0))] * (2 * N_WINDOW)) is not None
