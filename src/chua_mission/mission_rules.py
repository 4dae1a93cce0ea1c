"""The rules a :class:`~chua_mission.mission_types.Mission` must satisfy, checked when it is built.

Assumption 1 via Lemma 1 (connected leader graph; an anchored follower in every component of
the follower graph), the ranges of the schedule, route, gains and integration grid, the RK4
step inside RK4's stability region for the loops' eigenvalues (model/rk4.py), the trial recipe
and explicit initial conditions. Failures raise :class:`~chua_mission.errors.ConfigError`
naming field, value and rule; a failed eq:geom only warns.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import Any

import numpy as np

from chua_mission.errors import ConfigError
from chua_mission.model.graphs import unanchored_components
from chua_mission.model.rk4 import (
    RK4_REAL_LIMIT,
    follower_eigenvalues,
    leader_eigenvalues,
    max_stable_step,
    rk4_factor,
)
from chua_mission.model.schedule import BRAKE_SHAPES, START_SHAPES

# The rules read a mission_types.Mission and its parts by attribute. They are not imported here:
# mission_types imports this module to validate a Mission when it is built.
Mission = Any
TrialRecipe = Any
InitialConditions = Any

RNG_KINDS = ("mt19937",)


def _err(field_: str, value: Any, rule: str, source: str | None) -> ConfigError:
    return ConfigError(field_, value, rule, source)


def validate_mission(m: Mission) -> None:
    """Raise ConfigError for the first rule ``m`` breaks; warn if eq:geom fails."""
    src = m.source
    _validate_graphs(m, src)
    _validate_anchors_offsets(m, src)
    _validate_gains_oscillator(m, src)
    _validate_schedule_route(m, src)
    _validate_integration(m, src)
    _validate_rk4_step(m)
    _validate_trials(m.trials, src)
    if m.initial is not None:
        _validate_initial(m, m.initial, src)
    _warn_geom(m, src)


def _validate_graphs(m: Mission, src: str | None) -> None:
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


def _validate_anchors_offsets(m: Mission, src: str | None) -> None:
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


def _validate_gains_oscillator(m: Mission, src: str | None) -> None:
    for k, v in dataclasses.asdict(m.gains).items():
        if not (math.isfinite(v) and v > 0):
            raise _err(f"gains.{k}", v, "must be > 0 (Theorem 1)", src)
    o = m.oscillator
    for k in ("alpha", "beta", "m0", "m1", "T_s"):
        if not math.isfinite(getattr(o, k)):
            raise _err(f"oscillator.{k}", getattr(o, k), "must be a finite number", src)
    if not o.T_s > 0:
        raise _err("oscillator.T_s", o.T_s, "must be > 0", src)


def _validate_schedule_route(m: Mission, src: str | None) -> None:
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


def _validate_integration(m: Mission, src: str | None) -> None:
    if not (m.dt > 0 and math.isfinite(m.dt)):
        raise _err("integration.dt", m.dt, "must be > 0", src)
    if not (m.T > 0 and math.isfinite(m.T)):
        raise _err("integration.T", m.T, "must be > 0", src)
    if m.dt > m.T:
        raise _err("integration.dt", m.dt, f"must be <= T = {m.T:g}", src)
    if abs(m.T / m.dt - round(m.T / m.dt)) > 1e-9 * (m.T / m.dt):
        raise _err("integration.T", m.T, f"must be a whole number of steps dt = {m.dt:g}",
                   src)


def _warn_geom(m: Mission, src: str | None) -> None:
    rg = m.R_geom
    if not rg < m.R_A:
        warnings.warn(f"{src + ': ' if src else ''}R_geom = {rg:.3f} m is not < R_A = "
                      f"{m.R_A:.3f} m (eq:geom): the final formation does not fit inside the "
                      "destination area, so containment is not guaranteed", UserWarning,
                      stacklevel=4)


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
