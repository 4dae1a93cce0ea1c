"""One mission item as MISSION_ITEM_INT carries it, and its conversions to and from the wire
(legacy MISSION_ITEM's float degrees included). Protocol overview: ``mavlink/mission.py``."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from chua_mission.mavlink.dialect import mavlink

_GLOBAL_INT_FRAMES = {
    mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}
_LEGACY_FLOAT_GLOBAL = {
    mavlink.MAV_FRAME_GLOBAL: mavlink.MAV_FRAME_GLOBAL_INT,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
}


@dataclass(frozen=True)
class MissionItem:
    """One mission item as MISSION_ITEM_INT carries it (x/y are degE7 in global frames)."""

    seq: int
    command: int = mavlink.MAV_CMD_NAV_WAYPOINT
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    x: int = 0
    y: int = 0
    z: float = 0.0
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    current: int = 0
    autocontinue: int = 1
    mission_type: int = mavlink.MAV_MISSION_TYPE_MISSION

    @classmethod
    def waypoint(
        cls,
        seq: int,
        lat_deg: float,
        lon_deg: float,
        alt_m: float,
        frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    ) -> MissionItem:
        """MAV_CMD_NAV_WAYPOINT at (lat_deg, lon_deg) WGS84 degrees, alt_m metres in ``frame``."""
        from chua_mission.mavlink.frames import deg_to_e7

        return cls(seq=seq, frame=frame, x=deg_to_e7(lat_deg), y=deg_to_e7(lon_deg), z=alt_m)

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    def to_msg(self, target_system: int, target_component: int) -> Any:
        return mavlink.MAVLink_mission_item_int_message(
            target_system, target_component, self.seq, self.frame, self.command, self.current,
            self.autocontinue, self.param1, self.param2, self.param3, self.param4, self.x,
            self.y, self.z, self.mission_type,
        )  # fmt: skip

    @classmethod
    def from_msg(cls, msg: Any) -> MissionItem:
        """From MISSION_ITEM_INT, or legacy MISSION_ITEM (float degrees -> degE7 and *_INT)."""
        frame, x, y = msg.frame, msg.x, msg.y
        if msg.get_type() == "MISSION_ITEM":
            if frame in _GLOBAL_INT_FRAMES:
                x, y = int(round(x * 1e7)), int(round(y * 1e7))
                frame = _LEGACY_FLOAT_GLOBAL.get(frame, frame)
            else:
                x, y = int(round(x * 1e4)), int(round(y * 1e4))  # local: metres x 1e4
        return cls(
            seq=msg.seq, command=msg.command, frame=frame, x=int(x), y=int(y), z=float(msg.z),
            param1=msg.param1, param2=msg.param2, param3=msg.param3, param4=msg.param4,
            current=msg.current, autocontinue=msg.autocontinue,
            mission_type=getattr(msg, "mission_type", 0),
        )  # fmt: skip

    def same_as(self, other: MissionItem) -> bool:
        """Equal content, ignoring ``current`` and treating NaN params as equal (float32
        rounding of the wire is applied to both sides)."""

        def f32(v: float) -> float:
            import struct

            return struct.unpack("<f", struct.pack("<f", v))[0]

        a, b = replace(self, current=0), replace(other, current=0)
        for name in ("param1", "param2", "param3", "param4", "z"):
            va, vb = f32(getattr(a, name)), f32(getattr(b, name))
            if not (va == vb or (math.isnan(va) and math.isnan(vb))):
                return False
        return (a.seq, a.command, a.frame, a.x, a.y, a.autocontinue, a.mission_type) == (
            b.seq, b.command, b.frame, b.x, b.y, b.autocontinue, b.mission_type
        )  # fmt: skip
