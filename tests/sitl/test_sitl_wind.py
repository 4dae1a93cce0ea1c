"""Followers in wind on real ArduCopter SITL: the session's ArduCopter fleet is put in a wind
(SIM_WIND_SPD, SIM_WIND_DIR, SIM_WIND_TURB and SIM_WIND_T 1, set by PARAM_SET as `sitl start
--wind` sets them by a defaults file) and flies the cluster with gains that keep a gain margin
of 2 through `chua-mission fly`; the formation's shape error (every pairwise distance against the
formation's) must stay within the target the docs give (docs/vehicle-models.md)."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from chua_mission.flight.log import trajectory_positions
from chua_mission.mission import load_mission
from chua_mission.model.formation import shape_error, slots

from .conftest import ROOT, fleet_file, fly, summary

pytestmark = pytest.mark.slow
# gains with a gain margin of 2 on the identified loop: the check's 0.29-scaled gains
# (1L2F-40m-tuned) sit at its bound and once rang up into a divergence in this wind
MARGIN = ROOT / "missions" / "sitl" / "1L2F-40m-margin.toml"


def _set_wind(instances, speed: float, from_deg: float, turbulence: float) -> None:
    from chua_mission import sitl as launcher

    wind = {"SIM_WIND_SPD": speed, "SIM_WIND_DIR": from_deg, "SIM_WIND_TURB": turbulence,
            "SIM_WIND_T": 1.0 if speed else 0.0}  # as sitl start --wind: at every altitude
    asyncio.run(launcher.prepare(list(instances), timeout_s=60.0, tuning={"ardupilot": wind}))


def _shape_rms(mission_path, log) -> float:
    m = load_mission(mission_path)
    ids = [f"L{i + 1}" for i in range(m.n_clusters)] + [
        f"F{i + 1}.{f + 1}" for i in range(m.n_clusters) for f in range(m.n_followers)]
    e = shape_error(trajectory_positions(log / "trajectory.csv", ids),
                    slots(m.sigma_array, m.rho_array))
    assert e.size, f"no transit rows in {log}"
    return float(np.sqrt(np.mean(e ** 2)))


def test_followers_hold_the_formation_in_6_m_s_with_2_m_s_of_turbulence(ardupilot_fleet,
                                                                         tmp_path):
    _set_wind(ardupilot_fleet.instances, 6.0, 60.0, 2.0)
    try:
        ff = fleet_file(tmp_path / "ardupilot.toml", MARGIN, ardupilot_fleet.instances)
        log = tmp_path / "log"
        r = fly(MARGIN, ff, log)
        s = summary(log)
        assert r.returncode == 0 and s["complete"], r.stdout + r.stderr
        rms = _shape_rms(MARGIN, log)
        assert rms <= 0.5, f"shape error {rms:.3f} m RMS in 6 m/s + 2 m/s turbulence"
    finally:
        _set_wind(ardupilot_fleet.instances, 0.0, 0.0, 0.0)
