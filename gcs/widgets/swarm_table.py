"""One keyed row per vehicle, repainted from the model on a timer (not per packet).

Stale vehicles are impossible to miss: the whole row turns to reverse red with the age in the
`link` column, so an operator in sunlight sees at a glance which aircraft went quiet.

The row always fits the terminal (docs/gcs.md, supported sizes): the `last ack` column takes
the room the other columns leave, shows the full answer when it fits and a compact form
(`triangle 8m 0° ok`) otherwise, and on a narrow terminal the least needed columns are left out
(KEEP_ORDER) rather than cutting the row at the right edge.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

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

#: Columns by how much an operator needs them; on a narrow terminal they are dropped from the
#: end of this list until a row fits with at least ACK_MIN cells for `last ack`.
KEEP_ORDER = (
    "id",
    "state",
    "mode",
    "arm",
    "link",
    "ack",
    "alt",
    "batt",
    "err",
    "pos",
    "air",
    "speed",
    "slot",
    "nbrs",
)
ALWAYS = 5  # id, state, mode, arm, link are never dropped
ACK_MIN = 18  # fits every compact form but a rejection reason ("triangle 8m 0° done")
PAD = 1  # DataTable cell padding, each side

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


def mode_cell(s_mode: str, armed: bool, in_air: bool) -> Text:
    """The autopilot mode, or, on the ground and disarmed, `disarmed (MODE)`: PX4 returns to the
    last mode the user chose on disarm (often OFFBOARD), which reads as "still under offboard
    control"; the raw mode stays visible in brackets."""
    mode = s_mode or "?"
    if armed or in_air:
        return Text(mode)
    t = Text("disarmed", style="bold")
    t.append(f" ({mode})", style="dim")
    return t


def ack_cell(full: str, short: str, width: int) -> Text:
    """The last answer in `width` cells: the full text if it fits, else the compact form, cut
    with an ellipsis only when even that is too long (a long rejection reason)."""
    text = full if len(full) <= width else (short or full)
    if len(text) > width:
        text = text[: max(0, width - 1)] + "…"
    return Text(text, style="red" if "rejected" in full else "")


def row_cells(view: VehicleView, ack_width: int = 1000) -> dict[str, Text]:
    """The table cells of one vehicle by column key, styled; pure so the tests can read them."""
    s = view.state
    stale_style = "bold white on red" if view.lost else "bold black on yellow"
    if s is None:
        cells = {key: Text("-") for key, _ in COLUMNS}
        cells["id"] = Text(str(view.vehicle_id), style="bold")
        cells["link"] = Text("NO DATA", style="bold white on red")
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
    cells = {
        "id": Text(str(view.vehicle_id), style="bold"),
        "link": link,
        "state": state_txt,
        "mode": mode_cell(s.mode, s.armed, s.in_air),
        "arm": Text("ARM" if s.armed else "-", style="bold" if s.armed else "dim"),
        "air": Text("air" if s.in_air else "gnd", style="" if s.in_air else "dim"),
        "batt": batt,
        "alt": Text(f"{s.position[2]:.1f}"),
        "pos": Text(f"{s.position[0]:6.1f},{s.position[1]:6.1f}"),
        "speed": Text(f"{speed:.1f}"),
        "nbrs": Text(",".join(map(str, s.neighbours)) or "-"),
        "slot": Text("-" if s.slot < 0 else str(s.slot)),
        "err": Text(_fmt(view.error_m, ".2f")),
        "ack": ack_cell(view.last_ack, view.last_ack_short, ack_width),
    }
    if view.stale:
        for key, c in cells.items():
            if key not in ("id", "link"):
                c.stylize("dim")
        cells["id"].stylize(stale_style)
    return cells


def plan_columns(widths: Mapping[str, int], available: int) -> tuple[tuple[str, ...], int]:
    """The columns to show (in table order) and the `last ack` width, for a row of `available`
    cells whose other columns need `widths` (content, header included)."""
    keep = list(KEEP_ORDER)

    def rest(keys: Sequence[str]) -> int:
        return available - sum(widths[k] + 2 * PAD for k in keys if k != "ack") - 2 * PAD

    while rest(keep) < ACK_MIN and len(keep) > ALWAYS:
        keep.pop()
    order = tuple(key for key, _ in COLUMNS if key in keep)
    return order, max(1, rest(keep)) if "ack" in keep else 0


class SwarmTable(DataTable[Text]):
    """The swarm table; `refresh_from(views)` repaints changed cells only, and rebuilds the
    columns when the terminal width or a column's need changes the plan. Column widths are set
    here, not measured by DataTable, and only grow (until the next resize), so a link age going
    from 46 to 296 ms rebuilds once, not at every repaint."""

    DEFAULT_CSS = """
    SwarmTable { height: auto; max-height: 50%; overflow-x: hidden; }
    """

    def __init__(self, vehicle_ids: tuple[int, ...], **kwargs: object) -> None:
        super().__init__(cursor_type="none", zebra_stripes=True, **kwargs)  # type: ignore[arg-type]
        self._ids = vehicle_ids
        self._last: dict[int, list[str]] = {}
        self._views: list[VehicleView] = []
        self._widths = {key: len(label) for key, label in COLUMNS}
        self.plan: tuple[tuple[str, ...], tuple[int, ...]] = ((), ())  # columns, their widths

    def on_mount(self) -> None:
        self.refresh_from([])

    def on_resize(self) -> None:
        self._widths = {key: len(label) for key, label in COLUMNS}
        self.refresh_from(self._views)

    def _available(self) -> int:
        width = self.scrollable_content_region.width or self.app.size.width
        return max(20, width)

    def refresh_from(self, views: list[VehicleView]) -> None:
        if views:
            self._views = views
        for v in self._views:
            for key, cell in row_cells(v).items():
                if key != "ack":
                    self._widths[key] = max(self._widths[key], cell.cell_len)
        order, ack_w = plan_columns(self._widths, self._available())
        plan = order, tuple(ack_w if k == "ack" else self._widths[k] for k in order)
        if plan != self.plan or not self.columns:
            self.plan = plan
            self.clear(columns=True)
            labels = dict(COLUMNS)
            for key, width in zip(*plan, strict=True):
                self.add_column(labels[key], key=key, width=width)
            for vid in self._ids:
                self.add_row(*[Text("-") for _ in order], key=str(vid))
            self._last = {}
        for view in self._views:
            cells = row_cells(view, ack_w)
            sig = [cells[k].markup for k in order]
            if self._last.get(view.vehicle_id) == sig:
                continue
            self._last[view.vehicle_id] = sig
            for key in order:
                self.update_cell(str(view.vehicle_id), key, cells[key])
