"""Real autopilots in SITL: fleets started with `chua-mission sitl` from the binaries in the
folder named by the environment variable CHUA_SITL (``.ci/run`` sets it to ``../shared/sitl``
when that exists). The folder holds ``px4/bin/px4`` (with ``px4/etc``) and
``ardupilot/arducopter`` (with ``copter.parm`` and ``no-fpe.parm``). Without it every test
here is skipped, with a message naming the variable.

One PX4 SIH fleet and one ArduCopter SITL fleet of three each serve the whole session (PX4
instance numbers are machine-wide; ArduCopter takes ~41 s to be ready); the flights run one
after the other on them, each through the real command line. The three ArduCopters' links are
UDP (`sitl start --ardupilot-link udp`: what `--impair` impairs); the larger ArduCopter fleets
of test_sitl_b_*.py keep the launcher's default, TCP.

A failed test leaves its fleet to be started again, fresh, for the next test that asks for it
(a failed flight can leave a vehicle armed, in the air, in failsafe), and whatever it started
in the background is killed after it. PX4 SIH itself fails now and then: an instance's
simulated barometer, magnetometer, GPS and battery stop publishing at arming (their last
samples in its log at the arming time; its ground truth goes on), and it says
``Preflight Fail: No valid data from Baro 0``; `fly` refuses the flight with those words. A test
whose flight logs (under its tmp_path) hold the autopilot's own words for that
(REAL_SENSOR_STALL) fails with SimulatedSensorStall, which runs it once more, on a fresh fleet
(pytest-rerunfailures; the run's summary counts the rerun). A failure of ours fails at once.
The logs are read, not the failure's message: pytest shortens an assertion's message that is
not a string to a line, which the words seldom survive.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
VAR = "CHUA_SITL"


def _sitl_dir() -> Path:
    value = os.environ.get(VAR)
    if not value:
        pytest.skip(f"real-autopilot SITL tests: set {VAR} to a folder with px4/bin/px4 and "
                    "ardupilot/arducopter (e.g. the project's shared/sitl) to run them")
    d = Path(value).expanduser().resolve()
    need = [d / "px4" / "bin" / "px4", d / "ardupilot" / "arducopter"]
    missing = [str(p) for p in need if not p.is_file()]
    if missing:
        pytest.skip(f"{VAR}={value}: missing {', '.join(missing)}")
    return d


# what a refusal says when the autopilot's simulated sensors stalled (PX4 SIH's own words, or
# fly's connect check on the SYS_STATUS bits they leave): the one failure rerun
REAL_SENSOR_STALL = re.compile(r"No valid data from (Baro|Compass|Accel|Gyro|GPS)[^;\"]*"
                               r"|unhealthy sensors[^;\"]*")
RERUN_ON = ["^SimulatedSensorStall: "]  # pytest-rerunfailures' only_rerun: the class's name
_FAILED = pytest.StashKey[bool]()


class SimulatedSensorStall(AssertionError):
    """A test failed on a flight the autopilot refused because its simulated sensors stalled."""


def sensor_stall_in(folder: Path | None) -> str | None:
    """The autopilot's words for a sensor stall in the flight logs under ``folder``
    (summary.json, events.jsonl), or None."""
    if folder is None or not folder.is_dir():
        return None
    for f in sorted([*folder.rglob("summary.json"), *folder.rglob("events.jsonl")]):
        m = REAL_SENSOR_STALL.search(f.read_text(errors="replace"))
        if m:
            return f"{f.relative_to(folder)}: {m.group(0)}"
    return None


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item: pytest.Item):
    """A failure whose logs show a sensor stall is raised again as SimulatedSensorStall (from
    the failure: its report keeps both)."""
    try:
        return (yield)
    except (Exception, pytest.fail.Exception) as e:
        said = sensor_stall_in(getattr(item, "funcargs", {}).get("tmp_path"))
        if said is None or isinstance(e, SimulatedSensorStall):
            raise
        raise SimulatedSensorStall(f"the autopilot's simulated sensors stalled ({said})") from e


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The whole suite's scheduling under pytest-xdist (``-n``, pyproject's addopts): most of
    it waits on wall-clock time (real-time flights over UDP, real autopilots), not on the
    CPU, so it runs in worker processes side by side. The tests here share machine-wide
    resources (PX4 instance numbers, ArduCopter's TCP ports 5760+) and run one after the
    other in their files' name order: one xdist group, which one worker takes whole, in
    order. They are the longest chain, so they go first; the rest fill the other workers.
    Tests marked ``serial`` (real-time flights of many processes that a core busy with SITL
    starves) join the chain after them."""
    here = Path(__file__).resolve().parent
    mine = [i for i in items if here in Path(str(i.path)).parents]
    serial = [i for i in items if i not in mine and i.get_closest_marker("serial")]
    for item in mine + serial:
        item.add_marker(pytest.mark.xdist_group("sitl"))
    for item in mine:
        item.add_marker(pytest.mark.flaky(reruns=1, only_rerun=RERUN_ON))
    chain = set(map(id, mine + serial))
    items[:] = mine + serial + [i for i in items if id(i) not in chain]


@pytest.fixture(scope="session")
def sitl_dir() -> Path:
    return _sitl_dir()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call):
    """Remember on the item that a phase of it failed (the fleets' fixtures read it)."""
    report = yield
    if report.failed:
        item.stash[_FAILED] = True
    return report


class Fleet:
    def __init__(self, kind: str, instances, run_dir: Path) -> None:
        self.kind, self.instances, self.run_dir = kind, instances, run_dir
        self.broken = False  # set by a test that left it unflyable (or by a failure)


def _start(kind: str, n: int, sitl: Path, run_dir: Path, link: str = "tcp") -> Fleet:
    from chua_mission import sitl as launcher

    ap = sitl / "ardupilot"
    insts = launcher.start([kind] * n, run_dir, px4=str(sitl / "px4" / "bin" / "px4"),
                           arducopter=str(ap / "arducopter"),
                           ardupilot_defaults=[str(ap / "copter.parm"), str(ap / "no-fpe.parm")],
                           fresh=True, ardupilot_link=link)
    try:
        from chua_mission.profiles import resolve_profile

        # what `chua-mission sitl start` does: the fleet profiles' [tuning] on every instance
        tuning = {k: resolve_profile(p).tuning for k, p in PROFILES.items()}
        asyncio.run(launcher.prepare(insts, timeout_s=120.0, tuning=tuning))
    except BaseException:
        launcher.stop(run_dir)
        raise
    return Fleet(kind, insts, run_dir)


class _Kept:
    """The package's fleet of one kind: started when a test first asks for it, and again,
    fresh, when the last one is broken."""

    def __init__(self, start) -> None:
        self._start, self.fleet = start, None

    def get(self) -> Fleet:
        if self.fleet is not None and self.fleet.broken:
            print(f"\n{self.fleet.kind} fleet broken by the last test: starting it again")
            self.stop()
        if self.fleet is None:
            self.fleet = self._start()
        return self.fleet

    def stop(self) -> None:
        from chua_mission import sitl as launcher

        if self.fleet is not None:
            launcher.stop(self.fleet.run_dir)
            self.fleet = None


def _fleet_fixture(kind: str, link: str = "tcp"):
    # package scope: stopped after the last test here, not at the session's end (the chain
    # runs first: a session fleet would idle on the CPU under every later test)
    @pytest.fixture(scope="package", name=f"_{kind}_kept")
    def kept(sitl_dir, tmp_path_factory):
        k = _Kept(lambda: _start(kind, 3, sitl_dir, tmp_path_factory.mktemp(f"sitl-{kind}"),
                                 link))
        yield k
        k.stop()

    @pytest.fixture(name=f"{kind}_fleet")
    def fixture(request):
        fleet = request.getfixturevalue(f"_{kind}_kept").get()
        yield fleet
        if request.node.stash.get(_FAILED, False):
            fleet.broken = True

    return kept, fixture


_px4_kept, px4_fleet = _fleet_fixture("px4")
_ardupilot_kept, ardupilot_fleet = _fleet_fixture("ardupilot", "udp")


PROFILES = {"px4": "px4-sih", "ardupilot": "arducopter-sitl"}  # identified on these builds


def fleet_file(path: Path, mission: Path, instances, distributed: bool = False,
               speed: float = 1.0) -> Path:
    from chua_mission import sitl as launcher
    from chua_mission.mission import load_mission

    m = load_mission(mission)
    path.write_text(launcher.fleet_toml(f"test-{m.name}", launcher.mission_agents(m),
                                        list(instances), PROFILES, distributed=distributed,
                                        speed=speed))
    return path


def fly(mission: Path, fleet: Path, log_dir: Path, *extra: str, timeout: float = 400.0,
        background: bool = False):
    argv = [sys.executable, "-m", "chua_mission", "fly", str(mission), "--fleet", str(fleet),
            "--log-dir", str(log_dir), *extra]
    if background:
        return started(subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                        text=True))
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout)


_STARTED: list[subprocess.Popen] = []


def started(p: subprocess.Popen) -> subprocess.Popen:
    """``p``, killed after the test if still running (see _no_orphans)."""
    _STARTED.append(p)
    return p


@pytest.fixture(autouse=True)
def _no_orphans():
    """Whatever a test started in the background and left running (it failed half-way, or
    asserted on one flight of two side by side) is killed after it: it would hold its
    vehicles' ports (ArduCopter's 5760+) under the next test."""
    yield
    for p in _STARTED:
        if p.poll() is None:
            p.kill()
            p.communicate()
    _STARTED.clear()


def summary(log_dir: Path) -> dict:
    return json.loads((log_dir / "summary.json").read_text())


def events(log_dir: Path) -> list[dict]:
    return [json.loads(x) for x in (log_dir / "events.jsonl").read_text().splitlines() if x]


def follower_errors_of_a_checked_flight(proc, log: Path, followers: int) -> list[float]:
    """A flight that must have completed and passed the pre-flight check unforced: every
    follower's formation error |(ex, ey)| over its trajectory rows, m."""
    s = summary(log)
    kinds = [e["event"] for e in events(log)]
    assert proc.returncode == 0 and s["complete"], (kinds, proc.stdout[-3000:])
    checks = [e for e in events(log) if e["event"] == "check"]
    assert checks and all(c["ok"] for c in checks), checks  # not forced: the check passes
    from chua_mission.flight.log import read_trajectory

    errs: dict[str, list[float]] = {}
    for r in read_trajectory(log / "trajectory.csv"):
        if r["agent"].startswith("F"):
            errs.setdefault(r["agent"], []).append(math.hypot(float(r["ex"]), float(r["ey"])))
    assert len(errs) == followers
    return [e for v in errs.values() for e in v]
