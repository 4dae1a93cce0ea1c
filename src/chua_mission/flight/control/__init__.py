"""What each agent computes every control period, shared by the ground station and the agent.

Holds the agents applying the paper's laws (:mod:`.agents`), the records an agent reads and
commands (:mod:`.records`), the swarm layout and measurement provider (:mod:`.measure`), the
generating leader's reference (:mod:`.reference`), stepping the agents one period, for the
ground station's whole swarm and for one onboard agent alike (:mod:`.stepping`), the
delay-compensated law inputs
(:mod:`.compensation`), the lead-limited tracking targets (:mod:`.tracking`) and the setpoint
messages built from the laws' commands (:mod:`.setpoints`).

May import: :mod:`chua_mission.model`, :mod:`chua_mission.check`, :mod:`chua_mission.mavlink`,
and of ``flight`` :mod:`chua_mission.flight.settings`, :mod:`chua_mission.flight.log` and the
``vehicle`` room. Never ``swarm``, ``ground`` or ``onboard``.
"""
