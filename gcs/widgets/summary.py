"""Swarm summary: formation, formation error, minimum separation now, CVPF version per vehicle.

Minimum separation at or below the 3 m collision radius (docs/metrics.md) is shown in reverse red;
differing CVPF parameter versions are shown in yellow so a half-applied broadcast is obvious.
"""

from __future__ import annotations

import math

from rich.text import Text
from textual.widgets import Static

from cvpf import R_COLL_M as R_COLL
from gcs.model import SwarmSummary


def summary_text(s: SwarmSummary, targets: tuple[int, ...] = ()) -> Text:
    t = Text()
    t.append("formation ", style="bold")
    t.append(f"{s.formation or '-'}")
    if s.spacing > 0:
        t.append(f" @ {s.spacing:g} m")
    t.append("   e_F ", style="bold")
    if math.isfinite(s.formation_error):
        style = (
            "green" if s.formation_error <= 0.5 else ("yellow" if s.formation_error <= 2 else "red")
        )
        t.append(f"{s.formation_error:.2f} m", style=style)
    else:
        t.append("-")
    t.append("   min sep ", style="bold")
    if math.isfinite(s.min_separation):
        style = (
            "bold white on red"
            if s.min_separation <= R_COLL
            else ("yellow" if s.min_separation <= 2 * R_COLL else "green")
        )
        t.append(f"{s.min_separation:.1f} m", style=style)
        if s.min_pair:
            t.append(f" ({s.min_pair[0]}-{s.min_pair[1]})", style="dim")
    else:
        t.append("-")
    t.append("\n")
    t.append("vehicles ", style="bold")
    style = "green" if s.reporting == s.total else "bold white on red"
    t.append(f"{s.reporting}/{s.total}", style=style)
    t.append("   target ", style="bold")
    t.append("-" if s.target is None else f"{s.target[0]:.1f}, {s.target[1]:.1f}")
    t.append("   cmd to ", style="bold")
    t.append(
        "all" if not targets else ",".join(map(str, targets)),
        style="" if not targets else "bold black on yellow",
    )
    t.append("\n")
    t.append("CVPF params ", style="bold")
    versions = sorted(set(s.params_versions.values()))
    if not versions:
        t.append("-")
    elif len(versions) == 1:
        t.append(f"v{versions[0]} on all", style="green")
    else:
        groups = []
        for ver in versions:
            ids = [str(vid) for vid, v in sorted(s.params_versions.items()) if v == ver]
            groups.append(f"v{ver}: {','.join(ids)}")
        t.append("  ".join(groups), style="yellow")
    if s.failsafes:
        t.append("\n")
        t.append("FAILSAFE ", style="bold white on red")
        t.append(
            "  ".join(f"{vid}: {fs}" for vid, fs in sorted(s.failsafes.items())), style="bold red"
        )
    return t


class SwarmSummaryView(Static):
    DEFAULT_CSS = """
    SwarmSummaryView { height: auto; border: round $secondary; padding: 0 1; }
    """

    def __init__(self, **kwargs: object) -> None:
        super().__init__("", **kwargs)  # type: ignore[arg-type]
        self.border_title = "swarm"
        self._last: str = ""

    def show(self, s: SwarmSummary, targets: tuple[int, ...] = ()) -> None:
        text = summary_text(s, targets)
        if text.markup != self._last:
            self._last = text.markup
            self.update(text)
