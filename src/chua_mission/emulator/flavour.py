"""The two autopilot faces of the emulated vehicle: PX4 and ArduCopter mode numbers and rules.

PX4 custom_mode is main_mode << 16 | sub_mode << 24; ArduCopter's is the mode number. Both sets of
definitions are the shared ones of ``mavlink/offboard.py``; this module maps the emulator's
internal modes onto them and holds the per-flavour constants (versions, defaults, live parameters).

:class:`VehicleFlavour` (:data:`PX4_VEHICLE`, :data:`ARDUPILOT_VEHICLE`) is the vehicle side
of a family as one object, built on the ground station's ``mavlink/flavour.py`` (its mode
numbers, takeoff and mission semantics): looked up once from the config's flavour name
(:func:`vehicle_flavour`), stored on the vehicle and asked instead of comparing names.

Internal modes: ``idle`` (on the ground, not flying itself), ``hold``, ``takeoff``, ``land``,
``offboard`` (PX4 OFFBOARD / ArduCopter GUIDED), ``posctl`` (PX4 POSCTL/ALTCTL, a position
hold), ``brake`` (ArduCopter BRAKE).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

from chua_mission.emulator import setpoints
from chua_mission.mavlink import flavour, offboard
from chua_mission.mavlink.flavour import Flavour
from chua_mission.profiles import POSITION_GAIN_PARAM

# PX4 custom_mode encoding main_mode << 16 | sub_mode << 24 and ArduCopter mode numbers: the
# shared definitions of mavlink/offboard.py
PX4_MAIN_POSCTL = offboard.PX4_MAIN["POSCTL"]
PX4_MAIN_ALTCTL = offboard.PX4_MAIN["ALTCTL"]
PX4_MAIN_AUTO = offboard.PX4_MAIN["AUTO"]
PX4_MAIN_OFFBOARD = offboard.PX4_MAIN["OFFBOARD"]
PX4_SUB_TAKEOFF = offboard.PX4_AUTO_SUB["TAKEOFF"]
PX4_SUB_LOITER = offboard.PX4_AUTO_SUB["LOITER"]
PX4_SUB_LAND = offboard.PX4_AUTO_SUB["LAND"]
px4_custom_mode = offboard.px4_custom_mode
PX4_OFFBOARD = offboard.PX4_OFFBOARD
PX4_HOLD = offboard.PX4_HOLD
PX4_TAKEOFF = offboard.PX4_TAKEOFF
PX4_LAND = offboard.PX4_LAND
PX4_POSCTL = offboard.PX4_POSCTL

AP_STABILIZE = offboard.ARDUPILOT_COPTER_MODES["STABILIZE"]
AP_GUIDED = offboard.ARDUPILOT_COPTER_MODES["GUIDED"]
AP_LOITER = offboard.ARDUPILOT_COPTER_MODES["LOITER"]
AP_LAND = offboard.ARDUPILOT_COPTER_MODES["LAND"]
AP_BRAKE = offboard.ARDUPILOT_COPTER_MODES["BRAKE"]
TIMER_EPS = 1e-9  # s, so that an age of exactly the timeout (float ticks) is not yet a loss

DEFAULT_TAKEOFF_ALT = 2.5  # m, MIS_TAKEOFF_ALT
ARM_FORCE_MAGIC = 21196.0
PX4_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255  # v1.14.0 official
AP_VERSION = (4 << 24) | (5 << 16) | (0 << 8) | 255  # v4.5.0 official

# Parameters whose value changes the emulated behaviour: name -> (attribute, scale to SI)
PX4_LIVE_PARAMS = {
    "MPC_XY_VEL_MAX": ("xy_vel_max", 1.0), "MPC_Z_VEL_MAX_UP": ("z_vel_max_up", 1.0),
    "MPC_Z_VEL_MAX_DN": ("z_vel_max_dn", 1.0), "MPC_ACC_HOR_MAX": ("xy_acc_max", 1.0),
    "MPC_ACC_UP_MAX": ("z_acc_max", 1.0),
}
AP_LIVE_PARAMS = {
    "WPNAV_SPEED": ("xy_vel_max", 0.01), "WPNAV_SPEED_UP": ("z_vel_max_up", 0.01),
    "WPNAV_SPEED_DN": ("z_vel_max_dn", 0.01), "WPNAV_ACCEL": ("xy_acc_max", 0.01),
    "WPNAV_ACCEL_Z": ("z_acc_max", 0.01),
}


# ---------------------------------------------------------------------------------------------
# PX4 rules as measured on PX4 SIH (docs/fly.md, 'PX4 and ArduPilot differences')

def px4_offboard_monitor(com_of_loss_t: float) -> offboard.OffboardMonitor:
    """PX4's OFFBOARD entry and loss as measured: DO_SET_MODE OFFBOARD is ACCEPTED when a valid
    setpoint arrived within the last COM_OF_LOSS_T (even a single one 0.1 s earlier), else
    TEMPORARILY_REJECTED; OFFBOARD is lost (-> Hold) when none arrives for COM_OF_LOSS_T.
    No stream length or rate is required (unlike the > 1 s at 2 Hz the PX4 docs suggest)."""
    return offboard.OffboardMonitor(0.0, 1.0 / com_of_loss_t, com_of_loss_t)


# ---------------------------------------------------------------------------------------------
# ArduCopter rules (ArduCopter V4.7 SITL as measured, and ArduPilot's source)

AP_DISARM_DELAY_S = 10.0  # DISARM_DELAY default: auto-disarm when armed on the ground this long
AP_AIRBORNE_M = 0.5  # m: a takeoff climb below this is still "land complete" (land detector)
AP_LOITER_DESCENT = 2.5  # m/s: LOITER with throttle at minimum (SITL RC3 = 1000) descends at
# the pilot's maximum descent rate (PILOT_SPEED_DN 0 -> PILOT_SPEED_UP, 250 cm/s default)

# The params ArduPilot's handlers compare or convert to integers, per command (its common and
# Copter MAVLink command handlers). With SIM_FLOAT_EXCEPT 1 (SITL's default) a NaN there traps
# and the process dies (fault fpe=trap); on a flight controller the comparison is just false.
AP_COMPARED_PARAMS = {
    176: (1, 2),  # MAV_CMD_DO_SET_MODE: (uint32_t)param1, param2
    511: (1, 2, 3),  # MAV_CMD_SET_MESSAGE_INTERVAL: (uint32_t)param1, param2, is_zero(param3)
    512: (1,),  # MAV_CMD_REQUEST_MESSAGE: (uint32_t)param1
    400: (1, 2),  # MAV_CMD_COMPONENT_ARM_DISARM: is_equal(param1, 1), param2 (force magic)
    22: (3, 7),  # MAV_CMD_NAV_TAKEOFF: is_zero(param3) (no horizontal nav), param7 * 100
}


def ardupilot_stored_mission(items: tuple, home: tuple[int, int, float]) -> tuple:
    """The mission an ArduCopter holds after an upload of ``items`` (seq 0..n-1), as it reads
    back (AP_Mission, MissionItemProtocol_Waypoints):

    - seq 0 is HOME: whatever was uploaded there is stored but read_cmd_from_storage(0)
      returns the AHRS home: MAV_CMD_NAV_WAYPOINT, MAV_FRAME_GLOBAL (absolute altitude);
    - the other items are stored as Mission_Command locations and converted back by
      mission_cmd_to_mavlink_int: frame MAV_FRAME_GLOBAL_RELATIVE_ALT (3) for a relative
      altitude (uploaded as 3 or 6), MAV_FRAME_GLOBAL (0) for an absolute one (0 or 5),
      MAV_FRAME_GLOBAL_TERRAIN_ALT (10) for terrain (10 or 11); altitude in whole cm
      (int32 cm, truncated); NAV_WAYPOINT keeps only param1 (Copter's delay, uint16 s),
      params 2-4 read back 0; autocontinue 1, current 0.

    ``home``: (lat degE7, lon degE7, alt m AMSL). Items are ``mavlink.mission_item.MissionItem``.
    """
    from dataclasses import replace

    from chua_mission.mavlink.dialect import mavlink as mav

    frames_back = {mav.MAV_FRAME_GLOBAL_RELATIVE_ALT: mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                   mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mav.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                   mav.MAV_FRAME_GLOBAL: mav.MAV_FRAME_GLOBAL,
                   mav.MAV_FRAME_GLOBAL_INT: mav.MAV_FRAME_GLOBAL,
                   mav.MAV_FRAME_GLOBAL_TERRAIN_ALT: mav.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                   mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: mav.MAV_FRAME_GLOBAL_TERRAIN_ALT}
    out = []
    for it in items:
        if it.seq == 0:
            out.append(replace(it, command=mav.MAV_CMD_NAV_WAYPOINT, frame=mav.MAV_FRAME_GLOBAL,
                               x=home[0], y=home[1], z=_cm(home[2]), param1=0.0, param2=0.0,
                               param3=0.0, param4=0.0, current=0, autocontinue=1))
            continue
        if it.frame not in frames_back:
            out.append(replace(it, current=0, autocontinue=1))
            continue
        p1 = it.param1
        if it.command == mav.MAV_CMD_NAV_WAYPOINT:
            p1 = float(min(max(int(p1), 0), 65535)) if p1 == p1 and abs(p1) < 1e9 else 0.0
            it = replace(it, param2=0.0, param3=0.0, param4=0.0)
        out.append(replace(it, frame=frames_back[it.frame], z=_cm(it.z), param1=p1,
                           current=0, autocontinue=1))
    return tuple(out)


def _cm(alt_m: float) -> float:
    """Altitude as ArduPilot stores it: int32 centimetres (truncated), back in metres."""
    if not alt_m == alt_m or abs(alt_m) > 8e5:  # NaN or out of Location's range
        return 0.0
    return int(alt_m * 100.0) / 100.0


# ---------------------------------------------------------------------------------------------
# The vehicle side of each family, as one object


@dataclass(frozen=True)
class VehicleFlavour:
    """How one autopilot family answers, as the emulated vehicle plays it. ``family`` is the
    ground station's :class:`~chua_mission.mavlink.flavour.Flavour` (offboard and land mode
    numbers, takeoff and mission semantics are defined there once); the rest is what only the
    vehicle side needs. Looked up once from the config's flavour name (:func:`vehicle_flavour`)
    and kept on the vehicle as ``vehicle.flavour``."""

    family: Flavour
    custom_modes: Mapping[str, int]  # internal mode -> HEARTBEAT custom_mode
    version: int  # AUTOPILOT_VERSION flight_sw_version
    classify: Callable  # SET_POSITION_TARGET_LOCAL_NED -> Setpoint | None (setpoints.py)
    offboard_monitor: Callable[[float], offboard.OffboardMonitor]  # loss timeout -> monitor
    offboard_timeout_param: str  # COM_OF_LOSS_T | GUID_TIMEOUT
    takeoff_alt_param: str | None  # the default NAV_TAKEOFF altitude (PX4 MIS_TAKEOFF_ALT)
    disarm_delay_param: str | None  # auto-disarm on the ground (ArduCopter DISARM_DELAY)
    live_params: Mapping[str, tuple[str, float]]  # name -> (limit attribute, scale to SI)
    position_gain_param: str  # the horizontal position gain's parameter
    out_of_sequence: str  # what its mission server does with an unexpected item
    compared_params: Mapping[int, tuple[int, ...]]  # command -> params SITL traps a NaN in
    main_sub_modes: bool  # DO_SET_MODE as PX4's main/sub mode (else ArduCopter's number)
    setpoints_only_in_offboard: bool  # setpoints outside GUIDED are dropped (ArduCopter)
    offboard_entry_stops: bool  # entering GUIDED holds until a setpoint (ModeGuided::init)
    setpoint_ends_takeoff: bool  # a setpoint during the takeoff replaces it (GUIDED)
    takeoff_ends_in_offboard: bool  # the takeoff ends in GUIDED at the target (else hold)
    holds_on_offboard_loss: bool  # OFFBOARD lost -> Hold (PX4) (else GUIDED stops)
    land_detector: bool  # ArduCopter's land complete / auto-disarm
    hold_descends: bool  # LOITER without RC descends at the pilot's rate (ArduCopter SITL)
    interval_param3_zero: bool  # SET_MESSAGE_INTERVAL param3 must be 0 (else DENIED)
    heartbeat_rate_fixed: bool  # SET_MESSAGE_INTERVAL of HEARTBEAT -> FAILED (PX4)
    # the horizontal position error becomes a velocity through a square-root law beyond
    # a / K^2 (ArduCopter's AC_P_2D: it brakes in time for a far target), else linearly
    position_sqrt_controller: bool = False

    @property
    def name(self) -> str:
        return self.family.name

    @property
    def autopilot(self) -> int:
        return self.family.autopilot

    def custom_mode(self, mode: str) -> int:
        """HEARTBEAT custom_mode of internal ``mode``."""
        return self.custom_modes[mode]

    def __str__(self) -> str:
        return self.name


PX4_VEHICLE = VehicleFlavour(
    family=flavour.PX4,
    custom_modes={"idle": PX4_HOLD, "hold": flavour.PX4.modes["hold"], "takeoff": PX4_TAKEOFF,
                  "land": flavour.PX4.modes["land"], "offboard": flavour.PX4.offboard_mode,
                  "posctl": PX4_POSCTL},
    version=PX4_VERSION, classify=setpoints.classify_px4, offboard_monitor=px4_offboard_monitor,
    offboard_timeout_param="COM_OF_LOSS_T", takeoff_alt_param="MIS_TAKEOFF_ALT",
    disarm_delay_param=None, live_params=PX4_LIVE_PARAMS,
    position_gain_param=POSITION_GAIN_PARAM[flavour.PX4.name], out_of_sequence="ignore",
    compared_params={}, main_sub_modes=True, setpoints_only_in_offboard=False,
    offboard_entry_stops=False, setpoint_ends_takeoff=False, takeoff_ends_in_offboard=False,
    holds_on_offboard_loss=True, land_detector=False, hold_descends=False,
    interval_param3_zero=False, heartbeat_rate_fixed=True)

ARDUPILOT_VEHICLE = VehicleFlavour(
    family=flavour.ARDUPILOT,
    custom_modes={"idle": AP_STABILIZE, "hold": AP_LOITER, "takeoff": AP_GUIDED,
                  "land": flavour.ARDUPILOT.modes["land"],
                  "offboard": flavour.ARDUPILOT.offboard_mode,
                  "brake": flavour.ARDUPILOT.modes["hold"]},
    version=AP_VERSION, classify=setpoints.classify_ardupilot,
    offboard_monitor=offboard.ardupilot_guided_monitor, offboard_timeout_param="GUID_TIMEOUT",
    takeoff_alt_param=None, disarm_delay_param="DISARM_DELAY", live_params=AP_LIVE_PARAMS,
    position_gain_param=POSITION_GAIN_PARAM[flavour.ARDUPILOT.name],
    out_of_sequence="invalid_sequence",
    compared_params=AP_COMPARED_PARAMS, main_sub_modes=False, setpoints_only_in_offboard=True,
    offboard_entry_stops=True, setpoint_ends_takeoff=True, takeoff_ends_in_offboard=True,
    holds_on_offboard_loss=False, land_detector=True, hold_descends=True,
    interval_param3_zero=True, heartbeat_rate_fixed=False, position_sqrt_controller=True)

VEHICLE_FLAVOURS = {f.name: f for f in (PX4_VEHICLE, ARDUPILOT_VEHICLE)}


def vehicle_flavour(name: str) -> VehicleFlavour:
    """The vehicle side of the family called ``name`` (:func:`mavlink.flavour.by_name`)."""
    return VEHICLE_FLAVOURS[flavour.by_name(name).name]
