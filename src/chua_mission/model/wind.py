"""Wind: a steady mean wind plus seeded turbulence, and the drag through which it acts.

A mission's optional ``[wind]`` table (read by :func:`load_wind`)::

    [wind]
    speed_m_s = 3.0          # mean wind speed, m/s
    from_deg = 60.0          # direction the wind comes FROM, degrees clockwise from north
    turbulence_m_s = 1.0     # turbulence intensity: standard deviation of each horizontal
                             # gust component, m/s (0: steady wind)
    seed = 1                 # turbulence seed
    shared = true            # every vehicle feels the same gusts (false: each its own,
                             # seeded with seed + its system id)
    length_m = 0.0           # turbulence length scale, m; 0: Dryden's low-altitude scale at
                             # the transit altitude

Turbulence model: the Dryden model's horizontal components (MIL-F-8785C low altitude),
approximated per axis by a first-order Gauss-Markov process with the Dryden length scale and
airspeed: correlation time ``tau = L / V`` with ``V`` the mean wind speed (the airspeed of a
vehicle holding in it; at least 1 m/s) and ``L = h / (0.177 + 0.000823 h)^1.2`` (h and L in
feet, h clamped to 10..1000 ft), the same for the along-wind and the cross-wind component.
It has Dryden's variance and correlation time but a first-order spectrum for the cross-wind
component too (Dryden's lateral spectrum is of second order). A formation a few metres across
flies well inside one gust (L is 67 m at 10 m), so by default every vehicle feels the same
gusts (``shared``); independent gusts per vehicle are the other extreme. Exact discretization at the
step dt: ``x+ = phi x + sigma sqrt(1 - phi^2) n``, ``phi = exp(-dt / tau)``, n standard normal;
each process starts from its stationary distribution. The vertical axis is not modelled.

Drag: the vehicle's identified response (:mod:`chua_mission.model.response`) already holds
its still-air drag; wind changes the drag to that of the velocity relative to the air. With the
profile's linear and quadratic airframe drag ``c`` (1/s, ``[emulator] air_drag_per_s``) and
``k`` (1/m, ``air_drag_per_m``) the wind adds

    d = c w + k (|v| v - |v - w| (v - w))          (m/s^2, horizontal)

to the vehicle's acceleration (the drag -c (v - w) - k |v - w| (v - w) less its still-air
value): ``c w + k |w| w`` for a vehicle at rest, exactly 0 in still air (so a flight in still
air is the same as without this module, to the last digit).

Plain Python floats, like the emulator's dynamics: one vehicle's two axes are too small for numpy.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import Any

from chua_mission.errors import ConfigError
from chua_mission.tomlfields import Table

FT = 0.3048  # m
MIN_AIRSPEED_M_S = 1.0  # m/s, the Dryden airspeed below which tau stops growing
GUST_ALTITUDE_M = 10.0  # m, the altitude an emulated vehicle's scale assumes at least (one
# starting on the ground will fly)


def dryden_length_m(altitude_m: float) -> float:
    """Dryden low-altitude horizontal turbulence length scale (m) at ``altitude_m`` above ground."""
    h = min(max(altitude_m / FT, 10.0), 1000.0)  # ft
    return h / (0.177 + 0.000823 * h) ** 1.2 * FT


@dataclass(frozen=True)
class Wind:
    """Mean wind and turbulence intensity (SI units)."""

    speed_m_s: float = 0.0
    from_deg: float = 0.0
    turbulence_m_s: float = 0.0
    seed: int = 1
    length_m: float = 0.0  # 0: Dryden's scale at the altitude the vehicle flies
    shared: bool = True  # every vehicle the same gusts; False: vehicle i seeded seed + i

    def vehicle_seed(self, system_id: int) -> int:
        """The turbulence seed of the vehicle with this system id."""
        return self.seed if self.shared else self.seed + system_id

    @property
    def calm(self) -> bool:
        return self.speed_m_s == 0.0 and self.turbulence_m_s == 0.0

    def mean_ned(self) -> tuple[float, float]:
        """The mean wind's velocity (north, east), m/s: it blows towards from_deg + 180."""
        a = math.radians(self.from_deg)
        return -self.speed_m_s * math.cos(a), -self.speed_m_s * math.sin(a)

    def correlation_time_s(self, altitude_m: float) -> float:
        """Gust correlation time tau = L / V (s)."""
        length = self.length_m if self.length_m > 0 else dryden_length_m(altitude_m)
        return length / max(self.speed_m_s, MIN_AIRSPEED_M_S)

    def describe(self) -> str:
        """``3 m/s from 60 deg, 1 m/s turbulence`` (for messages)."""
        text = f"{self.speed_m_s:g} m/s from {self.from_deg:g} deg"
        if self.turbulence_m_s > 0:
            text += f", {self.turbulence_m_s:g} m/s turbulence"
        return text


CALM = Wind()


class GaussMarkov:
    """Two independent first-order Gauss-Markov processes of standard deviation ``sigma`` and
    correlation time ``tau`` (s), drawn from ``rng`` (exact discretization, module docstring);
    ``x`` is the state, ``step(dt)`` advances it by dt s (dt may vary)."""

    __slots__ = ("sigma", "tau", "rng", "x")

    def __init__(self, sigma: float, tau: float, rng: random.Random,
                 x: list[float] | None = None):
        self.sigma, self.tau, self.rng = sigma, tau, rng
        self.x = [0.0, 0.0] if x is None else x

    def step(self, dt: float) -> list[float]:
        phi = math.exp(-dt / self.tau)
        q = self.sigma * math.sqrt(max(1.0 - phi * phi, 0.0))
        x, g = self.x, self.rng.gauss
        x[0] = phi * x[0] + q * g(0.0, 1.0)
        x[1] = phi * x[1] + q * g(0.0, 1.0)
        return x


class Gusts:
    """The wind one vehicle feels, stepped once per period (module docstring).

    ``step(dt)`` advances the turbulence by dt s and returns the wind velocity (north, east),
    m/s: the mean plus the along-wind and cross-wind gusts rotated into NED.
    """

    __slots__ = ("wind", "process", "mean", "along")

    def __init__(self, wind: Wind, altitude_m: float, seed: int):
        self.wind = wind
        s = wind.turbulence_m_s
        rng = random.Random(seed)
        start = [rng.gauss(0.0, s), rng.gauss(0.0, s)] if s > 0 else [0.0, 0.0]  # stationary
        self.process = GaussMarkov(s, wind.correlation_time_s(altitude_m), rng, start)
        self.mean = wind.mean_ned()
        a = math.radians(wind.from_deg)
        self.along = (-math.cos(a), -math.sin(a))  # unit vector the wind blows towards

    @property
    def x(self) -> list[float]:
        """The along-wind and cross-wind gusts, m/s."""
        return self.process.x

    def step(self, dt: float) -> tuple[float, float]:
        x = self.process.step(dt) if self.wind.turbulence_m_s > 0 else self.process.x
        un, ue = self.along
        # along-wind gust x[0] on (un, ue), cross-wind gust x[1] on (-ue, un)
        return (self.mean[0] + x[0] * un - x[1] * ue, self.mean[1] + x[0] * ue + x[1] * un)


def airframe_drag(c: float, k: float, rn: float, re: float) -> tuple[float, float]:
    """The whole airframe drag (north, east), m/s^2, at velocity (rn, re) relative to the
    air: -c r - k |r| r (what a multicopter's thrust carries at steady velocity, so what it
    leans for; the emulator's ATTITUDE)."""
    f = c + k * math.hypot(rn, re)
    return -f * rn, -f * re


def drag_disturbance(c: float, k: float, v: list[float] | tuple[float, ...],
                     w: tuple[float, float]) -> tuple[float, float]:
    """Acceleration (north, east) m/s^2 the wind w adds to a vehicle at velocity v through
    linear drag c (1/s) and quadratic drag k (1/m): c w + k (|v| v - |v - w| (v - w)), i.e.
    airframe_drag(v - w) - airframe_drag(v) written out (the emulator steps it every period).
    Plain floats or numpy arrays alike (the check's ensembles, :class:`EnsembleWind`)."""
    vn, ve = v[0], v[1]
    dn, de = c * w[0], c * w[1]
    if k == 0.0:
        return dn, de
    rn, re = vn - w[0], ve - w[1]
    sv, sr = (vn * vn + ve * ve) ** 0.5, (rn * rn + re * re) ** 0.5
    return dn + k * (sv * vn - sr * rn), de + k * (sv * ve - sr * re)


class EnsembleWind:
    """The wind's push on the followers of an ensemble of trials (the check's sampled-data
    runs): one :class:`Gusts` per trial (``shared``: every follower of a trial in the same
    gusts; else one per follower), seeded ``wind.seed + j`` for the j-th process, stepped once
    per period; ``push(w)`` is :func:`drag_disturbance` at the followers' velocities ``w``
    (trials, ..., 2), m/s^2 of the same shape."""

    def __init__(self, wind: Wind, c: float, k: float, shape: tuple[int, ...],
                 altitude_m: float, seed_offset: int = 0):
        self.c, self.k, self.shape = c, k, shape
        n = shape[0] if wind.shared else int(math.prod(shape))
        self.gusts = [Gusts(wind, altitude_m, wind.seed + seed_offset + j) for j in range(n)]
        self.air = [list(g.step(0.0)) for g in self.gusts]  # the stationary start

    def step(self, dt: float) -> None:
        self.air = [list(g.step(dt)) for g in self.gusts]

    def push(self, w):
        import numpy as np

        air = np.array(self.air).reshape(
            (self.shape[0],) + (1,) * (len(self.shape) - 1) + (2,)
            if len(self.air) == self.shape[0] else self.shape + (2,))
        dn, de = drag_disturbance(self.c, self.k, (w[..., 0], w[..., 1]),
                                  (air[..., 0], air[..., 1]))
        return np.stack(np.broadcast_arrays(dn, de), axis=-1)


@dataclass(frozen=True)
class DragFit:
    """Linear and quadratic airframe drag fitted to leans measured at steady air-relative
    velocities (:func:`fit_drag`)."""

    per_s: float  # c, 1/s
    per_m: float  # k, 1/m
    rms_m_s2: float  # RMS of the fit's residual over the windows' two axes, m/s^2
    airspeeds_m_s: tuple[float, ...]  # |r| of each window


def fit_drag(windows: list[tuple[float, float, float, float]], turbulence_m_s: float = 0.0
             ) -> DragFit:
    """Fit c (1/s) and k (1/m) of the drag law of :func:`drag_disturbance` to ``windows``,
    each (r_n, r_e, a_n, a_e): a vehicle's mean velocity relative to the mean air r = v - w
    (m/s) over a window at steady velocity and the mean horizontal acceleration its thrust
    gave there (m/s^2; the lean, ``frames.tilt_acceleration_ned``). At steady velocity the
    thrust carries the drag: a = -airframe_drag(r) = c r + k |r| r. In turbulence of
    standard deviation s per axis the window's mean of |r + g| (r + g) over the gusts g
    is, to second order, r (|r| + 1.5 s^2 / |r|) (the 2-D Laplacian of |r| r is 3 r / |r|):
    the quadratic basis takes that. Least squares over both axes of every window, c and k at
    least 0; it needs two windows at different nonzero airspeeds (else :class:`ValueError`).
    """
    s2 = 1.5 * turbulence_m_s ** 2
    rows, rhs, speeds = [], [], []
    for rn, re, an, ae in windows:
        sp = math.hypot(rn, re)
        speeds.append(sp)
        q = sp + s2 / sp if sp > 1e-6 else 0.0
        rows += [(rn, q * rn), (re, q * re)]
        rhs += [an, ae]
    nonzero = sorted(x for x in speeds if x > 0.3)
    if len(nonzero) < 2 or nonzero[-1] - nonzero[0] < 0.5:
        raise ValueError("the drag fit needs windows at two or more airspeeds 0.5 m/s apart "
                         f"(got {', '.join(f'{x:.2f}' for x in speeds)} m/s)")

    def solve(cols: tuple[int, ...]) -> list[float]:
        m = [[r[j] for j in cols] for r in rows]
        ata = [[sum(a[i] * a[j] for a in m) for j in range(len(cols))] for i in range(len(cols))]
        atb = [sum(a[i] * b for a, b in zip(m, rhs, strict=True)) for i in range(len(cols))]
        if len(cols) == 1:
            return [atb[0] / ata[0][0]]
        det = ata[0][0] * ata[1][1] - ata[0][1] * ata[1][0]
        return [(ata[1][1] * atb[0] - ata[0][1] * atb[1]) / det,
                (ata[0][0] * atb[1] - ata[1][0] * atb[0]) / det]

    c, k = solve((0, 1))
    if c < 0 or k < 0:  # the nonnegative least squares: the better of the one-term fits
        best = None
        for j in (0, 1):
            x = max(solve((j,))[0], 0.0)
            cand = (x, 0.0) if j == 0 else (0.0, x)
            err = sum((cand[0] * r[0] + cand[1] * r[1] - b) ** 2 for r, b in zip(rows, rhs,
                                                                              strict=True))
            if best is None or err < best[0]:
                best = (err, cand)
        c, k = best[1]
    res = [c * r[0] + k * r[1] - b for r, b in zip(rows, rhs, strict=True)]
    return DragFit(c, k, math.sqrt(sum(x * x for x in res) / len(res)), tuple(speeds))


def wind_from_table(t: Table) -> Wind:
    """A :class:`Wind` from a ``[wind]`` table (every failure names the field and the rule)."""
    t.reject_unknown({"speed_m_s", "from_deg", "turbulence_m_s", "seed", "length_m", "shared"})
    return Wind(speed_m_s=t.float("speed_m_s", 0.0, ge=0),
                from_deg=t.float("from_deg", 0.0, ge=0, le=360),
                turbulence_m_s=t.float("turbulence_m_s", 0.0, ge=0),
                seed=t.int("seed", 1, ge=0),
                length_m=t.float("length_m", 0.0, ge=0),
                shared=t.bool("shared", True))


WIND_SYNTAX = "SPEED,FROM_DEG[,TURBULENCE[,SEED]] (m/s, degrees the wind comes from, m/s)"


def parse_wind(text: str, field: str = "--wind") -> Wind:
    """``"3,60,1"`` -> 3 m/s from 60 deg with 1 m/s turbulence (a command-line wind)."""
    parts = text.split(",")
    if not 2 <= len(parts) <= 4:
        raise ConfigError(field, text, f"must be {WIND_SYNTAX}")
    try:
        nums = [float(x) for x in parts]
    except ValueError:
        raise ConfigError(field, text, f"must be {WIND_SYNTAX}") from None
    data: dict[str, Any] = dict(zip(("speed_m_s", "from_deg", "turbulence_m_s"), nums[:3],
                                    strict=False))
    if len(nums) == 4:
        if not nums[3].is_integer():
            raise ConfigError(field, text, "SEED must be an integer")
        data["seed"] = int(nums[3])
    try:
        return wind_from_table(Table(data, "wind"))
    except ConfigError as exc:
        raise ConfigError(field, text, f"{exc.field} {exc.rule}") from None


def load_wind(mission: Any) -> Wind:
    """The mission's ``[wind]`` table (extension table), or calm air without one."""
    data = mission.extensions.get("wind")
    if data is None:
        return CALM
    return wind_from_table(Table(data, "wind", mission.source))
