"""`chua-mission identify --wind` on real ArduCopter SITL: the session's ArduCopter instance 0
is put in a steady 6 m/s from 60 deg (SIM_WIND_SPD, SIM_WIND_DIR by PARAM_SET, as `sitl start
--wind` sets them by a defaults file), flies the step test and the drag test (hold, downwind,
upwind), and the airframe drag it fits must carry the lean the shipped `arducopter-sitl`
profile's hand-identified drag predicts at the wind speed (docs/vehicle-models.md)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from chua_mission.model.wind import airframe_drag
from chua_mission.profiles import load_profile, resolve_profile

from .test_sitl_wind import _set_wind

pytestmark = pytest.mark.slow


def test_identify_learns_the_airframe_drag_in_wind(ardupilot_fleet, tmp_path):
    inst = ardupilot_fleet.instances[0]
    _set_wind(ardupilot_fleet.instances, 6.0, 60.0, 0.0)
    out = tmp_path / "windy-copter.toml"
    try:
        r = subprocess.run([sys.executable, "-m", "chua_mission", "identify", inst.connection,
                            "--system-id", str(inst.system_id), "--profile-out", str(out),
                            "--altitude", "5", "--wind", "6,60"],
                           capture_output=True, text=True, timeout=300)
    finally:
        _set_wind(ardupilot_fleet.instances, 0.0, 0.0, 0.0)
    print(r.stdout)
    assert "airframe drag:" in r.stdout, r.stdout + r.stderr
    got = load_profile(out)
    shipped = resolve_profile("arducopter-sitl")
    for speed in (4.0, 6.0, 8.0):  # the drag test's airspeeds
        lean = -airframe_drag(got.air_drag_per_s, got.air_drag_per_m, speed, 0.0)[0]
        want = -airframe_drag(shipped.air_drag_per_s, shipped.air_drag_per_m, speed, 0.0)[0]
        assert lean == pytest.approx(want, rel=0.25), (speed, r.stdout)
