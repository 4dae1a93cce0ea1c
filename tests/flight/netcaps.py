"""What this machine's loopback interface can carry, for tests that must stay on it."""

from __future__ import annotations

import pytest


def loopback_multicast() -> bool:
    try:
        with open("/sys/class/net/lo/flags") as fh:
            return bool(int(fh.read(), 16) & 0x1000)  # IFF_MULTICAST
    except OSError:
        return False


needs_multicast = pytest.mark.skipif(
    not loopback_multicast(), reason="the loopback interface of this machine has no MULTICAST "
    "flag (ip link set lo multicast on): multicast cannot be tested without leaving loopback")
