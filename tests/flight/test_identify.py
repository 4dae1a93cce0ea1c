"""``chua-mission identify`` end to end against the emulator over real UDP.

The emulated vehicle flies a known identified profile; the command (a subprocess, as a user
runs it) takes off, runs the step test, writes the CSV and the profile, and the identified
parameters must come back within a tolerance of the emulator's.
"""

from __future__ import annotations

import asyncio
import os
import sys
from pathlib import Path

import pytest

from chua_mission.cli.identify import profile_text
from chua_mission.emulator.config import VehicleConfig
from chua_mission.emulator.fleet import Fleet
from chua_mission.model.identify import parse_steps
from chua_mission.profiles import load_profile, resolve_profile

SRC = Path(__file__).resolve().parents[2] / "src"
TIMEOUT = 150.0


async def _identify(profile_name: str, out: Path, *extra: str) -> tuple[int, str, str]:
    prof = resolve_profile(profile_name)
    cfg = VehicleConfig(system_id=1, profile=prof, period_s=0.02)
    async with Fleet([cfg], clock="realtime") as fleet:
        env = dict(os.environ, PYTHONPATH=str(SRC))
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "chua_mission", "identify", fleet[0].connection_string,
            "--profile-out", str(out), "--altitude", "3", "--duration-scale", "0.6", *extra,
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, env=env)
        try:
            so, se = await asyncio.wait_for(proc.communicate(), TIMEOUT)
        except TimeoutError:
            proc.kill()
            raise
    return proc.returncode, so.decode(), se.decode()


@pytest.mark.parametrize("name", ["px4-sih", "arducopter-sitl"])
@pytest.mark.slow
async def test_identify_recovers_the_emulated_vehicles_response(tmp_path, name):
    out = tmp_path / f"my-{name}.toml"
    rc, so, se = await _identify(name, out)
    assert rc == 0, so + se
    assert "step test: vel_step" in so and "wrote" in so  # progress on stdout
    truth = resolve_profile(name).response
    got = load_profile(out)
    assert got.name == f"my-{name}" and got.flavour == resolve_profile(name).flavour
    r = got.response
    assert abs(r.dead_time_s - truth.dead_time_s) <= 0.041
    for k in ("velocity_loop_gain", "acceleration_ff_gain", "acceleration_gain"):
        assert getattr(r, k) == pytest.approx(getattr(truth, k), rel=0.15), k
    if name == "px4-sih":
        assert r.drag_per_s == pytest.approx(truth.drag_per_s, abs=0.1)
    else:
        assert r.acc_max == pytest.approx(truth.acc_max, rel=0.15)
    series = parse_steps((tmp_path / f"my-{name}-steps.csv").read_text())
    assert series.phase[0] == "vel_step" and series.v.max() > 1.2


@pytest.mark.slow
async def test_identify_aborts_when_the_speed_limit_is_exceeded(tmp_path):
    out = tmp_path / "p.toml"
    rc, so, se = await _identify("arducopter-sitl", out, "--max-speed", "2.2", "--step", "2.0",
                                 "--accel", "1.5")
    assert rc == 1
    assert "ABORT" in so and "above the limit" in so + se
    assert not out.exists()


def test_bad_arguments_are_named(tmp_path, capsys):
    from chua_mission.cli import main

    assert main(["identify", "udpout:127.0.0.1:1", "--profile-out", str(tmp_path / "x.txt")]) \
        == 2
    assert "--profile-out" in capsys.readouterr().err
    assert main(["identify", "serial:/dev/ttyUSB0", "--profile-out",
                 str(tmp_path / "x.toml")]) == 2
    assert main(["identify", "udpout:127.0.0.1:1", "--profile-out", str(tmp_path / "x.toml"),
                 "--step", "20"]) == 2
    assert "--step = 20.0" in capsys.readouterr().err


def test_profile_text_replaces_name_and_response():
    base = '[profile]\nname = "a"\n\n[response]\ndead_time_s = 0.1\n\n[link]\nx = 1\n'
    text = profile_text(base, "b", "[response]\ndead_time_s = 0.2\n", "# c\n")
    assert 'name = "b"' in text and text.count("[response]") == 1 and "0.2" in text
    assert "[link]" in text
