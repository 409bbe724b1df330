"""The operator's one screen: swarm table, map, summary, event log, land-all status, key bar.

Key handlers never do I/O: they open a dialog or hand a coroutine to the app, which runs it in a
worker (the one exception is EMERGENCY LAND-ALL, whose first burst the app sends from the key
handler). Everything on screen is repainted from the model on one timer (REFRESH_HZ), not per
packet, so a 100-vehicle swarm at 10 Hz costs the same screen work as a quiet one; the land-all
panel is also painted at once on the key press.

Supported terminal sizes: MIN_SIZE (80x24) and up. Below it the screen says so and leaves out
the map and event log; the table, the land-all panel and the key bar (emergency key first)
stay.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

from rich.text import Text
from textual import events
from textual.app import ComposeResult
from textual.binding import Binding, BindingType
from textual.containers import Horizontal, Vertical
from textual.screen import Screen
from textual.widgets import Header, Static

from cvpf import FORMATIONS, CvpfError, CvpfParams, formation_offsets
from gcs.controller import CommandFactory, GcsController
from gcs.dialogs import (
    ConfirmDialog,
    FormationDialog,
    GotoDialog,
    KillDialog,
    ParamsDialog,
    SpacingDialog,
    VehicleSelectDialog,
)
from gcs.widgets import (
    EventLog,
    KeyBar,
    LandAllPanel,
    MapData,
    SwarmMap,
    SwarmSummaryView,
    SwarmTable,
)

if TYPE_CHECKING:
    from collections.abc import Awaitable

    from gcs.client import SwarmClient

REFRESH_HZ = 4.0
#: The smallest terminal (columns, rows) the whole screen is laid out for.
MIN_SIZE = (80, 24)
#: Shapes the `f` key steps through (the dialog offers every shape cvpf knows).
CYCLE = ("line", "triangle", "column", "wedge", "circle", "grid")
SELECTABLE = tuple(s for s in FORMATIONS if s != "custom")


class MainScreen(Screen[None]):
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("t", "takeoff", "takeoff"),
        Binding("l", "land", "land"),
        Binding("h", "hold", "hold"),
        Binding("r", "return_home", "return"),
        Binding("f", "next_formation", "next form"),
        Binding("F", "select_formation", "formation"),
        Binding("g", "goto", "goto"),
        Binding("s", "spacing", "spacing"),
        Binding("p", "params", "params"),
        Binding("v", "select_vehicles", "select"),
        Binding("x", "stop_mission", "stop mission", show=False),
        Binding("d", "dismiss_land_all", "dismiss"),
        Binding("ctrl+k", "kill", "KILL"),
        Binding("q", "quit_gcs", "quit"),
    ]

    def __init__(self, gcs: GcsController) -> None:
        super().__init__()
        self.gcs = gcs  # the app, as far as this screen may use it
        self.targets: tuple[int, ...] = ()  # vehicles the next commands go to; () = all

    def compose(self) -> ComposeResult:
        app = self.gcs
        yield Header(show_clock=False, icon="✈")
        yield Static("", id="too-small")
        yield LandAllPanel(id="land-all")
        yield Static("", id="mission")
        yield SwarmTable(app.model.vehicle_ids, id="table")
        with Horizontal(id="lower"):
            yield SwarmMap(id="map")
            with Vertical(id="side"):
                yield SwarmSummaryView(id="summary")
                yield EventLog(app.clock, app.t0, id="events")
        yield KeyBar(id="keys")

    def on_mount(self) -> None:
        self.title = f"DUSS GCS  {self.gcs.config.name}"
        self.sub_title = f"{len(self.gcs.model.vehicle_ids)} vehicles"  # emergency key: key bar
        self.call_after_refresh(self.gcs.flush_log)
        self._fit(self.app.size.width, self.app.size.height)
        self.repaint()
        self.set_interval(1.0 / REFRESH_HZ, self.repaint)

    def on_screen_suspend(self) -> None:
        self.query_one(KeyBar).display = False  # a dialog shows its own (emergency first)

    def on_screen_resume(self) -> None:
        self.query_one(KeyBar).display = True

    def on_resize(self, event: events.Resize) -> None:
        self._fit(event.size.width, event.size.height)

    def _fit(self, width: int, height: int) -> None:
        """Below MIN_SIZE: say so, and leave out the map and event log (docs/gcs.md)."""
        small = width < MIN_SIZE[0] or height < MIN_SIZE[1]
        self.set_class(small, "-small")
        if small:
            self.query_one("#too-small", Static).update(
                Text(
                    f" terminal {width}x{height} < {MIN_SIZE[0]}x{MIN_SIZE[1]}: map and events "
                    "hidden ",
                    style="bold black on yellow",
                )
            )

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        if action == "dismiss_land_all":
            return self.gcs.model.land_all is not None  # the key shows only with the panel
        return True

    # --- painting ---------------------------------------------------------------------------
    def repaint(self) -> None:
        model = self.gcs.model
        now = model.clock()
        views = model.views(now)
        self.query_one(SwarmTable).refresh_from(views)
        summary = model.summary(now)
        self.query_one(SwarmSummaryView).show(summary, self.targets)
        slots = []
        centre = summary.centroid
        for v in views:
            s = v.state
            if s is None or v.lost or s.slot < 0 or not s.formation:
                continue
            base = s.target if s.target is not None else centre
            if base is not None:
                slots.append((v.vehicle_id, base[0] + s.offset[0], base[1] + s.offset[1]))
        self.query_one(SwarmMap).show(MapData(tuple(views), tuple(slots), summary.target))
        self._paint_mission()
        self.paint_land_all()

    def paint_land_all(self) -> None:
        """The land-all panel from the model, now (the key handler calls this directly)."""
        panel = self.query_one(LandAllPanel)
        status = self.gcs.model.land_all_status()
        shown = panel.phase
        panel.show(status)
        if (status is None) != (shown == ""):
            self.refresh_bindings()  # the dismiss key comes and goes with the panel

    def _paint_mission(self) -> None:
        app = self.gcs
        widget = self.query_one("#mission", Static)
        if app.mission is None:
            widget.display = False
            return
        t = Text()
        t.append(f" mission {app.mission.name} ", style="bold black on cyan")
        res, p = app.mission_result, app.mission_progress
        if res is not None:
            if res.ok:
                t.append("  COMPLETED", style="bold green")
            else:
                t.append(f"  FAILED: {res.reason}", style="bold red")
        elif p is not None:
            done = max(0, p.index + (1 if p.kind == "ok" else 0))
            width = 20
            filled = round(width * done / max(1, p.total))
            t.append(f"  [{'#' * filled}{'-' * (width - filled)}] {done}/{p.total}  ")
            step = "connect" if p.index < 0 else f"step {p.index + 1}: {p.step}"
            t.append(step, style="bold")
            t.append(f"  {p.elapsed_s:.0f}s  {p.detail}")
            t.append("   (x: stop mission)", style="dim")
        widget.update(t)

    def log_event(self, level: str, message: str, at: float | None = None) -> None:
        self.query_one(EventLog).event(level, message, at)

    # --- helpers ----------------------------------------------------------------------------
    def _who(self) -> str:
        return (
            "ALL vehicles" if not self.targets else "vehicles " + ",".join(map(str, self.targets))
        )

    def _confirm_then(self, question: str, detail: str, send: CommandFactory) -> None:
        """One-key confirmation, then hand the coroutine factory to the app's command worker."""

        def done(ok: bool | None) -> None:
            if ok:
                self.gcs.submit(send)
            else:
                self.log_event("info", f"cancelled: {question}")

        self.app.push_screen(ConfirmDialog(question, detail), done)

    def _current_formation(self) -> tuple[str, float, float]:
        return self.gcs.formation

    # --- actions ----------------------------------------------------------------------------
    def action_takeoff(self) -> None:
        alt = self.gcs.config.altitude
        targets = self.targets
        model = self.gcs.model
        status = model.land_all_status()
        if status is None:
            self._confirm_then(
                f"TAKEOFF {self._who()} to {alt:g} m?", "", lambda c: c.takeoff(alt, targets)
            )
            return
        # Never take off under a stale emergency banner unseen: the question names it, and
        # confirming dismisses it, so the panel then shows only a new LAND-ALL.
        outcome = (
            f"done, all landed in {status.elapsed_s:.1f} s"
            if status.phase == "landed"
            else f"NOT done: {status.phase}, {status.elapsed_s:.0f} s"
        )

        def takeoff(c: SwarmClient) -> Awaitable[object]:
            model.dismiss_land_all()
            self.paint_land_all()
            return c.takeoff(alt, targets)

        self._confirm_then(
            f"TAKEOFF {self._who()} to {alt:g} m?",
            f"The EMERGENCY LAND-ALL is still shown ({outcome}); taking off dismisses it.",
            takeoff,
        )

    def action_dismiss_land_all(self) -> None:
        """`d`: the operator has seen the LAND-ALL's outcome; before every vehicle is down it
        asks first (a vehicle may still be coming down)."""
        model = self.gcs.model
        status = model.land_all_status()
        if status is None:
            return

        def dismiss() -> None:
            model.dismiss_land_all()
            self.paint_land_all()
            self.log_event("info", "land-all status dismissed")

        if status.phase == "landed":
            dismiss()
            return
        not_down = [str(v.vehicle_id) for v in status.views if not v.down]
        self.app.push_screen(
            ConfirmDialog(
                "Hide the LAND-ALL status?",
                f"vehicles {','.join(not_down)} are not down and disarmed yet",
            ),
            lambda ok: dismiss() if ok else None,
        )

    def action_land(self) -> None:
        targets = self.targets
        self._confirm_then(
            f"LAND {self._who()}?",
            "normal landing (emergency: ctrl+e / F12)",
            lambda c: c.land(targets),
        )

    def action_hold(self) -> None:
        targets = self.targets
        self.gcs.submit(lambda c: c.hold(targets))

    def action_return_home(self) -> None:
        targets = self.targets
        self._confirm_then(f"RETURN {self._who()} to launch?", "", lambda c: c.return_home(targets))

    def _send_formation(self, shape: str, spacing: float, heading: float) -> None:
        targets = self.targets
        n = len(targets) if targets else len(self.gcs.model.vehicle_ids)
        try:
            formation_offsets(shape, n, spacing, heading)
        except CvpfError as exc:
            self.log_event("reject", f"formation {shape}: {exc}")
            return
        self._confirm_then(
            f"FORMATION {shape} @ {spacing:g} m, heading {heading:g}°, {self._who()}?",
            "slots are assigned from the current positions",
            lambda c: c.set_formation(shape, spacing, heading, targets),
        )

    def action_next_formation(self) -> None:
        shape, spacing, heading = self._current_formation()
        nxt = CYCLE[(CYCLE.index(shape) + 1) % len(CYCLE)] if shape in CYCLE else CYCLE[0]
        self._send_formation(nxt, spacing, heading)

    def action_select_formation(self) -> None:
        shape, spacing, heading = self._current_formation()

        def chosen(result: str | None) -> None:
            if result:
                self._send_formation(result, spacing, heading)

        self.app.push_screen(FormationDialog(SELECTABLE, shape), chosen)

    def action_goto(self) -> None:
        summary = self.gcs.model.summary()
        x, y = summary.target or summary.centroid or (0.0, 0.0)
        targets = self.targets

        def entered(result: dict[str, float | None] | None) -> None:
            if not result:
                return
            gx, gy, speed = result["x"], result["y"], result["speed"]
            assert gx is not None and gy is not None
            sp = "v_limit" if speed is None else f"{speed:g} m/s"
            self._confirm_then(
                f"GOTO {gx:g}, {gy:g} at {sp}, {self._who()}?",
                "",
                lambda c: c.goto(gx, gy, speed, targets),
            )

        self.app.push_screen(GotoDialog(round(x, 1), round(y, 1), None), entered)

    def action_spacing(self) -> None:
        shape, spacing, heading = self._current_formation()

        def entered(result: dict[str, float | None] | None) -> None:
            if result and result["spacing"] is not None and result["heading_deg"] is not None:
                self._send_formation(shape, result["spacing"], result["heading_deg"])

        self.app.push_screen(SpacingDialog(spacing, heading), entered)

    def action_params(self) -> None:
        app = self.gcs
        version = app.next_params_version()
        targets = self.targets

        def entered(params: CvpfParams | None) -> None:
            if params is None:
                return
            self._confirm_then(
                f"BROADCAST CVPF parameters v{version} to {self._who()}?",
                "",
                lambda c: c.set_params(params, version, targets),
            )

        self.app.push_screen(ParamsDialog(app.params, version), entered)

    def action_select_vehicles(self) -> None:
        def chosen(result: tuple[int, ...] | None) -> None:
            if result is None:
                return
            self.targets = result
            self.log_event("info", f"commands now go to {self._who()}")
            self.repaint()

        self.app.push_screen(VehicleSelectDialog(self.gcs.model.vehicle_ids, self.targets), chosen)

    def action_kill(self) -> None:
        targets = self.targets

        def confirmed(ok: bool | None) -> None:
            if ok:
                self.gcs.submit(lambda c: c.kill(targets))
            else:
                self.log_event("info", "kill cancelled")

        self.app.push_screen(KillDialog(targets), confirmed)

    def action_stop_mission(self) -> None:
        app = self.gcs
        if app.mission is None or app.mission_result is not None:
            return

        def done(ok: bool | None) -> None:
            if ok and app.stop_mission():
                app.submit(lambda c: c.hold(()))

        self.app.push_screen(ConfirmDialog("Stop the mission and HOLD every vehicle?"), done)

    def action_quit_gcs(self) -> None:
        def done(ok: bool | None) -> None:
            if ok:
                self.app.exit()

        self.app.push_screen(
            ConfirmDialog(
                "Quit the GCS?",
                "The swarm is NOT landed: agents apply their GCS-loss failsafe (hold, then land).",
            ),
            done,
        )
