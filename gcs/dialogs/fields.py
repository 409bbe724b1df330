"""A dialog of labelled number inputs, validated on enter; the base of goto and spacing."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from textual import on
from textual.app import ComposeResult
from textual.containers import Vertical
from textual.widgets import Input, Label, Static

from gcs.dialogs.base import Dialog


@dataclass(frozen=True)
class NumberField:
    name: str
    label: str
    value: float | None
    minimum: float | None = None  # exclusive lower bound
    optional: bool = False


class NumberDialog(Dialog[dict[str, float | None]]):
    """Enter on the last field (or any field) validates every field and dismisses with values."""

    def __init__(self, title: str, fields: Sequence[NumberField], hint: str = "") -> None:
        super().__init__()
        self.title_text = title
        self.fields = tuple(fields)
        self.hint = hint

    def compose(self) -> ComposeResult:
        with Vertical():
            yield Static(self.title_text, classes="title")
            for f in self.fields:
                yield Label(f.label)
                yield Input(
                    value="" if f.value is None else f"{f.value:g}",
                    placeholder="(optional)" if f.optional else "",
                    id=f"field-{f.name}",
                )
            yield Static("", id="error", classes="error")
            yield Static(self.hint or "enter: next / send   esc: cancel", classes="hint")

    def parse(self) -> dict[str, float | None] | str:
        """Field values, or an error message naming the bad field."""
        out: dict[str, float | None] = {}
        for f in self.fields:
            raw = self.query_one(f"#field-{f.name}", Input).value.strip()
            if not raw:
                if f.optional:
                    out[f.name] = None
                    continue
                return f"{f.label}: required"
            try:
                v = float(raw)
            except ValueError:
                return f"{f.label}: {raw!r} is not a number"
            if not math.isfinite(v):
                return f"{f.label}: must be finite"
            if f.minimum is not None and v <= f.minimum:
                return f"{f.label}: must be > {f.minimum:g}"
            out[f.name] = v
        return out

    @on(Input.Submitted)
    def _submitted(self, event: Input.Submitted) -> None:
        ids = [f"field-{f.name}" for f in self.fields]
        idx = ids.index(event.input.id or "")
        if idx < len(ids) - 1:
            self.query_one(f"#{ids[idx + 1]}", Input).focus()
            return
        result = self.parse()
        if isinstance(result, str):
            self.query_one("#error", Static).update(result)
            return
        self.dismiss(result)


class GotoDialog(NumberDialog):
    """Where the formation should fly (ENU metres about the swarm origin) and how fast."""

    def __init__(self, x: float, y: float, speed: float | None) -> None:
        super().__init__(
            "GOTO: move the formation target",
            [
                NumberField("x", "x east (m)", x),
                NumberField("y", "y north (m)", y),
                NumberField(
                    "speed", "speed (m/s, empty = v_limit)", speed, minimum=0.0, optional=True
                ),
            ],
        )


class SpacingDialog(NumberDialog):
    def __init__(self, spacing: float, heading_deg: float) -> None:
        super().__init__(
            "Formation spacing and heading",
            [
                NumberField("spacing", "spacing between neighbours (m)", spacing, minimum=0.0),
                NumberField("heading_deg", "heading (deg, 0 = north)", heading_deg),
            ],
        )
