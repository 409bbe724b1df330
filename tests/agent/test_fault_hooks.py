"""Fault injection (agent/fault_hooks.py): off unless asked for; SIGUSR1 freezes and thaws."""

from __future__ import annotations

import asyncio
import os
import signal

import pytest

from agent.fault_hooks import FAULT_HOOKS_ENV, LoopFreeze, fault_hooks_requested


def test_only_the_exact_switch_turns_it_on(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(FAULT_HOOKS_ENV, raising=False)
    assert not fault_hooks_requested()
    for value, on in (("1", True), ("0", False), ("yes", False), ("", False)):
        monkeypatch.setenv(FAULT_HOOKS_ENV, value)
        assert fault_hooks_requested() is on


async def wait_until(cond: object, what: str, timeout: float = 5.0) -> None:
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while not cond():  # type: ignore[operator]
        assert loop.time() < end, f"never {what}"
        await asyncio.sleep(0.01)


async def test_sigusr1_freezes_and_thaws_the_loop() -> None:
    notes: list[str] = []
    freeze = LoopFreeze(notes.append)
    freeze.install(asyncio.get_running_loop())
    try:
        assert not freeze.frozen
        os.kill(os.getpid(), signal.SIGUSR1)
        await wait_until(lambda: freeze.frozen, "frozen")
        waiter = asyncio.create_task(freeze.thawed())
        await asyncio.sleep(0.05)
        assert not waiter.done()  # a frozen loop waits
        os.kill(os.getpid(), signal.SIGUSR1)
        await asyncio.wait_for(waiter, 5.0)
        assert not freeze.frozen
        assert notes == ["fault hook: control loop frozen", "fault hook: control loop unfrozen"]
    finally:
        freeze.remove()
