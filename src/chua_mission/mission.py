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

The dataclasses are :mod:`chua_mission.mission_types` and the rules
:mod:`chua_mission.mission_rules`; this module reads the files (:func:`load_mission`,
:func:`mission_from_dict`) and every name stays importable from here.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from types import MappingProxyType
from typing import Any

from chua_mission.mission_rules import RNG_KINDS
from chua_mission.mission_types import (  # noqa: F401 (re-exported)
    BankRecipe,
    InitialConditions,
    Mission,
    TrialRecipe,
)
from chua_mission.model.formation import ring_offsets
from chua_mission.model.graphs import Graph
from chua_mission.model.laws import Gains
from chua_mission.model.oscillator import ChuaParams
from chua_mission.model.schedule import (
    BRAKE_SHAPES,
    START_SHAPES,
    brake_distance_for_deceleration,
    start_time_for_acceleration,
)
from chua_mission.model.wind import wind_from_table
from chua_mission.tomlfields import Table, load_toml

# Top-level tables this module reads.
MODEL_TABLES: tuple[str, ...] = ("mission", "swarm", "leaders", "followers", "gains",
                                 "oscillator", "schedule", "route", "integration", "trials",
                                 "initial")
# Top-level tables other layers read (e.g. the flight runner's "flight"/"world": goal
# latitude/longitude, altitude). They are accepted and kept raw in Mission.extensions; add a
# name here to allow a new table.
# read by chua_mission.flight.settings (world, flight) and chua_mission.model.wind (wind)
EXTENSION_TABLES: tuple[str, ...] = ("world", "flight", "wind")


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
    follower_graph, gamma, rho = _followers(root, nf)
    gains = _gains(root)
    osc = _oscillator(root)

    s = root.table("schedule")
    s.reject_unknown({"v0", "kappa", "B1", "start_time", "start_acceleration", "start_shape",
                      "brake_distance", "brake_deceleration", "brake_shape"})
    r = root.table("route")
    r.reject_unknown({"D", "R_A", "goal"})
    integ = root.table("integration")
    integ.reject_unknown({"T", "dt"})
    trials = _trials(root)
    initial = _initial(root, n_l, nf) if root.has("initial") else None

    if root.has("wind"):
        wind_from_table(root.table("wind"))  # validated now; model/wind.load_wind reads it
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


def _followers(root: Table, nf: int) -> tuple[Graph, tuple[float, ...],
                                              tuple[tuple[float, float], ...]]:
    """``[followers]``: (G_F, anchors gamma, offsets rho) of the ``nf`` followers per
    cluster (required when nf > 0)."""
    foll = root.table("followers", required=nf > 0)
    if nf == 0:
        return Graph(0, ()), (), ()
    foll.reject_unknown({"edges", "anchors", "offsets"})
    follower_graph = Graph(nf, _edges(foll, "edges") if foll.has("edges") else ())
    gamma = _anchors(foll, nf)
    rho = _offsets(foll, nf)
    return follower_graph, gamma, rho


def _gains(root: Table) -> Gains:
    g = root.table("gains")
    g.reject_unknown({"k_c", "k_g", "k_s", "c_s", "k_p", "c_p"})
    return Gains(*(g.float(k) for k in ("k_c", "k_g", "k_s", "c_s", "k_p", "c_p")))


def _oscillator(root: Table) -> ChuaParams:
    o = root.table("oscillator")
    o.reject_unknown({"alpha", "beta", "m0", "m1", "T_s"})
    return ChuaParams(o.float("alpha"), o.float("beta"), o.float("m0"), o.float("m1"),
                      o.float("T_s"))


def _trials(root: Table) -> TrialRecipe:
    """``[trials]`` and its ``[trials.bank]`` (defaults: the paper's recipe)."""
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
    return trials


def _initial(root: Table, n_l: int, nf: int) -> InitialConditions:
    """``[initial]``: the explicit initial conditions of one run."""
    ic = root.table("initial")
    ic.reject_unknown({"bearing_deg", "xi0", "leader_positions", "follower_positions",
                       "follower_velocities"})
    return InitialConditions(
        bearing=math.radians(ic.float("bearing_deg")),
        xi0=ic.floats("xi0", length=3),  # type: ignore[arg-type]
        leader_positions=_points(ic, "leader_positions", n_l)
        if ic.has("leader_positions") else None,
        follower_positions=_nested_points(ic, "follower_positions", n_l, nf),
        follower_velocities=_nested_points(ic, "follower_velocities", n_l, nf))
