"""Who an agent listens to: commands and GCS heartbeats from the configured GCS id only, states
from the swarm's vehicles only. Every node holds the swarm key, so these frames are genuine
(signed with it); only the sender id says they have no business here.

A real Agent with its real swarm-link endpoint on loopback; its autopilot is never connected
(nothing here needs one: an idle agent rejects motion commands, which still shows they ran).
The last tests show the executor (agent/executor.py) reaches the link and the event loop.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from agent import Agent, Autopilot, FlightState, GcsLossLevel, Observation, swarm_key
from agent import supervision as sv
from duss.stack import swarm_ports
from swarmconfig import sitl_swarm
from swarmlink import (
    Ack,
    AckStatus,
    Command,
    CommandKind,
    DropReason,
    GcsHeartbeat,
    LinkEndpoint,
    VehicleState,
)
from tests.conftest import PortBlock


async def wait_until(cond, timeout: float = 5.0) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            return False
        await asyncio.sleep(0.01)
    return True


@pytest.fixture(params=[None, 200], ids=["default-gcs-id", "gcs-id-200"])
async def agent(
    request: pytest.FixtureRequest, ports: PortBlock, tmp_path: Path
) -> AsyncIterator[Agent]:
    kw = {} if request.param is None else {"gcs_id": request.param}
    cfg = sitl_swarm(
        3,
        **swarm_ports(ports),
        **kw,
    )
    ap = Autopilot(cfg.vehicle(1).autopilot)
    a = Agent(cfg, 1, run_dir=tmp_path, epoch=time.time(), key=swarm_key(cfg), autopilot=ap)
    await a.open_link()
    try:
        yield a
    finally:
        assert a.link is not None and a.receiver is not None
        a.receiver.close()
        a.link.close()
        ap.close()


class Node:
    """Another key holder on the link, with node id `sender`; keeps the acks it gets."""

    def __init__(self, ep: LinkEndpoint) -> None:
        self.ep = ep
        self.acks: list[Ack] = []
        ep.subscribe(Ack, lambda m, s, addr: self.acks.append(m))

    def send(self, msg: Command | GcsHeartbeat | VehicleState, addr: tuple[str, int]) -> None:
        self.ep.send(msg, addr)

    def close(self) -> None:
        self.ep.close()


async def node(a: Agent, sender: int, port: int) -> Node:
    return Node(await LinkEndpoint.open(sender, ("127.0.0.1", port), swarm_key(a.cfg)))


async def test_commands_and_heartbeats_only_from_the_configured_gcs_id(
    agent: Agent, ports: PortBlock
) -> None:
    a = agent
    assert a.link is not None and a.receiver is not None
    gcs_id = a.cfg.gcs_id
    impostor_id = 255 if gcs_id != 255 else 254  # the default id is no GCS once another is set
    impostor = await node(a, impostor_id, ports.spare)
    vehicle = await node(a, 2, ports.spare + 1)  # a swarm vehicle is no GCS either
    gcs = await node(a, gcs_id, ports.link_gcs)
    target = a.vcfg.link_addr
    try:
        t0 = time.monotonic()
        for seq in range(1, 11):
            impostor.send(GcsHeartbeat(impostor_id, seq, time.time()), target)
            vehicle.send(Command.simple(CommandKind.HOLD, 100 + seq), target)
            await asyncio.sleep(0.05)
        impostor.send(Command.simple(CommandKind.LAND_ALL, 7), target)
        impostor.send(Command.kill(8, "KILL-DISARM-IN-AIR"), target)
        assert await wait_until(lambda: a.link.stats.drops[DropReason.UNAUTHORIZED] == 22)
        await asyncio.sleep(0.3)  # any answer would be back by now
        assert a.receiver.executed == 0 and a.linkstate.last_cmd_id == 0
        assert impostor.acks == [] and vehicle.acks == []
        wd = a.linkstate.gcs_wd
        assert wd.heartbeats == 0  # the GCS-loss watchdog was never reset ...
        assert wd.silent_for(time.monotonic()) >= time.monotonic() - t0  # ... still counting
        peers = a.link.stats.peers
        assert (peers[impostor_id].unauthorized, peers[2].unauthorized) == (12, 10)
        # The configured GCS is heard: its heartbeat resets the watchdog, its command runs.
        gcs.send(GcsHeartbeat(gcs_id, 1, time.time()), target)
        assert await wait_until(lambda: wd.heartbeats == 1)
        gcs.send(Command.simple(CommandKind.LAND_ALL, 9), target)
        assert await wait_until(lambda: len(gcs.acks) == 1)
        assert a.receiver.executed == 1 and a.linkstate.last_cmd_id == 9
        assert a.link.stats.drops[DropReason.UNAUTHORIZED] == 22
    finally:
        for ep in (impostor, vehicle, gcs):
            ep.close()


async def test_states_only_from_vehicles_of_the_swarm(agent: Agent, ports: PortBlock) -> None:
    a = agent
    assert a.link is not None
    stranger = await node(a, 9, ports.spare)  # holds the key, is not in the roster
    peer = await node(a, 3, ports.spare + 1)
    try:
        now = time.time()
        stranger.send(
            VehicleState(9, now, (1.0, 1.0, 10.0), (0.0, 0.0, 0.0), seq=1), a.vcfg.link_addr
        )
        peer.send(VehicleState(3, now, (8.0, 0.0, 10.0), (0.0, 0.0, 0.0), seq=1), a.vcfg.link_addr)
        assert await wait_until(lambda: a.linkstate.nbrs.latest(3) is not None)
        assert await wait_until(lambda: a.link.stats.drops[DropReason.UNAUTHORIZED] == 1)
        assert a.linkstate.nbrs.latest(9) is None and a.link.stats.peers[9].unauthorized == 1
    finally:
        stranger.close()
        peer.close()


# -------------------------------------- the executor's ends: the command link and the event loop
async def test_a_takeoff_command_is_answered_again_when_the_takeoff_ends(
    agent: Agent, ports: PortBlock
) -> None:
    """The takeoff's second ack (DONE hovering, REJECTED otherwise) leaves over the command
    link: an agent started over a flying vehicle ends a pending takeoff in HOLD."""
    a = agent
    gcs_id = a.cfg.gcs_id
    gcs = await node(a, gcs_id, ports.link_gcs)
    try:
        gcs.send(Command.simple(CommandKind.HOLD, 5), a.vcfg.link_addr)  # idle: rejected
        assert await wait_until(lambda: len(gcs.acks) >= 1)
        assert gcs.acks[0].status is AckStatus.REJECTED
        a.fs.takeoff_cmd = (5, gcs_id)  # as an accepted takeoff leaves it
        a.sm.adopt(Observation(armed=True, in_air=True, flight_mode="HOLD"))
        assert await wait_until(lambda: any(k.reason.startswith("takeoff ended") for k in gcs.acks))
        late = [k for k in gcs.acks if k.reason.startswith("takeoff ended")]
        assert late[0].cmd_id == 5 and late[0].status is AckStatus.REJECTED
        assert "takeoff ended in hold" in late[0].reason and a.fs.takeoff_cmd is None
    finally:
        gcs.close()


async def test_a_stall_seen_by_the_watchdog_thread_reaches_the_event_loop(agent: Agent) -> None:
    """The loop-stall watchdog calls from its own thread; the failsafe is applied on the loop
    (no autopilot here: the Hold fails and is reported, the failsafe is still the stall)."""
    a = agent
    a.sm.adopt(Observation(armed=True, in_air=True, flight_mode="OFFBOARD"))
    assert a.sm.command("set_formation").accepted  # a stall matters in formation only
    assert a.fs.reason == ""
    t = threading.Thread(target=a.executor.on_loop_stall, args=(0.7,))
    t.start()
    t.join(5.0)
    assert await wait_until(lambda: a.fs.reason == "loop_stall")
    assert a.sm.state is FlightState.HOLD


def test_a_refused_failsafe_leaves_the_cause_of_the_state_alone(agent: Agent) -> None:
    """A failsafe that changes nothing (on the ground, or already as safe) is noted, but the
    reason the GCS sees stays the one that put the vehicle where it is: a low battery's landing
    is not renamed a GCS loss, which heartbeats coming back would then clear."""
    a = agent
    a.executor.supervision([sv.Failsafe("loop_stall", "hold")])  # idle: no action
    assert a.sm.state is FlightState.IDLE and a.fs.reason == ""
    a.sm.adopt(Observation(armed=True, in_air=True, flight_mode="LAND"))
    a.fs.reason = "battery_low"  # as the battery failsafe that started the landing left it
    a.executor.supervision([sv.Failsafe("gcs_lost_land", "land")])
    assert a.sm.state is FlightState.LANDING and a.fs.reason == "battery_low"
    a.executor.supervision(sv.gcs_loss(GcsLossLevel.OK, a.sm.state, a.fs.reason))
    assert a.fs.reason == "battery_low"
