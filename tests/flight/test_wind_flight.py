"""Followers that hold the formation in wind, on the emulator: the cluster with the checked
gains flown through the real runner over UDP on emulated ArduCopters (`arducopter-sitl`: the
followers' acceleration setpoints, which ArduCopter integrates into a target it holds) in the
mission's [wind]; its shape error stays near the still-air one (ArduCopter SITL measured the
same: docs/vehicle-models.md)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chua_mission.demo import run_demo
from chua_mission.flight.log import read_trajectory, trajectory_positions
from chua_mission.mission import mission_from_dict
from chua_mission.model.formation import shape_error, slots
from chua_mission.tomlfields import load_toml

ROOT = Path(__file__).resolve().parents[2]
TUNED = ROOT / "missions" / "sitl" / "1L2F-40m-tuned.toml"
MARGIN = ROOT / "missions" / "sitl" / "1L2F-40m-margin.toml"
IDS = ["L1", "F1.1", "F1.2"]


async def _shape_rms(tmp_path: Path, name: str, wind: dict | None) -> tuple[float, set[str]]:
    data = load_toml(TUNED)
    if wind:
        data["wind"] = wind
    m = mission_from_dict(data, str(TUNED))
    res = await run_demo(m, log_dir=tmp_path / name, T=30.0, ideal=False,
                         profile="arducopter-sitl", check=False)
    traj = Path(res.log_dir) / "trajectory.csv"
    e = shape_error(trajectory_positions(traj, IDS), slots(m.sigma_array, m.rho_array))
    kinds = {r["setpoint_type"] for r in read_trajectory(traj) if r["agent"] != "L1"}
    return float(np.sqrt(np.mean(e ** 2))), kinds


@pytest.mark.slow
async def test_arducopter_followers_hold_the_formation_in_6_m_s_and_gusts(tmp_path):
    calm, kinds = await _shape_rms(tmp_path, "calm", None)
    windy, _ = await _shape_rms(tmp_path, "windy", {"speed_m_s": 6.0, "from_deg": 60.0,
                                                     "turbulence_m_s": 2.0, "seed": 3})
    assert kinds == {"acceleration"}  # the paper's follower command, as ArduCopter gets it
    assert calm < 0.1, calm
    assert windy < 1.5 * calm, (calm, windy)


@pytest.mark.slow
async def test_arducopter_followers_keep_their_mutual_distance_as_sitl_does(tmp_path):
    """1L2F-40m-margin in still air: ArduCopter SITL's two followers kept their mutual
    distance within 0.004 m RMS (flown by `fly`, docs/vehicle-models.md); an emulator whose
    reported positions wander about the held ones (3 cm each) gave 0.029 m."""
    m = mission_from_dict(load_toml(MARGIN), str(MARGIN))
    res = await run_demo(m, log_dir=tmp_path / "calm", T=30.0, ideal=False,
                         profile="arducopter-sitl", check=False)
    e = shape_error(trajectory_positions(Path(res.log_dir) / "trajectory.csv", IDS),
                    slots(m.sigma_array, m.rho_array))
    pair = float(np.sqrt(np.mean(e[:, 2] ** 2)))  # F1.1 - F1.2
    assert pair < 0.005, pair
