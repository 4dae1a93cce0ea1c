"""Lockstep flights over impaired links (mavlink/impair.py): burst loss, delay with jitter
and a cut-off on every vehicle link (the emulator's side) and on leader 1's rate."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from chua_mission.demo import run_demo
from chua_mission.flight.log import formation_rms, read_trajectory
from chua_mission.mavlink.impair import parse_impair
from chua_mission.mission import load_mission

THREE = Path(__file__).with_name("three-leaders.toml")
ISSUE = "loss=10%,burst=4,delay=40ms,jitter=20ms,seed=1"
T = 12.0  # s of mission time: the leaders converge from the perturbed start, then transit


async def fly(tmp_path: Path, name: str, spec: str | None, T: float = T):
    res = await run_demo(load_mission(THREE), log_dir=tmp_path / name, T=T, ideal=False,
                         impair=None if spec is None else parse_impair(spec))
    rows = read_trajectory(Path(res.log_dir) / "trajectory.csv")
    return res, rows


@pytest.mark.slow
async def test_burst_loss_and_jitter_keep_the_formation_within_1_5x_of_clean(tmp_path):
    clean, rows_c = await fly(tmp_path, "clean", None)
    bad, rows_b = await fly(tmp_path, "impaired", ISSUE)
    for res in (clean, bad):
        f = res.flight
        assert f["complete"], f["degraded"]
        assert f["counters"]["lockstep_watchdog"] == 0
    assert clean.flight["impairment"] is None
    rms_c, rms_b = formation_rms(rows_c), formation_rms(rows_b)
    print(f"formation error RMS clean {rms_c:.4f} m, impaired {rms_b:.4f} m, "
          f"ratio {rms_b / rms_c:.3f}")
    assert rms_b > rms_c  # the impairment does something ...
    assert rms_b <= 1.5 * rms_c  # ... and the formation survives it
    imp = json.loads((Path(bad.log_dir) / "summary.json").read_text())["impairment"]
    assert imp["spec"]["spec"] == ISSUE
    veh, net = imp["vehicle_links"]["total"], imp["swarm_network"]["total"]
    for c in (veh, net):
        assert 0.05 < c["lost"] / c["offered"] < 0.15
        assert c["delayed"] > 0 and c["reordered"] > 0 and c["cut"] == 0
    # the leaders flew part of the time on an older rate, never long without one
    assert 0 < bad.flight["counters"]["rate_stale_periods"] * 0.02 <= 0.5


@pytest.mark.slow
async def test_an_impaired_lockstep_flight_repeats_to_the_last_digit(tmp_path):
    spec = "loss=20%,burst=3,delay=30ms,jitter=20ms,dup=5%,seed=2"
    a, rows_a = await fly(tmp_path, "a", spec, T=4.0)
    b, rows_b = await fly(tmp_path, "b", spec, T=4.0)
    assert [(r["t"], r["x"], r["y"]) for r in rows_a] == [(r["t"], r["x"], r["y"])
                                                          for r in rows_b]
    ia, ib = a.flight["impairment"], b.flight["impairment"]
    assert ia["swarm_network"] == ib["swarm_network"]
    # the setpoints' stream (heartbeats and retries run on the wall clock: their own)
    va, vb = ia["vehicle_links"], ib["vehicle_links"]
    assert [va[k]["setpoints"] for k in sorted(va) if k != "total"] == [
        vb[k]["setpoints"] for k in sorted(vb) if k != "total"]
    assert va["sys2"]["setpoints"]["duplicated"] > 0 and va["sys2"]["setpoints"]["lost"] > 0


@pytest.mark.slow
async def test_a_cut_of_the_swarm_network_makes_the_leaders_drop_the_rate(tmp_path):
    res, rows = await fly(tmp_path, "cut", "cut=3s-4s", T=6.0)
    f = res.flight
    # the cut stops leader 1's rate: the other leaders drop their feedforward once it is
    # older than rate_timeout_s (0.3 s), and the flight says it was degraded
    stale = sorted(float(r["t"]) for r in rows if "rate-stale" in r["flags"])
    assert stale and 3.25 <= stale[0] <= 3.35 and stale[-1] < 4.1
    assert not f["complete"]
    assert any("without the rate" in d for d in f["degraded"])
    net = f["impairment"]["swarm_network"]["total"]
    assert net["cut"] == 2 * 50  # L2 and L3, 50 periods each


@pytest.mark.slow
async def test_30_percent_burst_loss_stays_safe_and_says_how_it_ended(tmp_path):
    res, rows = await fly(tmp_path, "loss30", "loss=30%,burst=4,delay=40ms,jitter=20ms,seed=1")
    f = res.flight
    # safe: it completes, or it is degraded and says why; never the divergence guard
    assert f["complete"] or f["degraded"]
    assert not any("divergence" in d for d in f["degraded"]), f["degraded"]
    assert f["counters"]["lockstep_watchdog"] == 0
    c = f["impairment"]["vehicle_links"]["total"]
    assert 0.2 < c["lost"] / c["offered"] < 0.4
    print(f"30 % loss: complete {f['complete']}, degraded {f['degraded']}, formation error "
          f"RMS {formation_rms(rows):.4f} m")


@pytest.mark.slow
async def test_distributed_lockstep_agents_fly_impaired_links_within_1_5x(tmp_path):
    # the agents impair what they receive from each other in mission time (flight/
    # neighbours.py), the emulator the vehicle uplinks; clean, the distributed lockstep
    # flight is the centralised one to the last digit (tests/flight/ground/test_distributed.py)
    clean, rows_c = await fly(tmp_path, "clean", None)
    runs = [await run_demo(load_mission(THREE), log_dir=tmp_path / f"dist{i}", T=T,
                           ideal=False, mission_path=THREE, distributed="tasks",
                           impair=parse_impair(ISSUE)) for i in range(2)]
    res = runs[0]
    f = res.flight
    assert f["complete"], f["degraded"]
    assert f["counters"]["lockstep_watchdog"] == 0
    for aid, a in res.agents.items():
        assert a["complete"], (aid, a.get("outcome"))
        assert a["counters"]["lockstep_watchdog"] == 0
        c = a["impairment"]["swarm_network"]["total"]
        assert c["lost"] > 0 and c["delayed"] > 0, aid
    rows, again = (read_trajectory(Path(r.log_dir) / "trajectory.csv") for r in runs)
    assert [(r["t"], r["x"], r["y"]) for r in rows] == [(r["t"], r["x"], r["y"])
                                                        for r in again]  # it repeats
    rms_c, rms_d = formation_rms(rows_c), formation_rms(rows)
    print(f"distributed: formation error RMS clean {rms_c:.4f} m, impaired {rms_d:.4f} m, "
          f"ratio {rms_d / rms_c:.3f}")
    assert rms_c < rms_d <= 1.5 * rms_c


def test_late_and_doubled_states_keep_the_newest_last_and_are_kept_once():
    import numpy as np

    from chua_mission.flight.control.measure import SwarmLayout
    from chua_mission.flight.swarm.neighbours import Neighbourhood
    from chua_mission.flight.swarm.wire import ReceivedState

    m = load_mission(THREE)
    lay = SwarmLayout.from_matrices(m.leader_graph.adjacency(), m.follower_graph.adjacency(),
                                    m.gamma_array)
    hood = Neighbourhood(lay, "L1", lockstep=True, impair=parse_impair("delay=40ms"))
    assert hood.nbrs == ["L2"] and not hood.sync
    z = np.zeros(2)

    def st(seq):
        return ReceivedState("L2", seq, seq * 0.02, z, 0.0, z, z, float("nan"), 0, seq * 0.02)

    for seq in (0, 2, 1, 2, 3):  # 1 late, 2 doubled
        hood.keep(st(seq))
    assert [s.seq for s in hood.states["L2"]] == [0, 1, 2, 3]
    assert hood.newest("L2").seq == 3
    # the lockstep wait goes by what the datagrams carried, the laws by what arrived
    hood.arrive(st(4))
    assert hood.ready(4, None, leader=False) and hood.newest("L2").seq == 3
    hood.release(4 * 0.02 + 0.039)
    assert hood.newest("L2").seq == 3  # not yet: 40 ms after its time of validity
    hood.release(4 * 0.02 + 0.04)
    assert hood.newest("L2").seq == 4


@pytest.mark.slow
async def test_a_cut_of_the_distributed_swarm_network_makes_the_agents_hold_in_time(tmp_path):
    res = await run_demo(load_mission(THREE), log_dir=tmp_path / "cut", T=6.0, ideal=False,
                         mission_path=THREE, distributed="tasks",
                         impair=parse_impair("cut=2s-4s"), impair_vehicle_links=False)
    assert not res.flight["complete"]
    limit = 1.0  # s, [flight] neighbour_timeout_s: a neighbour silent longer is stale
    for aid, a in res.agents.items():
        assert not a["complete"] and "stale" in a["outcome"], (aid, a["outcome"])
        holds = [json.loads(line) for line in
                 (Path(res.log_dir) / "agents" / aid / "events.jsonl").read_text().splitlines()
                 if '"hold"' in line]
        t = holds[0]["at"]
        print(f"{aid}: {a['outcome']} at t = {t:.2f} s")
        assert 2.0 + limit - 0.02 <= t <= 2.0 + limit + 0.1, (aid, t)


@pytest.mark.slow
async def test_one_agent_cut_off_makes_its_neighbours_hold_within_the_stale_timeout(tmp_path):
    # L3 cut off the distributed swarm network from 2 s to 4 s (what it sends and receives):
    # its neighbour L2 finds it stale after neighbour_timeout_s and applies the mission's
    # failure policy (hold-all); L3 finds L2 stale at the same time; L1, which measures only
    # L2, holds because L2 does (CHUA_STATE's hold flag), one period later
    res = await run_demo(load_mission(THREE), log_dir=tmp_path / "cut", T=6.0, ideal=False,
                         mission_path=THREE, distributed="tasks",
                         impair=parse_impair("cut=L3:2s-4s"), impair_vehicle_links=False)
    assert not res.flight["complete"]
    limit = 1.0  # s, [flight] neighbour_timeout_s
    at = {}
    for aid, a in res.agents.items():
        assert not a["complete"], aid
        holds = [json.loads(line) for line in
                 (Path(res.log_dir) / "agents" / aid / "events.jsonl").read_text().splitlines()
                 if '"hold"' in line]
        at[aid] = (holds[0]["at"], holds[0]["reason"])
    assert at["L2"][1].startswith("neighbour L3 stale") and "hold-all" in at["L2"][1]
    assert at["L3"][1].startswith("neighbour L2 stale")
    assert at["L1"][1] == "neighbour L2 holds"
    for aid in ("L2", "L3"):
        assert 2.0 + limit - 0.02 <= at[aid][0] <= 2.0 + limit + 0.1, (aid, at[aid])
    assert at["L2"][0] <= at["L1"][0] <= at["L2"][0] + 0.1
    # only the links at L3 were cut
    for aid, a in res.agents.items():
        net = a["impairment"]["swarm_network"]
        for link, c in net.items():
            if link != "total" and "L3" not in link and aid != "L3":
                assert c["cut"] == 0, (aid, link, c)
    assert res.agents["L3"]["impairment"]["swarm_network"]["total"]["cut"] > 0


# ---------------------------------------------------------------- the acquisition's watch
def _l3_far_and_cut(outage: tuple[float, float] | None):
    """L3 (system 3) 15 m north of where the trial starts it, so its acquisition lasts
    seconds; ``outage``: nothing gets through its link (either way) in that vehicle time."""
    from dataclasses import replace

    from chua_mission.emulator.config import FaultConfig

    def configure(cfgs):
        out = []
        for c in cfgs:
            if c.system_id == 3:
                n, e, d = c.initial_position_ned
                c = replace(c, initial_position_ned=(n + 15.0, e, d),
                            faults=c.faults if outage is None else FaultConfig(outage=outage))
            out.append(c)
        return out

    return configure


def _acquire(**kw):
    from dataclasses import replace

    from chua_mission.flight.settings import load_flight_settings

    return replace(load_flight_settings(load_mission(THREE)), start="acquire", **kw)


def _events(res) -> list[dict]:
    return [json.loads(line) for line in
            (Path(res.log_dir) / "events.jsonl").read_text().splitlines()]


@pytest.mark.slow
async def test_stale_telemetry_during_the_acquisition_holds_the_flight(tmp_path):
    # lockstep: L3's link goes silent from 5.0 s to 7.0 s of its vehicle time, while it flies
    # to its station; the watch finds its telemetry stale and hold-all holds every vehicle
    # before the transit (without the watch L3 flew on when its link came back)
    res = await run_demo(load_mission(THREE), log_dir=tmp_path / "acq", T=6.0, ideal=False,
                         configure=_l3_far_and_cut((5.0, 7.0)), settings=_acquire())
    f = res.flight
    assert not f["complete"]
    assert list(f["failed_vehicles"]) == ["L3"], f["failed_vehicles"]
    assert f["failed_vehicles"]["L3"].startswith("telemetry stale"), f["failed_vehicles"]
    (why,) = [d for d in f["degraded"] if " aborted: " in d]
    assert why.startswith("acquire aborted: L3 (telemetry stale") and "hold-all" in why
    kinds = [e["event"] for e in _events(res)]
    assert "acquire" in kinds and "transit" not in kinds  # held before the transit
    assert kinds.index("vehicle-failed") < kinds.index("abort") < kinds.index("hold")
    assert f["duration_s"] == 0.0 and not f["metrics"]


@pytest.mark.slow
async def test_a_vehicle_lost_in_the_acquisition_is_left_out_under_continue(tmp_path):
    # the same silence under on_failure = "continue": the chain L1 - L2 stays connected
    # without L3, so L1 and L2 fly the transit to the goal without it; degraded, not complete
    res = await run_demo(load_mission(THREE), log_dir=tmp_path / "cont", T=14.0, ideal=False,
                         configure=_l3_far_and_cut((5.0, 7.0)),
                         settings=_acquire(on_failure="continue"))
    f = res.flight
    assert not f["complete"] and list(f["failed_vehicles"]) == ["L3"]
    assert not any(" aborted: " in d for d in f["degraded"]), f["degraded"]
    kinds = [e["event"] for e in _events(res)]
    assert kinds.index("continue-without") < kinds.index("transit")
    assert f["metrics"]["T_g"] is not None  # the others flew on to the goal


async def test_a_cut_of_one_vehicle_in_the_acquisition_holds_the_flight(tmp_path):
    # --impair cut=L3:...: in lockstep the cut drops L3's setpoints (the uplink); its
    # autopilot's own failsafe (PX4: no setpoint for COM_OF_LOSS_T) leaves offboard, and the
    # acquisition's watch sees it and holds every vehicle
    res = await run_demo(load_mission(THREE), log_dir=tmp_path / "cut", T=6.0, ideal=False,
                         configure=_l3_far_and_cut(None), settings=_acquire(),
                         impair=parse_impair("cut=L3:3.5s-5.5s"))
    f = res.flight
    assert not f["complete"] and list(f["failed_vehicles"]) == ["L3"], f["failed_vehicles"]
    print("cut in the acquisition:", f["failed_vehicles"]["L3"])
    (why,) = [d for d in f["degraded"] if " aborted: " in d]
    assert why.startswith("acquire aborted: L3 (") and "hold-all" in why
    assert "transit" not in [e["event"] for e in _events(res)]


@pytest.mark.slow
async def test_a_vehicle_lost_while_the_offboard_setpoints_stream_leaves_no_command_unsent(
        tmp_path):
    # L3 silent from 0.3 s of its vehicle time, in the 1.2 s of setpoints before the mode
    # request: hold-all aborts in the request's first period, before its task starts. The
    # mode commands were once made before the task ran ("coroutine 'Flight.command' was
    # never awaited" under 30 % loss): now they are made when it runs.
    import gc
    import warnings

    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        res = await run_demo(load_mission(THREE), log_dir=tmp_path / "off", T=6.0,
                             ideal=False, configure=_l3_far_and_cut((0.3, 9.0)),
                             settings=_acquire())
        gc.collect()
    f = res.flight
    assert not f["complete"] and list(f["failed_vehicles"]) == ["L3"], f["failed_vehicles"]
    (why,) = [d for d in f["degraded"] if " aborted: " in d]
    assert why.startswith("offboard aborted: L3 ("), why
    never = [str(w.message) for w in seen if "never awaited" in str(w.message)]
    assert not never, never


@pytest.mark.slow
async def test_a_real_time_cut_in_the_acquisition_holds_the_flight_over_udp(tmp_path):
    # real time over UDP on 127.0.0.1: once the acquisition runs, L3's link is cut both ways
    # for 2 s of its vehicle time; its telemetry goes stale on the wall clock and the flight
    # holds before the transit (no timing asserted: the machine may be loaded)
    import asyncio

    async def during(emu, runner):
        async def acquiring():
            while runner.phase != "acquire":
                await asyncio.sleep(0.01)
        await asyncio.wait_for(acquiring(), 120.0)
        v = emu.vehicle(3)
        v._outage = (v.vehicle.t, v.vehicle.t + 2.0)  # the link's outage fault, from now
        await asyncio.Event().wait()

    res = await run_demo(load_mission(THREE), log_dir=tmp_path / "rt", T=6.0, ideal=False,
                         lockstep=False, configure=_l3_far_and_cut(None), during=during,
                         settings=_acquire())
    f = res.flight
    assert not f["complete"]
    assert "L3" in f["failed_vehicles"], f["failed_vehicles"]
    assert f["failed_vehicles"]["L3"].startswith("telemetry stale"), f["failed_vehicles"]
    (why,) = [d for d in f["degraded"] if " aborted: " in d]
    assert why.startswith("acquire aborted: ") and "L3 (telemetry stale" in why
    assert "transit" not in [e["event"] for e in _events(res)]


# ---------------------------------------------------------------- commands under loss
def test_command_retries_grow_with_the_links_loss():
    from chua_mission.mavlink.command import COMMAND_MAX_RETRIES, COMMAND_RETRIES, retries_for

    assert retries_for(0.0) == COMMAND_RETRIES == 5
    assert retries_for(0.3) == 20  # 0.51^21 < 1e-6: (1 - 0.3)^2 answered per attempt
    assert retries_for(0.1) > COMMAND_RETRIES
    assert retries_for(0.6) == retries_for(1.0) == COMMAND_MAX_RETRIES


def test_the_downlinks_loss_is_measured_from_the_frame_sequence():
    from chua_mission.flight.vehicle.link import VehicleLink

    link = VehicleLink("L1", "udpout:127.0.0.1:14550", 1)
    for seq in range(0, 200):
        if seq % 4 != 0:  # one frame in four lost
            link._sequence(1, seq & 0xFF)
    link._sequence(1, 100)  # a late one: counts nothing
    assert abs(link.measured_loss() - 0.25) < 0.01


@pytest.mark.slow
async def test_30_percent_loss_on_every_command_gets_through_connect(tmp_path):
    # the emulator loses 30 % of every datagram both ways (commands and their ACKs too) while
    # the flight connects and uploads; the flight declares loss=30%, so every command gets
    # retries_for(0.3) resends: it gets through (with the protocol's 5 it was refused at
    # connect on PX4 SIH), then flies 30 % burst loss on its setpoints and completes or holds
    from dataclasses import replace

    from chua_mission.emulator.config import FaultConfig

    def lossy(cfgs):
        return [replace(c, faults=FaultConfig(link_loss=0.3)) for c in cfgs]

    dropped = {}

    async def during(emu, runner):
        import asyncio

        while runner.phase in ("connect", "upload"):
            await asyncio.sleep(0.01)
        for v in emu.vehicles:  # from the takeoff on, the declared burst loss only
            dropped[v.system_id] = v.stats.dropped_in + v.stats.dropped_out
            v._loss = 0.0
        await asyncio.Event().wait()

    res = await run_demo(load_mission(THREE), log_dir=tmp_path / "loss30", T=4.0, ideal=False,
                         configure=lossy, during=during,
                         impair=parse_impair("loss=30%,burst=4,seed=1"))
    f = res.flight
    assert f["error"] is None, f["error"]  # not refused
    assert dropped and all(n > 0 for n in dropped.values()), dropped
    assert f["complete"] or f["degraded"]
    assert not any("divergence" in d for d in f["degraded"]), f["degraded"]
    print(f"30 % loss through connect: complete {f['complete']}, degraded {f['degraded']}, "
          f"dropped while connecting {dropped}")
