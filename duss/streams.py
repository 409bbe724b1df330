"""Standard streams that may lose their reader while vehicles fly.

A leaf like duss.errors (it imports nothing of ours), shared by every program that prints while
a swarm is in the air: the demo, the mission runner, the agent. Their output goes to a terminal
or a pipe, and either can go away mid-flight: a closed terminal or a dropped SSH session (EIO),
`duss demo | head` (EPIPE). A print that raises there would stop whatever was printing, a
landing or a log's last rows included. So a stream that failed once is written no more, and
/dev/null goes on its file descriptor: what is still buffered, and the interpreter's flush at
exit, then go nowhere instead of failing again (the way Python's documentation handles SIGPIPE).
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterable, Iterator
from typing import Protocol


class Output(Protocol):
    """What the programs write their progress to (a text stream)."""

    def write(self, text: str, /) -> int: ...
    def flush(self) -> None: ...
    def isatty(self) -> bool: ...


class TolerantOutput:
    """A stream whose failure (OSError: EPIPE, EIO) is noted once in `lost` and then ignored;
    the failed stream's file descriptor, if it has one, gets /dev/null."""

    def __init__(self, out: Output) -> None:
        self._out = out
        self.lost: OSError | None = None

    def write(self, text: str, /) -> int:
        if self.lost is None:
            try:
                return self._out.write(text)
            except OSError as exc:
                self._lose(exc)
        return len(text)

    def flush(self) -> None:
        if self.lost is None:
            try:
                self._out.flush()
            except OSError as exc:
                self._lose(exc)

    def isatty(self) -> bool:
        try:
            return self._out.isatty()
        except (OSError, ValueError):
            return False

    def _lose(self, exc: OSError) -> None:
        self.lost = exc
        fileno = getattr(self._out, "fileno", None)
        if fileno is None:
            return
        with contextlib.suppress(OSError, ValueError):
            to_devnull([fileno()])


def to_devnull(fds: Iterable[int]) -> None:
    """Put /dev/null on each file descriptor (writes to it then succeed and go nowhere)."""
    fds = list(fds)
    if not fds:
        return
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in fds:
            os.dup2(null, fd)
    finally:
        os.close(null)


@contextlib.contextmanager
def tolerant_stdio() -> Iterator[None]:
    """sys.stdout and sys.stderr as TolerantOutput for the block (restored after): for a
    program whose prints are plain print() calls, such as the demo's."""
    saved = sys.stdout, sys.stderr
    sys.stdout = TolerantOutput(saved[0])  # type: ignore[assignment]
    sys.stderr = TolerantOutput(saved[1])  # type: ignore[assignment]
    try:
        yield
    finally:
        sys.stdout, sys.stderr = saved
