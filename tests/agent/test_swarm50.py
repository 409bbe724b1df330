"""A 50-vehicle formation flight: the full stack at swarm size, inside the suite's time budget.

`duss sitl --count 50` and two agent hosts of 25 vehicles each (`duss agent --id 1-25
--mavlink-client`: each vehicle its own agent, link endpoint and autopilot connection, the
connections on the host's event loop, which costs less than a MAVSDK each: docs/scale.md),
the test driver as the GCS:
take off, form a grid, hold it, land, and score the logs as every flight is scored. CVPF's
comm range is 12 m (1.5 grid spacings: the eight around each vehicle), so each vehicle's states
go at full rate to those only and to the others by time to contact (agent/fanout.py).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

import report
from cvpf import CvpfParams, assign_slots, formation_offsets
from duss.launch import ProcessGroup
from swarmlink import Command, CommandKind
from tests.agent.driver import Flight, flight, own_threads, tolerant_agent
from tests.agent.test_flight import e_f, formed, hold_for, stop_agents

N = 50
SPACING = 8.0
HOLD_S = 12.0


async def _hold_sampling_e_f(f: Flight, seconds: float) -> np.ndarray:
    """Hold in formation for `seconds` (as hold_for checks it) and return e_F every 0.1 s.

    The run's scored steady error (docs/metrics.md) counts from the settling time, whose band
    is 5 % of the diameter (3.4 m for this grid), so it also holds the 5 s it takes to fly from
    the takeoff positions into the slots; the formation's own steadiness is this hold's."""
    samples = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        await hold_for(f, 0.1, f.vids)
        samples.append(e_f(f.driver.states, f.vids))
    return np.array(samples)


@pytest.mark.flight
@pytest.mark.timeout(300)
@pytest.mark.xdist_group("agent-swarm50")
async def test_fifty_vehicles_form_a_grid_hold_it_and_land(
    procs: ProcessGroup, ports, tmp_path: Path
) -> None:
    t0 = time.monotonic()
    # The suite flies other tests beside this one on 2 cores: failsafe limits with room for a
    # starved moment (the failsafes themselves are tested in test_flight.py and test_host.py).
    agent = tolerant_agent(
        loop_stall_s=2.0,
        position_timeout_s=3.0,
        autopilot_timeout_s=6.0,
        gcs_loss_hold_s=10.0,
        gcs_loss_land_s=60.0,
    )
    async with flight(
        procs,
        ports,
        tmp_path,
        N,
        altitude=5.0,
        agent=agent,
        cvpf=CvpfParams().with_overrides(comm_range=12.0),
        host_size=25,
        host_options=("--mavlink-client",),
        sim_spacing=SPACING,
        sim_layout="grid",
        connect_timeout=60.0,
    ) as f:
        d = f.driver
        hosts = {c.pid for c in f.agents.values()}
        assert len(hosts) == 2  # two hosts fly the 50
        for pid in hosts:  # and no MAVSDK threads (three a vehicle)
            assert len(own_threads(pid)) <= 4, own_threads(pid)
        await f.healthy(timeout=90.0)
        await f.take_off(timeout=90.0)
        t_air = time.monotonic() - t0
        # One target for all: without it each vehicle would take the centroid of the eight it
        # can hear, and 50 local centroids are 50 different formations. The slots from where
        # the vehicles are, as the GCS assigns them: in id order most of the 50 would have to
        # cross the swarm, each seeing only the eight around it.
        p = np.array([d.states[v].position[:2] for v in f.vids])
        target = (float(p[:, 0].mean()), float(p[:, 1].mean()))
        slot_of = assign_slots(p, formation_offsets("grid", N, SPACING, 0.0))
        slots = {v: int(s) for v, s in zip(f.vids, slot_of, strict=True)}
        await f.formation("grid", SPACING, target=target, slots=slots)
        await d.wait_for(formed(f.vids, "grid", tol=0.5), 90, "grid formed")
        t_formed = time.monotonic() - t0
        err = e_f(d.states, f.vids)
        held = await _hold_sampling_e_f(f, HOLD_S)
        await d.send(Command.simple(CommandKind.LAND, d.new_id()))
        await d.wait_for(
            lambda st: all(st[v].agent_state == "landed" and not st[v].armed for v in f.vids),
            90,
            "all landed",
        )
        assert f.crashed() == ""
        stop_agents(f)  # logs flushed and closed before they are scored
    m = report.score_run(f.run_dir)
    rms = float(np.sqrt(np.mean(held**2)))
    print(
        f"\n50 vehicles: airborne after {t_air:.0f} s, formed after {t_formed:.0f} s "
        f"(e_F {err:.2f} m), held {HOLD_S:g} s at e_F RMS {rms:.3f} m (max {held.max():.2f}), "
        f"landed after {time.monotonic() - t0:.0f} s; scored: steady e_F "
        f"{m.steady_formation_error_m} m, d_min {m.min_separation_m:.2f} m"
    )
    assert m.vehicles == f.vids
    assert rms < 0.3, held
    assert m.min_separation_m is not None and m.min_separation_m >= 3.0
    assert m.collisions == 0
    assert m.all_landed_disarmed, m.landed_disarmed
