"""Choose which vehicles the next commands go to (none ticked = all vehicles)."""

from __future__ import annotations

from typing import ClassVar

from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Vertical
from textual.widgets import SelectionList, Static

from gcs.dialogs.base import Dialog


class VehicleSelectDialog(Dialog[tuple[int, ...]]):
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("enter", "done", "apply", priority=True),  # the list's own enter would toggle
        Binding("a", "all", "all"),
        Binding("escape", "cancel", "cancel"),
    ]

    def __init__(self, vehicle_ids: tuple[int, ...], selected: tuple[int, ...]) -> None:
        super().__init__()
        self.vehicle_ids = vehicle_ids
        self.selected = selected

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Static("Send commands to", classes="title")
            yield SelectionList[int](
                *[(f"vehicle {vid}", vid, vid in self.selected) for vid in self.vehicle_ids],
                id="vehicles",
            )
            yield Static(
                "space: tick   enter: apply   a: all vehicles   esc: cancel", classes="hint"
            )

    def on_mount(self) -> None:
        self.query_one(SelectionList).focus()

    def action_done(self) -> None:
        chosen = self.query_one(SelectionList).selected
        self.dismiss(tuple(sorted(chosen)))

    def action_all(self) -> None:
        self.dismiss(())
