"""Mission files (TOML) -> frozen, validated :class:`Mission` objects.

A mission describes one swarm and one transit: the clusters, the leader and follower graphs
(edge lists with weights), the anchors, the offsets, the gains, the oscillator, the schedule,
the route and destination area, the integration grid, the recipe of random trials and,
optionally, explicit initial conditions for one reproducible run. ``missions/paper-30.toml`` is
the paper's Section V / Table II.

Coordinates are the mission plane: local ENU metres (x east, y north) about the mission origin;
the paper puts the goal at the origin. Nodes are numbered from 1 in the file (leader 1
generates the reference) and from 0 in the objects.

Every rule of the paper that the analysis needs is checked when a :class:`Mission` is built
(from a file or in code): Assumption 1 via Lemma 1 (connected leader graph; an anchored follower
in every component of the follower graph), 0 <= kappa < 1, v0 > 0, B1 > 0, T_s > 0, every gain
> 0, D > R_A > 0, dt > 0, T > 0, and the RK4 step dt inside RK4's stability region for the
eigenvalues of the leader and follower loops (model/rk4.py). Failures raise
:class:`~chua_mission.errors.ConfigError` naming field, value and rule. If eq:geom
(R_geom < R_A) fails, a :class:`UserWarning` gives the numbers: the mission may still be
simulated, but containment is not guaranteed.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from chua_mission.errors import ConfigError
from chua_mission.model.formation import r_geom, ring_offsets
from chua_mission.model.graphs import (
    Graph,
    follower_matrices,
    lambda_min,
    leader_matrix,
    unanchored_components,
)
from chua_mission.model.laws import Gains
from chua_mission.model.oscillator import ChuaParams
from chua_mission.model.rk4 import (
    RK4_REAL_LIMIT,
    follower_eigenvalues,
    leader_eigenvalues,
    max_stable_step,
    rk4_factor,
)
from chua_mission.model.schedule import (
    BRAKE_SHAPES,
    START_SHAPES,
    RateParams,
    brake_distance_for_deceleration,
    start_time_for_acceleration,
    windows,
)
from chua_mission.tomlfields import Table, load_toml

# Top-level tables this module reads.
MODEL_TABLES: tuple[str, ...] = ("mission", "swarm", "leaders", "followers", "gains",
                                 "oscillator", "schedule", "route", "integration", "trials",
                                 "initial")
# Top-level tables other layers read (e.g. the flight runner's "flight"/"world": goal
# latitude/longitude, altitude). They are accepted and kept raw in Mission.extensions; add a
# name here to allow a new table.
EXTENSION_TABLES: tuple[str, ...] = ("world", "flight")  # read by chua_mission.flight.world
RNG_KINDS = ("mt19937",)


@dataclass(frozen=True)
class BankRecipe:
    """Oscillator-state bank (Section V-A); times in oscillator units (t / T_s)."""

    xi0: tuple[float, float, float] = (0.7, 0.0, 0.0)
    discard: float = 100.0  # transient discarded, oscillator units
    count: int = 40  # states kept
    spacing: float = 50.0  # oscillator units between kept states
    step: float = 0.01  # RK4 step of the bank integration, oscillator units (not in the paper)
    replace: bool = True  # trials draw from the bank with replacement


@dataclass(frozen=True)
class TrialRecipe:
    """How random trials are drawn (Section V-A).

    Mersenne Twister (``numpy.random.RandomState``). The master stream (seed ``master_seed``)
    draws the bank index of every trial; trial j = 1, 2, ... uses its own stream with seed
    ``trial_seed_offset + j`` for, in this order: the bearing (uniform in ``bearing_range_deg``),
    the chaotic run's leader errors (sd ``leader_sd`` per coordinate) and follower errors (sd
    ``follower_sd``), then the independent errors of the constant-rate baseline run j (same
    bearing). Followers start at rest.
    """

    count: int = 10
    rng: str = "mt19937"
    master_seed: int = 1
    trial_seed_offset: int = 100
    bearing_range_deg: tuple[float, float] = (0.0, 360.0)
    leader_sd: float = 2.0  # m
    follower_sd: float = 0.8  # m
    followers_at_rest: bool = True
    bank: BankRecipe = field(default_factory=BankRecipe)

    def trial_seed(self, j: int) -> int:
        """Seed of trial j (1-based)."""
        return self.trial_seed_offset + j


@dataclass(frozen=True)
class InitialConditions:
    """Explicit initial conditions of one run (mission plane, m and m/s; bearing in rad).

    Missing positions mean "on station" (zero error); missing follower velocities mean at rest.
    Leaders are kinematic (eq:leader), so their velocity is not a state.
    """

    bearing: float
    xi0: tuple[float, float, float]
    leader_positions: tuple[tuple[float, float], ...] | None = None  # (N_L, 2)
    follower_positions: tuple[tuple[tuple[float, float], ...], ...] | None = None  # (N_L, n-1, 2)
    follower_velocities: tuple[tuple[tuple[float, float], ...], ...] | None = None


@dataclass(frozen=True)
class Mission:
    """A validated mission. Arrays are exposed by properties; the fields are immutable tuples."""

    name: str
    n_clusters: int  # N_L
    cluster_size: int  # n (one leader and n - 1 followers)
    leader_graph: Graph  # G_L on N_L nodes
    follower_graph: Graph  # G_F on n - 1 nodes (the same in every cluster)
    gamma: tuple[float, ...]  # (n-1,) anchoring weights gamma_l
    sigma: tuple[tuple[float, float], ...]  # (N_L, 2) station offsets, m
    rho: tuple[tuple[float, float], ...]  # (n-1, 2) follower offsets, m
    gains: Gains
    oscillator: ChuaParams
    v0: float  # m/s
    kappa: float
    B1: float
    D: float  # route length, m
    R_A: float  # destination radius, m
    goal: tuple[float, float]  # mission plane, m
    T: float  # horizon, s
    dt: float  # RK4 step, s
    # flyable start and stop (beyond the paper; defaults are the paper's instant start and stop)
    start_time: float = 0.0  # T_r, s, soft-start ramp of the rate
    start_shape: str = "smooth"  # linear | smooth
    brake_distance: float = 0.0  # d_b, m, finite braking over the last d_b metres
    brake_shape: str = "smooth"  # constant | smooth
    trials: TrialRecipe = field(default_factory=TrialRecipe)
    initial: InitialConditions | None = None
    description: str = ""
    extensions: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}),
                                          compare=False)
    source: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        _validate(self)

    # -- derived quantities ---------------------------------------------------------------
    @property
    def n_followers(self) -> int:
        return self.cluster_size - 1

    @property
    def n_agents(self) -> int:
        return self.n_clusters * self.cluster_size

    @property
    def n_steps(self) -> int:
        """Number of RK4 steps over [0, T]."""
        return int(round(self.T / self.dt))

    @property
    def sigma_array(self) -> np.ndarray:
        return np.array(self.sigma, dtype=float).reshape(self.n_clusters, 2)

    @property
    def rho_array(self) -> np.ndarray:
        return np.array(self.rho, dtype=float).reshape(self.n_followers, 2)

    @property
    def goal_array(self) -> np.ndarray:
        return np.array(self.goal, dtype=float)

    @property
    def gamma_array(self) -> np.ndarray:
        return np.array(self.gamma, dtype=float)

    @property
    def rate_params(self) -> RateParams:
        return RateParams(self.v0, self.kappa, self.B1, self.D, start_time=self.start_time,
                          start_shape=self.start_shape, brake_distance=self.brake_distance,
                          brake_shape=self.brake_shape)

    @property
    def M_L(self) -> np.ndarray:
        """k_c L_L + k_g B_L, 1/s (eq:leader_error)."""
        return leader_matrix(self.leader_graph, self.gains.k_c, self.gains.k_g)

    @property
    def K_F(self) -> np.ndarray:
        return follower_matrices(self.follower_graph, self.gamma_array, self.gains.k_s,
                                 self.gains.c_s, self.gains.k_p, self.gains.c_p)[0]

    @property
    def C_F(self) -> np.ndarray:
        return follower_matrices(self.follower_graph, self.gamma_array, self.gains.k_s,
                                 self.gains.c_s, self.gains.k_p, self.gains.c_p)[1]

    @property
    def lambda_L(self) -> float:
        """lambda_min(M_L), 1/s."""
        return lambda_min(self.M_L)

    @property
    def R_geom(self) -> float:
        """eq:geom, m."""
        return r_geom(self.sigma_array, self.rho_array)

    @property
    def band(self) -> tuple[float, float]:
        return self.v0 * (1 - self.kappa), self.v0 * (1 + self.kappa)

    @property
    def windows(self) -> dict[str, tuple[float, float]]:
        """eq:windows, s."""
        return windows(self.rate_params, self.R_A)

    def replace(self, **changes: Any) -> Mission:
        """A copy with fields changed (validated again), e.g. ``m.replace(kappa=0.0)``."""
        return dataclasses.replace(self, **changes)


# ----------------------------------------------------------------------------------------------
# Validation


def _err(field_: str, value: Any, rule: str, source: str | None) -> ConfigError:
    return ConfigError(field_, value, rule, source)


def _validate(m: Mission) -> None:
    src = m.source
    if m.n_clusters < 1:
        raise _err("swarm.clusters", m.n_clusters, "must be >= 1", src)
    if m.cluster_size < 1:
        raise _err("swarm.cluster_size", m.cluster_size, "must be >= 1", src)
    if m.leader_graph.n != m.n_clusters:
        raise _err("leaders.edges", m.leader_graph.n, f"leader graph must have "
                   f"{m.n_clusters} nodes (swarm.clusters)", src)
    if m.follower_graph.n != m.n_followers:
        raise _err("followers.edges", m.follower_graph.n, f"follower graph must have "
                   f"{m.n_followers} nodes (swarm.cluster_size - 1)", src)
    for name, g in (("leaders.edges", m.leader_graph), ("followers.edges", m.follower_graph)):
        for i, j, w in g.edges:
            if not (0 <= i < g.n and 0 <= j < g.n):
                raise _err(name, [i + 1, j + 1, w], f"nodes must be in 1..{g.n}", src)
            if i == j:
                raise _err(name, [i + 1, j + 1, w], "self-loops are not allowed", src)
            if not (math.isfinite(w) and w > 0):
                raise _err(name, [i + 1, j + 1, w], "edge weight must be > 0", src)
    if not m.leader_graph.is_connected():
        comps = [[v + 1 for v in c] for c in m.leader_graph.components()]
        raise _err("leaders.edges", comps, "the leader graph must be connected "
                   "(Assumption 1; M_L is then positive definite by Lemma 1)", src)
    if len(m.gamma) != m.n_followers:
        raise _err("followers.anchors", list(m.gamma), f"must give {m.n_followers} weights",
                   src)
    if any(not (math.isfinite(g) and g >= 0) for g in m.gamma):
        raise _err("followers.anchors", list(m.gamma), "anchor weights must be >= 0", src)
    if m.n_followers > 0:
        bad = unanchored_components(m.follower_graph, m.gamma_array)
        if bad:
            comps = [[v + 1 for v in c] for c in bad]
            raise _err("followers.anchors", comps, "every component of the follower graph "
                       "needs an anchored follower (Assumption 1; K_F, C_F positive definite "
                       "by Lemma 1)", src)
    if np.shape(m.sigma) != (m.n_clusters, 2):
        raise _err("leaders.offsets", m.sigma, f"must give {m.n_clusters} planar offsets", src)
    if m.n_followers and np.shape(m.rho) != (m.n_followers, 2):
        raise _err("followers.offsets", m.rho, f"must give {m.n_followers} planar offsets",
                   src)
    for k, v in dataclasses.asdict(m.gains).items():
        if not (math.isfinite(v) and v > 0):
            raise _err(f"gains.{k}", v, "must be > 0 (Theorem 1)", src)
    o = m.oscillator
    for k in ("alpha", "beta", "m0", "m1", "T_s"):
        if not math.isfinite(getattr(o, k)):
            raise _err(f"oscillator.{k}", getattr(o, k), "must be a finite number", src)
    if not o.T_s > 0:
        raise _err("oscillator.T_s", o.T_s, "must be > 0", src)
    if not (m.v0 > 0 and math.isfinite(m.v0)):
        raise _err("schedule.v0", m.v0, "must be > 0 (eq:schedule)", src)
    if not (0 <= m.kappa < 1):
        raise _err("schedule.kappa", m.kappa, "must satisfy 0 <= kappa < 1 (eq:schedule)",
                   src)
    if not (m.B1 > 0 and math.isfinite(m.B1)):
        raise _err("schedule.B1", m.B1, "must be > 0 (eq:schedule)", src)
    if not (m.start_time >= 0 and math.isfinite(m.start_time)):
        raise _err("schedule.start_time", m.start_time, "must be >= 0 (0: the paper's start)", src)
    if m.start_shape not in START_SHAPES:
        raise _err("schedule.start_shape", m.start_shape,
                   f"must be one of {', '.join(START_SHAPES)}", src)
    if not (0 <= m.brake_distance <= m.D):
        raise _err("schedule.brake_distance", m.brake_distance,
                   f"must satisfy 0 <= brake_distance <= D = {m.D:g} (0: the paper's ideal stop)",
                   src)
    if m.brake_shape not in BRAKE_SHAPES:
        raise _err("schedule.brake_shape", m.brake_shape,
                   f"must be one of {', '.join(BRAKE_SHAPES)}", src)
    if not (m.R_A > 0 and math.isfinite(m.R_A)):
        raise _err("route.R_A", m.R_A, "must be > 0 (eq:area)", src)
    if not (m.D > m.R_A and math.isfinite(m.D)):
        raise _err("route.D", m.D, f"must be > R_A = {m.R_A:g} (D > R_A > 0, eq:area)", src)
    if np.shape(m.goal) != (2,):
        raise _err("route.goal", m.goal, "must be [x, y] in metres", src)
    if not (m.dt > 0 and math.isfinite(m.dt)):
        raise _err("integration.dt", m.dt, "must be > 0", src)
    if not (m.T > 0 and math.isfinite(m.T)):
        raise _err("integration.T", m.T, "must be > 0", src)
    if m.dt > m.T:
        raise _err("integration.dt", m.dt, f"must be <= T = {m.T:g}", src)
    if abs(m.T / m.dt - round(m.T / m.dt)) > 1e-9 * (m.T / m.dt):
        raise _err("integration.T", m.T, f"must be a whole number of steps dt = {m.dt:g}",
                   src)
    _validate_rk4_step(m)
    _validate_trials(m.trials, src)
    if m.initial is not None:
        _validate_initial(m, m.initial, src)
    rg = m.R_geom
    if not rg < m.R_A:
        warnings.warn(f"{src + ': ' if src else ''}R_geom = {rg:.3f} m is not < R_A = "
                      f"{m.R_A:.3f} m (eq:geom): the final formation does not fit inside the "
                      "destination area, so containment is not guaranteed", UserWarning,
                      stacklevel=3)


def _validate_rk4_step(m: Mission) -> None:
    """The RK4 step dt must integrate both closed loops (model/rk4.py): every eigenvalue
    lambda of -M_L and of [[0, I], [-K_F, -C_F]] needs |R(lambda dt)| <= 1 (on the real axis
    |lambda| dt <= 2.785), else the simulation diverges in overflow."""
    g = m.gains
    loops = [("leader", leader_eigenvalues(m.M_L), f"gains.k_c = {g.k_c:g}, k_g = {g.k_g:g}")]
    if m.n_followers:
        loops.append(("follower", follower_eigenvalues(m.K_F, m.C_F),
                      f"gains.k_s = {g.k_s:g}, c_s = {g.c_s:g}, k_p = {g.k_p:g}, "
                      f"c_p = {g.c_p:g}"))
    for name, lam, gains in loops:
        if lam.size and float(np.max(rk4_factor(lam * m.dt))) > 1 + 1e-12:
            h_max = max_stable_step(lam)
            big = float(np.max(np.abs(lam)))
            raise _err("integration.dt", m.dt,
                       f"RK4 cannot integrate the {name} loop with {gains}: its largest "
                       f"eigenvalue |lambda| = {big:.4g} 1/s gives |lambda| dt = "
                       f"{big * m.dt:.4g}, outside RK4's stability region (|lambda| dt <= "
                       f"{RK4_REAL_LIMIT:.3f} on the real axis); the largest stable step for "
                       f"these gains is dt = {h_max:.4g} s (or lower the gains)", m.source)


def _validate_trials(t: TrialRecipe, src: str | None) -> None:
    if t.count < 1:
        raise _err("trials.count", t.count, "must be >= 1", src)
    if t.rng not in RNG_KINDS:
        raise _err("trials.rng", t.rng, f"must be one of {', '.join(RNG_KINDS)}", src)
    for k in ("master_seed", "trial_seed_offset"):
        v = getattr(t, k)
        if not 0 <= v < 2**32 - 2**20:
            raise _err(f"trials.{k}", v, "must be in [0, 2^32 - 2^20)", src)
    lo, hi = t.bearing_range_deg
    if not lo < hi:
        raise _err("trials.bearing_range_deg", [lo, hi], "must be [low, high] with low < high",
                   src)
    for k in ("leader_sd", "follower_sd"):
        v = getattr(t, k)
        if not (v >= 0 and math.isfinite(v)):
            raise _err(f"trials.{k}", v, "must be >= 0", src)
    b = t.bank
    if len(b.xi0) != 3:
        raise _err("trials.bank.xi0", b.xi0, "must have 3 entries", src)
    if not b.discard >= 0:
        raise _err("trials.bank.discard", b.discard, "must be >= 0", src)
    if b.count < 1:
        raise _err("trials.bank.count", b.count, "must be >= 1", src)
    if not b.spacing > 0:
        raise _err("trials.bank.spacing", b.spacing, "must be > 0", src)
    if not (b.step > 0 and b.step <= b.spacing):
        raise _err("trials.bank.step", b.step, "must be > 0 and <= spacing", src)


def _validate_initial(m: Mission, ic: InitialConditions, src: str | None) -> None:
    if len(ic.xi0) != 3:
        raise _err("initial.xi0", ic.xi0, "must have 3 entries", src)
    if ic.leader_positions is not None and np.shape(ic.leader_positions) != (m.n_clusters, 2):
        raise _err("initial.leader_positions", ic.leader_positions,
                   f"must be {m.n_clusters} points [x, y]", src)
    for k in ("follower_positions", "follower_velocities"):
        v = getattr(ic, k)
        if v is not None and np.shape(v) != (m.n_clusters, m.n_followers, 2):
            raise _err(f"initial.{k}", v, f"must be {m.n_clusters} clusters of "
                       f"{m.n_followers} points [x, y]", src)


# ----------------------------------------------------------------------------------------------
# Loading


def _edges(t: Table, key: str) -> tuple[tuple[int, int, float], ...]:
    raw = t.raw(key)
    if not isinstance(raw, list):
        raise t.error(key, raw, "must be an array of [i, j] or [i, j, weight]")
    out = []
    for e in raw:
        ok = (isinstance(e, list) and len(e) in (2, 3)
              and all(isinstance(x, int) and not isinstance(x, bool) for x in e[:2])
              and (len(e) == 2 or (isinstance(e[2], int | float) and not isinstance(e[2], bool))))
        if not ok:
            raise t.error(key, e, "each edge must be [i, j] or [i, j, weight] with integer "
                          "node numbers (from 1)")
        w = float(e[2]) if len(e) == 3 else 1.0
        out.append((e[0] - 1, e[1] - 1, w))
    return tuple(out)


def _points(t: Table, key: str, count: int | None = None) -> tuple[tuple[float, float], ...]:
    raw = t.raw(key)
    if not (isinstance(raw, list) and all(
            isinstance(p, list) and len(p) == 2
            and all(isinstance(x, int | float) and not isinstance(x, bool) for x in p)
            for p in raw)):
        raise t.error(key, raw, "must be an array of [x, y] points in metres")
    pts = tuple((float(p[0]), float(p[1])) for p in raw)
    if not all(math.isfinite(x) for p in pts for x in p):
        raise t.error(key, raw, "must contain finite numbers only")
    if count is not None and len(pts) != count:
        raise t.error(key, raw, f"must have {count} points")
    return pts


def _offsets(parent: Table, count: int) -> tuple[tuple[float, float], ...]:
    t = parent.table("offsets")
    t.reject_unknown({"radius", "angles_deg", "xy"})
    if t.has("xy"):
        if t.has("radius") or t.has("angles_deg"):
            raise t.error("xy", t.raw("xy"), "give either xy or radius + angles_deg, not both")
        return _points(t, "xy", count)
    radius = t.float("radius", ge=0)
    angles = t.floats("angles_deg", length=count)
    return tuple((float(x), float(y)) for x, y in ring_offsets(radius, angles))


def _anchors(t: Table, n: int) -> tuple[float, ...]:
    raw = t.raw("anchors")
    gamma = [0.0] * n
    if not isinstance(raw, list):
        raise t.error("anchors", raw, "must be an array of [follower, gamma]")
    for a in raw:
        if not (isinstance(a, list) and len(a) == 2 and isinstance(a[0], int)
                and not isinstance(a[0], bool) and isinstance(a[1], int | float)
                and not isinstance(a[1], bool)):
            raise t.error("anchors", a, "each anchor must be [follower (from 1), gamma]")
        if not 1 <= a[0] <= n:
            raise t.error("anchors", a, f"follower must be in 1..{n}")
        if not float(a[1]) > 0:
            raise t.error("anchors", a, "gamma must be > 0")
        gamma[a[0] - 1] = float(a[1])
    return tuple(gamma)


def _nested_points(t: Table, key: str, clusters: int, per: int
                   ) -> tuple[tuple[tuple[float, float], ...], ...] | None:
    if not t.has(key):
        return None
    raw = t.raw(key)
    if not isinstance(raw, list) or len(raw) != clusters:
        raise t.error(key, raw, f"must be {clusters} arrays (one per cluster) of {per} [x, y]")
    out = []
    for c, pts in enumerate(raw):
        out.append(_points(Table({key: pts}, t.name, t.source), key, per))
        del c
    return tuple(out)


def _flyable_schedule(s: Table) -> dict[str, Any]:
    """Optional soft start / finite braking of [schedule] (beyond the paper).

    ``start_time`` (s) or ``start_acceleration`` (m/s^2, peak ramp acceleration at v_max);
    ``brake_distance`` (m) or ``brake_deceleration`` (m/s^2, peak braking deceleration from
    v_max); ``start_shape`` linear | smooth, ``brake_shape`` constant | smooth.
    """
    out: dict[str, Any] = {"start_shape": s.str("start_shape", "smooth", choices=START_SHAPES),
                           "brake_shape": s.str("brake_shape", "smooth", choices=BRAKE_SHAPES)}
    v_max = s.float("v0") * (1.0 + s.float("kappa"))
    for time_key, acc_key, out_key, conv, shape in (
            ("start_time", "start_acceleration", "start_time", start_time_for_acceleration,
             out["start_shape"]),
            ("brake_distance", "brake_deceleration", "brake_distance",
             brake_distance_for_deceleration, out["brake_shape"])):
        if s.has(time_key) and s.has(acc_key):
            raise s.error(acc_key, s.raw(acc_key), f"give either {time_key} or {acc_key}, "
                          "not both")
        if s.has(acc_key):
            out[out_key] = conv(s.float(acc_key, gt=0), v_max, shape)
        else:
            out[out_key] = s.float(time_key, 0.0, ge=0)
    return out


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission TOML file."""
    src = str(path)
    root = Table(load_toml(path), "", src)
    allowed = set(MODEL_TABLES) | set(EXTENSION_TABLES)
    for key, value in root.data.items():
        if key not in allowed:
            raise root.error(key, "..." if isinstance(value, Mapping) else value,
                             f"is not a known table (known: {', '.join(sorted(allowed))})")
    return mission_from_dict(root.data, src)


def mission_from_dict(data: Mapping[str, Any], source: str | None = None) -> Mission:
    """Build a :class:`Mission` from the parsed TOML structure (see ``missions/paper-30.toml``)."""
    root = Table(data, "", source)
    meta = root.table("mission", required=False)
    meta.reject_unknown({"name", "description"})
    swarm = root.table("swarm")
    swarm.reject_unknown({"clusters", "cluster_size"})
    n_l = swarm.int("clusters", ge=1)
    n = swarm.int("cluster_size", ge=1)
    nf = n - 1

    lead = root.table("leaders")
    lead.reject_unknown({"edges", "offsets"})
    leader_graph = Graph(n_l, _edges(lead, "edges") if lead.has("edges") else ())
    sigma = _offsets(lead, n_l)

    foll = root.table("followers", required=nf > 0)
    if nf > 0:
        foll.reject_unknown({"edges", "anchors", "offsets"})
        follower_graph = Graph(nf, _edges(foll, "edges") if foll.has("edges") else ())
        gamma = _anchors(foll, nf)
        rho = _offsets(foll, nf)
    else:
        follower_graph, gamma, rho = Graph(0, ()), (), ()

    g = root.table("gains")
    g.reject_unknown({"k_c", "k_g", "k_s", "c_s", "k_p", "c_p"})
    gains = Gains(*(g.float(k) for k in ("k_c", "k_g", "k_s", "c_s", "k_p", "c_p")))

    o = root.table("oscillator")
    o.reject_unknown({"alpha", "beta", "m0", "m1", "T_s"})
    osc = ChuaParams(o.float("alpha"), o.float("beta"), o.float("m0"), o.float("m1"),
                     o.float("T_s"))

    s = root.table("schedule")
    s.reject_unknown({"v0", "kappa", "B1", "start_time", "start_acceleration", "start_shape",
                      "brake_distance", "brake_deceleration", "brake_shape"})
    r = root.table("route")
    r.reject_unknown({"D", "R_A", "goal"})
    integ = root.table("integration")
    integ.reject_unknown({"T", "dt"})

    tr = root.table("trials", required=False)
    tr.reject_unknown({"count", "rng", "master_seed", "trial_seed_offset", "bearing_range_deg",
                       "leader_sd", "follower_sd", "followers_at_rest", "bank"})
    bk = tr.table("bank", required=False)
    bk.reject_unknown({"xi0", "discard", "count", "spacing", "step", "replace"})
    dflt = BankRecipe()
    bank = BankRecipe(
        xi0=bk.floats("xi0", list(dflt.xi0), length=3),  # type: ignore[arg-type]
        discard=bk.float("discard", dflt.discard, ge=0),
        count=bk.int("count", dflt.count, ge=1),
        spacing=bk.float("spacing", dflt.spacing, gt=0),
        step=bk.float("step", dflt.step, gt=0),
        replace=bk.bool("replace", dflt.replace))
    td = TrialRecipe()
    trials = TrialRecipe(
        count=tr.int("count", td.count, ge=1),
        rng=tr.str("rng", td.rng, choices=RNG_KINDS),
        master_seed=tr.int("master_seed", td.master_seed, ge=0),
        trial_seed_offset=tr.int("trial_seed_offset", td.trial_seed_offset, ge=0),
        bearing_range_deg=tr.floats("bearing_range_deg", list(td.bearing_range_deg),
                                    length=2),  # type: ignore[arg-type]
        leader_sd=tr.float("leader_sd", td.leader_sd, ge=0),
        follower_sd=tr.float("follower_sd", td.follower_sd, ge=0),
        followers_at_rest=tr.bool("followers_at_rest", td.followers_at_rest),
        bank=bank)
    if not trials.followers_at_rest:
        raise tr.error("followers_at_rest", False, "only followers at rest are supported "
                       "(use [initial] follower_velocities for one explicit run)")
    if not bank.replace:
        raise bk.error("replace", False, "only drawing with replacement is supported "
                       "(the paper's recipe)")

    initial = None
    if root.has("initial"):
        ic = root.table("initial")
        ic.reject_unknown({"bearing_deg", "xi0", "leader_positions", "follower_positions",
                           "follower_velocities"})
        initial = InitialConditions(
            bearing=math.radians(ic.float("bearing_deg")),
            xi0=ic.floats("xi0", length=3),  # type: ignore[arg-type]
            leader_positions=_points(ic, "leader_positions", n_l)
            if ic.has("leader_positions") else None,
            follower_positions=_nested_points(ic, "follower_positions", n_l, nf),
            follower_velocities=_nested_points(ic, "follower_velocities", n_l, nf))

    goal = r.floats("goal", [0.0, 0.0], length=2)
    extensions = MappingProxyType({k: data[k] for k in EXTENSION_TABLES if k in data})
    return Mission(
        name=meta.str("name", Path(source).stem if source else "mission"),
        description=meta.str("description", ""),
        n_clusters=n_l, cluster_size=n,
        leader_graph=leader_graph, follower_graph=follower_graph, gamma=gamma,
        sigma=sigma, rho=rho, gains=gains, oscillator=osc,
        v0=s.float("v0"), kappa=s.float("kappa"), B1=s.float("B1"),
        D=r.float("D"), R_A=r.float("R_A"), goal=(goal[0], goal[1]),
        T=integ.float("T"), dt=integ.float("dt"), **_flyable_schedule(s),
        trials=trials, initial=initial, extensions=extensions, source=source)
