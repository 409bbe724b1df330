"""The Textual GCS application: the link client in a worker, the main screen, the emergency key.

EMERGENCY LAND-ALL is bound here, at app level with priority, on two non-printable keys (ctrl+e
and F12): it fires whatever widget has focus (an Input's own ctrl+e included) and whatever dialog
is open; it closes the dialogs so the per-vehicle land-all status is visible, and it needs no
confirmation. Quitting never lands the swarm: the agents' GCS-loss failsafe decides.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable
from pathlib import Path, PurePath
from typing import Any, ClassVar

from textual.app import App
from textual.binding import Binding, BindingType
from textual.screen import ModalScreen, Screen
from textual.worker import Worker

from cvpf import CvpfParams
from duss.errors import DussError
from gcs.client import SwarmClient
from gcs.controller import CommandFactory
from gcs.mission import Mission, MissionResult, Progress
from gcs.mission_file import MissionSpec
from gcs.model import SwarmModel
from gcs.screens import MainScreen
from swarmconfig import SwarmConfig

_HERE = Path(__file__).parent


class GcsApp(App[None]):
    CSS_PATH: ClassVar[list[str | PurePath]] = [_HERE / "screens" / "main.tcss"]
    TITLE = "DUSS GCS"
    ENABLE_COMMAND_PALETTE = False
    BINDINGS: ClassVar[list[BindingType]] = [
        Binding("ctrl+e", "emergency_land_all", "EMERGENCY LAND-ALL", priority=True),
        Binding("f12", "emergency_land_all", "EMERGENCY LAND-ALL", priority=True, show=False),
        Binding("ctrl+q", "quit_gcs", "quit", show=False, priority=True),
    ]

    def __init__(
        self,
        config: SwarmConfig,
        *,
        clock: Callable[[], float] = time.monotonic,
        connect: bool = True,
        mission: MissionSpec | None = None,
        run_dir: Path | None = None,
        epoch: float | None = None,
    ) -> None:
        super().__init__()
        self.config = config
        self.mission = mission
        self.run_dir = run_dir
        self.epoch = epoch
        self.mission_result: MissionResult | None = None
        self.mission_progress: Progress | None = None
        self._mission_worker: Worker[None] | None = None
        self._mission: Mission | None = None  # the mission file being flown, for stop()
        self.clock = clock
        self.t0 = clock()
        self.model = SwarmModel(config.vehicle_ids, clock=clock)
        self.connect = connect
        self.client: SwarmClient | None = None
        self._pending_log: list[tuple[str, str, float]] = []

    def get_default_screen(self) -> Screen[Any]:
        return MainScreen(self)

    def on_mount(self) -> None:
        if self.connect:
            self.run_worker(self._link(), name="swarm-link", group="link", exit_on_error=False)
        else:
            self.log_event("warn", "offline: no swarm link (display only)")

    # --- link -------------------------------------------------------------------------------
    async def _link(self) -> None:
        try:
            client = await SwarmClient.open(
                self.config, model=self.model, clock=self.clock, on_event=self.log_event
            )
        except DussError as exc:
            self.log_event("failsafe", f"swarm link not open: {exc}")
            return
        self.client = client
        self.log_event("info", f"swarm link open on {self.config.gcs_host}:{client.port}")
        if self.mission is not None:
            self._mission_worker = self.run_worker(
                self._fly(client, self.mission),
                name="mission",
                group="mission",
                exit_on_error=False,
            )
        try:
            await client.run()
        finally:
            self.client = None
            await client.close()

    async def _fly(self, client: SwarmClient, spec: MissionSpec) -> None:
        """Fly a mission file from the TUI; the operator keeps every key (and the emergency)."""
        from flightlog import EventLogWriter

        events = EventLogWriter(self.run_dir / "events.csv") if self.run_dir else None
        mission = self._mission = Mission(client, events=events, epoch=self.epoch)

        def both(level: str, message: str) -> None:
            self.log_event(level, message)
            mission.client_event(level, message)

        client.on_event = both
        self.log_event("info", f"mission {spec.name}: {len(spec.steps)} steps")
        try:
            result = await mission.run(spec, self._on_progress)
        except asyncio.CancelledError:
            self.log_event("warn", f"mission {spec.name} stopped by the operator")
            self.mission_result = MissionResult(spec.name, False, (), "stopped by the operator")
            raise
        finally:
            client.on_event = self.log_event
            if events is not None:
                events.close()
        self.mission_result = result
        if result.ok:
            self.log_event("info", f"mission {spec.name} completed")
        else:
            self.log_event("reject", f"mission {spec.name} FAILED: {result.reason}")

    def _on_progress(self, p: Progress) -> None:
        self.mission_progress = p
        if p.kind in ("start", "ok", "fail"):
            step = "connect" if p.index < 0 else f"step {p.index + 1}/{p.total} {p.step}"
            level = {"start": "info", "ok": "ack", "fail": "reject"}[p.kind]
            text = {
                "start": "start",
                "ok": f"ok ({p.elapsed_s:.1f} s)",
                "fail": f"FAILED: {p.detail}",
            }[p.kind]
            self.log_event(level, f"mission {step}: {text}")

    def stop_mission(self) -> bool:
        """Cancel a running mission (the swarm keeps its last command). True if one ran.

        The mission is stopped as well as its worker cancelled: a cancel alone can be lost
        (Mission.stop says when), and the mission's next step would then command the swarm."""
        w = self._mission_worker
        if w is None or w.is_finished:
            return False
        if self._mission is not None:
            self._mission.stop()
        w.cancel()
        return True

    def submit(self, factory: CommandFactory) -> None:
        """Run a command in a worker (never in the key handler); errors go to the event log."""
        client = self.client
        if client is None:
            self.log_event("reject", "swarm link not open: command not sent")
            return
        self.run_worker(self._command(factory(client)), group="commands", exit_on_error=False)

    async def _command(self, aw: Awaitable[Any]) -> None:
        try:
            await aw
        except DussError as exc:  # MessageError, CommandError, LinkError: one family
            self.log_event("reject", str(exc))

    # --- what the screen needs from the client ----------------------------------------------
    @property
    def formation(self) -> tuple[str, float, float]:
        if self.client is not None:
            return self.client.formation
        f = self.config.formation
        return f.shape, f.spacing, f.heading_deg

    @property
    def params(self) -> CvpfParams:
        return self.client.params if self.client is not None else self.config.cvpf

    def next_params_version(self) -> int:
        reported = [v.state.params_version for v in self.model.views() if v.state is not None]
        sent = self.client.params_version if self.client is not None else 0
        return max([sent, *reported]) + 1

    def _main(self) -> MainScreen | None:
        stack = self.screen_stack
        return stack[0] if stack and isinstance(stack[0], MainScreen) else None

    def log_event(self, level: str, message: str) -> None:
        """Append to the event log (buffered until the main screen is mounted)."""
        self._pending_log.append((level, message, self.clock()))
        self.flush_log()

    def flush_log(self) -> None:
        main = self._main()
        if main is None or not main.is_mounted:
            return
        pending, self._pending_log = self._pending_log, []
        for level, message, at in pending:
            main.log_event(level, message, at)

    # --- actions ----------------------------------------------------------------------------
    def action_emergency_land_all(self) -> None:
        """The first burst leaves and the panel lights here, in the key handler: in an
        emergency the operator's feedback must not wait for the next repaint."""
        while len(self.screen_stack) > 1 and isinstance(self.screen, ModalScreen):
            self.pop_screen()
        self.stop_mission()  # no mission step may command anything after this
        self.log_event("emergency", "EMERGENCY LAND-ALL sent to every vehicle")
        client = self.client
        if client is None:
            self.model.start_land_all()
            self.log_event("failsafe", "swarm link not open: LAND-ALL could not be sent")
        else:
            progress = client.begin_land_all()
            self.run_worker(
                self._command(client.finish_land_all(progress)),
                group="emergency",
                exit_on_error=False,
            )
        main = self._main()
        if main is not None and main.is_mounted:
            main.paint_land_all()

    def action_quit_gcs(self) -> None:
        main = self.screen_stack[0]
        if isinstance(main, MainScreen):
            if isinstance(self.screen, ModalScreen):
                return
            main.action_quit_gcs()
