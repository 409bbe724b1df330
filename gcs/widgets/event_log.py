"""Event log: every command sent, every ack or rejection with its reason, every failsafe.

Lines are stamped with the GCS's clock (injected, so snapshots are deterministic) as seconds
since the GCS started, and kept in order; the newest line is always visible. A message too long
for the pane wraps inside its own column: continuation lines start under the message, not under
the timestamp, so the stamps stay a clean column to scan.
"""

from __future__ import annotations

from collections.abc import Callable

from rich.table import Table
from rich.text import Text
from textual.events import Resize
from textual.widgets import RichLog

LEVEL_STYLE = {
    "cmd": "bold cyan",
    "ack": "green",
    "reject": "bold red",
    "failsafe": "bold white on red",
    "warn": "yellow",
    "autopilot": "magenta",
    "info": "",
    "emergency": "bold white on red",
}
STAMP_W = 9  # "12345.6s "
LEVEL_W = 10  # "emergency "


def event_line(stamp_s: float, level: str, message: str) -> Table:
    """One log entry: stamp and level in fixed columns, the message wrapping in the third."""
    style = LEVEL_STYLE.get(level, "")
    grid = Table.grid()
    grid.add_column(width=STAMP_W, no_wrap=True)
    grid.add_column(width=LEVEL_W, no_wrap=True)
    grid.add_column(overflow="fold")
    grid.add_row(
        Text(f"{stamp_s:7.1f}s ", style="dim"),
        Text(f"{level:<{LEVEL_W}}", style=style),
        Text(message, style=style if level in ("reject", "failsafe", "emergency") else ""),
    )
    return grid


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
        self.lines_text.append(f"{level} {message}")
        self.write(event_line(stamp, level, message))

    def on_resize(self, event: Resize) -> None:
        """Stay on the newest line when the pane changes height: the land-all panel opening
        takes three rows from the log, which would otherwise hide the latest events (the
        ones the operator needs then) below the fold until the next line arrives. (Textual
        also runs RichLog's own handler: handlers are called along the class hierarchy.)"""
        if self.auto_scroll:
            self.scroll_end(animate=False, immediate=False, x_axis=False)
