"""MAVProxy, the command-line ground station, connects to an emulated vehicle over UDP.

MAVProxy runs as a separate process against an in-process emulated vehicle on 127.0.0.1; the
test reads MAVProxy's own console lines (event-driven, with a timeout) and checks the vehicle
state it changed.
"""

from __future__ import annotations

import asyncio
import sys

import pytest

from chua_mission.emulator.config import VehicleConfig
from chua_mission.emulator.fleet import Fleet

pytest.importorskip(
    "MAVProxy", reason="MAVProxy is not installed: pip install -e '.[test,mavproxy]' (its own "
    "extra, as it brings opencv and vtk; .ci/run installs it)")

EXPECTED = ("Detected vehicle 1:1", "online system 1", "Received", "ARMED")


async def _read_until(proc, wanted: tuple[str, ...], timeout: float) -> list[str]:
    seen: list[str] = []
    missing = list(wanted)

    async def pump() -> None:
        while missing:
            line = await proc.stdout.readline()
            if not line:
                raise AssertionError(f"MAVProxy exited before printing {missing}: {seen[-20:]}")
            text = line.decode(errors="replace").rstrip()
            seen.append(text)
            for w in list(missing):
                if w in text:
                    missing.remove(w)

    try:
        await asyncio.wait_for(pump(), timeout)
    except TimeoutError:
        raise AssertionError(f"MAVProxy never printed {missing}; it printed {seen[-30:]}") from None
    return seen


@pytest.mark.slow
async def test_mavproxy_detects_reads_parameters_lists_mission_and_arms(tmp_path):
    async with Fleet([VehicleConfig(system_id=1)]) as fleet:
        ev = fleet[0]
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "MAVProxy.mavproxy", f"--master={ev.connection_string}",
            "--non-interactive", "--cmd=module unload ftp; param fetch; wp list; arm throttle",
            cwd=tmp_path, stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.STDOUT,
        )
        try:
            lines = await _read_until(proc, EXPECTED, timeout=45.0)
        finally:
            if proc.returncode is None:
                proc.kill()
            await proc.wait()
        received = [ln for ln in lines if ln.startswith("Received") and "parameters" in ln]
        n_params = len(ev.vehicle.params.values)
        assert received and received[0].split()[1] == str(n_params), received
        assert ev.vehicle.armed, "MAVProxy's arm command did not arm the vehicle"
        assert ev.vehicle.counters.commands >= 1
