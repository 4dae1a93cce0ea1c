"""One vehicle's connection (flight/vehicle/connection.py) and its endpoints
(flight/vehicle/endpoints.py), without sockets: what the ground station and the onboard agent
both send to one vehicle."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import pytest

from chua_mission.flight.vehicle.connection import Connection, impairment, unused_streams
from chua_mission.flight.vehicle.endpoints import same_endpoint
from chua_mission.mavlink import offboard
from chua_mission.mavlink.dialect import mavlink
from chua_mission.mavlink.flavour import ARDUPILOT, PX4
from chua_mission.mavlink.mission_item import MissionItem


class _Link:
    """What a Connection reads of its link: the system id, the measured loss, sends and
    machines run (each answered at once)."""

    system_id = 7

    def __init__(self) -> None:
        self.sent: list = []
        self.machines: list = []

    def measured_loss(self) -> float:
        return 0.0

    def send(self, msg) -> None:
        self.sent.append(msg)

    async def run_machine(self, machine):
        self.machines.append(machine)


def _connection(flavour=None) -> Connection:
    spec = SimpleNamespace(system_id=7, profile=None)
    conn = Connection("L1", spec, _Link(), settings=None, world=None, say=print,
                      event=lambda *a, **k: None)
    conn.flavour = flavour
    return conn


def test_unused_streams_are_those_at_2_hz_or_more_it_does_not_read():
    counts = {30: 50, 31: 50, 32: 50, 24: 5, 74: 1, 0: 1}  # ATTITUDE, ATT_Q, LOCAL, GPS, VFR
    assert unused_streams(counts, 1.0) == [24, 30, 31]
    assert unused_streams(counts, 10.0) == [30, 31]  # 5 in 10 s is 0.5 Hz


@pytest.mark.parametrize(("flavour", "custom_mode"), [(PX4, offboard.PX4_HOLD),
                                                      (ARDUPILOT, offboard.AP_BRAKE)])
async def test_set_mode_hold_is_the_flavours_hold_with_retries(flavour, custom_mode):
    conn = _connection(flavour)
    await conn.set_mode("hold")
    (machine,) = conn.link.machines
    assert machine.command == mavlink.MAV_CMD_DO_SET_MODE
    assert machine.target_system == 7
    assert machine.params[:3] == flavour.set_mode_encoding(custom_mode)
    assert not conn.link.sent  # through the command machine, not a bare message


def test_send_mode_is_one_bare_command_long_with_the_same_params():
    conn = _connection(ARDUPILOT)
    conn.send_mode("land")
    (msg,) = conn.link.sent
    assert msg.get_type() == "COMMAND_LONG" and msg.command == mavlink.MAV_CMD_DO_SET_MODE
    assert (msg.target_system, msg.target_component) == (7, 1)
    assert (msg.param1, msg.param2, msg.param3) == ARDUPILOT.set_mode_params("land")
    assert not conn.link.machines


def test_who_names_the_agent_and_its_system():
    assert _connection().who() == "L1 (system 7)"


def test_impairment_is_none_on_clean_links_and_counts_each_link_it_impairs():
    assert impairment(None, None, {}) is None
    spec = SimpleNamespace(as_dict=lambda: {"loss": 0.1})
    net = SimpleNamespace(impair_counts=lambda: {"dropped": 3})
    links = {"L1": SimpleNamespace(link=SimpleNamespace(impair_counts=lambda: {"dropped": 1})),
             "L2": SimpleNamespace(link=None)}
    got = impairment(spec, net, links, report=lambda: "elsewhere")
    assert got == {"spec": {"loss": 0.1}, "swarm_network": {"dropped": 3},
                   "vehicle_links": {"L1": {"dropped": 1}}}
    # not impaired here: what another part of the process reports
    assert impairment(spec, None, None, report=lambda: "elsewhere")["vehicle_links"] \
        == "elsewhere"


def test_an_endpoint_read_back_is_the_same_up_to_frame_aliases_and_1_cm():
    sent = MissionItem.waypoint(0, 47.3977, 8.5456, 10.0)  # MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    as_ardupilot = replace(sent, seq=1, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                           z=10.004)
    assert same_endpoint(sent, as_ardupilot)
    assert not same_endpoint(sent, replace(as_ardupilot, z=10.02))
    assert not same_endpoint(sent, replace(as_ardupilot, frame=mavlink.MAV_FRAME_GLOBAL))
    assert not same_endpoint(sent, replace(as_ardupilot, x=sent.x + 1))


class _LossyLink(_Link):
    """A link losing ``loss`` of its datagrams whose one HOME_POSITION was lost: the vehicle
    sends it again when asked (REQUEST_MESSAGE); a wait times out at once."""

    def __init__(self, loss: float) -> None:
        super().__init__()
        self.loss = loss
        self.telemetry = SimpleNamespace(home=None, pairs=[((47.0, 8.0, 500.0), (0, 0, 0))])

    def measured_loss(self) -> float:
        return self.loss

    async def run_machine(self, machine):
        self.machines.append(machine)
        if machine.command == mavlink.MAV_CMD_REQUEST_MESSAGE and \
                machine.params[0] == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            self.telemetry.home = object()

    async def wait_for(self, pred, timeout, what):
        from chua_mission.errors import ProtocolError

        if not pred(self.telemetry):
            raise ProtocolError(f"{what} not seen within {timeout} s")


@pytest.mark.parametrize("loss", [0.0, 0.1])
async def test_a_lost_home_position_is_asked_for_again_on_a_lossy_link_only(loss):
    # 10 ArduCopter SITL over a 10 % burst-loss radio: one vehicle's HOME_POSITION (sent once,
    # on request) was lost and the flight refused ("neither HOME_POSITION nor ...")
    conn = _connection()
    conn.link = _LossyLink(loss)
    await conn.frame_samples()
    asked = [m for m in conn.link.machines if m.command == mavlink.MAV_CMD_REQUEST_MESSAGE]
    if loss == 0.0:  # a clean link: the protocol's own request was the one
        assert not asked and conn.link.telemetry.home is None
    else:
        assert [m.params[0] for m in asked] == [mavlink.MAVLINK_MSG_ID_HOME_POSITION]
        assert conn.link.telemetry.home is not None
