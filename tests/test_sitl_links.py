"""ArduCopter SITL's links: its SERIAL0 (fly) and SERIAL1 (agent) as its own TCP servers, the
default, or (`sitl start --ardupilot-link udp`) as UDP clients sending to ports we bind, so
that `--impair` and the UDP decoder serve them as they serve PX4's links. Checked on a
stand-in binary that records its arguments; the flights are tests/sitl's."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from chua_mission import sitl
from chua_mission.errors import ConfigError
from chua_mission.fleet import load_fleet
from chua_mission.mission import load_mission

ROOT = Path(__file__).resolve().parents[1]
THREE = ROOT / "missions" / "sitl" / "3L-40m.toml"


def _stand_in(tmp_path: Path) -> tuple[Path, Path]:
    fake = tmp_path / "arducopter"
    fake.write_text('#!/bin/sh\necho "$@" > args.txt\nexec sleep 60\n')
    fake.chmod(0o755)
    parm = tmp_path / "copter.parm"
    parm.write_text("FRAME_CLASS 1\n")
    return fake, parm


def _argv(inst) -> list[str]:
    args_file = Path(inst.directory) / "args.txt"
    deadline = time.monotonic() + 10.0
    while not (args_file.is_file() and args_file.read_text()) and \
            time.monotonic() < deadline:
        time.sleep(0.05)
    return args_file.read_text().split()


@pytest.mark.parametrize("link", ["tcp", "udp"])
def test_arducopter_links_are_its_tcp_servers_or_udp_clients_to_our_ports(tmp_path, link):
    fake, parm = _stand_in(tmp_path)
    run = tmp_path / "run"
    insts = sitl.start(["ardupilot"] * 2, run, arducopter=str(fake),
                       ardupilot_defaults=[str(parm)], ardupilot_link=link)
    try:
        argv = _argv(insts[1])  # instance 1: ports 5770 and 5772
        scheme = "udpin" if link == "udp" else "tcp"
        assert insts[1].connection == f"{scheme}:127.0.0.1:5770"
        assert insts[1].companion == f"{scheme}:127.0.0.1:5772"
        if link == "udp":
            i = argv.index("--serial0")
            assert argv[i:i + 4] == ["--serial0", "udpclient:127.0.0.1:5770",
                                     "--serial1", "udpclient:127.0.0.1:5772"]
        else:
            assert not [a for a in argv if a.startswith("--serial")]
        ff = tmp_path / "fleet.toml"
        agents = sitl.mission_agents(load_mission(THREE))[:2]
        ff.write_text(sitl.fleet_toml("t", agents, insts, {"px4": "px4-sih",
                                                           "ardupilot": "arducopter-sitl"},
                                      distributed=True))
        a = load_fleet(ff).by_id()["L2"]
        assert (a.connection, a.companion) == (insts[1].connection, insts[1].companion)
    finally:
        sitl.stop(run)


def test_an_unknown_arducopter_link_is_refused_before_anything_starts(tmp_path):
    with pytest.raises(ConfigError, match=r"--ardupilot-link = 'serial': must be one of "
                                          r"tcp, udp"):
        sitl.start(["ardupilot"], tmp_path / "run", arducopter="/nonexistent",
                   ardupilot_link="serial")
    assert not (tmp_path / "run").exists()


def test_the_cli_refuses_an_unknown_link_with_exit_2(tmp_path):
    r = subprocess.run([sys.executable, "-m", "chua_mission", "sitl", "start", str(THREE),
                        "--autopilot", "ardupilot", "--ardupilot-link", "serial",
                        "--fleet-out", str(tmp_path / "f.toml"), "--run-dir",
                        str(tmp_path / "run")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--ardupilot-link" in r.stderr and "serial" in r.stderr
