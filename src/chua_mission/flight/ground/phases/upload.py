"""Phase 2, upload: the two endpoints to the generating leader's autopilot, read back.

The round trip, and each autopilot family's mission semantics, live in
:mod:`chua_mission.flight.vehicle.endpoints`; leader 1's agent is built on what was read back,
nothing else.
"""

from __future__ import annotations

import numpy as np

from chua_mission.flight.ground.state import Flight
from chua_mission.flight.phase import Phase
from chua_mission.flight.vehicle.endpoints import upload_endpoints as upload
from chua_mission.mavlink.flavour import PX4


async def upload_endpoints(f: Flight) -> None:
    f.phase = f.phase.to(Phase.UPLOAD)
    gl = f.layout.generating_leader
    done = await upload(f.vehicles[gl], f.p_s, f.p_goal)
    pts = done.points
    f.read_back = (pts[0], pts[1])
    f.event("endpoints", uploaded=[f.p_s, f.p_goal], read_back=pts,
            flavour=f.flavour.get(gl, PX4).name,
            items=[(it.seq, it.frame, it.x, it.y, it.z) for it in done.back],
            restarts=done.uploader.restarted, invalid_sequence=done.uploader.invalid_sequence)
    f.say(f"endpoints uploaded to {gl} and read back: D = "
          f"{float(np.linalg.norm(pts[1] - pts[0])):.3f} m")
