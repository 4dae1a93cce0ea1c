"""Link impairment: burst loss, delay with jitter, reordering, duplication and cut-offs.

One model for every UDP link the project opens (the swarm networks of ``flight``, the
emulator's vehicle links), written sans-IO: :class:`Impairment` takes each datagram with the
current time and says when (if ever, and how often) it arrives; the transport moves the bytes.
The clock is the caller's: the vehicles' simulated time in lockstep, the monotonic wall clock
(seconds since the link opened) otherwise, so a lockstep flight over impaired links is as
deterministic as one over clean ones (every random draw comes from one seeded generator per
link and direction).

The spec, ``--impair`` on the command line (:func:`parse_impair`)::

    loss=10%,burst=4,delay=40ms,jitter=20ms,dup=1%,cut=5s-7s,seed=3

- ``loss``: the long-run share of datagrams lost (a percentage).
- ``burst``: the mean length of a run of consecutive losses (datagrams, >= 1): a
  Gilbert-Elliott channel whose bad state loses everything and whose good state loses
  nothing; it leaves the bad state with probability 1/burst and enters it with
  probability loss/(burst (1 - loss)), so its stationary loss is ``loss``. Without
  ``burst`` losses are independent.
- ``delay`` and ``jitter``: each datagram arrives ``delay`` plus a uniform draw in
  [-jitter, +jitter] after it was sent (jitter <= delay); datagrams overtake one another
  when the draws differ by more than their spacing (reordering follows from jitter).
- ``dup``: the share of datagrams delivered twice (the copy with its own delay draw).
- ``cut``: T1-T2 (seconds of the caller's clock): nothing gets through in [T1, T2);
  repeat the key for several cuts. ``cut=AGENT:T1-T2`` cuts one agent off: only the links
  it sends or receives on (each link names the agents at its ends).
- ``seed``: the generators' seed (default 0); each link's own stream is derived from it
  and the link's name.

Public API::

    parse_impair(text, field="--impair") -> ImpairSpec        (ConfigError on bad input)
    ImpairSpec: loss, burst, delay_s, jitter_s, dup, cuts, seed; str() round trip; as_dict()
    Impairment(spec, name, ends=())   .offer(item, now, delay=True)   .due(now) -> [item, ...]
        .next_due, .last_due -> float | None    .counts (ImpairCounts)    .pending
    ImpairCounts: offered, delivered, lost, cut, duplicated, delayed, reordered; as_dict()
    ImpairedSender(spec, name, sendto, ends=(), lockstep=False)
        .send(data, addr, label, now=None)
        .pump(now=None)   .counts() -> {label: counts, "total": counts}   .pending
        await .drain(timeout=None) -> bool   (wall clock: what is held has gone out)
        .close()   (drops what is still held for its delay)
"""

from __future__ import annotations

import asyncio
import heapq
import math
import random
import re
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

from chua_mission.errors import ConfigError

KEYS = ("loss", "burst", "delay", "jitter", "dup", "cut", "seed")
_TIME_RE = re.compile(r"^([0-9]+(?:\.[0-9]*)?|\.[0-9]+)(ms|s)$")
_AGENT_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_.-]*$")


@dataclass(frozen=True)
class ImpairSpec:
    """What ``--impair`` asks for (see the module docstring); fractions and seconds."""

    loss: float = 0.0  # long-run share of datagrams lost, [0, 1)
    burst: float | None = None  # mean run of consecutive losses (None: independent)
    delay_s: float = 0.0
    jitter_s: float = 0.0
    dup: float = 0.0  # share of datagrams delivered twice
    cuts: tuple[tuple[float, float], ...] = ()  # [T1, T2) windows, s of the caller's clock
    seed: int = 0
    agent_cuts: tuple[tuple[str, float, float], ...] = ()  # (agent, T1, T2): its links only

    def __str__(self) -> str:
        parts = []
        if self.loss:
            parts.append(f"loss={_pct(self.loss)}")
        if self.burst is not None:
            parts.append(f"burst={self.burst:g}")
        if self.delay_s:
            parts.append(f"delay={_ms(self.delay_s)}")
        if self.jitter_s:
            parts.append(f"jitter={_ms(self.jitter_s)}")
        if self.dup:
            parts.append(f"dup={_pct(self.dup)}")
        parts += [f"cut={a:g}s-{b:g}s" for a, b in self.cuts]
        parts += [f"cut={who}:{a:g}s-{b:g}s" for who, a, b in self.agent_cuts]
        if self.seed:
            parts.append(f"seed={self.seed}")
        return ",".join(parts) or "none"

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["cuts"] = [list(c) for c in self.cuts]
        d["agent_cuts"] = [list(c) for c in self.agent_cuts]
        d["spec"] = str(self)
        return d


def _pct(x: float) -> str:
    return f"{100 * x:.10g}%"


def _ms(x: float) -> str:
    return f"{1000 * x:.10g}ms"


def parse_impair(text: str, field: str = "--impair", source: str | None = None) -> ImpairSpec:
    """``KEY=VALUE,...`` (keys loss, burst, delay, jitter, dup, cut, seed) -> ImpairSpec."""

    def bad(key: str, value: Any, rule: str) -> ConfigError:
        return ConfigError(f"{field} {key}" if key else field, value, rule, source)

    if not isinstance(text, str) or not text.strip():
        raise bad("", text, "must be KEY=VALUE,... with keys " + ", ".join(KEYS))
    kw: dict[str, Any] = {}
    cuts: list[tuple[float, float]] = []
    agent_cuts: list[tuple[str, float, float]] = []
    for part in text.split(","):
        key, eq, value = part.strip().partition("=")
        key, value = key.strip().lower(), value.strip()
        if not eq or not key:
            raise bad("", part, "each item must be KEY=VALUE (keys " + ", ".join(KEYS) + ")")
        if key not in KEYS:
            raise bad(key, value, "unknown key: must be one of " + ", ".join(KEYS))
        if key in kw and key != "cut":
            raise bad(key, value, "given twice")
        if key in ("loss", "dup"):
            x = _percent(value)
            if x is None:
                raise bad(key, value, "must be a percentage such as 10%")
            if key == "loss" and not 0 <= x < 1:
                raise bad(key, value, "must be in [0%, 100%)")
            if key == "dup" and not 0 <= x <= 1:
                raise bad(key, value, "must be in [0%, 100%]")
            kw[key] = x
        elif key == "burst":
            try:
                b = float(value)
            except ValueError:
                b = math.nan
            if not (math.isfinite(b) and b >= 1):
                raise bad(key, value, "must be a mean run length of lost datagrams >= 1")
            kw[key] = b
        elif key in ("delay", "jitter"):
            t = _seconds(value)
            if t is None:
                raise bad(key, value, "must be a time such as 40ms or 0.04s")
            kw[key] = t
        elif key == "cut":
            who, t1, t2 = _parse_cut(value, bad)
            if who is not None:
                agent_cuts.append((who, t1, t2))
            else:
                cuts.append((t1, t2))
            kw[key] = True
        else:  # seed
            if not value.isdigit():
                raise bad(key, value, "must be an integer >= 0")
            kw[key] = int(value)
    loss, burst = kw.get("loss", 0.0), kw.get("burst")
    delay, jitter = kw.get("delay", 0.0), kw.get("jitter", 0.0)
    _check_together(loss, burst, delay, jitter, bad)
    return ImpairSpec(loss=loss, burst=burst, delay_s=delay, jitter_s=jitter,
                      dup=kw.get("dup", 0.0), cuts=tuple(sorted(cuts)),
                      seed=kw.get("seed", 0), agent_cuts=tuple(sorted(agent_cuts)))


def _parse_cut(
    value: str, bad: Callable[[str, Any, str], ConfigError]
) -> tuple[str | None, float, float]:
    """``T1-T2`` or ``AGENT:T1-T2`` -> (agent or None, t1, t2)."""
    who, colon, window = value.rpartition(":")
    who = who.strip()
    if colon and not _AGENT_RE.match(who):
        raise bad("cut", value, "must be T1-T2 or AGENT:T1-T2 with an agent id such as L3 or F1.2")
    a, dash, b = window.partition("-")
    t1, t2 = _seconds(a.strip()), _seconds(b.strip())
    if not dash or t1 is None or t2 is None:
        raise bad("cut", value, "must be T1-T2 such as 5s-7s, or AGENT:T1-T2 such as L3:2s-4s")
    if not t1 < t2:
        raise bad("cut", value, "must end after it starts (T1 < T2)")
    return (who if colon else None), t1, t2


def _check_together(
    loss: float, burst: float | None, delay: float, jitter: float,
    bad: Callable[[str, Any, str], ConfigError],
) -> None:  # fmt: skip
    """The rules that tie keys together: burst needs loss and a long enough mean run; jitter
    must not exceed delay."""
    if burst is not None and loss == 0:
        raise bad("burst", burst, "needs loss > 0% (the mean length of a run of losses)")
    if burst is not None and loss / (burst * (1 - loss)) > 1:
        raise bad("burst", burst, f"is too short for loss={_pct(loss)}: a mean run of "
                  f"losses must be at least loss/(1 - loss) = {loss / (1 - loss):.3g}")
    if jitter > delay:
        raise bad("jitter", _ms(jitter), f"must not exceed delay ({_ms(delay)}): no datagram "
                  "arrives before it is sent")


def _percent(value: str) -> float | None:
    if not value.endswith("%"):
        return None
    try:
        x = float(value[:-1])
    except ValueError:
        return None
    return x / 100.0 if math.isfinite(x) else None


def _seconds(value: str) -> float | None:
    m = _TIME_RE.match(value)
    if m is None:
        return None
    x = float(m.group(1))
    return x / 1000.0 if m.group(2) == "ms" else x


@dataclass
class ImpairCounts:
    """What one link's impairment did."""

    offered: int = 0  # datagrams handed to the link
    delivered: int = 0  # datagrams (copies included) that came out
    lost: int = 0  # to the loss model
    cut: int = 0  # to a cut-off window
    duplicated: int = 0  # extra copies made
    delayed: int = 0  # copies held for a delay > 0
    reordered: int = 0  # copies that came out after a later-offered one

    def as_dict(self) -> dict[str, int]:
        return asdict(self)

    def add(self, other: ImpairCounts) -> None:
        for k, v in asdict(other).items():
            setattr(self, k, getattr(self, k) + v)


class Impairment:
    """One direction of one link (sans-IO). ``name`` picks the link's own random stream.

    ``offer(item, now)`` hands over a datagram (any object) sent at ``now``; ``due(now)``
    returns, in order of arrival, the items that have arrived by ``now``. ``delay=False``
    in ``offer`` makes that item's delay zero (loss, cuts and duplication still apply).
    """

    def __init__(self, spec: ImpairSpec, name: str, ends: Any = ()) -> None:
        self.spec = spec
        # the cut windows of this link: the whole network's and those of the agents at its ends
        ends = set(ends)
        self.cuts = tuple(sorted(spec.cuts + tuple((a, b) for who, a, b in spec.agent_cuts
                                                   if who in ends)))
        self.rng = random.Random(f"{spec.seed}:{name}")
        self.counts = ImpairCounts()
        self.bad = False  # the Gilbert-Elliott state
        b = spec.burst
        self._leave = 1.0 / b if b is not None else 0.0
        self._enter = spec.loss / (b * (1.0 - spec.loss)) if b is not None else 0.0
        self._heap: list[tuple[float, int, Any]] = []
        self._n = 0  # offer order
        self._out_max = -1  # highest offer order that came out

    @property
    def pending(self) -> int:
        return len(self._heap)

    @property
    def next_due(self) -> float | None:
        return self._heap[0][0] if self._heap else None

    @property
    def last_due(self) -> float | None:
        return max(t for t, _, _ in self._heap) if self._heap else None

    def _lost(self) -> bool:
        s, rng = self.spec, self.rng
        if s.loss <= 0:
            return False
        if s.burst is None:
            return rng.random() < s.loss
        # the state of this datagram, from the state of the previous one
        self.bad = rng.random() >= self._leave if self.bad else rng.random() < self._enter
        return self.bad

    def _delay(self) -> float:
        s = self.spec
        if s.jitter_s <= 0:
            return s.delay_s
        return s.delay_s + s.jitter_s * (2.0 * self.rng.random() - 1.0)

    def offer(self, item: Any, now: float, delay: bool = True) -> None:
        c, s = self.counts, self.spec
        c.offered += 1
        order = self._n
        self._n += 1
        if any(a <= now < b for a, b in self.cuts):
            c.cut += 1
            return
        if self._lost():
            c.lost += 1
            return
        copies = 1
        if s.dup > 0 and self.rng.random() < s.dup:
            copies = 2
            c.duplicated += 1
        for _ in range(copies):
            d = self._delay() if delay else 0.0
            if d > 0:
                c.delayed += 1
            heapq.heappush(self._heap, (now + d, self._n, (order, item)))
            self._n += 1

    def due(self, now: float) -> list[Any]:
        out = []
        heap, c = self._heap, self.counts
        while heap and heap[0][0] <= now:
            _, _, (order, item) = heapq.heappop(heap)
            c.delivered += 1
            if order < self._out_max:
                c.reordered += 1
            else:
                self._out_max = order
            out.append(item)
        return out


class ImpairedSender:
    """The I/O side: datagrams through per-destination :class:`Impairment` s to ``sendto``.

    ``send(data, addr, label)``: ``label`` names the destination (its random stream; a
    stable name, not an OS-chosen port). Wall clock (``lockstep=False``): seconds since this
    sender was made (so ``cut`` windows count from when the link opened); what is delayed
    goes out from an event-loop timer. Lockstep: the owner calls ``pump(now)`` with its
    simulated time (each period), and ``send`` releases what is due at its ``now``.
    """

    def __init__(self, spec: ImpairSpec, name: str, sendto: Any, *, ends: Any = (),
                 lockstep: bool = False) -> None:
        self.spec, self.name, self.sendto, self.lockstep = spec, name, sendto, lockstep
        self.ends = frozenset(ends)  # the agents at this sender's end (and each label's)
        self.paths: dict[str, Impairment] = {}
        t0 = time.monotonic()
        self._wall = lambda: time.monotonic() - t0
        self._timer: Any = None

    def path(self, label: str) -> Impairment:
        imp = self.paths.get(label)
        if imp is None:
            imp = self.paths[label] = Impairment(self.spec, f"{self.name}>{label}",
                                                 self.ends | {label})
        return imp

    def send(self, data: bytes, addr: Any, label: str, now: float | None = None,
             delay: bool = True) -> None:
        t = self._wall() if now is None else now
        self.path(label).offer((data, addr), t, delay)
        self.pump(t)

    def pump(self, now: float | None = None) -> None:
        t = self._wall() if now is None else now
        for imp in self.paths.values():
            for data, addr in imp.due(t):
                self.sendto(data, addr)
        if not self.lockstep:
            self._arm(t)

    def _arm(self, now: float) -> None:
        nxt = min((d for d in (p.next_due for p in self.paths.values()) if d is not None),
                  default=None)
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        if nxt is not None:
            self._timer = asyncio.get_running_loop().call_later(max(0.0, nxt - now),
                                                                self.pump)

    @property
    def pending(self) -> int:
        """Datagrams held for their delay, not yet sent."""
        return sum(p.pending for p in self.paths.values())

    async def drain(self, timeout: float | None = None) -> bool:
        """Wall clock: wait until every datagram held for its delay has gone out, at most
        ``timeout`` s (default the spec's delay + jitter + 0.1 s); True if none is left.
        :meth:`close` drops what is still held (its timer is what sends it), so a sender
        whose last datagrams matter (a ground station's STOP) drains before it closes."""
        s = self.spec
        limit = self._wall() + (s.delay_s + s.jitter_s + 0.1 if timeout is None else timeout)
        while self.pending:
            now = self._wall()
            last = max(d for d in (p.last_due for p in self.paths.values()) if d is not None)
            if now >= limit:
                return False
            await asyncio.sleep(min(max(0.0, last - now), limit - now))
            self.pump()
        return True

    def close(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def counts(self) -> dict[str, dict[str, int]]:
        """Each destination's counts, and ``"total"``."""
        total = ImpairCounts()
        out = {}
        for label, imp in sorted(self.paths.items()):
            out[label] = imp.counts.as_dict()
            total.add(imp.counts)
        out["total"] = total.as_dict()
        return out
