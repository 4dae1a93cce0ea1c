"""Which addresses an emulated vehicle answers: fixed push targets and learned peers.

A vehicle sends every frame to each of its push targets (``VehicleConfig.push_to``, like
PX4 SITL's 14540 + i) and to the peers it has learned, each address once (a client that
replies from a push target's port is one address, not two).

Learning rule (unauthenticated traffic must not cut a real client off):

- a peer is learned only from a datagram that carried at least one valid MAVLink frame
  (CRC checked by the framer; with signing, one that passed the signature check), so random
  datagrams from spoofed ports teach nothing;
- at most ``capacity`` peers; a full table takes a new peer only by evicting the least
  recently heard peer that has been silent for ``stale_s`` (s, wall clock); when every peer
  was heard within ``stale_s`` the newcomer is not learned (it is answered once it is a
  peer, i.e. after a stale one leaves), so a flood of valid frames from many ports cannot
  evict a client that keeps talking (MAVLink clients send a HEARTBEAT at least every second);
- push targets are never evicted (they are not in the table).
"""

from __future__ import annotations

Addr = tuple[str, int]

MAX_PEERS = 8
PEER_STALE_S = 5.0  # s without a valid frame after which a peer may be replaced


class PeerTable:
    """Push targets plus learned peers; ``targets`` in send order, each address once."""

    def __init__(self, push_to: tuple[Addr, ...] = (), *, capacity: int = MAX_PEERS,
                 stale_s: float = PEER_STALE_S) -> None:
        if capacity < 1 or not stale_s > 0:
            raise ValueError(f"capacity, stale_s = {capacity}, {stale_s}: must be >= 1, > 0")
        self.push_to = tuple(dict.fromkeys(push_to))
        self.capacity = capacity
        self.stale_s = stale_s
        self.heard: dict[Addr, float] = {}  # learned peer -> wall time last heard
        self.refused = 0  # newcomers not learned because the table was full of live peers
        self.evicted = 0
        self._targets: list[Addr] | None = None
        self._greeted: set[Addr] = set()  # push targets that have answered

    def __contains__(self, addr: Addr) -> bool:
        return addr in self.heard or addr in self.push_to

    def __len__(self) -> int:
        return len(self.heard)

    def __iter__(self):
        return iter(self.heard)

    def heard_from(self, addr: Addr, now: float) -> bool:
        """A valid frame came from ``addr`` at wall time ``now``; True if ``addr`` is a new
        learned peer (the vehicle then greets it)."""
        if addr in self.heard:
            self.heard[addr] = now
            return False
        if addr in self.push_to:
            # a client answering from a push target is greeted once, like a new peer (a
            # lockstep vehicle sends its state in that greeting, not on a timer)
            if addr in self._greeted:
                return False
            self._greeted.add(addr)
            return True
        if len(self.heard) >= self.capacity:
            oldest = min(self.heard, key=self.heard.__getitem__)
            if now - self.heard[oldest] < self.stale_s:
                self.refused += 1
                return False
            del self.heard[oldest]
            self.evicted += 1
        self.heard[addr] = now
        self._targets = None
        return True

    @property
    def targets(self) -> list[Addr]:
        """Every address to send to: push targets, then learned peers, no duplicates."""
        if self._targets is None or len(self._targets) != len(self.push_to) + len(self.heard):
            self._targets = list(dict.fromkeys((*self.push_to, *self.heard)))
        return self._targets
