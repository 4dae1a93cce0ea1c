"""The two autopilot faces of the emulated vehicle: PX4 and ArduCopter mode numbers and rules.

PX4 custom_mode is main_mode << 16 | sub_mode << 24; ArduCopter's is the mode number. Both sets of
definitions are the shared ones of ``mavlink/offboard.py``; this module maps the emulator's
internal modes onto them and holds the per-flavour constants (versions, defaults, live parameters).

Internal modes: ``idle`` (on the ground, not flying itself), ``hold``, ``takeoff``, ``land``,
``offboard`` (PX4 OFFBOARD / ArduCopter GUIDED), ``posctl`` (PX4 POSCTL/ALTCTL, a position
hold), ``brake`` (ArduCopter BRAKE).
"""

from __future__ import annotations

from chua_mission.mavlink import offboard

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


def custom_mode(flavour: str, mode: str) -> int:
    """HEARTBEAT custom_mode of internal ``mode`` on a ``flavour`` ("px4" | "ardupilot")."""
    if flavour == "px4":
        return {"idle": PX4_HOLD, "hold": PX4_HOLD, "takeoff": PX4_TAKEOFF,
                "land": PX4_LAND, "offboard": PX4_OFFBOARD, "posctl": PX4_POSCTL}[mode]
    return {"idle": AP_STABILIZE, "hold": AP_LOITER, "takeoff": AP_GUIDED,
            "land": AP_LAND, "offboard": AP_GUIDED, "brake": AP_BRAKE}[mode]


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
