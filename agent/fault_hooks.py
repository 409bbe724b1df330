"""Fault injection for end-to-end flights: SIGUSR1 freezes / thaws the control loop.

Off unless the agent is started with DUSS_FAULT_HOOKS=1 (the flight tests do so for the one
agent whose loop they stall, to see the loop-stall failsafe act on a real process). When off,
nothing is installed and the control loop never looks here.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
from collections.abc import Callable

#: Environment variable that enables fault injection in an agent process.
FAULT_HOOKS_ENV = "DUSS_FAULT_HOOKS"


def fault_hooks_requested() -> bool:
    """Whether this process was started with fault injection on."""
    return os.environ.get(FAULT_HOOKS_ENV, "") == "1"


class LoopFreeze:
    """A SIGUSR1 toggle the control loop waits on while frozen; `note` logs each toggle."""

    def __init__(self, note: Callable[[str], None]) -> None:
        self._note = note
        self._thawed = asyncio.Event()
        self._thawed.set()
        self._loop: asyncio.AbstractEventLoop | None = None

    @property
    def frozen(self) -> bool:
        return not self._thawed.is_set()

    async def thawed(self) -> None:
        await self._thawed.wait()

    def toggle(self) -> None:
        if self._thawed.is_set():
            self._thawed.clear()
            self._note("fault hook: control loop frozen")
        else:
            self._thawed.set()
            self._note("fault hook: control loop unfrozen")

    def install(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        loop.add_signal_handler(signal.SIGUSR1, self.toggle)

    def remove(self) -> None:
        if self._loop is not None:
            with contextlib.suppress(Exception):
                self._loop.remove_signal_handler(signal.SIGUSR1)
            self._loop = None
