"""Fleet files (``missions/fleets/*.toml``): which vehicle flies which agent of the swarm.

A fleet is data, not code: one ``[[agent]]`` entry per agent with its role, cluster, follower
number, MAVLink system id, connection string and vehicle profile::

    [fleet]
    name = "paper-30-sitl"
    profile = "px4-multicopter"          # default profile (a vehicles/ name or a path)
    port_offset = 0                      # added to every port below (fly/emulate
                                         # --port-offset N replaces it)
    speed = 1.0                          # simulators only: vehicle s per wall s (SITL
                                         # --speedup, emulate --speed); != 1: fly on the
                                         # vehicles' clock
    clock = "wall"                       # wall | vehicle: what fly's mission time is
                                         # (default "vehicle" when speed != 1)
    impair = "loss=10%,burst=4"          # optional: fly's and agent's links impaired
                                         # (mavlink/impair.py; --impair SPEC replaces it)
    radio = "sik"                        # optional: the radio the links ride on, for the
                                         # pre-flight check's link budget (check --radio)

    [[agent]]
    role = "generating-leader"           # generating-leader | leader | follower
    cluster = 1                          # 1-based cluster i
    system_id = 1
    connection = "udpin:0.0.0.0:14540"

    [[agent]]
    role = "follower"
    cluster = 1
    follower = 1                         # l = 1 .. n-1 within the cluster
    system_id = 4
    connection = "udpout:10.0.0.5:14580"
    profile = "vehicles/ardupilot-copter.toml"

    [agent.emulator]                     # read by `chua-mission emulate` only (see
    initial_position_ned = [0, 2, 0]     # chua_mission.emulator.config)

An ``[emulator]`` table holds emulator defaults for every agent; ``fly`` ignores both.

Distributed flights (``chua-mission agent`` on each companion computer, ``fly
--distributed`` on the ground) add, per agent, ``companion`` (the agent's own link to its
autopilot; default ``connection``) and ``swarm`` (the agent's swarm-network address,
``HOST:PORT``), and a ``[swarm]`` table: ``gcs = "HOST:PORT"`` (the ground station's swarm
address), and optionally ``router = "HOST:PORT"`` (everyone exchanges through one MAVLink
router instead of sending to each other), ``multicast = "GROUP:PORT"`` with ``interface =
"ADDRESS"`` (one datagram per message to an IPv4 multicast group) or ``broadcast =
"ADDRESS:PORT"`` (one datagram per message to a UDP broadcast address). See docs/agents.md.

Every failure is a :class:`~chua_mission.errors.ConfigError` naming the field, the value and
the rule (``fleet.toml: agent[3].system_id = 1: duplicates agent[0]``).
"""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from chua_mission.errors import ConfigError
from chua_mission.profiles import VehicleProfile, resolve_profile
from chua_mission.tomlfields import Table, load_toml

ROLES = ("generating-leader", "leader", "follower")
SPEED_RANGE = (0.01, 100.0)  # vehicle s per wall s of a simulated fleet (fleet.speed)
_CONNECTION_RE = re.compile(
    r"^(?:(?P<udp>udpin|udpout|udp):(?P<host>[^:\s]+):(?P<port>\d+)"
    r"|(?P<tcp>tcp|tcpin):(?P<thost>[^:\s]+):(?P<tport>\d+)"
    r"|serial:(?P<dev>[^:\s]+)(?::(?P<baud>\d+))?)$")


def validate_connection(text: str) -> str:
    """Check a connection string's shape; returns it. Raises ValueError with the rule."""
    m = _CONNECTION_RE.match(text)
    if not m:
        raise ValueError("must be udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or "
                         "serial:DEVICE[:BAUD]")
    port = m.group("port") or m.group("tport")
    if port is not None and not 0 <= int(port) <= 65535:
        raise ValueError("port must be in 0..65535")
    return text


def connection_port(text: str) -> int | None:
    """The port of a UDP or TCP connection string (None for serial)."""
    m = _CONNECTION_RE.match(text)
    if not m:
        return None
    port = m.group("port") or m.group("tport")
    return None if port is None else int(port)


def shift_port(text: str, offset: int) -> str:
    """``udpin:0.0.0.0:14540`` + 100 -> ``udpin:0.0.0.0:14640``; serial links unchanged.

    Raises ValueError when the shifted port leaves 1..65535.
    """
    port = connection_port(text)
    if not port or offset == 0:  # serial, or udpin port 0 (OS-chosen)
        return text
    new = port + offset
    if not 1 <= new <= 65535:
        raise ValueError(f"port {port} + offset {offset} = {new} is outside 1..65535")
    head, _, _ = text.rpartition(":")
    return f"{head}:{new}"


@dataclass(frozen=True)
class FleetAgent:
    """One vehicle of the fleet and the agent it flies."""

    agent_id: str  # L{i} for leaders, F{i}.{l} for followers
    role: str
    cluster: int
    follower: int | None
    system_id: int
    connection: str
    profile: VehicleProfile
    emulator: dict = field(default_factory=dict, compare=False)  # [agent.emulator], raw
    companion: str | None = None  # the agent's own link to its autopilot (distributed)
    swarm: tuple[str, int] | None = None  # the agent's swarm-network address (distributed)
    router: tuple[str, int] | None = None  # its own port on the MAVLink router (distributed)
    companion_port: int | None = None  # udpout companion: the agent's local UDP port
    connection_port: int | None = None  # udpout connection: fly's local UDP port

    @property
    def agent_connection(self) -> str:
        """How ``chua-mission agent`` reaches this vehicle's autopilot."""
        return self.companion or self.connection

    @property
    def is_leader(self) -> bool:
        return self.role != "follower"


@dataclass(frozen=True)
class Fleet:
    """A validated fleet file."""

    name: str
    agents: tuple[FleetAgent, ...]
    source: str | None = None
    emulator: dict = field(default_factory=dict, compare=False)  # [emulator], raw
    port_offset: int = 0  # already applied to every agent's connection
    swarm: SwarmPlan | None = None  # [swarm]: the swarm network of distributed flights
    speed: float = 1.0  # [fleet] speed: the simulators' vehicle seconds per wall second
    clock: str = "wall"  # [fleet] clock: "wall" or "vehicle" (flight.clock)
    impair: Any = None  # [fleet] impair: mavlink.impair.ImpairSpec of fly's and agent's links
    radio: Any = None  # [fleet] radio: check.radio.Radio of the pre-flight link budget

    def by_id(self) -> dict[str, FleetAgent]:
        return {a.agent_id: a for a in self.agents}

    @property
    def generating_leader(self) -> FleetAgent:
        return next(a for a in self.agents if a.role == "generating-leader")

    def check_matches(self, n_clusters: int, followers_per_cluster: int) -> None:
        """The fleet must fly exactly the mission's swarm: N_L leaders, n-1 followers each."""
        want = {f"L{i}" for i in range(1, n_clusters + 1)} | {
            f"F{i}.{l}" for i in range(1, n_clusters + 1)
            for l in range(1, followers_per_cluster + 1)}  # noqa: E741
        have = set(self.by_id())
        missing = sorted(want - have)
        extra = sorted(have - want)
        if missing:
            raise ConfigError("agent", missing[0],
                              f"the mission has this agent but the fleet does not fly it "
                              f"({len(missing)} missing: {', '.join(missing[:6])})", self.source)
        if extra:
            raise ConfigError("agent", extra[0],
                              f"not an agent of the mission ({n_clusters} clusters of "
                              f"{followers_per_cluster} followers)", self.source)


def parse_address(text: Any) -> tuple[str, int]:
    """``"HOST:PORT"`` -> (host, port). Raises ValueError with the rule."""
    if not isinstance(text, str):
        raise ValueError("must be a string HOST:PORT")
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError("must be HOST:PORT with a port in 0..65535")
    return host.strip("[]"), int(port)


@dataclass(frozen=True)
class SwarmPlan:
    """The ``[swarm]`` table: who sends the swarm network's messages where.

    Mesh (default): every participant binds its own address and sends each message to the
    participants that keep it. ``router``: everyone sends to the router only (and binds an
    OS-chosen port); the router forwards to all. A router whose UDP server endpoints answer
    only their last sender (mavlink-router) needs one endpoint per participant: each agent's
    ``router`` and the table's ``gcs_router`` name its own, overriding ``router``.
    ``multicast``: everyone binds the group's port and sends each message once to the group.
    ``broadcast``: everyone binds the broadcast address's port (shared) and sends each message
    once to that address (a subnet's broadcast address across hosts, 127.255.255.255 on one).
    """

    gcs: tuple[str, int] | None = None
    router: tuple[str, int] | None = None
    multicast: tuple[str, int] | None = None
    interface: str = "0.0.0.0"
    gcs_router: tuple[str, int] | None = None  # the ground station's own router port
    broadcast: tuple[str, int] | None = None

    @property
    def group(self) -> tuple[str, int] | None:
        """The one address every message goes to (multicast or broadcast), else None."""
        return self.multicast or self.broadcast


def _local_port(t: Table, key: str, link: str, what: str, port_offset: int,
                offset_field: str, src: str) -> int | None:
    """``companion_port`` / ``connection_port``: the local UDP port a ``udpout`` link sends
    from (PX4 answers only the first client of each UDP link), moved by the port offset."""
    if not t.has(key):
        return None
    port = t.int(key, ge=1, le=65535)
    if not link.startswith("udpout:"):
        raise t.error(key, port, f"only for a udpout {what}")
    if port_offset and not 1 <= port + port_offset <= 65535:
        raise ConfigError(offset_field, port_offset, f"{t.field(key)}: {port} + offset is "
                          "outside 1..65535", src)
    return port + port_offset


def _load_swarm(t: Table, offset: int, offset_field: str, src: str) -> SwarmPlan | None:
    if not t.data:
        return None
    t.reject_unknown({"gcs", "router", "multicast", "broadcast", "interface", "gcs_router"})
    vals: dict[str, Any] = {}
    for k in ("gcs", "router", "multicast", "broadcast", "gcs_router"):
        if t.has(k):
            vals[k] = _address(t, k, offset, offset_field, src)
    given = [k for k in ("router", "multicast", "broadcast") if k in vals]
    if len(given) > 1:
        raise t.error(given[1], t.raw(given[1]), f"give one of router, multicast and "
                      f"broadcast, not {given[0]} and {given[1]}")
    def ipv4(key: str) -> ipaddress.IPv4Address | None:
        try:
            ip = ipaddress.ip_address(vals[key][0])
        except ValueError:
            return None
        return ip if ip.version == 4 else None

    if "multicast" in vals:
        ip = ipv4("multicast")
        if ip is None or not ip.is_multicast:
            raise t.error("multicast", t.raw("multicast"), "must be an IPv4 multicast group "
                          "(224.0.0.0/4) and a port, e.g. 239.77.0.1:14600")
    if "broadcast" in vals:
        ip = ipv4("broadcast")
        if ip is None or ip.is_multicast or ip.is_unspecified or vals["broadcast"][1] == 0:
            raise t.error("broadcast", t.raw("broadcast"), "must be an IPv4 broadcast address "
                          "and a fixed port: the subnet's (e.g. 10.0.0.255:14600), "
                          "255.255.255.255, or 127.255.255.255 on one computer")
    return SwarmPlan(vals.get("gcs"), vals.get("router"), vals.get("multicast"),
                     t.str("interface", "0.0.0.0"), vals.get("gcs_router"),
                     vals.get("broadcast"))


def _address(t: Table, key: str, offset: int, offset_field: str, src: str
             ) -> tuple[str, int]:
    try:
        host, port = parse_address(t.raw(key))
    except ValueError as exc:
        raise t.error(key, t.raw(key), str(exc)) from None
    if port and offset:
        if not 1 <= port + offset <= 65535:
            raise ConfigError(offset_field, offset, f"{t.field(key)}: port {port} + offset "
                              f"{offset} is outside 1..65535", src)
        port += offset
    return host, port


def load_fleet(path: str | Path, port_offset: int | None = None) -> Fleet:
    """Load and validate a fleet file.

    port_offset: added to the port of every UDP/TCP connection (None: the file's
    ``[fleet] port_offset``, default 0), so a whole fleet moves in one word.
    """
    src = str(path)
    root = Table(load_toml(path), "", src)
    root.reject_unknown({"fleet", "agent", "emulator", "swarm"})
    head = root.table("fleet", required=False)
    head.reject_unknown({"name", "profile", "port_offset", "speed", "clock", "impair",
                         "radio"})
    name = head.str("name", Path(path).stem)
    speed, clock = _fleet_clock(head)
    if port_offset is None:
        port_offset = head.int("port_offset", 0, ge=-65535, le=65535)
        offset_field = head.field("port_offset")
    else:
        offset_field = "--port-offset"
    emulator = dict(root.table("emulator", required=False).data)
    base = Path(path).resolve().parent
    default_profile = head.str("profile", None)
    cache: dict[str, VehicleProfile] = {}
    agents: list[FleetAgent] = []
    seen_sid: dict[int, int] = {}
    seen_id: dict[str, int] = {}
    seen_conn: dict[str, int] = {}
    entries = root.tables("agent")
    if not entries:
        raise root.error("agent", [], "must list at least one agent")
    for k, t in enumerate(entries):
        t.reject_unknown({"role", "cluster", "follower", "system_id", "connection", "profile",
                          "emulator", "companion", "swarm", "router", "companion_port",
                          "connection_port"})
        role = t.str("role", choices=ROLES)
        cluster = t.int("cluster", ge=1)
        if role == "follower":
            follower = t.int("follower", ge=1)
            aid = f"F{cluster}.{follower}"
        else:
            if t.has("follower"):
                raise t.error("follower", t.raw("follower"), "only followers have a follower "
                              "number")
            follower = None
            aid = f"L{cluster}"
        if role == "generating-leader" and cluster != 1:
            raise t.error("cluster", cluster, "the generating leader is leader 1 (cluster = 1)")
        if role == "leader" and cluster == 1:
            raise t.error("role", role, "leader 1 is the generating leader "
                          "(role = \"generating-leader\")")
        sid = t.int("system_id", ge=1, le=255)
        conn = t.str("connection")
        try:
            validate_connection(conn)
        except ValueError as exc:
            raise t.error("connection", conn, str(exc)) from None
        try:
            conn = shift_port(conn, port_offset)
        except ValueError as exc:
            raise ConfigError(offset_field, port_offset, f"{t.field('connection')}: {exc}",
                              src) from None
        prof_name = t.str("profile", default_profile)
        if prof_name is None:
            raise t.error("profile", None, "is required (here or as fleet.profile)")
        if prof_name not in cache:
            cache[prof_name] = resolve_profile(prof_name, base, src, t.field("profile"))
        if sid in seen_sid:
            raise t.error("system_id", sid, f"duplicates agent[{seen_sid[sid]}]")
        if aid in seen_id:
            raise t.error("role", role, f"agent {aid} is already flown by agent[{seen_id[aid]}]")
        if conn in seen_conn and not conn.startswith("udpin:"):
            raise t.error("connection", conn, f"duplicates agent[{seen_conn[conn]}] (only a "
                          "udpin port may be shared by several vehicles)")
        seen_sid[sid], seen_id[aid], seen_conn[conn] = k, k, k
        emu = dict(t.table("emulator", required=False).data)
        companion = None
        if t.has("companion"):
            companion = t.str("companion")
            try:
                companion = shift_port(validate_connection(companion), port_offset)
            except ValueError as exc:
                raise t.error("companion", companion, str(exc)) from None
        swarm = _address(t, "swarm", port_offset, offset_field, src) if t.has("swarm") \
            else None
        router = _address(t, "router", port_offset, offset_field, src) if t.has("router") \
            else None
        companion_port = _local_port(t, "companion_port", companion or conn, "companion link "
                                     "(the local port the agent sends from)", port_offset,
                                     offset_field, src)
        connection_port = _local_port(t, "connection_port", conn, "connection (the local port "
                                      "fly sends from)", port_offset, offset_field, src)
        agents.append(FleetAgent(aid, role, cluster, follower, sid, conn, cache[prof_name],
                                 emu, companion, swarm, router, companion_port,
                                 connection_port))
    if not any(a.role == "generating-leader" for a in agents):
        raise root.error("agent", "role", "exactly one agent must be the generating-leader")
    swarm_plan = _load_swarm(root.table("swarm", required=False), port_offset, offset_field,
                             src)
    impair = None
    if head.has("impair"):
        from chua_mission.mavlink.impair import parse_impair

        impair = parse_impair(head.str("impair"), head.field("impair"), src)
    radio = None
    if head.has("radio"):
        from chua_mission.check.radio import parse_radio

        radio = parse_radio(head.str("radio"), head.field("radio"), src)
    return Fleet(name, tuple(agents), src, emulator, port_offset, swarm_plan, speed, clock,
                 impair, radio)


def _fleet_clock(head: Table) -> tuple[float, str]:
    """``[fleet] speed`` and ``clock``: a fleet that runs at another speed than real time
    flies on the vehicles' clock (a wall-clock flight would run the mission faster or slower
    than its vehicles)."""
    lo, hi = SPEED_RANGE
    speed = head.float("speed", 1.0, ge=lo, le=hi)
    clock = head.str("clock", "vehicle" if speed != 1.0 else "wall",
                     choices=("wall", "vehicle"))
    if clock == "wall" and speed != 1.0:
        raise head.error("clock", clock, f"the fleet runs at speed {speed:g} "
                         f"({head.field('speed')}): only the vehicle clock flies it (clock = "
                         '"vehicle", or leave clock out)')
    return speed, clock


def fleet_toml(fleet: Fleet, comment: str | None = None) -> str:
    """The fleet as a fleet file :func:`load_fleet` reads back (e.g. the demo's embedded fleet
    written into its log). Profiles are written by name when shipped, else by path."""
    from chua_mission.profiles import builtin_profile_path

    def prof(p: VehicleProfile) -> str:
        try:
            shipped = builtin_profile_path(p.name)
            if p.source is None or Path(p.source).resolve() == Path(shipped).resolve():
                return p.name
        except (ConfigError, OSError, ValueError):
            pass
        return str(p.source or p.name)

    def q(text: str) -> str:
        return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'

    def addr(a: tuple[str, int]) -> str:
        return q(f"{a[0]}:{a[1]}")

    lines = [f"# {line}" for line in (comment or "").splitlines()]
    lines += ["[fleet]", f"name = {q(fleet.name)}"]
    if fleet.speed != 1.0:
        lines.append(f"speed = {fleet.speed!r}")
    if fleet.clock != ("vehicle" if fleet.speed != 1.0 else "wall"):
        lines.append(f"clock = {q(fleet.clock)}")
    if fleet.impair is not None:
        lines.append(f"impair = {q(str(fleet.impair))}")
    if fleet.radio is not None:
        lines.append(f"radio = {q(fleet.radio.spec())}")
    lines.append("")
    sw = fleet.swarm
    if sw is not None:
        lines.append("[swarm]")
        lines += [f"{k} = {addr(v)}" for k, v in (("gcs", sw.gcs), ("router", sw.router),
                                                  ("multicast", sw.multicast),
                                                  ("broadcast", sw.broadcast),
                                                  ("gcs_router", sw.gcs_router)) if v]
        lines += [f"interface = {q(sw.interface)}", ""]
    for a in fleet.agents:
        lines += ["[[agent]]", f"role = {q(a.role)}", f"cluster = {a.cluster}"]
        if a.follower is not None:
            lines.append(f"follower = {a.follower}")
        lines += [f"system_id = {a.system_id}", f"connection = {q(a.connection)}",
                  f"profile = {q(prof(a.profile))}"]
        if a.companion:
            lines.append(f"companion = {q(a.companion)}")
        if a.companion_port:
            lines.append(f"companion_port = {a.companion_port}")
        if a.connection_port:
            lines.append(f"connection_port = {a.connection_port}")
        if a.swarm:
            lines.append(f"swarm = {addr(a.swarm)}")
        if a.router:
            lines.append(f"router = {addr(a.router)}")
        lines.append("")
    return "\n".join(lines)
