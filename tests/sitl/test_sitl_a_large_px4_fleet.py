"""A PX4 SIH fleet beyond 10 instances, started and made ready by `sitl start`'s launcher.

PX4's startup script sends every instance from 10 up to one port (14549, also instance 9's),
so instances 9 and up are reached by sending to their 14580+I from a fixed local port; before,
`sitl start` refused more than 10. This module's name sorts before the other SITL modules: it
runs before their session fleets start PX4 instances 0-2 (PX4 instance numbers are
machine-wide).
"""

from __future__ import annotations

import asyncio

import pytest

from chua_mission import sitl as launcher

pytestmark = pytest.mark.slow
N = 12


def test_twelve_px4_instances_are_ready_on_their_own_ports(sitl_dir, tmp_path):
    run = tmp_path / "px4-12"
    insts = launcher.start(["px4"] * N, run, px4=str(sitl_dir / "px4" / "bin" / "px4"),
                           fresh=True)
    said: list[str] = []
    try:
        assert [i.connection_port for i in insts[9:]] == [15809, 15810, 15811]
        # every instance ready: HEARTBEAT, LOCAL_POSITION_NED, the no-RC parameters echoed
        # (12 instances' unused streams used to drown the echoes), healthy sensors
        asyncio.run(launcher.prepare(insts, timeout_s=150.0, say=said.append))
    finally:
        launcher.stop(run)
    ready = [s for s in said if "ready after" in s]
    assert len(ready) == N, said
    assert any(s.startswith("px4 instance 11 (system 12) ready") for s in ready), said
