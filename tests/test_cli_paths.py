"""Bad paths: a directory or a binary file given as a mission, fleet,
profile or output is a clear exit-2 error naming the option, the path and the rule, before any
long work; missing parent directories of output files are created."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from chua_mission.cli import main
from chua_mission.cli.paths import check_input, check_output_file
from chua_mission.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
SMALL = str(ROOT / "tests" / "flight" / "small.toml")
MISSIONS = str(ROOT / "missions")
BINARY = "/bin/ls" if Path("/bin/ls").is_file() else None


@pytest.fixture
def binary(tmp_path) -> str:
    p = tmp_path / "blob.toml"
    p.write_bytes(bytes(range(256)) * 4)
    return str(p)


def run(capsys, *argv: str) -> tuple[int, str]:
    t0 = time.perf_counter()
    rc = main(list(argv))
    assert time.perf_counter() - t0 < 5, "the path error came after long work"
    return rc, capsys.readouterr().err


@pytest.mark.parametrize("argv, field", [
    (["simulate", MISSIONS], "mission"),
    (["check", MISSIONS, "--vehicle", "px4-multicopter"], "mission"),
    (["check", SMALL, "--vehicle", str(ROOT / "vehicles")], "--vehicle"),
    (["fly", SMALL, "--fleet", str(ROOT / "missions" / "fleets")], "--fleet"),
    (["fly", MISSIONS, "--fleet", str(ROOT / "missions" / "fleets" / "paper-30-emulated.toml")],
     "mission"),
    (["emulate", "--fleet", str(ROOT / "vehicles" / "fleets")], "--fleet"),
    (["emulate", "--profile", str(ROOT / "vehicles")], "--profile"),
    (["demo", MISSIONS], "mission"),
])
def test_a_directory_as_an_input_is_exit_2_naming_the_option(capsys, argv, field):
    rc, err = run(capsys, *argv)
    assert rc == 2
    assert f"{field} = " in err and "is a directory: give a TOML file" in err
    assert "Traceback" not in err


@pytest.mark.parametrize("make_argv, field", [
    (lambda b: ["simulate", b], "mission"),
    (lambda b: ["check", SMALL, "--vehicle", b], "--vehicle"),
    (lambda b: ["fly", SMALL, "--fleet", b], "--fleet"),
    (lambda b: ["emulate", "--fleet", b], "--fleet"),
    (lambda b: ["emulate", "--profile", b], "--profile"),
    (lambda b: ["demo", SMALL, "--profile", b], "--profile"),
])
def test_a_binary_file_as_an_input_is_exit_2(capsys, binary, make_argv, field):
    rc, err = run(capsys, *make_argv(binary))
    assert rc == 2
    assert f"{field} = '{binary}': is a binary file, not a TOML text file" in err


@pytest.mark.skipif(BINARY is None, reason="no /bin/ls on this system")
def test_simulate_bin_ls_is_exit_2(capsys):
    rc, err = run(capsys, "simulate", BINARY)
    assert rc == 2 and "mission = '/bin/ls': is a binary file" in err


@pytest.mark.parametrize("argv, field", [
    (["simulate", SMALL, "--json", MISSIONS], "--json"),
    (["check", SMALL, "--vehicle", "emulated-ideal", "--json", MISSIONS], "--json"),
])
def test_a_directory_as_an_output_file_fails_before_the_work(capsys, argv, field):
    rc, err = run(capsys, *argv)
    assert rc == 2 and f"{field} = " in err and "is a directory: give a file name" in err


def test_an_output_directory_that_is_a_file_is_refused(capsys, tmp_path):
    f = tmp_path / "plain"
    f.write_text("x")
    for argv, field in ((["simulate", SMALL, "--figures", str(f)], "--figures"),
                        (["demo", SMALL, "--log-dir", str(f)], "--log-dir")):
        rc, err = run(capsys, *argv)
        assert rc == 2 and f"{field} = '{f}': exists and is not a directory" in err
    d = tmp_path / "d.npz"
    d.mkdir()
    rc, err = run(capsys, "simulate", SMALL, "--save", str(d))
    assert rc == 2 and f"--save = '{d}': is a directory: give a file name" in err
    rc, err = run(capsys, "simulate", SMALL, "--json", str(f / "x.json"))
    assert rc == 2 and f"{f} is a file, not a directory" in err


def test_output_files_parent_directories_are_created(tmp_path, capsys):
    out = tmp_path / "out" / "deeper"
    rc = main(["simulate", SMALL, "--trials", "1", "--quiet", "--json",
               str(out / "s.json"), "--save", str(out / "s.npz")])
    assert rc in (0, 1)
    assert json.loads((out / "s.json").read_text())["mission"] == "small-6"
    assert (out / "s.npz").stat().st_size > 0


def test_check_input_accepts_text_and_names_missing_files(tmp_path):
    good = tmp_path / "ok.toml"
    good.write_text("# ünïcode is text\n" + "x = 1\n" * 3000)
    assert check_input(good, "mission") == str(good)
    with pytest.raises(ConfigError, match=r"mission = '.*nope.toml': does not exist"):
        check_input(tmp_path / "nope.toml", "mission")
    assert check_output_file("-", "--json", stdout_ok=True) == "-"


def test_a_binary_profile_named_inside_a_fleet_file_is_exit_2(tmp_path, binary, capsys):
    fleet = tmp_path / "fleet.toml"
    fleet.write_text(f'[[agent]]\nrole = "generating-leader"\ncluster = 1\nsystem_id = 1\n'
                     f'connection = "udpout:127.0.0.1:9"\nprofile = "{binary}"\n')
    for argv in (["fly", SMALL, "--fleet", str(fleet)], ["emulate", "--fleet", str(fleet)]):
        rc, err = run(capsys, *argv)
        assert rc == 2 and "is a binary file, not a TOML text file" in err, err


def test_agent_and_distributed_fly_refuse_a_bad_or_missing_key_naming_the_option(
        capsys, tmp_path):
    fleet = str(ROOT / "missions" / "fleets" / "distributed-example.toml")
    mission = str(ROOT / "missions" / "sitl" / "3L-40m.toml")
    rc, err = run(capsys, "agent", mission, "--fleet", fleet, "--agent", "L2")
    assert rc == 2 and "--key" in err and "--key-file" in err
    short = tmp_path / "short.key"
    short.write_text("abcd")
    short.chmod(0o600)
    rc, err = run(capsys, "agent", mission, "--fleet", fleet, "--agent", "L2", "--key-file",
                  str(short))
    assert rc == 2 and "--key-file" in err and "64 hexadecimal digits" in err
    assert "abcd" not in err  # the key is never printed
    rc, err = run(capsys, "fly", mission, "--fleet", fleet, "--distributed")
    assert rc == 2 and "shared key" in err
    rc, err = run(capsys, "agent", mission, "--fleet", fleet, "--agent", "L9", "--key",
                  "00" * 32)
    assert rc == 2 and "--agent" in err and "L9" in err
    for skew in ("11", "nan", "-inf"):  # a clock skew beyond the option's rule, or no number
        rc, err = run(capsys, "agent", mission, "--fleet", fleet, "--agent", "L2", "--key",
                      "00" * 32, f"--clock-skew={skew}")
        assert rc == 2 and f"--clock-skew = {float(skew)!r}" in err and "+-10" in err, err
    for tol in ("0", "-5", "nan", "2000"):  # a clock tolerance outside (0, 1000] ms
        rc, err = run(capsys, "agent", mission, "--fleet", fleet, "--agent", "L2", "--key",
                      "00" * 32, f"--clock-tolerance={tol}")
        assert rc == 2 and f"--clock-tolerance = {float(tol)!r}" in err and "(0, 1000]" in err


def test_a_key_file_others_can_read_is_warned_about(capsys, tmp_path):
    from argparse import Namespace

    from chua_mission.cli.fly import parse_key

    k = tmp_path / "mission.key"
    k.write_text("11" * 32 + "\n")
    k.chmod(0o644)
    assert parse_key(Namespace(key=None, key_file=str(k)), required=True) == bytes([17]) * 32
    assert "readable by others (mode 644)" in capsys.readouterr().err
    k.chmod(0o600)
    parse_key(Namespace(key=None, key_file=str(k)), required=True)
    assert capsys.readouterr().err == ""


def test_a_directory_as_an_input_suggests_a_file_that_exists_of_its_kind(capsys, tmp_path):
    """The example named is a file in that directory with the table the option reads, or the
    message says there is none; never a made-up name."""
    import re

    for argv, table in ((["check", MISSIONS, "--vehicle", "px4-sih"], "[mission]"),
                        (["fly", SMALL, "--fleet", str(ROOT / "missions" / "fleets")], "[fleet]"),
                        (["emulate", "--profile", str(ROOT / "vehicles")], "[profile]")):
        rc, err = run(capsys, *argv)
        m = re.search(r"\(e\.g\. (\S+)\)", err)
        assert rc == 2 and m, err
        assert table in Path(m.group(1)).read_text().splitlines()
    rc, err = run(capsys, "check", str(ROOT / "vehicles"), "--vehicle", "px4-sih")
    assert rc == 2 and "holds no file with a [mission] table" in err and "e.g." not in err
    rc, err = run(capsys, "check", str(tmp_path), "--vehicle", "px4-sih")
    assert rc == 2 and f"({tmp_path} holds no .toml file)" in err
    assert "name.toml" not in err
