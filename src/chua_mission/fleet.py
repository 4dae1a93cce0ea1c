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

The ``[swarm]`` table is read by :mod:`chua_mission.fleet_swarm`.

Every failure is a :class:`~chua_mission.errors.ConfigError` naming the field, the value and
the rule (``fleet.toml: agent[3].system_id = 1: duplicates agent[0]``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from chua_mission.errors import ConfigError
from chua_mission.fleet_swarm import (  # noqa: F401 (parse_address re-exported)
    SwarmPlan,
    load_swarm,
    parse_address,
    read_address,
)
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
    entries = root.tables("agent")
    if not entries:
        raise root.error("agent", [], "must list at least one agent")
    agents = _load_agents(entries, head.str("profile", None), base, port_offset,
                          offset_field, src)
    if not any(a.role == "generating-leader" for a in agents):
        raise root.error("agent", "role", "exactly one agent must be the generating-leader")
    swarm_plan = load_swarm(root.table("swarm", required=False), port_offset, offset_field,
                            src)
    impair, radio = _fleet_links(head, src)
    return Fleet(name, tuple(agents), src, emulator, port_offset, swarm_plan, speed, clock,
                 impair, radio)


def _load_agents(entries: list[Table], default_profile: str | None, base: Path,
                 port_offset: int, offset_field: str, src: str) -> list[FleetAgent]:
    """Every ``[[agent]]``, in order; system ids, agents and connections (but udpin ports)
    unique."""
    cache: dict[str, VehicleProfile] = {}
    agents: list[FleetAgent] = []
    seen_sid: dict[int, int] = {}
    seen_id: dict[str, int] = {}
    seen_conn: dict[str, int] = {}
    for k, t in enumerate(entries):
        t.reject_unknown({"role", "cluster", "follower", "system_id", "connection", "profile",
                          "emulator", "companion", "swarm", "router", "companion_port",
                          "connection_port"})
        role, cluster, follower, aid = _agent_identity(t)
        sid = t.int("system_id", ge=1, le=255)
        conn = _agent_connection(t, port_offset, offset_field, src)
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
        agents.append(FleetAgent(aid, role, cluster, follower, sid, conn, cache[prof_name],
                                 emu, *_agent_links(t, conn, port_offset, offset_field, src)))
    return agents


def _agent_identity(t: Table) -> tuple[str, int, int | None, str]:
    """(role, cluster, follower, agent id) of one ``[[agent]]``."""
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
    return role, cluster, follower, aid


def _agent_connection(t: Table, port_offset: int, offset_field: str, src: str) -> str:
    """The agent's ``connection``, checked and moved by the port offset."""
    conn = t.str("connection")
    try:
        validate_connection(conn)
    except ValueError as exc:
        raise t.error("connection", conn, str(exc)) from None
    try:
        return shift_port(conn, port_offset)
    except ValueError as exc:
        raise ConfigError(offset_field, port_offset, f"{t.field('connection')}: {exc}",
                          src) from None


def _agent_links(t: Table, conn: str, port_offset: int, offset_field: str, src: str
                 ) -> tuple[str | None, tuple[str, int] | None, tuple[str, int] | None,
                            int | None, int | None]:
    """(companion, swarm, router, companion_port, connection_port) of a distributed
    flight's agent, moved by the port offset (None where not given)."""
    companion = None
    if t.has("companion"):
        companion = t.str("companion")
        try:
            companion = shift_port(validate_connection(companion), port_offset)
        except ValueError as exc:
            raise t.error("companion", companion, str(exc)) from None
    swarm = read_address(t, "swarm", port_offset, offset_field, src) if t.has("swarm") \
        else None
    router = read_address(t, "router", port_offset, offset_field, src) if t.has("router") \
        else None
    companion_port = _local_port(t, "companion_port", companion or conn, "companion link "
                                 "(the local port the agent sends from)", port_offset,
                                 offset_field, src)
    connection_port = _local_port(t, "connection_port", conn, "connection (the local port "
                                  "fly sends from)", port_offset, offset_field, src)
    return companion, swarm, router, companion_port, connection_port


def _fleet_links(head: Table, src: str) -> tuple[Any, Any]:
    """``[fleet] impair`` and ``radio``: the impairment of fly's and agent's links and the
    radio of the pre-flight link budget (None where not given)."""
    impair = None
    if head.has("impair"):
        from chua_mission.mavlink.impair import parse_impair

        impair = parse_impair(head.str("impair"), head.field("impair"), src)
    radio = None
    if head.has("radio"):
        from chua_mission.check.radio import parse_radio

        radio = parse_radio(head.str("radio"), head.field("radio"), src)
    return impair, radio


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
