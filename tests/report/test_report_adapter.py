"""Tests of write_figures and the SimResult adapters on a short, small simulation."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from chua_mission.mission import load_mission
from chua_mission.model import simulation, trials
from chua_mission.report import figures as F

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def short_runs():
    """2 chaotic + 2 constant runs of a shortened paper mission (D = 60 m, 45 s)."""
    m = load_mission(ROOT / "missions" / "paper-30.toml")
    m = m.replace(D=60.0, R_A=30.0, T=45.0, trials=dataclasses.replace(m.trials, count=2))
    ch, co = trials.draw_ensemble(m)
    res = simulation.simulate(m, trials.concat(ch, co), record_every=20)
    return m, res.select(slice(0, 2)), res.select(slice(2, 4))


def test_windows_match_the_model(short_runs) -> None:
    m, chaotic, _ = short_runs
    v_min, v_max, win = F._band_and_windows(m, F._chaotic_kappa(chaotic))
    assert (v_min, v_max) == pytest.approx(m.band)
    for key in ("entry", "arrival"):
        assert win[key] == pytest.approx(m.windows[key])


def test_trace_leader_speed_is_exact_leader_law(short_runs) -> None:
    m, chaotic, _ = short_runs
    tr = F.trace_from_result(m, chaotic, 0)
    # Compare with central differences of the recorded leader positions (0.1 s apart), away
    # from the stop, where the leader velocity jumps.
    lp = chaotic.leader_pos[0]
    fd = np.linalg.norm(np.gradient(lp, chaotic.t_rec, axis=0), axis=-1)  # (Kr, N_L)
    tg = chaotic.metrics["T_g"][0]
    ok = (chaotic.t_rec > 0.5) & ~(np.abs(chaotic.t_rec - tg) < 0.5)
    # Central differences err by h^2/6 |d3p/dt3| (a few mm/s in the initial transient); a wrong
    # sign or a missing consensus term would err by |M_L ptilde|, metres per second early on.
    assert np.max(np.abs(tr.leader_speed[ok] - fd[ok])) < 1e-2
    early = chaotic.t_rec < 3.0
    assert np.max(np.abs(tr.leader_speed[early] - np.abs(tr.sdot[early, None]))) > 0.1
    # The leader errors are what the simulation recorded.
    idx = np.arange(0, chaotic.t.size, chaotic.record_every)
    assert np.array_equal(tr.leader_err, chaotic.leader_err[0][idx])
    assert tr.follower_speed.shape == (chaotic.t_rec.size, 27)
    # Follower speeds agree with differences of the recorded follower positions.
    fpos = chaotic.follower_pos[0].reshape(chaotic.t_rec.size, 27, 2)
    ffd = np.linalg.norm(np.gradient(fpos, chaotic.t_rec, axis=0), axis=-1)
    # (away from the start and the stop, where the anchored followers' damper accelerates them
    # at up to c_p * v_max and differences over 0.1 s are poor)
    late = (chaotic.t_rec > 5.0) & ~(np.abs(chaotic.t_rec - tg) < 2.0)
    assert np.max(np.abs(tr.follower_speed[late] - ffd[late])) < 0.05
    assert tr.follower_speed[0].max() == pytest.approx(0.0)  # followers start at rest


def test_representative_run_is_closest_to_median_arrival() -> None:
    class R:
        metrics = {"T_g": np.array([50.0, np.nan, 70.0, 61.0, 90.0, 40.0])}

    assert F.representative_run(R()) == 3  # median of the finite values is 61


@pytest.mark.slow
def test_write_figures_writes_all_six(short_runs, tmp_path: Path) -> None:
    m, chaotic, constant = short_runs
    rng = np.random.default_rng(0)
    timing = {"T_A": rng.uniform(12, 25, 500), "T_g": rng.uniform(25, 50, 500), "kappa": 0.5}
    results = {"mission": m, "chaotic": chaotic, "constant": constant, "demo": chaotic,
               "timing": timing}
    paths = F.write_figures(results, tmp_path / "figs")
    assert sorted(p.name for p in paths) == sorted(F.FIGURE_FILES.values())
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert 5_000 < p.stat().st_size < 200_000, (p.name, p.stat().st_size)


def test_write_figures_skips_missing_parts_and_needs_mission(short_runs, tmp_path: Path) -> None:
    m, chaotic, _ = short_runs
    paths = F.write_figures({"mission": m, "chaotic": chaotic}, tmp_path)
    assert [p.name for p in paths] == ["chua.png"]
    with pytest.raises(ValueError, match="mission"):
        F.write_figures({"chaotic": chaotic}, tmp_path)
