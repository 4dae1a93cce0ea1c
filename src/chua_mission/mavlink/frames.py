"""Frame conversions: the ONE place where mission plane, NED, geodetic and MAVLink integers meet.

docs/architecture.md, 'Frames in one place'. Frames used in the project:

- mission plane: local ENU metres about the mission origin, 2-D ``(x east, y north)``;
  3-D ENU adds ``up``.
- NED: what MAVLink setpoints (SET_POSITION_TARGET_LOCAL_NED) and LOCAL_POSITION_NED use,
  ``(north, east, down)`` metres. Velocities and accelerations use the same axis swap and are
  origin free.
- geodetic: WGS84 latitude/longitude in degrees and altitude in metres (above the ellipsoid as
  far as these formulas are concerned; callers who feed AMSL altitudes get AMSL back because the
  origin's altitude is in the same datum).
- MAVLink integers: MISSION_ITEM_INT x/y and GLOBAL_POSITION_INT lat/lon in degE7 (int32),
  GLOBAL_POSITION_INT alt/relative_alt in mm, vx/vy/vz in cm/s (NED), hdg in cdeg.

Geodetic <-> local uses the exact WGS84 geodetic -> ECEF -> local tangent plane (ENU) rotation,
written here in numpy (about 40 lines) instead of adding pymap3d as a dependency: the formulas
are standard, vectorize over arrays, and the round trip is tested to far below a millimetre at
kilometre range. ECEF -> geodetic uses Bowring's method refined by Newton-free fixed-point
iterations (converged to < 1e-9 m for terrestrial heights).

Note: the tangent plane is flat, the Earth is not. Two points at the same altitude 1 km apart
differ in ENU ``up`` by about d^2/(2R) = 7.8 cm; horizontal coordinates differ from PX4's
azimuthal-equidistant local projection by about d^3/(3R^2) ~ 1e-5 m at 1 km, far below GPS noise.

Public API (arrays broadcast; the last axis holds the components)::

    enu_to_ned(v) -> ndarray            # (..., 3) or (..., 2): (e, n[, u]) -> (n, e[, -u])
    ned_to_enu(v) -> ndarray            # (..., 3) or (..., 2): (n, e[, d]) -> (e, n[, -d])
    enu_to_ned_floats(e, n, u) / ned_to_enu_floats(n, e, d) -> list  # one 3-D vector, floats
    GeoOrigin(lat_deg, lon_deg, alt_m)  # frozen dataclass, a local-frame origin
    geodetic_to_ecef(lat_deg, lon_deg, alt_m) -> ndarray (..., 3)   # metres
    ecef_to_geodetic(xyz) -> (lat_deg, lon_deg, alt_m)
    geodetic_to_enu(lat_deg, lon_deg, alt_m, origin) -> ndarray (..., 3)
    enu_to_geodetic(enu, origin) -> (lat_deg, lon_deg, alt_m)
    geodetic_to_ned(lat_deg, lon_deg, alt_m, origin) -> ndarray (..., 3)
    ned_to_geodetic(ned, origin) -> (lat_deg, lon_deg, alt_m)
    plane_to_geodetic(xy, origin, up_m=0.0) -> (lat_deg, lon_deg, alt_m)   # xy (..., 2) ENU
    geodetic_to_plane(lat_deg, lon_deg, alt_m, origin) -> ndarray (..., 2)  # (x east, y north)
    ned_between_origins(ned, src, dst) -> ndarray (..., 3)  # NED about src -> NED about dst
    deg_to_e7(deg) -> int | ndarray[int64]     # rounded, checked to fit int32 and |lat|<=90 etc.
    e7_to_deg(e7) -> float | ndarray
    GlobalPosition                     # frozen dataclass, GLOBAL_POSITION_INT in SI units
    global_position_from_msg(msg) -> GlobalPosition
    global_position_int_fields(lat_deg, lon_deg, alt_m, relative_alt_m, vel_ned, hdg_deg=None)
        -> dict of GLOBAL_POSITION_INT integer fields (without time_boot_ms)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

# WGS84 ellipsoid
WGS84_A = 6378137.0  # semi-major axis, m
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_B = WGS84_A * (1.0 - WGS84_F)  # semi-minor axis, m
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared
WGS84_EP2 = WGS84_E2 / (1.0 - WGS84_E2)  # second eccentricity squared

INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1


# ---------------------------------------------------------------------------------------------
# ENU <-> NED (axis swap, origin free)


_SWAP3 = [1, 0, 2]
_FLIP3 = np.array([1.0, 1.0, -1.0])


def enu_to_ned(v: ArrayLike) -> NDArray[np.float64]:
    """(east, north[, up]) -> (north, east[, down]) along the last axis; 2-D or 3-D vectors."""
    a = np.asarray(v, dtype=float)
    if a.shape[-1] == 2:
        return a[..., [1, 0]]
    if a.shape[-1] == 3:
        return a[..., _SWAP3] * _FLIP3  # one gather and one product (a stack costs 3x)
    raise ValueError(f"last axis has {a.shape[-1]} components: must be 2 or 3")


def ned_to_enu(v: ArrayLike) -> NDArray[np.float64]:
    """(north, east[, down]) -> (east, north[, up]) along the last axis; 2-D or 3-D vectors."""
    # the swap is an involution; only the sign of the third axis flips both ways
    return enu_to_ned(v)


def enu_to_ned_floats(east: float, north: float, up: float) -> list[float]:
    """:func:`enu_to_ned` of one 3-D vector in plain floats, the same numbers to the last bit
    (the same swap, and the third axis times -1.0 as ``_FLIP3`` has it: tested against the
    arrays), for per-vehicle hot paths where an array per vector costs more than the swap."""
    return [north, east, up * -1.0]


def ned_to_enu_floats(north: float, east: float, down: float) -> list[float]:
    """:func:`ned_to_enu` of one 3-D vector in plain floats (the swap is an involution:
    :func:`enu_to_ned_floats`'s rule)."""
    return enu_to_ned_floats(north, east, down)


G0 = 9.80665  # m/s^2, standard gravity


def tilt_acceleration_ned(roll: float, pitch: float, yaw: float) -> tuple[float, float]:
    """The horizontal acceleration (north, east), m/s^2, that a multicopter's thrust gives at
    ATTITUDE ``roll``, ``pitch``, ``yaw`` (rad, ZYX) when it holds its altitude: the thrust
    axis -z_body rotated into NED and scaled to carry g, ``(-g tan pitch, g tan roll / cos
    pitch)`` in the yaw-rotated frame."""
    fwd = -G0 * math.tan(pitch)
    right = G0 * math.tan(roll) / math.cos(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return fwd * cy - right * sy, fwd * sy + right * cy


def tilt_acceleration_limit(tilt_deg: float) -> float:
    """The largest horizontal acceleration, m/s^2, a multicopter holding its altitude gets from
    its thrust tilted by at most ``tilt_deg`` from the vertical: g tan(tilt)."""
    return G0 * math.tan(math.radians(tilt_deg))


# ---------------------------------------------------------------------------------------------
# geodetic <-> ECEF <-> local tangent plane


@dataclass(frozen=True)
class GeoOrigin:
    """Origin of a local tangent frame: WGS84 latitude, longitude (deg) and altitude (m)."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lat_deg) and -90.0 <= self.lat_deg <= 90.0):
            raise ValueError(f"lat_deg = {self.lat_deg!r}: must be in [-90, 90]")
        if not (math.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"lon_deg = {self.lon_deg!r}: must be in [-180, 180]")
        if not math.isfinite(self.alt_m):
            raise ValueError(f"alt_m = {self.alt_m!r}: must be finite")

    def ecef(self) -> NDArray[np.float64]:
        return geodetic_to_ecef(self.lat_deg, self.lon_deg, self.alt_m)

    def rotation(self) -> NDArray[np.float64]:
        """3x3 matrix R with enu = R @ (ecef - ecef_origin)."""
        phi = math.radians(self.lat_deg)
        lam = math.radians(self.lon_deg)
        sp, cp, sl, cl = math.sin(phi), math.cos(phi), math.sin(lam), math.cos(lam)
        return np.array(
            [
                [-sl, cl, 0.0],
                [-sp * cl, -sp * sl, cp],
                [cp * cl, cp * sl, sp],
            ]
        )


def geodetic_to_ecef(
    lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike
) -> NDArray[np.float64]:
    """WGS84 geodetic (deg, deg, m) -> ECEF (m), shape (..., 3)."""
    phi = np.radians(np.asarray(lat_deg, dtype=float))
    lam = np.radians(np.asarray(lon_deg, dtype=float))
    h = np.asarray(alt_m, dtype=float)
    sp = np.sin(phi)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * sp * sp)  # prime vertical radius of curvature
    x = (n + h) * np.cos(phi) * np.cos(lam)
    y = (n + h) * np.cos(phi) * np.sin(lam)
    z = (n * (1.0 - WGS84_E2) + h) * sp
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def ecef_to_geodetic(xyz: ArrayLike) -> tuple[Any, Any, Any]:
    """ECEF (m), shape (..., 3) -> WGS84 (lat_deg, lon_deg, alt_m), each of shape (...)."""
    a = np.asarray(xyz, dtype=float)
    x, y, z = a[..., 0], a[..., 1], a[..., 2]
    lam = np.arctan2(y, x)
    p = np.hypot(x, y)
    # Bowring's initial parametric latitude, then fixed-point refinement of the geodetic one
    beta = np.arctan2(z * WGS84_A, p * WGS84_B)
    phi = np.arctan2(
        z + WGS84_EP2 * WGS84_B * np.sin(beta) ** 3, p - WGS84_E2 * WGS84_A * np.cos(beta) ** 3
    )
    for _ in range(3):
        beta = np.arctan2((1.0 - WGS84_F) * np.sin(phi), np.cos(phi))
        phi = np.arctan2(
            z + WGS84_EP2 * WGS84_B * np.sin(beta) ** 3,
            p - WGS84_E2 * WGS84_A * np.cos(beta) ** 3,
        )
    sp = np.sin(phi)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * sp * sp)
    cp = np.cos(phi)
    # altitude: stable form valid at all latitudes
    h = p * cp + z * sp - WGS84_A * WGS84_A / n
    return _scalar(np.degrees(phi)), _scalar(np.degrees(lam)), _scalar(h)


def geodetic_to_enu(
    lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike, origin: GeoOrigin
) -> NDArray[np.float64]:
    """WGS84 geodetic -> local ENU (m) about ``origin``, shape (..., 3)."""
    d = geodetic_to_ecef(lat_deg, lon_deg, alt_m) - origin.ecef()
    return d @ origin.rotation().T


def enu_to_geodetic(enu: ArrayLike, origin: GeoOrigin) -> tuple[Any, Any, Any]:
    """Local ENU (m) about ``origin``, shape (..., 3) -> WGS84 (lat_deg, lon_deg, alt_m)."""
    e = np.asarray(enu, dtype=float)
    if e.shape[-1] != 3:
        raise ValueError(f"enu last axis has {e.shape[-1]} components: must be 3")
    return ecef_to_geodetic(e @ origin.rotation() + origin.ecef())


def geodetic_to_ned(
    lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike, origin: GeoOrigin
) -> NDArray[np.float64]:
    """WGS84 geodetic -> local NED (m) about ``origin``, shape (..., 3)."""
    return enu_to_ned(geodetic_to_enu(lat_deg, lon_deg, alt_m, origin))


def ned_to_geodetic(ned: ArrayLike, origin: GeoOrigin) -> tuple[Any, Any, Any]:
    """Local NED (m) about ``origin``, shape (..., 3) -> WGS84 (lat_deg, lon_deg, alt_m)."""
    return enu_to_geodetic(ned_to_enu(ned), origin)


def plane_to_geodetic(
    xy: ArrayLike, origin: GeoOrigin, up_m: ArrayLike = 0.0
) -> tuple[Any, Any, Any]:
    """Mission plane (x east, y north) m, shape (..., 2), at height ``up_m`` above the origin's
    tangent plane -> WGS84 (lat_deg, lon_deg, alt_m)."""
    p = np.asarray(xy, dtype=float)
    if p.shape[-1] != 2:
        raise ValueError(f"xy last axis has {p.shape[-1]} components: must be 2")
    up = np.broadcast_to(np.asarray(up_m, dtype=float), p.shape[:-1])
    return enu_to_geodetic(np.concatenate([p, up[..., None]], axis=-1), origin)


def geodetic_to_plane(
    lat_deg: ArrayLike, lon_deg: ArrayLike, alt_m: ArrayLike, origin: GeoOrigin
) -> NDArray[np.float64]:
    """WGS84 geodetic -> mission plane (x east, y north) m, shape (..., 2) (ENU up dropped)."""
    return geodetic_to_enu(lat_deg, lon_deg, alt_m, origin)[..., :2]


def ned_between_origins(ned: ArrayLike, src: GeoOrigin, dst: GeoOrigin) -> NDArray[np.float64]:
    """A local NED position about ``src`` (e.g. a vehicle's home / EKF origin) re-expressed as
    local NED about ``dst`` (e.g. the mission origin), exactly through WGS84; shape (..., 3)."""
    lat, lon, alt = ned_to_geodetic(ned, src)
    return geodetic_to_ned(lat, lon, alt, dst)


def _scalar(a: NDArray[np.float64]) -> Any:
    return float(a) if np.ndim(a) == 0 else a


# ---------------------------------------------------------------------------------------------
# MAVLink integer encodings


def deg_to_e7(deg: ArrayLike) -> Any:
    """Degrees -> degE7 integers (MISSION_ITEM_INT x/y, GLOBAL_POSITION_INT lat/lon), rounded.

    Raises ValueError if a value is not finite or does not fit int32 (|deg| <= 214.7483647).
    """
    a = np.asarray(deg, dtype=float)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"deg = {deg!r}: must be finite")
    e7 = np.rint(a * 1e7)
    if np.any(e7 < INT32_MIN) or np.any(e7 > INT32_MAX):
        raise ValueError(f"deg = {deg!r}: degE7 must fit int32")
    out = e7.astype(np.int64)
    return int(out) if out.ndim == 0 else out


def e7_to_deg(e7: ArrayLike) -> Any:
    """degE7 integers -> degrees (float)."""
    a = np.asarray(e7, dtype=np.float64) * 1e-7
    return float(a) if a.ndim == 0 else a


@dataclass(frozen=True)
class GlobalPosition:
    """GLOBAL_POSITION_INT in SI units.

    lat_deg, lon_deg: WGS84 degrees. alt_m: altitude (MSL), m. relative_alt_m: above home, m.
    vel_ned: (vn, ve, vd) ground velocity, m/s. hdg_deg: heading 0..360 deg or None if unknown.
    time_boot_ms: as received.
    """

    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_m: float
    relative_alt_m: float
    vel_ned: tuple[float, float, float]
    hdg_deg: float | None


def global_position_from_msg(msg: Any) -> GlobalPosition:
    """Decode a GLOBAL_POSITION_INT message (degE7, mm, cm/s, cdeg) into SI units."""
    hdg = None if msg.hdg == 65535 else msg.hdg / 100.0
    return GlobalPosition(
        time_boot_ms=int(msg.time_boot_ms),
        lat_deg=msg.lat * 1e-7,
        lon_deg=msg.lon * 1e-7,
        alt_m=msg.alt * 1e-3,
        relative_alt_m=msg.relative_alt * 1e-3,
        vel_ned=(msg.vx * 1e-2, msg.vy * 1e-2, msg.vz * 1e-2),
        hdg_deg=hdg,
    )


def _int16_cms(v: float, name: str) -> int:
    i = int(round(v * 100.0))
    if not -32768 <= i <= 32767:
        raise ValueError(f"{name} = {v!r} m/s: must fit int16 in cm/s (|v| <= 327.67 m/s)")
    return i


def _int32_mm(v: float, name: str) -> int:
    if not math.isfinite(v):
        raise ValueError(f"{name} = {v!r}: must be finite")
    i = int(round(v * 1000.0))
    if not INT32_MIN <= i <= INT32_MAX:
        raise ValueError(f"{name} = {v!r} m: must fit int32 in mm")
    return i


def global_position_int_fields(
    lat_deg: float,
    lon_deg: float,
    alt_m: float,
    relative_alt_m: float,
    vel_ned: ArrayLike,
    hdg_deg: float | None = None,
) -> dict[str, int]:
    """SI -> GLOBAL_POSITION_INT integer fields (lat, lon, alt, relative_alt, vx, vy, vz, hdg).

    vel_ned: (vn, ve, vd) m/s. hdg_deg None -> 65535 (unknown). time_boot_ms is the caller's.
    """
    v = np.asarray(vel_ned, dtype=float).reshape(3)
    hdg = 65535 if hdg_deg is None else int(round((hdg_deg % 360.0) * 100.0)) % 36000
    return {
        "lat": deg_to_e7(lat_deg),
        "lon": deg_to_e7(lon_deg),
        "alt": _int32_mm(alt_m, "alt_m"),
        "relative_alt": _int32_mm(relative_alt_m, "relative_alt_m"),
        "vx": _int16_cms(v[0], "vn"),
        "vy": _int16_cms(v[1], "ve"),
        "vz": _int16_cms(v[2], "vd"),
        "hdg": hdg,
    }
