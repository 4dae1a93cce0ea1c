"""The radio-blackout check (``check --impair``): the Markov chain of
:mod:`chua_mission.check.blackout` against a Monte Carlo of the project's own impairment
(:class:`~chua_mission.mavlink.impair.Impairment`, its seeded streams), the timeout each
profile gives, the row and its limits, and the command line's ``--impair``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from chua_mission.check.blackout import (
    blackout_check,
    link_stop_probability,
    offboard_timeout,
    run_stop_probability,
)
from chua_mission.check.report import Status
from chua_mission.cli import main
from chua_mission.mavlink.impair import Impairment, parse_impair
from chua_mission.mission import load_mission
from chua_mission.profiles import resolve_profile

RATE = 50.0
H = 1.0 / RATE


def _monte_carlo(spec, n: int, timeout: float, links: int) -> float:
    """The share of ``links`` vehicle links (each its own Impairment stream) on which ``n``
    setpoints, one every H s, arrive with a gap of at least ``timeout`` s somewhere."""
    hit = 0
    for link in range(links):
        imp = Impairment(spec, f"vehicle-{link}")
        for i in range(n):
            imp.offer(i, i * H)
        arrivals = []
        while imp.pending:  # in order of arrival, each at its own time
            t = imp.next_due
            arrivals += [t] * len(imp.due(t))
        hit += bool(np.any(np.diff(arrivals) >= timeout))
    return hit / links


def _z(p_mc: float, p: float, links: int) -> float:
    return (p_mc - p) / np.sqrt(p * (1 - p) / links)


@pytest.mark.slow
@pytest.mark.parametrize("text, timeout, n", [
    ("loss=20%,burst=4,delay=40ms,jitter=10ms", 0.31, 500),  # bursts, jitter up to h/2
    ("loss=30%,delay=40ms,jitter=10ms", 0.11, 300),  # independent losses
])
def test_the_chain_is_the_impairments_monte_carlo(text, timeout, n):
    """Jitter within half a period (no datagram overtakes another): the chain is the model,
    within 3 standard deviations of the Monte Carlo's share; a chain one setpoint off (the
    timeout a period shorter) is not."""
    spec, links = parse_impair(text), 600
    p_mc = _monte_carlo(spec, n, timeout, links)
    p = link_stop_probability(spec, RATE, n, timeout)
    assert 0.2 < p < 0.8  # where the share measures it
    assert abs(_z(p_mc, p, links)) < 3.0, (p_mc, p)
    assert abs(_z(p_mc, link_stop_probability(spec, RATE, n, timeout - H), links)) > 3.0


@pytest.mark.slow
def test_with_reordering_jitter_the_chain_errs_high():
    """Jitter over half a period: a datagram before a run may arrive after the run's first
    delivered one and shorten the gap; the chain leaves that out and errs high, by little."""
    spec, links, timeout, n = parse_impair("loss=20%,burst=4,delay=40ms,jitter=30ms"), 600, \
        0.31, 500
    p_mc = _monte_carlo(spec, n, timeout, links)
    p = link_stop_probability(spec, RATE, n, timeout)
    assert p_mc <= p <= 1.2 * p_mc, (p_mc, p)


def test_a_runs_gap_is_its_periods_plus_the_jitter_difference():
    k = np.arange(45, 55)
    # no jitter: a run of k losses is a gap of (k + 1) h; PX4 >= T, ArduCopter > T
    assert list(run_stop_probability(k, H, 0.0, 1.0)) == [0.0] * 4 + [1.0] * 6  # k >= 49
    assert list(run_stop_probability(k, H, 0.0, 1.0, strict=True)) == [0.0] * 5 + [1.0] * 5
    # jitter 20 ms: the ends' delays differ by up to 40 ms, triangular
    q = run_stop_probability(k, H, 0.02, 1.0)
    assert q[k == 46][0] == 0.0 and q[k == 51][0] == 1.0
    assert q[k == 48][0] == pytest.approx(0.5 * (1 - 0.5) ** 2)  # gap 0.98 + 0.04 (U_j - U_i)
    assert q[k == 49][0] == pytest.approx(0.5)
    assert np.all(np.diff(q) >= 0)
    # the constant delay cancels: it shifts both ends of a gap
    spec = parse_impair("loss=10%,burst=4,jitter=20ms,delay=20ms")
    late = parse_impair("loss=10%,burst=4,jitter=20ms,delay=400ms")
    assert link_stop_probability(spec, RATE, 3000, 1.0) == \
        link_stop_probability(late, RATE, 3000, 1.0)


def test_the_timeout_is_the_autopilots_parameter_or_the_profiles():
    px4 = offboard_timeout(resolve_profile("px4-sih"))
    assert (px4.seconds, px4.strict) == (1.0, False) and "COM_OF_LOSS_T" in px4.source
    ap = offboard_timeout(resolve_profile("arducopter-sitl"))
    assert (ap.seconds, ap.strict) == (3.0, True) and "GUID_TIMEOUT" in ap.source
    emu = offboard_timeout(resolve_profile("emulated-ideal"))
    assert emu.seconds == 1.0 and "loss_timeout_s" in emu.source


def test_the_1l9f_mission_on_px4_sih_over_the_lossy_radio():
    """The docs' example (docs/check.md): 10 vehicle links x 60 s at 50 Hz."""
    mission, px4 = load_mission("missions/sitl/1L9F-40m.toml"), resolve_profile("px4-sih")
    radio = parse_impair("loss=10%,burst=4,delay=40ms,jitter=20ms")
    r = blackout_check(mission, px4, RATE, radio)
    assert r.key == "radio_blackout" and r.unit == "%" and r.limit == 10.0
    assert r.status is Status.PASS and 0.03 < r.value < 0.1, r.value
    assert "10 vehicle links x 3000 setpoints" in r.detail
    slow = blackout_check(mission, px4, 30.0, radio)  # a ground station's loop at 30 Hz
    assert slow.status is Status.FAIL and slow.value > 10.0
    assert "raise the timeout" in slow.detail
    warn = blackout_check(mission, px4, 35.0, radio)
    assert warn.status is Status.WARN and 1.0 < warn.value <= 10.0, warn.value
    # ArduCopter's 3 s GUIDED timeout: no such run
    ap = blackout_check(mission, resolve_profile("arducopter-sitl"), RATE, radio)
    assert ap.status is Status.PASS and ap.value < 1e-9
    # a cut window as long as the timeout silences the links for certain
    cut = blackout_check(mission, px4, RATE, parse_impair("cut=F1.3:10s-12s"))
    assert cut.value == 100.0 and cut.status is Status.FAIL and "F1.3" in cut.detail
    assert blackout_check(mission, px4, RATE, parse_impair("cut=10s-10.5s")).value == 0.0


def test_the_cli_takes_impair_and_names_a_bad_one(capsys):
    args = ["check", "missions/sitl/1L9F-40m.toml", "--vehicle", "px4-sih", "--trials", "1"]
    assert main(args + ["--impair", "loss=200%"]) == 2
    err = capsys.readouterr().err
    assert "--impair loss" in err and "200%" in err and "must be in [0%, 100%)" in err
    assert main(args + ["--impair", "loss=10%,burst=4,jitter=20ms"]) == 2
    assert "must not exceed delay" in capsys.readouterr().err


@pytest.mark.slow
def test_check_with_impair_reports_the_row_and_fails_a_flight_it_would_lose(capsys):
    args = ["check", "missions/first-flight-1.toml", "--vehicle", "px4-sih", "--trials", "1",
            "--quiet", "--progress", "off", "--json", "-"]
    assert main(args + ["--impair", "loss=10%,burst=4,delay=40ms,jitter=20ms"]) == 0
    rows = {r["key"]: r for r in json.loads(capsys.readouterr().out)["checks"]}
    assert rows["radio_blackout"]["status"] == "PASS"
    assert main(args + ["--impair", "loss=10%,burst=4,delay=40ms,jitter=20ms",
                        "--rate", "20"]) == 1
    captured = capsys.readouterr()
    rows = {r["key"]: r for r in json.loads(captured.out)["checks"]}
    assert rows["radio_blackout"]["status"] == "FAIL"
    assert "radio blackout" in captured.err  # the verdict names it
    assert main(args) == 0  # without --impair: no such row
    assert "radio_blackout" not in capsys.readouterr().out
