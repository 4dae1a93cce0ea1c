"""Fleet TOML files for the emulator (:func:`read_fleet_file`, the file ``fly`` reads,
``missions/fleets/*.toml``, or the deprecated ``[[vehicle]]`` format), where the vehicle of a
fly connection string listens (:func:`binding`), and numbered fleets (:func:`numbered_configs`).
Errors are :class:`~chua_mission.errors.ConfigError` naming the field, the value and the rule.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, replace
from pathlib import Path

from chua_mission.emulator.config import (
    DEFAULT_STREAM_RATES_HZ,
    FLAVOURS,
    START_MODES,
    VehicleConfig,
    parse_faults,
    parse_signing_key,
)
from chua_mission.errors import ConfigError
from chua_mission.profiles import resolve_profile
from chua_mission.tomlfields import Table, load_toml

_FLEET_KEYS = {"defaults", "vehicle"}
_VEHICLE_KEYS = {"system_id", "flavour", "profile", "home", "initial_position_ned",
                 "initial_velocity_ned", "start_mode", "period_s", "latency_s",
                 "position_noise_m", "seed", "port", "faults", "streams", "signing_key"}


def _vehicle_from_table(t: Table, base: VehicleConfig, folder: Path) -> VehicleConfig:
    t.reject_unknown(_VEHICLE_KEYS)
    kw: dict = {}
    if t.has("system_id"):
        kw["system_id"] = t.int("system_id", ge=1, le=255)
    if t.has("flavour"):
        kw["flavour"] = t.str("flavour", choices=FLAVOURS)
    if t.has("profile"):
        kw["profile"] = resolve_profile(t.str("profile"), folder, t.source, t.field("profile"))
    if t.has("home"):
        kw["home"] = t.floats("home", length=3)
    if t.has("initial_position_ned"):
        kw["initial_position_ned"] = t.floats("initial_position_ned", length=3)
    if t.has("initial_velocity_ned"):
        kw["initial_velocity_ned"] = t.floats("initial_velocity_ned", length=3)
    if t.has("start_mode"):
        kw["start_mode"] = t.str("start_mode", choices=START_MODES)
    if t.has("period_s"):
        kw["period_s"] = t.float("period_s", gt=0)
    if t.has("latency_s"):
        kw["latency_s"] = t.float("latency_s", ge=0)
    if t.has("position_noise_m"):
        kw["position_noise_m"] = t.float("position_noise_m", ge=0)
    if t.has("seed"):
        kw["seed"] = t.int("seed", ge=0)
    if t.has("port"):
        kw["port"] = t.int("port", ge=0, le=65535)
    if t.has("signing_key"):
        kw["signing_key"] = parse_signing_key(t.str("signing_key"), t.field("signing_key"))
    if t.has("streams"):
        st = t.table("streams")
        rates = dict(base.stream_rates_hz)
        for name in st.data:
            if name not in DEFAULT_STREAM_RATES_HZ:
                raise st.error(name, st.data[name], "must name one of "
                               + ", ".join(DEFAULT_STREAM_RATES_HZ))
            rates[name] = st.float(name, ge=0)
        kw["stream_rates_hz"] = rates
    if t.has("faults"):
        raw = t.raw("faults")
        if not isinstance(raw, list) or not all(isinstance(x, str) for x in raw):
            raise t.error("faults", raw, "must be an array of KIND=VALUE strings")
        kw["faults"] = parse_faults(raw, t.field("faults"))
    try:
        return replace(base, **kw)
    except ConfigError as exc:
        raise ConfigError(t.field(exc.field), exc.value, exc.rule, t.source) from None


# keys of [emulator] and [agent.emulator] in a fly fleet file: the agent gives the system id,
# the profile and (through its connection) the port
AGENT_EMULATOR_KEYS = _VEHICLE_KEYS - {"system_id", "profile", "port"}


@dataclass(frozen=True)
class FleetFile:
    """What a fleet file asks the emulator for.

    configs: one VehicleConfig per vehicle, in file order; bound: True when the file's
    connections fixed every port (a fly fleet, ``[[agent]]``), False for the old
    ``[[vehicle]]`` format whose ports come from ``--base-port``; warning: a deprecation
    notice to show the user, or None; speed: the fleet's ``[fleet] speed`` (vehicle s per
    wall s).
    """

    configs: tuple[VehicleConfig, ...]
    bound: bool
    warning: str | None = None
    labels: tuple[str, ...] = ()  # the agent each vehicle flies (L1, F1.2, ...), fly format
    speed: float = 1.0


DEPRECATED_VEHICLE_FORMAT = (
    "the [[vehicle]] fleet format is deprecated and will be removed in the next release: "
    "write the fleet `chua-mission fly` reads ([[agent]] with role, cluster, system_id, "
    "connection, profile; emulator-only keys in [agent.emulator]), see docs/formats.md")


def binding(connection: str, field_name: str = "connection", source: str | None = None,
            host: str = "127.0.0.1") -> tuple[str, int, tuple[tuple[str, int], ...]]:
    """Where the emulated vehicle of a fly connection string listens and whom it pushes to.

    The connection string says what the *client* (``fly``) does; the vehicle does the other
    half: ``udpout:H:P`` (the client sends to H:P) -> the vehicle listens on H:P;
    ``udpin:H:P`` or ``udp:H:P`` (the client listens on P, as for PX4 SITL's 14540+i) -> the
    vehicle listens on an OS-chosen port of ``host`` and pushes to H:P (127.0.0.1 when H is
    0.0.0.0). Returns (listen host, listen port, push_to). TCP and serial links cannot be
    emulated (the emulator serves UDP): a ConfigError says so.
    """
    kind, _, rest = connection.partition(":")
    addr, _, port_text = rest.rpartition(":")
    if kind in ("udpin", "udpout", "udp") and addr and port_text.isdigit():
        port = int(port_text)
        if kind == "udpout":
            return addr, port, ()
        if port == 0:
            raise ConfigError(field_name, connection, "udpin port 0 (OS-chosen) gives the "
                              "emulated vehicle no address to push to", source)
        target = "127.0.0.1" if addr in ("0.0.0.0", "::", "") else addr
        return host, 0, ((target, port),)
    raise ConfigError(field_name, connection, "the emulator serves UDP only: use udpout:HOST:"
                      "PORT (the vehicle listens on PORT) or udpin:HOST:PORT (the vehicle "
                      "sends to PORT); TCP and serial links need a real autopilot or SITL",
                      source)


def _agent_fleet(path: str | Path, port_offset: int | None, host: str) -> FleetFile:
    from chua_mission.fleet import load_fleet as load_fly_fleet

    fleet = load_fly_fleet(path, port_offset)
    src = str(path)
    folder = Path(path).resolve().parent
    defaults = Table(fleet.emulator, "emulator", src)
    defaults.reject_unknown(AGENT_EMULATOR_KEYS)
    out = []
    for k, agent in enumerate(fleet.agents):
        t = Table(agent.emulator, f"agent[{k}].emulator", src)
        t.reject_unknown(AGENT_EMULATOR_KEYS)
        lhost, lport, push = binding(agent.connection, f"agent[{k}].connection", src, host)
        base = VehicleConfig(system_id=agent.system_id, profile=agent.profile,
                             seed=agent.system_id, host=lhost, port=lport, push_to=push)
        base = _vehicle_from_table(defaults, base, folder)
        out.append(_vehicle_from_table(t, base, folder))
    return FleetFile(tuple(out), True, None, tuple(a.agent_id for a in fleet.agents),
                     fleet.speed)


def read_fleet_file(path: str | Path, port_offset: int | None = None,
                    host: str = "127.0.0.1") -> FleetFile:
    """Read a fleet file for the emulator: the fly format, or the deprecated one.

    The fly format (``[[agent]]``, :mod:`chua_mission.fleet`) gives exactly the vehicles
    ``fly`` will connect to, each bound where its connection says (:func:`binding`), with
    ``[emulator]`` defaults and ``[agent.emulator]`` keys (:data:`AGENT_EMULATOR_KEYS`);
    port_offset as in :func:`chua_mission.fleet.load_fleet`. The ``[[vehicle]]`` format of
    release 0.1 is still read, with a deprecation warning.
    """
    data = load_toml(path)
    if "agent" in data:
        return _agent_fleet(path, port_offset, host)
    if "vehicle" not in data:
        raise ConfigError("agent", None, "a fleet file needs [[agent]] tables (one per "
                          "vehicle; see docs/formats.md)", str(path))
    if port_offset:
        raise ConfigError("--port-offset", port_offset, "needs a fleet file in the [[agent]] "
                          "format (this one is [[vehicle]]: use --base-port)", str(path))
    return FleetFile(tuple(_vehicle_fleet(path)), False, DEPRECATED_VEHICLE_FORMAT)


def load_fleet(path: str | Path, port_offset: int | None = None) -> list[VehicleConfig]:
    """The vehicle configs of a fleet file (:func:`read_fleet_file`; warns on the old format)."""
    ff = read_fleet_file(path, port_offset)
    if ff.warning:
        warnings.warn(ff.warning, FutureWarning, stacklevel=2)
    return list(ff.configs)


def _vehicle_fleet(path: str | Path) -> list[VehicleConfig]:
    """Read the deprecated fleet format: ``[defaults]`` and one ``[[vehicle]]`` per vehicle.

    Vehicle i (0-based) gets system id i+1 unless it names one; ``profile`` is a profile
    name under ``vehicles/`` or a path relative to the fleet file.
    """
    src = str(path)
    root = Table(load_toml(path), "", src)
    root.reject_unknown(_FLEET_KEYS)
    folder = Path(path).resolve().parent
    base = _vehicle_from_table(root.table("defaults", required=False), VehicleConfig(), folder)
    out = []
    for i, t in enumerate(root.tables("vehicle")):
        out.append(_vehicle_from_table(t, replace(base, system_id=i + 1), folder))
    ids = [c.system_id for c in out]
    if len(set(ids)) != len(ids):
        raise ConfigError("vehicle.system_id", ids, "must be unique", src)
    return out


def numbered_configs(count: int, base: VehicleConfig | None = None, *, base_port: int = 0,
                     client_port: int | None = None, shared_client_port: bool = False,
                     client_host: str = "127.0.0.1") -> list[VehicleConfig]:
    """``count`` vehicles like ``base``: vehicle i gets system id i+1, port base_port + i (or
    0 = OS-chosen when base_port is 0) and, with ``client_port``, pushes to client_port + i
    (or to client_port itself when ``shared_client_port``)."""
    base = base or VehicleConfig()
    out = []
    for i in range(count):
        push = ()
        if client_port is not None:
            push = ((client_host, client_port if shared_client_port else client_port + i),)
        out.append(replace(base, system_id=i + 1, port=base_port + i if base_port else 0,
                           push_to=push, seed=base.seed + i))
    return out
