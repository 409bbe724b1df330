"""Zenoh as the swarm-link carrier: same sealed frames, same guards, same delivery semantics.

Every session here listens and connects on 127.0.0.1 only, with multicast scouting off.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from typing import Any

import pytest

from duss.errors import ConfigError
from swarmlink import (
    AckStatus,
    Command,
    CommandKind,
    CommandReceiver,
    CommandSender,
    DropReason,
    GcsHeartbeat,
    Impairment,
    LinkEndpoint,
    Signer,
    VehicleState,
    ZenohCarrier,
    dev_key,
    zenoh_available,
)
from swarmlink.zenoh_link import key_prefix
from tests.conftest import PortBlock
from tests.link.helpers import LOOPBACK, until

pytestmark = pytest.mark.skipif(
    not zenoh_available(), reason="eclipse-zenoh not installed (pip install 'duss[zenoh]')"
)

KEY = dev_key("zenoh-test")
GCS = 250
SWARM = "zt"


async def open_swarm(
    ports: PortBlock, n: int, impairment: Impairment | None = None, key: bytes | Any = KEY
) -> tuple[LinkEndpoint, list[LinkEndpoint]]:
    nodes = {i + 1: (LOOPBACK, ports.link_vehicle + i) for i in range(n)}
    nodes[GCS] = (LOOPBACK, ports.link_gcs)
    eps = {}
    for nid in (*range(1, n + 1), GCS):
        eps[nid] = await LinkEndpoint.open(
            nid, nodes[nid], key, impairment, zenoh=ZenohCarrier(SWARM, nid, nodes)
        )
    return eps.pop(GCS), [eps[i] for i in range(1, n + 1)]


@pytest.fixture
async def swarm3(ports: PortBlock) -> AsyncIterator[tuple[LinkEndpoint, list[LinkEndpoint]]]:
    gcs, vehicles = await open_swarm(ports, 3)
    yield gcs, vehicles
    for ep in (gcs, *vehicles):
        ep.close()


def test_keys_per_swarm_vehicle_and_kind() -> None:
    nodes = {1: (LOOPBACK, 1), 2: (LOOPBACK, 2), GCS: (LOOPBACK, 3)}
    c = ZenohCarrier("lab-a", GCS, nodes)
    assert c.listen == ["tcp/127.0.0.1:3"] and c.connect == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]
    cmd = Command.simple(CommandKind.HOLD, 7)
    assert c.keys_for(cmd, [nodes[2], ("zenoh", 1)]) == [
        "duss/lab-a/2/command",
        "duss/lab-a/1/command",
    ]
    assert c.keys_for(GcsHeartbeat(GCS, 1, 0.0), [nodes[1], nodes[2]]) == [
        f"duss/lab-a/{GCS}/heartbeat"
    ]
    v = ZenohCarrier("lab-a", 2, nodes)
    assert v.keys_for(VehicleState(2, 0.0, (0, 0, 0), (0, 0, 0)), nodes.values()) == [
        "duss/lab-a/2/state"
    ]
    client = ZenohCarrier("lab-a", 2, nodes, mode="client", connect=["tcp/127.0.0.1:7447"])
    assert client.listen == [] and client.connect == ["tcp/127.0.0.1:7447"]
    with pytest.raises(ConfigError, match="key chunk"):
        key_prefix("a/b")
    with pytest.raises(ConfigError, match="mode"):
        ZenohCarrier("x", 1, nodes, mode="mesh")


async def test_states_commands_and_acks(swarm3: Any) -> None:
    gcs, vehicles = swarm3
    states: dict[int, VehicleState] = {}
    gcs.subscribe(VehicleState, lambda m, s, a: states.__setitem__(s, m))
    for v in vehicles:
        CommandReceiver(v, lambda c, s: None, vehicle_id=v.sender_id)

    async def report() -> None:
        while True:
            for v in vehicles:
                v.send_many(
                    VehicleState(v.sender_id, time.time(), (1, 2, 3), (0, 0, 0)), [gcs.address]
                )
            await asyncio.sleep(0.05)

    task = asyncio.create_task(report())
    try:
        assert await until(lambda: len(states) == 3, 10.0)
        sender = CommandSender(gcs, {v.sender_id: v.address for v in vehicles})
        acks = await sender.send(Command.simple(CommandKind.HOLD, sender.new_cmd_id()))
        assert {k: a.status for k, a in acks.items()} == {i: AckStatus.ACCEPTED for i in (1, 2, 3)}
        acks = await sender.send(Command.simple(CommandKind.LAND, sender.new_cmd_id(), (2,)))
        assert set(acks) == {2}
        sender.close()
    finally:
        task.cancel()


async def test_zenoh_is_not_trusted(ports: PortBlock) -> None:
    """Frames from a key we do not hold, and replays, arrive over Zenoh and are dropped."""
    gcs, vehicles = await open_swarm(ports, 1)
    v = vehicles[0]
    got: list[object] = []
    v.subscribe(Command, lambda m, s, a: got.append(m))
    try:
        await asyncio.sleep(1.0)  # sessions connected
        forger = Signer(dev_key("someone-else"), GCS)
        cmd = Command.simple(CommandKind.LAND, 1)
        v_key = gcs._carrier.key(1, "command")  # type: ignore[union-attr]
        gcs._carrier.put(v_key, forger.seal(cmd))  # type: ignore[union-attr]
        genuine = gcs.signer.seal(Command.simple(CommandKind.HOLD, 2))
        gcs._carrier.put(v_key, genuine)  # type: ignore[union-attr]
        assert await until(lambda: len(got) == 1, 5.0)
        gcs._carrier.put(v_key, genuine)  # type: ignore[union-attr]  # a replay
        assert await until(lambda: v.stats.drops[DropReason.REPLAYED] == 1, 5.0)
        assert v.stats.drops[DropReason.FORGED] == 1
        assert [c.cmd_id for c in got] == [2]  # type: ignore[attr-defined]
    finally:
        gcs.close()
        v.close()


async def test_retries_through_the_impairment_shim(ports: PortBlock) -> None:
    radio = Impairment.parse(loss="30%", delay="50-150ms", seed=3)
    gcs, vehicles = await open_swarm(ports, 3, radio)
    executed: dict[int, list[int]] = {v.sender_id: [] for v in vehicles}
    for v in vehicles:
        CommandReceiver(
            v, lambda c, s, vid=v.sender_id: executed[vid].append(c.cmd_id), vehicle_id=v.sender_id
        )
    try:
        await asyncio.sleep(1.0)
        sender = CommandSender(gcs, {v.sender_id: v.address for v in vehicles})
        for _ in range(5):
            cid = sender.new_cmd_id()
            acks = await sender.send(Command.simple(CommandKind.HOLD, cid), deadline_s=10.0)
            assert len(acks) == 3
        assert all(len(ids) == 5 == len(set(ids)) for ids in executed.values()), executed
        assert gcs.stats.impaired_drops > 0
        progress = sender.land_all()
        await asyncio.wait_for(progress.done.wait(), 10.0)
        assert progress.complete
        sender.close()
    finally:
        for ep in (gcs, *vehicles):
            ep.close()
