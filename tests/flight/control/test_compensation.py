"""Delay-compensated laws in flights (flight/control/compensation.py): the runner's and an agent's
predictor feed the paper's laws the states predicted over the delay."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from chua_mission.demo import run_demo
from chua_mission.flight.control.compensation import AgentLookahead, horizon_s, lookahead
from chua_mission.flight.log import read_trajectory
from chua_mission.flight.settings import load_flight_settings
from chua_mission.flight.swarm.neighbours import Neighbourhood
from chua_mission.flight.swarm.wire import ReceivedState
from chua_mission.mission import load_mission
from chua_mission.model.layout import SwarmLayout
from chua_mission.profiles import resolve_profile

HERE = Path(__file__).resolve().parents[1]  # tests/flight: small.toml and the shared helpers


class _Agent:
    def __init__(self, name: str) -> None:
        self.profile = resolve_profile(name)


def _state(agent: str, seq: int, cmd, vel=(0.0, 0.0)) -> ReceivedState:
    return ReceivedState(agent, seq, seq * 0.02, np.zeros(2), 5.0, np.array(vel, float),
                         np.array(cmd, float), float("nan"), 0, 0.0)


def test_the_flag_is_off_by_default_and_read_from_the_flight_table():
    m = load_mission(HERE / "small.toml")
    assert load_flight_settings(m).delay_compensation is False
    assert load_flight_settings(m, delay_compensation=True).delay_compensation is True


def test_the_horizon_is_the_checks_delay_and_each_profile_has_its_model():
    ac, px = resolve_profile("arducopter-sitl"), resolve_profile("px4-sih")
    assert horizon_s(ac, 50.0) == pytest.approx(0.02 + 0.02 + 0.16)
    assert horizon_s(px, 50.0) == pytest.approx(0.02 + 0.02 + 0.20)
    spec = {"L1": _Agent("arducopter-sitl"), "F1.1": _Agent("px4-sih")}
    look = lookahead(["L1", "F1.1"], {"L1"}, spec, 50.0)
    r = px.response
    # velocity one period ahead carrying the predicted velocity and the drag: where the
    # prediction holds, a double integrator of gain k h + g_ff
    assert look.model.gain[1] == pytest.approx(r.velocity_loop_gain * 0.02
                                               + r.acceleration_ff_gain)
    assert look.model.lam[1] == 0.0 and look.model.vgain[1] == 0.0
    assert look.model.lam[0] == pytest.approx(ac.response.velocity_loop_gain)  # reaches it
    assert list(look.horizon_s) == pytest.approx([0.2, 0.24])


def test_an_agent_predicts_its_neighbours_from_the_commands_their_states_carried():
    m = load_mission(HERE / "small.toml")
    lay = SwarmLayout.from_matrices(m.leader_graph.adjacency(), m.follower_graph.adjacency(),
                                    m.gamma_array)
    hood = Neighbourhood(lay, "F1.2", lockstep=True)
    assert hood.nbrs == ["F1.1"]
    for seq in range(0, 6):  # state seq carries the command of period seq - 1
        hood.keep(_state("F1.1", seq, (float("nan"), 0.0) if seq == 0 else (seq - 1, 0.0),
                         vel=(10.0 * seq, 0.0)))
    u, v = hood.commands("F1.1", 5, 4)
    assert u[:, 0].tolist() == [4.0, 3.0, 2.0, 1.0]  # newest first
    assert v[:, 0].tolist() == [40.0, 30.0, 20.0, 10.0]  # at the samples they were computed on
    u0, _ = hood.commands("F1.1", 1, 3)
    assert u0[:, 0].tolist() == [0.0, 0.0, 0.0]  # NaN (no command yet) and unheard: held

    spec = {a: _Agent("arducopter-sitl") for a in lay.agents}
    agent = AgentLookahead("F1.2", hood.nbrs, set(lay.leaders), spec, 50.0)
    pos = {"F1.2": np.zeros(2), "F1.1": np.zeros(2)}
    vel = {"F1.2": np.zeros(2), "F1.1": np.zeros(2)}
    pp, _ = agent.predict(pos, vel, hood, {"F1.1": 5})
    assert pp["F1.1"][0] > 0.0 and pp["F1.2"][0] == 0.0  # the neighbour accelerated, we did not
    agent.sent(np.array([1.0, 0.0]))
    pp2, _ = agent.predict(pos, vel, hood, {"F1.1": 5})
    assert pp2["F1.2"][0] > 0.0 and pp2["F1.1"][0] == pytest.approx(pp["F1.1"][0])


def _positions(log_dir) -> list[tuple]:
    return sorted((r["t"], r["agent"], r["x"], r["y"], r["vx"], r["vy"])
                  for r in read_trajectory(Path(log_dir) / "trajectory.csv"))


def _aborted(log_dir) -> bool:
    return any(json.loads(x)["event"] == "abort"
               for x in (Path(log_dir) / "events.jsonl").read_text().splitlines() if x)


def _followers_rms(log_dir) -> float:
    rows = [r for r in read_trajectory(Path(log_dir) / "trajectory.csv")
            if r["agent"].startswith("F")]
    e = np.array([np.hypot(float(r["ex"]), float(r["ey"])) for r in rows])
    return float(np.sqrt(np.mean(e * e)))


@pytest.mark.parametrize("profile", ["arducopter-sitl", "px4-sih"])
@pytest.mark.slow
async def test_on_the_emulated_identified_loops_the_compensated_laws_fly_half_the_paper_gains(
        tmp_path, profile):
    """The small mission at half the paper's gains behind an identified loop (arducopter-sitl:
    0.2 s from a sample to its effect, follower loop radius 1.05 with the sampled states, 0.98
    with the predicted ones, 0.983 with the predictor's model 20 % off; px4-sih: 0.24 s, its
    followers' setpoints then carrying their predicted velocity and drag): the paper's laws
    on the sampled states diverge (the guard aborts the transit, or the followers fly far
    wider); fed the predicted states they fly it."""
    base = load_mission(HERE / "small.toml")
    m = base.replace(gains=replace(base.gains, k_s=4.0, c_s=4.0, k_p=10.0, c_p=10.0))
    # the identified loop without the estimate's random wander: runs repeat to the digit
    prof = replace(resolve_profile(profile), estimate_wander_m=0.0)
    on = replace(load_flight_settings(m), delay_compensation=True)
    res = await run_demo(m, trial=2, log_dir=tmp_path / "on", T=14.0, ideal=False,
                         profile=prof, settings=on)
    # (forced: the check fails this variant of the mission on other counts, so the flight
    # never calls itself complete; what matters here is that the loop holds)
    assert not res.flight["failed_vehicles"] and not _aborted(res.log_dir)
    rms_on = _followers_rms(res.log_dir)
    print(profile, "followers RMS", rms_on)
    assert rms_on < 0.8, rms_on
    # one agent per vehicle (lockstep): each predicts its neighbours from the commands their
    # CHUA_STATE carried, and flies what the centralised runner flew, to the last digit
    dist = await run_demo(m, trial=2, log_dir=tmp_path / "dist", T=14.0, ideal=False,
                          profile=prof, settings=on, distributed="tasks")
    assert not dist.flight["failed_vehicles"], dist.flight["degraded"]
    assert _positions(dist.log_dir) == _positions(res.log_dir)
    off = await run_demo(m, trial=2, log_dir=tmp_path / "off", T=14.0, ideal=False,
                         profile=prof)
    print(profile, "off:", _aborted(off.log_dir), _followers_rms(off.log_dir))
    assert _aborted(off.log_dir) or _followers_rms(off.log_dir) > 2 * rms_on


class _Link:
    def __init__(self) -> None:
        self.sent: list[dict] = []

    def send_setpoint(self, ms, mask, **kw) -> None:
        self.sent.append(kw)


@pytest.mark.parametrize("compensated", [False, True])
def test_a_compensated_followers_setpoint_carries_its_predicted_velocity_and_drag(compensated):
    """PX4 SIH's followers fly the velocity one period ahead with the acceleration as
    feedforward: compensated, from the predicted velocity v^ (v^ + h a) with the identified
    drag at v^ in the acceleration (a + c / g_ff v^); off, the paper's (v_s + h a, a)."""
    from chua_mission.flight.control.setpoints import Outputs
    from chua_mission.mavlink import frames

    spec = {"L1": _Agent("px4-sih"), "F1.1": _Agent("px4-sih")}
    out = Outputs(["L1", "F1.1"], 1, spec, np.zeros((2, 3)), 10.0, 0.02, compensated)
    links = [_Link(), _Link()]
    P = np.array([[0.0, 0.0, 10.0], [3.0, 0.0, 10.0]])
    V = np.array([[1.0, 0.0, 0.0], [1.0, 0.5, 0.0]])
    CMD = np.array([[1.0, 0.0], [0.4, -0.2]])
    Vhat = np.array([[1.1, 0.0], [1.3, 0.6]])
    out.send(links, P, V, CMD, 0, carried=Vhat)
    got = links[1].sent[0]
    vel, acc = frames.ned_to_enu(np.array(got["vel"])), frames.ned_to_enu(np.array(got["acc"]))
    r = spec["F1.1"].profile.response
    vc = Vhat[1] if compensated else V[1, :2]
    d = r.drag_per_s / r.acceleration_ff_gain if compensated else 0.0
    assert vel[:2] == pytest.approx(vc + 0.02 * CMD[1])
    assert acc[:2] == pytest.approx(CMD[1] + d * vc)
    # arducopter-sitl: acceleration setpoints and no identified drag, the same either way
    ac = {"L1": _Agent("arducopter-sitl"), "F1.1": _Agent("arducopter-sitl")}
    lk = [_Link(), _Link()]
    Outputs(["L1", "F1.1"], 1, ac, np.zeros((2, 3)), 10.0, 0.02, compensated).send(
        lk, P, V, CMD, 0, carried=Vhat)
    assert frames.ned_to_enu(np.array(lk[1].sent[0]["acc"]))[:2] == pytest.approx(CMD[1])
