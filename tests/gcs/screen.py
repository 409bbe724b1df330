"""The terminal as the operator sees it, for Pilot tests: one string per row.

Textual's compositor renders the top screen with whatever shows through from below (a dialog
over the dimmed main screen), exactly what reaches the terminal, minus the colours.
"""

from __future__ import annotations

from typing import Any

from textual.app import App


def screen_lines(app: App[Any]) -> list[str]:
    return [strip.text for strip in app.screen._compositor.render_strips()]


def screen_text(app: App[Any]) -> str:
    return "\n".join(screen_lines(app))
