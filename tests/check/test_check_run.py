"""run_check: the paper's mission fails on PX4 defaults, the flyable one passes, and every check
can be made to fail on purpose."""

import dataclasses
import json
import warnings

import pytest

from chua_mission.check import Status, run_check
from chua_mission.cli import main
from chua_mission.mission import load_mission
from chua_mission.profiles import builtin_profile_path, load_profile

TRIALS = 2


@pytest.fixture(scope="module")
def px4():
    return load_profile(builtin_profile_path("px4-multicopter"))


@pytest.fixture(scope="module")
def flyable():
    return load_mission("missions/paper-30-flyable.toml")


@pytest.fixture(scope="module")
def paper_report(px4):
    return run_check(load_mission("missions/paper-30.toml"), px4, trials=TRIALS)


@pytest.fixture(scope="module")
def flyable_report(px4, flyable):
    return run_check(flyable, px4, trials=TRIALS)


@pytest.mark.slow
def test_paper_mission_fails_at_the_start_and_the_ideal_stop(paper_report):
    rep = paper_report
    assert not rep.ok
    acc = rep.get("follower_acceleration", "ideal")
    assert acc.status is Status.FAIL
    assert acc.value > 40.0 and acc.limit == 5.0
    assert acc.where.phase == "start" and acc.where.time_s == 0.0
    assert acc.where.agent.startswith("follower")
    assert "40 m/s^2" in acc.detail  # the paper's c_p v0 = 20 * 2
    stop = rep.get("stop_braking", "ideal")
    assert stop.status is Status.FAIL and "ideal stop" in stop.name
    assert stop.where.phase == "stop"
    assert rep.get("follower_acceleration", "sampled").status is Status.FAIL
    # the paper's dampers: stable at 50 Hz / 20 ms but without a gain margin of 2
    assert rep.get("stability_follower").status is Status.WARN
    assert rep.get("stop_transient", "ideal").status is Status.WARN  # ~1 m, the paper's 1.07
    assert rep.get("link_budget_shared").status is Status.WARN  # 30 links on one channel
    assert rep.get("link_budget").status is Status.PASS


@pytest.mark.slow
def test_flyable_mission_passes(flyable_report):
    rep = flyable_report
    assert rep.ok, [(r.name, r.run, r.value) for r in rep.failures]
    for key in ("leader_velocity", "leader_acceleration", "leader_jerk",
                "follower_acceleration", "follower_jerk", "follower_velocity", "stop_braking",
                "stop_transient", "separation"):
        for run in ("ideal", "sampled"):
            assert rep.get(key, run).status is Status.PASS, (key, run)
    assert rep.get("stability_follower").status is Status.PASS
    assert rep.get("geometry").status is Status.PASS
    assert rep.get("windows").status is Status.PASS  # the flyable windows hold in the ideal run
    d = json.loads(rep.to_json())
    assert d["ok"] is True and d["counts"]["FAIL"] == 0
    assert {"value", "limit", "margin", "where", "status"} <= set(d["checks"][0])


@pytest.mark.slow
def test_tight_profile_fails_each_limit_check(px4, flyable):
    tight = dataclasses.replace(px4, xy_vel_max=2.0, xy_acc_max=0.3, jerk_max=0.05,
                                safety_radius_m=1.5, link_capacity_Bps=5000.0,
                                offboard_loss_timeout_s=0.01)
    rep = run_check(flyable.replace(T=120.0), tight, trials=1)
    failed = {(r.key, r.run) for r in rep.failures}
    for key in ("leader_velocity", "leader_acceleration", "leader_jerk",
                "follower_acceleration", "follower_jerk", "follower_velocity", "separation"):
        assert (key, "ideal") in failed and (key, "sampled") in failed, key
    assert ("link_budget", "static") in failed
    assert ("setpoint_types", "static") not in failed
    assert ("setpoint_rate", "static") in failed
    # braking at 0.3 m/s^2 and 0.05 m/s^3 needs more than the schedule's 13.7 m
    assert ("stop_braking", "ideal") in failed
    # the error budget shrinks to 0 with a 1.5 m safety radius: the transient warns
    assert rep.get("stop_transient", "ideal").status is Status.WARN
    sep = rep.get("separation", "ideal")
    assert " / " in sep.where.agent and sep.limit == 3.0


@pytest.mark.slow
def test_low_setpoint_rate_fails_stability_and_the_sampled_run_diverges(px4, flyable):
    rep = run_check(flyable.replace(T=60.0), px4, trials=1, rate_hz=5.0)
    assert rep.get("stability_follower").status is Status.FAIL
    assert rep.get("sampled_settles").status is Status.FAIL
    assert rep.get("stability_leader").status is Status.PASS
    slow = run_check(flyable.replace(T=60.0), px4, trials=1, rate_hz=0.5)
    assert slow.get("stability_leader").status is Status.FAIL  # M_L max 1.62 1/s: h < 1.2 s
    assert slow.get("sampled_settles").status is Status.FAIL


def test_bad_arguments_are_named(px4, flyable):
    from chua_mission.errors import ConfigError

    for kw, field in (({"rate_hz": 0.0}, "rate_hz"), ({"latency_s": -1.0}, "latency_s"),
                      ({"trials": 0}, "trials")):
        with pytest.raises(ConfigError, match=field):
            run_check(flyable, px4, **kw)


@pytest.mark.slow
def test_geometry_fails_when_the_formation_does_not_fit(px4, flyable):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        small = flyable.replace(R_A=14.0, T=60.0)
    rep = run_check(small, px4, trials=1)
    g = rep.get("geometry")
    assert g.status is Status.FAIL and g.value == pytest.approx(flyable.R_geom)


def _short(tmp_path, name: str, T: float) -> str:
    """A copy of missions/<name>.toml with horizon T (keeps the CLI tests fast)."""
    text = open(f"missions/{name}.toml").read()
    assert "T = 200.0" in text
    path = tmp_path / f"{name}.toml"
    path.write_text(text.replace("T = 200.0", f"T = {T}"))
    return str(path)


@pytest.mark.slow
def test_cli_exit_codes_and_json(tmp_path, capsys):
    out = tmp_path / "r.json"
    rc = main(["check", _short(tmp_path, "paper-30", 100.0), "--vehicle",
               str(builtin_profile_path("px4-multicopter")), "--trials", "1",
               "--json", str(out)])
    assert rc == 1
    text = capsys.readouterr().out
    assert "NOT FLYABLE" in text and "follower acceleration" in text
    d = json.loads(out.read_text())
    assert d["ok"] is False
    assert any(c["key"] == "follower_acceleration" and c["status"] == "FAIL"
               and c["where"]["phase"] == "start" for c in d["checks"])
    # bad input: exit 2 with the field named
    assert main(["check", "missions/paper-30.toml", "--vehicle", "nope.toml"]) == 2
    assert "nope.toml" in capsys.readouterr().err
    assert main(["check", "missions/paper-30.toml", "--vehicle",
                 str(builtin_profile_path("px4-multicopter")), "--trials", "0"]) == 2
    assert "--trials" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_flyable_exits_0_and_json_to_stdout(tmp_path, capsys):
    rc = main(["check", _short(tmp_path, "paper-30-flyable", 120.0), "--vehicle",
               str(builtin_profile_path("px4-multicopter")), "--trials", "1", "--json", "-"])
    assert rc == 0
    cap = capsys.readouterr()
    d = json.loads(cap.out)  # stdout is the JSON document alone
    assert d["ok"] is True and d["mission"] == "paper-30-flyable"
    assert "FLYABLE" in cap.err


def test_windows_check_fails_outside_the_windows():
    from types import SimpleNamespace

    import numpy as np

    from chua_mission.check.measured import _windows_check

    mission = SimpleNamespace(windows={"entry": (30.0, 40.0), "arrival": (50.0, 60.0)},
                              dt=0.005)
    res = SimpleNamespace(metrics={"T_A": np.array([35.0, 41.0]), "T_g": np.array([55.0, 58.0])})
    r = _windows_check(mission, res)
    assert r.status is Status.FAIL and r.value == pytest.approx(1.0)
    res.metrics["T_A"] = np.array([35.0, 39.0])
    assert _windows_check(mission, res).status is Status.PASS


@pytest.mark.slow
def test_trials_in_chunks_give_the_same_report(px4, flyable, monkeypatch):
    import chua_mission.check.run as check_run

    short = load_mission("missions/paper-30.toml").replace(T=30.0)
    whole = run_check(short, px4, trials=3)
    monkeypatch.setattr(check_run, "CHUNK_TRIALS", 2)
    parts = run_check(short, px4, trials=3)
    assert [(r.key, r.run) for r in whole.results] == [(r.key, r.run) for r in parts.results]
    for a, b in zip(whole.results, parts.results, strict=True):
        assert a.value == pytest.approx(b.value, rel=1e-9, nan_ok=True), a.key
        assert a.where == b.where, a.key


@pytest.mark.slow
def test_setpoint_types_and_a_leaders_only_mission(px4):
    from chua_mission.tomlfields import load_toml

    data = load_toml("missions/paper-30-flyable.toml")
    data["swarm"]["cluster_size"] = 1
    del data["followers"]
    from chua_mission.mission import mission_from_dict

    leaders = mission_from_dict(data, "leaders.toml").replace(T=120.0)
    no_velocity = dataclasses.replace(px4, setpoint_types=("position", "acceleration"))
    rep = run_check(leaders, no_velocity, trials=1)
    assert rep.get("setpoint_types").status is Status.FAIL
    assert "velocity (leaders)" in rep.get("setpoint_types").detail
    assert not any(r.key.startswith("follower") for r in rep.results)
    assert [r.key for r in rep.failures] == ["setpoint_types"]
