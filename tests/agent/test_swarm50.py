"""A 50-vehicle formation flight: the full stack at swarm size, inside the suite's time budget.

`duss sitl --count 50` and two agent hosts of 25 vehicles each (`duss agent --id 1-25`, each
vehicle its own agent, link endpoint and autopilot connection), the test driver as the GCS:
take off, form a grid, hold it, land. CVPF's comm range is 12 m (1.5 grid spacings: the eight
around each vehicle), so each vehicle's states go at full rate to those only and to the others
by time to contact (agent/fanout.py).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from cvpf import CvpfParams
from duss.launch import ProcessGroup
from swarmlink import Command, CommandKind
from tests.agent.driver import flight, tolerant_agent
from tests.agent.test_flight import e_f, formed

N = 50
SPACING = 8.0


@pytest.mark.flight
@pytest.mark.timeout(300)
@pytest.mark.xdist_group("agent-swarm50")
async def test_fifty_vehicles_form_a_grid_and_land(procs: ProcessGroup, ports,
                                                   tmp_path: Path) -> None:  # fmt: skip
    t0 = time.monotonic()
    agent = tolerant_agent(loop_stall_s=2.0, position_timeout_s=3.0, autopilot_timeout_s=6.0,
                           gcs_loss_hold_s=10.0, gcs_loss_land_s=60.0)  # fmt: skip
    async with flight(procs, ports, tmp_path, N, altitude=5.0, agent=agent,
                      cvpf=CvpfParams().with_overrides(comm_range=12.0), host_size=25,
                      sim_spacing=SPACING, sim_layout="grid", connect_timeout=60.0) as f:  # fmt: skip
        d = f.driver
        assert len({c.pid for c in f.agents.values()}) == 2  # two hosts fly the 50
        await f.healthy(timeout=90.0)
        await f.take_off(timeout=90.0)
        t_air = time.monotonic() - t0
        # One target for all: without it each vehicle would take the centroid of the eight it
        # can hear, and 50 local centroids are 50 different formations.
        p = np.array([d.states[v].position[:2] for v in f.vids])
        target = (float(p[:, 0].mean()), float(p[:, 1].mean()))
        await f.formation("grid", SPACING, target=target)
        await d.wait_for(formed(f.vids, "grid", tol=0.5), 90, "grid formed")
        t_formed = time.monotonic() - t0
        err = e_f(d.states, f.vids)
        await d.send(Command.simple(CommandKind.LAND, d.new_id()))
        await d.wait_for(lambda st: all(st[v].agent_state == "landed" and not st[v].armed
                                        for v in f.vids), 90, "all landed")  # fmt: skip
        assert f.crashed() == ""
    print(f"\n50 vehicles: airborne after {t_air:.0f} s, formed after {t_formed:.0f} s "
          f"(e_F {err:.2f} m), landed after {time.monotonic() - t0:.0f} s")

