"""Small helpers shared by the link tests."""

from __future__ import annotations

import asyncio
from collections.abc import Callable

LOOPBACK = "127.0.0.1"


async def until(cond: Callable[[], bool], timeout: float = 5.0, step: float = 0.005) -> bool:
    """Poll cond until it holds or timeout passes (a generous bound, not a timing assert)."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while not cond():
        if loop.time() > end:
            return False
        await asyncio.sleep(step)
    return True


async def settle(seconds: float = 0.05) -> None:
    """Let in-flight loopback datagrams arrive (used before asserting that nothing else came)."""
    await asyncio.sleep(seconds)
