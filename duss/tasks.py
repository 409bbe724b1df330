"""Stopping asyncio tasks for sure: cancelled again until each has ended.

A leaf like duss.errors (it imports nothing of ours), for the programs that stop tasks while a
swarm flies: the mission runner on an interrupt, the agent on its stop. One cancel is not
enough. Python 3.11's `asyncio.wait_for` returns its inner future's result instead of raising
when that future completes in the same loop turn as the cancel, and the task that waited goes
on as if no stop had come: the runner's interrupt was lost that way and the mission flew on,
and an agent's stop waited for that task's next wait to end on its own.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterable
from typing import Any

#: How long a cancelled task has to end before it is cancelled again.
RECANCEL_S = 0.1


async def cancel_until_done(tasks: Iterable[asyncio.Future[Any]]) -> None:
    """Cancel every task not yet done, again every RECANCEL_S, until all have ended (their
    outcomes are left to the caller)."""
    pending = {t for t in tasks if not t.done()}
    while pending:
        for task in pending:
            task.cancel()
        _, pending = await asyncio.wait(pending, timeout=RECANCEL_S)
