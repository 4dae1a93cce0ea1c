"""Start and stop fleets of real autopilots in SITL (PX4 SIH, ArduCopter) for ``fly``.

The user brings the binaries (a PX4 ``px4`` built for ``px4_sitl`` with its ROMFS ``etc``
folder; an ArduCopter SITL ``arducopter`` with a defaults file such as ``copter.parm``). For a
mission of N agents, :func:`start` launches N instances on 127.0.0.1 (instance I: system id
I+1, home ``grid_m * (I % 5)`` m east and ``grid_m * (I // 5)`` m south of the base point),
records their PIDs in the run directory, and :func:`fleet_toml` writes the fleet file that
``fly`` (and ``emulate``) read. :func:`prepare` makes them flyable without RC (PX4: the
parameters below, over MAVLink) and waits until each reports LOCAL_POSITION_NED.

Ports (fixed by the autopilots):

- PX4 instance I listens on UDP 14580+I for its offboard-API link and streams it, until a
  client has sent to it, to 14540+I; it keeps the first client that ever sent to 14580+I for
  its lifetime. PX4's ``px4-rc.mavlink`` sends every instance from 10 up to one port, 14549
  (14540+I would reach 14550 and up, where the GCS links of all instances send), which is
  also instance 9's own. So instances 0..8 are reached with ``udpin:127.0.0.1:14540+I``
  (PX4 sends first); instances 9 and up with ``udpout:127.0.0.1:14580+I`` from the fixed
  local port
  OFFBOARD_LINK_BASE_PORT + I (we send first, PX4 answers that port from then on, and
  ``prepare`` and ``fly`` use the same one); what PX4 sends to 14549 before that reaches
  nobody. At most PX4_MAX_INSTANCES: from instance 40 up the SIH display link's remote port
  19410+I meets instance 0's local 19450.
- ArduCopter instance I serves MAVLink on TCP 5760+10 I (one client at a time); it boots when
  its first client connects, and its pre-arm checks pass ~23 s (LOCAL_POSITION_NED ~41 s)
  after that. With ``ardupilot_link="udp"`` its SERIAL0 and SERIAL1 send instead to UDP
  5760+10 I and 5762+10 I on 127.0.0.1, which we bind (``udpin``), and it boots at once.

A PX4 binary folder whose ``px4-*`` command links were flattened into plain files (a copy that
did not keep symlinks, or a read-only share) is shadowed in the run directory by real links.

The package by concern: :mod:`.instances` (an instance, its links, its home),
:mod:`.launch` (start and stop), :mod:`.readiness` (prepare), :mod:`.fleetfile` (the fleet
file); every name stays importable from here.
"""

from chua_mission.sitl.fleetfile import (
    COMPANION_BASE_PORT,
    GCS_LINK_BASE_PORT,
    SWARM_BASE_PORT,
    fleet_toml,
    mission_agents,
)
from chua_mission.sitl.instances import (
    BASE,
    EARTH_R,
    KINDS,
    OFFBOARD_LINK_BASE_PORT,
    PX4_FIRST_SHARED,
    PX4_MAX_INSTANCES,
    Instance,
    NotReady,
    home_of,
)
from chua_mission.sitl.launch import ardupilot_wind_parm, recorded, running, start, stop
from chua_mission.sitl.readiness import HEALTHY_HOLD_S, PX4_PARAMS, PX4_REAL_PARAMS, prepare

__all__ = [
    "BASE", "COMPANION_BASE_PORT", "EARTH_R", "GCS_LINK_BASE_PORT", "HEALTHY_HOLD_S", "KINDS",
    "OFFBOARD_LINK_BASE_PORT", "PX4_FIRST_SHARED", "PX4_MAX_INSTANCES", "PX4_PARAMS",
    "PX4_REAL_PARAMS", "SWARM_BASE_PORT", "Instance", "NotReady", "ardupilot_wind_parm",
    "fleet_toml", "home_of", "mission_agents", "prepare", "recorded", "running", "start", "stop",
]
