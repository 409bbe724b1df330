"""The agent process's signals: SIGINT and SIGTERM stop it; SIGHUP does not.

A stop is clean: a vehicle in formation is put in Hold and every log is flushed. A SIGHUP comes
from a closed terminal or a dropped SSH session, which says nothing about the flight: by
default it would end the process on the spot, without the Hold and without the logs' last
rows, and the vehicle would be left to the autopilot's offboard-loss failsafe. So the agent
notes it (events.csv and its log) and flies on; the GCS still commands it over the swarm link.
The terminal is gone afterwards, so stdout and stderr, where they were that terminal, get
/dev/null: a later print or log line would otherwise fail (EIO) inside whatever wrote it.
"""

from __future__ import annotations

import asyncio
import os
import signal
from collections.abc import Callable

from duss.streams import to_devnull

#: What the agent says when it survives a hang-up (events.csv, its log).
HANGUP_NOTE = "SIGHUP (the terminal or SSH session is gone): flying on; SIGINT or SIGTERM stops"

_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def install(
    loop: asyncio.AbstractEventLoop, stop: asyncio.Event, on_hangup: Callable[[], None]
) -> None:
    """SIGINT / SIGTERM set `stop`; SIGHUP calls `on_hangup` (each time) and detaches the
    terminal."""
    ttys = [fd for fd in (1, 2) if _isatty(fd)]  # after the hang-up a tty no longer says so
    for sig in _STOP_SIGNALS:
        loop.add_signal_handler(sig, stop.set)

    def hangup() -> None:
        on_hangup()
        to_devnull(ttys)

    loop.add_signal_handler(signal.SIGHUP, hangup)


def _isatty(fd: int) -> bool:
    try:
        return os.isatty(fd)
    except OSError:
        return False
