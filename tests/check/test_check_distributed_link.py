"""The check's link budget for the distributed deployment (one agent per vehicle on the swarm
radio) beside the centralised one: figures recomputed by hand from the missions' graphs and the
dialect's frame sizes, deployments compared, and the CLI shows the lines."""

import numpy as np
import pytest

from chua_mission.check import Status
from chua_mission.check.limits import SwarmRadio, default_wire_size, swarm_radio
from chua_mission.check.static import _link_checks
from chua_mission.cli import main
from chua_mission.flight.swarm import sockets as swarmsock
from chua_mission.mission import load_mission
from chua_mission.model import layout as graph_layout
from chua_mission.model.layout import SwarmLayout, keepers, neighbours
from chua_mission.profiles import builtin_profile_path, load_profile

HZ = 50.0
STATE, RATE, HB, TS = 86, 50, 34, 41  # signed MAVLink 2 frames: payload + 12 + 13 signature
ONCE = HB + TS  # each second, each agent: its HEARTBEAT and TIMESYNC out, the station's back


@pytest.fixture(scope="module")
def px4():
    return load_profile(builtin_profile_path("px4-multicopter"))


def _layout(path: str) -> SwarmLayout:
    m = load_mission(path)
    return SwarmLayout.from_matrices(m.leader_graph.adjacency(), m.follower_graph.adjacency(),
                                     m.gamma_array)


def _checks(path: str, prof, wire_size=default_wire_size) -> dict:
    return {r.key: r for r in _link_checks(load_mission(path), prof, HZ, wire_size)}


def test_the_dialects_signed_frame_sizes():
    assert default_wire_size("CHUA_STATE", True) == STATE
    assert default_wire_size("CHUA_RATE", True) == RATE
    assert default_wire_size("HEARTBEAT", True) == HB
    assert default_wire_size("TIMESYNC", True) == TS


def test_one_implementation_of_the_graph_routing():
    assert swarmsock.keepers is graph_layout.keepers
    assert swarmsock.neighbours is graph_layout.neighbours


def test_paper_30_by_hand(px4):
    lay = _layout("missions/paper-30.toml")
    # leader path 1-2-3; followers anchored at 1 and 5: L2 is kept by L1, L3, F2.1, F2.5
    assert sorted(keepers(lay, "L2")) == ["F2.1", "F2.5", "L1", "L3"]
    mesh = swarm_radio(lay, HZ, "mesh")
    assert mesh.busiest == "L2"
    assert mesh.tx["L2"] == HZ * STATE * 5 + ONCE  # 4 keepers + the ground station
    assert mesh.rx["L2"] == HZ * STATE * 2 + HZ * RATE + ONCE  # L1, L3; leader 1's rate
    # leader 1: 3 keepers + gcs, its rate to L2, L3 and the gcs
    assert mesh.tx["L1"] == HZ * STATE * 4 + HZ * RATE * 3 + ONCE
    # an unanchored follower of the ring: its two ring neighbours and the gcs
    assert mesh.tx["F3.3"] == HZ * STATE * 3 + ONCE
    assert mesh.rx["F3.3"] == HZ * STATE * 2 + ONCE
    datagrams = 4 + 5 + 4 + 27 * 3  # states per period, mesh
    assert mesh.channel == HZ * STATE * datagrams + HZ * RATE * 3 + 2 * 30 * ONCE
    mc = swarm_radio(lay, HZ, "multicast")
    sent = 30 * (HZ * STATE + ONCE) + HZ * RATE + HB + 30 * TS  # the station: 30 replies
    assert mc.channel == sent
    bc = swarm_radio(lay, HZ, "broadcast")  # one datagram per message to everyone, too
    assert (bc.channel, bc.tx, bc.rx) == (mc.channel, mc.tx, mc.rx)
    assert mc.rx["F1.1"] == sent - (HZ * STATE + ONCE)  # every frame but its own
    assert swarm_radio(lay, HZ, "router").channel == sent * 31  # up once, down to 30 others

    r = _checks("missions/paper-30.toml", px4)
    d, s = r["link_budget_distributed"], r["link_budget_distributed_shared"]
    assert d.value == HZ * STATE * 7 + HZ * RATE + 2 * ONCE == 32750.0
    assert d.where.agent == "L2" and d.limit == px4.link_capacity_Bps
    assert d.status is Status.PASS  # well under half of 125 kB/s
    assert s.value == mesh.channel == 416200.0 and s.status is Status.WARN
    # side by side with the centralised figures
    assert f"centralised: leader link {r['link_budget'].value:.0f} B/s" in d.detail
    assert f"centralised {r['link_budget_shared'].value:.0f} B/s" in s.detail
    assert f"multicast or broadcast {mc.channel:.0f} B/s" in s.detail


def test_small_mission_by_hand(px4):
    lay = _layout("tests/flight/small.toml")
    mesh = swarm_radio(lay, HZ, "mesh")
    # L1 is kept by L2 and its anchored follower F1.1; sends its rate to L2 and the gcs
    assert mesh.busiest == "L1"
    assert mesh.tx["L1"] == HZ * STATE * 3 + HZ * RATE * 2 + ONCE == 17975.0
    assert mesh.rx["L1"] == HZ * STATE + ONCE
    assert neighbours(lay, "F1.1") == ("F1.2", "L1")
    r = _checks("tests/flight/small.toml", px4)
    assert r["link_budget_distributed"].value == 22350.0
    # states: L1 3, L2 3, F1.1 2, F1.2 2, F2.1 2, F2.2 2 datagrams per period
    assert r["link_budget_distributed_shared"].value == \
        HZ * STATE * 14 + HZ * RATE * 2 + 12 * ONCE == 66100.0
    assert r["link_budget_distributed_shared"].status is Status.PASS


def test_frame_sizes_come_from_the_wire_size_given(px4):
    def big(msg: str, signed: bool) -> int:
        return 2 * default_wire_size(msg, signed)

    r = _checks("missions/paper-30.toml", px4, big)
    assert r["link_budget_distributed"].value == 2 * 32750.0


def test_mesh_costs_a_node_with_many_keepers_more_than_one_datagram():
    n = 8  # a star: the hub leader is measured by the 7 others
    A = np.zeros((n, n))
    A[0, 1:] = A[1:, 0] = 1.0
    lay = SwarmLayout.from_matrices(A, np.zeros((0, 0)), np.zeros(0))
    assert len(keepers(lay, "L1")) == n - 1
    mesh, router = swarm_radio(lay, HZ, "mesh"), swarm_radio(lay, HZ, "router")
    assert mesh.tx["L1"] > router.tx["L1"]
    assert mesh.tx["L1"] - router.tx["L1"] == HZ * STATE * (n - 1) + HZ * RATE * (n - 1)
    # but a spoke hears only the hub in a mesh, every frame through a router
    assert mesh.rx["L2"] < router.rx["L2"]


def test_a_full_radio_fails(px4):
    import dataclasses

    small = dataclasses.replace(px4, link_capacity_Bps=30000.0)
    r = _checks("missions/paper-30.toml", small)
    assert r["link_budget_distributed"].status is Status.FAIL
    half = dataclasses.replace(px4, link_capacity_Bps=60000.0)
    assert _checks("missions/paper-30.toml", half)["link_budget_distributed"].status \
        is Status.WARN


def test_unknown_deployment_is_refused():
    lay = _layout("tests/flight/small.toml")
    with pytest.raises(ValueError, match="'unicast'.*mesh"):
        swarm_radio(lay, HZ, "unicast")
    assert isinstance(swarm_radio(lay, HZ), SwarmRadio)


@pytest.mark.slow
def test_cli_shows_the_distributed_lines(tmp_path, capsys):
    text = open("missions/paper-30.toml").read()
    path = tmp_path / "paper-30.toml"
    path.write_text(text.replace("T = 200.0", "T = 40.0"))
    main(["check", str(path), "--vehicle", "px4-multicopter", "--trials", "1"])
    out = capsys.readouterr().out
    assert "link budget, distributed (busiest vehicle's swarm radio, mesh)" in out
    assert "link budget, distributed, if every vehicle shares one channel" in out
    row = next(line for line in out.splitlines() if "busiest vehicle's swarm radio" in line)
    assert "32750" in row and "L2" in row and "PASS" in row  # 4 significant digits
    assert ("mesh 416200 B/s, router 4185434 B/s, multicast or broadcast 135014 B/s; "
            "centralised 288330") in " ".join(out.split())  # the WARN's detail, unwrapped
