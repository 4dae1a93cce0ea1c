"""The ground station (``chua-mission fly``): the mission runner and its phases.

Holds the runner (:mod:`.runner`), the state a flight shares between its phases (:mod:`.state`),
the phases themselves (:mod:`.phases`), the in-flight safety watch (:mod:`.safety`), the
transit's book-keeping (:mod:`.bookkeeping`), the centralised flight's rate network
(:mod:`.rate_network`) and the step test on a live vehicle (:mod:`.identify`).

May import: every lower room of ``flight`` (``vehicle``, ``control``, ``swarm``, and
:mod:`chua_mission.flight.settings`, :mod:`chua_mission.flight.log`). Never ``onboard``: what the
ground station and the agent both use lives in a lower room.
"""
