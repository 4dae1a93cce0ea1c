<?xml version="1.0"?>
<!--
  chua-mission MAVLink dialect: common.xml plus the swarm network's messages (docs/architecture.md,
  'The rate is a MAVLink message on the wire'):
  the rate broadcast (CHUA_RATE) and, for distributed flights, each agent's state
  (CHUA_STATE) and the ground station's orders (CHUA_CONTROL).

  Message id choice (CHUA_RATE = 77000, then 77001, 77002): MAVLink 2 ids are 24-bit (0 .. 16777215). The ranges
  allocated in the official repository's all.xml are, at the time of writing: common/minimal/
  standard 0-299 and 300-10000 (PX4 and every GCS speak these), ASLUAV 8000-8999, uAvionix
  10001-10999, ardupilotmega 150-230 and 11000-11999, icarous 42000-42999, cubepilot 50000-50099,
  AVSSUAS 52000-52099, storm32 60000-60049. The highest id in any dialect shipped with pymavlink is
  60047. 77000 is above all of them, well below the 24-bit limit, and far from every range, so
  it cannot collide with a message that PX4, ArduPilot, MAVSDK or QGroundControl know; routers
  that do not know it forward it untouched (MAVLink 2 routing does not need the CRC_EXTRA of a
  message it does not decode). A test asserts the id is not used by pymavlink's all.xml.
-->
<mavlink>
  <include>common.xml</include>
  <version>1</version>
  <dialect>77</dialect>
  <enums>
    <enum name="CHUA_RATE_FLAGS" bitmask="true">
      <description>State bits broadcast with the rate by the generating leader.</description>
      <entry value="1" name="CHUA_RATE_FLAGS_ARRIVED">
        <description>The schedule has reached its goal time T_g: sdot is zero from now on and the leaders settle on their stations at the goal.</description>
      </entry>
      <entry value="2" name="CHUA_RATE_FLAGS_HOLD">
        <description>The generating leader asks every leader to hold (abort or failsafe): apply no feedforward.</description>
      </entry>
      <entry value="4" name="CHUA_RATE_FLAGS_BRAKING">
        <description>The schedule is in its braking phase before T_g (sdot decreasing to zero).</description>
      </entry>
    </enum>
    <enum name="CHUA_STATE_FLAGS" bitmask="true">
      <description>State bits an agent broadcasts with its state.</description>
      <entry value="1" name="CHUA_STATE_FLAGS_HOLD">
        <description>The agent has stopped flying the law and holds (failure policy, a HOLD order or its own failsafe); its neighbours hold too under the hold-all policy.</description>
      </entry>
      <entry value="2" name="CHUA_STATE_FLAGS_RATE_STALE">
        <description>A leader whose newest rate is older than its timeout: it applied no feedforward in the previous period.</description>
      </entry>
      <entry value="4" name="CHUA_STATE_FLAGS_NEIGHBOUR_LOST">
        <description>A neighbour's state went stale and was dropped from this agent's law (failure policy continue).</description>
      </entry>
    </enum>
    <enum name="CHUA_CONTROL_COMMAND">
      <description>Orders of the ground station to the agents of a distributed flight.</description>
      <entry value="1" name="CHUA_CONTROL_START">
        <description>Start the transit of flight flight_id at the given time (every agent takes over its vehicle's setpoints).</description>
      </entry>
      <entry value="2" name="CHUA_CONTROL_HOLD">
        <description>Abort: stop the law and put the vehicle in its autopilot's hold mode.</description>
      </entry>
      <entry value="3" name="CHUA_CONTROL_STOP">
        <description>The transit is over (the swarm settled at the goal): stop sending setpoints; the ground station holds the vehicles.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="77000" name="CHUA_RATE">
      <description>Progress rate sdot of the chaotically paced schedule (paper eq:schedule), broadcast by leader 1 every control period to every leader of the swarm (paper Table info). Leaders apply it as the feedforward u*sdot of eq:leader. Sent signed (MAVLink 2 signing); receivers reject unsigned, forged and replayed copies, and copies from another flight (flight_id).</description>
      <field type="uint64_t" name="time_usec" units="us">Mission time of the sample at the sender (time since mission start, simulated time in lockstep).</field>
      <field type="uint32_t" name="seq">Sequence number of the rate sample, incremented by one every control period; receivers use it to detect loss and reordering.</field>
      <field type="float" name="sdot" units="m/s">Progress rate sdot of the schedule (eq:schedule); zero before start and after T_g.</field>
      <field type="uint8_t" name="flags" enum="CHUA_RATE_FLAGS" display="bitmask">State bits (CHUA_RATE_FLAGS).</field>
      <extensions/>
      <field type="uint64_t" name="flight_id">Random identifier of the flight (drawn anew by the runner for every flight, never 0 in a flight). Receivers accept only their own flight's id, so a validly signed rate captured in an earlier flight is rejected in the next one whatever the key, and cannot move their sequence state. 0: a sender that does not bind its rate to a flight.</field>
    </message>
    <message id="77001" name="CHUA_STATE">
      <description>One agent's state in the mission plane, broadcast by the agent (companion computer) every control period on the swarm network of a distributed flight, before it computes its law. Neighbours use it for their relative measurements (paper Table info); the ground station for its log and watch. Sent signed and bound to the flight like CHUA_RATE.</description>
      <field type="uint64_t" name="time_usec" units="us">Time of validity of the state: mission time since the transit started (shared time base: the vehicles' simulated time in lockstep, the agents' synchronised system clocks in real time).</field>
      <field type="uint64_t" name="flight_id">Random identifier of the flight (as in CHUA_RATE).</field>
      <field type="double" name="x" units="m">Position east of the mission origin (mission plane).</field>
      <field type="double" name="y" units="m">Position north of the mission origin (mission plane).</field>
      <field type="float" name="z" units="m">Height above the mission origin.</field>
      <field type="float" name="vx" units="m/s">Velocity east.</field>
      <field type="float" name="vy" units="m/s">Velocity north.</field>
      <field type="float" name="cmd_x" units="m/s">East component of the command the agent applied in the previous period (leaders: velocity m/s, followers: acceleration m/s^2); NaN before the first.</field>
      <field type="float" name="cmd_y" units="m/s">North component of that command.</field>
      <field type="float" name="sdot" units="m/s">Leaders: the rate applied as feedforward in the previous period; NaN for followers.</field>
      <field type="uint32_t" name="seq">Sequence number, one per control period.</field>
      <field type="uint8_t" name="flags" enum="CHUA_STATE_FLAGS" display="bitmask">State bits (CHUA_STATE_FLAGS).</field>
    </message>
    <message id="77002" name="CHUA_CONTROL">
      <description>An order of the ground station to the agents of a distributed flight (start, hold, stop), signed with the mission key.</description>
      <field type="uint64_t" name="flight_id">The flight the order is for (START: the flight the agents bind to).</field>
      <field type="uint64_t" name="start_usec" units="us">START in real time: the transit's start on the shared clock (Unix time, us); 0 in lockstep.</field>
      <field type="double" name="u_x">START: east component of the route's unit direction u, from the endpoints read back from the generating leader's autopilot (every leader stores u, paper Table info).</field>
      <field type="double" name="u_y">START: north component of u.</field>
      <field type="uint32_t" name="t0_ms" units="ms">START in lockstep: the vehicles' time_boot_ms at the transit's start.</field>
      <field type="uint32_t" name="seq">Sequence number of the order.</field>
      <field type="uint8_t" name="command" enum="CHUA_CONTROL_COMMAND">The order (CHUA_CONTROL_COMMAND).</field>
    </message>
  </messages>
</mavlink>
