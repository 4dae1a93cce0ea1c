"""Flying the paper's swarm on MAVLink vehicles, in rooms:

- :mod:`.vehicle`: the link to one autopilot (telemetry, commands, plausibility, the clock);
- :mod:`.control`: what each agent computes every period (laws, records, setpoints);
- :mod:`.swarm`: the swarm network (wire, sockets, hub, time sync, neighbours, rate link);
- :mod:`.ground`: the ground station (runner, phases, safety watch, book-keeping);
- :mod:`.onboard`: the onboard agent of a distributed flight.

Beside them, shared by every room: :mod:`.settings` (the mission plane, flight settings, each
vehicle's frame), :mod:`.log` (the flight log directory), :mod:`.phase` (the flight's phases)
and :mod:`.collector` (the garbage collector around a control loop). Rooms import downward only:
``vehicle`` < ``control`` < ``swarm`` < ``ground`` | ``onboard``.
"""
