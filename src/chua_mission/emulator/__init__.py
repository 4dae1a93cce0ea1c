"""asyncio MAVLink-speaking double-integrator vehicles (PX4 and ArduPilot flavours).

Modules: ``config`` (VehicleConfig, FaultConfig), ``fleet_file`` (fleet files), ``dynamics``
(saturated double integrator), ``setpoints`` (what an autopilot flies from
SET_POSITION_TARGET_LOCAL_NED), ``vehicle`` (the sans-IO vehicle, with ``commands``,
``control``, ``services``, ``telemetry`` and ``flavour``), ``clock`` (real time and lockstep),
``udp_vehicle`` (one vehicle on its UDP port), ``fleet`` (N vehicles on UDP in one asyncio
process; its hot-path codec is ``chua_mission.mavlink.fastcodec``).

Public API::

    from chua_mission.emulator.config import VehicleConfig, FaultConfig, parse_fault
    from chua_mission.emulator.fleet_file import load_fleet, numbered_configs
    from chua_mission.emulator.fleet import Fleet

    async with Fleet(configs, clock="realtime" | "lockstep") as fleet:
        fleet.connection_strings          # ["udpout:127.0.0.1:PORT", ...] in config order
        ev = fleet.vehicle(system_id)     # or fleet[i]: EmulatedVehicle
        ev.port, ev.connection_string, ev.mavsdk_url, ev.stats (LinkStats)
        ev.advance(periods)               # step in process (lockstep tests)
        core = ev.vehicle                 # Vehicle: position_ned, velocity_ned, mode, armed,
                                          # custom_mode, t, tick, setpoint, counters,
                                          # mission.items(), params.values, offboard_ready()
"""
