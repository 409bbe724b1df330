"""The table, map and summary repaint from VehicleState messages that arrive over the link."""

from __future__ import annotations

import asyncio
import time

from rich.text import Text

from gcs import SwarmClient
from gcs.app import GcsApp
from gcs.widgets import SwarmMap, SwarmTable
from gcs.widgets.swarm_map import MapData, nice_ceil, nice_floor, render_map, vehicle_glyph
from tests.gcs.linkswarm import LinkSwarm, swarm_config, wait_until


class Clock:
    """The GCS's clock, advanced by the test (the link itself uses real time)."""

    def __init__(self) -> None:
        self.offset = 0.0

    def __call__(self) -> float:
        return time.monotonic() + self.offset


def cell(table: SwarmTable, vid: int, col: str) -> str:
    value = table.get_cell(str(vid), col)
    return value.plain if isinstance(value, Text) else str(value)


async def test_table_map_and_summary_follow_the_link(ports: object) -> None:
    cfg = swarm_config(ports)
    clock = Clock()
    async with LinkSwarm(cfg) as swarm:
        app = GcsApp(cfg, clock=clock)
        async with app.run_test(size=(120, 36)) as pilot:
            await wait_until(lambda: app.client is not None, what="link open")
            table = app.screen.query_one(SwarmTable)
            assert cell(table, 1, "link") == "NO DATA"
            for vid, x in ((1, 0.0), (2, 8.0), (3, 16.0)):
                swarm[vid].send_state(
                    position=(x, 5.0, 9.5),
                    agent_state="formation",
                    mode="OFFBOARD",
                    armed=True,
                    in_air=True,
                    battery=0.72,
                    formation="line",
                    slot=vid - 1,
                    offset=(x - 8.0, 0.0),
                    spacing=8.0,
                    target=(8.0, 5.0),
                    neighbours=(1, 2, 3),
                    params_version=3,
                )
            await wait_until(lambda: cell(table, 3, "state") == "formation", what="table repaint")
            assert cell(table, 2, "mode") == "OFFBOARD"
            assert cell(table, 2, "batt") == "72%"
            assert cell(table, 2, "alt") == "9.5"
            assert cell(table, 3, "pos").replace(" ", "") == "16.0,5.0"
            assert cell(table, 1, "err") == "0.00"
            summary = str(app.screen.query_one("#summary").render())
            assert "line @ 8 m" in summary and "min sep 8.0 m" in summary and "v3 on all" in summary
            rendered = render_map(app.screen.query_one(SwarmMap)._data, 60, 20).plain
            assert all(g in rendered for g in "123○✚")
            # vehicle 2 falls silent: after STALE_AFTER_S its row says STALE
            swarm.silent.add(2)
            clock.offset += 2.0
            await wait_until(lambda: cell(table, 2, "link").startswith("STALE"), what="stale mark")
            clock.offset += 10.0
            await wait_until(lambda: cell(table, 2, "link").startswith("LOST"), what="lost mark")
            # a failsafe appears in the table, the summary and the event log
            swarm[3].send_state(failsafe="gcs_lost_hold", agent_state="hold")
            await wait_until(lambda: "gcs_lost_hold" in cell(table, 3, "state"), what="failsafe")
            log = app.screen.query_one("#events").lines_text  # type: ignore[attr-defined]
            assert any("failsafe vehicle 3: gcs_lost_hold -> hold" in ln for ln in log)
            # the autopilot's own words, passed on by the agent, say why
            swarm[3].send_text("critical", "Geofence: exceeding maximum distance to Home")
            await wait_until(
                lambda: any("Geofence" in ln for ln in log), what="autopilot text in the log"
            )
            assert any(
                ln == "autopilot vehicle 3 critical: Geofence: exceeding maximum distance to Home"
                for ln in log
            ), log[-3:]
            await pilot.pause(0.01)


async def test_autopilot_texts_once_per_repeat_with_link_losses_counted(ports: object) -> None:
    """PX4 repeats "Preflight Fail: ..." every 2 s while it holds: one line a TEXT_REPEAT_S per
    vehicle and text; a gap in the vehicle's text seq is named."""
    cfg = swarm_config(ports)
    events: list[tuple[str, str]] = []
    async with LinkSwarm(cfg) as swarm:
        client = await SwarmClient.open(cfg, on_event=lambda lvl, msg: events.append((lvl, msg)))
        try:
            texts = lambda: [m for lvl, m in events if lvl == "autopilot"]  # noqa: E731
            v1, v2 = swarm[1], swarm[2]
            v1.send_text("critical", "Preflight Fail: No valid data from Baro 0")
            v1.send_text("critical", "Preflight Fail: No valid data from Baro 0")
            v2.send_text("warning", "Preflight Fail: No valid data from Baro 0")
            v1.send_text("error", "Failsafe activated", seq=5)  # 3 and 4 lost on the way
            await wait_until(lambda: len(texts()) >= 3, what="three texts shown")
            await asyncio.sleep(0.2)  # nothing else comes
            assert sorted(texts()) == [
                "vehicle 1 critical: Preflight Fail: No valid data from Baro 0",
                "vehicle 1 error: Failsafe activated (2 earlier texts lost)",
                "vehicle 2 warning: Preflight Fail: No valid data from Baro 0",
            ]
        finally:
            await client.close()


def test_map_scale_and_glyphs() -> None:
    assert nice_ceil(3.1) == 5.0 and nice_ceil(0.4) == 0.5 and nice_ceil(20) == 20
    assert nice_floor(37) == 20 and nice_floor(7) == 5
    assert [vehicle_glyph(v) for v in (1, 9, 10, 35, 36)] == ["1", "9", "A", "Z", "●"]
    empty = render_map(MapData((), (), None), 40, 10).plain
    assert "no vehicle positions yet" in empty
