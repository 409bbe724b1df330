"""The EMERGENCY LAND-ALL status, from the key press until the operator dismisses it.

Lit in the key handler itself (not on the next repaint), then three phases the operator can tell
apart at a glance (docs/gcs.md shows each):

- `sending`, red: some vehicle is not landing yet; each cell says whether it acked (`...`,
  `acked`, `REJ`) or is landing (`LAND`), the timer counts from the key press;
- `landing`, yellow: every vehicle reports Land mode or the ground, the timer still counts;
- `landed`, green: every vehicle reports the ground and disarmed; the timer stops at the time
  that took ("all landed 16.0 s") and `d` dismisses the panel.
"""

from __future__ import annotations

from rich.text import Text
from textual.widgets import Static

from gcs.model import LandAllStatus, VehicleView
from swarmlink import AckStatus

TITLE = {
    "sending": (" EMERGENCY LAND-ALL ", "bold white on red"),
    "landing": (" ALL VEHICLES LANDING ", "bold black on yellow"),
    "landed": (" LAND-ALL DONE ", "bold black on green"),
}


def _cell(v: VehicleView) -> tuple[str, str]:
    if v.down:
        return "down", "bold black on green"
    if v.landing:
        return "LAND", "bold black on green"
    if v.land_ack is AckStatus.REJECTED:
        return "REJ", "bold white on red"
    if v.land_ack is not None:
        return "acked", "bold black on yellow"
    if v.lost:
        return "LOST", "bold white on red"
    return "...", "bold white on red"


def land_all_text(status: LandAllStatus) -> Text:
    title, style = TITLE[status.phase]
    t = Text()
    t.append(title, style=style)
    if status.phase == "landed":
        t.append(f"  all landed {status.elapsed_s:.1f} s  ", style="bold")
    else:
        t.append(f"  {status.elapsed_s:.1f}s  ", style="bold")
    for v in status.views:
        label, cell_style = _cell(v)
        t.append(f" {v.vehicle_id}:{label} ", style=cell_style)
        t.append(" ")
    t.append("  d: dismiss" if status.phase == "landed" else "  d: hide", style="dim")
    return t


class LandAllPanel(Static):
    DEFAULT_CSS = """
    LandAllPanel { height: auto; width: 100%; display: none; padding: 0 1; border: heavy red; }
    LandAllPanel.-active { display: block; }
    LandAllPanel.-landing { border: heavy yellow; }
    LandAllPanel.-landed { border: heavy green; }
    """

    def __init__(self, **kwargs: object) -> None:
        super().__init__("", **kwargs)  # type: ignore[arg-type]
        self.phase: str = ""  # "" while hidden, else the LandAllStatus phase on screen
        self.text: str = ""  # plain copy of what is on screen, for tests

    def show(self, status: LandAllStatus | None) -> None:
        """Paint the status now (None hides the panel)."""
        if status is None:
            self.phase, self.text = "", ""
            self.remove_class("-active", "-landing", "-landed")
            return
        text = land_all_text(status)
        self.phase, self.text = status.phase, text.plain
        self.add_class("-active")
        self.set_class(status.phase == "landing", "-landing")
        self.set_class(status.phase == "landed", "-landed")
        self.update(text)
