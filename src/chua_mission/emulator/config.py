"""Configuration of emulated vehicles and of the faults injected into them (frozen dataclasses).

A :class:`VehicleConfig` says everything one emulated vehicle needs: system id, autopilot
flavour (PX4 or ArduPilot Copter), vehicle profile (limits, parameters, velocity loop), home,
initial state, control period, link behaviour and faults. :func:`parse_fault` reads the
``--fault`` strings of ``chua-mission emulate`` (``fleet_file.py`` reads fleet TOML files);
it raises :class:`~chua_mission.errors.ConfigError` naming the field, the value and the rule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from chua_mission.errors import ConfigError
from chua_mission.mavlink.flavour import FLAVOURS as AUTOPILOTS
from chua_mission.mavlink.flavour import of_profile
from chua_mission.model.wind import CALM, Wind
from chua_mission.profiles import (
    VehicleProfile,
    builtin_profile_path,
    load_profile,
)

MISSION_FAULTS = ("no-response", "first-response-dropped", "wrong-sequence", "error-ack",
                  "missing-final-ack", "duplicate-request", "stall-once")
COMMAND_FAULTS = ("no-ack", "fail-once", "in-progress", "denied-once")
START_MODES = ("landed", "hold", "offboard")
FLAVOURS = tuple(AUTOPILOTS)  # the family names of mavlink/flavour.py

DEFAULT_HOME = (47.397742, 8.545594, 488.0)  # deg, deg, m AMSL (PX4 SITL's default home)
DEFAULT_BASE_PORT = 14580
DEFAULT_STREAM_RATES_HZ = {
    "LOCAL_POSITION_NED": 10.0,
    "GLOBAL_POSITION_INT": 10.0,
    "ATTITUDE": 10.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "HOME_POSITION": 0.5,
    "MISSION_CURRENT": 1.0,
    # off by default; PX4 SIH's companion instance streams them at 50 Hz
    # (emulator.telemetry.PX4_COMPANION_STREAMS_HZ)
    "ATTITUDE_QUATERNION": 0.0,
    "ATTITUDE_TARGET": 0.0,
    "POSITION_TARGET_LOCAL_NED": 0.0,
    "SERVO_OUTPUT_RAW": 0.0,
}


@dataclass(frozen=True)
class FaultConfig:
    """Faults after QGroundControl MockLink's model; all off by default.

    mission: one of :data:`MISSION_FAULTS` (the shared ``mavlink.mission_server.MissionServer``
      implements them):
      ``no-response``: every mission message is ignored;
      ``first-response-dropped``: the first answer to each new operation (MISSION_COUNT,
      MISSION_REQUEST_LIST, MISSION_CLEAR_ALL) is not sent; the client's retry then succeeds;
      ``wrong-sequence``: uploads: the first MISSION_REQUEST_INT asks for seq + 1 (an item
      the client sends for it is dropped and the expected one re-requested); downloads: the
      first item sent is the wrong one (seq + 1), the client must drop it and ask again;
      ``error-ack``: uploads, downloads and clears are answered MISSION_ACK MAV_MISSION_ERROR;
      ``missing-final-ack``: uploads are stored but the final MISSION_ACK is never sent (the
      client times out and can read the mission back to see it arrived);
      ``duplicate-request``: uploads: each item is requested twice the first time, as a
      vehicle on a slow machine whose re-request crossed the item, so a late copy of each
      item arrives after the vehicle moved on: the PX4 flavour ignores it, the ArduPilot
      flavour answers MISSION_ACK MAV_MISSION_INVALID_SEQUENCE and keeps the transfer open
      (as each autopilot does with any item it does not expect);
      ``stall-once``: the first upload or download goes silent after its first item until
      the client starts the transfer over.
    command: one of :data:`COMMAND_FAULTS`, for the commands in ``command_ids`` (all when empty):
      ``no-ack``: never acknowledged, never executed;
      ``fail-once``: the first attempt gets MAV_RESULT_TEMPORARILY_REJECTED, a retry works;
      ``in-progress``: MAV_RESULT_IN_PROGRESS at once, the result ``in_progress_s`` later;
      ``denied-once``: the first attempt gets MAV_RESULT_DENIED (PX4's answer to a
      REQUEST_MESSAGE whose stream has nothing new since its last send), later ones work.
    link_loss: fraction 0..1 of datagrams dropped in each direction (seeded).
    link_latency_s: s, one-way delay of every datagram in each direction (wall time).
    outage: (start, end) s of vehicle time during which nothing gets through either way.
    fpe_trap: ArduPilot flavour only: model ArduCopter SITL's floating-point-exception traps
      (SIM_FLOAT_EXCEPT 1): a NaN in a param its command handler compares ends the vehicle
      (no ACK, silent from then on). Off: the flight-controller behaviour (NaN compares false).
    unhealthy: (bits, from_s, until_s): SYS_STATUS reports the sensor ``bits`` unhealthy from
      vehicle time ``from_s`` until ``until_s`` (PX4 SIH reports xy position control, 0x4000,
      unhealthy for a few seconds after boot, and sometimes healthy for a moment first).
    """

    mission: str | None = None
    command: str | None = None
    command_ids: tuple[int, ...] = ()
    in_progress_s: float = 0.5
    link_loss: float = 0.0
    link_latency_s: float = 0.0
    outage: tuple[float, float] | None = None
    fpe_trap: bool = False
    unhealthy: tuple[int, float, float] | None = None

    def __post_init__(self) -> None:
        if self.mission is not None and self.mission not in MISSION_FAULTS:
            raise ConfigError("fault.mission", self.mission,
                              f"must be one of {', '.join(MISSION_FAULTS)}")
        if self.command is not None and self.command not in COMMAND_FAULTS:
            raise ConfigError("fault.command", self.command,
                              f"must be one of {', '.join(COMMAND_FAULTS)}")
        if not 0.0 <= self.link_loss <= 1.0:
            raise ConfigError("fault.loss", self.link_loss, "must be a fraction in [0, 1]")
        if not (self.link_latency_s >= 0.0 and math.isfinite(self.link_latency_s)):
            raise ConfigError("fault.latency", self.link_latency_s, "must be >= 0 s")
        if not self.in_progress_s >= 0.0:
            raise ConfigError("fault.in_progress_s", self.in_progress_s, "must be >= 0 s")
        if self.unhealthy is not None and not (self.unhealthy[0] > 0 and
                                               0.0 <= self.unhealthy[1] <= self.unhealthy[2]):
            raise ConfigError("fault.unhealthy", self.unhealthy,
                              "must be BITS:UNTIL_S or BITS:FROM_S:UNTIL_S with BITS > 0 and "
                              "0 <= FROM_S <= UNTIL_S")
        if self.outage is not None and not (0.0 <= self.outage[0] < self.outage[1]):
            raise ConfigError("fault.outage", self.outage,
                              "must be START:END with 0 <= START < END")

    def commands_affected(self, command: int) -> bool:
        return self.command is not None and (not self.command_ids or command in self.command_ids)


NO_FAULTS = FaultConfig()


@dataclass(frozen=True)
class VehicleConfig:
    """One emulated vehicle. Positions are NED metres about ``home``; times are seconds.

    system_id: MAVLink system id (1..255); component id is always 1 (autopilot).
    flavour: ``px4`` or ``ardupilot`` (protocol behaviour); ``None`` takes the profile's
      flavour (``emulated`` profiles behave as PX4).
    profile: limits, velocity loop, parameters (default ``vehicles/px4-multicopter.toml``).
    home: (latitude deg, longitude deg, altitude m AMSL) of the local NED origin.
    initial_position_ned, initial_velocity_ned: state at t = 0 (m, m/s).
    start_mode: ``landed`` (disarmed on the ground), ``hold`` (armed, airborne, holding its
      initial position) or ``offboard`` (armed, airborne, already in offboard/GUIDED; its
      initial velocity is kept until the first setpoint).
    period_s: dynamics step (s); also the lockstep tick.
    latency_s: setpoint/command actuation latency in vehicle time (whole periods).
    position_noise_m: standard deviation of the noise added to reported positions.
    seed: seed of the vehicle's RNG (noise, link loss).
    port: UDP port to listen on (0 = OS-chosen); push_to: addresses it also sends to.
    signing_key: 32-byte MAVLink 2 signing key (or None).
    stream_rates_hz: initial stream rates, message name -> Hz (0 disables).
    wind: the wind it flies in (:mod:`chua_mission.model.wind`; turbulence seeded with
      ``wind.vehicle_seed(system_id)``, its length scale from the initial altitude unless
      given).
    """

    system_id: int = 1
    flavour: str | None = None
    profile: VehicleProfile | None = None
    home: tuple[float, float, float] = DEFAULT_HOME
    initial_position_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_velocity_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_mode: str = "landed"
    period_s: float = 0.02
    latency_s: float = 0.0
    position_noise_m: float = 0.0
    seed: int = 0
    host: str = "127.0.0.1"
    port: int = 0
    push_to: tuple[tuple[str, int], ...] = ()
    signing_key: bytes | None = None
    stream_rates_hz: dict[str, float] = field(default_factory=dict)
    faults: FaultConfig = NO_FAULTS
    wind: Wind = CALM

    def __post_init__(self) -> None:
        if not 1 <= self.system_id <= 255:
            raise ConfigError("system_id", self.system_id, "must be in 1..255")
        if self.flavour is not None and self.flavour not in FLAVOURS:
            raise ConfigError("flavour", self.flavour, f"must be one of {', '.join(FLAVOURS)}")
        if self.start_mode not in START_MODES:
            raise ConfigError("start_mode", self.start_mode,
                              f"must be one of {', '.join(START_MODES)}")
        if self.start_mode == "landed" and self.initial_position_ned[2] < 0:
            raise ConfigError("initial_position_ned", self.initial_position_ned,
                              "a landed vehicle must start on the ground (down >= 0); "
                              "use start_mode hold or offboard to start airborne")
        if not (self.period_s > 0 and math.isfinite(self.period_s)):
            raise ConfigError("period_s", self.period_s, "must be a finite number > 0")
        if not self.latency_s >= 0:
            raise ConfigError("latency_s", self.latency_s, "must be >= 0")
        if not self.position_noise_m >= 0:
            raise ConfigError("position_noise_m", self.position_noise_m, "must be >= 0")
        if not -90 <= self.home[0] <= 90 or not -180 <= self.home[1] <= 180:
            raise ConfigError("home", self.home, "latitude must be in [-90, 90] and longitude "
                              "in [-180, 180] degrees")
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ConfigError("signing_key", self.signing_key.hex(), "must be 32 bytes (64 hex)")
        if not 0 <= self.port <= 65535:
            raise ConfigError("port", self.port, "must be in 0..65535")
        for name, hz in self.stream_rates_hz.items():
            if name not in DEFAULT_STREAM_RATES_HZ:
                raise ConfigError(f"stream_rates_hz.{name}", hz, "must name one of "
                                  + ", ".join(DEFAULT_STREAM_RATES_HZ))
            if not (hz >= 0 and math.isfinite(hz)):
                raise ConfigError(f"stream_rates_hz.{name}", hz, "must be a finite rate >= 0")

    @property
    def resolved_profile(self) -> VehicleProfile:
        return self.profile or default_profile()

    @property
    def resolved_flavour(self) -> str:
        if self.flavour is not None:
            return self.flavour
        return of_profile(self.resolved_profile.flavour).name


_DEFAULT_PROFILE: list[VehicleProfile] = []


def default_profile() -> VehicleProfile:
    """``vehicles/px4-multicopter.toml``, loaded once."""
    if not _DEFAULT_PROFILE:
        _DEFAULT_PROFILE.append(load_profile(builtin_profile_path("px4-multicopter")))
    return _DEFAULT_PROFILE[0]


def parse_signing_key(text: str, source: str = "--signing-key") -> bytes:
    """A 64-hex-digit signing key."""
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise ConfigError(source, text, "must be 64 hexadecimal digits (a 32-byte key)") from None
    if len(key) != 32:
        raise ConfigError(source, text, "must be 64 hexadecimal digits (a 32-byte key)")
    return key


def parse_fault(text: str, base: FaultConfig = NO_FAULTS, source: str = "--fault") -> FaultConfig:
    """Add one ``KIND=VALUE`` fault to ``base``.

    Accepted: ``mission=<mode>``, ``command=<mode>[@CMD[,CMD...]]``, ``loss=<percent>``,
    ``latency=<ms>``, ``outage=<start_s>:<end_s>``, ``in-progress=<s>``, ``fpe=trap|off``,
    ``unhealthy=<bits>:[<from_s>:]<until_s>`` (bits decimal or 0x hex).
    """
    kind, sep, value = text.partition("=")
    if not sep:
        raise ConfigError(source, text, "must be KIND=VALUE with KIND one of mission, command, "
                          "loss, latency, outage, in-progress, fpe, unhealthy")
    try:
        if kind == "mission":
            return replace(base, mission=value)
        if kind == "command":
            mode, _, ids = value.partition("@")
            cmd_ids = tuple(int(c) for c in ids.split(",")) if ids else ()
            return replace(base, command=mode, command_ids=cmd_ids)
        if kind == "loss":  # PERCENT on the command line and in files
            pct = float(value)
            if not 0.0 <= pct <= 100.0:
                raise ConfigError(source, text, "loss is a percentage in [0, 100]")
            return replace(base, link_loss=pct / 100.0)
        if kind == "latency":
            return replace(base, link_latency_s=float(value) / 1000.0)
        if kind == "in-progress":
            return replace(base, in_progress_s=float(value))
        if kind == "outage":
            start, _, end = value.partition(":")
            return replace(base, outage=(float(start), float(end)))
        if kind == "unhealthy":
            bits, _, window = value.partition(":")
            start, _, until = window.rpartition(":")
            return replace(base, unhealthy=(int(bits, 0), float(start or 0.0), float(until)))
        if kind == "fpe":
            if value not in ("trap", "off"):
                raise ConfigError(source, text, "fpe must be 'trap' or 'off'")
            return replace(base, fpe_trap=value == "trap")
    except ConfigError as exc:
        raise ConfigError(source, text, exc.rule) from None
    except ValueError:
        raise ConfigError(source, text, "has a value that is not a number") from None
    raise ConfigError(source, text, "KIND must be one of mission, command, loss, latency, "
                      "outage, in-progress, fpe, unhealthy")


def parse_faults(items: list[str] | tuple[str, ...], source: str = "--fault") -> FaultConfig:
    faults = NO_FAULTS
    for item in items:
        faults = parse_fault(item, faults, source)
    return faults
