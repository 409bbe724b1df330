"""KILL (disarm in the air) behind a deliberate two-step: open this dialog, then type KILL.

The aircraft fall out of the sky, so one stray key must never do it: the operator types the word,
and the dialog names the vehicles that will be disarmed.
"""

from __future__ import annotations

from textual import on
from textual.app import ComposeResult
from textual.containers import Vertical
from textual.widgets import Input, Static

from gcs.dialogs.base import Dialog

KILL_WORD = "KILL"


class KillDialog(Dialog[bool]):
    def __init__(self, targets: tuple[int, ...]) -> None:
        super().__init__()
        self.targets = targets

    def compose(self) -> ComposeResult:
        who = (
            "EVERY vehicle" if not self.targets else "vehicles " + ", ".join(map(str, self.targets))
        )
        with Vertical(id="kill-box"):
            yield Static("KILL: DISARM IN THE AIR", classes="title error")
            yield Static(f"Motors stop at once on {who}. They will fall.")
            yield Input(placeholder=f"type {KILL_WORD} and press enter", id="kill-word")
            yield Static("", id="error", classes="error")
            yield Static("esc: cancel", classes="hint")

    def on_mount(self) -> None:
        self.query_one(Input).focus()

    @on(Input.Submitted)
    def _submitted(self, event: Input.Submitted) -> None:
        if event.value.strip() == KILL_WORD:
            self.dismiss(True)
        else:
            self.query_one("#error", Static).update(f"type exactly {KILL_WORD} (or esc to cancel)")
