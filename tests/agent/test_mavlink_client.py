"""Agents whose autopilots are on their event loop (`--mavlink-client`, agent.mavlink_autopilot):
a host of 3 flies real PX4 as it flies with MAVSDK, and a single agent (not a host) flies the
simulator. Hosts on the simulator fly the 50-vehicle test (tests/agent/test_swarm50.py)."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import pytest

import report
from duss.launch import ProcessGroup
from duss.stack import agent_argv, start_sim, swarm_ports, wait_sim_ready
from flightlog import read_events
from swarmconfig import sitl_swarm
from swarmlink import Command, CommandKind
from tests.agent.driver import (
    PX4_MAIN_OFFBOARD,
    Driver,
    flight,
    own_threads,
    tolerant_agent,
    write_config,
)
from tests.agent.test_flight import formed, hold_for
from tests.conftest import AUTOPILOTS
from tests.flight_profile import BRISK_TAKEOFF_AND_LANDING

pytestmark = [pytest.mark.flight, pytest.mark.timeout(240)]


@pytest.mark.xdist_group("agent-mavlink-client")
@pytest.mark.parametrize("autopilot", [p for p in AUTOPILOTS if p.id == "px4"])
async def test_a_host_on_the_mavlink_client_flies_px4_forms_and_lands_all(
    procs: ProcessGroup, ports, tmp_path: Path, autopilot: str
) -> None:
    vids = (1, 2, 3)
    async with flight(
        procs,
        ports,
        tmp_path,
        3,
        autopilot=autopilot,
        altitude=5.0,
        host_size=3,
        host_options=("--mavlink-client",),
    ) as f:
        d = f.driver
        host = f.agents[1]
        assert f.agents[2] is host and f.agents[3] is host
        await f.take_off()
        await f.formation("line", 8.0, target=(5.0, 0.0))
        await d.wait_for(formed(vids, "line"), 30, "line formed")
        assert (await f.mav.fresh(1)).main_mode == PX4_MAIN_OFFBOARD
        await hold_for(f, 6.0, vids)
        # No MAVSDK: the host has its event loop and the watchdogs' threads, whatever the
        # vehicle count (MAVSDK adds three per vehicle).
        threads = own_threads(host.popen.pid)
        assert len(threads) <= 4, threads
        acks = await d.send(Command.simple(CommandKind.LAND_ALL, d.new_id()))
        assert all(a.status.value == "accepted" for a in acks.values()), acks
        await d.wait_for(
            lambda st: all(not st[v].armed and st[v].agent_state == "landed" for v in vids),
            60,
            "landed and disarmed",
        )
        f.procs.stop(host)
        assert host.popen.returncode == 0, host.log_text()[-2000:]
    m = report.score_run(f.run_dir)
    assert m.vehicles == vids
    assert m.steady_formation_error_m is not None and m.steady_formation_error_m < 0.5, m.phases
    assert m.all_landed_disarmed, m.landed_disarmed
    events = read_events(f.run_dir / "events.csv")
    for v in vids:
        said = [e.detail for e in events if e.kind == "autopilot" and str(e.vehicle) == str(v)]
        assert any("Armed by external command" in x for x in said), (v, said)
        assert any("Landing detected" in x for x in said), (v, said)
        mine = [e.detail for e in events if str(e.vehicle) == str(v)]
        rates = [x for x in mine if x.startswith("stream rates set")]
        assert rates and "GLOBAL_POSITION_INT" not in rates[0], rates  # not refused


@pytest.mark.xdist_group("agent-mavlink-client")
async def test_a_single_agent_on_the_mavlink_client_takes_off_and_lands(
    procs: ProcessGroup, ports, tmp_path: Path
) -> None:
    """`duss agent --id 1 --mavlink-client`: one vehicle's daemon, not a host, on the client."""
    cfg = sitl_swarm(1, **swarm_ports(ports), altitude=3.0, agent=tolerant_agent())
    cfg_path = write_config(cfg, tmp_path / "swarm.yaml")
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    sim = start_sim(procs, cfg, ports, status_interval=0, params=BRISK_TAKEOFF_AND_LANDING)
    await asyncio.to_thread(wait_sim_ready, sim)
    agent = procs.start(
        "agent-1", agent_argv(cfg_path, 1, run_dir, time.time(), 20.0, ["--mavlink-client"])
    )
    async with Driver(cfg) as d:
        await d.wait_for(
            lambda st: 1 in st and st[1].health_ok and st[1].agent_state == "idle", 40, "idle"
        )
        threads = own_threads(agent.pid)  # no MAVSDK: its three would come on top
        assert len(threads) <= 4, threads
        acks = await d.send(Command.takeoff(d.new_id(), 3.0))
        assert acks[1].status.value == "accepted", acks
        await d.wait_for(d.all_in((1,), "hovering"), 60, "hovering")
        acks = await d.send(Command.simple(CommandKind.LAND, d.new_id()))
        assert acks[1].status.value == "accepted", acks
        await d.wait_for(lambda st: st[1].agent_state == "landed" and not st[1].armed, 60, "landed")
    procs.stop(agent)
    assert agent.popen.returncode == 0, agent.log_text()[-2000:]
    said = [e.detail for e in read_events(run_dir / "events.csv") if e.kind == "autopilot"]
    assert any("Landing detected" in x for x in said), said
