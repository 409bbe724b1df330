"""Event log: every command sent, every ack or rejection with its reason, every failsafe.

Lines are stamped with the GCS's clock (injected, so snapshots are deterministic) as seconds
since the GCS started, and kept in order; the newest line is always visible.
"""

from __future__ import annotations

from collections.abc import Callable

from rich.text import Text
from textual.widgets import RichLog

LEVEL_STYLE = {
    "cmd": "bold cyan",
    "ack": "green",
    "reject": "bold red",
    "failsafe": "bold white on red",
    "warn": "yellow",
    "info": "",
    "emergency": "bold white on red",
}


class EventLog(RichLog):
    DEFAULT_CSS = """
    EventLog { height: 1fr; min-height: 5; border: round $accent; overflow-x: hidden; }
    """

    def __init__(self, clock: Callable[[], float], t0: float, **kwargs: object) -> None:
        super().__init__(wrap=True, markup=False, max_lines=2000, min_width=20, **kwargs)  # type: ignore[arg-type]
        self._clock = clock
        self._t0 = t0
        self.lines_text: list[str] = []  # plain copy, for tests and the headless dump
        self.border_title = "events"

    def event(self, level: str, message: str, at: float | None = None) -> None:
        """Append one line; `at` is the clock time of the event (default: now)."""
        stamp = (self._clock() if at is None else at) - self._t0
        line = Text(f"{stamp:8.1f}s ", style="dim")
        line.append(f"{level:<8} ", style=LEVEL_STYLE.get(level, ""))
        line.append(message, style=LEVEL_STYLE.get(level, "") if level in ("reject", "failsafe", "emergency") else "")
        self.lines_text.append(f"{level} {message}")
        self.write(line)
