"""The transit's two endpoints on the generating leader's autopilot: upload and read back.

p_s and p_goal travel as mission items (MISSION_ITEM_INT, mission protocol upload then
download); leader 1's agent is built on what was read back, nothing else. The round trip
follows each autopilot family's real semantics:

- PX4 stores the items as sent: the mission is [p_s, p_goal] at seq 0, 1.
- ArduPilot keeps HOME as mission item 0 (whatever is uploaded at seq 0 is replaced by the
  home position), so the mission is [home placeholder, p_s, p_goal] and the endpoints are
  items 1 and 2 of the download; it reports MAV_FRAME_GLOBAL_RELATIVE_ALT (3) for what was
  sent as MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (6), the same frame (the _INT names are
  deprecated aliases in MISSION_ITEM_INT).

An endpoint is the same when command, frame (up to those aliases) and the degE7 latitude
and longitude are identical and the altitude agrees to 1 cm (float32 on the wire). The
ground station uploads (:mod:`chua_mission.flight.ground.phases.upload`); leader 1's onboard
agent downloads them from its own autopilot (:mod:`chua_mission.flight.onboard.agent`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chua_mission.flight.settings import World
from chua_mission.flight.vehicle.connection import Connection, FlightRefused
from chua_mission.mavlink.dialect import mavlink
from chua_mission.mavlink.flavour import PX4
from chua_mission.mavlink.mission import MISSION_TIMEOUT
from chua_mission.mavlink.mission_client import MissionDownloader, MissionUploader
from chua_mission.mavlink.mission_item import MissionItem

_FRAME_ALIAS = {  # MAV_FRAME_*_INT -> the frame it is an alias of in MISSION_ITEM_INT
    mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}


def same_endpoint(sent: MissionItem, back: MissionItem) -> bool:
    return (sent.command == back.command
            and _FRAME_ALIAS.get(sent.frame, sent.frame) == _FRAME_ALIAS.get(back.frame,
                                                                             back.frame)
            and (sent.x, sent.y) == (back.x, back.y) and abs(sent.z - back.z) < 0.01)


async def download_endpoints(conn: Connection, list_timeout: float = MISSION_TIMEOUT,
                             ) -> tuple[list[MissionItem], list[MissionItem]]:
    """(the whole mission, its endpoint items: two unless the mission is too short) as the
    vehicle's autopilot reports them; ``list_timeout``: the MISSION_REQUEST_LIST's (the
    spec's default 1.5 s; leader 1's agent, timed by the START, asks its own autopilot with
    an item's 0.25 s: the same autopilot answers both on the same link)."""
    link = conn.link
    back = await link.run_machine(MissionDownloader(target_system=link.system_id,
                                                    timeout=list_timeout))
    first = (conn.flavour or PX4).first_endpoint
    return back, list(back[first:first + 2])


def plane_points(world: World, items: list[MissionItem]) -> list[np.ndarray]:
    return [world.latlon_to_plane(it.lat_deg, it.lon_deg) for it in items]


@dataclass
class Uploaded:
    """What an upload sent and read back."""

    back: list[MissionItem]  # the whole mission read back
    points: list[np.ndarray]  # the endpoints read back, in the mission plane
    uploader: MissionUploader


async def upload_endpoints(conn: Connection, p_s: np.ndarray, p_goal: np.ndarray) -> Uploaded:
    """Upload p_s and p_goal to the vehicle and read them back; refuse the flight if what is
    read back differs from what was sent."""
    world, link = conn.world, conn.link
    ends = [MissionItem.waypoint(i, *world.plane_to_latlon(p), world.altitude)
            for i, p in enumerate((p_s, p_goal))]
    flavour = conn.flavour or PX4
    items, first = flavour.mission_items(ends)
    uploader = MissionUploader(items, target_system=link.system_id)
    await link.run_machine(uploader)
    back, got = await download_endpoints(conn)
    if len(back) != len(items) or not all(same_endpoint(a, b) for a, b in zip(ends, got,
                                                                              strict=False)):
        raise FlightRefused(
            f"{conn.who()}: the mission read back ({len(back)} items: "
            + ", ".join(f"seq {b.seq} frame {b.frame} ({b.x}, {b.y}, {b.z:.2f})" for b in back)
            + f") differs from the {len(items)} uploaded ({flavour.name} semantics: endpoints at "
            f"seq {first}, {first + 1})")
    return Uploaded(back, plane_points(world, got), uploader)


__all__ = ["Uploaded", "download_endpoints", "plane_points", "same_endpoint",
           "upload_endpoints"]
