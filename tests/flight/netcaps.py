"""What this machine's loopback interface can carry, for tests that must stay on it.

Multicast on loopback needs the interface's MULTICAST flag, which most hosts' ``lo`` lacks and
which a test must not set on the host. Where it is missing, :func:`multicast_here` runs the
test again in a network namespace of its own (``unshare -n``, as root): a fresh loopback that
the test brings up with MULTICAST, nothing else in it, gone when the test ends. The outer test
passes or fails with the inner run; only where no namespace can be made is it skipped.
"""

from __future__ import annotations

import asyncio
import fcntl
import os
import shutil
import socket
import struct
import sys
from pathlib import Path

import pytest

IFF_MULTICAST = 0x1000
SIOCGIFFLAGS = 0x8913
NETNS_VAR = "CHUA_TEST_NETNS"  # set inside the namespace: the inner run never delegates again
ROOT = Path(__file__).resolve().parents[2]


def loopback_multicast() -> bool:
    """Does ``lo`` of this process's network namespace carry multicast? (SIOCGIFFLAGS, not
    /sys, which shows the namespace that mounted it.)"""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            ifr = fcntl.ioctl(s.fileno(), SIOCGIFFLAGS, struct.pack("16sH14x", b"lo", 0))
    except OSError:
        return False
    return bool(struct.unpack("16sH14x", ifr)[1] & IFF_MULTICAST)


def _netns_reason() -> str | None:
    """Why no namespace can be made here (None: one can)."""
    if os.environ.get(NETNS_VAR):
        return "inside the test's network namespace, whose loopback has no MULTICAST either"
    if not (shutil.which("unshare") and shutil.which("ip")):
        return "unshare and ip (util-linux, iproute2) are needed to make a network namespace"
    if os.geteuid() != 0:
        return "a network namespace for the test needs root (unshare -n)"
    return None


async def multicast_here(request: pytest.FixtureRequest, timeout_s: float = 600.0) -> bool:
    """True: this loopback carries multicast, run the test here. False: the test ran (and
    passed) in a network namespace of its own; the caller returns. Skips where neither works;
    fails with the inner run's output when it fails."""
    if loopback_multicast():
        return True
    why = _netns_reason()
    if why is not None:
        pytest.skip("the loopback interface of this machine has no MULTICAST flag and " + why)
    script = ("ip link set lo up && ip link set lo multicast on && exec "
              f"{sys.executable} -m pytest -q -p no:cacheprovider -x "
              f"'{request.node.nodeid}'")
    env = dict(os.environ, **{NETNS_VAR: "1"})
    proc = await asyncio.create_subprocess_exec(
        "unshare", "-n", "--", "sh", "-c", script, cwd=ROOT, env=env,
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT)
    try:
        out, _ = await asyncio.wait_for(proc.communicate(), timeout_s)
    except TimeoutError:
        proc.kill()
        await proc.wait()
        pytest.fail(f"{request.node.nodeid} in its network namespace: no result in "
                    f"{timeout_s:g} s")
    text = out.decode(errors="replace")
    if proc.returncode != 0:
        pytest.fail(f"{request.node.nodeid} in its own network namespace (loopback with "
                    f"MULTICAST) exited {proc.returncode}:\n{text[-4000:]}")
    assert " passed" in text, text[-2000:]  # it ran, not skipped inside
    return False
