"""Wind on the command line: `chua-mission sitl start` flies the mission's [wind] (or --wind) on
ArduCopter as SIM_WIND_* lines in an extra defaults file, and refuses it on PX4 SIH, which has
no wind in this build; `demo` and `emulate` take --wind and name a bad one (exit 2)."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from chua_mission import sitl
from chua_mission.errors import ConfigError
from chua_mission.model.wind import Wind

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "missions" / "sitl" / "1L2F-40m-tuned.toml"


def test_wind_parm_names_the_sitl_parameters() -> None:
    text = sitl.ardupilot_wind_parm(Wind(speed_m_s=6.0, from_deg=60.0, turbulence_m_s=2.0))
    # SIM_WIND_T 1: the wind named at every altitude, not SITL's sqrt(altitude / 60 m) profile
    assert text.splitlines() == ["SIM_WIND_SPD 6", "SIM_WIND_DIR 60", "SIM_WIND_TURB 2",
                                 "SIM_WIND_T 1"]


def test_px4_sih_refuses_wind_before_starting_anything(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="PX4 SIH has no wind in this build"):
        sitl.start(["px4"], tmp_path / "run", px4="/nonexistent/px4",
                   wind=Wind(speed_m_s=3.0, from_deg=60.0))
    assert not (tmp_path / "run").exists()


def test_cli_refuses_wind_on_px4_with_exit_2(tmp_path: Path) -> None:
    r = subprocess.run([sys.executable, "-m", "chua_mission", "sitl", "start", str(MISSION),
                        "--autopilot", "px4", "--px4", "/nonexistent/px4", "--wind", "3,60,1",
                        "--fleet-out", str(tmp_path / "f.toml"), "--run-dir",
                        str(tmp_path / "run")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "wind = '3 m/s from 60 deg, 1 m/s turbulence'" in r.stderr
    assert "PX4 SIH has no wind" in r.stderr


def test_arducopter_gets_the_wind_defaults_file_last(tmp_path: Path) -> None:
    # a stand-in binary that records its arguments and waits to be stopped
    fake = tmp_path / "arducopter"
    fake.write_text('#!/bin/sh\necho "$@" > args.txt\nexec sleep 60\n')
    fake.chmod(0o755)
    parm = tmp_path / "copter.parm"
    parm.write_text("FRAME_CLASS 1\n")
    run = tmp_path / "run"
    insts = sitl.start(["ardupilot"], run, arducopter=str(fake),
                       ardupilot_defaults=[str(parm)],
                       wind=Wind(speed_m_s=3.0, from_deg=60.0, turbulence_m_s=1.0))
    try:
        args_file = Path(insts[0].directory) / "args.txt"
        deadline = time.monotonic() + 10.0
        while not (args_file.is_file() and args_file.read_text()) and \
                time.monotonic() < deadline:
            time.sleep(0.05)
        argv = args_file.read_text().split()
        defaults = argv[argv.index("--defaults") + 1].split(",")
        assert defaults == [str(parm.resolve()), str(run.resolve() / "wind.parm")]
        assert (run / "wind.parm").read_text() == \
            "SIM_WIND_SPD 3\nSIM_WIND_DIR 60\nSIM_WIND_TURB 1\nSIM_WIND_T 1\n"
    finally:
        sitl.stop(run)


@pytest.mark.parametrize("command", [["demo", str(MISSION)], ["emulate", "--count", "1"]])
def test_demo_and_emulate_name_a_bad_wind(command: list[str]) -> None:
    r = subprocess.run([sys.executable, "-m", "chua_mission", *command, "--wind", "3,400"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "--wind = '3,400': wind.from_deg must be <= 360" in r.stderr
