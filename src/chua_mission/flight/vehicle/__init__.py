"""The vehicle link: one autopilot over MAVLink, as anyone who flies it sees it.

Holds the link and its telemetry (:mod:`.link`), the commands, modes and type masks sent to an
autopilot (:mod:`.commands`), one vehicle's connection, which the ground station and the
onboard agent both hold (:mod:`.connection`: the connect checks, commands with retries, its
modes), the transit's endpoints on an autopilot (:mod:`.endpoints`: upload, read back), the
telemetry plausibility rule (:mod:`.plausibility`) and the clock a flight runs on, the wall
clock or the vehicles' own (:mod:`.clock`).

May import: :mod:`chua_mission.mavlink`, :mod:`chua_mission.model`, and of ``flight`` only
:mod:`chua_mission.flight.settings`. Never the other rooms (``control``, ``swarm``, ``ground``,
``onboard``).
"""
