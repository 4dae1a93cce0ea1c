"""Frame conversions round trip (docs/architecture.md, 'Frames in one place')."""

from __future__ import annotations

import numpy as np
import pytest

from chua_mission.mavlink import frames as fr
from chua_mission.mavlink.dialect import mavlink

ORIGIN = fr.GeoOrigin(47.397742, 8.545594, 488.0)  # PX4 SITL default home (Zurich)


def test_enu_ned_swap() -> None:
    assert fr.enu_to_ned([1.0, 2.0, 3.0]).tolist() == [2.0, 1.0, -3.0]
    assert fr.ned_to_enu([2.0, 1.0, -3.0]).tolist() == [1.0, 2.0, 3.0]
    assert fr.enu_to_ned([1.0, 2.0]).tolist() == [2.0, 1.0]
    rng = np.random.default_rng(1)
    v = rng.normal(size=(7, 5, 3))  # (trials, agents, 3)
    np.testing.assert_array_equal(fr.ned_to_enu(fr.enu_to_ned(v)), v)
    with pytest.raises(ValueError):
        fr.enu_to_ned([1.0, 2.0, 3.0, 4.0])


def test_known_ecef_values() -> None:
    # equator / prime meridian on the ellipsoid, and the north pole
    np.testing.assert_allclose(fr.geodetic_to_ecef(0.0, 0.0, 0.0), [fr.WGS84_A, 0.0, 0.0])
    np.testing.assert_allclose(
        fr.geodetic_to_ecef(90.0, 0.0, 0.0), [0.0, 0.0, fr.WGS84_B], atol=1e-6
    )
    lat, lon, alt = fr.ecef_to_geodetic([0.0, fr.WGS84_A + 100.0, 0.0])
    assert lat == pytest.approx(0.0, abs=1e-12) and lon == pytest.approx(90.0)
    assert alt == pytest.approx(100.0, abs=1e-6)


def test_enu_axes_point_east_north_up() -> None:
    # 1e-4 deg north is about 11.1 m north and nothing east
    e = fr.geodetic_to_enu(ORIGIN.lat_deg + 1e-4, ORIGIN.lon_deg, ORIGIN.alt_m, ORIGIN)
    assert e[1] == pytest.approx(11.12, abs=0.01) and abs(e[0]) < 1e-6
    e = fr.geodetic_to_enu(ORIGIN.lat_deg, ORIGIN.lon_deg + 1e-4, ORIGIN.alt_m, ORIGIN)
    assert e[0] == pytest.approx(7.5496, abs=0.001) and abs(e[1]) < 1e-3
    e = fr.geodetic_to_enu(ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m + 5.0, ORIGIN)
    np.testing.assert_allclose(e, [0.0, 0.0, 5.0], atol=1e-9)
    n = fr.geodetic_to_ned(ORIGIN.lat_deg + 1e-4, ORIGIN.lon_deg, ORIGIN.alt_m, ORIGIN)
    assert n[0] == pytest.approx(11.12, abs=0.01)


@pytest.mark.parametrize(
    "origin",
    [
        ORIGIN,
        fr.GeoOrigin(-33.9, 151.2, 10.0),
        fr.GeoOrigin(0.0, 179.999, 0.0),
        fr.GeoOrigin(89.5, -45, 3000),
    ],
)
def test_round_trip_sub_millimetre_at_1km(origin: fr.GeoOrigin) -> None:
    rng = np.random.default_rng(7)
    enu = rng.uniform(-1000.0, 1000.0, size=(200, 3))  # (points, 3)
    enu[:, 2] = rng.uniform(-50.0, 150.0, size=200)
    lat, lon, alt = fr.enu_to_geodetic(enu, origin)
    back = fr.geodetic_to_enu(lat, lon, alt, origin)
    assert np.max(np.abs(back - enu)) < 1e-6  # far below a millimetre
    ned = fr.enu_to_ned(enu)
    lat2, lon2, alt2 = fr.ned_to_geodetic(ned, origin)
    np.testing.assert_allclose(fr.geodetic_to_ned(lat2, lon2, alt2, origin), ned, atol=1e-6)


def test_plane_round_trip_and_distance() -> None:
    xy = np.array([[1000.0, 0.0], [0.0, 1000.0], [-700.0, 700.0]])  # (points, 2)
    lat, lon, alt = fr.plane_to_geodetic(xy, ORIGIN)
    np.testing.assert_allclose(fr.geodetic_to_plane(lat, lon, alt, ORIGIN), xy, atol=1e-6)
    # the tangent plane drops below the sphere: alt rises by about d^2/(2R) = 7.8 cm at 1 km
    assert alt[0] - ORIGIN.alt_m == pytest.approx(0.0785, abs=0.002)


def test_degE7_round_trip_and_limits() -> None:
    assert fr.deg_to_e7(47.3977420) == 473977420
    assert fr.deg_to_e7(-122.0840575) == -1220840575
    assert fr.e7_to_deg(473977420) == pytest.approx(47.397742, abs=1e-12)
    rng = np.random.default_rng(3)
    deg = rng.uniform(-180, 180, 1000)
    back = fr.e7_to_deg(fr.deg_to_e7(deg))
    assert np.max(np.abs(back - deg)) <= 0.5e-7 + 1e-15
    for bad in (float("nan"), 215.0, float("inf")):
        with pytest.raises(ValueError):
            fr.deg_to_e7(bad)


def test_degE7_position_error_at_1km_is_below_1cm() -> None:
    rng = np.random.default_rng(5)
    enu = np.column_stack([rng.uniform(-1000, 1000, (100, 2)), np.zeros(100)])
    lat, lon, alt = fr.enu_to_geodetic(enu, ORIGIN)
    back = fr.geodetic_to_enu(
        fr.e7_to_deg(fr.deg_to_e7(lat)), fr.e7_to_deg(fr.deg_to_e7(lon)), alt, ORIGIN
    )
    # degE7 quantum is 1.1 cm in latitude: the error is at most half of it per axis
    assert np.max(np.abs(back[:, :2] - enu[:, :2])) < 0.0056


def test_global_position_int_round_trip_through_the_wire() -> None:
    fields = fr.global_position_int_fields(
        47.3977421, 8.5455941, 500.123, 12.3456, [1.234, -0.5, 0.25], hdg_deg=359.996
    )
    assert fields["hdg"] == 0  # wraps 36000 -> 0
    codec = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    buf = codec.global_position_int_encode(time_boot_ms=1000, **fields).pack(codec)
    (msg,) = mavlink.MAVLink(None).parse_buffer(buf)
    gp = fr.global_position_from_msg(msg)
    assert gp.lat_deg == pytest.approx(47.3977421, abs=1e-9)
    assert gp.lon_deg == pytest.approx(8.5455941, abs=1e-9)
    assert gp.alt_m == pytest.approx(500.123, abs=1e-9)
    assert gp.relative_alt_m == pytest.approx(12.346, abs=1e-9)  # mm rounding
    assert gp.vel_ned == pytest.approx((1.23, -0.5, 0.25))
    assert gp.time_boot_ms == 1000
    none_hdg = fr.global_position_int_fields(0, 0, 0, 0, [0, 0, 0])
    assert none_hdg["hdg"] == 65535
    with pytest.raises(ValueError, match="vn"):
        fr.global_position_int_fields(0, 0, 0, 0, [400.0, 0, 0])


def test_origin_validation() -> None:
    with pytest.raises(ValueError, match="lat_deg"):
        fr.GeoOrigin(91.0, 0.0)
    with pytest.raises(ValueError, match="lon_deg"):
        fr.GeoOrigin(0.0, float("nan"))


def test_ned_between_origins() -> None:
    home = fr.GeoOrigin(47.3980, 8.5460, 490.0)  # a vehicle's home, ~40 m from ORIGIN
    ned_home = np.array([[10.0, -5.0, -20.0], [0.0, 0.0, 0.0]])  # (points, 3)
    ned_mission = fr.ned_between_origins(ned_home, home, ORIGIN)
    offset = fr.geodetic_to_ned(home.lat_deg, home.lon_deg, home.alt_m, ORIGIN)
    np.testing.assert_allclose(ned_mission[1], offset, atol=1e-9)
    np.testing.assert_allclose(ned_mission[0], offset + ned_home[0], atol=1e-3)  # ~flat at 40 m
    back = fr.ned_between_origins(ned_mission, ORIGIN, home)
    np.testing.assert_allclose(back, ned_home, atol=1e-6)
