"""The CLI's loose ends: usage of the subcommand, PERCENT, system ids in help and
output, the demo's --force and its fleet.toml, formatted summaries."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from chua_mission.cli import build_parser, main
from chua_mission.fleet import load_fleet

ROOT = Path(__file__).resolve().parents[1]
SMALL = str(ROOT / "tests" / "flight" / "small.toml")
CLI = [sys.executable, "-m", "chua_mission"]


@pytest.mark.parametrize("command, rest", [
    ("fly", [SMALL, "--fleet", "f.toml"]), ("emulate", []), ("simulate", [SMALL]),
    ("check", [SMALL, "--vehicle", "px4-multicopter"]), ("demo", [])])
def test_an_unknown_flag_shows_the_subcommands_usage(capsys, command, rest):
    with pytest.raises(SystemExit) as exc:
        main([command, *rest, "--bogus"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"usage: chua-mission {command} ")
    assert f"chua-mission {command}: error: unrecognized arguments: --bogus" in err


def test_loss_is_a_percentage_in_help_and_error(capsys):
    helptext = build_parser().commands["emulate"].format_help()
    assert "loss=PERCENT" in helptext
    assert main(["emulate", "--fault", "loss=150"]) == 2
    assert "--fault = 'loss=150': loss is a percentage in [0, 100]" in capsys.readouterr().err


@pytest.mark.slow
def test_emulate_help_and_lines_agree_on_system_ids(tmp_path):
    helptext = " ".join(build_parser().commands["emulate"].format_help().split())
    assert "vehicle k = 1..N has system id k" in helptext
    fleet = tmp_path / "fleet.toml"
    fleet.write_text('[[agent]]\nrole = "generating-leader"\ncluster = 1\nsystem_id = 7\n'
                     'connection = "udpin:127.0.0.1:9"\nprofile = "emulated-ideal"\n')
    for args, want in ((["--count", "2", "--base-port", "0"], [(1, 1), (2, 2)]),
                       (["--fleet", str(fleet)], [(1, 7)])):
        proc = subprocess.Popen(CLI + ["emulate", *args], stdout=subprocess.PIPE, text=True)
        try:
            got = []
            for line in proc.stdout:
                m = re.match(r"vehicle (\d+): sysid (\d+) ", line)
                if m:
                    got.append((int(m.group(1)), int(m.group(2))))
                if line.startswith("emulating"):
                    break
        finally:
            proc.terminate()
            proc.wait(10)
        assert got == want


@pytest.mark.slow
def test_demo_writes_the_fleet_it_flew_and_refuses_a_failing_check_unless_forced(
        tmp_path, capsys):
    rc = main(["demo", SMALL, "--duration", "2", "--log-dir", str(tmp_path / "a")])
    capsys.readouterr()
    assert rc in (0, 1)  # 2 s does not reach the goal
    fleet = load_fleet(tmp_path / "a" / "fleet.toml")
    assert [a.agent_id for a in fleet.agents] == ["L1", "L2", "F1.1", "F1.2", "F2.1", "F2.2"]
    assert all(a.profile.name == "emulated-ideal" for a in fleet.agents)
    ports = {a.connection for a in fleet.agents}
    assert len(ports) == 6 and all(p.startswith("udpout:127.0.0.1:") for p in ports)

    rc = main(["demo", SMALL, "--duration", "2", "--profile", "px4-multicopter",
               "--log-dir", str(tmp_path / "b")])
    out = " ".join(capsys.readouterr().out.split())
    assert rc == 1 and "refused" in out and "pass --force to fly anyway" in out
    rc = main(["demo", SMALL, "--duration", "2", "--profile", "px4-multicopter", "--force",
               "--log-dir", str(tmp_path / "c")])
    out = " ".join(capsys.readouterr().out.split())  # rich wraps long lines
    assert "flying anyway (--force, logged)" in out


def test_demo_help_lists_force():
    assert "--force" in build_parser().commands["demo"].format_help()
