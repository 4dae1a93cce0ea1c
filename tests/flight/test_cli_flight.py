"""`chua-mission demo` and `chua-mission fly` as a user runs them (subprocesses, real UDP)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from chua_mission.cli import main

HERE = Path(__file__).resolve().parent
SMALL = HERE / "small.toml"
CLI = [sys.executable, "-m", "chua_mission"]


@pytest.mark.slow
def test_demo_prints_flight_beside_ideal_and_exits_0(tmp_path, capsys):
    rc = main(["demo", str(SMALL), "--seed", "2", "--duration", "9", "--log-dir",
               str(tmp_path / "log")])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "flight vs ideal" in out and "T_g (s)" in out and "follower_peak" in out
    assert "NO" not in out
    assert f"review it: chua-mission review {tmp_path / 'log'}" in out
    assert json.loads((tmp_path / "log" / "summary.json").read_text())["complete"]
    assert (tmp_path / "log" / "mission.toml").read_text() == SMALL.read_text()


@pytest.mark.slow
def test_demo_realtime_shows_the_live_table(tmp_path, capsys):
    rc = main(["demo", str(SMALL), "--seed", "2", "--duration", "2", "--realtime",
               "--log-dir", str(tmp_path / "log")])
    out = capsys.readouterr().out
    assert rc in (0, 1)  # 2 s is too short to reach the goal: comparisons are blank
    assert "progress" in out and "rate sdot" in out and "F2.2" in out


def test_demo_and_fly_reject_bad_arguments(tmp_path, capsys):
    assert main(["demo", str(SMALL), "--seed", "0"]) == 2
    assert "--seed = 0" in capsys.readouterr().err
    bad = tmp_path / "fleet.toml"
    bad.write_text('[[agent]]\nrole = "boss"\ncluster = 1\nsystem_id = 1\n'
                   'connection = "udpout:127.0.0.1:1"\nprofile = "emulated-ideal"\n')
    assert main(["fly", str(SMALL), "--fleet", str(bad), "--bearing", "0"]) == 2
    assert "agent[0].role = 'boss'" in capsys.readouterr().err


def start_emulator(*args: str) -> tuple[subprocess.Popen, dict[int, str]]:
    proc = subprocess.Popen(CLI + ["emulate", "--base-port", "0", *args],
                            stdout=subprocess.PIPE, text=True)
    conns = {}
    for line in proc.stdout:
        m = re.search(r"sysid (\d+) (udpout:\S+)", line)
        if m:
            conns[int(m.group(1))] = m.group(2)
        if line.startswith("emulating"):
            return proc, conns
    raise AssertionError("emulator did not start")


def fleet_file(path: Path, conns: dict[int, str], profile: str) -> Path:
    agents = [("generating-leader", 1, None), ("leader", 2, None), ("follower", 1, 1),
              ("follower", 1, 2), ("follower", 2, 1), ("follower", 2, 2)]
    lines = ["[fleet]", 'name = "six"', f'profile = "{profile}"', ""]
    for sid, (role, cluster, f) in enumerate(agents, start=1):
        lines += ["[[agent]]", f'role = "{role}"', f"cluster = {cluster}"]
        if f is not None:
            lines.append(f"follower = {f}")
        lines += [f"system_id = {sid}", f'connection = "{conns[sid]}"', ""]
    path.write_text("\n".join(lines))
    return path


@pytest.mark.slow
def test_fly_takes_off_from_the_ground_flies_and_lands_on_emulate(tmp_path):
    proc, conns = start_emulator("--count", "6", "--lockstep", "--profile",
                                 "vehicles/emulated-ideal.toml")
    try:
        fleet = fleet_file(tmp_path / "fleet.toml", conns, "emulated-ideal")
        out = subprocess.run(CLI + ["fly", str(SMALL), "--fleet", str(fleet), "--lockstep",
                                    "--bearing", "30", "--land", "--review", "--log-dir",
                                    str(tmp_path / "log")],
                             capture_output=True, text=True, timeout=180)
    finally:
        proc.terminate()
        proc.wait(10)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "taking off" in out.stdout and "T_g = " in out.stdout
    s = json.loads((tmp_path / "log" / "summary.json").read_text())
    assert s["complete"] and s["metrics"]["T_g"] is not None
    assert (tmp_path / "log" / "fleet.toml").read_text() == fleet.read_text()
    kinds = [json.loads(x)["event"] for x in
             (tmp_path / "log" / "events.jsonl").read_text().splitlines()]
    assert "check" in kinds and "land" in kinds
    # --review drew the log at once: a fly log with takeoff, acquisition and landing
    assert f"review of {tmp_path / 'log'} (complete): {tmp_path / 'log' / 'review.html'}" \
        in out.stdout
    from chua_mission.report.flightlog import read_log
    from chua_mission.report.review import phases

    names = [n for n, _, _ in phases(read_log(tmp_path / "log"))]
    assert names == ["connect", "upload", "check", "takeoff", "offboard", "acquire",
                     "transit", "settle", "land"], names


@pytest.mark.slow
def test_fly_refuses_a_mission_that_fails_the_check_unless_forced(tmp_path):
    proc, conns = start_emulator("--count", "6", "--lockstep")  # px4-multicopter limits
    try:
        fleet = fleet_file(tmp_path / "fleet.toml", conns, "px4-multicopter")
        refused = subprocess.run(CLI + ["fly", str(SMALL), "--fleet", str(fleet), "--lockstep",
                                        "--bearing", "0", "--log-dir", str(tmp_path / "a")],
                                 capture_output=True, text=True, timeout=120)
        forced = subprocess.run(CLI + ["fly", str(SMALL), "--fleet", str(fleet), "--lockstep",
                                       "--bearing", "0", "--force", "--log-dir",
                                       str(tmp_path / "b")],
                                capture_output=True, text=True, timeout=180)
    finally:
        proc.terminate()
        proc.wait(10)
    assert refused.returncode == 1
    assert "refused" in refused.stdout and "follower acceleration command" in refused.stdout
    assert f"review it: chua-mission review {tmp_path / 'a'}" in refused.stdout
    assert "flying anyway (--force, logged)" in forced.stdout, forced.stdout + forced.stderr
    s = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert s["forced"] is True
    # px4-multicopter: followers get velocity + acceleration feedforward, leaders velocity
    kinds = {}
    for line in (tmp_path / "b" / "trajectory.csv").read_text().splitlines()[1:]:
        f = line.split(",")
        kinds.setdefault(f[1][0], set()).add(f[8])
    assert kinds == {"L": {"velocity"}, "F": {"velocity+acceleration"}}


@pytest.mark.slow
def test_ctrl_c_during_fly_holds_every_vehicle_and_leaves_a_readable_log(tmp_path):
    import signal
    import time

    proc, conns = start_emulator("--count", "6", "--profile", "vehicles/emulated-ideal.toml")
    try:
        fleet = fleet_file(tmp_path / "fleet.toml", conns, "emulated-ideal")
        log = tmp_path / "log"
        fly = subprocess.Popen(CLI + ["fly", str(SMALL), "--fleet", str(fleet), "--start",
                                      "perturbed", "--bearing", "0", "--log-dir", str(log)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # real time: wait until the transit has logged a second of rows (polling the file
        # the runner flushes every period), then interrupt it like a user's Ctrl-C
        deadline = time.monotonic() + 60
        traj = log / "trajectory.csv"
        while time.monotonic() < deadline:
            if traj.exists() and len(traj.read_text().splitlines()) > 6 * 50:
                break
            time.sleep(0.1)
        fly.send_signal(signal.SIGINT)
        out, err = fly.communicate(timeout=60)
    finally:
        proc.terminate()
        proc.wait(10)
    assert fly.returncode == 130, out + err
    s = json.loads((log / "summary.json").read_text())
    assert s["complete"] is False and s["error"] == "interrupted"
    kinds = [json.loads(x)["event"] for x in (log / "events.jsonl").read_text().splitlines()]
    assert "hold" in kinds
    rows = (log / "trajectory.csv").read_text().splitlines()
    assert rows[0].startswith("t,agent") and len(rows) > 6 * 50


@pytest.mark.slow
def test_fly_in_real_time_refuses_a_lockstep_emulator(tmp_path):
    # it used to fly on the emulator's stopped clock (10.75 ms periods)
    proc, conns = start_emulator("--count", "6", "--profile", "vehicles/emulated-ideal.toml",
                                 "--lockstep")
    try:
        fleet = fleet_file(tmp_path / "fleet.toml", conns, "emulated-ideal")
        out = subprocess.run(CLI + ["fly", str(SMALL), "--fleet", str(fleet), "--bearing", "0",
                                    "--log-dir", str(tmp_path / "log")],
                             capture_output=True, text=True, timeout=120)
    finally:
        proc.terminate()
        proc.wait(10)
    assert out.returncode == 1, out.stdout + out.stderr
    assert "a lockstep emulator? fly it with --lockstep" in out.stdout
    assert "sent to hold" not in out.stdout or "none sent" in out.stdout


@pytest.mark.slow
def test_fly_upload_that_the_vehicle_refuses_is_a_failed_flight_exit_1(tmp_path):
    # a vehicle that cannot be uploaded to used to exit 2, the code for bad input
    proc, conns = start_emulator("--count", "6", "--profile", "vehicles/emulated-ideal.toml",
                                 "--lockstep", "--fault", "1:mission=error-ack")
    try:
        fleet = fleet_file(tmp_path / "fleet.toml", conns, "emulated-ideal")
        out = subprocess.run(CLI + ["fly", str(SMALL), "--fleet", str(fleet), "--lockstep",
                                    "--bearing", "0", "--log-dir", str(tmp_path / "log")],
                             capture_output=True, text=True, timeout=120)
    finally:
        proc.terminate()
        proc.wait(10)
    assert out.returncode == 1, out.stdout + out.stderr
    assert re.search(r"fly: failed: L1 \(system 1\): mission upload: vehicle answered "
                     r"MAV_MISSION_ERROR \(after 2 restarts\)", out.stdout), out.stdout
    s = json.loads((tmp_path / "log" / "summary.json").read_text())
    assert s["complete"] is False and "MAV_MISSION_ERROR" in s["error"]
    kinds = [json.loads(x)["event"] for x in
             (tmp_path / "log" / "events.jsonl").read_text().splitlines()]
    assert "failed" in kinds and "crash" not in kinds
