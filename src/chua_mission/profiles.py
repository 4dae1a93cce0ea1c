"""Vehicle profiles (``vehicles/*.toml``): limits and behaviour of one type of vehicle.

The same file feeds the feasibility check (``chua-mission check``), the mission runner (which
setpoint types to send, offboard-loss timeout) and the emulator (which limits to saturate at
and which parameters to publish over the parameter protocol).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from chua_mission.errors import ConfigError
from chua_mission.mavlink.flavour import ARDUPILOT, PX4, of_profile
from chua_mission.mavlink.flavour import FLAVOURS as AUTOPILOTS
from chua_mission.model.response import ResponseModel
from chua_mission.tomlfields import Table, load_toml

FLAVOURS = (*AUTOPILOTS, "emulated")  # the autopilot families, or the ideal vehicle
SETPOINT_TYPES = (
    "position",
    "velocity",
    "acceleration",
    "position+velocity",
    "position+velocity+acceleration",
    "velocity+acceleration",
)
VELOCITY_TRACKING = ("kinematic", "first-order")
SETPOINT_MODES = ("paper", "tracking", "tracking-leaders")


@dataclass(frozen=True)
class VehicleProfile:
    """Limits (SI units) and autopilot behaviour of a vehicle type."""

    name: str
    flavour: str  # px4 | ardupilot | emulated
    xy_vel_max: float  # m/s, horizontal speed limit
    z_vel_max_up: float  # m/s
    z_vel_max_dn: float  # m/s
    xy_acc_max: float  # m/s^2, horizontal acceleration limit
    z_acc_max: float  # m/s^2
    jerk_max: float | None  # m/s^3, None where the autopilot has no jerk limit
    setpoint_types: tuple[str, ...]
    setpoint_rate_hz: float  # Hz, rate the runner streams setpoints at
    latency_s: float  # s, setpoint-to-actuation latency assumed by the check
    offboard_loss_timeout_s: float  # s, COM_OF_LOSS_T (PX4) or GUID_TIMEOUT (ArduPilot)
    link_capacity_Bps: float  # bytes/s per vehicle link
    safety_radius_m: float  # m, radius of the disc each vehicle must keep clear
    acceleration_as_velocity_feedforward: bool = False
    # "paper": the laws' velocity (leaders) / acceleration (followers) commands as they are;
    # "tracking": each command integrated into a position target sent with its velocity (and
    # acceleration) as feedforward, so the autopilot's own position loop removes what its
    # velocity loop leaves (drag, steady-state gain < 1)
    setpoints: str = "paper"
    velocity_tracking: str = "first-order"  # emulator inner velocity loop
    velocity_loop_gain: float = 4.0  # 1/s, emulator first-order velocity loop bandwidth
    # the autopilot's horizontal position estimate wanders about the truth: a first-order
    # Gauss-Markov error of this standard deviation per axis and correlation time (PX4 SIH's
    # EKF2: up to ~0.5 m from SIH's true state in hover, ~1 m of drift over a few seconds)
    estimate_wander_m: float = 0.0  # m
    estimate_wander_tau_s: float = 3.0  # s
    # linear c (1/s) and quadratic k (1/m) airframe drag: the wind adds c w + k (|v| v -
    # |v - w| (v - w)) m/s^2 to the emulated vehicle (model/wind.py); 0: it does not push it
    air_drag_per_s: float = 0.0
    air_drag_per_m: float = 0.0
    # 1/s^2: the integral gain of the PID an ArduPilot autopilot closes around the target it
    # shapes from each setpoint, against disturbances only (emulator/dynamics.InnerLoop._reject)
    disturbance_integral_gain: float = 0.0
    parameters: dict[str, float] = field(default_factory=dict)  # autopilot names -> values
    # parameters the profile's figures assume and the autopilot's defaults do not have:
    # `fly` reads them at connect and warns where a vehicle differs, `sitl start` sets them,
    # an emulated vehicle starts with them
    tuning: dict[str, float] = field(default_factory=dict)
    telemetry_rate_hz: float | None = None  # Hz, position/attitude streams; None: setpoint rate
    source: str | None = None
    # identified horizontal inner loop ([response]; default: the emulator's first-order loop)
    response: ResponseModel = field(default_factory=ResponseModel)
    response_data: str | None = None  # step-test CSV the response was fitted from
    response_free: tuple[str, ...] = ()  # parameters the fit left free (the rest fixed)
    response_identified: bool = False  # the profile has a [response] table
    # "fixed": the dead time was chosen outside the fit (the rest fitted at it); "grid": the
    # fit's own grid search chose it
    response_fit_dead_time: str = "grid"
    # deg: the largest lean the autopilot's position controller commands ([limits]
    # tilt_max_deg); None: the autopilot's parameter in [tuning]/[parameters], else its
    # default (tilt_limit_deg)
    tilt_max_deg: float | None = None

    @property
    def finite_jerk(self) -> bool:
        return self.jerk_max is not None and math.isfinite(self.jerk_max)


def load_profile(path: str | Path) -> VehicleProfile:
    """Load and validate a vehicle profile TOML file."""
    src = str(path)
    root = Table(load_toml(path), "", src)
    root.reject_unknown({"profile", "limits", "offboard", "link", "safety", "emulator",
                         "parameters", "tuning", "response"})
    prof = root.table("profile")
    lim = root.table("limits")
    off = root.table("offboard")
    link = root.table("link")
    safety = root.table("safety")
    emu = root.table("emulator", required=False)
    params = root.table("parameters", required=False)
    tune = root.table("tuning", required=False)

    types = _setpoint_types(off)
    jerk = lim.float("jerk_max", None, gt=0, allow_inf=True)
    k_v = emu.float("velocity_loop_gain", 4.0, gt=0)
    response, data, free, fit_dead_time = _load_response(root, k_v)
    parameters = {key: params.float(key, allow_inf=False) for key in params.data}
    tuning = _tuning(tune)
    return VehicleProfile(
        name=prof.str("name"),
        flavour=prof.str("flavour", choices=FLAVOURS),
        xy_vel_max=lim.float("xy_vel_max", gt=0, allow_inf=True),
        z_vel_max_up=lim.float("z_vel_max_up", gt=0, allow_inf=True),
        z_vel_max_dn=lim.float("z_vel_max_dn", gt=0, allow_inf=True),
        xy_acc_max=lim.float("xy_acc_max", gt=0, allow_inf=True),
        z_acc_max=lim.float("z_acc_max", gt=0, allow_inf=True),
        jerk_max=jerk,
        setpoint_types=tuple(types),
        setpoint_rate_hz=off.float("setpoint_rate_hz", gt=0),
        latency_s=off.float("latency_s", ge=0),
        offboard_loss_timeout_s=off.float("loss_timeout_s", gt=0),
        link_capacity_Bps=link.float("capacity_bytes_per_s", gt=0, allow_inf=True),
        safety_radius_m=safety.float("radius_m", ge=0),
        acceleration_as_velocity_feedforward=off.bool(
            "acceleration_as_velocity_feedforward", False),
        setpoints=off.str("setpoints", "paper", choices=SETPOINT_MODES),
        velocity_tracking=emu.str("velocity_tracking", "first-order", choices=VELOCITY_TRACKING),
        estimate_wander_m=emu.float("estimate_wander_m", 0.0, ge=0),
        estimate_wander_tau_s=emu.float("estimate_wander_tau_s", 3.0, gt=0),
        air_drag_per_s=emu.float("air_drag_per_s", 0.0, ge=0),
        air_drag_per_m=emu.float("air_drag_per_m", 0.0, ge=0),
        disturbance_integral_gain=emu.float("disturbance_integral_gain", 0.0, ge=0),
        velocity_loop_gain=response.velocity_loop_gain,
        parameters=parameters,
        tuning=tuning,
        telemetry_rate_hz=link.float("telemetry_rate_hz", None, gt=0),
        source=src,
        response=response,
        response_data=data,
        response_free=free,
        response_identified=root.has("response"),
        response_fit_dead_time=fit_dead_time,
        tilt_max_deg=lim.float("tilt_max_deg", None, gt=0, lt=90),
    )


def _setpoint_types(off: Table) -> list[str]:
    """``[offboard] setpoint_types``: a non-empty array of known setpoint types."""
    types = off.raw("setpoint_types")
    if not isinstance(types, list) or not types:
        raise off.error("setpoint_types", types, "must be a non-empty array of setpoint types")
    for t in types:
        if t not in SETPOINT_TYPES:
            raise off.error("setpoint_types", t, f"must be one of {', '.join(SETPOINT_TYPES)}")
    return types


def _tuning(tune: Table) -> dict[str, float]:
    """``[tuning]``: autopilot parameters (REAL32) set at start, names of at most 16 bytes."""
    tuning = {key: tune.float(key, allow_inf=False) for key in tune.data}
    for key in tuning:
        if len(key) > 16:  # PARAM_SET's param_id is 16 bytes
            raise tune.error(key, tuning[key], "a parameter name has at most 16 characters")
    return tuning


RESPONSE_FIELDS = {  # TOML key -> (ResponseModel field, rule kwargs, unit)
    "dead_time_s": ("dead_time_s", {"ge": 0, "le": 2.0}),
    "velocity_loop_gain_per_s": ("velocity_loop_gain", {"gt": 0, "le": 100.0}),
    "drag_per_s": ("drag_per_s", {"ge": 0, "le": 20.0}),
    "acceleration_ff_gain": ("acceleration_ff_gain", {"ge": 0, "le": 5.0}),
    "acceleration_gain": ("acceleration_gain", {"ge": 0, "le": 5.0}),
    "acc_max_mps2": ("acc_max", {"gt": 0, "allow_inf": True}),
    "jerk_max_mps3": ("jerk_max", {"gt": 0, "allow_inf": True}),
    "acceleration_drag_per_s": ("acceleration_drag_per_s", {"ge": 0, "le": 20.0}),
    "velocity_loop_integral_gain_per_s2": ("velocity_loop_integral_gain", {"ge": 0, "le": 50.0}),
    "acceleration_lag_s": ("acceleration_lag_s", {"ge": 0, "le": 1.0}),
}


def _load_response(root: Table, k_v: float
                   ) -> tuple[ResponseModel, str | None, tuple[str, ...], str]:
    """The ``[response]`` table: the identified inner loop of
    :mod:`chua_mission.model.response`. Every key is optional; a profile without the table
    gets a delay-free first-order loop of the ``[emulator]`` velocity_loop_gain (what the
    emulator flew before identified models), and no drag, unit gains and no limits."""
    from chua_mission.model.response import PARAMS

    tab = root.table("response", required=False)
    tab.reject_unknown(set(RESPONSE_FIELDS) | {"data", "fit_free", "fit_dead_time", "note"})
    fit_dead_time = tab.str("fit_dead_time", "grid", choices=("grid", "fixed"))
    kw: dict[str, float] = {"velocity_loop_gain": k_v}
    for key, (name, rule) in RESPONSE_FIELDS.items():
        if tab.has(key):
            kw[name] = tab.float(key, **rule)
    if tab.has("note"):
        tab.str("note")
    data = tab.str("data", None)
    free = tab.raw("fit_free", [])
    if not isinstance(free, list) or any(f not in PARAMS[1:] for f in free):
        raise tab.error("fit_free", free, f"must be an array of names from {', '.join(PARAMS[1:])}")
    return ResponseModel(**kw), data, tuple(free), fit_dead_time


# the autopilot's horizontal position loop gain (1/s): PX4 MPC_XY_P, ArduCopter PSC_POSXY_P,
# with their defaults; what closes a tracking setpoint's position target
POSITION_GAIN_PARAM = {PX4.name: "MPC_XY_P", ARDUPILOT.name: "PSC_POSXY_P"}
POSITION_GAIN_DEFAULT = {PX4.name: 0.95, ARDUPILOT.name: 1.0}


def position_gain(profile: VehicleProfile, flavour: str | None = None) -> float | None:
    """The horizontal position gain a vehicle of ``profile`` flies with: its [tuning], else
    its [parameters], else the autopilot's default; ``flavour`` the autopilot's (default the
    profile's); None for the emulated-ideal flavour (no autopilot)."""
    if profile.flavour == "emulated":
        return None
    flavour = flavour or of_profile(profile.flavour).name
    name = POSITION_GAIN_PARAM[flavour]
    return float(profile.tuning.get(name, profile.parameters.get(
        name, POSITION_GAIN_DEFAULT[flavour])))


# the autopilot's lean-angle limit on what its position controller commands (the velocity
# PID's output included): ArduCopter PSC_ANGLE_MAX (deg; 0: ANGLE_MAX, centidegrees, default
# 3000 in ArduCopter's source and on the SITL build), PX4 MPC_TILTMAX_AIR (deg, default 45)
TILT_DEFAULT_DEG = {PX4.name: 45.0, ARDUPILOT.name: 30.0}
TILT_PARAMS = {ARDUPILOT.name: ("PSC_ANGLE_MAX", "ANGLE_MAX"), PX4.name: ("MPC_TILTMAX_AIR",)}
TILT_PARAM_UNIT = {"ANGLE_MAX": 100.0}  # per degree (ANGLE_MAX is in centidegrees; others 1)


def tilt_from_parameters(flavour: str, params: dict[str, float]) -> float | None:
    """The lean-angle limit (deg) that an autopilot of ``flavour`` with these parameter
    values flies with (TILT_PARAMS, the first that says: one before the last says only when
    > 0, as ArduCopter's PSC_ANGLE_MAX 0 means ANGLE_MAX); None when they do not say."""
    *first, last = TILT_PARAMS[of_profile(flavour).name]
    for name in first:
        if params.get(name, 0.0) > 0:
            return float(params[name])
    if last not in params:
        return None
    return float(params[last]) / TILT_PARAM_UNIT[last] if last in TILT_PARAM_UNIT \
        else float(params[last])


def tilt_limit_deg(profile: VehicleProfile) -> float | None:
    """The lean-angle limit (deg) a vehicle of ``profile`` flies with: its ``[limits]
    tilt_max_deg``, else the autopilot's parameter in its [tuning], else in its [parameters],
    else the autopilot's default; None for the emulated-ideal flavour without one (no
    autopilot: no lean limit)."""
    if profile.tilt_max_deg is not None:
        return profile.tilt_max_deg
    if profile.flavour == "emulated":
        return None
    flavour = of_profile(profile.flavour).name
    tilt = tilt_from_parameters(flavour, {**profile.parameters, **profile.tuning})
    return TILT_DEFAULT_DEG[flavour] if tilt is None else tilt


def lean_authority(profile: VehicleProfile) -> float | None:
    """The horizontal acceleration (m/s^2) the lean-angle limit allows, g tan(tilt): what
    holds the vehicle against the wind and carries the laws' commands on top; None without
    a limit (:func:`tilt_limit_deg`)."""
    from chua_mission.mavlink.frames import tilt_acceleration_limit

    tilt = tilt_limit_deg(profile)
    return None if tilt is None else tilt_acceleration_limit(tilt)


def builtin_profile_path(name: str) -> Path:
    """``vehicles/<name>.toml`` of the repository (for defaults and tests)."""
    return Path(__file__).resolve().parents[2] / "vehicles" / f"{name}.toml"


def resolve_profile(name: str, base: Path | None = None, source: str | None = None,
                    field: str = "profile") -> VehicleProfile:
    """Load a profile given as a path (relative to ``base``, e.g. the folder of the file that
    names it, then to the working directory) or as the name of a shipped profile under
    ``vehicles/`` (``px4-multicopter``). The one place profile names are resolved."""
    candidates = []
    p = Path(name)
    if base is not None and not p.is_absolute():
        candidates.append(base / p)
    candidates.append(p)
    if p.suffix == "" and len(p.parts) == 1:
        candidates.append(builtin_profile_path(name))
    for c in candidates:
        if c.is_file():
            return load_profile(c)
    raise ConfigError(field, name, "no such vehicle profile (a path to a .toml file or a name "
                      "under vehicles/)", source)


def format_response(model: ResponseModel, data: str | None = None,
                    free: tuple[str, ...] = (), note: str | None = None) -> str:
    """The ``[response]`` TOML table for ``model`` (what ``chua-mission identify`` writes)."""
    lines = ["[response]"]
    if note:
        lines.append(f'note = "{note}"')
    units = {"dead_time_s": "s", "velocity_loop_gain_per_s": "1/s, velocity loop bandwidth",
             "drag_per_s": "1/s, linear drag", "acceleration_ff_gain": "on feedforward",
             "acceleration_gain": "on acceleration-only setpoints",
             "acc_max_mps2": "m/s^2", "jerk_max_mps3": "m/s^3",
             "acceleration_drag_per_s": "1/s, drag under acceleration-only setpoints",
             "velocity_loop_integral_gain_per_s2": "1/s^2, integral of the velocity error",
             "acceleration_lag_s": "s, the tilt's first-order lag"}
    for key, (name, _) in RESPONSE_FIELDS.items():
        x = getattr(model, name)
        if x is None or (name in ("velocity_loop_integral_gain", "acceleration_lag_s")
                         and x == 0.0):
            continue  # c_acc = c; no integrator; no lag
        val = "inf" if math.isinf(x) else f"{x:.4g}"
        lines.append(f"{key} = {val:<10s} # {units[key]}")
    if data:
        lines.append(f'data = "{data}"')
    if free:
        lines.append("fit_free = [" + ", ".join(f'"{f}"' for f in free) + "]")
    return "\n".join(lines) + "\n"
