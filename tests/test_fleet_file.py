"""One fleet file for `emulate --fleet` and `fly --fleet`, and the port offset that moves it."""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from chua_mission.cli import main
from chua_mission.emulator.fleet_file import load_fleet as load_emulated
from chua_mission.emulator.fleet_file import read_fleet_file
from chua_mission.errors import ConfigError
from chua_mission.fleet import load_fleet, shift_port

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "tests" / "flight" / "small.toml"
CLI = [sys.executable, "-m", "chua_mission"]

# small.toml's six agents; three the client sends to (udpout), three that send to the client
AGENTS = [("generating-leader", 1, None, "udpout"), ("leader", 2, None, "udpin"),
          ("follower", 1, 1, "udpout"), ("follower", 1, 2, "udpin"),
          ("follower", 2, 1, "udpout"), ("follower", 2, 2, "udpin")]
BASE = 20000  # ports BASE..BASE+5 in the file; tests move them with an offset


def six(path: Path, extra: str = "", agent_extra: dict[int, str] | None = None) -> Path:
    lines = ["[fleet]", 'name = "six"', 'profile = "emulated-ideal"', extra, ""]
    for k, (role, cluster, f, kind) in enumerate(AGENTS):
        lines += ["[[agent]]", f'role = "{role}"', f"cluster = {cluster}"]
        if f is not None:
            lines.append(f"follower = {f}")
        host = "0.0.0.0" if kind == "udpin" else "127.0.0.1"
        lines += [f"system_id = {k + 1}", f'connection = "{kind}:{host}:{BASE + k}"']
        lines += [(agent_extra or {}).get(k, ""), ""]
    path.write_text("\n".join(lines))
    return path


def test_emulator_binds_where_the_fly_connection_says(tmp_path):
    f = six(tmp_path / "fleet.toml", "[emulator]\nposition_noise_m = 0.01\n",
            {1: "[agent.emulator]\ninitial_position_ned = [1.0, 2.0, 0.0]\nfaults = "
                '["loss=5"]\nposition_noise_m = 0.0'})
    ff = read_fleet_file(f)
    assert ff.bound and ff.warning is None
    assert ff.labels == ("L1", "L2", "F1.1", "F1.2", "F2.1", "F2.2")
    c = ff.configs
    assert [x.system_id for x in c] == [1, 2, 3, 4, 5, 6]
    assert (c[0].host, c[0].port, c[0].push_to) == ("127.0.0.1", BASE, ())  # udpout: listen
    assert (c[1].port, c[1].push_to) == (0, (("127.0.0.1", BASE + 1),))  # udpin: push to it
    assert c[1].initial_position_ned == (1.0, 2.0, 0.0) and c[1].faults.link_loss == 0.05
    assert c[1].position_noise_m == 0.0 and c[2].position_noise_m == 0.01
    assert all(x.resolved_profile.name == "emulated-ideal" for x in c)


def test_port_offset_moves_every_port_from_the_file_or_the_option(tmp_path):
    f = six(tmp_path / "fleet.toml", "port_offset = 100")
    fly = load_fleet(f)
    assert [a.connection.rsplit(":", 1)[1] for a in fly.agents] == [
        str(BASE + 100 + k) for k in range(6)]
    assert load_fleet(f, 7).agents[0].connection == f"udpout:127.0.0.1:{BASE + 7}"
    emu = read_fleet_file(f, 7).configs
    assert emu[0].port == BASE + 7 and emu[1].push_to == (("127.0.0.1", BASE + 8),)
    with pytest.raises(ConfigError, match=r"--port-offset = 45533: agent\[3\].connection: "
                       r"port 20003 \+ offset 45533 = 65536 is outside 1..65535"):
        load_fleet(f, 45533)
    assert shift_port("serial:/dev/ttyACM0:57600", 10) == "serial:/dev/ttyACM0:57600"
    assert shift_port("udpin:0.0.0.0:0", 10) == "udpin:0.0.0.0:0"  # OS-chosen stays so
    assert shift_port("tcp:127.0.0.1:5760", 10) == "tcp:127.0.0.1:5770"


def test_emulator_keys_are_validated_and_tcp_is_refused(tmp_path):
    f = six(tmp_path / "a.toml", agent_extra={2: "[agent.emulator]\nstart_mod = 'hold'"})
    with pytest.raises(ConfigError, match=r"agent\[2\]\.emulator\.start_mod = 'hold': is not "
                       "a known field"):
        read_fleet_file(f)
    f = six(tmp_path / "b.toml", agent_extra={0: "[agent.emulator]\nport = 1"})
    with pytest.raises(ConfigError, match=r"agent\[0\]\.emulator\.port"):
        read_fleet_file(f)
    tcp = (ROOT / "missions" / "fleets" / "paper-30-ardupilot-sitl.toml")
    with pytest.raises(ConfigError, match=r"agent\[0\]\.connection = 'tcp:127.0.0.1:5760': "
                       "the emulator serves UDP only"):
        read_fleet_file(tcp)
    load_fleet(six(tmp_path / "c.toml", "[emulator]\nseed = 3\n"))  # fly ignores [emulator]


def test_old_vehicle_format_still_reads_with_a_deprecation_warning(tmp_path, capsys):
    f = tmp_path / "old.toml"
    f.write_text("[defaults]\nprofile = 'px4-multicopter'\n[[vehicle]]\n[[vehicle]]\n")
    with pytest.warns(FutureWarning, match=r"\[\[vehicle\]\] fleet format is deprecated"):
        assert [c.system_id for c in load_emulated(f)] == [1, 2]
    ff = read_fleet_file(f)
    assert not ff.bound and "deprecated" in ff.warning
    with pytest.raises(ConfigError, match="--port-offset = 3: needs a fleet file in the "):
        read_fleet_file(f, 3)


def test_shipped_fleets_are_read_by_both_commands():
    for name in ("paper-30-emulated", "paper-30-px4-sitl"):
        path = ROOT / "missions" / "fleets" / f"{name}.toml"
        assert len(read_fleet_file(path).configs) == len(load_fleet(path).agents) == 30
    mixed = ROOT / "vehicles" / "fleets" / "emulated-mixed.toml"
    c = read_fleet_file(mixed).configs
    assert [x.resolved_flavour for x in c] == ["px4", "px4", "ardupilot"]
    assert c[1].faults.command == "fail-once" and c[1].start_mode == "hold"
    assert [a.agent_id for a in load_fleet(mixed).agents] == ["L1", "L2", "L3"]


def test_emulate_cli_rejects_base_port_and_offset_mixups(tmp_path, capsys):
    f = six(tmp_path / "fleet.toml")
    assert main(["emulate", "--fleet", str(f), "--base-port", "15000"]) == 2
    assert "--base-port = 15000: the fleet file's connections set the ports" in \
        capsys.readouterr().err
    assert main(["emulate", "--count", "2", "--port-offset", "3"]) == 2
    assert "--port-offset = 3: needs --fleet" in capsys.readouterr().err


def free_block(n: int) -> int:
    """An offset that puts ports BASE..BASE+n-1 on free UDP ports of 127.0.0.1."""
    for _ in range(50):
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        probe.bind(("127.0.0.1", 0))
        start = probe.getsockname()[1]
        probe.close()
        if start + n > 65535:
            continue
        socks = []
        try:
            for p in range(start, start + n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("0.0.0.0", p))  # free on every address
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
        return start - BASE
    raise AssertionError("no free block of UDP ports")


@pytest.mark.slow
def test_fly_flies_the_fleet_emulate_starts_from_the_same_file_with_an_offset(tmp_path):
    fleet = six(tmp_path / "fleet.toml")
    offset = str(free_block(6))
    emu = subprocess.Popen(CLI + ["emulate", "--fleet", str(fleet), "--port-offset", offset,
                                  "--lockstep"], stdout=subprocess.PIPE, text=True)
    try:
        lines = []
        for line in emu.stdout:
            lines.append(line)
            if line.startswith("emulating"):
                break
        assert len(lines) == 7, lines
        pushes = [int(m.group(1)) for m in (re.search(r"push 127.0.0.1:(\d+)", x)
                                            for x in lines) if m]
        assert pushes == [BASE + int(offset) + k for k in (1, 3, 5)]
        out = subprocess.run(CLI + ["fly", str(SMALL), "--fleet", str(fleet), "--port-offset",
                                    offset, "--lockstep", "--bearing", "30", "--log-dir",
                                    str(tmp_path / "log")],
                             capture_output=True, text=True, timeout=180)
    finally:
        emu.terminate()
        emu.wait(10)
    assert out.returncode == 0, out.stdout + out.stderr
    line = next(x for x in out.stdout.splitlines() if x.startswith("T_A = "))
    assert re.fullmatch(r"T_A = [\d.]+ s, T_g = [\d.]+ s, follower peak = [\d.e+-]+ m, all "
                        r"inside at ([\d.]+ s|-); log: .*", line), line
    assert not re.search(r"\d\.\d{7,}", line), line  # 4 significant digits, not 16
    s = json.loads((tmp_path / "log" / "summary.json").read_text())
    assert s["complete"] and s["metrics"]["T_g"] is not None and not s["failed_vehicles"]


def test_the_distributed_example_fleet_is_a_mesh_of_companions():
    """missions/fleets/distributed-example.toml (docs/agents.md): three leaders, each with
    its companion's link to the autopilot and its swarm address; a mesh with the ground
    station at 10.0.0.10; --port-offset moves the swarm ports with the links."""
    from chua_mission.flight.control.measure import SwarmLayout
    from chua_mission.flight.swarm.sockets import keepers, neighbours
    from chua_mission.mission import load_mission

    path = ROOT / "missions" / "fleets" / "distributed-example.toml"
    mission = load_mission(ROOT / "missions" / "sitl" / "3L-40m.toml")
    fleet = load_fleet(path)
    fleet.check_matches(mission.n_clusters, mission.n_followers)
    sw = fleet.swarm
    assert sw is not None and sw.gcs == ("10.0.0.10", 14600)
    assert sw.router is None and sw.multicast is None and sw.interface == "0.0.0.0"
    by = fleet.by_id()
    assert list(by) == ["L1", "L2", "L3"] and by["L1"].role == "generating-leader"
    for k, aid in enumerate(("L1", "L2", "L3")):
        a = by[aid]
        assert a.swarm == (f"10.0.0.{11 + k}", 14600)
        assert a.connection == f"udpout:10.0.0.{11 + k}:14550"  # the ground station's link
        assert a.companion == a.agent_connection == "udpout:127.0.0.1:14540"  # the agent's
    moved = load_fleet(path, port_offset=100)
    assert moved.swarm.gcs == ("10.0.0.10", 14700)
    assert moved.by_id()["L2"].swarm == ("10.0.0.12", 14700)
    assert moved.by_id()["L2"].companion == "udpout:127.0.0.1:14640"
    # the sockets' plan from the file (not opened): a mesh binds each participant's own
    # address and sends a state to the swarm addresses of the agents whose row keeps it
    from chua_mission.flight.swarm.sockets import GCS, SwarmSocket

    lay = SwarmLayout.from_matrices(mission.leader_graph.adjacency(),
                                    mission.follower_graph.adjacency(), mission.gamma_array)
    assert SwarmSocket(fleet, GCS, lambda d: None).bind == ("10.0.0.10", 14600)
    for aid in ("L1", "L2", "L3"):
        nb = set(neighbours(lay, aid))
        assert nb and nb <= {"L1", "L2", "L3"} - {aid}
        sock = SwarmSocket(fleet, aid, lambda d: None)
        assert sock.bind == by[aid].swarm
        to = list(keepers(lay, aid)) + [GCS]
        assert sock.targets(to) == [by[j].swarm for j in to[:-1]] + [sw.gcs]
        assert not sock.unreachable


def test_swarm_broadcast_is_read_moved_and_written_back(tmp_path):
    from chua_mission.fleet import fleet_toml

    f = six(tmp_path / "fleet.toml", '[swarm]\nbroadcast = "127.255.255.255:14650"\n')
    sw = load_fleet(f, 3).swarm
    assert sw.broadcast == ("127.255.255.255", 14653) == sw.group and sw.multicast is None
    again = tmp_path / "again.toml"
    again.write_text(fleet_toml(load_fleet(f), ""))
    assert load_fleet(again).swarm == load_fleet(f).swarm


@pytest.mark.parametrize("table,match", [
    ('broadcast = "239.1.1.1:14650"', r"swarm\.broadcast = '239\.1\.1\.1:14650': must be an "
                                      r"IPv4 broadcast address"),
    ('broadcast = "0.0.0.0:14650"', r"swarm\.broadcast = '0\.0\.0\.0:14650'"),
    ('broadcast = "10.0.0.255:0"', r"swarm\.broadcast = '10\.0\.0\.255:0': .*fixed port"),
    ('broadcast = "[::1]:14650"', r"swarm\.broadcast = '\[::1\]:14650'"),
    ('multicast = "239.1.1.1:1"\nbroadcast = "10.0.0.255:14650"',
     r"swarm\.broadcast = '10\.0\.0\.255:14650': give one of router, multicast and "
     r"broadcast, not multicast and broadcast"),
    ('router = "127.0.0.1:1"\nmulticast = "239.1.1.1:1"',
     r"swarm\.multicast = '239\.1\.1\.1:1': give one of .* not router and multicast"),
])
def test_a_bad_swarm_group_is_refused_naming_the_field_value_and_rule(tmp_path, table, match):
    f = six(tmp_path / "fleet.toml", f"[swarm]\n{table}\n")
    with pytest.raises(ConfigError, match=match):
        load_fleet(f)


def _sitl_fleet(tmp_path, distributed: bool):
    from chua_mission import sitl

    insts = [sitl.Instance("px4", i, i + 1, 0, sitl.home_of(i), "") for i in range(2)] + \
        [sitl.Instance("ardupilot", 0, 3, 0, sitl.home_of(2), "")]
    agents = [("generating-leader", 1, None), ("leader", 2, None), ("leader", 3, None)]
    p = tmp_path / f"sitl-{distributed}.toml"
    p.write_text(sitl.fleet_toml("t", agents, insts, {"px4": "px4-sih",
                                                      "ardupilot": "arducopter-sitl"},
                                 distributed=distributed))
    return load_fleet(p).by_id()


def test_sitl_fleets_give_px4s_onboard_instance_to_fly_or_in_distributed_flights_to_the_agent(
        tmp_path):
    """PX4 SIH: agents on the GCS-link instance (18570+I) flew 10-25 % wider than fly on the
    onboard-mode instance (14540+I); swapped, as well as fly (docs/agents.md)."""
    central = _sitl_fleet(tmp_path, False)
    assert central["L2"].connection == "udpin:127.0.0.1:14541"  # fly: onboard-mode instance
    assert central["L2"].companion == "udpout:127.0.0.1:18571"
    assert central["L2"].companion_port == 15601 and central["L2"].connection_port is None
    dist = _sitl_fleet(tmp_path, True)
    assert dist["L2"].companion == "udpin:127.0.0.1:14541"  # the agent: onboard-mode
    assert dist["L2"].connection == "udpout:127.0.0.1:18571"  # the ground station: GCS link
    assert dist["L2"].connection_port == 15701 and dist["L2"].companion_port is None
    # ArduCopter's two serial ports are alike: the same either way
    assert dist["L3"].connection == central["L3"].connection == "tcp:127.0.0.1:5760"
    assert dist["L3"].companion == central["L3"].companion == "tcp:127.0.0.1:5762"


def test_connection_port_is_for_udpout_read_moved_and_written_back(tmp_path):
    from chua_mission.fleet import fleet_toml

    f = tmp_path / "f.toml"
    f.write_text('[[agent]]\nrole = "generating-leader"\ncluster = 1\nsystem_id = 1\n'
                 'connection = "udpout:127.0.0.1:18570"\nconnection_port = 15700\n'
                 'profile = "px4-sih"\n')
    assert load_fleet(f, 5).agents[0].connection_port == 15705
    again = tmp_path / "again.toml"
    again.write_text(fleet_toml(load_fleet(f), ""))
    assert load_fleet(again).agents[0].connection_port == 15700
    f.write_text(f.read_text().replace("udpout:127.0.0.1:18570", "udpin:127.0.0.1:14540"))
    with pytest.raises(ConfigError, match=r"connection_port = 15700: only for a udpout "
                                          r"connection \(the local port fly sends from\)"):
        load_fleet(f)


def test_a_fleet_file_can_impair_its_links(tmp_path):
    from chua_mission.fleet import fleet_toml

    fleet = load_fleet(six(tmp_path / "f.toml", 'impair = "loss=10%,burst=4,delay=40ms"'))
    assert str(fleet.impair) == "loss=10%,burst=4,delay=40ms"
    (tmp_path / "back.toml").write_text(fleet_toml(fleet))
    assert load_fleet(tmp_path / "back.toml").impair == fleet.impair
    assert load_fleet(six(tmp_path / "g.toml")).impair is None
    with pytest.raises(ConfigError, match=r"fleet\.impair burst.*needs loss"):
        load_fleet(six(tmp_path / "h.toml", 'impair = "burst=4"'))
