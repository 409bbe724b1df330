"""One keyed row per vehicle, repainted from the model on a timer (not per packet).

Stale vehicles are impossible to miss: the whole row turns to reverse red with the age in the
`link` column, so an operator in sunlight sees at a glance which aircraft went quiet.
"""

from __future__ import annotations

import math

from rich.text import Text
from textual.widgets import DataTable

from gcs.model import VehicleView

COLUMNS: tuple[tuple[str, str], ...] = (
    ("id", "id"),
    ("link", "link"),
    ("state", "state"),
    ("mode", "mode"),
    ("arm", "arm"),
    ("air", "air"),
    ("batt", "batt"),
    ("alt", "alt m"),
    ("pos", "x, y m"),
    ("speed", "m/s"),
    ("nbrs", "nbrs"),
    ("slot", "slot"),
    ("err", "err m"),
    ("ack", "last ack"),
)

_STATE_STYLE = {
    "formation": "bold green",
    "hovering": "green",
    "taking_off": "cyan",
    "arming": "cyan",
    "hold": "yellow",
    "returning": "yellow",
    "landing": "magenta",
    "emergency_land": "bold white on red",
    "landed": "dim",
    "idle": "dim",
    "killed": "bold white on red",
}


def _fmt(v: float, spec: str = ".1f") -> str:
    return "-" if not math.isfinite(v) else format(v, spec)


def row_cells(view: VehicleView) -> list[Text]:
    """The table cells of one vehicle, styled; pure so the tests can read them."""
    s = view.state
    stale_style = "bold white on red" if view.lost else "bold black on yellow"
    if s is None:
        cells = [Text(str(view.vehicle_id), style="bold"), Text("NO DATA", style="bold white on red")]
        cells += [Text("-") for _ in COLUMNS[2:]]
        return cells
    if view.stale:
        link = Text(f"{'LOST' if view.lost else 'STALE'} {view.age_s:.1f}s", style=stale_style)
    else:
        link = Text(f"{view.age_s * 1000:.0f}ms {view.loss_pct:.0f}%")
        if view.loss_pct > 20:
            link.stylize("yellow")
    batt = Text("?" if s.battery < 0 else f"{s.battery * 100:.0f}%")
    if 0 <= s.battery < 0.25:
        batt.stylize("bold red")
    speed = math.hypot(s.velocity[0], s.velocity[1])
    state_txt = Text(s.agent_state or "?", style=_STATE_STYLE.get(s.agent_state, ""))
    if s.failsafe:
        state_txt = Text(f"{s.agent_state} [{s.failsafe}]", style="bold white on red")
    elif not s.health_ok:
        state_txt = Text(f"{s.agent_state} !{','.join(s.health) or 'health'}", style="bold yellow")
    ack = view.last_ack
    ack_txt = Text(ack[:26], style="red" if "rejected" in ack else "")
    cells = [
        Text(str(view.vehicle_id), style="bold"),
        link,
        state_txt,
        Text(s.mode or "?"),
        Text("ARM" if s.armed else "-", style="bold" if s.armed else "dim"),
        Text("air" if s.in_air else "gnd", style="" if s.in_air else "dim"),
        batt,
        Text(f"{s.position[2]:.1f}"),
        Text(f"{s.position[0]:6.1f},{s.position[1]:6.1f}"),
        Text(f"{speed:.1f}"),
        Text(",".join(map(str, s.neighbours)) or "-"),
        Text("-" if s.slot < 0 else str(s.slot)),
        Text(_fmt(view.error_m, ".2f")),
        ack_txt,
    ]
    if view.stale:
        for c in cells[2:]:
            c.stylize("dim")
        cells[0].stylize(stale_style)
    return cells


class SwarmTable(DataTable[Text]):
    """The swarm table; `refresh_from(views)` repaints changed cells only."""

    DEFAULT_CSS = """
    SwarmTable { height: auto; max-height: 50%; overflow-x: hidden; }
    """

    def __init__(self, vehicle_ids: tuple[int, ...], **kwargs: object) -> None:
        super().__init__(cursor_type="none", zebra_stripes=True, **kwargs)  # type: ignore[arg-type]
        self._ids = vehicle_ids
        self._last: dict[int, list[str]] = {}

    def on_mount(self) -> None:
        self._ensure_rows()

    def _ensure_rows(self) -> None:
        if not self.columns:
            for key, label in COLUMNS:
                self.add_column(label, key=key)
        if not self.rows:
            for vid in self._ids:
                self.add_row(*[Text("-") for _ in COLUMNS], key=str(vid))

    def refresh_from(self, views: list[VehicleView]) -> None:
        self._ensure_rows()
        for view in views:
            cells = row_cells(view)
            sig = [c.markup for c in cells]
            if self._last.get(view.vehicle_id) == sig:
                continue
            self._last[view.vehicle_id] = sig
            for (key, _), cell in zip(COLUMNS, cells, strict=True):
                self.update_cell(str(view.vehicle_id), key, cell, update_width=True)
