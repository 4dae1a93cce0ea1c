"""The phases of a flight, in the order :class:`~..runner.Runner` runs them.

Each module is one phase and takes the :class:`~chua_mission.flight.ground.state.Flight` it works on
explicitly: :mod:`.connect`, :mod:`.upload`, :mod:`.precheck`, :mod:`.takeoff`,
:mod:`.offboard`, :mod:`.acquire`, :mod:`.transit`, :mod:`.finish`.
"""
