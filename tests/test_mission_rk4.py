"""Mission check: gains the RK4 step cannot integrate are refused, naming the bound."""

from __future__ import annotations

import copy
import time
import tomllib

import numpy as np
import pytest

from chua_mission.cli import main
from chua_mission.errors import ConfigError
from chua_mission.mission import mission_from_dict
from chua_mission.model.rk4 import RK4_REAL_LIMIT, max_stable_step, rk4_factor

PAPER = "missions/paper-30.toml"


@pytest.fixture(scope="module")
def raw():
    with open(PAPER, "rb") as fh:
        return tomllib.load(fh)


def build(raw, **gains):
    d = copy.deepcopy(raw)
    d["gains"].update(gains)
    return mission_from_dict(d, "m.toml")


def rk4_step_matrix(A: np.ndarray, h: float) -> np.ndarray:
    """One RK4 step of x' = A x as a matrix (what the simulation applies every step)."""
    hA = h * A
    n = A.shape[0]
    return np.eye(n) + hA @ (np.eye(n) + hA @ (np.eye(n) / 2 + hA @ (np.eye(n) / 6 + hA / 24)))


def spectral_radius(P: np.ndarray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(P))))


def test_the_rk4_real_axis_limit():
    assert rk4_factor(-RK4_REAL_LIMIT) == pytest.approx(1.0, abs=1e-12)
    assert max_stable_step([-1.0]) == pytest.approx(RK4_REAL_LIMIT, rel=1e-9)
    assert max_stable_step([2j]) == pytest.approx(np.sqrt(2), rel=1e-9)  # 2 sqrt 2 / 2
    assert max_stable_step([0.1 + 1j]) == 0.0


def test_k_c_1000_is_refused_naming_the_step_and_gain_bound(raw):
    with pytest.raises(ConfigError) as ei:
        build(raw, k_c=1000.0)
    e = ei.value
    assert e.field == "integration.dt" and e.value == 0.005
    assert "RK4" in e.rule and "leader loop" in e.rule and "k_c = 1000" in e.rule
    assert "2.785" in e.rule and "largest stable step" in e.rule


@pytest.mark.parametrize("x,ok", [(2.70, True), (2.76, True), (2.81, False), (3.0, False)])
def test_leader_loop_near_the_boundary(raw, x, ok):
    """Scale k_c and k_g together so that |lambda_max(M_L)| dt = x (M_L scales with them)."""
    base = build(raw)
    lam0 = float(np.linalg.eigvalsh(base.M_L)[-1])
    s = x / (lam0 * base.dt)
    kw = {"k_c": base.gains.k_c * s, "k_g": base.gains.k_g * s}
    A = -base.M_L * s
    grows = spectral_radius(rk4_step_matrix(A, base.dt)) > 1  # what RK4 would do
    assert grows is (not ok)
    if ok:
        assert build(raw, **kw).gains.k_c == pytest.approx(kw["k_c"])
    else:
        with pytest.raises(ConfigError, match="leader loop"):
            build(raw, **kw)


@pytest.mark.parametrize("f,ok", [(0.98, True), (1.02, False)])
def test_follower_loop_near_the_boundary(raw, f, ok):
    """Scale the follower gains so the follower eigenvalues scale by sigma (k by sigma^2, c by
    sigma), with sigma putting the step at f times the stable limit; check against the
    spectral radius of the actual RK4 step matrix."""
    base = build(raw)
    n = base.n_followers
    A0 = np.block([[np.zeros((n, n)), np.eye(n)], [-base.K_F, -base.C_F]])
    # the step limit for A0, found from the RK4 step matrix itself (bisection)
    lo, hi = 0.0, 1.0
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if spectral_radius(rk4_step_matrix(A0, mid)) <= 1 + 1e-12 else (
            lo, mid)
    sigma = f * lo / base.dt  # eigenvalues x sigma: limit = lo / sigma = dt / f
    g = base.gains
    kw = {"k_s": g.k_s * sigma**2, "k_p": g.k_p * sigma**2, "c_s": g.c_s * sigma,
          "c_p": g.c_p * sigma}
    if ok:
        build(raw, **kw)
    else:
        with pytest.raises(ConfigError, match="follower loop") as ei:
            build(raw, **kw)
        assert "k_s = " in ei.value.rule


def test_cli_simulate_exits_2_before_any_simulation(tmp_path, capsys):
    text = open(PAPER).read()
    assert "k_c = 0.5" in text
    p = tmp_path / "stiff.toml"
    p.write_text(text.replace("k_c = 0.5", "k_c = 1000.0", 1))
    t0 = time.perf_counter()
    assert main(["simulate", str(p), "--trials", "150"]) == 2
    assert time.perf_counter() - t0 < 10
    err = capsys.readouterr().err
    assert "integration.dt" in err and "RK4" in err and "k_c = 1000" in err
