"""The frozen dataclasses of a mission: :class:`Mission` and its trial recipes.

A :class:`Mission` validates itself when it is built (:mod:`chua_mission.mission_rules`); its
arrays and the paper's derived quantities (M_L, K_F, C_F, lambda_L, R_geom, the band, the
windows) are properties. Files are read into these objects by :mod:`chua_mission.mission`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from chua_mission.mission_rules import validate_mission
from chua_mission.model.formation import r_geom
from chua_mission.model.graphs import Graph, follower_matrices, lambda_min, leader_matrix
from chua_mission.model.laws import Gains
from chua_mission.model.oscillator import ChuaParams
from chua_mission.model.schedule import RateParams, windows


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
        validate_mission(self)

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
