"""Mission and parameter services of the emulated vehicle: glue to the shared machines.

:class:`Services` is a mixin of :class:`~chua_mission.emulator.vehicle.Vehicle`: the
parameter set a vehicle starts with, what a changed parameter does to the emulated behaviour
(limits, offboard loss timeout), and what the vehicle sends after the mission machine
(``mavlink.mission_server.MissionServer``) has spoken (fault ``wrong-sequence`` of uploads, and
MISSION_CURRENT after a stored or cleared plan); an ArduPilot vehicle stores an uploaded plan
as ArduPilot does (HOME at seq 0, frames as it reports them: ``flavour.ardupilot_stored_mission``).
"""

from __future__ import annotations

import math

from chua_mission.emulator.dynamics import Limits
from chua_mission.emulator.flavour import (
    AP_DISARM_DELAY_S,
    DEFAULT_TAKEOFF_ALT,
    TIMER_EPS,
    ardupilot_stored_mission,
)
from chua_mission.mavlink import frames
from chua_mission.mavlink.dialect import mavlink as mav
from chua_mission.mavlink.mission_server import MissionCleared, MissionStored
from chua_mission.profiles import position_gain

# fault names of config.FaultConfig.mission -> the shared MissionServer's
MISSION_FAULT_NAMES = {"no-response": "no_response", "first-response-dropped": "drop_first",
                       "wrong-sequence": "wrong_seq", "error-ack": "error_ack",
                       "missing-final-ack": "no_final_ack",
                       "duplicate-request": "duplicate_request", "stall-once": "stall_once"}


class Services:
    """Mission and parameter glue of a :class:`~chua_mission.emulator.vehicle.Vehicle` (mixin)."""

    def _initial_params(self) -> dict[str, float]:
        values = dict(self.profile.parameters)
        values.update(self.profile.tuning)  # an emulated vehicle is tuned as its profile says
        fl = self.flavour
        gain = position_gain(self.profile, fl.name)  # a real autopilot's always exists
        if gain is not None:
            values[fl.position_gain_param] = gain
        values.setdefault(fl.offboard_timeout_param, self.profile.offboard_loss_timeout_s)
        if fl.takeoff_alt_param:  # PX4 MIS_TAKEOFF_ALT
            values.setdefault(fl.takeoff_alt_param, DEFAULT_TAKEOFF_ALT)
        if fl.disarm_delay_param:  # ArduCopter auto-disarm, s
            values.setdefault(fl.disarm_delay_param, AP_DISARM_DELAY_S)
        return values

    def _param_valid(self, name: str, value: float) -> bool:
        """PARAM_SET rule (the emulator's own; PX4 echoes the unchanged value of a refused
        set): every value finite; a speed/acceleration limit or an offboard timeout > 0 (a
        limit <= 0 would remove the limit); DISARM_DELAY >= 0 (0: no auto-disarm);
        MIS_TAKEOFF_ALT in (0, 10 km]."""
        ok = math.isfinite(value)
        live = self.flavour.live_params
        if name in live or name in ("COM_OF_LOSS_T", "GUID_TIMEOUT") or \
                name == self.flavour.position_gain_param:
            ok = ok and value > 0
        elif name == "DISARM_DELAY":
            ok = ok and value >= 0
        elif name == "MIS_TAKEOFF_ALT":
            ok = ok and 0 < value <= 10_000.0
        if not ok:
            self.statustexts.append(f"PARAM_SET {name} = {value!r} refused: out of range")
        return ok

    def _param_changed(self, name: str, value: float) -> None:
        if name in ("COM_OF_LOSS_T", "GUID_TIMEOUT") and value > 0:
            self.monitor.loss_timeout_s = value + TIMER_EPS
            self.monitor.max_gap = value + TIMER_EPS
        live = self.flavour.live_params
        if name in live:
            attr, scale = live[name]
            fields = dict(self.limits.__dict__)
            fields[attr] = value * scale if value > 0 else math.inf
            self.limits = Limits(**fields)

    def _mission_output(self, out) -> None:
        if self._wrong_request_pending:
            # fault wrong-sequence, uploads (MockLink's FailWriteRequest0IncorrectSequence):
            # the first item request of the upload asks for the next item instead
            for i, m in enumerate(out.send):
                if m.get_type() == "MISSION_REQUEST_INT":
                    out.send[i] = mav.MAVLink_mission_request_int_message(
                        m.target_system, m.target_component, m.seq + 1, m.mission_type)
                    self._wrong_request_pending = False
                    break
        self.outbox.extend(out.send)
        for ev in out.events:
            if (isinstance(ev, MissionStored) and self.flavour.family.home_at_seq_0
                    and ev.mission_type == mav.MAV_MISSION_TYPE_MISSION):
                # ArduPilot keeps HOME as item 0 and converts frames/altitudes on storage
                h = self.home
                stored = ardupilot_stored_mission(ev.items, (
                    frames.deg_to_e7(h.lat_deg), frames.deg_to_e7(h.lon_deg), h.alt_m))
                self.mission.plans[ev.mission_type] = stored
                ev = MissionStored(ev.mission_type, stored)
            self.mission_events.append(ev)
            if isinstance(ev, MissionStored | MissionCleared):
                self.outbox.append(self.mission.mission_current_msg())

