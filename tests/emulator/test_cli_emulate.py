"""``chua-mission emulate`` as a user runs it: start, read the lines, fly, Ctrl-C, exit 0."""

from __future__ import annotations

import asyncio
import os
import re
import signal
import sys

import pytest
from conftest import heartbeat, open_client

from chua_mission.mavlink.dialect import mavlink as mav

LINE = re.compile(r"^vehicle (\d+): sysid (\d+) udpout:127\.0\.0\.1:(\d+) ")


async def start(*args: str):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return await asyncio.create_subprocess_exec(
        sys.executable, "-m", "chua_mission", "emulate", *args,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE, env=env)


@pytest.mark.slow
async def test_emulate_prints_vehicles_answers_udp_and_stops_on_sigint():
    proc = await start("--count", "2", "--base-port", "0", "--lockstep",
                       "--fault", "2:command=fail-once@400")
    try:
        ports = {}
        for _ in range(2):
            line = (await asyncio.wait_for(proc.stdout.readline(), 20)).decode()
            m = LINE.match(line)
            assert m, line
            assert m.group(1) == m.group(2)
            ports[int(m.group(2))] = int(m.group(3))
        assert sorted(ports) == [1, 2]
        c = await open_client(ports[2])
        heartbeat(c)
        hb = await c.recv("HEARTBEAT")
        assert hb.get_srcSystem() == 2 and hb.autopilot == mav.MAV_AUTOPILOT_PX4
        ack = await c.command(2, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == mav.MAV_RESULT_TEMPORARILY_REJECTED  # the injected fault
        ack = await c.command(2, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        c.close()
        c1 = await open_client(ports[1])  # the fault was for vehicle 2 only
        ack = await c1.command(1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack.result == mav.MAV_RESULT_ACCEPTED
        c1.close()
        proc.send_signal(signal.SIGINT)
        rc = await asyncio.wait_for(proc.wait(), 10)
        assert rc == 0
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()


async def test_emulate_bad_argument_exits_2_with_a_named_error():
    proc = await start("--fault", "loss=abc")
    out, err = await asyncio.wait_for(proc.communicate(), 20)
    assert proc.returncode == 2
    assert b"--fault = 'loss=abc'" in err


def test_build_configs_ports_push_streams_and_per_vehicle_faults():
    from chua_mission.cli import build_parser
    from chua_mission.cli.emulate import build_configs

    args = build_parser().parse_args([
        "emulate", "--count", "3", "--base-port", "15000", "--client-port", "14540",
        "--stream", "LOCAL_POSITION_NED=50", "--fault", "2,3:loss=10", "--fault",
        "latency=5", "--flavour", "ardupilot"])
    cfgs = build_configs(args)
    assert [c.port for c in cfgs] == [15000, 15001, 15002]
    assert [c.push_to for c in cfgs] == [(("127.0.0.1", 14540 + i),) for i in range(3)]
    assert all(c.stream_rates_hz["LOCAL_POSITION_NED"] == 50.0 for c in cfgs)
    assert [c.faults.link_loss for c in cfgs] == [0.0, 0.1, 0.1]
    assert all(c.faults.link_latency_s == 0.005 and c.resolved_flavour == "ardupilot"
               for c in cfgs)
    for bad, field in ((["--stream", "FOO=3"], "--stream"), (["--count", "0"], "--count"),
                       (["--fault", "x:loss=1"], "--fault")):
        from chua_mission.errors import ConfigError

        try:
            build_configs(build_parser().parse_args(["emulate", *bad]))
        except ConfigError as exc:
            assert exc.field == field
        else:
            raise AssertionError(f"{bad} accepted")


async def test_emulate_port_in_use_exits_2_naming_vehicle_and_port():
    import socket

    def free(port: int) -> bool:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                return False
            return True

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        # a port taken here whose lower neighbour is free (on a busy machine another
        # process may hold the one below the OS's choice): vehicle 1 binds, vehicle 2 cannot
        for _ in range(50):
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
            if free(port - 1):
                break
            s.close()
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        proc = await start("--count", "2", "--base-port", str(port - 1))
        out, err = await asyncio.wait_for(proc.communicate(), 20)
    assert proc.returncode == 2
    assert f"vehicle 2: cannot listen on UDP 127.0.0.1:{port}".encode() in err
