"""CVPF parameter editor (the paper's parameter server): edit, validate, broadcast with a version.

Values are checked with CvpfParams.from_mapping before anything is sent, so the swarm never
receives a set its agents would reject.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

from textual import on
from textual.app import ComposeResult
from textual.binding import BindingType
from textual.containers import Horizontal, Vertical, VerticalScroll
from textual.widgets import Input, Label, Static

from cvpf import CvpfParamError, CvpfParams
from gcs.dialogs.base import Dialog


def _text(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def parse_value(raw: str, current: Any) -> Any:
    """Parse an edited field as the type of its current value."""
    raw = raw.strip()
    if isinstance(current, bool):
        if raw.lower() in ("true", "yes", "1", "on"):
            return True
        if raw.lower() in ("false", "no", "0", "off"):
            return False
        raise ValueError(f"{raw!r} is not true/false")
    if isinstance(current, float):
        return float(raw)
    return raw


class ParamsDialog(Dialog[CvpfParams]):
    DEFAULT_CSS = (
        Dialog.DEFAULT_CSS
        + """
    ParamsDialog > Vertical { height: 90%; }
    ParamsDialog VerticalScroll { height: 1fr; }
    ParamsDialog Horizontal { height: 3; }
    ParamsDialog Horizontal Label { width: 16; padding-top: 1; }
    ParamsDialog Horizontal Input { width: 1fr; margin: 0; }
    """
    )
    BINDINGS: ClassVar[list[BindingType]] = [
        ("ctrl+s", "send", "broadcast"),
        ("escape", "cancel", "cancel"),
    ]

    def __init__(self, params: CvpfParams, version: int) -> None:
        super().__init__()
        self.params = params
        self.version = version
        self.values: Mapping[str, Any] = params.to_mapping()

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Static(f"CVPF parameters: broadcast as version {self.version}", classes="title")
            with VerticalScroll():
                for name, value in self.values.items():
                    with Horizontal():
                        yield Label(name)
                        yield Input(_text(value), id=f"p-{name}")
            yield Static("", id="error", classes="error")
            yield Static(
                "ctrl+s or enter on a field: validate + broadcast   esc: cancel", classes="hint"
            )

    def collect(self) -> CvpfParams | str:
        out: dict[str, Any] = {}
        for name, current in self.values.items():
            raw = self.query_one(f"#p-{name}", Input).value
            try:
                out[name] = parse_value(raw, current)
            except ValueError as exc:
                return f"{name}: {exc}"
        try:
            return CvpfParams.from_mapping(out)
        except CvpfParamError as exc:
            return str(exc)

    def action_send(self) -> None:
        result = self.collect()
        if isinstance(result, str):
            self.query_one("#error", Static).update(result)
            return
        self.dismiss(result)

    @on(Input.Submitted)
    def _submitted(self, _event: Input.Submitted) -> None:
        self.action_send()
