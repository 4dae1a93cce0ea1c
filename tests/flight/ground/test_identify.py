"""``chua-mission identify`` end to end against the emulator over real UDP.

The emulated vehicle flies a known identified profile; the command (a subprocess, as a user
runs it) takes off, runs the step test, writes the CSV and the profile, and the identified
parameters must come back within a tolerance of the emulator's.
"""

from __future__ import annotations

import asyncio
import os
import re
import sys
from pathlib import Path

import numpy as np
import pytest

from chua_mission.cli.identify import profile_text
from chua_mission.emulator.config import VehicleConfig
from chua_mission.emulator.fleet import Fleet
from chua_mission.model.identify import parse_steps
from chua_mission.model.wind import CALM, Wind
from chua_mission.profiles import load_profile, resolve_profile

ROOT = Path(__file__).resolve().parents[3]
SRC = ROOT / "src"
TIMEOUT = 150.0


async def _identify(profile_name: str, out: Path, *extra: str, wind: Wind = CALM
                    ) -> tuple[int, str, str]:
    prof = resolve_profile(profile_name)
    cfg = VehicleConfig(system_id=1, profile=prof, period_s=0.02, wind=wind)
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
        assert got.tilt_max_deg is None and "did not answer its lean-angle" in so
    else:
        assert r.acc_max == pytest.approx(truth.acc_max, rel=0.15)
        # the emulated ArduCopter answers the profile's ANGLE_MAX 3000, PSC_ANGLE_MAX 0
        assert got.tilt_max_deg == 30.0, so
        assert "lean-angle limit 30 deg (PSC_ANGLE_MAX 0, ANGLE_MAX 3000)" in so
    series = parse_steps((tmp_path / f"my-{name}-steps.csv").read_text())
    assert series.phase[0] == "vel_step" and series.v.max() > 1.2


@pytest.mark.slow
async def test_identify_sweeps_and_fits_the_tilt_lag(tmp_path):
    """PX4 SIH's emulated loop behind a 0.15 s tilt lag: ``--sweep 1,3`` flies the sines
    after the step test, writes their rows at the setpoint rate, fits the lag back within
    0.04 s and prints each frequency's measured and fitted response, the 3 Hz one attenuated
    against the 1 Hz one."""
    src = (ROOT / "vehicles" / "px4-sih.toml").read_text()
    lagged = tmp_path / "px4-sih-lagged.toml"
    lagged.write_text(src.replace('name = "px4-sih"', 'name = "px4-sih-lagged"').replace(
        "[response]\n", "[response]\nacceleration_lag_s = 0.15\n", 1))
    assert resolve_profile(str(lagged)).response.acceleration_lag_s == 0.15
    out = tmp_path / "swept.toml"
    rc, so, se = await _identify(str(lagged), out, "--sweep", "1,3")
    assert rc == 0, so + se
    assert "sweep: 1 Hz" in so and "sweep: 3 Hz" in so, so
    r = load_profile(out).response
    assert r.acceleration_lag_s == pytest.approx(0.15, abs=0.04), so
    table = {float(m.group(1)): (float(m.group(2)), float(m.group(4)))
             for m in re.finditer(r"^ +([0-9.]+) Hz: +([0-9.]+) +(-?[0-9.]+) \| +([0-9.]+)",
                                  so, re.M)}
    assert set(table) == {1.0, 3.0}, so
    assert table[3.0][0] < 0.75 * table[1.0][0], table  # measured: the lag attenuates
    assert table[3.0][1] == pytest.approx(table[3.0][0], abs=0.1), table  # the fit follows
    series = parse_steps((tmp_path / "swept-steps.csv").read_text())
    t3 = series.t[[p == "sweep_3" for p in series.phase]]
    assert t3.size > 50 and np.median(np.diff(t3)) == pytest.approx(0.02, abs=1e-3)


@pytest.mark.slow
async def test_identify_learns_the_airframe_drag_in_wind(tmp_path):
    """The emulated ArduCopter with the shipped drag (c 0.231 1/s, k 0.0354 1/m) in a steady
    3 m/s from 60 deg, the drag test SITL's was identified by: its leans at airspeeds 3, 1.5
    and 4.5 m/s give them back."""
    out = tmp_path / "windy.toml"
    truth = resolve_profile("arducopter-sitl")
    rc, so, se = await _identify("arducopter-sitl", out, "--wind", "3,60", "--drag-speed", "1.5",
                                 wind=Wind(speed_m_s=3.0, from_deg=60.0))
    assert rc == 0, so + se
    assert "drag test: drag_upwind" in so and "airframe drag:" in so
    print(so[so.index("  drag_hold:"):])  # the windows and the fit (pytest -rP shows them)
    got = load_profile(out)
    assert got.air_drag_per_s == pytest.approx(truth.air_drag_per_s, rel=0.1), so
    assert got.air_drag_per_m == pytest.approx(truth.air_drag_per_m, rel=0.15), so
    assert "fitted by chua-mission identify to the lean in 3 m/s from 60 deg" in \
        out.read_text()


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


def test_a_bad_sweep_is_named(tmp_path, capsys):
    from chua_mission.cli import main

    base = ["identify", "udpout:127.0.0.1:1", "--profile-out", str(tmp_path / "x.toml")]
    assert main([*base, "--sweep", "1,x"]) == 2
    assert "--sweep = '1,x'" in capsys.readouterr().err
    assert main([*base, "--sweep", "1,30"]) == 2
    assert "in [0.1, 10] Hz" in capsys.readouterr().err


def test_a_calm_or_too_slow_wind_is_refused(tmp_path, capsys):
    from chua_mission.cli import main

    base = ["identify", "udpout:127.0.0.1:1", "--profile-out", str(tmp_path / "x.toml")]
    assert main([*base, "--wind", "0.5,60"]) == 2
    assert "--wind = '0.5,60'" in capsys.readouterr().err
    assert main([*base, "--wind", "3,60", "--drag-speed", "3"]) == 2
    assert "--drag-speed" in capsys.readouterr().err


def test_set_emulator_drag_replaces_or_adds_the_keys():
    from chua_mission.cli.identify import set_emulator_drag

    text = '[emulator]\nvelocity_loop_gain = 4.0\nair_drag_per_s = 0.5\n\n[parameters]\n'
    out = set_emulator_drag(text, 0.08, 0.008, "# fitted\n")
    assert out.count("air_drag_per_s") == 1 and "air_drag_per_s = 0.08\n" in out
    assert out.index("air_drag_per_m = 0.008") < out.index("[parameters]")
    assert "velocity_loop_gain = 4.0" in out
    added = set_emulator_drag('[profile]\nname = "a"\n', 0.1, 0.0, "")
    assert added.endswith("[emulator]\nair_drag_per_s = 0.1\nair_drag_per_m = 0\n")


def test_profile_text_replaces_name_and_response():
    base = '[profile]\nname = "a"\n\n[response]\ndead_time_s = 0.1\n\n[link]\nx = 1\n'
    text = profile_text(base, "b", "[response]\ndead_time_s = 0.2\n", "# c\n")
    assert 'name = "b"' in text and text.count("[response]") == 1 and "0.2" in text
    assert "[link]" in text
