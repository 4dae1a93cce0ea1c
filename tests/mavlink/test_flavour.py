"""The autopilot families as objects: every flavour answers every question, with the numbers
each family is sent (the runner flies both over real UDP in tests/flight/ground/test_runner.py)."""

from __future__ import annotations

import math
from dataclasses import fields

import pytest

from chua_mission.mavlink import flavour as fl
from chua_mission.mavlink import offboard as ob
from chua_mission.mavlink.dialect import mavlink
from chua_mission.mavlink.mission_item import MissionItem

FAMILIES = sorted(fl.FLAVOURS.values(), key=lambda f: f.name)


@pytest.mark.parametrize("f", FAMILIES, ids=lambda f: f.name)
def test_every_flavour_answers_every_question(f: fl.Flavour) -> None:
    for field in fields(fl.Flavour):
        assert getattr(f, field.name) is not None, field.name
    assert set(f.modes) == set(fl.RUNNER_MODES)
    for mode in fl.RUNNER_MODES:
        p = f.set_mode_params(mode)
        assert len(p) == 3 and p[0] == 1.0  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not f.mode_name(f.modes[mode]).startswith("UNKNOWN")
    assert f.mode_name(f.offboard_mode) == f.offboard_name
    assert f.in_our_control(f.offboard_mode)
    assert not any(f.in_our_control(f.modes[m]) for m in ("hold", "land"))
    t = f.takeoff_params(12.5)
    assert len(t) == 7 and t[6] == 12.5
    assert fl.by_name(f.name) is f and fl.of_profile(f.name) is f
    assert fl.of_heartbeat(f.autopilot) is f
    assert str(f) == f.name


def test_the_families_differ_where_the_autopilots_do() -> None:
    px4, ap = fl.PX4, fl.ARDUPILOT
    assert px4.set_mode_params("offboard") == (1.0, 6.0, 0.0)
    assert px4.set_mode_params("hold") == (1.0, 4.0, 3.0)  # AUTO.LOITER
    assert px4.set_mode_params("land") == (1.0, 4.0, 6.0)
    assert ap.set_mode_params("offboard") == (1.0, 4.0, 0.0)  # GUIDED
    assert ap.set_mode_params("hold") == (1.0, 17.0, 0.0)  # BRAKE, not LOITER
    assert ap.set_mode_params("land") == (1.0, 9.0, 0.0)
    assert px4.offboard_mode == ob.PX4_OFFBOARD and ap.offboard_mode == ob.AP_GUIDED
    assert px4.mode_name(ob.PX4_HOLD) == "AUTO.LOITER" and ap.mode_name(5) == "LOITER"
    p = px4.takeoff_params(488.0)  # AMSL; yaw, lat, lon NaN: "use the current"
    assert p[:3] == (0.0, 0.0, 0.0) and all(math.isnan(x) for x in p[3:6])
    assert ap.takeoff_params(10.0) == (0.0,) * 6 + (10.0,)  # above home, no NaN anywhere
    assert (px4.takeoff_above_home, ap.takeoff_above_home) == (False, True)
    assert (px4.takeoff_in_offboard, ap.takeoff_in_offboard) == (False, True)
    assert (px4.offboard_needs_stream, ap.offboard_needs_stream) == (True, False)
    assert (px4.hold_after_stream, ap.hold_after_stream) == (True, False)
    assert px4.offboard_name == "OFFBOARD" and ap.offboard_name == "GUIDED"


def _endpoints() -> list[MissionItem]:
    return [MissionItem.waypoint(0, 47.39, 8.54, 10.0), MissionItem.waypoint(1, 47.40, 8.55, 10.0)]


def test_px4_mission_is_the_endpoints_as_sent() -> None:
    ends = _endpoints()
    items, first = fl.PX4.mission_items(ends)
    assert first == fl.PX4.first_endpoint == 0 and items == ends


def test_ardupilot_mission_keeps_home_at_seq_0() -> None:
    ends = _endpoints()
    items, first = fl.ARDUPILOT.mission_items(ends)
    assert first == fl.ARDUPILOT.first_endpoint == 1
    assert [it.seq for it in items] == [0, 1, 2]
    assert items[0].z == 0.0 and (items[0].x, items[0].y) == (ends[0].x, ends[0].y)
    assert [(it.x, it.y, it.z) for it in items[first:first + 2]] == [
        (it.x, it.y, it.z) for it in ends]


def test_lookups_name_what_they_refuse() -> None:
    with pytest.raises(ValueError, match=r"flavour = 'inav': not an autopilot family \(one of "
                                         r"px4, ardupilot\)"):
        fl.by_name("inav")
    with pytest.raises(ValueError, match=r"mode = 'rtl': not a runner mode"):
        fl.PX4.set_mode_params("rtl")
    assert fl.of_heartbeat(mavlink.MAV_AUTOPILOT_GENERIC) is None
    assert fl.of_profile("emulated") is fl.PX4  # the ideal emulated vehicle speaks PX4
