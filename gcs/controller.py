"""What the main screen may ask of the GCS application: a small interface it gets at
construction, so the screen never imports the app (no app <-> screen import cycle).

The app (gcs.app.GcsApp) implements it; the screen reads the model and the mission state
through it and hands commands down as coroutine factories. What the app tells the screen
(event-log lines, the land-all panel) it tells through the screen's own methods.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Any, Protocol

from cvpf import CvpfParams
from gcs.client import SwarmClient
from gcs.mission import MissionResult, Progress
from gcs.mission_file import MissionSpec
from gcs.model import SwarmModel
from swarmconfig import SwarmConfig

#: A command as the screen hands it down: what to ask of the link client once it is open.
CommandFactory = Callable[[SwarmClient], Awaitable[Any]]


class GcsController(Protocol):
    """The app as the screen sees it."""

    @property
    def config(self) -> SwarmConfig: ...

    @property
    def model(self) -> SwarmModel: ...

    @property
    def clock(self) -> Callable[[], float]: ...

    @property
    def t0(self) -> float: ...

    @property
    def mission(self) -> MissionSpec | None: ...

    @property
    def mission_result(self) -> MissionResult | None: ...

    @property
    def mission_progress(self) -> Progress | None: ...

    @property
    def formation(self) -> tuple[str, float, float]:
        """The formation (shape, spacing, heading) last commanded, else the configured one."""
        ...

    @property
    def params(self) -> CvpfParams:
        """The CVPF parameters last broadcast, else the configured ones."""
        ...

    def next_params_version(self) -> int: ...

    def submit(self, factory: CommandFactory) -> None:
        """Run the command in the app's command worker; rejections go to the event log."""

    def stop_mission(self) -> bool:
        """Stop a running mission; False when none runs."""
        ...

    def flush_log(self) -> None:
        """Deliver the event-log lines buffered before the screen was mounted."""
