"""Pick a formation shape from the list (the `f` key just steps to the next one)."""

from __future__ import annotations

from textual import on
from textual.app import ComposeResult
from textual.containers import Vertical
from textual.widgets import OptionList, Static
from textual.widgets.option_list import Option

from gcs.dialogs.base import Dialog


class FormationDialog(Dialog[str]):
    def __init__(self, shapes: tuple[str, ...], current: str) -> None:
        super().__init__()
        self.shapes = shapes
        self.current = current

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Static("Select formation", classes="title")
            yield OptionList(*[Option(s, id=s) for s in self.shapes], id="shapes")
            yield Static("enter: choose   esc: cancel", classes="hint")

    def on_mount(self) -> None:
        ol = self.query_one(OptionList)
        if self.current in self.shapes:
            ol.highlighted = self.shapes.index(self.current)
        ol.focus()

    @on(OptionList.OptionSelected)
    def _chosen(self, event: OptionList.OptionSelected) -> None:
        self.dismiss(event.option.id)
