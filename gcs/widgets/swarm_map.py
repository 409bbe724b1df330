"""Top-down map of the swarm: vehicles, their formation slots, the target and a short trail.

The view follows the swarm (centred on its centroid) and picks a round scale so the whole swarm,
its slots and the target fit; the scale bar and the north arrow are always drawn. Terminal cells
are about twice as tall as wide, so one row covers two columns' worth of metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rich.text import Text
from textual.widget import Widget

from gcs.model import VehicleView

NICE = (1.0, 2.0, 2.5, 5.0)
MIN_M_PER_COL = 0.25
MARGIN = 1.15


def vehicle_glyph(vid: int) -> str:
    """1-9, then A-Z for 10-35, then a dot: one character that names the vehicle."""
    if 1 <= vid <= 9:
        return str(vid)
    if 10 <= vid <= 35:
        return chr(ord("A") + vid - 10)
    return "●"


def nice_ceil(x: float) -> float:
    """Smallest 'round' number (1, 2, 2.5, 5 x 10^k) >= x."""
    if x <= 0:
        return NICE[0]
    k = math.floor(math.log10(x))
    for base in (*NICE, 10.0):
        v = base * 10.0**k
        if v >= x * (1 - 1e-9):
            return v
    return 10.0 ** (k + 1)  # pragma: no cover


def nice_floor(x: float) -> float:
    """Largest 'round' number (1, 2, 5 x 10^k) <= x."""
    if x <= 0:
        return 0.0
    k = math.floor(math.log10(x))
    best = 10.0**k
    for base in (1.0, 2.0, 5.0):
        if base * 10.0**k <= x:
            best = base * 10.0**k
    return best


def _snap(v: float) -> int:
    """Nearest integer, halves up (Python's round() sends halves to even, a second boundary)."""
    return math.floor(v + 0.5)


@dataclass(frozen=True)
class MapData:
    """What the map draws, built by the screen from the model."""

    vehicles: tuple[VehicleView, ...]
    slots: tuple[tuple[int, float, float], ...]  # (vehicle id, x, y) absolute slot positions
    target: tuple[float, float] | None


def render_map(data: MapData, width: int, height: int) -> Text:
    """Draw the map into `width` x `height` cells (last row: scale bar)."""
    rows = max(1, height - 1)
    grid = [[" "] * width for _ in range(rows)]
    styles: list[list[str]] = [[""] * width for _ in range(rows)]
    pts = [v.state.position[:2] for v in data.vehicles if v.state is not None and not v.lost]
    if not pts or width < 10 or rows < 3:
        text = Text("no vehicle positions yet".center(width)[:width], style="dim")
        text.append("\n" * (height - 1))
        return text
    cx = sum(p[0] for p in pts) / len(pts)
    cy = sum(p[1] for p in pts) / len(pts)
    extra = [(x, y) for _, x, y in data.slots]
    if data.target is not None:
        extra.append(data.target)
    ext_x = max(abs(x - cx) for x, _ in (*pts, *extra)) * MARGIN + 1.0
    ext_y = max(abs(y - cy) for _, y in (*pts, *extra)) * MARGIN + 1.0
    m = nice_ceil(max(2 * ext_x / width, ext_y / rows, MIN_M_PER_COL))  # metres per column
    # Cells are centred on a world-fixed lattice (columns every m, rows every 2m metres, one
    # through the origin), and the view moves by whole cells. A position is then rounded from
    # its distance to a lattice point, not to the middle of the view: vehicles at y = 0.0 stay
    # on one row whatever a few cm of noise, where rounding from the view's half-cell centre
    # put them on two (issue 13).
    col0, row0 = width // 2, rows // 2
    ccol, crow = _snap(cx / m), _snap(cy / (2 * m))  # lattice cell drawn at (row0, col0)

    def cell(x: float, y: float) -> tuple[int, int] | None:
        col = col0 + _snap(x / m) - ccol
        row = row0 - (_snap(y / (2 * m)) - crow)
        if 0 <= col < width and 0 <= row < rows:
            return row, col
        return None

    def put(x: float, y: float, ch: str, style: str) -> None:
        rc = cell(x, y)
        if rc is not None:
            grid[rc[0]][rc[1]] = ch
            styles[rc[0]][rc[1]] = style

    for v in data.vehicles:
        for x, y in v.trail:
            put(x, y, "·", "grey50")
    for _vid, x, y in data.slots:
        put(x, y, "○", "cyan")
    if data.target is not None:
        put(data.target[0], data.target[1], "✚", "bold yellow")
    for v in data.vehicles:
        if v.state is None or v.lost:
            continue
        style = "bold white on red" if v.stale else "bold green"
        if v.state.failsafe:
            style = "bold white on red"
        put(v.state.position[0], v.state.position[1], vehicle_glyph(v.vehicle_id), style)

    header = f" N↑  centre {cx:.0f},{cy:.0f} m "
    for i, ch in enumerate(header[:width]):
        grid[0][i] = ch
        styles[0][i] = "bold"
    text = Text()
    for r in range(rows):
        for c in range(width):
            text.append(grid[r][c], style=styles[r][c] or None)
        text.append("\n")
    bar_m = nice_floor(m * width / 4)
    bar_cols = max(2, round(bar_m / m))
    bar = "├" + "─" * (bar_cols - 2) + "┤" + f" {bar_m:g} m"
    legend = "   ○ slot  ✚ target  · trail"
    text.append((bar + legend)[:width], style="bold")
    return text


class SwarmMap(Widget):
    """The map widget: `show(data)` stores what to draw; painting happens on Textual's refresh."""

    DEFAULT_CSS = """
    SwarmMap { height: 1fr; min-height: 8; border: round $primary; }
    """

    def __init__(self, **kwargs: object) -> None:
        super().__init__(**kwargs)  # type: ignore[arg-type]
        self._data = MapData((), (), None)
        self.border_title = "map"

    def show(self, data: MapData) -> None:
        if data != self._data:
            self._data = data
            self.refresh()

    def render(self) -> Text:
        return render_map(self._data, self.content_size.width, self.content_size.height)
