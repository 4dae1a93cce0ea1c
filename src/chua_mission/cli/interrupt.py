"""Ctrl-C that always lands: run a flight coroutine so that SIGINT cancels it even when one
cancellation is lost.

Python 3.11's ``asyncio.wait_for`` can swallow a cancellation that arrives as its inner
future completes (CPython gh-86296, fixed in 3.12); the flight loops await such calls every
period, so under load a Ctrl-C was occasionally ignored and the flight ran on to its end
(seen in ``tests/flight/test_cli_flight.py``'s Ctrl-C test). Here SIGINT cancels the task and,
until the flight says it is stopping (``stopping()`` true: its interrupt handler runs, holding
the vehicles), cancels it again every ``RECANCEL_S``; once it is stopping, further Ctrl-C are
ignored so the hold commands go out. The interrupted flight ends in KeyboardInterrupt, as with
asyncio.run's own handling (the command line exits 130).
"""

from __future__ import annotations

import asyncio
import signal
from collections.abc import Callable, Coroutine
from typing import Any

RECANCEL_S = 0.2


async def interruptible(coro: Coroutine[Any, Any, Any], stopping: Callable[[], bool]) -> Any:
    """Await ``coro`` as a task that SIGINT cancels until ``stopping()`` says it took it."""
    loop = asyncio.get_running_loop()
    task = asyncio.ensure_future(coro)
    interrupted = []

    def cancel() -> None:
        interrupted.append(True)
        if task.done() or stopping():
            return
        task.cancel()
        loop.call_later(RECANCEL_S, cancel)

    try:
        loop.add_signal_handler(signal.SIGINT, cancel)
    except (NotImplementedError, RuntimeError):  # not the main thread, or no signals here
        return await task
    try:
        return await task
    except asyncio.CancelledError:
        if interrupted:
            raise KeyboardInterrupt from None
        raise
    finally:
        loop.remove_signal_handler(signal.SIGINT)
