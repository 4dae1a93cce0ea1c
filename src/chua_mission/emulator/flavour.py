"""The two autopilot faces of the emulated vehicle: PX4 and ArduCopter mode numbers and rules.

PX4 custom_mode is main_mode << 16 | sub_mode << 24 (px4_custom_mode.h); ArduCopter's is the
mode number (ArduCopter/mode.h). Both sets of definitions are the shared ones of
``mavlink/offboard.py``; this module maps the emulator's internal modes onto them and holds
the per-flavour constants (versions, defaults, live parameters).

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
