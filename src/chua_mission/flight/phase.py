"""The flight's phase: what the ground station (or an onboard agent) is doing, and the moves
between phases it may make.

A :class:`Phase` is a ``str`` (its value), so logs, summary.json and printed text read exactly
the name (``"takeoff"``, ``"wait-start"``). The phase only moves through :meth:`Phase.to`,
which refuses a move :data:`ALLOWED` does not list, naming from, to and what is allowed.

The ground station: connect, upload, takeoff (skipped for ``--airborne``), then offboard entry
and the transit, or acquire (which enters offboard on the stations' setpoints, then acquires),
settle once the transit is done, and hold or land at the end. The finish (or an emergency
stop, which may repeat it) holds or lands from any phase, the same mode every time. An
onboard agent: connect, wait-start, transit. A flight starts in connect, and its connect step
enters it again.
"""

from __future__ import annotations

from enum import StrEnum


class Phase(StrEnum):
    CONNECT = "connect"
    UPLOAD = "upload"
    TAKEOFF = "takeoff"
    OFFBOARD = "offboard"
    ACQUIRE = "acquire"
    TRANSIT = "transit"
    SETTLE = "settle"
    HOLD = "hold"
    LAND = "land"
    WAIT_START = "wait-start"  # an onboard agent waiting for the ground station's START

    def to(self, new: Phase) -> Phase:
        """``new``, if the flight may move there from this phase; else ValueError."""
        allowed = ALLOWED[self]
        if new not in allowed:
            raise ValueError(f"phase {self.value} -> {str(new)}: not an allowed move (from "
                             f"{self.value} only to {', '.join(p.value for p in allowed)})")
        return Phase(new)


FINISH = (Phase.HOLD, Phase.LAND)  # reachable from every phase: the finish, emergency stops

ALLOWED: dict[Phase, tuple[Phase, ...]] = {
    Phase.CONNECT: (Phase.CONNECT, Phase.UPLOAD, Phase.WAIT_START, *FINISH),
    Phase.UPLOAD: (Phase.TAKEOFF, Phase.OFFBOARD, Phase.ACQUIRE, *FINISH),
    Phase.TAKEOFF: (Phase.OFFBOARD, Phase.ACQUIRE, *FINISH),
    Phase.OFFBOARD: (Phase.ACQUIRE, Phase.TRANSIT, *FINISH),
    Phase.ACQUIRE: (Phase.OFFBOARD, Phase.TRANSIT, *FINISH),
    Phase.TRANSIT: (Phase.SETTLE, *FINISH),
    Phase.SETTLE: FINISH,
    Phase.HOLD: (Phase.HOLD,),  # an emergency stop repeating the finish
    Phase.LAND: (Phase.LAND,),
    Phase.WAIT_START: (Phase.TRANSIT, *FINISH),
}
