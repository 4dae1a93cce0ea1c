"""The two autopilot families, PX4 and ArduPilot Copter, as objects: what a ground station
must know to fly each (docs/fly.md, 'PX4 and ArduPilot differences the runner handles').

One :class:`Flavour` per family, :data:`PX4` and :data:`ARDUPILOT`, looked up once where the
family enters as a name or a number (:func:`by_name` for a fleet file or ``--flavour``,
:func:`of_profile` for a vehicle profile, :func:`of_heartbeat` for a HEARTBEAT) and passed on
instead of the name. The name (``"px4"`` / ``"ardupilot"``) stays what files, logs and printed
text say.

Modes. The runner uses three, mapped onto each family:

================  =========================================  ===========================
runner mode       PX4 (custom_mode = main << 16 | sub << 24)  ArduPilot Copter
================  =========================================  ===========================
``offboard``      OFFBOARD (6)                               GUIDED (4)
``hold``          AUTO.LOITER (4, 3)                         BRAKE (17)
``land``          AUTO.LAND (4, 6)                           LAND (9)
================  =========================================  ===========================

ArduCopter holds in BRAKE, not LOITER: LOITER follows the pilot's throttle, and with no RC
(SITL's RC3 = 1000) it descends and lands (measured on ArduCopter SITL). A vehicle is in our
control while its HEARTBEAT's custom_mode is the ``offboard`` one (:meth:`Flavour.in_our_control`).

Takeoff. PX4: arm, then MAV_CMD_NAV_TAKEOFF with param7 the AMSL altitude, yaw/lat/lon NaN
("use the current", as its spec allows; 0 would mean latitude 0). ArduCopter: GUIDED first
(it takes off in GUIDED), arm, NAV_TAKEOFF with param7 the altitude above home and every other
param 0 (it reads only param7, and SITL traps a NaN it compares).

Offboard entry. PX4 accepts OFFBOARD only while a setpoint stream runs; ArduCopter enters
GUIDED at any time (and is in GUIDED from its takeoff). When our stream ends PX4 leaves
OFFBOARD on a failsafe, so the ground station asks for hold; ArduCopter's GUIDED holds.

Mission. PX4 stores the items as sent; ArduPilot keeps HOME as mission item 0 (whatever is
uploaded at seq 0 is replaced by the home position), so the endpoints go up after a
placeholder and are items 1 and 2 of the download (:meth:`Flavour.mission_items`).

Public API::

    Flavour  # frozen: name, label, autopilot, modes, offboard_name, takeoff_in_offboard,
             # takeoff_above_home, takeoff_unused, offboard_needs_stream, hold_after_stream,
             # home_at_seq_0, still_air_target, offboard_acceleration_unlimited
        .set_mode_params(mode) -> (param1, param2, param3)  # MAV_CMD_DO_SET_MODE
        .offboard_mode -> int; .in_our_control(custom_mode) -> bool
        .mode_name(custom_mode) -> str
        .takeoff_params(altitude) -> 7 floats                # MAV_CMD_NAV_TAKEOFF
        .first_endpoint -> int; .mission_items(endpoints) -> (items, first_endpoint)
    PX4, ARDUPILOT, FLAVOURS = {"px4": PX4, "ardupilot": ARDUPILOT}
    by_name(name) -> Flavour; of_profile(profile_flavour) -> Flavour
    autopilot_of(profile_flavour) -> Flavour | None          # None: "emulated"
    of_heartbeat(autopilot) -> Flavour | None
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

from chua_mission.mavlink import offboard
from chua_mission.mavlink.dialect import mavlink
from chua_mission.mavlink.mission_item import MissionItem

RUNNER_MODES = ("offboard", "hold", "land")


@dataclass(frozen=True)
class Flavour:
    """One autopilot family: its modes, takeoff, offboard entry and mission semantics."""

    name: str  # "px4" | "ardupilot": what profiles, fleet files, logs and messages say
    label: str  # "PX4" | "ArduPilot", for people
    autopilot: int  # HEARTBEAT autopilot (MAV_AUTOPILOT_*)
    modes: Mapping[str, int]  # runner mode (offboard | hold | land) -> custom_mode
    offboard_name: str  # the name of the mode that follows our setpoints
    set_mode_encoding: Callable[[int], tuple[float, float, float]]  # custom_mode -> params
    mode_names: Callable[[int], str]  # custom_mode -> its name
    takeoff_in_offboard: bool  # the offboard mode is set before arming: it takes off in it
    takeoff_above_home: bool  # NAV_TAKEOFF param7 above home (else AMSL)
    takeoff_unused: float  # NAV_TAKEOFF params 4-6 (yaw, lat, lon)
    offboard_needs_stream: bool  # the offboard mode is accepted only while setpoints stream
    hold_after_stream: bool  # when our stream ends, ask for hold (the mode would fail over)
    home_at_seq_0: bool  # the autopilot keeps HOME as mission item 0
    # its position controller follows a still-air copy of the path and rejects the wind
    # against it (ArduCopter; model: the emulator's InnerLoop.reject)
    still_air_target: bool
    # offboard acceleration setpoints are not limited by its acceleration limit (PX4:
    # MPC_ACC_HOR_MAX)
    offboard_acceleration_unlimited: bool

    def set_mode_params(self, mode: str) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE parameters for runner ``mode`` (offboard | hold | land)."""
        if mode not in self.modes:
            raise ValueError(f"mode = {mode!r}: not a runner mode (one of "
                             f"{', '.join(RUNNER_MODES)})")
        return self.set_mode_encoding(self.modes[mode])

    @property
    def offboard_mode(self) -> int:
        """custom_mode of a vehicle that follows our setpoints."""
        return self.modes["offboard"]

    def in_our_control(self, custom_mode: int) -> bool:
        """Whether a HEARTBEAT's ``custom_mode`` says the vehicle follows our setpoints."""
        return custom_mode == self.modes["offboard"]

    def mode_name(self, custom_mode: int) -> str:
        """Human name of a HEARTBEAT custom_mode (for the live table and the log)."""
        return self.mode_names(custom_mode)

    def takeoff_params(self, altitude: float) -> tuple[float, ...]:
        """MAV_CMD_NAV_TAKEOFF parameters; ``altitude``: above home or AMSL as
        :attr:`takeoff_above_home` says."""
        u = self.takeoff_unused
        return (0.0, 0.0, 0.0, u, u, u, altitude)

    @property
    def first_endpoint(self) -> int:
        """Index of the first uploaded item in the mission downloaded back."""
        return 1 if self.home_at_seq_0 else 0

    def mission_items(self, endpoints: list[MissionItem]) -> tuple[list[MissionItem], int]:
        """(items to upload, index of the first endpoint in the download)."""
        if self.home_at_seq_0:
            home = replace(endpoints[0], seq=0, z=0.0)  # replaced by HOME on the vehicle
            return ([home, *(replace(it, seq=it.seq + 1) for it in endpoints)],
                    self.first_endpoint)
        return list(endpoints), self.first_endpoint

    def __str__(self) -> str:
        return self.name


PX4 = Flavour(
    name="px4", label="PX4", autopilot=mavlink.MAV_AUTOPILOT_PX4,
    modes={"offboard": offboard.PX4_OFFBOARD, "hold": offboard.PX4_HOLD,
           "land": offboard.PX4_LAND},
    offboard_name="OFFBOARD", set_mode_encoding=offboard.px4_set_mode_params,
    mode_names=offboard.px4_mode_name, takeoff_in_offboard=False, takeoff_above_home=False,
    takeoff_unused=float("nan"), offboard_needs_stream=True, hold_after_stream=True,
    home_at_seq_0=False, still_air_target=False, offboard_acceleration_unlimited=True)

ARDUPILOT = Flavour(
    name="ardupilot", label="ArduPilot", autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes={"offboard": offboard.AP_GUIDED, "hold": offboard.AP_BRAKE, "land": offboard.AP_LAND},
    offboard_name="GUIDED", set_mode_encoding=offboard.ardupilot_set_mode_params,
    mode_names=offboard.ardupilot_mode_name, takeoff_in_offboard=True, takeoff_above_home=True,
    takeoff_unused=0.0, offboard_needs_stream=False, hold_after_stream=False,
    home_at_seq_0=True, still_air_target=True, offboard_acceleration_unlimited=False)

FLAVOURS: dict[str, Flavour] = {f.name: f for f in (PX4, ARDUPILOT)}
_BY_AUTOPILOT = {f.autopilot: f for f in FLAVOURS.values()}


def by_name(name: str) -> Flavour:
    """The family called ``name`` ("px4" | "ardupilot")."""
    if name not in FLAVOURS:
        raise ValueError(f"flavour = {name!r}: not an autopilot family (one of "
                         f"{', '.join(FLAVOURS)})")
    return FLAVOURS[name]


def of_profile(profile_flavour: str) -> Flavour:
    """The family a vehicle profile's ``flavour`` flies as: ArduPilot for "ardupilot", PX4
    for "px4" and "emulated" (the ideal emulated vehicle speaks PX4 unless told otherwise)."""
    return ARDUPILOT if profile_flavour == ARDUPILOT.name else PX4


def autopilot_of(profile_flavour: str) -> Flavour | None:
    """The real autopilot a vehicle profile's ``flavour`` names, None for "emulated" (the
    ideal emulated vehicle: no autopilot's limits or quirks)."""
    return FLAVOURS.get(profile_flavour)


def of_heartbeat(autopilot: int) -> Flavour | None:
    """The family a HEARTBEAT's ``autopilot`` field names, None for any other autopilot."""
    return _BY_AUTOPILOT.get(autopilot)
