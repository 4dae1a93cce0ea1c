"""A sampled-data run that diverges is reported as diverged (when, which agent, what), its
non-finite values as non-finite (never as the largest float), with no numpy warnings."""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from chua_mission.check.ensemble import DIVERGED_FACTOR, _after_divergence, _divergences
from chua_mission.check.measured import _Context, _peak
from chua_mission.check.report import CheckResult, Status, Where
from chua_mission.cli import main
from chua_mission.model.sampled import SampledRun

ROOT = Path(__file__).resolve().parents[2]


class _Mission:
    n_clusters, n_followers, start_time = 1, 2, 0.0


def _ctx(trials: int) -> _Context:
    return _Context(_Mission(), np.full(trials, 30.0), np.full(trials, 25.0))


def _run(follower_err: np.ndarray, follower_arg: np.ndarray | None = None) -> SampledRun:
    """A run of one leader and two followers at 10 Hz with the given follower errors (K, R)."""
    K, R = follower_err.shape
    z = np.zeros((K, R))
    zi = np.zeros((K, R), dtype=np.int32)
    fa = np.where(np.isfinite(follower_err), 1.0, follower_err)
    arg = zi if follower_arg is None else follower_arg
    return SampledRun(10.0, 0.02, np.arange(K) * 0.1, z, z, np.zeros((K, R, 1, 2)), fa, zi, z,
                      zi, fa, zi, z + 0.01, follower_err, None, None, zi, arg)


def test_divergence_is_when_the_error_leaves_the_threshold_for_good():
    K = 100
    e = np.full((K, 3), 0.05)
    e[20:30, 0] = 5.0  # a transient above the threshold that comes back: settles
    e[40:, 1] = np.geomspace(2.0, 1e200, K - 40)  # leaves 1 m at sample 40 and grows
    e[60:, 2] = np.inf  # overflows at sample 60 (then NaN)
    e[70:, 2] = np.nan
    e[50:60, 2] = 3.0
    arg = np.ones((K, 3), dtype=np.int32)  # follower 1.2 is the worst
    div = _divergences(_ctx(3), _run(e, arg))
    assert set(div) == {1, 2}
    d = div[1]
    assert d.t_s == 4.0 and d.agent == "follower 1.2" and d.what == "follower error"
    assert d.threshold_m == DIVERGED_FACTOR * 0.1 and d.t_nonfinite_s is None
    assert "diverged at t = 4.00 s (follower 1.2)" in d.text()
    d = div[2]
    assert d.t_s == 5.0 and d.t_nonfinite_s == 6.0 and math.isinf(d.ratio)
    assert "final non-finite" in d.text() and "from t = 6.00 s" in d.text()
    # a run that does not record which agent: no agent is made up
    bare = dataclasses.replace(_run(e, arg), follower_err_arg=None)
    assert _divergences(_ctx(3), bare)[1].agent == "a follower"


def test_a_check_measured_after_the_divergence_says_so():
    e = np.full((50, 1), 0.05)
    e[10:, 0] = np.inf
    div = _divergences(_ctx(1), _run(e))
    late = CheckResult("separation", "separation", "sampled", 0.01, 1.0, "m", Status.FAIL,
                       Where("follower 1.1 / follower 1.2", 2.0, "start", 1), "twice 0.5 m")
    early = CheckResult("separation", "separation", "sampled", 0.01, 1.0, "m", Status.FAIL,
                        Where("follower 1.1 / follower 1.2", 0.5, "start", 1), "twice 0.5 m")
    inf = CheckResult("follower_velocity", "follower velocity", "sampled", math.inf, 12.0,
                      "m/s", Status.FAIL, Where("follower 1.1", 1.0, "start", 1))
    assert _after_divergence(late, div).detail.startswith(
        "measured after this trial's sampled-data run diverged at t = 1.00 s")
    assert _after_divergence(early, div) == early
    assert _after_divergence(inf, div).detail.startswith("non-finite: this trial's")


def test_a_peak_of_inf_or_nan_is_inf_not_the_largest_float():
    v = np.zeros((1, 4, 2))
    v[0, 2, 1] = np.inf
    v[0, 3] = np.nan
    val, trial, k, agent = _peak(v, np.arange(4.0))
    assert val == math.inf and (trial, k, agent) == (0, 2, 1)


@pytest.mark.slow
def test_the_check_of_a_diverging_mission_names_the_divergence(tmp_path, capsys):
    """1L2F-40m with its follower gains x10 on arducopter-sitl: the sampled-data run grows
    until it overflows. Before, the check printed 1.798e+308 and numpy overflow warnings."""
    text = (ROOT / "missions" / "sitl" / "1L2F-40m.toml").read_text()
    for key, v in (("k_s", 8.0), ("c_s", 4.0), ("k_p", 20.0), ("c_p", 10.0)):
        assert f"{key} = {v}\n" in text
        text = text.replace(f"{key} = {v}\n", f"{key} = {10 * v}\n")
    mission = tmp_path / "hot.toml"
    mission.write_text(text)
    out = tmp_path / "r.json"
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        rc = main(["check", str(mission), "--vehicle", "arducopter-sitl", "--trials", "1",
                   "--progress", "off", "--json", str(out)])
    cap = capsys.readouterr()
    assert rc == 1
    assert "e+308" not in cap.out and "RuntimeWarning" not in cap.err
    verdict = cap.out.strip().splitlines()[-1]
    assert verdict.startswith("NOT FLYABLE") and \
        "the sampled-data run diverged at follower 1." in verdict
    assert "non-finite (the diverged run overflowed) [sampled]" in verdict
    checks = {(c["key"], c["run"]): c for c in json.loads(out.read_text())["checks"]}
    settles = checks["sampled_settles", "sampled"]
    assert settles["status"] == "FAIL" and settles["detail"].startswith("diverged at t = ")
    assert settles["where"]["agent"].startswith("follower")
    assert settles["where"]["time_s"] < 10.0  # when it diverged, not the end of the run
    assert "overflow to inf/NaN from t = " in settles["detail"]
    acc = checks["follower_acceleration", "sampled"]
    assert acc["value"] == "inf" and acc["detail"].startswith("non-finite: this trial's")
