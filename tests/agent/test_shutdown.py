"""An agent's stop ends every task it started, also one that swallows a cancel.

Python 3.11's `asyncio.wait_for` returns its inner future's result instead of raising when that
future completes in the same loop turn as the cancel: the task that waited goes on as if no
stop had come. An agent waits on its autopilot that way (commands, stream rates), and one
cancel then left its stop waiting for that task's next wait to end on its own.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from pathlib import Path

from agent import Agent, Autopilot, swarm_key
from duss.stack import swarm_ports
from swarmconfig import sitl_swarm
from tests.conftest import PortBlock


async def test_a_task_that_swallows_a_cancel_does_not_hold_up_the_stop(
    ports: PortBlock, tmp_path: Path
) -> None:
    cfg = sitl_swarm(1, **swarm_ports(ports))
    ap = Autopilot(cfg.vehicle(1).autopilot)  # never connected: nothing here needs it
    a = Agent(cfg, 1, run_dir=tmp_path, epoch=time.time(), key=swarm_key(cfg), autopilot=ap)
    await a.open_link()
    cancels: list[int] = []

    async def stubborn() -> None:
        with contextlib.suppress(asyncio.CancelledError):  # as wait_for may do
            await asyncio.sleep(3600)
        cancels.append(1)
        await asyncio.sleep(3600)  # the next wait: only a second cancel ends it

    task = a._spawn(stubborn(), "stubborn")
    await asyncio.sleep(0)
    # A deadline only so that a regression fails instead of hanging the suite.
    await asyncio.wait_for(a.shutdown(), 60.0)
    assert task.cancelled() and cancels == [1]
