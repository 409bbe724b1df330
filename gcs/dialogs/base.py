"""Shared look of every GCS dialog: a centred bordered box over the dimmed main screen, and
the key bar at the foot (emergency key first), which the box never covers: the bar is docked,
so at 80x24 a tall dialog shrinks (and scrolls) instead of hiding the emergency key."""

from __future__ import annotations

from typing import ClassVar, TypeVar

from textual.binding import BindingType
from textual.screen import ModalScreen

from gcs.widgets import KeyBar

T = TypeVar("T")

DIALOG_CSS = """
Dialog { align: center middle; background: $background 60%; }
Dialog > Vertical { width: 64; max-width: 95%; height: auto; max-height: 100%;
                    border: thick $primary; background: $surface; padding: 1 2;
                    overflow-y: auto; }
Dialog .title { text-style: bold; margin-bottom: 1; }
Dialog .hint { color: $text-muted; margin-top: 1; }
Dialog .error { color: $error; text-style: bold; }
Dialog Input { margin-bottom: 1; }
"""


class Dialog(ModalScreen[T]):
    """A modal with escape = cancel (dismiss None); subclasses dismiss with their result."""

    DEFAULT_CSS = DIALOG_CSS
    BINDINGS: ClassVar[list[BindingType]] = [("escape", "cancel", "cancel")]

    def on_mount(self) -> None:
        self.mount(KeyBar(classes="dialog-keys"))

    def action_cancel(self) -> None:
        self.dismiss(None)
