"""agent/wakeup.py: what the telemetry and state-tx tasks wait on (a set flag or a timeout)."""

from __future__ import annotations

import asyncio

import pytest

from agent.wakeup import Wakeup


async def test_a_set_flag_returns_at_once_until_cleared() -> None:
    w = Wakeup()
    w.set()
    assert w.is_set() and await w.wait(3600.0)
    assert await w.wait(3600.0)  # still set: a wait does not clear it
    w.clear()
    assert not w.is_set()
    assert not await w.wait(0.001)  # nobody sets it: the timeout ends the wait


async def test_set_wakes_the_waiting_task() -> None:
    w = Wakeup()
    waiting = asyncio.create_task(w.wait(3600.0))
    await asyncio.sleep(0)
    assert not waiting.done()
    w.set()
    assert await waiting
    w.set()  # nobody waits now: harmless


async def test_a_cancelled_wait_leaves_the_flag_usable() -> None:
    w = Wakeup()
    waiting = asyncio.create_task(w.wait(3600.0))
    await asyncio.sleep(0)
    waiting.cancel()
    with pytest.raises(asyncio.CancelledError):
        await waiting
    again = asyncio.create_task(w.wait(3600.0))
    await asyncio.sleep(0)
    w.set()
    assert await again


async def test_one_waiter_at_a_time() -> None:
    w = Wakeup()
    first = asyncio.create_task(w.wait(3600.0))
    await asyncio.sleep(0)
    with pytest.raises(RuntimeError, match="already waiting"):
        await w.wait(1.0)
    w.set()
    assert await first
