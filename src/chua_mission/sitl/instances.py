"""One SITL autopilot instance of a fleet: its kind, number, system id and home, and the
links it is reached on (the ports are the autopilots' own, see :mod:`chua_mission.sitl`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from chua_mission.errors import ChuaMissionError

KINDS = ("px4", "ardupilot")
ARDUPILOT_LINKS = ("tcp", "udp")  # how ArduCopter's SERIAL0/SERIAL1 reach us
PX4_MAX_INSTANCES = 40  # 19410+I (SIH display link, remote) stays below 19450 (local, I = 0)
# px4-rc.mavlink: instances from 10 up all send to 14549, instance 9's own port: from
# instance 9 up, we send first (udpout to 14580+I from a fixed local port)
PX4_FIRST_SHARED = 9
OFFBOARD_LINK_BASE_PORT = 15800  # PX4 instances >= 10: our local port on 14580+I, + I
BASE = (47.397742, 8.545594, 488.0)  # PX4's default SITL home
EARTH_R = 6378137.0


class NotReady(ChuaMissionError):
    """Instances that started but did not become ready to fly (no answer, unhealthy sensors,
    parameters not confirmed): a failure of the fleet, not bad input (`sitl start` exits 1)."""


@dataclass(frozen=True)
class Instance:
    kind: str  # px4 | ardupilot
    index: int  # instance number I (per kind)
    system_id: int
    pid: int
    home: tuple[float, float, float]  # lat deg, lon deg, alt m AMSL
    directory: str
    link: str = "tcp"  # ArduCopter: its SERIAL0/1 a TCP server, or UDP clients sending to us

    @property
    def serial_ports(self) -> tuple[int, int]:
        """ArduCopter's SERIAL0 and SERIAL1 ports, TCP (its servers) or UDP (ours)."""
        return 5760 + 10 * self.index, 5762 + 10 * self.index

    @property
    def connection(self) -> str:
        if self.kind == "px4" and self.index >= PX4_FIRST_SHARED:
            return f"udpout:127.0.0.1:{14580 + self.index}"
        if self.kind == "px4":
            return f"udpin:127.0.0.1:{14540 + self.index}"
        return f"{self._ardupilot_scheme}:127.0.0.1:{self.serial_ports[0]}"

    @property
    def connection_port(self) -> int | None:
        """The fixed local port of a ``udpout`` connection (PX4 keeps its first client)."""
        if self.kind == "px4" and self.index >= PX4_FIRST_SHARED:
            return OFFBOARD_LINK_BASE_PORT + self.index
        return None

    @property
    def companion(self) -> str:
        """A second MAVLink link for `chua-mission agent`: PX4's GCS-link instance (it binds
        18570+I and keeps its first client), ArduCopter's SERIAL1 (5762+10*I)."""
        if self.kind == "px4":
            return f"udpout:127.0.0.1:{18570 + self.index}"
        return f"{self._ardupilot_scheme}:127.0.0.1:{self.serial_ports[1]}"

    @property
    def _ardupilot_scheme(self) -> str:
        # udp: ArduCopter sends to our bound port first (its udpclient), we answer its port
        return "udpin" if self.link == "udp" else "tcp"


def home_of(index: int, base=BASE, grid_m: float = 20.0) -> tuple[float, float, float]:
    east, north = grid_m * (index % 5), -grid_m * (index // 5)
    lat = base[0] + math.degrees(north / EARTH_R)
    lon = base[1] + math.degrees(east / (EARTH_R * math.cos(math.radians(base[0]))))
    return (round(lat, 7), round(lon, 7), base[2])
