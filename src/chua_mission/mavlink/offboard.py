"""Offboard/guided control rules of PX4 and ArduPilot: modes, entry/loss timing, type_mask.

Pure state and functions, no I/O: the emulator uses them to enforce what an autopilot would
enforce, the runner to know what it may do (docs/architecture.md, 'Sans-IO protocols': one rule,
both sides).

PX4 (its offboard mode as PX4 documents it; what PX4 SIH was measured to do is in
:mod:`chua_mission.emulator.flavour` and docs/fly.md):
- "The vehicle must be already be receiving a stream of MAVLink setpoint messages before this
  mode can be engaged": setpoints must have streamed for more than 1 s at 2 Hz or more
  (:class:`OffboardMonitor` ``can_enter``).
- offboard loss: no setpoint for COM_OF_LOSS_T (default 1.0 s) -> failsafe (hold)
  (``lost``).
- custom_mode = main_mode << 16 | sub_mode << 24.
- SET_POSITION_TARGET_LOCAL_NED: per axis, the fields not ignored are used (PX4's MAVLink receiver);
  the position controller needs every axis to have at least one of position, velocity,
  acceleration, x and y with the same components, and rejects force setpoints
  (:func:`classify_px4`). A rejected setpoint does not count for the stream.

ArduPilot Copter (its handler of SET_POSITION_TARGET_LOCAL_NED):
- GUIDED mode, custom_mode = mode number (:data:`ARDUPILOT_COPTER_MODES`).
- a field (position, velocity, acceleration) is used only when all three of its axis bits are
  clear and ignored only when all three are set; accepted combinations: position, velocity,
  acceleration, position+velocity, velocity+acceleration, position+velocity+acceleration;
  anything else makes the vehicle stop (:func:`classify_ardupilot`).
- no stream is needed before GUIDED; velocity/acceleration setpoints time out after
  GUID_TIMEOUT (default 3 s) and the vehicle stops (:func:`ardupilot_guided_monitor`).

Public API::

    # PX4 custom modes
    PX4_MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6,
                "STABILIZED": 7, "RATTITUDE": 8}
    PX4_AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6,
                    "FOLLOW_TARGET": 8, "PRECLAND": 9}
    px4_custom_mode(main, sub=0) -> int; px4_decode(custom_mode) -> (main, sub)
    PX4_OFFBOARD, PX4_POSCTL, PX4_HOLD (AUTO.LOITER), PX4_LAND, PX4_TAKEOFF, PX4_MISSION,
    PX4_RTL, PX4_MANUAL, PX4_ALTCTL                       # custom_mode values
    px4_mode_name(custom_mode) -> str                     # "OFFBOARD", "AUTO.LOITER", ...
    px4_mode_by_name(name) -> int                         # also accepts "HOLD", "LAND", ...
    px4_set_mode_params(custom_mode) -> (param1, param2, param3)   # MAV_CMD_DO_SET_MODE
    px4_mode_from_set_mode(param1, param2, param3) -> int
    # ArduPilot Copter
    ARDUPILOT_COPTER_MODES = {"STABILIZE": 0, ..., "GUIDED": 4, "LOITER": 5, "RTL": 6,
                              "LAND": 9, "POSHOLD": 16, "BRAKE": 17, ...}
    ardupilot_mode_name(custom_mode) -> str; ardupilot_set_mode_params(mode) -> (1, mode, 0)
    # type_mask
    IGNORE_X ... IGNORE_YAW_RATE (bits 1 .. 2048), FORCE_SET = 512
    type_mask(position=False, velocity=False, acceleration=False, yaw=False, yaw_rate=False)
    MASK_POSITION, MASK_VELOCITY, MASK_ACCELERATION, MASK_POS_VEL, MASK_VEL_ACC,
    MASK_POS_VEL_ACC                                      # yaw and yaw rate ignored
    SetpointUse(position, velocity, acceleration, yaw, yaw_rate)  # frozen; .kind str
    classify_px4(mask) -> SetpointUse | None             # None: PX4 does not use it
    classify_ardupilot(mask) -> SetpointUse | None       # None: Copter stops
    used_fields(mask) -> SetpointUse                     # per-field use, no acceptance rule
    # timing
    OffboardMonitor(entry_stream_s=1.0, entry_rate_hz=2.0, loss_timeout_s=1.0)
        .setpoint(now); .can_enter(now) -> bool; .lost(now) -> bool
        .stream_duration(now) -> float; .last: float | None; .reset()
    px4_offboard_monitor(com_of_loss_t=1.0) -> OffboardMonitor
    ardupilot_guided_monitor(guid_timeout=3.0) -> OffboardMonitor   # no entry stream needed
"""

from __future__ import annotations

from dataclasses import dataclass

# ---------------------------------------------------------------------------------------------
# PX4 custom_mode: main_mode << 16 | sub_mode << 24

PX4_MAIN = {
    "MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6,
    "STABILIZED": 7, "RATTITUDE": 8,
}  # fmt: skip
PX4_AUTO_SUB = {
    "READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6,
    "FOLLOW_TARGET": 8, "PRECLAND": 9,
}  # fmt: skip
_PX4_MAIN_NAME = {v: k for k, v in PX4_MAIN.items()}
_PX4_SUB_NAME = {v: k for k, v in PX4_AUTO_SUB.items()}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 HEARTBEAT custom_mode: main_mode in bits 16-23, sub_mode in bits 24-31."""
    if not (0 <= main <= 255 and 0 <= sub <= 255):
        raise ValueError(f"main, sub = {main}, {sub}: must be 0..255")
    return (main << 16) | (sub << 24)


def px4_decode(custom_mode: int) -> tuple[int, int]:
    """custom_mode -> (main_mode, sub_mode)."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


PX4_MANUAL = px4_custom_mode(1)
PX4_ALTCTL = px4_custom_mode(2)
PX4_POSCTL = px4_custom_mode(3)
PX4_OFFBOARD = px4_custom_mode(6)
PX4_TAKEOFF = px4_custom_mode(4, 2)
PX4_HOLD = px4_custom_mode(4, 3)  # AUTO.LOITER, shown as "Hold"
PX4_MISSION = px4_custom_mode(4, 4)
PX4_RTL = px4_custom_mode(4, 5)
PX4_LAND = px4_custom_mode(4, 6)

_PX4_ALIASES = {
    "HOLD": PX4_HOLD, "LOITER": PX4_HOLD, "LAND": PX4_LAND, "TAKEOFF": PX4_TAKEOFF,
    "MISSION": PX4_MISSION, "RTL": PX4_RTL, "POSITION": PX4_POSCTL, "ALTITUDE": PX4_ALTCTL,
}  # fmt: skip


def px4_mode_name(custom_mode: int) -> str:
    """ "OFFBOARD", "POSCTL", "AUTO.LOITER", ... (or "UNKNOWN(main,sub)")."""
    main, sub = px4_decode(custom_mode)
    name = _PX4_MAIN_NAME.get(main)
    if name is None:
        return f"UNKNOWN({main},{sub})"
    if main == PX4_MAIN["AUTO"]:
        return f"AUTO.{_PX4_SUB_NAME.get(sub, str(sub))}"
    return name


def px4_mode_by_name(name: str) -> int:
    """Mode name (as px4_mode_name gives, or HOLD/LAND/TAKEOFF/RTL/MISSION) -> custom_mode."""
    key = name.strip().upper()
    if key in _PX4_ALIASES:
        return _PX4_ALIASES[key]
    if key.startswith("AUTO."):
        sub = key[5:]
        if sub in PX4_AUTO_SUB:
            return px4_custom_mode(PX4_MAIN["AUTO"], PX4_AUTO_SUB[sub])
    if key in PX4_MAIN and key != "AUTO":
        return px4_custom_mode(PX4_MAIN[key])
    raise ValueError(f"mode = {name!r}: not a PX4 mode")


def px4_set_mode_params(custom_mode: int) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE params 1-3 for PX4: (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)."""
    main, sub = px4_decode(custom_mode)
    return 1.0, float(main), float(sub)


def px4_mode_from_set_mode(param1: float, param2: float, param3: float) -> int:
    """MAV_CMD_DO_SET_MODE params -> PX4 custom_mode (param3 NaN/absent = sub 0)."""
    if int(param1) & 1 == 0:
        raise ValueError(f"param1 = {param1!r}: MAV_MODE_FLAG_CUSTOM_MODE_ENABLED not set")
    sub = 0 if param3 != param3 else int(param3)
    return px4_custom_mode(int(param2), sub)


# ---------------------------------------------------------------------------------------------
# ArduPilot Copter modes (the mode numbers ArduCopter defines)

ARDUPILOT_COPTER_MODES = {
    "STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4, "LOITER": 5, "RTL": 6,
    "CIRCLE": 7, "LAND": 9, "DRIFT": 11, "SPORT": 13, "FLIP": 14, "AUTOTUNE": 15,
    "POSHOLD": 16, "BRAKE": 17, "THROW": 18, "AVOID_ADSB": 19, "GUIDED_NOGPS": 20,
    "SMART_RTL": 21,
}  # fmt: skip
_AP_NAME = {v: k for k, v in ARDUPILOT_COPTER_MODES.items()}
AP_GUIDED = 4
AP_LOITER = 5
AP_LAND = 9
AP_BRAKE = 17


def ardupilot_mode_name(custom_mode: int) -> str:
    return _AP_NAME.get(custom_mode, f"UNKNOWN({custom_mode})")


def ardupilot_set_mode_params(mode: int) -> tuple[float, float, float]:
    """MAV_CMD_DO_SET_MODE params 1-3 for ArduPilot: (custom mode enabled, mode number, 0)."""
    return 1.0, float(mode), 0.0


# ---------------------------------------------------------------------------------------------
# SET_POSITION_TARGET_LOCAL_NED type_mask (POSITION_TARGET_TYPEMASK)

IGNORE_X, IGNORE_Y, IGNORE_Z = 1, 2, 4
IGNORE_VX, IGNORE_VY, IGNORE_VZ = 8, 16, 32
IGNORE_AX, IGNORE_AY, IGNORE_AZ = 64, 128, 256
FORCE_SET = 512
IGNORE_YAW = 1024
IGNORE_YAW_RATE = 2048
_POS = IGNORE_X | IGNORE_Y | IGNORE_Z
_VEL = IGNORE_VX | IGNORE_VY | IGNORE_VZ
_ACC = IGNORE_AX | IGNORE_AY | IGNORE_AZ


def type_mask(
    position: bool = False,
    velocity: bool = False,
    acceleration: bool = False,
    yaw: bool = False,
    yaw_rate: bool = False,
) -> int:
    """type_mask that uses the named fields on all three axes and ignores the rest."""
    m = 0
    m |= 0 if position else _POS
    m |= 0 if velocity else _VEL
    m |= 0 if acceleration else _ACC
    m |= 0 if yaw else IGNORE_YAW
    m |= 0 if yaw_rate else IGNORE_YAW_RATE
    return m


MASK_POSITION = type_mask(position=True)
MASK_VELOCITY = type_mask(velocity=True)
MASK_ACCELERATION = type_mask(acceleration=True)
MASK_POS_VEL = type_mask(position=True, velocity=True)
MASK_VEL_ACC = type_mask(velocity=True, acceleration=True)
MASK_POS_VEL_ACC = type_mask(position=True, velocity=True, acceleration=True)


@dataclass(frozen=True)
class SetpointUse:
    """Which fields of a setpoint are used; each of position/velocity/acceleration is a
    3-tuple of bools (x/north, y/east, z/down)."""

    position: tuple[bool, bool, bool]
    velocity: tuple[bool, bool, bool]
    acceleration: tuple[bool, bool, bool]
    yaw: bool
    yaw_rate: bool

    @property
    def kind(self) -> str:
        """ "position", "velocity", "acceleration", "position+velocity", ...; "mixed" when the
        axes differ."""
        parts = []
        for name, axes in (("position", self.position), ("velocity", self.velocity),
                           ("acceleration", self.acceleration)):  # fmt: skip
            if all(axes):
                parts.append(name)
            elif any(axes):
                return "mixed"
        return "+".join(parts) if parts else "none"


def used_fields(mask: int) -> SetpointUse:
    """Per-axis use of each field, from the ignore bits (no acceptance rule applied)."""

    def axes(b0: int, b1: int, b2: int) -> tuple[bool, bool, bool]:
        return (not mask & b0, not mask & b1, not mask & b2)

    return SetpointUse(
        position=axes(IGNORE_X, IGNORE_Y, IGNORE_Z),
        velocity=axes(IGNORE_VX, IGNORE_VY, IGNORE_VZ),
        acceleration=axes(IGNORE_AX, IGNORE_AY, IGNORE_AZ),
        yaw=not mask & IGNORE_YAW,
        yaw_rate=not mask & IGNORE_YAW_RATE,
    )


def classify_px4(mask: int) -> SetpointUse | None:
    """How PX4 uses a SET_POSITION_TARGET_LOCAL_NED type_mask, or None if it rejects it
    (force bit set, an axis with nothing to control, or x and y with different fields)."""
    if mask & FORCE_SET:
        return None
    u = used_fields(mask)
    per_axis = list(zip(u.position, u.velocity, u.acceleration, strict=True))  # (x, y, z)
    if not all(any(a) for a in per_axis):
        return None
    if per_axis[0] != per_axis[1]:
        return None
    return u


def classify_ardupilot(mask: int) -> SetpointUse | None:
    """How ArduPilot Copter GUIDED uses a type_mask, or None if it makes the vehicle stop."""
    if mask & FORCE_SET:
        return None
    use = []
    for bits in (_POS, _VEL, _ACC):
        field = mask & bits
        if field == bits:
            use.append(False)
        elif field == 0:
            use.append(True)
        else:
            return None  # partial axes: not a valid setpoint for Copter
    pos, vel, acc = use
    if (pos, vel, acc) not in {
        (True, False, False), (False, True, False), (False, False, True),
        (True, True, False), (False, True, True), (True, True, True),
    }:  # fmt: skip
        return None
    return used_fields(mask)


# ---------------------------------------------------------------------------------------------
# entry and loss timing


class OffboardMonitor:
    """Tracks a setpoint stream: may offboard be entered, has it been lost.

    ``setpoint(now)`` records each accepted setpoint (s). The stream is unbroken while
    consecutive setpoints are at most 1/entry_rate_hz apart; ``can_enter`` is true once the
    unbroken stream is longer than ``entry_stream_s`` and still alive; ``lost`` is true when
    the last setpoint is older than ``loss_timeout_s`` (or there was none).
    """

    def __init__(
        self, entry_stream_s: float = 1.0, entry_rate_hz: float = 2.0, loss_timeout_s: float = 1.0
    ) -> None:
        if entry_rate_hz <= 0 or loss_timeout_s <= 0 or entry_stream_s < 0:
            raise ValueError(
                f"entry_stream_s, entry_rate_hz, loss_timeout_s = {entry_stream_s}, "
                f"{entry_rate_hz}, {loss_timeout_s}: must be >= 0, > 0, > 0"
            )
        self.entry_stream_s = entry_stream_s
        self.max_gap = 1.0 / entry_rate_hz
        self.loss_timeout_s = loss_timeout_s
        self.reset()

    def reset(self) -> None:
        self.last: float | None = None
        self.stream_start: float | None = None

    def setpoint(self, now: float) -> None:
        if self.last is None or now - self.last > self.max_gap:
            self.stream_start = now
        self.last = now

    def stream_duration(self, now: float) -> float:
        """Length (s) of the unbroken stream that is still alive at ``now`` (0 if none)."""
        if self.last is None or self.stream_start is None or now - self.last > self.max_gap:
            return 0.0
        return self.last - self.stream_start

    def can_enter(self, now: float) -> bool:
        if self.entry_stream_s == 0:
            return self.last is not None and not self.lost(now)
        return self.stream_duration(now) > self.entry_stream_s

    def lost(self, now: float) -> bool:
        return self.last is None or now - self.last > self.loss_timeout_s


def px4_offboard_monitor(com_of_loss_t: float = 1.0) -> OffboardMonitor:
    """PX4: > 1 s of setpoints at >= 2 Hz to enter; lost after COM_OF_LOSS_T."""
    return OffboardMonitor(1.0, 2.0, com_of_loss_t)


def ardupilot_guided_monitor(guid_timeout: float = 3.0) -> OffboardMonitor:
    """ArduPilot Copter: GUIDED needs no stream before entry; setpoints time out after
    GUID_TIMEOUT."""
    return OffboardMonitor(0.0, 1.0 / guid_timeout, guid_timeout)
