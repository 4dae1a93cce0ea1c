"""The mission runner over real UDP against the emulator: end to end, faults and flavours."""

from __future__ import annotations

import asyncio
import json
import socket
import sys
import textwrap
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from chua_mission.demo import compare, emulated_fleet, run_demo, trial_state
from chua_mission.emulator.config import FaultConfig
from chua_mission.emulator.fleet import Fleet as EmulatedFleet
from chua_mission.fleet import Fleet, FleetAgent
from chua_mission.flight.ground.runner import FlightRefused, Runner, new_key
from chua_mission.flight.log import FlightLog, read_trajectory
from chua_mission.flight.settings import load_flight_settings, load_world
from chua_mission.mavlink.dialect import mavlink, new_codec
from chua_mission.mission import load_mission
from chua_mission.profiles import builtin_profile_path, load_profile

HERE = Path(__file__).resolve().parents[1]  # tests/flight: small.toml and the shared helpers
ROOT = HERE.parents[1]
SMALL = HERE / "small.toml"  # trial 2 reaches the goal at T_g = 7.5 s


def small():
    return load_mission(SMALL)


def events(log_dir) -> list[dict]:
    return [json.loads(x) for x in (Path(log_dir) / "events.jsonl").read_text().splitlines()]


def rows_of(log_dir, agent):
    return [r for r in read_trajectory(Path(log_dir) / "trajectory.csv") if r["agent"] == agent]


def sid_of(configs, k):
    return configs[k].system_id


async def send_command(port: int, target: int, command: int, *params: float) -> None:
    """A second MAVLink client (a pilot's GCS) sends one COMMAND_LONG to a vehicle."""
    codec = new_codec(250, 190)
    p = list(params) + [0.0] * (7 - len(params))
    buf = mavlink.MAVLink_command_long_message(target, 1, command, 0, *p).pack(codec)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.sendto(buf, ("127.0.0.1", port))
    finally:
        s.close()


async def wait_until(cond, timeout=20.0):
    async def poll():
        while not cond():
            await asyncio.sleep(0.005)
    await asyncio.wait_for(poll(), timeout)


# ---------------------------------------------------------------------------------------------
# acceptance: demo agrees with simulate


@pytest.mark.slow
async def test_demo_on_a_short_route_agrees_with_the_ideal_simulation(tmp_path):
    m = load_mission(ROOT / "missions" / "paper-30.toml").replace(D=30.0, R_A=20.0, T=22.0)
    res = await run_demo(m, trial=1, log_dir=tmp_path / "log")
    f, ideal = res.flight, res.ideal
    fm = f["metrics"]
    assert f["complete"] and not f["failed_vehicles"]
    assert abs(fm["T_A"] - ideal["T_A"]) <= 0.02 + 1e-9
    assert abs(fm["T_g"] - ideal["T_g"]) <= 0.02 + 1e-9
    assert abs(fm["follower_peak"] - ideal["follower_peak"]) <= max(
        0.2 * ideal["follower_peak"], 0.01)
    assert abs(fm["all_inside"] - ideal["all_inside"]) <= 1.0
    assert fm["left_after_inside"] is False and ideal["left_after_inside"] is False
    assert all(ok is not False for *_, ok in compare(f, ideal, 0.02))
    # the log: 30 agents x every period, one .tlog per link plus the swarm network
    log = Path(res.log_dir)
    traj = read_trajectory(log / "trajectory.csv")
    assert len(traj) == 30 * len({r["t"] for r in traj}) and len(traj) >= 30 * 1000
    assert len(list((log / "links").glob("*.tlog"))) == 31
    assert json.loads((log / "summary.json").read_text())["metrics"]["T_g"] == fm["T_g"]
    # every leader applied exactly the rate leader 1 generated
    by_t = {}
    for r in traj:
        if r["agent"] in ("L1", "L2", "L3"):
            by_t.setdefault(r["t"], {})[r["agent"]] = r["rate"]
    assert all(len(set(v.values())) == 1 for v in by_t.values())
    assert f["rate_filter"]["L2"]["accepted"] == len(by_t)


# ---------------------------------------------------------------------------------------------
# safety and faults


@pytest.mark.slow
async def test_stale_rate_drops_the_leader_feedforward_and_is_reported(tmp_path):
    res = await run_demo(small(), log_dir=tmp_path / "log", T=8.0, ideal=False,
                         rate_loss=lambda lid, t: lid == "L2" and 3.0 <= t < 5.0)
    rows = rows_of(res.log_dir, "L2")
    stale = [r for r in rows if "rate-stale" in r["flags"]]
    assert stale, "L2 never reported a stale rate"
    assert all(float(r["rate"]) == 0.0 for r in stale)
    ts = [float(r["t"]) for r in stale]
    assert 3.45 <= min(ts) <= 3.6 and max(ts) < 5.0  # after rate_timeout_s = 0.5 s
    # before it, the last rate held
    assert all(float(r["rate"]) > 0 for r in rows if 3.0 <= float(r["t"]) < 3.45)
    assert all(float(r["rate"]) > 0 for r in rows if 5.05 <= float(r["t"]) < 6.0)
    kinds = [e["event"] for e in events(res.log_dir)]
    assert "rate-stale" in kinds and "rate-restored" in kinds
    # a flight whose leaders flew without the rate is degraded, never complete
    assert not res.flight["failed_vehicles"]
    assert not res.flight["complete"]
    assert any("without the rate" in d for d in res.flight["degraded"])


@pytest.mark.slow
async def test_stale_telemetry_marks_the_vehicle_and_the_others_continue(tmp_path):
    def configure(cfgs):
        out = list(cfgs)
        k = 5  # F2.2
        out[k] = replace(out[k], faults=FaultConfig(outage=(4.0, 1000.0)))
        return out

    settings = replace(load_flight_settings(small()), on_failure="continue")
    res = await run_demo(small(), trial=2, log_dir=tmp_path / "log", T=10.0, ideal=False,
                         configure=configure, settings=settings)
    failed = res.flight["failed_vehicles"]
    assert list(failed) == ["F2.2"] and "telemetry stale" in failed["F2.2"]
    assert "continue-without" in [e["event"] for e in events(res.log_dir)]
    # a flight with a failed vehicle is degraded, never complete
    assert not res.flight["complete"]
    assert any("F2.2" in d and "failed" in d for d in res.flight["degraded"])
    assert res.flight["metrics"]["T_g"] is not None  # the others flew on to the goal
    ev = [e for e in events(res.log_dir) if e["event"] == "vehicle-failed"]
    assert ev[0]["agent"] == "F2.2" and ev[0]["failsafe"] == "hold"


async def test_a_vehicle_leaving_offboard_or_disarming_is_marked_and_failsafed(tmp_path):
    ports = {}

    def configure(cfgs):
        return cfgs

    async def during(emu, runner):
        for v in emu.vehicles:
            ports[v.system_id] = v.port
        await wait_until(lambda: runner.phase == "transit" and runner.t > 2.0)
        # a pilot's GCS takes F1.1 (system 3) to hold and disarms F2.1 (system 5)
        await send_command(ports[3], 3, mavlink.MAV_CMD_DO_SET_MODE, 1.0, 4.0, 3.0)
        await send_command(ports[5], 5, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0)
        await asyncio.sleep(3600)

    res = await run_demo(small(), log_dir=tmp_path / "log", T=8.0, ideal=False,
                         configure=configure, during=during)
    failed = res.flight["failed_vehicles"]
    assert set(failed) == {"F1.1", "F2.1"}
    assert "left offboard" in failed["F1.1"]
    assert "disarmed" in failed["F2.1"] or "left offboard" in failed["F2.1"]


@pytest.mark.slow
async def test_command_and_mission_retries_recover_from_dropped_and_rejected_answers(tmp_path):
    def configure(cfgs):
        out = []
        for c in cfgs:
            faults = FaultConfig(command="fail-once",
                                 mission="first-response-dropped" if c.system_id == 1 else None)
            out.append(replace(c, faults=faults))
        return out

    res = await run_demo(small(), log_dir=tmp_path / "log", T=3.0, ideal=False,
                         configure=configure)
    assert res.flight["complete"]
    back = res.flight["endpoints_read_back"]
    p_s = np.array(back[0])
    assert abs(np.linalg.norm(p_s - np.array(back[1])) - 20.0) < 0.02


async def test_ardupilot_upload_recovers_from_invalid_sequence_answers(tmp_path):
    # 30 ArduCopter SITL on a slow machine: a resent item crossed the next request, ArduPilot
    # answered MAV_MISSION_INVALID_SEQUENCE and the flight used to end there
    def configure(cfgs):
        return [replace(c, flavour="ardupilot", faults=FaultConfig(
            mission="duplicate-request" if c.system_id == 1 else None)) for c in cfgs]

    res = await run_demo(small(), log_dir=tmp_path / "log", T=3.0, ideal=False,
                         configure=configure)
    assert res.flight["complete"]
    back = res.flight["endpoints_read_back"]
    assert abs(np.linalg.norm(np.array(back[0]) - np.array(back[1])) - 20.0) < 0.02


@pytest.mark.slow
async def test_a_denied_request_for_sys_status_is_no_refusal(tmp_path):
    # 12 PX4 SIH instances: one denied REQUEST_MESSAGE SYS_STATUS (its stream had nothing new
    # since the last send) and `fly` refused the flight
    def configure(cfgs):
        return [replace(c, faults=FaultConfig(command="denied-once", command_ids=(
            mavlink.MAV_CMD_REQUEST_MESSAGE,))) for c in cfgs]

    # real time: the emulator streams SYS_STATUS (1 Hz) as PX4 does (a lockstep vehicle's
    # clock stands still until setpoints come)
    res = await run_demo(small(), log_dir=tmp_path / "log", T=2.0, ideal=False,
                         configure=configure, lockstep=False)
    assert res.flight["complete"]
    denied = [e for e in events(res.log_dir) if e["event"] == "request-denied"]
    assert len(denied) == 6 and {e["message"] for e in denied} == {"SYS_STATUS"}


@pytest.mark.slow
async def test_unsigned_forged_and_replayed_rates_from_another_process_change_nothing(tmp_path):
    captured: list[bytes] = []

    async def during(emu, runner):
        await wait_until(lambda: runner.phase == "transit" and runner.t > 1.0)
        orig = runner.rate_sender.pack

        def spy(*a, **k):
            b = orig(*a, **k)
            captured.append(b)
            return b

        runner.rate_sender.pack = spy
        await wait_until(lambda: len(captured) > 5)
        addrs = [addr for _, _, addr in runner._receivers.values()]
        script = textwrap.dedent(f"""
            import os, socket, time
            from chua_mission.flight.swarm.ratelink import RateSender
            from chua_mission.mavlink.dialect import new_codec
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            plain = new_codec(1, 1)
            forger = RateSender(os.urandom(32), 1)
            old = [bytes.fromhex(h) for h in {[c.hex() for c in captured[:5]]!r}]
            for k in range(40):
                for addr in {addrs!r}:
                    addr = tuple(addr)
                    s.sendto(bytes(plain.chua_rate_encode(0, 10**6 + k, 9.0, 0).pack(plain)),
                             addr)
                    s.sendto(forger.pack(0.0, 10**6 + k, 9.0), addr)
                    s.sendto(old[k % 5], addr)
                time.sleep(0.002)
        """)
        proc = await asyncio.create_subprocess_exec(sys.executable, "-c", script)
        assert await asyncio.wait_for(proc.wait(), 30) == 0
        await asyncio.sleep(3600)

    # real time (wall clock): the injecting process runs while the swarm flies
    # (a generous rate timeout: a loaded test machine can stall a period by 100 ms, which
    # would be a genuinely stale rate; this test is about what the injected messages do)
    settings = replace(load_flight_settings(small()), rate_timeout_s=0.5)
    res = await run_demo(small(), log_dir=tmp_path / "log", T=5.0, ideal=False, during=during,
                         lockstep=False, settings=settings)
    assert res.flight["clock"] == "realtime" and not res.flight["failed_vehicles"]
    filt = res.flight["rate_filter"]["L2"]
    assert filt["unsigned"] == 40 and filt["bad_signature"] == 40 and filt["replayed"] == 40
    l1 = [r["rate"] for r in rows_of(res.log_dir, "L1")]
    l2 = [r["rate"] for r in rows_of(res.log_dir, "L2")]
    assert len(l1) == len(l2) > 100
    # the applied rate is a generated one at every period: that period's, or (real time, a
    # loaded machine) one up to a few periods late, possibly one L1's reference stepped
    # over while catching up: within the generated rates of the last few periods
    for k, rate in enumerate(l2):
        window = [float(x) for x in l1[max(0, k - 5):k + 1]]
        assert min(window) - 1e-9 <= float(rate) <= max(window) + 1e-9, (k, rate, window)
    assert sum(a == b for a, b in zip(l1, l2, strict=True)) >= 0.9 * len(l1)
    assert max(float(x) for x in l2) < 3.0 + 1e-9  # never the injected 9 m/s


# ---------------------------------------------------------------------------------------------
# refusals and flavours


async def test_refuses_naming_the_vehicle_that_does_not_answer(tmp_path):
    m = small()
    settings = replace(load_flight_settings(m), connect_timeout_s=1.0)
    world = load_world(m)
    prof = load_profile(builtin_profile_path("emulated-ideal"))
    init = trial_state(m, 1)
    cfgs, roles = emulated_fleet(m, init, world, prof, settings.period)
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind(("127.0.0.1", 0))
    try:
        async with EmulatedFleet(cfgs[:-1], clock="lockstep") as emu:
            conns = emu.connection_strings + [f"udpout:127.0.0.1:{silent.getsockname()[1]}"]
            fleet = Fleet("t", tuple(FleetAgent(a, r, c, f, cfg.system_id, conn, prof)
                                     for (a, r, c, f), cfg, conn in zip(roles, cfgs, conns,
                                                                        strict=True)))
            runner = Runner(m, fleet, world, settings, FlightLog(tmp_path / "log"),
                            p_s=np.array([20.0, 0.0]), p_goal=np.zeros(2), key=new_key(),
                            lockstep=True, airborne=True)
            with pytest.raises(FlightRefused, match=r"F2\.2 \(system 6.*HEARTBEAT"):
                await runner.run(init.xi0[0])
    finally:
        silent.close()
    assert json.loads((tmp_path / "log" / "summary.json").read_text())["complete"] is False


async def test_refuses_a_vehicle_whose_autopilot_is_not_its_profiles(tmp_path):
    def configure(cfgs):
        return [replace(c, flavour="ardupilot") if c.system_id == 2 else c for c in cfgs]

    with pytest.raises(FlightRefused, match=r"L2 \(system 2\): heartbeat says ardupilot"):
        await run_demo(small(), log_dir=tmp_path / "log", T=2.0, ideal=False,
                       profile="px4-multicopter", configure=configure)


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
@pytest.mark.slow
async def test_takeoff_offboard_entry_and_transit_on_both_autopilot_flavours(tmp_path, flavour):
    def configure(cfgs):
        # on the ground below their starting points, disarmed
        return [replace(c, flavour=flavour, start_mode="landed",
                        initial_position_ned=(c.initial_position_ned[0],
                                              c.initial_position_ned[1], 0.0)) for c in cfgs]

    res = await run_demo(small(), trial=2, log_dir=tmp_path / "log", T=9.0, ideal=False,
                         configure=configure, airborne=False, land=True)
    f = res.flight
    assert f["complete"] and not f["failed_vehicles"]
    assert f["metrics"]["T_g"] is not None
    kinds = [e["event"] for e in events(res.log_dir)]
    assert "offboard" in kinds and "land" in kinds
    ups = [float(r["z"]) for r in rows_of(res.log_dir, "F1.2")]
    assert min(ups) > 4.5 and max(ups) < 5.5  # altitude held at the mission's 5 m


@pytest.mark.slow
async def test_formation_acquisition_reaches_the_stations_before_the_transit(tmp_path):
    m = small()
    settings = replace(load_flight_settings(m), start="acquire", station_tolerance_m=0.3)

    def configure(cfgs):
        # everyone on the ground 10 m east of the deployment point, none at its station
        return [replace(c, start_mode="landed",
                        initial_position_ned=(c.system_id * 1.5, 10.0 + c.system_id, 0.0))
                for c in cfgs]

    res = await run_demo(m, trial=2, log_dir=tmp_path / "log", T=9.0, ideal=False,
                         configure=configure, airborne=False, settings=settings)
    f = res.flight
    assert f["complete"] and not f["failed_vehicles"] and f["metrics"]["T_g"] is not None
    # at t = 0 of the transit every follower is on its ring and every leader on its station
    first = [r for r in read_trajectory(Path(res.log_dir) / "trajectory.csv")
             if float(r["t"]) == 0.0]
    assert len(first) == 6
    assert all(np.hypot(float(r["ex"]), float(r["ey"])) < 0.5 for r in first)


@pytest.mark.slow
async def test_a_vehicle_on_a_tcp_link_flies_with_the_others(tmp_path):
    """Leader 1 reached over TCP (as ArduPilot SITL's tcp:5760), through a TCP<->UDP bridge."""
    loop = asyncio.get_running_loop()
    servers = []

    class ToVehicle(asyncio.DatagramProtocol):
        def __init__(self, writer):
            self.writer = writer

        def datagram_received(self, data, addr):
            self.writer.write(data)

    async def bridge(port: int) -> int:
        async def client(reader, writer):
            tr, _ = await loop.create_datagram_endpoint(
                lambda: ToVehicle(writer), remote_addr=("127.0.0.1", port))
            try:
                while data := await reader.read(65536):
                    tr.sendto(data)
            finally:
                tr.close()

        srv = await asyncio.start_server(client, "127.0.0.1", 0)
        servers.append(srv)
        return srv.sockets[0].getsockname()[1]

    async def reconnect(conns):
        port = int(conns[0].rsplit(":", 1)[1])
        return [f"tcp:127.0.0.1:{await bridge(port)}"] + conns[1:]

    try:
        res = await run_demo(small(), trial=2, log_dir=tmp_path / "log", T=9.0, ideal=False,
                             reconnect=reconnect)
    finally:
        for srv in servers:
            srv.close()
    f = res.flight
    assert f["complete"] and not f["failed_vehicles"] and f["metrics"]["T_g"] is not None
    tl = Path(res.log_dir) / "links" / "L1-sys1.tlog"
    assert tl.stat().st_size > 10_000  # the TCP link is logged too


async def _l1_leaves_offboard_at_2_s(emu, runner):
    """``during`` of run_demo: 2 s into the transit, switch L1 (system 1) out of offboard."""
    ports = {v.system_id: v.port for v in emu.vehicles}
    await wait_until(lambda: runner.phase == "transit" and runner.t > 2.0)
    await send_command(ports[1], 1, mavlink.MAV_CMD_DO_SET_MODE, 1.0, 4.0, 3.0)
    await asyncio.sleep(3600)


async def test_losing_the_generating_leader_makes_every_leader_hold(tmp_path):
    during = _l1_leaves_offboard_at_2_s

    res = await run_demo(small(), trial=2, log_dir=tmp_path / "log", T=5.0, ideal=False,
                         during=during)
    assert "left offboard" in res.flight["failed_vehicles"]["L1"]
    # the reference has lost its generator: the swarm holds (whatever the failure policy:
    # "continue" refuses a failed generating leader), the flight is not complete
    ab = [e for e in events(res.log_dir) if e["event"] == "abort"]
    assert ab and "L1" in ab[0]["reason"]
    assert "hold" in [e["event"] for e in events(res.log_dir)]
    assert not res.flight["complete"]


async def test_continue_policy_refuses_to_go_on_without_the_generating_leader(tmp_path):
    during = _l1_leaves_offboard_at_2_s

    settings = replace(load_flight_settings(small()), on_failure="continue")
    res = await run_demo(small(), trial=2, log_dir=tmp_path / "log", T=5.0, ideal=False,
                         during=during, settings=settings)
    ab = [e for e in events(res.log_dir) if e["event"] == "abort"]
    assert ab and "cannot continue" in ab[0]["reason"], ab


async def test_airborne_start_refuses_vehicles_that_are_on_the_ground(tmp_path):
    def configure(cfgs):
        return [replace(c, start_mode="landed", initial_position_ned=(
            c.initial_position_ned[0], c.initial_position_ned[1], 0.0))
            if c.system_id == 4 else c for c in cfgs]

    with pytest.raises(FlightRefused, match=r"--airborne, but not armed and flying: F1\.2 "
                                            r"\(system 4\)"):
        await run_demo(small(), trial=2, log_dir=tmp_path / "log", T=2.0, ideal=False,
                       configure=configure, check=False)


async def test_a_diverging_follower_aborts_the_transit_and_the_flight_is_not_complete(tmp_path):
    # 0.3 s of actuation latency on one follower (ArduCopter SITL's loop lag is 0.3-0.5 s)
    # makes its spring-damper loop (k_p = c_p = 20) unstable: the guard must stop the swarm
    def configure(cfgs):
        out = list(cfgs)
        out[4] = replace(out[4], latency_s=0.3)  # F2.1 (L1, L2, F1.1, F1.2, F2.1, F2.2)
        return out

    res = await run_demo(small(), trial=2, log_dir=tmp_path / "log", T=20.0, ideal=False,
                         configure=configure)
    ev = [e for e in events(res.log_dir) if e["event"] == "abort"]
    assert ev and ev[0]["reason"].startswith("F2.1 "), [e["event"] for e in events(res.log_dir)]
    assert not res.flight["complete"]
    assert any("aborted" in d for d in res.flight["degraded"])
    assert res.flight["duration_s"] < 20.0  # stopped before the horizon
    kinds = [e["event"] for e in events(res.log_dir)]
    assert "hold" in kinds  # every vehicle sent to hold after the abort


@pytest.mark.slow
async def test_by_default_a_failed_vehicle_holds_the_whole_swarm(tmp_path):
    def configure(cfgs):
        out = list(cfgs)
        out[5] = replace(out[5], faults=FaultConfig(outage=(4.0, 1000.0)))  # F2.2
        return out

    res = await run_demo(small(), trial=2, log_dir=tmp_path / "log", T=10.0, ideal=False,
                         configure=configure)
    assert list(res.flight["failed_vehicles"]) == ["F2.2"]
    ab = [e for e in events(res.log_dir) if e["event"] == "abort"]
    assert ab and "hold-all" in ab[0]["reason"]
    assert not res.flight["complete"] and res.flight["duration_s"] < 5.0


@pytest.mark.slow
async def test_continue_is_refused_when_the_rest_would_lose_its_anchor(tmp_path):
    # small.toml: followers 1-2 per cluster, follower 1 anchored; losing F2.1 leaves F2.2
    # without an anchored follower in its component, so the swarm holds even on "continue"
    def configure(cfgs):
        out = list(cfgs)
        out[4] = replace(out[4], faults=FaultConfig(outage=(4.0, 1000.0)))  # F2.1
        return out

    settings = replace(load_flight_settings(small()), on_failure="continue")
    res = await run_demo(small(), trial=2, log_dir=tmp_path / "log", T=10.0, ideal=False,
                         configure=configure, settings=settings)
    ab = [e for e in events(res.log_dir) if e["event"] == "abort"]
    assert ab and "cannot continue" in ab[0]["reason"], ab


@pytest.mark.slow
async def test_a_vehicle_without_the_profiles_tuning_is_named_with_both_values(tmp_path):
    """A profile tuned for MPC_XY_P = 1.8 (its emulated vehicles start with it); L2's
    autopilot keeps PX4's default 0.95: `fly` warns naming the vehicle, the parameter and
    both values, and the event is in the log; the tuned vehicles pass unnamed."""
    tuned = replace(load_profile(builtin_profile_path("px4-sih")), name="px4-sih-tuned",
                    tuning={"MPC_XY_P": 1.8})

    def configure(cfgs):
        return [replace(c, profile=replace(c.resolved_profile, tuning={}))
                if c.system_id == 2 else c for c in cfgs]

    said: list[str] = []
    res = await run_demo(small(), log_dir=tmp_path / "log", T=1.0, ideal=False,
                         profile=tuned, configure=configure, print_fn=said.append)
    warn = [s for s in said if "MPC_XY_P" in s]
    assert warn == ["WARNING: L2 (system 2): MPC_XY_P = 0.95 on the vehicle; profile px4-sih-tuned "
                    "is tuned for MPC_XY_P = 1.8 (its figures assume it): set it, or expect "
                    "larger formation errors"]
    ev = [e for e in events(res.log_dir) if e["event"] == "tuning_differs"]
    assert [(e["agent"], e["parameter"], e["profile"]) for e in ev] == [("L2", "MPC_XY_P", 1.8)]
    assert ev[0]["vehicle"] == pytest.approx(0.95)


async def test_a_failsafe_during_the_takeoff_refuses_the_flight_at_once(tmp_path):
    """PX4 SIH, 2026-12-15: one instance lost its sensors just after takeoff, went CRITICAL
    and landed at 0.1 m; the runner waited the whole 120 s. Now it refuses at once, naming
    the vehicle and what it said, and every vehicle is sent to hold."""
    def configure(cfgs):
        return [replace(c, start_mode="landed", initial_position_ned=(
            c.initial_position_ned[0], c.initial_position_ned[1], 0.0)) for c in cfgs]

    async def during(emu, runner):
        await wait_until(lambda: runner.phase == "takeoff" and all(
            v.vehicle.mode == "takeoff" for v in emu.vehicles))
        next(v for v in emu.vehicles if v.vehicle.system_id == 2).vehicle.force_failsafe()
        await asyncio.sleep(3600)

    with pytest.raises(FlightRefused) as exc:
        await run_demo(small(), log_dir=tmp_path / "log", T=8.0, ideal=False,
                       configure=configure, during=during, airborne=False)
    msg = str(exc.value)
    assert "(system 2): failsafe during the takeoff (HEARTBEAT system_status " \
           "MAV_STATE_CRITICAL; it said: Preflight Fail: No valid data from Baro 0; " \
           "Failsafe activated)" in msg, msg
    summary = json.loads((tmp_path / "log" / "summary.json").read_text())
    assert summary["complete"] is False and "failsafe during the takeoff" in summary["error"]
    kinds = [e["event"] for e in events(tmp_path / "log")]
    assert "hold" in kinds and "transit" not in kinds


def _landed(outage_of_system_2=None):
    from chua_mission.emulator.config import FaultConfig

    def configure(cfgs):
        out = []
        for c in cfgs:
            c = replace(c, start_mode="landed", initial_position_ned=(
                c.initial_position_ned[0], c.initial_position_ned[1], 0.0))
            if c.system_id == 2 and outage_of_system_2 is not None:
                c = replace(c, faults=FaultConfig(outage=outage_of_system_2))
            out.append(c)
        return out
    return configure


@pytest.mark.slow
async def test_a_vehicle_gone_silent_during_the_takeoff_refuses_the_flight(tmp_path):
    """Lockstep: L2's link carries nothing from 1 s to 3 s of its vehicle time, while every
    vehicle climbs on its own. The takeoff no longer waits it out: it refuses once L2's
    telemetry is older than telemetry_timeout_s, and every vehicle holds."""
    with pytest.raises(FlightRefused) as exc:
        await run_demo(small(), log_dir=tmp_path / "log", T=8.0, ideal=False,
                       configure=_landed((1.0, 3.0)), airborne=False)
    msg = str(exc.value)
    assert "L2 (system 2): telemetry stale (" in msg and "during the takeoff" in msg, msg
    summary = json.loads((tmp_path / "log" / "summary.json").read_text())
    assert summary["complete"] is False and "during the takeoff" in summary["error"]
    kinds = [e["event"] for e in events(tmp_path / "log")]
    assert "hold" in kinds and "offboard" not in kinds and "transit" not in kinds


@pytest.mark.slow
async def test_a_real_time_cut_during_the_takeoff_refuses_the_flight_over_udp(tmp_path):
    """Real time over UDP on 127.0.0.1: once every vehicle climbs, L2's link is cut both
    ways for 2 s of its vehicle time; the flight is refused (no timing asserted)."""
    async def during(emu, runner):
        await wait_until(lambda: runner.phase == "takeoff" and all(
            v.vehicle.mode == "takeoff" for v in emu.vehicles))
        v = emu.vehicle(2)
        v._outage = (v.vehicle.t, v.vehicle.t + 2.0)  # the link's outage fault, from now
        await asyncio.Event().wait()

    with pytest.raises(FlightRefused, match=r"L2 \(system 2\): telemetry stale .*during the "
                       r"takeoff"):
        await run_demo(small(), log_dir=tmp_path / "log", T=8.0, ideal=False,
                       lockstep=False, configure=_landed(), during=during, airborne=False)
    kinds = [e["event"] for e in events(tmp_path / "log")]
    assert "hold" in kinds and "transit" not in kinds


@pytest.mark.slow
async def test_a_pre_flight_check_that_holds_the_loop_does_not_refuse_the_takeoff(
        tmp_path, monkeypatch):
    """Real time over UDP: the check reads no telemetry while it runs (5.3 s on 10 ArduCopter
    SITL, where every vehicle's newest sample was then that old when the takeoff began). The
    takeoff judges staleness only after its first period has read what arrived meanwhile."""
    import time

    import chua_mission.check as check

    real = check.run_check

    def slow(*a, **kw):
        time.sleep(1.5)  # holds the event loop, as the check's computation does
        return real(*a, **kw)

    monkeypatch.setattr(check, "run_check", slow)
    # one leader: no swarm network to open (nothing between the check and the takeoff reads)
    one = load_mission(ROOT / "missions" / "first-flight-1.toml")
    res = await run_demo(one, log_dir=tmp_path / "log", T=4.0, ideal=False,
                         lockstep=False, configure=_landed(), airborne=False)
    kinds = [e["event"] for e in events(res.log_dir)]
    assert "check" in kinds and "takeoff" in kinds and "transit" in kinds, kinds
    assert not res.flight["failed_vehicles"], res.flight["failed_vehicles"]


def test_at_rest_is_the_mean_speed_over_the_window_not_the_latest_sample():
    from collections import deque

    from chua_mission.flight.ground.phases.acquire import REST_SPEED, REST_WINDOW_S, at_rest

    period = 0.02
    n = round(REST_WINDOW_S / period)
    rng = np.random.default_rng(1)
    # hovering with 2 cm of position jitter (a jittery velocity estimate): at rest
    hover = deque(np.array([5.0, 3.0]) + rng.normal(0.0, 0.005, (n + 1, 2)))
    assert at_rest(hover, period)
    # closing on its station at 1.5 x the rest speed: not at rest, however still one sample is
    slow = deque(np.array([[1.5 * REST_SPEED * k * period, 0.0] for k in range(n + 1)]))
    assert not at_rest(slow, period)
    # too short a window says nothing yet
    assert not at_rest(deque(list(hover)[: n // 2]), period)
