"""Flying through a radio's delay on the vehicle link (``[flight] link_delay_s``,
flight/control/latency.py): the tracking targets sent ahead over the delay and, in real time,
each sample predicted over its age; off (0), nothing changes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chua_mission.demo import run_demo
from chua_mission.flight.control.agents import Leader, extrapolated
from chua_mission.flight.control.latency import lead_targets, predict_own, telemetry_ages
from chua_mission.flight.control.records import LeaderRelations, ReceivedRate
from chua_mission.flight.log import formation_rms, read_trajectory
from chua_mission.mavlink.impair import parse_impair
from chua_mission.mission import load_mission

THREE = Path(__file__).parents[2] / "missions" / "sitl" / "3L-40m.toml"  # flyable on px4-sih
RADIO = "loss=10%,burst=4,delay=40ms,jitter=20ms,seed=1"


def test_targets_are_sent_where_the_virtual_state_is_on_arrival():
    X = np.array([[1.0, 2.0], [3.0, 4.0]])
    W = np.array([[2.0, 0.0], [1.0, -1.0]])
    A = np.array([[0.0, 4.0]])
    Xd, Wd = lead_targets(X, W, A, 1, 0.05)
    assert np.allclose(Xd, [[1.1, 2.0], [3.05, 4.0 - 0.05 + 0.5 * 4.0 * 0.05 ** 2]])
    assert np.allclose(Wd, [[2.0, 0.0], [1.0, -1.0 + 4.0 * 0.05]])
    assert lead_targets(X, W, A, 1, 0.0) == (X, W)  # off: the very arrays, the paper's


def test_a_sample_is_predicted_over_the_link_delay_and_its_wait():
    ages = telemetry_ages([10.0, 10.02], 10.03, 0.04)
    assert np.allclose(ages, [0.07, 0.05])
    P = np.array([[0.0, 0.0, 5.0], [1.0, 1.0, 5.0]])
    V = np.array([[2.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    assert np.allclose(predict_own(P, V, ages), [[0.14, 0.0, 5.0], [1.0, 0.95, 5.0]])


def test_a_late_rate_is_extrapolated_to_the_period_and_an_own_one_is_not():
    a = ReceivedRate(1.0, 10, 0.20, 0.20)
    b = ReceivedRate(1.2, 11, 0.22, 0.25)
    assert extrapolated(b, a, 0.26, 0.5) == pytest.approx(1.2 + 10.0 * 0.04)
    assert extrapolated(b, a, 0.22, 0.5) == 1.2  # the period's own rate: as it came
    assert extrapolated(b, None, 0.26, 0.5) == 1.2  # no slope yet
    assert extrapolated(b, a, 9.0, 0.1) == pytest.approx(1.2 + 10.0 * 0.1)  # at most horizon
    assert extrapolated(ReceivedRate(0.1, 12, 0.24, 0.3), b, 0.3, 0.5) == 0.0  # never < 0
    rel = LeaderRelations({"L1": np.zeros(2)})
    for extrapolate, sdot in ((False, 1.2), (True, 1.2 + 10.0 * 0.04)):
        lead = Leader("L2", np.array([1.0, 0.0]), {"L1": np.zeros(2)}, {"L1": 1.0}, 0.5, 0.5,
                      extrapolate)
        lead.receive(a)
        lead.receive(b)
        assert lead.step(0.26, rel).sdot_applied == pytest.approx(sdot)


async def _rms(tmp_path: Path, name: str, text: str, spec: str | None) -> tuple[float, dict]:
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    res = await run_demo(load_mission(path), log_dir=tmp_path / name, T=12.0, ideal=False,
                         profile="px4-sih", impair=None if spec is None else parse_impair(spec))
    return formation_rms(read_trajectory(Path(res.log_dir) / "trajectory.csv")), res.flight


@pytest.mark.slow
async def test_px4_leaders_lead_their_targets_over_a_late_radio(tmp_path):
    # lockstep over 10 % loss in bursts of 4 and 40 +- 20 ms on every setpoint and on leader
    # 1's rate: PX4 SIH's leaders track position targets that arrive one delay late, and
    # leaders 2 and 3 apply a rate 2-3 periods old; targets sent ahead over the delay and the
    # rate extrapolated to the period, their formation error comes nearer the clean flight's
    # (measured: docs/emulator.md)
    text = THREE.read_text()
    assert "[flight]\n" in text
    ahead = text.replace("[flight]\n", "[flight]\nlink_delay_s = 0.04\nextrapolate_rate = true\n")
    clean, _ = await _rms(tmp_path, "clean", text, None)
    late, f_late = await _rms(tmp_path, "late", text, RADIO)
    led, f_led = await _rms(tmp_path, "led", ahead, RADIO)
    print(f"clean {clean:.4f} m, impaired {late:.4f} m ({late / clean:.3f}), "
          f"targets ahead {led:.4f} m ({led / clean:.3f})")
    assert f_late["complete"] and f_led["complete"], (f_late.get("error"), f_late["degraded"])
    assert clean < led < late
    assert (led - clean) < 0.8 * (late - clean)
