"""The agent process's signals (agent/process_signals.py), sent to real `duss agent` processes.

A hang-up (a closed terminal, a dropped SSH session) must not take a vehicle's agent down; a
SIGINT after it still stops it cleanly.
"""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from agent.process_signals import HANGUP_NOTE
from duss.launch import Child, ProcessGroup
from flightlog import read_events
from tests.agent.driver import flight

pytestmark = [pytest.mark.flight, pytest.mark.timeout(180)]


@pytest.mark.parametrize("host_size", [1, 2], ids=["process-per-vehicle", "agent-host"])
async def test_a_hangup_leaves_the_agents_running_and_sigint_still_stops_them(
    procs: ProcessGroup, ports: object, tmp_path: Path, host_size: int
) -> None:
    async with flight(procs, ports, tmp_path, 2, host_size=host_size) as f:
        await f.healthy()
        processes: list[Child] = list({c.pid: c for c in f.agents.values()}.values())
        for c in processes:
            c.signal(signal.SIGHUP)
        events = f.run_dir / "events.csv"

        def noted(vid: int) -> bool:
            return events.exists() and any(
                str(e.vehicle) == str(vid) and e.detail == HANGUP_NOTE for e in read_events(events)
            )

        await f.driver.wait_for(
            lambda st: all(noted(v) for v in f.vids), 15, "the hang-up noted by every agent"
        )
        seq = {v: f.driver.states[v].seq for v in f.vids}
        await f.driver.wait_for(
            lambda st: all(st[v].seq >= seq[v] + 10 for v in f.vids),
            15,
            "ten more states from every vehicle after the hang-up",
        )
        assert not f.crashed(), f.crashed()
        for c in processes:
            assert f.procs.stop(c) == 0, c.log_text()[-3000:]  # SIGINT: a clean stop
