"""A flag one task sleeps on until it is set or a timeout passes.

The agent's telemetry task (autopilot changes) and state-tx task (state changes) each wait
like this 10 times a second. `asyncio.wait_for(event.wait(), timeout)` does the same but wraps
every wait in a Task of its own and ends a timed-out one with an exception: ~14 us a wait
under uvloop against ~4 us for one future and one timer, paid ~20 times a second by each of
an agent host's vehicles.
"""

from __future__ import annotations

import asyncio


def _expire(waiter: asyncio.Future[None]) -> None:
    if not waiter.done():
        waiter.set_result(None)


class Wakeup:
    """`set` wakes the task in `wait` (or makes its next `wait` return at once) until `clear`.

    One waiting task at a time; call from the event loop's thread (other threads go through
    loop.call_soon_threadsafe, as the autopilot's callbacks do)."""

    __slots__ = ("_flag", "_waiter")

    def __init__(self) -> None:
        self._flag = False
        self._waiter: asyncio.Future[None] | None = None

    def set(self) -> None:
        self._flag = True
        if self._waiter is not None:
            _expire(self._waiter)

    def clear(self) -> None:
        self._flag = False

    def is_set(self) -> bool:
        return self._flag

    async def wait(self, timeout: float) -> bool:
        """Until set (True) or `timeout` s have passed (False, unless set meanwhile)."""
        if self._flag:
            return True
        if self._waiter is not None:
            raise RuntimeError("Wakeup.wait: another task is already waiting")
        loop = asyncio.get_running_loop()
        waiter: asyncio.Future[None] = loop.create_future()
        self._waiter = waiter
        timer = loop.call_later(timeout, _expire, waiter)
        try:
            await waiter
        finally:
            timer.cancel()
            self._waiter = None
        return self._flag
