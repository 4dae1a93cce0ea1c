"""Tracking setpoints: the laws' commands integrated into position targets."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from chua_mission.demo import run_demo
from chua_mission.flight.control.tracking import Tracking
from chua_mission.flight.log import read_trajectory
from chua_mission.mission import load_mission
from chua_mission.profiles import resolve_profile

ROOT = Path(__file__).resolve().parents[3]


def test_tracking_integrates_leader_velocity_and_follower_acceleration_exactly():
    tr = Tracking(nl=1, period=0.1)
    P = np.array([[0.0, 0.0], [5.0, 0.0]])
    V = np.array([[0.0, 0.0], [1.0, 0.0]])
    CMD = np.array([[2.0, 0.0], [0.0, 1.0]])  # leader 2 m/s east, follower 1 m/s^2 north
    x, w = tr.step(P, V, CMD)
    assert np.allclose(x[0], [0.2, 0.0]) and np.allclose(w[0], [2.0, 0.0])
    assert np.allclose(x[1], [5.0 + 0.1, 0.5 * 0.01]) and np.allclose(w[1], [1.0, 0.1])
    x, w = tr.step(P, V, CMD)  # integrates its own state, not the measured one
    assert np.allclose(x[0], [0.4, 0.0])
    assert np.allclose(x[1], [5.0 + 0.1 + 0.1, 0.005 + 0.1 * 0.1 + 0.005])


def test_tracking_integrates_over_the_time_since_the_last_step_when_given():
    # real time: a period stretched by late telemetry (33 ms instead of 20) moves the targets
    # as far as the commands say, not one nominal period
    tr = Tracking(nl=1, period=0.02)
    P = np.zeros((2, 2))
    V = np.zeros((2, 2))
    CMD = np.array([[1.5, 0.0], [0.0, 2.0]])
    x, w = tr.step(P, V, CMD, 0.033)
    assert np.allclose(x[0], [1.5 * 0.033, 0.0])
    assert np.allclose(x[1], [0.0, 0.5 * 2.0 * 0.033**2]) and np.allclose(w[1], [0.0, 0.066])
    x, _ = tr.step(P, V, CMD, -0.01)  # a clock that went back moves nothing
    assert np.allclose(x[0], [1.5 * 0.033, 0.0])
    x, _ = tr.step(P, V, CMD)  # no dt: one period
    assert np.allclose(x[0], [1.5 * 0.053, 0.0])


def test_outputs_advance_the_targets_by_the_flight_time_between_sends():
    from types import SimpleNamespace

    from chua_mission.flight.control.setpoints import Outputs

    prof = resolve_profile("px4-sih")
    assert prof.setpoints in ("tracking", "tracking-leaders")  # leaders tracked
    spec = {"L1": SimpleNamespace(profile=prof)}
    sent = []
    link = SimpleNamespace(send_setpoint=lambda ms, mask, **kw: sent.append(kw["pos"]))
    out = Outputs(["L1"], 1, spec, np.zeros((1, 3)), 10.0, 0.02)
    P = np.array([[0.0, 0.0, 10.0]])
    V = np.zeros((1, 3))
    CMD = np.array([[0.0, 1.0]])  # 1 m/s north
    for now in (5.0, 5.05, 5.08):  # the first send: one period; then the elapsed time
        out.send([link], P, V, CMD, int(now * 1000), now=now)
    north = [p[0] for p in sent]
    assert np.allclose(north, [0.02, 0.07, 0.10])
    lock = Outputs(["L1"], 1, spec, np.zeros((1, 3)), 10.0, 0.02)
    sent.clear()
    for ms in (5000, 5050, 5080):  # lockstep (now=None): one period per send
        lock.send([link], P, V, CMD, ms)
    assert np.allclose([p[0] for p in sent], [0.02, 0.04, 0.06])


def test_tracking_targets_stay_within_reach_of_the_measured_state():
    tr = Tracking(nl=1, period=1.0, max_lead_m=2.0, max_lead_m_s=1.5)
    P = np.zeros((2, 2))
    V = np.zeros((2, 2))
    for _ in range(10):  # the vehicles never move: the targets must not run away
        x, w = tr.step(P, V, np.array([[5.0, 0.0], [3.0, 0.0]]))
    assert np.hypot(*x[0]) <= 2.0 + 1e-12 and np.hypot(*x[1]) <= 2.0 + 1e-12
    assert np.hypot(*w[1]) <= 1.5 + 1e-12


@pytest.mark.slow
async def test_tracking_leaders_remove_px4_sih_s_velocity_deficit(tmp_path):
    """On the emulator flying PX4 SIH's identified loop (steady-state gain 0.78), velocity
    setpoints leave the leaders metres behind their slots; position + velocity targets do not."""
    m = load_mission(ROOT / "missions" / "sitl" / "3L-40m.toml")
    base = resolve_profile("px4-sih")
    worst = {}
    for mode in ("paper", "tracking-leaders"):
        prof = dataclasses.replace(base, setpoints=mode)
        res = await run_demo(m, log_dir=tmp_path / mode, T=30.0, ideal=False, profile=prof,
                             check=False)
        rows = read_trajectory(Path(res.log_dir) / "trajectory.csv")
        err = [np.hypot(float(r["ex"]), float(r["ey"])) for r in rows]
        kinds = {r["setpoint_type"] for r in rows}
        assert kinds == ({"velocity"} if mode == "paper" else {"position+velocity"})
        worst[mode] = max(err)
    assert worst["paper"] > 1.0, worst
    assert worst["tracking-leaders"] < 0.5 * worst["paper"], worst


class _Recorder:
    def __init__(self, calls: list) -> None:
        self.calls = calls

    def send_setpoint(self, *a, **k) -> None:
        self.calls.append((a, k))


def test_one_agent_setpoint_is_the_arrays_path_to_the_last_bit():
    # an agent sends its own vehicle's setpoint in plain floats (Outputs._send_one); the
    # same agent as row 0 of a two-agent Outputs goes through the arrays: the same numbers
    from types import SimpleNamespace

    from chua_mission.flight.control.setpoints import Outputs

    rng = np.random.default_rng(5)
    cases = 0
    for name in ("emulated-ideal", "px4-multicopter", "px4-sih"):
        prof = resolve_profile(name)
        for leader in (True, False):
            if leader and prof.setpoints in ("tracking", "tracking-leaders"):
                continue  # tracked: the arrays' path for every agent count
            if not leader and prof.setpoints == "tracking":
                continue
            for compensated in (False, True):
                spec = {"A": SimpleNamespace(profile=prof), "B": SimpleNamespace(profile=prof)}
                nl = 1 if leader else 0
                offs = rng.normal(size=(2, 3))
                one = Outputs(["A"], nl, spec, offs[:1], 5.0, 0.02, compensated)
                two = Outputs(["A", "B"], 2 * nl, spec, offs, 5.0, 0.02, compensated)
                assert one.kinds[0] == two.kinds[0]
                for _ in range(50):
                    P, V, CMD = rng.normal(size=(2, 3)), rng.normal(size=(2, 3)), \
                        rng.normal(size=(2, 2))
                    C = rng.normal(size=(2, 2))
                    got, want = [], []
                    one.send([_Recorder(got)], P[:1], V[:1], CMD[:1], 7, carried=C[:1])
                    two.send([_Recorder(want), _Recorder([])], P, V, CMD, 7, carried=C)
                    assert len(got) == 1 and repr(got) == repr(want)  # repr: -0.0 too
                    cases += 1
    assert cases == 50 * 2 * 5  # emulated-ideal 2 + 2, px4-multicopter 2 + 2, px4-sih 2
