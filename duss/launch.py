"""Start the processes of a flight (simulator, agents, GCS) and reap every one of them.

A leftover MAVSDK process can share a UDP port and keep a vehicle flying, so whoever starts a
process owns its end: a ProcessGroup is a context manager that stops its children (SIGINT, then
SIGTERM, then SIGKILL, each to the child's whole process group) however the block exits.

The children run in sessions of their own (so a Ctrl-C reaches them only through us, in order),
which also means nothing reaches them when we die. Python dies of SIGTERM and SIGHUP without
running a `finally` or an atexit hook, so a `kill`, a `timeout` or a closed terminal used to
leave the simulator, the agents and the mission runner flying. A process that starts children
therefore turns those two signals into `Terminated`, a KeyboardInterrupt: the same way out as
a Ctrl-C (the demo lands all vehicles, every group stops its children).
"""

from __future__ import annotations

import atexit
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO

#: The signals that end a process whose children we own; SIGINT already raises KeyboardInterrupt.
TERMINATING_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP arrived: unwind like a Ctrl-C; `signum` gives the exit code 128 + n."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"terminated by {signal.Signals(signum).name}")
        self.signum = signum


def _raise_terminated(signum: int, frame: object) -> None:
    raise Terminated(signum)


def unwind_on_termination() -> None:
    """SIGTERM and SIGHUP raise `Terminated` in this process from now on (main thread only;
    a handler the program installed itself is left alone)."""
    if threading.current_thread() is not threading.main_thread():
        return
    for sig in TERMINATING_SIGNALS:
        if signal.getsignal(sig) is signal.SIG_DFL:
            signal.signal(sig, _raise_terminated)


def exit_code(exc: KeyboardInterrupt) -> int:
    """The shell's code for an interrupted run: 128 + the signal (130 for a Ctrl-C)."""
    return 128 + (exc.signum if isinstance(exc, Terminated) else signal.SIGINT)


def duss_command(*args: str) -> list[str]:
    """The argv that runs `duss ARGS` with this interpreter, venv or not."""
    return [sys.executable, "-m", "duss", *args]


def in_netns(netns: str | None, argv: Sequence[str]) -> list[str]:
    """`argv` run in a network namespace (`ip netns exec` execs it: the pid stays the same)."""
    return list(argv) if netns is None else ["ip", "netns", "exec", netns, *argv]


@dataclass
class Child:
    name: str
    popen: subprocess.Popen[bytes]
    log_path: Path | None
    _log: IO[bytes] | None = field(default=None, repr=False)

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def log_text(self) -> str:
        if self.log_path is None or not self.log_path.exists():
            return ""
        return self.log_path.read_text(errors="replace")

    def signal(self, sig: int) -> None:
        """Signal the child's whole process group (it runs in a session of its own)."""
        if not self.alive():
            return
        try:
            os.killpg(self.popen.pid, sig)
        except ProcessLookupError:
            pass


class ProcessGroup:
    """Children started here are always stopped here, a SIGTERM or SIGHUP of ours included."""

    def __init__(self, log_dir: Path | None = None) -> None:
        self.log_dir = log_dir
        self.children: list[Child] = []
        atexit.register(self.stop_all)
        unwind_on_termination()

    def start(
        self,
        name: str,
        argv: Sequence[str],
        env: dict[str, str] | None = None,
        cwd: Path | None = None,
    ) -> Child:
        log: IO[bytes] | None = None
        log_path: Path | None = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            log_path = self.log_dir / f"{name}.log"
            log = open(log_path, "ab")  # noqa: SIM115 - closed in stop_all
        full_env = dict(os.environ)
        full_env["PYTHONUNBUFFERED"] = "1"
        if env:
            full_env.update(env)
        popen = subprocess.Popen(
            list(argv),
            stdout=log if log is not None else subprocess.DEVNULL,
            stderr=subprocess.STDOUT if log is not None else subprocess.DEVNULL,
            stdin=subprocess.DEVNULL,
            env=full_env,
            cwd=cwd,
            start_new_session=True,
        )
        child = Child(name, popen, log_path, log)
        self.children.append(child)
        return child

    def stop(self, child: Child, grace_s: float = 5.0) -> int | None:
        """Stop one child: SIGINT (clean shutdown, logs flushed), then TERM, then KILL."""
        for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            if not child.alive():
                break
            child.signal(sig)
            try:
                child.popen.wait(timeout=wait_s)
            except subprocess.TimeoutExpired:
                continue
        # The group may still hold grandchildren after the leader exited.
        try:
            os.killpg(child.popen.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
        if child._log is not None:
            child._log.close()
            child._log = None
        return child.popen.returncode

    def stop_all(self, grace_s: float = 5.0) -> None:
        alive = [c for c in self.children if c.alive()]
        for c in alive:
            c.signal(signal.SIGINT)
        deadline = time.monotonic() + grace_s
        for c in alive:
            remaining = max(0.0, deadline - time.monotonic())
            try:
                c.popen.wait(timeout=remaining)
            except subprocess.TimeoutExpired:
                pass
        for c in self.children:
            self.stop(c, grace_s=0.1)

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop_all()
        atexit.unregister(self.stop_all)
