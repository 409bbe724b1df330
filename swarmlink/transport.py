"""LinkEndpoint: one asyncio UDP socket that seals, sends, verifies and dispatches messages.

Receive path: size/version/tag checks (Signer.verify) -> timestamp window and per-sender
sequence (ReplayGuard) -> body decode -> sender-id consistency -> sender allowed for this
message type -> newest-state-only -> callbacks. Every rejection is counted in
`stats.drops[reason]`; nothing raises out of it, and a callback that raises is logged and
counted (`stats.handler_errors`) instead of killing the socket.

The per-type sender policy (`allow`) is the node's role check: every key holder can sign, so an
agent names who may command it (the GCS ids) and whose states it takes (the swarm's vehicles);
a datagram from anyone else is dropped as `unauthorized` before any callback sees it.

Send path: seal once, then per destination ask the impairment shim (if any) how many copies to
send and when (loop.call_later for delayed copies).

Endpoints of one process that share an `InProcessExchange` (an agent host's agents) hand each
other their datagrams on the event loop instead of through the kernel: the same sealed bytes,
the same receive path (tag, replay guard, policy), the same impairment shim on the way out.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import socket
import struct
import time
from collections.abc import Callable, Collection, Iterable, Mapping
from typing import Any, TypeVar

from duss.errors import LinkError
from swarmlink.codec import (
    TYPE_CODES,
    DecodeError,
    DropReason,
    StateDigest,
    body_type_code,
    decode,
    decode_state_digest,
)
from swarmlink.impairment import Impairment, ImpairmentShim
from swarmlink.keys import SwarmKey
from swarmlink.replay import ReplayGuard
from swarmlink.schema import Ack, AutopilotText, GcsHeartbeat, Message, VehicleState
from swarmlink.signing import Signer
from swarmlink.stats import LinkStats
from swarmlink.zenoh_link import ZenohCarrier

log = logging.getLogger(__name__)

Addr = tuple[str, int]
MessageCallback = Callable[[Any, int, Addr], None]  # a Message, or a StateDigest
#: Message type -> the sender ids it is accepted from (a type not named: from every sender).
SenderPolicy = Mapping[type, Collection[int]]
M = TypeVar("M", bound=Message | StateDigest)
_STATE_CODE = TYPE_CODES[VehicleState]
#: Receive buffer asked for (the kernel caps it at net.core.rmem_max): ~1 s of a 100-vehicle
#: swarm's states, so a briefly busy node loses none of the acks among them.
RCVBUF_BYTES = 1 << 20


def _claimed_sender(msg: Message) -> int | None:
    """The node id a message says it is from (must equal the authenticated header sender)."""
    if isinstance(msg, VehicleState | Ack | AutopilotText):
        return msg.vehicle_id
    if isinstance(msg, GcsHeartbeat):
        return msg.gcs_id
    return None


class _Protocol(asyncio.DatagramProtocol):
    def __init__(self, endpoint: LinkEndpoint) -> None:
        self.endpoint = endpoint

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.endpoint._receive(data, (addr[0], addr[1]))

    def error_received(self, exc: Exception) -> None:  # e.g. ICMP port unreachable
        self.endpoint.stats.send_errors += 1


class InProcessExchange:
    """The endpoints of one process and one event loop, by bound address.

    A datagram from one of them to another's address is handed over with `loop.call_soon`
    (after the sender's impairment shim, in order, as the kernel would deliver it) instead of
    sendto and a receive: on an agent host most of a vehicle's neighbours are in the same
    process, and the two system calls and the loop's wake-up cost more than verifying the
    datagram. Every endpoint keeps its own socket for everyone else (the GCS, other hosts).
    """

    def __init__(self) -> None:
        self._by_addr: dict[Addr, LinkEndpoint] = {}

    def join(self, ep: LinkEndpoint) -> None:
        self._by_addr[ep.address] = ep

    def leave(self, ep: LinkEndpoint) -> None:
        if self._by_addr.get(ep.address) is ep:
            del self._by_addr[ep.address]

    def get(self, addr: Addr) -> LinkEndpoint | None:
        return self._by_addr.get(addr)


class LinkEndpoint:
    """A node's swarm-link socket. Create with `await LinkEndpoint.open(...)`.

    `on_message(msg, sender_id, addr)` sees every accepted message; `subscribe(type, cb)` adds
    typed listeners (CommandSender listens for Acks, CommandReceiver for Commands). A node's own
    datagrams (multicast loopback) are ignored.
    """

    def __init__(
        self,
        sender_id: int,
        key: SwarmKey | bytes,
        impairment: Impairment | None = None,
        *,
        clock: Callable[[], float] = time.time,
        on_message: MessageCallback | None = None,
        allow: SenderPolicy | None = None,
        state_digests: bool = False,
    ) -> None:
        self.sender_id = sender_id
        self.state_digests = state_digests
        self.signer = Signer(key, sender_id, clock=clock)
        self.guard = ReplayGuard()
        self.stats = LinkStats()
        self.on_message = on_message
        self.impairment = impairment
        self._shim: ImpairmentShim | None = (
            impairment.start(salt=sender_id) if impairment and not impairment.is_null else None
        )
        self._clock = clock
        self._listeners: dict[type, list[Callable[[Any, int, Addr], None]]] = {}
        self._transport: asyncio.DatagramTransport | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._pending: dict[int, asyncio.TimerHandle] = {}
        self._keys = itertools.count()
        self._newest_state: dict[int, tuple[int, int]] = {}  # sender -> (boot, header seq)
        self._group: Addr | None = None
        self._allowed: dict[type, frozenset[int]] = {}
        for msg_type, ids in (allow or {}).items():
            self.allow_senders(msg_type, ids)
        self.address: Addr = ("", 0)
        self._carrier: ZenohCarrier | None = None
        self._exchange: InProcessExchange | None = None

    @classmethod
    async def open(
        cls,
        sender_id: int,
        bind: Addr,
        key: SwarmKey | bytes,
        impairment: Impairment | None = None,
        *,
        on_message: MessageCallback | None = None,
        clock: Callable[[], float] = time.time,
        multicast: Addr | None = None,
        multicast_if: str = "127.0.0.1",
        multicast_ttl: int = 0,
        allow: SenderPolicy | None = None,
        zenoh: ZenohCarrier | None = None,
        state_digests: bool = False,
        exchange: InProcessExchange | None = None,
    ) -> LinkEndpoint:
        """Bind a UDP socket at `bind` (port 0 picks one; see `.address`).

        exchange=InProcessExchange(): datagrams to the other endpoints of this exchange (same
        process and loop) skip the kernel; `stats.in_process` counts them. Not with zenoh=.

        zenoh=ZenohCarrier(...): carry the same sealed frames over Zenoh instead of UDP (no UDP
        socket then; `bind` is only this node's address). Everything above the carrier (replay
        guard, sender policy, impairment shim, acks and retries) is the same.

        allow={MsgType: sender ids} drops (and counts as `unauthorized`) a message of that type
        from any other sender; see `allow_senders`.

        state_digests=True: received VehicleStates are delivered as `StateDigest`s (the fields
        a peer's control law reads, decoded lazily after the tag verified: codec.py), to
        on_message and to subscribers of StateDigest; the sender policy and newest-state rule
        still go by VehicleState. For agents, which hear every neighbour at 10 Hz; a GCS
        wants whole states.

        multicast=(group, port) also joins that group on interface `multicast_if` and lets
        `send_group` reach every member with one datagram; bind's port must equal the group port
        (the socket then listens on every interface at that port, SO_REUSEPORT, so several
        nodes on one host can share the group). The defaults (interface 127.0.0.1, TTL 0) keep
        every multicast datagram on this host; a field mesh passes its interface address and
        multicast_ttl=1.
        """
        ep = cls(
            sender_id,
            key,
            impairment,
            clock=clock,
            on_message=on_message,
            allow=allow,
            state_digests=state_digests,
        )
        loop = asyncio.get_running_loop()
        if zenoh is not None:
            ep._loop = loop

            def deliver(data: bytes, addr: Addr) -> None:  # on a Zenoh thread
                with contextlib.suppress(RuntimeError):  # the loop already closed
                    loop.call_soon_threadsafe(ep._receive, data, addr)

            zenoh.open(deliver)
            ep._carrier = zenoh
            ep.address = bind
            return ep
        try:
            if multicast is None:
                transport, _ = await loop.create_datagram_endpoint(
                    lambda: _Protocol(ep), local_addr=bind, family=socket.AF_INET
                )
            else:
                sock = _multicast_socket(bind, multicast, multicast_if, multicast_ttl)
                transport, _ = await loop.create_datagram_endpoint(lambda: _Protocol(ep), sock=sock)
                ep._group = multicast
        except OSError as exc:
            raise LinkError(
                f"cannot open the swarm link on {bind[0]}:{bind[1]}: {exc.strerror or exc}"
            ) from None
        ep._transport = transport
        ep._loop = loop
        sock = transport.get_extra_info("socket")
        if sock is not None:  # a GCS of 100 vehicles hears 1,000 states a second: room for bursts
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        sockname = transport.get_extra_info("sockname")
        ep.address = (sockname[0], sockname[1])
        if exchange is not None and ep._group is None:
            ep._exchange = exchange
            exchange.join(ep)
        return ep

    async def __aenter__(self) -> LinkEndpoint:
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._transport is None and self._carrier is None

    def subscribe(
        self, msg_type: type[M], callback: Callable[[M, int, Addr], None]
    ) -> Callable[[], None]:
        """Call `callback(msg, sender_id, addr)` for every accepted message of `msg_type`.

        Returns a function that removes the subscription.
        """
        lst = self._listeners.setdefault(msg_type, [])
        lst.append(callback)

        def unsubscribe() -> None:
            with contextlib.suppress(ValueError):
                lst.remove(callback)

        return unsubscribe

    def allow_senders(self, msg_type: type, ids: Collection[int] | None) -> None:
        """Accept `msg_type` only from `ids` (None: from every authenticated sender again)."""
        if ids is None:
            self._allowed.pop(msg_type, None)
        else:
            self._allowed[msg_type] = frozenset(ids)

    # --- sending ------------------------------------------------------------------------------

    def send(self, msg: Message, addr: Addr) -> None:
        """Seal and send one datagram to addr (never blocks; loss is the link's business)."""
        self.send_many(msg, (addr,))

    def send_many(self, msg: Message, addrs: Iterable[Addr]) -> None:
        """Seal once and send the same datagram to every address (e.g. a state to the roster)."""
        if self.closed:
            raise LinkError("swarm link endpoint is closed")
        data = self.signer.seal(msg)
        if self._carrier is not None:  # one put per key; the shim plans per key as per address
            for k in self._carrier.keys_for(msg, addrs):
                self._send_raw(data, (k, 0))
            return
        for addr in addrs:
            self._send_raw(data, addr)

    def send_group(self, msg: Message) -> None:
        """One datagram to the multicast group (requires `multicast=` at open)."""
        if self._group is None:
            raise LinkError("this endpoint was opened without a multicast group")
        self.send(msg, self._group)

    def send_raw(self, data: bytes, addr: Addr) -> None:
        """Send bytes as they are (tests and benchmarks inject replays and forgeries with it)."""
        self._send_raw(data, addr)

    def _send_raw(self, data: bytes, addr: Addr) -> None:
        shim = self._shim
        if shim is None:
            self._sendto(data, addr)
            return
        delays = shim.plan(addr)
        if not delays:
            self.stats.impaired_drops += 1
            return
        assert self._loop is not None
        for d in delays:
            if d <= 0:
                self._sendto(data, addr)
            else:
                key = next(self._keys)
                self._pending[key] = self._loop.call_later(d, self._fire, key, data, addr)

    def _fire(self, key: int, data: bytes, addr: Addr) -> None:
        self._pending.pop(key, None)
        self._sendto(data, addr)

    def _sendto(self, data: bytes, addr: Addr) -> None:
        exchange = self._exchange
        if exchange is not None:
            peer = exchange.get(addr)
            if peer is not None and peer._loop is self._loop:
                assert self._loop is not None
                self._loop.call_soon(peer._handed, data, self.address)
                self.stats.sent += 1
                self.stats.in_process += 1
                return
        if self._carrier is not None:
            try:
                self._carrier.put(addr[0], data)
                self.stats.sent += 1
            except Exception:  # a Zenoh error loses this frame, like a failed sendto
                self.stats.send_errors += 1
            return
        t = self._transport
        if t is None:
            return
        try:
            t.sendto(data, addr)
            self.stats.sent += 1
        except OSError:
            self.stats.send_errors += 1

    # --- receiving ----------------------------------------------------------------------------

    def _handed(self, data: bytes, addr: Addr) -> None:
        """A datagram from an endpoint of our InProcessExchange (dropped if we closed since)."""
        if self._transport is not None:
            self._receive(data, addr)

    def _receive(self, data: bytes, addr: Addr) -> None:
        # Every datagram a node hears runs this (an agent of a 100-vehicle swarm: ~100 a
        # second), so the frame is unpacked into locals once.
        stats = self.stats
        try:
            sender, boot, seq, ts, body = self.signer.verify(data)
        except DecodeError as exc:
            stats.drop(exc.reason)
            return
        if sender == self.sender_id:
            return  # our own multicast datagram looped back
        reason = self.guard.check(sender, boot, seq, ts, self._clock())
        if reason is not None:
            stats.drop(reason)
            return
        msg: Message | StateDigest
        try:
            if self.state_digests and body_type_code(body) == _STATE_CODE:
                msg = decode_state_digest(body)
                kind: type = VehicleState
                claimed: int | None = msg.vehicle_id
            else:
                msg = decode(body)
                kind = type(msg)
                claimed = _claimed_sender(msg)
        except DecodeError as exc:
            stats.drop(exc.reason)
            return
        if claimed is not None and claimed != sender:
            stats.drop(DropReason.SPOOFED)
            return
        allowed = self._allowed.get(kind)
        if allowed is not None and sender not in allowed:
            stats.drop(DropReason.UNAUTHORIZED)
            stats.peer(sender).unauthorized += 1
            return
        if kind is VehicleState:  # newest state only: one sent earlier is superseded
            newest = self._newest_state.get(sender)
            if newest is not None and newest[0] == boot and seq < newest[1]:
                stats.drop(DropReason.REORDERED)
                return
            self._newest_state[sender] = (boot, seq)
        stats.received += 1
        peer = stats.peer(sender)
        peer.received += 1
        peer.last_rx_time = self._clock()
        if kind is VehicleState:
            stats.note_state(sender, msg.seq)  # type: ignore[union-attr]
        self._dispatch(msg, sender, addr)

    def _dispatch(self, msg: Message | StateDigest, sender: int, addr: Addr) -> None:
        for cb in tuple(self._listeners.get(type(msg), ())):
            self._call(cb, msg, sender, addr)
        if self.on_message is not None:
            self._call(self.on_message, msg, sender, addr)

    def _call(
        self,
        cb: Callable[[Any, int, Addr], None],
        msg: Message | StateDigest,
        sender: int,
        addr: Addr,
    ) -> None:
        try:
            cb(msg, sender, addr)
        except Exception:
            self.stats.handler_errors += 1
            log.exception(
                "swarm-link callback %r failed on %s from %d", cb, type(msg).__name__, sender
            )

    def close(self) -> None:
        """Close the socket and cancel datagrams still held by the impairment shim."""
        for h in self._pending.values():
            h.cancel()
        self._pending.clear()
        if self._exchange is not None:
            self._exchange.leave(self)
            self._exchange = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None
        if self._carrier is not None:
            self._carrier.close()
            self._carrier = None


def _multicast_socket(bind: Addr, group: Addr, iface: str, ttl: int) -> socket.socket:
    if bind[1] != group[1]:
        raise OSError(f"multicast needs bind port == group port ({bind[1]} != {group[1]})")
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if hasattr(socket, "SO_REUSEPORT"):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        s.bind(("", group[1]))
        mreq = struct.pack("=4s4s", socket.inet_aton(group[0]), socket.inet_aton(iface))
        s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(iface))
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, ttl)
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
        s.setblocking(False)
    except OSError:
        s.close()
        raise
    return s
