"""`chua-mission identify --wind` on real ArduCopter SITL: the session's ArduCopter instance 0
is put in a steady 3 m/s from 60 deg at every altitude (SIM_WIND_SPD, SIM_WIND_DIR and
SIM_WIND_T 1 by PARAM_SET: with SITL's default SIM_WIND_T 0 the wind below SIM_WIND_T_ALT,
60 m, is SIM_WIND_SPD sqrt(altitude / 60)), flies the step test and the drag test (hold,
downwind, upwind) at 10 m, and the airframe drag it fits must give the shipped
`arducopter-sitl` drag's leans (identified by this test) in 3 and 6 m/s within 25 %
(docs/vehicle-models.md)."""

from __future__ import annotations

import asyncio
import subprocess
import sys

import pytest

from chua_mission.model.wind import airframe_drag
from chua_mission.profiles import load_profile, resolve_profile

pytestmark = pytest.mark.slow


def _set(instances, **params: float) -> None:
    from chua_mission import sitl as launcher

    asyncio.run(launcher.prepare(list(instances), timeout_s=60.0,
                                 tuning={"ardupilot": dict(params)}))


def test_identify_learns_the_airframe_drag_in_wind(ardupilot_fleet, tmp_path):
    inst = ardupilot_fleet.instances[0]
    _set(ardupilot_fleet.instances, SIM_WIND_SPD=3.0, SIM_WIND_DIR=60.0, SIM_WIND_TURB=0.0,
         SIM_WIND_T=1.0)
    out = tmp_path / "windy-copter.toml"
    try:
        r = subprocess.run([sys.executable, "-m", "chua_mission", "identify", inst.connection,
                            "--system-id", str(inst.system_id), "--profile-out", str(out),
                            "--altitude", "10", "--wind", "3,60", "--drag-speed", "1.5"],
                           capture_output=True, text=True, timeout=300)
    finally:
        _set(ardupilot_fleet.instances, SIM_WIND_SPD=0.0, SIM_WIND_DIR=0.0, SIM_WIND_TURB=0.0,
             SIM_WIND_T=0.0)
    print(r.stdout)
    assert "airframe drag:" in r.stdout, r.stdout + r.stderr
    got = load_profile(out)
    shipped = resolve_profile("arducopter-sitl")
    for airspeed in (3.0, 6.0):  # the shipped drag was identified by this test
        lean = -airframe_drag(got.air_drag_per_s, got.air_drag_per_m, airspeed, 0.0)[0]
        want = -airframe_drag(shipped.air_drag_per_s, shipped.air_drag_per_m, airspeed, 0.0)[0]
        assert lean == pytest.approx(want, rel=0.25), (airspeed, r.stdout)
