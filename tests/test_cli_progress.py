"""Progress of `check` (run_check's progress callback) and of `fly`'s transit (the runner's
status callback), and the 4-significant-digit formatting of summaries."""

from __future__ import annotations

import io
from pathlib import Path
from types import SimpleNamespace

from chua_mission.check import run_check
from chua_mission.cli import main
from chua_mission.cli.progress import num, qty, transit_bar
from chua_mission.mission import load_mission
from chua_mission.profiles import resolve_profile

ROOT = Path(__file__).resolve().parents[1]
SMALL = ROOT / "tests" / "flight" / "small.toml"


def test_run_check_reports_stages_and_a_rising_fraction_to_one():
    seen: list[tuple[str, float | None]] = []
    run_check(load_mission(SMALL), resolve_profile("px4-multicopter"), trials=2,
              progress=lambda stage, f: seen.append((stage, f)))
    fractions = [f for _, f in seen if f is not None]
    assert fractions[0] == 0.0 and fractions[-1] == 1.0
    assert all(b >= a for a, b in zip(fractions, fractions[1:], strict=False))
    assert len({round(f, 3) for f in fractions}) >= 4  # moves during the runs, not only at ends
    stages = [s for s, _ in seen]
    assert any(s.startswith("ideal run") for s in stages)
    assert any(s.startswith("sampled-data run") for s in stages)


def test_check_progress_bar_draws_on_a_terminal(monkeypatch, capsys):
    drawn = []
    import chua_mission.cli.check as cli_check

    real = cli_check.progress_bar

    def spy(enabled, label):
        drawn.append((enabled, label))
        return real(enabled, label)

    monkeypatch.setattr(cli_check, "progress_bar", spy)
    assert main(["check", str(SMALL), "--vehicle", "emulated-ideal", "--trials", "1",
                 "--quiet", "--progress", "on"]) in (0, 1)
    assert drawn == [(True, "checking small-6 on emulated-ideal")]
    assert main(["check", str(SMALL), "--vehicle", "emulated-ideal", "--trials", "1",
                 "--quiet", "--progress", "off"]) in (0, 1)
    assert drawn[-1][0] is False


def test_transit_bar_shows_mission_time_rate_and_route():
    from rich.console import Console

    out = io.StringIO()
    console = Console(file=out, force_terminal=True, width=120)
    bar, status = transit_bar(console, 20.0, "transit (lockstep)")
    for k in range(5):
        status(SimpleNamespace(t=4.0 * k, rate_now=2.0, progress=0.2 * k, phase="transit"))
    bar.refresh()
    text = out.getvalue()
    bar.stop()
    assert "transit (lockstep)" in text and "sdot = 2.00 m/s" in text and "route" in text
    assert bar.tasks[0].completed == 16.0


def test_transit_bar_draws_nothing_off_a_terminal():
    from rich.console import Console

    out = io.StringIO()
    bar, status = transit_bar(Console(file=out), 10.0, "transit")
    status(SimpleNamespace(t=1.0, rate_now=1.0, progress=0.1, phase="transit"))
    bar.stop()
    assert out.getvalue() == ""


def test_numbers_get_four_significant_digits_and_units():
    assert num(0.2942896969536488) == "0.2943"
    assert qty(0.2942896969536488, "m") == "0.2943 m"
    assert num(63.49) == "63.49" and num(42.44) == "42.44" and num(5.0) == "5.000"
    assert num(13049.6) == "13050" and num(150263.0) == "150300" and num(2.87e-05) == "2.870e-05"
    assert num(None) == "-" and qty(None, "s") == "-" and num(True) == "yes"
    assert num(float("inf")) == "inf" and num(0) == "0"
