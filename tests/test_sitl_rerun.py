"""The SITL tests' one rerun: a test whose flight logs hold PX4 SIH's words for a simulated
sensor stall runs once more; any other failure fails at once. Checked end to end in a child
pytest with tests/sitl/conftest.py's own hook and pytest-rerunfailures, on tests that fail the
way the SITL tests do (an assertion whose message is a tuple pytest shortens to a line)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CONFTEST = f'''
import importlib.util
spec = importlib.util.spec_from_file_location("sitl_conftest",
                                              {str(ROOT / "tests" / "sitl" / "conftest.py")!r})
sitl = importlib.util.module_from_spec(spec)
spec.loader.exec_module(sitl)
pytest_runtest_call = sitl.pytest_runtest_call
RERUN_ON = sitl.RERUN_ON
'''

TESTS = '''
import json
import pytest
from conftest import RERUN_ON

STALL = ("L1 (system 1): failsafe during the takeoff (HEARTBEAT system_status "
         "MAV_STATE_CRITICAL; it said: Preflight Fail: No valid data from Compass 0; "
         "Preflight Fail: Battery unhealthy; Failsafe activated)")


def _flown(tmp_path, error, counter, every=False):
    runs = tmp_path.parent.parent / counter
    n = int(runs.read_text()) + 1 if runs.exists() else 1
    runs.write_text(str(n))
    (tmp_path / "log").mkdir()
    said = error if n == 1 or every else None
    (tmp_path / "log" / "summary.json").write_text(json.dumps({"error": said}))
    return n


@pytest.mark.flaky(reruns=1, only_rerun=RERUN_ON)
def test_stalled_once(tmp_path):
    n = _flown(tmp_path, STALL, "stalled")
    assert n > 1, (["connected"] * 10, "x" * 3000)


@pytest.mark.flaky(reruns=1, only_rerun=RERUN_ON)
def test_stalled_twice(tmp_path):
    n = _flown(tmp_path, STALL, "twice", every=True)
    assert n > 2, (["connected"] * 10, "x" * 3000)


@pytest.mark.flaky(reruns=1, only_rerun=RERUN_ON)
def test_ours(tmp_path):
    n = _flown(tmp_path, "F3 diverged: formation error 12.0 m over 4.0 m", "ours")
    assert n > 1, (["connected"] * 10, "x" * 3000)
'''


def test_a_sensor_stall_reruns_once_and_a_failure_of_ours_does_not(tmp_path):
    (tmp_path / "conftest.py").write_text(CONFTEST)
    (tmp_path / "test_flights.py").write_text(TESTS)
    r = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-p",
                        "no:xdist", "-o", "addopts=", "-rA", "--basetemp",
                        str(tmp_path / "base"), str(tmp_path / "test_flights.py")],
                       capture_output=True, text=True, timeout=120, cwd=tmp_path)
    out = r.stdout + r.stderr
    assert "2 failed, 1 passed, 2 rerun" in out, out
    assert "PASSED test_flights.py::test_stalled_once" in out, out
    assert "FAILED test_flights.py::test_ours - AssertionError" in out, out
    # a second stall fails, naming it and the log that said it
    assert "FAILED test_flights.py::test_stalled_twice - " in out, out
    assert ("SimulatedSensorStall: the autopilot's simulated sensors stalled "
            "(log/summary.json: No valid data from Compass 0)") in out, out
