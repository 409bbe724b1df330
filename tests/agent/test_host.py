"""Agent host: several vehicles' agents in one process fail independently.

The host runs in the test's own event loop (agent.host.AgentHost; a MAVSDK instance per
vehicle, or the pymavlink client on the loop) against a real `duss sitl` process; the test
driver is the GCS. One vehicle's control code raises, another's control loop stalls, a third
loses its autopilot link (a UDP relay between the simulator and its agent is cut): each of
them holds on its own failsafe while the others keep flying the formation, and every agent is
still running.
"""

from __future__ import annotations

import asyncio
import dataclasses
import gc
import select
import socket
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest

from agent.fault_hooks import LoopFreeze
from agent.host import AgentHost, parse_ids
from duss.errors import ConfigError
from duss.launch import ProcessGroup
from duss.stack import host_groups, id_spec, start_sim, swarm_ports, wait_sim_ready
from swarmconfig import sitl_swarm
from swarmlink import Command, VehicleState
from tests.agent.driver import Driver, tolerant_agent
from tests.flight_profile import BRISK_TAKEOFF_AND_LANDING


def test_parse_ids_and_id_spec_round_trip() -> None:
    assert parse_ids("3") == [3]
    assert parse_ids("1-4,7,9-10") == [1, 2, 3, 4, 7, 9, 10]
    assert id_spec([1, 2, 3, 4, 7, 9, 10]) == "1-4,7,9-10"
    assert parse_ids(id_spec(range(1, 101))) == list(range(1, 101))
    for bad in ("", "a", "0-3", "5-2", "1,,2"):
        with pytest.raises(ConfigError):
            parse_ids(bad)


def test_host_groups_are_even_and_cover_every_vehicle() -> None:
    assert host_groups([1, 2, 3], 1) == [[1], [2], [3]]
    groups = host_groups(list(range(1, 101)), 40)
    assert [len(g) for g in groups] == [34, 33, 33]
    assert sorted(v for g in groups for v in g) == list(range(1, 101))


class _Relay:
    """UDP relay for one vehicle's API link, on a thread of its own (the network, not part of
    the host's event loop): the simulator sends to `listen`, the agent's MAVSDK listens on
    `agent_port`; `cut()` drops everything from then on."""

    def __init__(self, listen: int, agent_port: int) -> None:
        self.agent_port = agent_port
        self.up = True
        self._stop = threading.Event()
        self.from_sim = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.from_sim.bind(("127.0.0.1", listen))
        self.to_agent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to_agent.bind(("127.0.0.1", 0))
        self._thread = threading.Thread(target=self._run, name="relay", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        sim_addr: Any = None
        socks = [self.from_sim, self.to_agent]
        while not self._stop.is_set():
            ready, _, _ = select.select(socks, [], [], 0.1)
            for s in ready:
                data, addr = s.recvfrom(65535)
                if not self.up:
                    continue
                if s is self.from_sim:
                    sim_addr = addr
                    self.to_agent.sendto(data, ("127.0.0.1", self.agent_port))
                elif sim_addr is not None:
                    self.from_sim.sendto(data, sim_addr)

    def cut(self) -> None:
        self.up = False

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.from_sim.close()
        self.to_agent.close()


async def _steady(d: Driver, vids: Sequence[int], seconds: float) -> None:
    """Every listed vehicle stays in formation without a failsafe for `seconds`."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        for v in vids:
            s = d.states[v]
            assert s.agent_state == "formation" and s.failsafe == "", (v, s.agent_state, s.failsafe)
            assert time.time() - s.timestamp < 2.0, f"vehicle {v} stopped reporting"
        await asyncio.sleep(0.1)


def _held(vid: int, failsafe: str) -> Any:
    def pred(st: dict[int, VehicleState]) -> bool:
        return st[vid].agent_state == "hold" and st[vid].failsafe == failsafe

    return pred


@pytest.mark.flight
@pytest.mark.timeout(240)
@pytest.mark.xdist_group("agent-host")
@pytest.mark.parametrize("mavlink_client", [False, True], ids=["mavsdk", "mavlink-client"])
async def test_host_vehicles_fail_independently(
    procs: ProcessGroup, ports, tmp_path: Path, mavlink_client: bool
) -> None:
    n = 4
    agent_cfg = tolerant_agent(loop_stall_s=0.6, autopilot_timeout_s=2.0)
    cfg = sitl_swarm(
        n,
        **swarm_ports(ports),
        altitude=5.0,
        agent=agent_cfg,
    )
    # Vehicle 3's API link goes through a relay: the simulator sends to its usual port, the
    # agent listens on a spare one.
    v3 = cfg.vehicle(3)
    relay_port = ports.spare
    cfg = dataclasses.replace(
        cfg,
        vehicles=tuple(
            dataclasses.replace(v, autopilot=f"udpin://127.0.0.1:{relay_port}") if v.id == 3 else v
            for v in cfg.vehicles
        ),
    )
    relay = _Relay(int(v3.autopilot.rsplit(":", 1)[1]), relay_port)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    sim = start_sim(
        procs, cfg, ports, spacing=5.0, status_interval=0, params=BRISK_TAKEOFF_AND_LANDING
    )
    await asyncio.to_thread(wait_sim_ready, sim)
    host = AgentHost(
        cfg,
        cfg.vehicle_ids,
        run_dir=run_dir,
        epoch=time.time(),
        connect_timeout=20.0,
        mavlink_client=mavlink_client,
    )
    stop = asyncio.Event()
    host_task = asyncio.create_task(host.run(stop))
    try:
        async with Driver(cfg) as d:
            vids = cfg.vehicle_ids
            await d.wait_for(
                lambda st: all(
                    v in st and st[v].health_ok and st[v].agent_state == "idle" for v in vids
                ),
                60,
                "all idle, healthy",
            )
            # This worker's heap is the whole suite's (~210k objects): a full collection of it
            # is ~150 ms on a quiet machine and several times that under load, near the 0.6 s
            # loop-stall bound these agents fly with. Frozen, the collector leaves it alone.
            gc.collect()
            gc.freeze()
            acks = await d.send(Command.takeoff(d.new_id(), 5.0))
            assert all(a.status.value == "accepted" for a in acks.values()), acks
            await d.wait_for(d.all_in(vids, "hovering"), 60, "hovering")
            await d.send(Command.set_formation(d.new_id(), "line", 8.0, target=(5.0, 0.0)))
            await d.wait_for(d.all_in(vids, "formation"), 20, "formation")
            await _steady(d, vids, 2.0)
            agents = {v: h.agent for v, h in host.agents.items()}
            assert all(a is not None for a in agents.values())

            # 1: its control code raises on every tick.
            def boom(dt: float) -> None:
                raise RuntimeError("injected fault in vehicle 1's control tick")

            agents[1]._tick = boom  # type: ignore[union-attr, method-assign]
            await d.wait_for(_held(1, "loop_stall"), 30, "vehicle 1 in hold")
            await _steady(d, (2, 3, 4), 3.0)

            # 2: its control loop stalls (the loop-stall watchdog thread holds it).
            a2 = agents[2]
            assert a2 is not None
            a2.freeze = LoopFreeze(lambda note: a2.event("info", note))
            a2.freeze.toggle()
            await d.wait_for(_held(2, "loop_stall"), 30, "vehicle 2 in hold")
            await _steady(d, (3, 4), 3.0)

            # 3: its autopilot link goes silent.
            relay.cut()
            await d.wait_for(_held(3, "autopilot_lost"), 30, "vehicle 3 in hold")
            await _steady(d, (4,), 3.0)
            assert sorted(host.running()) == list(vids)  # nobody's agent ended
            assert host.failed() == {}
    finally:
        stop.set()
        await asyncio.wait_for(host_task, 60)
        relay.close()
        gc.unfreeze()
    for v in cfg.vehicle_ids:
        assert (run_dir / f"vehicle-{v}.csv").stat().st_size > 0


def test_a_host_takes_one_autopilot_client(tmp_path: Path) -> None:
    cfg = sitl_swarm(2)
    with pytest.raises(ConfigError, match="exclude each other"):
        AgentHost(
            cfg,
            (1, 2),
            run_dir=tmp_path,
            epoch=0.0,
            connect_timeout=1.0,
            shared_mavsdk=True,
            mavlink_client=True,
        )
