"""Fixtures of the agent tests: which autopilot the flight tests fly against."""

from __future__ import annotations

import pytest

from tests.agent.driver import px4_bin

AUTOPILOTS = [
    pytest.param("sim", id="sim"),
    pytest.param("px4", id="px4", marks=[
        pytest.mark.px4,
        pytest.mark.skipif(px4_bin() is None, reason="DUSS_PX4_BIN not set (real PX4 SITL)"),
    ]),
]  # fmt: skip


@pytest.fixture(params=AUTOPILOTS)
def autopilot(request: pytest.FixtureRequest) -> str:
    """'sim' (our simulator) or 'px4' (real PX4 SITL via `duss sitl --px4`)."""
    return str(request.param)
