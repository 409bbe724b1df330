"""A flight where every agent reaches its autopilot over a serial link, as on a Jetson's TELEM2.

The simulator serves each vehicle's API link on a pseudo-terminal pair at 921600 baud
(`duss sitl --serial-api`); each agent's swarm YAML names `serial:///dev/pts/N:921600`, the URL
form MAVSDK takes for /dev/ttyTHS1 in the field. The GCS link stays UDP.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import report
from duss.launch import ProcessGroup
from swarmlink import Command, VehicleState
from tests.agent.driver import Flight, flight

pytestmark = [
    pytest.mark.flight,
    pytest.mark.timeout(240),
    pytest.mark.xdist_group("agent-flight-serial"),
]


def _e_f(st: dict[int, VehicleState], vids: tuple[int, ...]) -> float:
    p = np.array([st[v].position[:2] for v in vids])
    o = np.array([st[v].offset for v in vids])
    d = (p - p.mean(axis=0)) - (o - o.mean(axis=0))
    return float(np.sqrt((d**2).sum(axis=1).mean()))


async def test_every_agent_flies_over_a_pty_serial_link(
    procs: ProcessGroup, ports, tmp_path: Path
) -> None:
    async with flight(procs, ports, tmp_path, 3, serial=True) as f:
        assert all(
            v.autopilot.startswith("serial:///dev/pts/") and v.autopilot.endswith(":921600")
            for v in f.cfg.vehicles
        ), [v.autopilot for v in f.cfg.vehicles]
        await fly_line_goto_land(f)
        for c in f.agents.values():
            f.procs.stop(c)
    m = report.score_run(f.run_dir)
    assert m.steady_formation_error_m is not None and m.steady_formation_error_m < 0.5
    assert m.collisions == 0 and m.all_landed_disarmed, m.landed_disarmed


async def fly_line_goto_land(f: Flight) -> None:
    """Take off, form a line, move it 20 m north, land: the serial links carry all of it."""
    d, vids = f.driver, f.vids
    await f.take_off()
    await f.formation("line", 8.0, target=(5.0, 0.0))

    def formed_at(x: float, y: float):
        def pred(st: dict[int, VehicleState]) -> bool:
            if not all(v in st and st[v].agent_state == "formation" for v in vids):
                return False
            c = np.mean([st[v].position[:2] for v in vids], axis=0)
            return _e_f(st, vids) < 0.5 and math.hypot(c[0] - x, c[1] - y) < 1.0

        return pred

    await d.wait_for(formed_at(5.0, 0.0), 40, "line formed over serial")
    acks = await d.send(Command.goto(d.new_id(), 5.0, 20.0))
    assert all(a.status.value == "accepted" for a in acks.values()), acks
    await d.wait_for(formed_at(5.0, 20.0), 60, "formation at the goto point")
    await f.land()
    assert not f.crashed(), f.crashed()
