"""A fleet file's ``[swarm]`` table and swarm addresses: where distributed flights send the
swarm network's messages (mesh, router, multicast group or broadcast address)."""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass
from typing import Any

from chua_mission.errors import ConfigError
from chua_mission.tomlfields import Table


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


def load_swarm(t: Table, offset: int, offset_field: str, src: str) -> SwarmPlan | None:
    if not t.data:
        return None
    t.reject_unknown({"gcs", "router", "multicast", "broadcast", "interface", "gcs_router"})
    vals: dict[str, Any] = {}
    for k in ("gcs", "router", "multicast", "broadcast", "gcs_router"):
        if t.has(k):
            vals[k] = read_address(t, k, offset, offset_field, src)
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


def read_address(t: Table, key: str, offset: int, offset_field: str, src: str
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
