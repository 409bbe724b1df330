"""`duss sitl --px4` with a real PX4 build (skipped unless DUSS_PX4_BIN names the px4 binary)."""

from __future__ import annotations

import asyncio
import os
from typing import Any

import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from tests.sitl.conftest import sim_args

PX4_BIN = os.environ.get("DUSS_PX4_BIN")
pytestmark = [pytest.mark.px4, pytest.mark.flight, pytest.mark.timeout(120),
              pytest.mark.skipif(not PX4_BIN, reason="DUSS_PX4_BIN is not set")]


async def _healthy(tel: Any) -> None:
    async for h in tel.subscribe_health():
        if h.is_global_position_ok and h.is_home_position_ok:
            return


async def test_px4_instances_on_the_same_port_layout(procs: Any, ports: Any) -> None:
    assert PX4_BIN is not None
    child = procs.start("px4", sim_args(ports, 2, "--px4", PX4_BIN))
    for i in range(2):
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(f"udpin://127.0.0.1:{ports.api_remote + i}")
            system = await m.first_autopilot(timeout_s=30.0)
            assert system is not None, child.log_text()
            assert await system.get_system_id() == i + 1
            await asyncio.wait_for(_healthy(TelemetryAsync(system)), 30.0)
