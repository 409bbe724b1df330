"""Screen snapshots of the main screen with a fixed clock and fixed states, at the supported
sizes (docs/gcs.md): in formation at 80x24, 100x30 and 200x50, and the land-all panel while
sending (100x30) and done (80x24).

Regenerate after an intended change: pytest tests/gcs/test_snapshots.py --snapshot-update, then
look at the SVGs under __snapshots__/ before committing them.
"""

from __future__ import annotations

from typing import Any

import pytest
from textual.pilot import Pilot

from cvpf import formation_offsets
from gcs.app import GcsApp
from gcs.widgets import EventLog, SwarmTable
from swarmconfig import sitl_swarm
from swarmlink import Ack, AckStatus, VehicleState

T = 1000.0
SIZES = [(80, 24), (100, 30), (200, 50)]


def fixed_app() -> GcsApp:
    """Offline GCS (display only) with a clock that never moves."""
    return GcsApp(sitl_swarm(3, name="snapshot"), clock=lambda: T, connect=False)


def fill(app: GcsApp) -> None:
    offs = formation_offsets("triangle", 3, 8.0)
    errs = ((0.3, -0.2), (0.0, 0.4), (-0.5, 0.1))
    for i, vid in enumerate((1, 2, 3)):
        o, e = offs[i], errs[i]
        app.model.update(
            VehicleState(
                vid,
                T,
                (30.0 + o[0] + e[0], 12.0 + o[1] + e[1], 10.0 + 0.1 * i),
                (1.2, 0.4, 0.0),
                seq=100 + i,
                mode="OFFBOARD",
                armed=True,
                in_air=True,
                battery=0.81 - 0.05 * i,
                agent_state="formation",
                formation="triangle",
                slot=i,
                offset=(float(o[0]), float(o[1])),
                spacing=8.0,
                target=(30.0, 12.0),
                params_version=2 if vid != 3 else 1,
                neighbours=tuple(v for v in (1, 2, 3) if v != vid),
            ),
            now=T - 0.1 * i,
        )
    app.log_event("cmd", "formation triangle 8 m 0 deg -> all")
    for vid in (1, 2, 3):
        app.log_event("ack", f"vehicle {vid} accepted formation triangle 8 m 0 deg")
        app.model.record_ack(
            Ack(4, vid, AckStatus.ACCEPTED), "formation triangle 8 m 0 deg", "triangle 8m 0°"
        )
    app.log_event("reject", "vehicle 3 rejected CVPF params v2: zoom must be >= v_limit / a_max")
    app.model.record_ack(
        Ack(5, 3, AckStatus.REJECTED, "zoom must be >= v_limit / a_max"),
        "CVPF params v2",
        "params v2",
    )


def log_at_end(log: EventLog) -> bool:
    """Every line written is laid out and the newest is in view (RichLog scrolls to the end
    only after the next refresh: a snapshot taken before it shows older lines)."""
    return (not log.lines_text or bool(log.lines)) and log.is_vertical_scroll_end


async def settle(pilot: Pilot[Any]) -> None:
    """Repaint until the table's column plan stops changing (it depends on the laid-out
    width, known only after a layout pass) and the event log shows its newest line, so the
    snapshot is of the settled screen."""
    app = pilot.app
    table = app.screen_stack[0].query_one(SwarmTable)
    log = app.screen_stack[0].query_one(EventLog)
    for _ in range(50):
        plan = table.plan
        app.screen_stack[0].repaint()  # type: ignore[attr-defined]
        await pilot.pause()
        if table.plan == plan and log_at_end(log):
            return
    raise AssertionError(
        f"the screen never settled: table {table.plan}, event log at end {log_at_end(log)}"
    )


async def prepare(pilot: Pilot[Any]) -> None:
    app = pilot.app
    assert isinstance(app, GcsApp)
    await pilot.pause()  # let the main screen compose
    fill(app)
    await settle(pilot)


async def prepare_land_all(pilot: Pilot[Any]) -> None:
    await prepare(pilot)
    app = pilot.app
    assert isinstance(app, GcsApp)
    app.model.start_land_all(now=T)
    app.model.land_all_ack(1, AckStatus.ACCEPTED)
    app.model.land_all_ack(2, AckStatus.ACCEPTED)
    app.model.update(
        VehicleState(
            1,
            T,
            (26.0, 14.0, 9.0),
            (0.0, 0.0, -0.7),
            seq=101,
            mode="LAND",
            armed=True,
            in_air=True,
            battery=0.8,
            agent_state="emergency_land",
        ),
        now=T,
    )
    await settle(pilot)


async def prepare_land_all_done(pilot: Pilot[Any]) -> None:
    """Every vehicle landed and disarmed 16 s after the key press (PX4 reports OFFBOARD)."""
    await prepare(pilot)
    app = pilot.app
    assert isinstance(app, GcsApp)
    app.model.start_land_all(now=T - 16.0)
    for vid in (1, 2, 3):
        app.model.land_all_ack(vid, AckStatus.ACCEPTED)
        app.model.update(
            VehicleState(
                vid,
                T,
                (20.0 + 8 * vid, 12.0, 0.0),
                (0.0, 0.0, 0.0),
                seq=100 + vid,
                mode="OFFBOARD",
                armed=False,
                in_air=False,
                battery=0.7,
                agent_state="landed",
            ),
            now=T,
        )
    await settle(pilot)


@pytest.mark.parametrize("size", SIZES, ids=lambda s: f"{s[0]}x{s[1]}")
def test_main_screen_in_formation(snap_compare: Any, size: tuple[int, int]) -> None:
    assert snap_compare(fixed_app(), terminal_size=size, run_before=prepare)


def test_main_screen_during_land_all(snap_compare: Any) -> None:
    assert snap_compare(fixed_app(), terminal_size=(100, 30), run_before=prepare_land_all)


def test_main_screen_after_land_all_done(snap_compare: Any) -> None:
    assert snap_compare(fixed_app(), terminal_size=(80, 24), run_before=prepare_land_all_done)
