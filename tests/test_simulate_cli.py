"""``chua-mission simulate``: exit codes, argument errors, JSON/NPZ content against the model."""

import json
import sys

import numpy as np
import pytest

from chua_mission.cli import main
from chua_mission.mission import load_mission
from chua_mission.model.graphs import path_graph
from chua_mission.model.timing import simulate_timing
from chua_mission.model.trials import draw_ensemble

PAPER = "missions/paper-30.toml"


def variant(tmp_path, name="m.toml", replace=(), append=""):
    text = open(PAPER).read()
    for old, new in replace:
        assert old in text
        text = text.replace(old, new)
    p = tmp_path / name
    p.write_text(text + append)
    return str(p)


@pytest.mark.slow
def test_json_matches_the_model(tmp_path, capsys):
    out = tmp_path / "o.json"
    assert main(["simulate", PAPER, "--trials", "2", "--json", str(out), "--quiet"]) == 0
    assert "Theorem 1 checks hold" in capsys.readouterr().out
    data = json.loads(out.read_text())
    m = load_mission(PAPER)
    # lambda_L from the graph, independently of the mission's own property
    M = 0.5 * path_graph(3).laplacian() + 0.5 * np.diag([1.0, 0, 0])
    assert data["lambda_L"] == pytest.approx(np.linalg.eigvalsh(M)[0], rel=1e-12)
    assert data["windows"]["entry"] == pytest.approx([75 / 3, 75 / 1])
    assert data["windows"]["arrival"] == pytest.approx([130 / 3, 130 / 1])
    ch, co = draw_ensemble(m, trials=2)
    tr = simulate_timing(m, ch.xi0)
    rows = data["chaotic"]["trials"]
    assert [r["T_A"] for r in rows] == pytest.approx(tr.T_A)
    assert [r["T_g"] for r in rows] == pytest.approx(tr.T_g)
    assert [r["bearing_deg"] for r in rows] == pytest.approx(np.degrees(ch.bearing))
    for row in rows + data["constant"]["trials"]:
        assert set(row) >= {"T_A", "T_g", "rate_min", "rate_max", "leader_err_entry",
                            "leader_err_after_arrival", "follower_peak", "stop_transient",
                            "all_inside", "left_after_inside"}
        assert 0.005 < row["follower_peak"] < 0.5
        assert row["left_after_inside"] is False
    assert [r["T_g"] for r in data["constant"]["trials"]] == pytest.approx([65.0, 65.0])
    for kind in ("chaotic", "constant"):
        assert set(data[kind]["predictor_rmse"]) == {"5", "10", "20"}
    for h in ("5", "10", "20"):
        assert data["chaotic"]["predictor_rmse"][h] > 10 * data["constant"]["predictor_rmse"][h]
        assert data["predictor_ratio"][h] == pytest.approx(
            data["chaotic"]["predictor_rmse"][h] / data["constant"]["predictor_rmse"][h])


def test_table_is_printed(capsys):
    assert main(["simulate", PAPER, "--trials", "1"]) == 0
    out = capsys.readouterr().out
    assert "lambda_L = 0.0990" in out and "[25.0, 75.0]" in out and "[43.3, 130.0]" in out
    assert "predictor RMSE" in out and "constant" in out


@pytest.mark.slow
def test_npz_holds_histories_and_initial_conditions(tmp_path):
    path = tmp_path / "runs.npz"
    assert main(["simulate", PAPER, "--trials", "1", "--save", str(path), "--save-every", "100",
                 "--quiet"]) == 0
    z = np.load(path)
    m = load_mission(PAPER)
    assert z["t"][1] - z["t"][0] == pytest.approx(0.5)
    assert z["t"][-1] == pytest.approx(200.0)
    n = z["t"].size
    assert z["s"].shape == (2, n) and z["sdot"].shape == (2, n)
    assert z["leader_pos"].shape == (2, n, 3, 2) and z["follower_pos"].shape == (2, n, 3, 9, 2)
    assert list(z["kind"]) == ["chaotic", "constant"]
    ch, co = draw_ensemble(m, trials=1)
    np.testing.assert_allclose(z["init_leader_pos"], np.concatenate([ch.leader_pos,
                                                                     co.leader_pos]))
    np.testing.assert_allclose(z["init_xi0"][0], ch.xi0[0])
    # the saved initial conditions re-run elsewhere give the same arrival
    tr = simulate_timing(m, z["init_xi0"][:1], kappa=float(z["init_kappa"][0]))
    assert tr.T_g[0] == pytest.approx(z["metric_T_g"][0])
    # positions are in the mission plane, goal-centred: everyone ends near the goal
    assert np.linalg.norm(z["leader_pos"][:, -1], axis=-1).max() < 15.0
    assert np.linalg.norm(z["leader_pos"][0, 0] - (z["p_s"][0] + m.sigma_array), axis=-1
                          ).max() < 10.0
    assert "[swarm]" in str(z["mission_toml"])


@pytest.mark.slow
def test_timing_only_distribution(tmp_path, capsys):
    out = tmp_path / "t.json"
    figs = tmp_path / "figs"
    assert main(["simulate", PAPER, "--trials", "150", "--json", str(out), "--figures",
                 str(figs)]) == 0
    text = capsys.readouterr().out
    assert "timing only" in text
    t = json.loads(out.read_text())["timing"]
    assert t["trials"] == 150 and t["arrived"] == 150
    q = t["T_g"]["quantiles"]
    assert 130 / 3 <= q["q0"] <= q["q0.5"] <= q["q1"] <= 130
    assert t["T_A"]["inside_window"] and t["T_g"]["inside_window"]
    assert sum(t["T_g"]["histogram"]["counts"]) == 150
    assert (figs / "arrival_histogram.png").exists()


def test_figures_unavailable_is_said_clearly(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "chua_mission.report.figures", None)
    assert main(["simulate", PAPER, "--timing-only", "--trials", "3", "--figures",
                 str(tmp_path / "f")]) == 0
    assert "figures are not available" in capsys.readouterr().err


def test_explicit_initial_conditions(tmp_path):
    p = variant(tmp_path, append="\n[initial]\nbearing_deg = 30.0\nxi0 = [0.7, 0.0, 0.0]\n")
    out = tmp_path / "e.json"
    assert main(["simulate", p, "--json", str(out), "--quiet"]) == 0
    data = json.loads(out.read_text())
    assert data["explicit_initial_conditions"] is True
    assert len(data["chaotic"]["trials"]) == 1
    assert data["chaotic"]["trials"][0]["bearing_deg"] == pytest.approx(30.0)
    # on station at t = 0: the leader error stays zero until the stop step
    assert data["chaotic"]["trials"][0]["leader_err_entry"] < 1e-9


def test_job_failure_exits_1(tmp_path, capsys):
    p = variant(tmp_path, replace=[("T = 200.0", "T = 40.0")])
    assert main(["simulate", p, "--trials", "1"]) == 1
    assert "FAILED: arrived" in capsys.readouterr().out


@pytest.mark.parametrize("argv, needle", [
    (["--kappa", "1.2"], "--kappa = 1.2: must satisfy 0 <= kappa < 1"),
    (["--trials", "0"], "--trials = 0"),
    (["--save", "out.txt"], "--save = 'out.txt': must end in .npz"),
    (["--json", PAPER + "/o.json"], "--json"),  # under a file, not a directory
    (["--save-every", "0"], "--save-every = 0"),
    (["--seed", "-3"], "--seed = -3"),
    (["--explicit"], "[initial]"),
])
def test_bad_arguments_exit_2_with_clear_errors(argv, needle, capsys):
    assert main(["simulate", PAPER, *argv]) == 2
    assert needle in capsys.readouterr().err


def test_bad_mission_file_exit_2(tmp_path, capsys):
    assert main(["simulate", str(tmp_path / "missing.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err
    p = variant(tmp_path, replace=[("kappa = 0.5", "kappa = 1.5")])
    assert main(["simulate", p]) == 2
    assert "schedule.kappa = 1.5" in capsys.readouterr().err


def test_non_integer_trials_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as ei:
        main(["simulate", PAPER, "--trials", "ten"])
    assert ei.value.code == 2
    assert "--trials" in capsys.readouterr().err


def test_json_to_stdout_is_clean_with_progress(capsys):
    assert main(["simulate", PAPER, "--timing-only", "--trials", "4", "--json", "-",
                 "--progress", "on"]) == 0
    cap = capsys.readouterr()
    data = json.loads(cap.out)
    assert data["timing"]["trials"] == 4
    assert "timing trials" in cap.err


def test_kappa_override_moves_band_and_windows(tmp_path):
    out = tmp_path / "k.json"
    assert main(["simulate", PAPER, "--trials", "1", "--kappa", "0.25", "--json", str(out),
                 "--quiet"]) == 0
    data = json.loads(out.read_text())
    assert data["band"] == pytest.approx([1.5, 2.5])
    assert data["windows"]["arrival"] == pytest.approx([130 / 2.5, 130 / 1.5])
    row = data["chaotic"]["trials"][0]
    assert row["kappa"] == 0.25 and 1.5 <= row["rate_min"] <= row["rate_max"] <= 2.5
    assert data["constant"]["trials"][0]["kappa"] == 0.0


@pytest.mark.slow
def test_seed_changes_the_draws(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert main(["simulate", PAPER, "--timing-only", "--trials", "3", "--json", str(a)]) == 0
    assert main(["simulate", PAPER, "--trials", "1", "--seed", "7", "--json", str(b),
                 "--quiet"]) == 0
    rows = json.loads(b.read_text())["chaotic"]["trials"]
    assert rows[0]["seed"] == 701
    m = load_mission(PAPER)
    ch, _ = draw_ensemble(m, trials=1, master_seed=7, trial_seed_offset=700)
    assert rows[0]["bearing_deg"] == pytest.approx(np.degrees(ch.bearing[0]))


def test_saved_runs_can_be_rerun(tmp_path):
    from chua_mission.model.simulation import simulate
    from chua_mission.model.trials import from_arrays

    path = tmp_path / "r.npz"
    assert main(["simulate", PAPER, "--trials", "1", "--save", str(path), "--quiet"]) == 0
    z = np.load(path)
    again = simulate(load_mission(PAPER), from_arrays(z), T=20.0, record_every=20)
    k = again.t_rec.size
    np.testing.assert_allclose(again.leader_pos, z["leader_pos"][:, :k], atol=1e-9)
    np.testing.assert_allclose(again.follower_pos, z["follower_pos"][:, :k], atol=1e-9)
