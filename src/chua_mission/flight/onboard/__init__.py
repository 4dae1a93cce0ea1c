"""The onboard agent (``chua-mission agent``): one agent of a distributed flight, beside its own
autopilot.

Holds the agent (:mod:`.agent`), what its flight holds beside the agent (:mod:`.own`: its
vehicle's connection, the phase, the mission time), its swarm side (:mod:`.network`) and its
transit, period by period (:mod:`.transit`).

May import: every lower room of ``flight`` (``vehicle``, ``control``, ``swarm``, and
:mod:`chua_mission.flight.settings`, :mod:`chua_mission.flight.log`). Never ``ground``: what the
ground station and the agent both use lives in a lower room.
"""
