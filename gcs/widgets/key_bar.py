"""The key bar at the foot of the screen: the emergency key first, always whole, then the rest.

Textual's Footer is one row that scrolls: at 100 columns it dropped `q quit` and the emergency
key off its right end. This bar puts EMERGENCY LAND-ALL first and wraps the other keys onto
more rows instead of dropping them, so every key of the screen is visible at every supported
width (docs/gcs.md: 80 columns and up).
"""

from __future__ import annotations

from collections.abc import Sequence

from rich.text import Text
from textual.geometry import Size
from textual.widget import Widget

EMERGENCY_ACTION = "emergency_land_all"
EMERGENCY_LABEL = "^e/F12 EMERGENCY LAND-ALL"
GAP = 2


def key_bar_text(keys: Sequence[tuple[str, str]], width: int) -> Text:
    """The emergency label, then `key description` items packed greedily into rows of `width`
    cells; a row breaks between items, never inside one."""
    t = Text(no_wrap=True, overflow="crop")
    t.append(EMERGENCY_LABEL, style="bold white on red")
    used = len(EMERGENCY_LABEL)
    for key, desc in keys:
        item = len(key) + 1 + len(desc)
        if used + GAP + item > width and used > 0:
            t.append("\n")
            used = 0
        elif used > 0:
            t.append(" " * GAP)
            used += GAP
        t.append(key, style="bold reverse" if desc.isupper() else "bold")
        t.append(" " + desc)
        used += item
    return t


class KeyBar(Widget):
    """Shows the screen's active bindings (those with show=True), emergency first."""

    DEFAULT_CSS = """
    KeyBar { dock: bottom; height: auto; width: 100%; background: $footer-background;
             color: $footer-foreground; }
    """

    def __init__(self, **kwargs: object) -> None:
        super().__init__(**kwargs)  # type: ignore[arg-type]
        self._shown: tuple[tuple[str, str], ...] = ()

    def keys(self) -> list[tuple[str, str]]:
        """(key as displayed, description) of every shown binding but the emergency one."""
        out: list[tuple[str, str]] = []
        seen: set[str] = set()
        for active in self.screen.active_bindings.values():
            b = active.binding
            if not b.show or b.action == EMERGENCY_ACTION or b.action in seen:
                continue
            seen.add(b.action)
            out.append((self.app.get_key_display(b), b.description))
        return out

    def render(self) -> Text:
        self._shown = tuple(self.keys())
        return key_bar_text(self._shown, max(1, self.size.width))

    def get_content_height(self, container: Size, viewport: Size, width: int) -> int:
        """Rows for the width being laid out (render() only knows the previous size)."""
        return len(key_bar_text(self.keys(), max(1, width)).plain.split("\n"))

    def on_mount(self) -> None:
        self.screen.bindings_updated_signal.subscribe(self, self._bindings_changed)

    def on_unmount(self) -> None:
        self.screen.bindings_updated_signal.unsubscribe(self)

    def _bindings_changed(self, _screen: object) -> None:
        # focus moves inside a dialog publish this often; redraw (and re-lay out: the bar may
        # need another row) only when the keys shown change
        if tuple(self.keys()) != self._shown:
            self.refresh(layout=True)
