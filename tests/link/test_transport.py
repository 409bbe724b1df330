"""LinkEndpoint on loopback: delivery, and every attack counted under the right reason."""

from __future__ import annotations

import dataclasses
import socket
import time
from collections.abc import AsyncIterator
from typing import Any

import pytest

from duss.errors import LinkError
from swarmlink import (
    Ack,
    AckStatus,
    Bernoulli,
    Command,
    CommandKind,
    DropReason,
    GcsHeartbeat,
    Impairment,
    InProcessExchange,
    LinkEndpoint,
    Signer,
    StateDigest,
    VehicleState,
    dev_key,
)
from swarmlink.codec import pack_list, to_list
from swarmlink.signing import MAGIC, unsigned_frame
from tests.conftest import PortBlock
from tests.link.helpers import LOOPBACK, settle, until

KEY = dev_key("transport-test")
GCS = 200


def state(vid: int, t: float, seq: int = 0) -> VehicleState:
    return VehicleState(vid, t, (float(vid), 0.0, 10.0), (0.0, 0.0, 0.0), seq=seq)


class Inbox:
    def __init__(self) -> None:
        self.items: list[tuple[Any, int, tuple[str, int]]] = []

    def __call__(self, msg: Any, sender: int, addr: tuple[str, int]) -> None:
        self.items.append((msg, sender, addr))

    @property
    def msgs(self) -> list[Any]:
        return [m for m, _, _ in self.items]


@pytest.fixture
async def gcs(ports: PortBlock) -> AsyncIterator[tuple[LinkEndpoint, Inbox]]:
    inbox = Inbox()
    ep = await LinkEndpoint.open(GCS, (LOOPBACK, ports.link_gcs), KEY, on_message=inbox)
    yield ep, inbox
    ep.close()


@pytest.fixture
def raw(ports: PortBlock) -> Any:
    """An attacker's plain UDP socket in radio range (on loopback)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((LOOPBACK, ports.spare))

    def send(data: bytes) -> None:
        s.sendto(data, (LOOPBACK, ports.link_gcs))

    yield send
    s.close()


async def test_messages_reach_callbacks_and_subscribers(gcs, ports: PortBlock) -> None:  # type: ignore[no-untyped-def]
    ep, inbox = gcs
    acks: list[Ack] = []
    unsubscribe = ep.subscribe(Ack, lambda m, s, a: acks.append(m))
    async with await LinkEndpoint.open(1, (LOOPBACK, ports.link_vehicle), KEY) as agent:
        now = time.time()
        agent.send(state(1, now, 1), ep.address)
        agent.send(Ack(5, 1, AckStatus.ACCEPTED), ep.address)
        assert await until(lambda: len(inbox.items) == 2)
        assert inbox.items[0] == (state(1, now, 1), 1, agent.address)
        assert acks == [Ack(5, 1, AckStatus.ACCEPTED)]
        unsubscribe()
        agent.send(Ack(6, 1, AckStatus.DONE), ep.address)
        assert await until(lambda: len(inbox.items) == 3)
        assert len(acks) == 1
        assert agent.stats.sent == 3 and ep.stats.received == 3 and ep.stats.dropped == 0
        assert ep.stats.peers[1].received == 3


async def test_send_many_reaches_every_address(ports: PortBlock) -> None:
    inboxes = [Inbox() for _ in range(5)]
    eps = [
        await LinkEndpoint.open(
            i + 1, (LOOPBACK, ports.link_vehicle + i), KEY, on_message=inboxes[i]
        )
        for i in range(5)
    ]
    try:
        async with await LinkEndpoint.open(GCS, (LOOPBACK, ports.link_gcs), KEY) as g:
            g.send_many(GcsHeartbeat(GCS, 1, time.time()), [e.address for e in eps])
            assert await until(lambda: all(len(i.items) == 1 for i in inboxes))
            assert g.stats.sent == 5
    finally:
        for e in eps:
            e.close()


async def test_every_attack_is_dropped_and_counted(gcs, raw, ports: PortBlock) -> None:  # type: ignore[no-untyped-def]
    """An attacker in radio range replays, forges, re-orders, truncates and spoofs."""
    ep, inbox = gcs
    now = time.time()
    agent = Signer(KEY, 1)
    s1, s2 = agent.seal(state(1, now, 1)), agent.seal(state(1, now + 0.1, 2))
    raw(s2)
    assert await until(lambda: len(inbox.items) == 1)
    expected = {r: 0 for r in DropReason}

    def attack(data: bytes, reason: DropReason) -> None:
        raw(data)
        expected[reason] += 1

    attack(s2, DropReason.REPLAYED)  # the same datagram again
    attack(s1, DropReason.REORDERED)  # an older state after a newer one: superseded
    attack(Signer(dev_key("attacker"), 1).seal(state(1, now + 0.2, 3)), DropReason.FORGED)
    forged = bytearray(agent.seal(Command.simple(CommandKind.LAND, 9)))
    forged[-1] ^= 1
    attack(bytes(forged), DropReason.FORGED)
    stale = Signer(KEY, 1, clock=lambda: time.time() - 60).seal(state(1, now + 0.3, 4))
    attack(stale, DropReason.STALE)
    future = Signer(KEY, 3, clock=lambda: time.time() + 60).seal(state(3, now, 1))
    attack(future, DropReason.STALE)
    good = agent.seal(state(1, now + 0.4, 5))
    attack(good[:-3], DropReason.TRUNCATED)
    attack(good[:7], DropReason.TRUNCATED)
    attack(good + bytes(1200), DropReason.OVERSIZED)
    attack(
        unsigned_frame(1, 999, time.time(), pack_list(to_list(state(1, now, 9)))),
        DropReason.UNSIGNED,
    )
    attack(MAGIC + b"\x07" + good[3:], DropReason.BAD_VERSION)
    attack(b"GET / HTTP/1.1\r\n\r\n", DropReason.UNDECODABLE)
    insider = Signer(KEY, 2)  # holds the key, claims to be vehicle 3 in the body
    attack(insider.seal(state(3, now, 1)), DropReason.SPOOFED)
    attack(insider.seal(Ack(1, 3, AckStatus.DONE)), DropReason.SPOOFED)
    assert await until(lambda: ep.stats.dropped == sum(expected.values()))
    raw(good)  # the genuine next state still gets through
    assert await until(lambda: len(inbox.items) == 2)
    await settle()
    assert ep.stats.drops == expected
    assert inbox.msgs == [state(1, now + 0.1, 2), state(1, now + 0.4, 5)]
    assert ep.stats.received == 2


async def test_sender_policy_drops_and_counts_other_key_holders(ports: PortBlock) -> None:
    """An agent's policy: commands and heartbeats from the GCS id only, states from vehicles."""
    inbox = Inbox()
    allow = {Command: {GCS}, GcsHeartbeat: {GCS}, VehicleState: {2, 3}}
    async with await LinkEndpoint.open(
        1, (LOOPBACK, ports.link_vehicle), KEY, on_message=inbox, allow=allow
    ) as agent:
        commands: list[Command] = []
        agent.subscribe(Command, lambda m, s, a: commands.append(m))
        gcs, other, peer, stranger = (Signer(KEY, n) for n in (GCS, 254, 2, 9))
        now = time.time()
        bad = [
            other.seal(Command.simple(CommandKind.LAND, 7)),  # every node holds the key
            other.seal(GcsHeartbeat(254, 1, now)),
            peer.seal(Command.simple(CommandKind.HOLD, 8)),  # a vehicle is no GCS
            stranger.seal(state(9, now, 1)),
        ]  # not a vehicle of this swarm
        good = [
            gcs.seal(Command.simple(CommandKind.LAND, 9)),
            gcs.seal(GcsHeartbeat(GCS, 1, now)),
            peer.seal(state(2, now, 1)),
            stranger.seal(Ack(3, 9, AckStatus.DONE)),
        ]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for data in bad + good:
                s.sendto(data, agent.address)
            assert await until(lambda: len(inbox.items) == len(good))
            await settle()
        assert [type(m) for m in inbox.msgs] == [Command, GcsHeartbeat, VehicleState, Ack]
        assert [c.cmd_id for c in commands] == [9]  # typed listeners see nothing refused either
        assert agent.stats.drops[DropReason.UNAUTHORIZED] == len(bad) == agent.stats.dropped
        assert {sid: agent.stats.peers[sid].unauthorized for sid in (254, 2, 9, GCS)} == {
            254: 2,
            2: 1,
            9: 1,
            GCS: 0,
        }
        agent.allow_senders(Command, None)  # no policy for the type: every key holder again
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(other.seal(Command.simple(CommandKind.LAND, 10)), agent.address)
            assert await until(lambda: [c.cmd_id for c in commands] == [9, 10])


async def test_reordered_command_inside_window_is_accepted_once(gcs, raw) -> None:  # type: ignore[no-untyped-def]
    ep, inbox = gcs
    gcs2 = Signer(KEY, 300)
    c1 = gcs2.seal(Command.simple(CommandKind.HOLD, 1))
    c2 = gcs2.seal(Command.simple(CommandKind.LAND, 2))
    raw(c2)
    raw(c1)  # overtaken on the radio: still accepted, commands are deduplicated by id anyway
    raw(c1)
    assert await until(lambda: ep.stats.dropped == 1)
    await settle()
    assert [m.cmd_id for m in inbox.msgs] == [2, 1]
    assert ep.stats.drops[DropReason.REPLAYED] == 1


async def test_restarted_sender_is_accepted_again(gcs, raw) -> None:  # type: ignore[no-untyped-def]
    ep, inbox = gcs
    first = Signer(KEY, 4)
    for i in range(3):
        raw(first.seal(state(4, time.time(), i)))
    assert await until(lambda: len(inbox.items) == 3)
    restarted = Signer(KEY, 4)  # new process: new boot id, seq starts at 1 again
    raw(restarted.seal(state(4, time.time(), 0)))
    assert await until(lambda: len(inbox.items) == 4)
    assert ep.stats.dropped == 0


async def test_callback_errors_are_counted_not_raised(gcs, ports: PortBlock) -> None:  # type: ignore[no-untyped-def]
    ep, inbox = gcs

    def boom(msg: Any, sender: int, addr: Any) -> None:
        raise RuntimeError("handler bug")

    ep.subscribe(GcsHeartbeat, boom)
    async with await LinkEndpoint.open(1, (LOOPBACK, ports.link_vehicle), KEY) as agent:
        agent.send(GcsHeartbeat(1, 1, time.time()), ep.address)
        agent.send(GcsHeartbeat(1, 2, time.time()), ep.address)
        assert await until(lambda: len(inbox.items) == 2)  # on_message still runs, socket lives
    assert ep.stats.handler_errors == 2


async def test_open_errors_and_closed_endpoint(ports: PortBlock) -> None:
    ep = await LinkEndpoint.open(1, (LOOPBACK, ports.link_vehicle), KEY)
    with pytest.raises(LinkError, match="cannot open"):
        await LinkEndpoint.open(2, (LOOPBACK, ports.link_vehicle), KEY)  # port taken
    ep.close()
    assert ep.closed
    with pytest.raises(LinkError, match="closed"):
        ep.send(GcsHeartbeat(1, 1, time.time()), (LOOPBACK, ports.link_gcs))
    with pytest.raises(LinkError, match="multicast"):
        ep.send_group(GcsHeartbeat(1, 1, time.time()))


async def test_state_loss_is_measured_from_state_seq(gcs, raw) -> None:  # type: ignore[no-untyped-def]
    ep, inbox = gcs
    s = Signer(KEY, 6)
    t = time.time()
    for seq in (1, 2, 4, 5, 8, 9, 10):  # 3, 6 and 7 lost
        raw(s.seal(state(6, t + seq * 0.01, seq)))
    assert await until(lambda: len(inbox.items) == 7)
    assert ep.stats.peers[6].loss_pct == pytest.approx(30.0)
    assert ep.stats.loss_pct == pytest.approx(30.0)
    assert ep.stats.as_dict()["received"] == 7


async def test_multicast_group_on_loopback_only(ports: PortBlock) -> None:
    """Host-local multicast (interface 127.0.0.1, TTL 0): one datagram reaches every member."""
    group = ("239.255.77.1", ports.spare + 1)
    inboxes = [Inbox(), Inbox(), Inbox()]
    eps = [
        await LinkEndpoint.open(
            i + 1, (LOOPBACK, group[1]), KEY, multicast=group, on_message=inboxes[i]
        )
        for i in range(3)
    ]
    try:
        eps[0].send_group(GcsHeartbeat(1, 1, time.time()))
        assert await until(lambda: len(inboxes[1].items) == 1 and len(inboxes[2].items) == 1)
        await settle()
        assert inboxes[0].items == []  # its own datagram is ignored
        assert eps[0].stats.sent == 1
    finally:
        for e in eps:
            e.close()
    with pytest.raises(LinkError, match="cannot open"):
        await LinkEndpoint.open(9, (LOOPBACK, group[1] + 1), KEY, multicast=group)


async def test_states_with_a_frozen_sample_time_still_get_through(gcs, raw) -> None:  # type: ignore[no-untyped-def]
    """Newest-state filtering is by send order: a stuck position timestamp must not hide
    later changes (mode, failsafe) of that vehicle."""
    ep, inbox = gcs
    s = Signer(KEY, 8)
    t = time.time()
    raw(s.seal(state(8, t, 1)))
    raw(s.seal(VehicleState(8, t, (8.0, 0.0, 10.0), (0.0, 0.0, 0.0), seq=2, failsafe="gcs_loss")))
    assert await until(lambda: len(inbox.items) == 2)
    assert inbox.msgs[1].failsafe == "gcs_loss" and ep.stats.dropped == 0


async def test_state_digests_carry_what_a_peer_uses_and_drop_bad_fields(
    raw, ports: PortBlock
) -> None:  # type: ignore[no-untyped-def]
    """An agent's endpoint decodes a neighbour's state lazily; every check still applies."""
    inbox = Inbox()
    ep = await LinkEndpoint.open(
        GCS, (LOOPBACK, ports.link_gcs), KEY, on_message=inbox, state_digests=True
    )
    try:
        now = time.time()
        agent = Signer(KEY, 1)
        full = VehicleState(
            1,
            now,
            (1.5, -2.0, 6.0),
            (0.5, 0.25, 0.0),
            seq=7,
            slot=3,
            offset=(8.0, -4.0),
            agent_state="formation",
            health=("gps",),
            link_sent=99,
            mission_phase="transit",
        )
        raw(agent.seal(full))
        raw(agent.seal(GcsHeartbeat(1, 1, now)))  # other messages decode as before
        assert await until(lambda: len(inbox.items) == 2)
        d = inbox.msgs[0]
        assert isinstance(d, StateDigest)
        assert (
            d.vehicle_id,
            d.timestamp,
            d.position,
            d.velocity,
            d.seq,
            d.slot,
            d.offset,
            d.agent_state,
            d.health,
        ) == (1, now, (1.5, -2.0, 6.0), (0.5, 0.25, 0.0), 7, 3, (8.0, -4.0), "formation", ("gps",))
        assert isinstance(inbox.msgs[1], GcsHeartbeat)
        assert ep.stats.peers[1].states == 1
        # A bad digest field drops the datagram; a bad field the digest never reads does not.
        body = to_list(dataclasses.replace(full, timestamp=now + 0.1))
        body[3] = (float("nan"), 0.0, 6.0)  # position
        raw(agent.seal_body(pack_list(body)))
        body = to_list(dataclasses.replace(full, timestamp=now + 0.2))
        body[22] = 12345  # failsafe: not a digest field
        raw(agent.seal_body(pack_list(body)))
        raw(Signer(KEY, 2).seal(state(3, now, 1)))  # spoofed: claims vehicle 3
        raw(agent.seal(dataclasses.replace(full, timestamp=now + 0.3, seq=8)))
        assert await until(lambda: ep.stats.dropped == 2)
        assert await until(lambda: len(inbox.items) == 4)
        assert ep.stats.drops[DropReason.UNDECODABLE] == 1
        assert ep.stats.drops[DropReason.SPOOFED] == 1
    finally:
        ep.close()


async def test_an_exchange_hands_datagrams_over_and_the_receive_path_still_checks(
    ports: PortBlock,
) -> None:
    """Endpoints of one InProcessExchange skip the kernel between them, nothing else."""
    ex = InProcessExchange()
    inboxes = [Inbox() for _ in range(3)]
    a, b = [
        await LinkEndpoint.open(
            i + 1, (LOOPBACK, ports.link_vehicle + i), KEY, on_message=inboxes[i], exchange=ex
        )
        for i in range(2)
    ]
    outsider = await LinkEndpoint.open(
        3, (LOOPBACK, ports.link_vehicle + 2), KEY, on_message=inboxes[2]
    )
    try:
        now = time.time()
        a.send_many(state(1, now, 1), [b.address, outsider.address])
        assert await until(lambda: len(inboxes[1].items) == 1 and len(inboxes[2].items) == 1)
        assert inboxes[1].items[0] == (state(1, now, 1), 1, a.address)
        assert a.stats.sent == 2 and a.stats.in_process == 1  # the outsider got a datagram
        outsider.send(state(3, now, 1), b.address)  # and it reaches b through b's socket
        assert await until(lambda: len(inboxes[1].items) == 2)
        # The receive path is b's own: a replay and a forgery through the exchange are dropped.
        sealed = a.signer.seal(state(1, now + 0.1, 2))
        a.send_raw(sealed, b.address)
        a.send_raw(sealed, b.address)
        a.send_raw(Signer(dev_key("attacker"), 1).seal(state(1, now + 0.2, 3)), b.address)
        assert await until(lambda: b.stats.dropped == 2)
        assert b.stats.drops[DropReason.REPLAYED] == 1 and b.stats.drops[DropReason.FORGED] == 1
        assert a.stats.in_process == 4
        b.close()  # gone from the exchange: a's datagrams to its address take the socket
        a.send(state(1, now + 0.3, 4), b.address)
        await settle()
        assert a.stats.in_process == 4 and len(inboxes[1].items) == 3
    finally:
        for ep in (a, b, outsider):
            ep.close()


async def test_an_exchange_keeps_the_senders_impairment(ports: PortBlock) -> None:
    ex = InProcessExchange()
    lossy = Impairment(loss=Bernoulli(1.0))
    inbox = Inbox()
    b = await LinkEndpoint.open(
        2, (LOOPBACK, ports.link_vehicle + 1), KEY, on_message=inbox, exchange=ex
    )
    a = await LinkEndpoint.open(1, (LOOPBACK, ports.link_vehicle), KEY, lossy, exchange=ex)
    delayed = await LinkEndpoint.open(
        3, (LOOPBACK, ports.link_vehicle + 2), KEY, Impairment(delay=(0.2, 0.2)), exchange=ex
    )
    try:
        now = time.time()
        for k in range(10):
            a.send(state(1, now + k * 0.01, k + 1), b.address)
        t0 = time.monotonic()
        delayed.send(state(3, now, 1), b.address)
        assert await until(lambda: len(inbox.items) == 1)
        assert time.monotonic() - t0 >= 0.19  # held by the shim, then handed over
        assert a.stats.impaired_drops == 10 and a.stats.in_process == 0
        assert delayed.stats.in_process == 1
        assert [m.vehicle_id for m in inbox.msgs] == [3]
    finally:
        for ep in (a, b, delayed):
            ep.close()
