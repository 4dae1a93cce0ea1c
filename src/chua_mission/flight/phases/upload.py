"""Phase 2, upload: the two endpoints to the generating leader's autopilot, read back.

p_s and p_goal travel as a two-item mission (MISSION_ITEM_INT, mission protocol upload then
download); leader 1's agent is built on what was read back, nothing else.
"""

from __future__ import annotations

import numpy as np

from chua_mission.flight.state import Flight, FlightRefused
from chua_mission.mavlink.mission import MissionDownloader, MissionItem, MissionUploader


async def upload_endpoints(f: Flight) -> None:
    f.phase = "upload"
    gl = f.layout.generating_leader
    link = f.links[gl]
    items = [MissionItem.waypoint(i, *f.world.plane_to_latlon(p), f.world.altitude)
             for i, p in enumerate((f.p_s, f.p_goal))]
    await link.run_machine(MissionUploader(items, target_system=link.system_id))
    back = await link.run_machine(MissionDownloader(target_system=link.system_id))
    if len(back) != 2 or not all(a.same_as(b) for a, b in zip(items, back, strict=False)):
        raise FlightRefused(f"{f.who(gl)}: the mission read back ({len(back)} items) differs "
                            "from the endpoints uploaded")
    pts = [f.world.latlon_to_plane(it.lat_deg, it.lon_deg) for it in back]
    f.read_back = (pts[0], pts[1])
    f.event("endpoints", uploaded=[f.p_s, f.p_goal], read_back=pts,
            items=[(it.x, it.y, it.z) for it in back])
    f.say(f"endpoints uploaded to {gl} and read back: D = "
          f"{float(np.linalg.norm(pts[1] - pts[0])):.3f} m")
