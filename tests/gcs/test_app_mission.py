"""A mission flown from the TUI (`duss gcs --mission`): progress on screen, keys stay live."""

from __future__ import annotations

from pathlib import Path

from flightlog import read_events
from gcs import parse_mission
from gcs.app import GcsApp
from swarmlink import CommandKind
from tests.gcs.linkswarm import LinkSwarm, patient, swarm_config, wait_until

POS = {1: (0.0, 0.0), 2: (8.0, 0.0), 3: (16.0, 0.0)}


async def test_mission_from_the_tui_completes_and_logs(ports: object, tmp_path: Path) -> None:
    cfg = swarm_config(ports)
    spec = parse_mission(
        {"name": "tui", "steps": [{"hover": 0.3}, {"set_formation": {"shape": "wedge"}}]}
    )
    async with LinkSwarm(cfg) as swarm:
        swarm.airborne(POS)
        swarm.stream()
        app = GcsApp(cfg, mission=spec, run_dir=tmp_path)
        patient(app)
        async with app.run_test(size=(120, 36)):
            await wait_until(lambda: app.mission_result is not None, timeout=15, what="mission end")
            assert app.mission_result is not None and app.mission_result.ok
            await wait_until(
                lambda: "COMPLETED" in str(app.screen.query_one("#mission").render()),
                what="COMPLETED on screen",
            )
    assert all(CommandKind.SET_FORMATION in v.kinds() for v in swarm.all())
    assert swarm[1].commands[-1].shape == "wedge"
    kinds = [e.kind for e in read_events(tmp_path / "events.csv")]
    assert "formation" in kinds


async def test_emergency_key_stops_a_running_mission(ports: object) -> None:
    cfg = swarm_config(ports)
    spec = parse_mission(
        {"name": "tui", "steps": [{"hover": 60}, {"set_formation": {"shape": "wedge"}}]}
    )
    async with LinkSwarm(cfg) as swarm:
        swarm.airborne(POS)
        swarm.stream()
        app = GcsApp(cfg, mission=spec)
        patient(app)
        async with app.run_test(size=(120, 36)) as pilot:
            await wait_until(
                lambda: app.mission_progress is not None and app.mission_progress.index == 0,
                what="hover step",
            )
            await pilot.press("f12")
            await wait_until(
                lambda: all(CommandKind.LAND_ALL in v.kinds() for v in swarm.all()), what="LAND_ALL"
            )
            await wait_until(lambda: app.mission_result is not None, what="mission stopped")
            assert app.mission_result is not None and not app.mission_result.ok
            assert "stopped by the operator" in app.mission_result.reason
    assert all(CommandKind.SET_FORMATION not in v.kinds() for v in swarm.all())
