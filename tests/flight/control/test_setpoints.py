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


def _arrays_reference(o, P, V, CMD, ms, skip, carried, tracker, dt):
    """What Outputs ``o`` must send, by whole-array numpy and frames.enu_to_ned (the
    station's arrays path before the per-agent floats): (args, kwargs) per agent sent."""
    from chua_mission.flight.control.altitude import climb_acceleration, climb_velocity
    from chua_mission.flight.control.latency import lead_targets
    from chua_mission.flight.vehicle import commands as cmd
    from chua_mission.mavlink import frames
    from chua_mission.mavlink.offboard import MASK_POS_VEL, MASK_POS_VEL_ACC

    n, nl, alt = o.n, o.nl, o.alt
    ff, drag, offs = np.array(o.ff, dtype=bool), np.array(o.drag), np.array(o.origins)
    Vc = V[:, :2] if carried is None or not o.compensated else carried
    ez = alt - P[:, 2]
    SP = np.empty((n, 3))
    SP[:, :2] = CMD
    if drag.any():
        SP[nl:, :2] += drag[:, None] * Vc[nl:]
    SP[:nl, 2] = climb_velocity(ez[:nl])
    SP[nl:, 2] = climb_acceleration(ez[nl:], V[nl:, 2])
    SPN = frames.enu_to_ned(SP).tolist()
    VT = np.empty((n - nl, 3))
    VT[:, :2] = Vc[nl:] + CMD[nl:] * o.period
    VT[:, 2] = climb_velocity(ez[nl:])
    VTN = frames.enu_to_ned(VT).tolist()
    if tracker is not None:
        XT, WT = tracker.step(P[:, :2], V[:, :2], CMD, dt)
        XT, WT = lead_targets(XT, WT, CMD[nl:], nl, o.lead_s)
        PT = np.empty((n, 3))
        PT[:, :2] = XT - offs[:, :2]
        PT[:, 2] = alt - offs[:, 2]
        PTN = frames.enu_to_ned(PT).tolist()
        WT3, AT3 = np.zeros((n, 3)), np.zeros((n, 3))
        WT3[:, :2] = WT
        AT3[nl:, :2] = CMD[nl:]
        WTN, ATN = frames.enu_to_ned(WT3).tolist(), frames.enu_to_ned(AT3).tolist()
    out = []
    for j in range(n):
        if skip is not None and skip[j]:
            continue
        if o.trk[j]:
            kw = {"pos": PTN[j], "vel": WTN[j]} | ({} if j < nl else {"acc": ATN[j]})
            out.append(((ms, MASK_POS_VEL if j < nl else MASK_POS_VEL_ACC), kw))
        elif j < nl:
            out.append(((ms, cmd.MASK_VELOCITY), {"vel": SPN[j]}))
        elif ff[j - nl]:
            out.append(((ms, cmd.MASK_VELOCITY_ACCELERATION),
                        {"vel": VTN[j - nl], "acc": SPN[j]}))
        else:
            out.append(((ms, cmd.MASK_ACCELERATION), {"acc": SPN[j]}))
    return out


def test_setpoints_are_the_arrays_rule_to_the_last_bit_for_one_agent_and_for_thirty():
    # Outputs.send works one agent at a time in plain floats, for an agent's own vehicle
    # and the station's fleet alike; every number it sends must be the whole-array
    # numpy's (the same operations on the same numbers), -0.0 included (repr)
    from types import SimpleNamespace

    from chua_mission.flight.control.setpoints import Outputs
    from chua_mission.flight.control.tracking import Tracking

    rng = np.random.default_rng(5)
    names = ("emulated-ideal", "px4-multicopter", "px4-sih", "arducopter-sitl", "tracking")
    profiles = {x: resolve_profile(x) for x in names[:-1]}
    profiles["tracking"] = dataclasses.replace(profiles["px4-sih"], setpoints="tracking")
    seen, sent = set(), 0
    for case in range(100):
        n = (1, 1, 2, 5, 30)[case % 5]
        ids = [f"A{j}" for j in range(n)]
        if n == 1:  # every profile as a leader and as a follower
            nl, pick = case // 25 % 2, [names[case // 5 % len(names)]]
        else:  # a mixed fleet or one profile for all
            nl = int(rng.integers(0, n + 1))
            pick = [names[int(rng.integers(len(names)))] for _ in ids] if case % 3 else \
                [names[case // 3 % len(names)]] * n
        spec = {a: SimpleNamespace(profile=profiles[x]) for a, x in zip(ids, pick, strict=True)}
        compensated, lead_s = bool(case % 2), (0.0, 0.04)[case // 2 % 2]
        offs = rng.normal(size=(n, 3)) * 50.0
        out = Outputs(ids, nl, spec, offs, 5.0, 0.02, compensated, lead_s)
        tracker = Tracking(nl, 0.02) if out.tracker is not None else None
        last = None
        for k in range(10):
            P, V = rng.normal(size=(n, 3)) * 20.0, rng.normal(size=(n, 3))
            CMD, C = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
            if k % 7 == 3:
                CMD[rng.integers(n)] = (0.0, -0.0)
            skip = None if k % 4 else (rng.random(n) < 0.2).tolist()
            now = None if case % 4 < 2 else 10.0 + 0.021 * k
            dt = None if now is None or last is None else now - last
            last = now
            want = _arrays_reference(out, P, V, CMD, 7, skip, C, tracker, dt)
            got = []
            out.send([_Recorder(got) for _ in ids], P, V, CMD, 7, skip, C, now)
            assert repr(got) == repr(want), (case, k)
            sent += len(got)
            seen |= {(n == 1, kind) for kind in out.kinds}
    assert sent > 7000
    kinds = {"velocity", "acceleration", "velocity+acceleration", "position+velocity",
             "position+velocity+acceleration"}
    assert seen == {(one, kind) for one in (True, False) for kind in kinds}
