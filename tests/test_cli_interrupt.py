"""Ctrl-C always lands (cli.interrupt): a flight whose first cancellation is swallowed, as
Python 3.11's wait_for can do, is cancelled again; once it is stopping, it is left alone."""

from __future__ import annotations

import asyncio
import os
import signal
import time

from chua_mission.cli.interrupt import interruptible


class Flight:
    def __init__(self) -> None:
        self.stopping = False
        self.swallowed = 0
        self.held = False

    async def run(self) -> str:
        while True:
            try:
                await asyncio.sleep(3600)
            except asyncio.CancelledError:
                if self.swallowed == 0:  # the lost cancellation
                    self.swallowed += 1
                    continue
                self.stopping = True
                await asyncio.sleep(0.5)  # the hold commands: not cancelled again
                self.held = True
                raise


def test_a_swallowed_cancellation_is_repeated_and_the_hold_is_not_cut():
    f = Flight()

    async def main():
        loop = asyncio.get_running_loop()
        loop.call_later(0.1, os.kill, os.getpid(), signal.SIGINT)
        try:
            async with asyncio.timeout(10.0):  # a lost cancellation would hang here
                await interruptible(f.run(), lambda: f.stopping)
        except KeyboardInterrupt:  # as asyncio.run's own Ctrl-C: the command line exits 130
            return "interrupted"
        return "ran on"

    t0 = time.monotonic()
    assert asyncio.run(main()) == "interrupted"
    assert f.swallowed == 1 and f.stopping and f.held
    assert time.monotonic() - t0 < 3.0  # the repeated cancel, not the 10 s guard, ended it
