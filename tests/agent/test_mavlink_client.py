"""An agent host whose autopilots are on its event loop (`duss agent --id 1-3 --mavlink-client`,
agent.mavlink_autopilot) flies real PX4 as it flies with MAVSDK. On the simulator it flies the
50-vehicle test (tests/agent/test_swarm50.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

import report
from duss.launch import ProcessGroup
from flightlog import read_events
from swarmlink import Command, CommandKind
from tests.agent.driver import PX4_MAIN_OFFBOARD, flight, own_threads
from tests.agent.test_flight import formed, hold_for
from tests.conftest import AUTOPILOTS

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
