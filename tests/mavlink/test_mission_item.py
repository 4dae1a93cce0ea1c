"""Mission items: degE7 waypoints, legacy MISSION_ITEM (float degrees) converted, same_as."""

from __future__ import annotations

import pytest

from chua_mission.mavlink.dialect import mavlink
from chua_mission.mavlink.mission_item import MissionItem

from .helpers import GCS_ID, Wire


def test_mission_item_conversions() -> None:
    wp = MissionItem.waypoint(0, 47.3977420, -122.0840575, 12.5)
    assert (wp.x, wp.y) == (473977420, -1220840575)
    assert wp.lat_deg == pytest.approx(47.397742) and wp.lon_deg == pytest.approx(-122.0840575)
    legacy = Wire(GCS_ID)(
        [
            mavlink.MAVLink_mission_item_message(
                1,
                1,
                0,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                16,
                0,
                1,
                0,
                0,
                0,
                0,
                47.397742,
                8.545594,
                12.5,
            )
        ]
    )[0]
    it = MissionItem.from_msg(legacy)
    assert it.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert abs(it.x - 473977420) <= 20  # float32 spacing is 38e-7 deg at 47 deg
    assert not wp.same_as(MissionItem.waypoint(0, 47.3977421, -122.0840575, 12.5))
