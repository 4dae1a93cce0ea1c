"""Mission plane in the world, flight settings, vehicle frames."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chua_mission.errors import ConfigError
from chua_mission.flight.settings import (
    VehicleFrame,
    load_flight_settings,
    load_world,
)
from chua_mission.mavlink import frames
from chua_mission.mission import mission_from_dict
from chua_mission.tomlfields import load_toml

SMALL = Path(__file__).resolve().parent / "small.toml"


def mission(world=None, flight=None):
    data = load_toml(SMALL)
    data.pop("world", None)
    data.pop("flight", None)
    if world is not None:
        data["world"] = world
    if flight is not None:
        data["flight"] = flight
    return mission_from_dict(data, "m.toml")


def test_default_world_is_px4_sitl_home_at_10_m():
    w = load_world(mission())
    assert (w.origin.lat_deg, w.origin.lon_deg, w.altitude) == (47.397742, 8.545594, 10.0)
    assert w.deploy_latlon is None


def test_goal_given_geodetically_places_route_goal_there():
    m = mission({"goal": [47.0, 8.0, 400.0], "altitude": 7.0})
    w = load_world(m)
    lat, lon = w.plane_to_latlon(m.goal_array)
    assert abs(lat - 47.0) < 1e-9 and abs(lon - 8.0) < 1e-9 and w.altitude == 7.0


def test_deploy_point_must_be_route_D_from_the_goal():
    origin = frames.GeoOrigin(47.397742, 8.545594, 488.0)
    lat, lon, _ = frames.plane_to_geodetic(np.array([20.0, 0.0]), origin)
    w = load_world(mission({"origin": [47.397742, 8.545594, 488.0], "deploy": [lat, lon]}))
    assert np.allclose(w.latlon_to_plane(*w.deploy_latlon), [20.0, 0.0], atol=1e-3)
    lat2, lon2, _ = frames.plane_to_geodetic(np.array([30.0, 0.0]), origin)
    with pytest.raises(ConfigError) as ei:
        load_world(mission({"origin": [47.397742, 8.545594, 488.0], "deploy": [lat2, lon2]}))
    assert ei.value.field == "world.deploy" and "route.D = 20" in ei.value.rule


@pytest.mark.parametrize("world,field", [
    ({"origin": [95.0, 8.0, 0.0]}, "world.origin"),
    ({"origin": [47.0, 8.0, 0.0], "goal": [47.0, 8.0]}, "world.goal"),
    ({"altitude": -1.0}, "world.altitude"),
    ({"colour": 1}, "world.colour"),
])
def test_bad_world_names_the_field(world, field):
    with pytest.raises(ConfigError) as ei:
        load_world(mission(world))
    assert ei.value.field == field


def test_flight_settings_from_table_and_overrides():
    s = load_flight_settings(mission(flight={"rate_hz": 25.0, "failsafe": "land"}))
    assert s.rate_hz == 25.0 and s.period == 0.04 and s.failsafe == "land"
    assert load_flight_settings(mission(), rate_hz=100.0).rate_hz == 100.0
    with pytest.raises(ConfigError) as ei:
        load_flight_settings(mission(flight={"failsafe": "panic"}))
    assert ei.value.field == "flight.failsafe"
    with pytest.raises(ConfigError):
        load_flight_settings(mission(flight={"rate_hz": 0.0}))


def test_vehicle_frame_from_home_maps_local_ned_into_the_plane():
    origin = frames.GeoOrigin(47.397742, 8.545594, 488.0)
    # a vehicle whose local origin is 30 m east, 40 m north and 2 m above the mission origin,
    # with its home 1 m north of that local origin (HOME_POSITION x = 1)
    lat, lon, alt = frames.enu_to_geodetic(np.array([30.0, 41.0, 2.0]), origin)
    fr = VehicleFrame.from_home(origin, lat, lon, alt, (1.0, 0.0, 0.0))
    assert np.allclose(fr.offset, (30.0, 40.0), atol=1e-6) and abs(fr.up - 2.0) < 1e-6
    p = fr.position((5.0, -3.0, -10.0))  # 5 m north, 3 m west, 10 m up in its local frame
    assert np.allclose(p, [27.0, 45.0, 12.0], atol=1e-6)
    assert np.allclose(fr.local_ned(p[:2], p[2]), [5.0, -3.0, -10.0], atol=1e-6)
    # the same from simultaneous GLOBAL_POSITION_INT / LOCAL_POSITION_NED samples
    pairs = []
    for ned in ((0.0, 0.0, 0.0), (3.0, 4.0, -5.0)):
        g = frames.ned_to_geodetic(np.array(ned) + [40.0, 30.0, -2.0], origin)
        pairs.append(((g[0], g[1], g[2]), ned))
    fr2 = VehicleFrame.from_pairs(origin, pairs)
    assert np.allclose(fr2.offset, (30.0, 40.0), atol=1e-6)
