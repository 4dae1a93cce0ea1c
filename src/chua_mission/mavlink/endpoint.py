"""MAVLink connection strings (:func:`parse_endpoint`, ConfigError on anything else)::

    udpin:HOST:PORT     listen on HOST:PORT (PORT 0: OS-chosen), answer whoever talks
    udpout:HOST:PORT    send to HOST:PORT from an OS-chosen local port, accept replies
    tcp:HOST:PORT       TCP client (e.g. ArduPilot SITL 5760)
    serial:DEVICE:BAUD  DEVICE at BAUD (opened by ``mavlink/link.py``'s ``open_link``)

Public API::

    SCHEMES = ("udpin", "udpout", "tcp", "serial")
    Endpoint(scheme, host=None, port=None, device=None, baud=None)     # frozen; str() round trip
    parse_endpoint(text, field="connection", source=None) -> Endpoint
"""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass

from chua_mission.errors import ConfigError

SCHEMES = ("udpin", "udpout", "tcp", "serial")
_HOST_RE = re.compile(
    r"^(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$"
)  # noqa: E501
_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 921600, 1000000,
          1500000, 2000000, 3000000)  # fmt: skip


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string."""

    scheme: str
    host: str | None = None
    port: int | None = None
    device: str | None = None
    baud: int | None = None

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial:{self.device}:{self.baud}"
        host = f"[{self.host}]" if self.host and ":" in self.host else self.host
        return f"{self.scheme}:{host}:{self.port}"

    @property
    def address(self) -> tuple[str, int]:
        assert self.host is not None and self.port is not None
        return self.host, self.port


def parse_endpoint(text: str, field: str = "connection", source: str | None = None) -> Endpoint:
    """``udpin:HOST:PORT`` | ``udpout:HOST:PORT`` | ``tcp:HOST:PORT`` | ``serial:DEV:BAUD``."""

    def bad(rule: str) -> ConfigError:
        return ConfigError(field, text, rule, source)

    if not isinstance(text, str) or ":" not in text:
        raise bad("must be udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or serial:DEV:BAUD")
    scheme, rest = text.split(":", 1)
    scheme = scheme.lower()
    if scheme not in SCHEMES:
        raise bad(f"scheme {scheme!r} is not one of {', '.join(SCHEMES)}")
    if ":" not in rest:
        raise bad(f"{scheme} needs {'DEVICE:BAUD' if scheme == 'serial' else 'HOST:PORT'}")
    head, tail = rest.rsplit(":", 1)
    if scheme == "serial":
        if not head:
            raise bad("serial device is empty")
        if not tail.isdigit() or int(tail) not in _BAUDS:
            raise bad(f"baud rate {tail!r} is not one of {', '.join(map(str, _BAUDS))}")
        return Endpoint("serial", device=head, baud=int(tail))
    host = head[1:-1] if head.startswith("[") and head.endswith("]") else head
    if not host:
        raise bad("host is empty")
    try:
        ipaddress.ip_address(host)
    except ValueError:
        if not _HOST_RE.match(host):
            raise bad(f"host {host!r} is neither an IP address nor a host name") from None
    if not tail.isdigit() or not 0 <= int(tail) <= 65535:
        raise bad(f"port {tail!r} must be an integer 0..65535")
    port = int(tail)
    if port == 0 and scheme != "udpin":
        raise bad("port 0 (OS-chosen) is only meaningful for udpin")
    return Endpoint(scheme, host=host, port=port)
