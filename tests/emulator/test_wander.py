"""The emulated PX4 SIH's position estimate wanders like EKF2's (profile estimate_wander_m)."""

from __future__ import annotations

import dataclasses

import numpy as np

from chua_mission.emulator.config import VehicleConfig
from chua_mission.emulator.vehicle import Vehicle
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.profiles import builtin_profile_path, load_profile

PX4_SIH = load_profile(builtin_profile_path("px4-sih"))


def _estimate_error(profile, seconds: float = 300.0, seed: int = 3) -> np.ndarray:
    """(samples, 2) reported minus true north/east position of a vehicle holding still."""
    v = Vehicle(VehicleConfig(profile=profile, start_mode="hold", seed=seed, period_s=0.02))
    v.intervals[mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED] = 0.1
    v._next_due[mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED] = 0.0
    err = []
    for _ in range(int(seconds / 0.02)):
        v.outbox.clear()
        v.step()
        for m in v.outbox:
            if m.get_type() == "LOCAL_POSITION_NED":
                err.append((m.x - v.body.p[0], m.y - v.body.p[1]))
    return np.array(err)


def test_px4_sih_estimate_wanders_with_its_sigma_and_time_constant():
    assert PX4_SIH.estimate_wander_m == 0.12 and PX4_SIH.estimate_wander_tau_s == 3.0
    e = _estimate_error(PX4_SIH)
    assert len(e) > 2000
    sd = e.std(axis=0)
    assert np.all((sd > 0.07) & (sd < 0.18)), sd  # 0.12 m per axis
    # samples 1 s apart (10 at 10 Hz) correlate as exp(-1/3) = 0.72: a drift, not white noise
    x = e[:, 0] - e[:, 0].mean()
    rho = float(np.dot(x[:-10], x[10:]) / np.dot(x, x))
    assert 0.5 < rho < 0.9, rho


def test_no_wander_unless_the_profile_says_so():
    still = dataclasses.replace(PX4_SIH, estimate_wander_m=0.0)
    assert np.abs(_estimate_error(still, seconds=20.0)).max() < 1e-9


def test_arducopter_sitl_reports_the_position_it_holds():
    """ArduCopter SITL's reported positions do not wander about the position its controller
    holds (its EKF3 on noise-free simulated GPS; two followers flown on the same route kept
    their mutual distance within 0.004 m RMS, docs/vehicle-models.md): no wander."""
    ardu = load_profile(builtin_profile_path("arducopter-sitl"))
    assert ardu.estimate_wander_m == 0.0
    assert np.abs(_estimate_error(ardu, seconds=20.0)).max() < 1e-9
