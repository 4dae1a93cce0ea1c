"""Checks that need no simulation: sampled-data stability, link budget, setpoint types, geometry."""


from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from chua_mission.check.inner import (
    MISMATCH,
    compensated,
    identified,
    loops,
    margin_text,
    mismatch_corners,
    suggest,
)
from chua_mission.check.limits import (
    Stream,
    WireSize,
    link_bytes_per_s,
    swarm_radio,
)
from chua_mission.check.radio import Radio
from chua_mission.check.report import CheckResult, Status, Where
from chua_mission.check.stability import GAIN_MARGIN, analyse
from chua_mission.mavlink.flavour import autopilot_of
from chua_mission.model.layout import SwarmLayout, keepers
from chua_mission.model.wind import airframe_drag, load_wind
from chua_mission.profiles import VehicleProfile, lean_authority, tilt_limit_deg

LINK_WARN_FRACTION = 0.5  # WARN when a link is more than half full
PX4_MIN_OFFBOARD_HZ = 2.0  # PX4 leaves offboard below 2 Hz of setpoints


def _stability_checks(mission: Any, profile: VehicleProfile, rate_hz: float,
                      latency_s: float) -> list[CheckResult]:
    """Spectral radius of each loop as the profile flies it (:mod:`chua_mission.check.inner`),
    ``latency_s`` the whole delay; an unstable loop says what would make it stable."""
    out = []
    pred = compensated(mission)
    K_F = mission.K_F if mission.n_followers else None
    for loop in loops(mission.M_L, K_F, mission.C_F, profile, rate_hz, pred):
        a = analyse(loop, rate_hz, latency_s)
        if not a.stable:
            status = Status.FAIL
        elif not a.has_margin:
            status = Status.WARN
        else:
            status = Status.PASS
        h = 1.0 / rate_hz
        slowest = (f"slowest decay {-math.log(a.radius) / h:.3f} 1/s" if 0 < a.radius < 1
                   else f"fastest growth {math.log(a.radius) / h:.3f} 1/s" if a.radius >= 1
                   else "every mode dies within a period")
        lowest = ("no setpoint rate up to 400 Hz stabilises it" if math.isinf(a.f_stable_hz) else
                  f"lowest stable rate {a.f_stable_hz:.1f} Hz")
        fm = "none (the latency alone forbids it)" if math.isinf(a.f_margin_hz) else \
            f"{a.f_margin_hz:.1f} Hz"
        gains = "M_L" if loop.name == "leader" else "K_F, C_F"
        eig = (np.linalg.eigvalsh(mission.M_L).max() if loop.name == "leader"
               else np.linalg.eigvalsh(mission.C_F).max())
        detail = (f"{lowest}; lowest rate with gain margin "
                  f"{GAIN_MARGIN:g} ({gains} doubled): {fm}; radius with doubled "
                  f"gains {a.radius_margin:.3f}; {slowest} (ideal "
                  f"{-a.continuous_abscissa:.3f} 1/s); largest eigenvalue of "
                  f"{'M_L' if loop.name == 'leader' else 'C_F'} {eig:.1f} 1/s")
        if pred:
            detail += ("; the laws fed the states predicted over the delay (flight."
                       "delay_compensation)")
        if not a.stable:
            detail += "; " + suggest(mission, profile, loop.name, rate_hz, latency_s).text
        elif not a.has_margin:
            detail += "; " + margin_text(mission, profile, loop.name, rate_hz, latency_s)
        out.append(CheckResult(f"stability_{loop.name}",
                               f"sampled-data stability, {loop.name} loop (spectral radius)",
                               "static", a.radius, 1.0, "", status,
                               Where(None, None, None, None), detail))
    if pred and identified(profile):
        out += _mismatch_checks(mission, profile, rate_hz, latency_s, K_F)
    return out


def _mismatch_checks(mission: Any, profile: VehicleProfile, rate_hz: float, latency_s: float,
                     K_F: Any) -> list[CheckResult]:
    """The predictor's robustness margin: each loop's largest spectral radius when the
    vehicle's dead time and gains are off the identified ones by +-MISMATCH (the four
    corners), the predictor keeping the identified model. FAIL when a corner is unstable: on
    ArduCopter SITL the paper's ring at the paper's gains, stable with the identified model
    (radius 0.980) but not 20 % off it (1.050), diverged (docs/flying-sitl.md)."""
    worst: dict[str, tuple[float, tuple[float, float]]] = {}
    for corner in mismatch_corners():
        for loop in loops(mission.M_L, K_F, mission.C_F, profile, rate_hz, True,
                                corner):
            rad = loop.radius(rate_hz, latency_s)  # the plant's delay: Predicted.extra_delay_s
            if loop.name not in worst or rad > worst[loop.name][0]:
                worst[loop.name] = (rad, corner)
    out = []
    pct = f"{MISMATCH * 100:.0f} %"
    for name, (rad, (dead, gains)) in worst.items():
        out.append(CheckResult(
            f"stability_{name}_mismatch",
            f"sampled-data stability, {name} loop, predictor off the vehicle by {pct}",
            "static", rad, 1.0, "", Status.PASS if rad < 1.0 else Status.FAIL,
            Where(None, None, None, None),
            f"largest spectral radius over dead time and loop gains each +-{pct} of the "
            f"identified model (the predictor keeps it): {rad:.4f} at dead time x{dead:g}, "
            f"gains x{gains:g}"))
    return out


# frames of a flight besides its streams: vehicle links (mission transfer, parameters,
# commands, messages) and the swarm radio of a distributed flight (all signed)
VEHICLE_LINK_FRAMES = ("MISSION_COUNT", "MISSION_REQUEST_INT", "MISSION_ITEM_INT", "MISSION_ACK",
                       "PARAM_SET", "PARAM_VALUE", "COMMAND_LONG", "COMMAND_ACK", "STATUSTEXT")
SWARM_FRAMES = ("CHUA_STATE", "CHUA_RATE", "CHUA_CONTROL", "HEARTBEAT", "TIMESYNC")


def _vehicle_streams(prof: VehicleProfile, rate_hz: float
                     ) -> tuple[tuple[Stream, ...], tuple[Stream, ...]]:
    """The streams of a follower's and of a leader's vehicle link at control rate ``rate_hz``."""
    tele = prof.telemetry_rate_hz or rate_hz
    common = (
        Stream("SET_POSITION_TARGET_LOCAL_NED", rate_hz, False, "to vehicle", "setpoints"),
        Stream("HEARTBEAT", 1.0, False, "to vehicle", "companion heartbeat"),
        Stream("LOCAL_POSITION_NED", tele, False, "from vehicle", "telemetry"),
        Stream("GLOBAL_POSITION_INT", tele, False, "from vehicle", "telemetry"),
        Stream("ATTITUDE", tele, False, "from vehicle", "telemetry"),
        Stream("HEARTBEAT", 1.0, False, "from vehicle", "telemetry"),
        Stream("SYS_STATUS", 1.0, False, "from vehicle", "telemetry"),
        Stream("EXTENDED_SYS_STATE", 1.0, False, "from vehicle", "telemetry"),
    )
    rate_msg = Stream("CHUA_RATE", rate_hz, True, "to vehicle", "rate broadcast (signed)")
    return common, common + (rate_msg,)


RADIO_MIN_RATE_HZ = 1.0  # the slowest control rate the radio advice considers


def _fitting_rate(load_at: Callable[[float], float], cap: float, rate_hz: float) -> str:
    """What control rate makes ``load_at(rate)`` (bytes/s, rising with the rate) fit ``cap``:
    advice for a named radio."""
    lo, hi = RADIO_MIN_RATE_HZ, rate_hz
    if load_at(lo) > cap:
        return f"; does not fit even at {lo:g} Hz"
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if load_at(mid) <= cap else (lo, mid)
    return f"; fits at a control rate up to {math.floor(lo * 10) / 10:g} Hz"


def _link_checks(mission: Any, prof: VehicleProfile, rate_hz: float, wire_size: WireSize,
                 radio: Radio | None = None) -> list[CheckResult]:
    """The link budget against the profile's per-link capacity, or against ``radio``'s
    channel when one is named (:mod:`chua_mission.check.radio`)."""
    common, leader = _vehicle_streams(prof, rate_hz)
    per_leader = link_bytes_per_s(leader, wire_size)
    per_follower = link_bytes_per_s(common, wire_size)
    cap = radio.bytes_per_s if radio else prof.link_capacity_Bps
    on = f" on {radio.name}" if radio else ""
    worst = max(per_leader, per_follower)
    status = _link_status(worst, cap)
    sizes = ", ".join(f"{s.msg} {wire_size(s.msg, s.signed)} B x {s.rate_hz:g} Hz"
                      for s in leader if s.rate_hz > 1.0)
    out = [CheckResult("link_budget", f"link budget (busiest link: a leader){on}", "static",
                       worst, cap, "B/s", status, Where("leader 1"),
                       f"leader link {per_leader:.0f} B/s, follower link {per_follower:.0f} B/s "
                       f"(MAVLink 2 frames: {sizes})"
                       + (f"; each vehicle's link its own {radio}" if radio else "")
                       + (_fitting_rate(lambda r: max(link_bytes_per_s(x, wire_size) for x in
                                                      _vehicle_streams(prof, r)), cap, rate_hz)
                          if radio and status is Status.FAIL else ""))]
    total = per_leader * mission.n_clusters + per_follower * mission.n_clusters * \
        mission.n_followers
    out.append(CheckResult(
        "link_budget_shared", "link budget if every vehicle shares one channel", "static",
        total, cap, "B/s", Status.PASS if total <= cap else Status.WARN, Where(),
        f"{mission.n_agents} vehicles; only a concern when the links share one radio channel"))
    out += _distributed_link_checks(mission, cap, rate_hz, wire_size,
                                    f"leader link {per_leader:.0f} B/s, follower link "
                                    f"{per_follower:.0f} B/s", total, radio)
    if radio:
        out.append(_frame_check(leader, wire_size, radio))
    family = autopilot_of(prof.flavour)
    stream = family is not None and family.offboard_needs_stream  # PX4's OFFBOARD entry
    min_rate = max(1.0 / prof.offboard_loss_timeout_s, PX4_MIN_OFFBOARD_HZ if stream else 0.0)
    out.append(CheckResult(
        "setpoint_rate", "setpoint rate keeps offboard/guided control", "static", rate_hz,
        min_rate, "Hz", Status.PASS if rate_hz > min_rate else Status.FAIL, Where(),
        f"offboard-loss timeout {prof.offboard_loss_timeout_s:g} s"
        + (f"; {family.label} needs more than 2 Hz" if stream else ""), upper=False))
    return out


def _link_status(load: float, cap: float) -> Status:
    if load > cap:
        return Status.FAIL
    return Status.WARN if load > LINK_WARN_FRACTION * cap else Status.PASS


def _frame_check(streams: tuple[Stream, ...], wire_size: WireSize, radio: Radio
                 ) -> CheckResult:
    """The largest frame the flight sends or receives against the radio's frame."""
    frames = [(s.msg, s.signed) for s in streams] + [(m, False) for m in VEHICLE_LINK_FRAMES] \
        + [(m, True) for m in SWARM_FRAMES]
    size, msg, signed = max((wire_size(m, sg), m, sg) for m, sg in frames)
    return CheckResult(
        "radio_frame", f"largest frame fits {radio.name}'s frames", "static", size,
        radio.max_frame, "B", Status.PASS if size <= radio.max_frame else Status.FAIL,
        Where(), f"{msg}{' (signed)' if signed else ''} {size} B, full payload; {radio}")


def _distributed_link_checks(mission: Any, cap: float, rate_hz: float,
                             wire_size: WireSize, central: str, central_total: float,
                             radio: Radio | None = None) -> list[CheckResult]:
    """The swarm radio of a distributed flight (`chua-mission agent` on each vehicle,
    :func:`~chua_mission.check.limits.swarm_radio`): the busiest vehicle's radio and the whole
    channel, in the default mesh deployment; router and multicast (or broadcast: the same
    bytes, one datagram per message to everyone), and the centralised
    figures, in the detail. ``cap``: bytes/s of one link; with a ``radio`` named the mesh is
    one channel of it, which must carry every agent's frames (FAIL above, not WARN)."""
    layout = SwarmLayout.from_matrices(mission.leader_graph.adjacency(),
                                       mission.follower_graph.adjacency(), mission.gamma_array)
    radios = {d: swarm_radio(layout, rate_hz, d, wire_size)
              for d in ("mesh", "router", "multicast")}
    mesh, mc = radios["mesh"], radios["multicast"]
    on = f" on {radio.name}" if radio else ""
    a, b = mesh.busiest, mc.busiest
    fanout = len(keepers(layout, a)) + 1  # the agents that measure it and the ground station
    detail = (f"mesh: {a} sends {mesh.tx[a]:.0f} B/s (CHUA_STATE {wire_size('CHUA_STATE', True)}"
              f" B x {rate_hz:g} Hz to each of {fanout} receivers)"
              f" and receives {mesh.rx[a]:.0f} B/s; router, multicast or broadcast: {b} sends "
              f"{mc.tx[b]:.0f} B/s and receives every frame, {mc.rx[b]:.0f} B/s; the "
              f"autopilot link is on the vehicle; centralised: {central}")
    load = mesh.load(a)
    status = _link_status(load, cap)
    if radio and status is Status.FAIL:
        def busiest(r: float) -> float:
            m = swarm_radio(layout, r, "mesh", wire_size)
            return m.load(m.busiest)

        detail += _fitting_rate(busiest, cap, rate_hz)
    out = [CheckResult("link_budget_distributed",
                       f"link budget, distributed (busiest vehicle's swarm radio, mesh){on}",
                       "static", load, cap, "B/s", status, Where(a), detail)]
    fit = ""
    if radio:
        shared = ("link budget, distributed: the swarm's one channel (mesh)" + on,
                  _link_status(mesh.channel, cap))
        if shared[1] is Status.FAIL:
            fit = _fitting_rate(lambda r: swarm_radio(layout, r, "mesh", wire_size).channel,
                                cap, rate_hz)
    else:
        shared = ("link budget, distributed, if every vehicle shares one channel (mesh)",
                  Status.PASS if mesh.channel <= cap else Status.WARN)
    out.append(CheckResult(
        "link_budget_distributed_shared", shared[0], "static",
        mesh.channel, cap, "B/s", shared[1], Where(),
        f"{mission.n_agents} agents and the ground station: mesh {mesh.channel:.0f} B/s, "
        f"router {radios['router'].channel:.0f} B/s, multicast or broadcast "
        f"{mc.channel:.0f} B/s; "
        f"centralised {central_total:.0f} B/s" + fit))
    return out


FOLLOWER_SETPOINTS = ("acceleration", "velocity+acceleration", "position+velocity+acceleration")


def _setpoint_types_check(mission: Any, prof: VehicleProfile) -> CheckResult:
    """Leaders fly velocity setpoints (eq:leader), followers acceleration (eq:follower_law)."""
    have = set(prof.setpoint_types)
    missing = [] if "velocity" in have else ["velocity (leaders)"]
    if mission.n_followers and not have & set(FOLLOWER_SETPOINTS):
        missing.append("acceleration, velocity+acceleration or position+velocity+acceleration "
                       "(followers)")
    return CheckResult("setpoint_types", "setpoint types the laws need", "static",
                       float(len(missing)), 0.0, "missing",
                       Status.FAIL if missing else Status.PASS, Where(),
                       ("missing: " + "; ".join(missing)) if missing else
                       f"profile accepts: {', '.join(prof.setpoint_types)}")


def _geometry_check(mission: Any) -> CheckResult:
    rg, ra = mission.R_geom, mission.R_A
    return CheckResult("geometry", "geometry R_geom < R_A (eq:geom)", "static", rg, ra, "m",
                       Status.PASS if rg < ra else Status.FAIL, Where(),
                       "smallest goal-centred disc holding every final station")


WIND_GUST_SD = 3.0  # the gust the wind check holds against: mean + 3 standard deviations


def held_wind_m_s(c: float, k: float, authority: float) -> float:
    """The airspeed (m/s) whose drag ``c w + k w^2`` takes the whole lean ``authority``."""
    if k > 0:
        return (-c + math.sqrt(c * c + 4.0 * k * authority)) / (2.0 * k)
    return authority / c if c > 0 else math.inf


def _wind_check(mission: Any, prof: VehicleProfile) -> CheckResult | None:
    """Lean authority left after holding against the mission's ``[wind]``: the drag of the
    mean wind plus a gust of WIND_GUST_SD standard deviations (the profile's airframe drag,
    model/wind.py) against what the autopilot's lean-angle limit gives, g tan(tilt)
    (profiles.lean_authority: ArduCopter's position controller limits its acceleration
    target, the velocity PID that holds against the wind included, to it; PX4 its thrust
    tilt). FAIL when the hold takes all of it, naming the wind the vehicle holds; WARN when
    what is left is less than ``xy_acc_max`` (the limit on the laws' own setpoints: the
    sampled check measures what they command on top of the hold); None in calm air. A
    profile without a lean limit (emulated-ideal) holds within ``xy_acc_max``."""
    wind = load_wind(mission)
    if wind.calm:
        return None
    peak = wind.speed_m_s + WIND_GUST_SD * wind.turbulence_m_s
    c, k = prof.air_drag_per_s, prof.air_drag_per_m
    hold = -airframe_drag(c, k, peak, 0.0)[0]  # c peak + k peak^2
    tilt = tilt_limit_deg(prof)
    lean = lean_authority(prof)
    cap = prof.xy_acc_max if lean is None else lean
    limit_text = (f"the profile's xy_acc_max {cap:g} m/s^2" if lean is None else
                  f"the {tilt:g} deg lean limit's {cap:.2f} m/s^2")
    name = f"wind: lean to hold against {wind.describe()}"
    if not (c or k):
        return CheckResult("wind", name, "static", math.nan, cap, "m/s^2", Status.WARN,
                           Where(), f"{prof.name} has no airframe drag ([emulator] "
                           "air_drag_per_s, air_drag_per_m): the check cannot say what the "
                           "wind takes of its lean")
    left = cap - hold
    status = Status.FAIL if hold >= cap else (
        Status.WARN if lean is not None and left < prof.xy_acc_max else Status.PASS)
    detail = (f"peak {peak:g} m/s (mean + {WIND_GUST_SD:g} sd of the gusts): drag "
              f"{hold:.2f} m/s^2 of {limit_text}, {left:.2f} m/s^2 left for the laws "
              f"(their setpoints limited to xy_acc_max {prof.xy_acc_max:g} m/s^2)")
    if status is not Status.PASS:
        held = held_wind_m_s(c, k, cap)
        gusts = WIND_GUST_SD * wind.turbulence_m_s
        detail += (f"; it holds {held:.1f} m/s of airspeed"
                   + (f": a mean wind up to {max(held - gusts, 0.0):.1f} m/s with "
                      f"{wind.turbulence_m_s:g} m/s turbulence" if gusts else ""))
    if status is Status.FAIL:
        detail += f"; the vehicle cannot hold in {wind.describe()}"
    elif status is Status.WARN:
        detail += ": the laws' commands may find less than their limit"
    return CheckResult("wind", name, "static", hold, cap, "m/s^2", status, Where(), detail)
