"""The EMERGENCY LAND-ALL status: one cell per vehicle until every vehicle is landing.

Shown the instant the emergency key is pressed and kept until every vehicle reports Land mode
(or the ground); each cell says whether that vehicle acked and whether it is landing yet.
"""

from __future__ import annotations

from rich.text import Text
from textual.widgets import Static

from gcs.model import VehicleView
from swarmlink import AckStatus


def land_all_text(views: list[VehicleView], elapsed_s: float) -> Text:
    done = all(v.landing for v in views)
    t = Text()
    if done:
        t.append(" ALL VEHICLES LANDING ", style="bold black on green")
    else:
        t.append(" EMERGENCY LAND-ALL ", style="bold white on red")
    t.append(f"  {elapsed_s:.1f}s  ", style="bold")
    for v in views:
        if v.landing:
            label, style = "LAND", "bold black on green"
        elif v.land_ack is not None and v.land_ack is not AckStatus.REJECTED:
            label, style = "acked", "bold black on yellow"
        elif v.land_ack is AckStatus.REJECTED:
            label, style = "REJ", "bold white on red"
        else:
            label, style = "...", "bold white on red"
        t.append(f" {v.vehicle_id}:{label} ", style=style)
        t.append(" ")
    return t


class LandAllPanel(Static):
    DEFAULT_CSS = """
    LandAllPanel { height: auto; width: 100%; display: none; padding: 0 1; border: heavy red; }
    LandAllPanel.-active { display: block; }
    LandAllPanel.-done { border: heavy green; }
    """

    def show(self, views: list[VehicleView], elapsed_s: float) -> None:
        self.add_class("-active")
        self.set_class(all(v.landing for v in views), "-done")
        self.update(land_all_text(views, elapsed_s))
