"""Delivery: exactly-once commands through a lossy, slow link, and land-all to 50 receivers."""

from __future__ import annotations

import asyncio
import time
from collections import Counter
from collections.abc import AsyncIterator
from dataclasses import dataclass, field

import pytest

from duss.errors import LinkError
from swarmlink import (
    Ack,
    AckStatus,
    Backoff,
    Command,
    CommandKind,
    CommandReceiver,
    CommandSender,
    Impairment,
    LinkEndpoint,
    dev_key,
)
from tests.conftest import PortBlock
from tests.link.helpers import LOOPBACK, settle, until

KEY = dev_key("delivery-test")
GCS = 250
RADIO = Impairment.parse(loss="30%", delay="200-600ms", duplicate="5%", reorder="5%", seed=11)


@dataclass
class Vehicle:
    """A simulated agent: a real endpoint and receiver whose handler records what took effect."""

    endpoint: LinkEndpoint
    receiver: CommandReceiver = field(init=False)
    effects: list[int] = field(default_factory=list)
    effect_time: dict[int, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.receiver = CommandReceiver(self.endpoint, self.handle, accept_from={GCS})

    def handle(self, cmd: Command, sender: int) -> AckStatus | tuple[AckStatus, str]:
        self.effects.append(cmd.cmd_id)
        self.effect_time.setdefault(cmd.cmd_id, time.monotonic())
        if cmd.kind is CommandKind.TAKEOFF and cmd.altitude is not None and cmd.altitude > 100:
            return AckStatus.REJECTED, "altitude above the geofence"
        return AckStatus.ACCEPTED


async def make_swarm(
    ports: PortBlock, n: int, impairment: Impairment | None = None
) -> tuple[LinkEndpoint, CommandSender, list[Vehicle]]:
    vehicles = []
    for i in range(n):
        ep = await LinkEndpoint.open(i + 1, (LOOPBACK, ports.link_vehicle + i), KEY, impairment)
        vehicles.append(Vehicle(ep))
    gcs = await LinkEndpoint.open(GCS, (LOOPBACK, ports.link_gcs), KEY, impairment)
    roster = {v.endpoint.sender_id: v.endpoint.address for v in vehicles}
    return gcs, CommandSender(gcs, roster), vehicles


@pytest.fixture
async def swarm5(
    ports: PortBlock,
) -> AsyncIterator[tuple[LinkEndpoint, CommandSender, list[Vehicle]]]:
    gcs, sender, vehicles = await make_swarm(ports, 5)
    yield gcs, sender, vehicles
    sender.close()
    gcs.close()
    for v in vehicles:
        v.endpoint.close()


def test_backoff_schedule() -> None:
    b = Backoff(0.25, 1.5, 0.5)
    assert [b.next() for _ in range(4)] == [0.25, 0.375, 0.5, 0.5]
    assert b.attempts == 4
    b.reset()
    assert b.next() == 0.25


async def test_command_to_all_and_to_some(swarm5) -> None:  # type: ignore[no-untyped-def]
    _, sender, vehicles = swarm5
    acks = await sender.send(Command.takeoff(sender.new_cmd_id(), 10.0))
    assert set(acks) == {1, 2, 3, 4, 5}
    assert all(a.status is AckStatus.ACCEPTED for a in acks.values())
    cid = sender.new_cmd_id()
    acks = await sender.send(Command.takeoff(cid, 500.0, targets=(2, 4)))
    assert acks == {
        2: Ack(cid, 2, AckStatus.REJECTED, "altitude above the geofence"),
        4: Ack(cid, 4, AckStatus.REJECTED, "altitude above the geofence"),
    }
    assert [len(v.effects) for v in vehicles] == [1, 2, 1, 2, 1]
    with pytest.raises(LinkError, match="roster"):
        await sender.send(Command.simple(CommandKind.HOLD, sender.new_cmd_id(), targets=(9,)))


async def test_duplicates_are_reacked_with_the_first_result(swarm5) -> None:  # type: ignore[no-untyped-def]
    gcs, _, vehicles = swarm5
    v = vehicles[0]
    got: list[Ack] = []
    gcs.subscribe(Ack, lambda a, s, addr: got.append(a))
    cmd = Command.takeoff(77, 500.0, targets=(1,))
    for _ in range(4):
        gcs.send(cmd, v.endpoint.address)
    assert await until(lambda: len(got) == 4)
    assert v.effects == [77]  # ran once
    assert got == [Ack(77, 1, AckStatus.REJECTED, "altitude above the geofence")] * 4
    assert v.receiver.duplicates == 3 and v.receiver.executed == 1
    assert v.receiver.last_cmd_id == 77


async def test_async_handler_and_later_done(ports: PortBlock) -> None:
    release = asyncio.Event()
    calls: list[int] = []

    async def handler(cmd: Command, sender: int) -> AckStatus:
        calls.append(cmd.cmd_id)
        await release.wait()
        return AckStatus.ACCEPTED

    async with (
        await LinkEndpoint.open(1, (LOOPBACK, ports.link_vehicle), KEY) as agent,
        await LinkEndpoint.open(GCS, (LOOPBACK, ports.link_gcs), KEY) as g,
    ):
        rx = CommandReceiver(agent, handler)
        acks: list[Ack] = []
        g.subscribe(Ack, lambda a, s, addr: acks.append(a))
        cmd = Command.goto(5, 10.0, 20.0, targets=(1,))
        g.send(cmd, agent.address)
        assert await until(lambda: calls == [5])
        g.send(cmd, agent.address)  # duplicate while the handler still runs: no second call
        await settle()
        assert calls == [5] and acks == []
        release.set()
        assert await until(lambda: acks == [Ack(5, 1, AckStatus.ACCEPTED)])
        assert rx.complete(5, GCS, "arrived")
        assert await until(lambda: Ack(5, 1, AckStatus.DONE, "arrived") in acks)
        g.send(cmd, agent.address)  # late duplicate: answered with DONE, never re-run
        assert await until(lambda: acks.count(Ack(5, 1, AckStatus.DONE, "arrived")) == 3)
        assert calls == [5]
        assert not rx.complete(999, GCS)


async def test_handler_errors_reject_and_unauthorised_senders(ports: PortBlock) -> None:
    def handler(cmd: Command, sender: int) -> AckStatus:
        raise ValueError("no position fix")

    async with (
        await LinkEndpoint.open(1, (LOOPBACK, ports.link_vehicle), KEY) as agent,
        await LinkEndpoint.open(GCS, (LOOPBACK, ports.link_gcs), KEY) as g,
        await LinkEndpoint.open(2, (LOOPBACK, ports.link_vehicle + 1), KEY) as peer,
    ):
        CommandReceiver(agent, handler, accept_from={GCS})
        acks = await CommandSender(g, {1: agent.address}).send(Command.simple(CommandKind.HOLD, 3))
        assert acks[1].status is AckStatus.REJECTED
        assert acks[1].reason == "error: ValueError: no position fix"
        # another vehicle holds the swarm key but is not the GCS: refused, handler not run
        acks = await CommandSender(peer, {1: agent.address}).send(
            Command.simple(CommandKind.LAND, 4)
        )
        assert acks[1].status is AckStatus.REJECTED and "may not command" in acks[1].reason


async def test_async_handler_errors_reject(ports: PortBlock) -> None:
    async def handler(cmd: Command, sender: int) -> AckStatus:
        await asyncio.sleep(0)
        raise RuntimeError("autopilot gone")

    async with (
        await LinkEndpoint.open(1, (LOOPBACK, ports.link_vehicle), KEY) as agent,
        await LinkEndpoint.open(GCS, (LOOPBACK, ports.link_gcs), KEY) as g,
    ):
        CommandReceiver(agent, handler, accept_from={GCS})
        acks = await CommandSender(g, {1: agent.address}).send(Command.simple(CommandKind.LAND, 7))
        assert acks[1] == Ack(7, 1, AckStatus.REJECTED, "error: RuntimeError: autopilot gone")


async def test_unacked_command_gives_up_at_deadline(ports: PortBlock) -> None:
    async with await LinkEndpoint.open(GCS, (LOOPBACK, ports.link_gcs), KEY) as g:
        sender = CommandSender(g, {1: (LOOPBACK, ports.link_vehicle)})  # nobody listens there
        acks = await sender.send(Command.simple(CommandKind.HOLD, 1), deadline_s=0.5)
        assert acks == {}
        assert g.stats.sent >= 3  # it retried


async def test_every_command_takes_effect_exactly_once_through_a_bad_radio(
    ports: PortBlock,
) -> None:
    """30% loss each way, 200-600 ms delay, duplicates and reordering: 20 commands, 5 vehicles."""
    gcs, sender, vehicles = await make_swarm(ports, 5, RADIO)
    try:
        commands = []
        for i in range(20):
            cid = sender.new_cmd_id()
            if i % 4 == 0:
                commands.append(Command.goto(cid, float(i), 0.0, speed=2.0))
            elif i % 4 == 1:
                commands.append(
                    Command.set_formation(
                        cid, "line", 8.0, version=i, slots={v: v - 1 for v in range(1, 6)}
                    )
                )
            elif i % 4 == 2:
                commands.append(Command.simple(CommandKind.HOLD, cid, targets=(1, 3, 5)))
            else:
                commands.append(Command.set_params(cid, i, {"k_p": 0.5 + i}, targets=(2, 4)))
        results = await asyncio.gather(*(sender.send(c, deadline_s=30.0) for c in commands))
        for cmd, acks in zip(commands, results, strict=True):
            assert set(acks) == set(cmd.targets or (1, 2, 3, 4, 5)), cmd
        await asyncio.sleep(0.7)  # let the last delayed duplicates arrive too
        for v in vehicles:
            vid = v.endpoint.sender_id
            expected = [c.cmd_id for c in commands if c.addressed_to(vid)]
            counts = Counter(v.effects)
            assert sorted(counts) == sorted(expected)
            assert set(counts.values()) == {1}, f"vehicle {vid} ran a command twice: {counts}"
        assert sum(v.receiver.duplicates for v in vehicles) > 0  # the radio did duplicate/retry
        assert gcs.stats.impaired_drops > 0
    finally:
        sender.close()
        gcs.close()
        for v in vehicles:
            v.endpoint.close()


async def test_land_all_reaches_50_receivers_through_a_bad_radio(ports: PortBlock) -> None:
    """Issue requirement: every one of 50 receivers gets LAND_ALL within 2 s at 30% loss."""
    gcs, sender, vehicles = await make_swarm(ports, 50, RADIO)
    try:
        pending_goto = asyncio.ensure_future(
            sender.send(Command.goto(sender.new_cmd_id(), 1.0, 1.0, targets=(1,)), deadline_s=30)
        )
        await asyncio.sleep(0)
        t0 = time.monotonic()
        sealed = gcs.signer.seq
        progress = sender.land_all()
        # the first burst (3 datagrams, each to all 50) went out before land_all returned
        assert progress.rounds == 1 and gcs.signer.seq == sealed + 3
        assert set(progress.status) == set(range(1, 51)) and progress.pending  # observable
        await progress.wait(timeout=30.0)
        assert progress.complete
        assert all(s is AckStatus.ACCEPTED for s in progress.status.values())
        await asyncio.wait_for(pending_goto, 5.0)  # its retries were cancelled by land_all
        reached = {}
        for v in vehicles:
            times = [t for cid, t in v.effect_time.items() if cid == progress.cmd_id]
            assert times, f"vehicle {v.endpoint.sender_id} never got LAND_ALL"
            reached[v.endpoint.sender_id] = times[0] - t0
            assert Counter(v.effects)[progress.cmd_id] == 1
        worst = max(reached.values())
        assert worst < 2.0, f"slowest receiver got LAND_ALL after {worst:.2f} s"
    finally:
        sender.close()
        gcs.close()
        for v in vehicles:
            v.endpoint.close()
