"""The swarm network: what agents and the ground station say to each other, and how.

Holds the signed, flight-bound messages (:mod:`.wire`), the UDP sockets of a distributed flight
(:mod:`.sockets`), a minimal hub (:mod:`.hub`), the time sync against the ground station
(:mod:`.timesync`), what one agent keeps of its neighbours (:mod:`.neighbours`) and the rate on
the wire from the generating leader (:mod:`.ratelink`).

May import: :mod:`chua_mission.mavlink`, :mod:`chua_mission.model`, and of ``flight``
:mod:`chua_mission.flight.settings`, :mod:`chua_mission.flight.log`, the ``vehicle`` and
``control`` rooms. Never ``ground`` or ``onboard``.
"""
