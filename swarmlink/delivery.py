"""Reliable commands over the lossy link: ids, acks, retries with backoff, exactly-once execution.

CommandSender (GCS side) resends a command to the targets that have not acked, on a backoff
schedule (RETRY_INITIAL_S growing by RETRY_FACTOR to RETRY_MAX_S), until all ack or the deadline
passes. Every retry is a new datagram (new sequence number), so replay protection never eats a
retry. CommandReceiver (agent side) runs the handler once per (sender, cmd_id) and answers any
duplicate with the first result. LAND_ALL is its own path: a burst to every vehicle at once,
repeated every LAND_ALL_REPEAT_S to those that have not acked, independent of any other command
(it cancels their retries, so no older motion command can arrive after it).
"""

from __future__ import annotations

import asyncio
import inspect
import logging
import time
from collections import OrderedDict
from collections.abc import Awaitable, Callable, Collection, Generator, Mapping
from dataclasses import dataclass, field
from typing import Any

from duss.errors import LinkError
from swarmlink.schema import Ack, AckStatus, Command, CommandKind
from swarmlink.transport import Addr, LinkEndpoint

log = logging.getLogger(__name__)

#: First retry after this long (a 200-600 ms link has a 0.4-1.2 s round trip; retrying before
#: an ack could be back costs bandwidth but wins latency under loss).
RETRY_INITIAL_S = 0.25
RETRY_FACTOR = 1.5
RETRY_MAX_S = 0.5
DEFAULT_DEADLINE_S = 15.0
#: Copies of LAND_ALL sent at once, and the repeat period until every vehicle acks.
LAND_ALL_BURST = 3
LAND_ALL_REPEAT_S = 0.1
LAND_ALL_DEADLINE_S = 60.0
#: Commands remembered per receiver for duplicate detection (far more than a deadline's worth).
RECEIVER_HISTORY = 4096
#: Copies of a DONE ack (nobody retries for it; the state report also shows progress).
DONE_COPIES = 2


class Backoff:
    """The retry schedule as a small state machine: `next()` returns the next wait."""

    def __init__(
        self,
        initial: float = RETRY_INITIAL_S,
        factor: float = RETRY_FACTOR,
        maximum: float = RETRY_MAX_S,
    ) -> None:
        self.initial, self.factor, self.maximum = initial, factor, maximum
        self.current = initial
        self.attempts = 0

    def next(self) -> float:
        wait = self.current
        self.current = min(self.current * self.factor, self.maximum)
        self.attempts += 1
        return wait

    def reset(self) -> None:
        self.current = self.initial
        self.attempts = 0


@dataclass
class _Pending:
    command: Command
    outstanding: set[int]
    acks: dict[int, Ack] = field(default_factory=dict)
    event: asyncio.Event = field(default_factory=asyncio.Event)
    cancelled: bool = False


class LandAllProgress:
    """Per-vehicle status of a running LAND_ALL; `await progress` waits until all acked.

    status[vid] is None until vehicle vid acks, then its AckStatus; `done` is set when every
    vehicle has acked (or the deadline passed / cancel() was called: check `complete`).
    """

    def __init__(self, cmd_id: int, vehicles: Collection[int]) -> None:
        self.cmd_id = cmd_id
        self.status: dict[int, AckStatus | None] = dict.fromkeys(vehicles)
        self.acks: dict[int, Ack] = {}
        self.acked_at: dict[int, float] = {}  # loop time of each first ack
        self.started_at = time.monotonic()
        self.rounds = 0
        self.done = asyncio.Event()
        self.task: asyncio.Task[None] | None = None

    @property
    def pending(self) -> set[int]:
        return {v for v, s in self.status.items() if s is None}

    @property
    def complete(self) -> bool:
        return not self.pending

    def _ack(self, ack: Ack) -> None:
        if ack.vehicle_id not in self.status:
            return
        if self.status[ack.vehicle_id] is None:
            self.acked_at[ack.vehicle_id] = time.monotonic()
        self.status[ack.vehicle_id] = ack.status
        self.acks[ack.vehicle_id] = ack
        if self.complete:
            self.done.set()

    async def wait(self, timeout: float | None = None) -> bool:
        """Wait for completion (or timeout); returns `complete`."""
        try:
            await asyncio.wait_for(self.done.wait(), timeout)
        except asyncio.TimeoutError:
            pass
        return self.complete

    def cancel(self) -> None:
        if self.task is not None:
            self.task.cancel()
        self.done.set()

    def __await__(self) -> Generator[Any, None, LandAllProgress]:
        yield from self.done.wait().__await__()
        return self


class CommandSender:
    """Sends commands from one node (the GCS) to vehicles in `roster` (vehicle id -> addr)."""

    def __init__(
        self,
        endpoint: LinkEndpoint,
        roster: Mapping[int, Addr],
        *,
        deadline_s: float = DEFAULT_DEADLINE_S,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.endpoint = endpoint
        self.roster = dict(roster)
        self.deadline_s = deadline_s
        self.on_ack: Callable[[Ack], None] | None = None  # sees every ack (e.g. later DONEs)
        self._clock = clock
        self._last_id = 0
        self._pending: dict[int, _Pending] = {}
        self._land_all: dict[int, LandAllProgress] = {}
        self._unsubscribe = endpoint.subscribe(Ack, self._on_ack)

    def new_cmd_id(self) -> int:
        """A fresh command id: milliseconds of unix time, strictly increasing.

        Time based so a restarted GCS never reuses an id a vehicle has already executed.
        """
        self._last_id = max(self._last_id + 1, int(self._clock() * 1000))
        return self._last_id

    def _addr(self, vid: int) -> Addr:
        try:
            return self.roster[vid]
        except KeyError:
            raise LinkError(f"vehicle {vid} is not in the roster") from None

    def _on_ack(self, ack: Ack, sender: int, addr: Addr) -> None:
        p = self._pending.get(ack.cmd_id)
        if p is not None and sender in p.outstanding | p.acks.keys():
            p.acks[sender] = ack
            p.outstanding.discard(sender)
            if not p.outstanding:
                p.event.set()
        la = self._land_all.get(ack.cmd_id)
        if la is not None:
            la._ack(ack)
        if self.on_ack is not None:
            self.on_ack(ack)

    async def send(self, command: Command, *, deadline_s: float | None = None) -> dict[int, Ack]:
        """Send until every target acks or the deadline passes; returns the acks received.

        A vehicle missing from the result never acked. Raises LinkError for an unknown target.
        """
        targets = command.targets or tuple(self.roster)
        addrs = {v: self._addr(v) for v in targets}
        if command.cmd_id in self._pending:
            raise LinkError(f"command id {command.cmd_id} is already in flight")
        p = _Pending(command, set(targets))
        self._pending[command.cmd_id] = p
        loop = asyncio.get_running_loop()
        end = loop.time() + (self.deadline_s if deadline_s is None else deadline_s)
        backoff = Backoff()
        try:
            while p.outstanding and not p.cancelled:
                self.endpoint.send_many(command, [addrs[v] for v in sorted(p.outstanding)])
                remaining = end - loop.time()
                if remaining <= 0:
                    break
                try:
                    await asyncio.wait_for(p.event.wait(), min(backoff.next(), remaining))
                except asyncio.TimeoutError:
                    pass
        finally:
            del self._pending[command.cmd_id]
        return dict(p.acks)

    def cancel_pending(self) -> None:
        """Stop retrying every in-flight command (their send() returns what it has)."""
        for p in self._pending.values():
            p.cancelled = True
            p.event.set()

    def land_all(
        self,
        cmd_id: int | None = None,
        *,
        burst: int = LAND_ALL_BURST,
        repeat_s: float = LAND_ALL_REPEAT_S,
        deadline_s: float = LAND_ALL_DEADLINE_S,
    ) -> LandAllProgress:
        """EMERGENCY: LAND_ALL to every roster vehicle now; returns the live progress.

        The first burst is sent before this returns (no await in between); a task repeats it
        to vehicles that have not acked every `repeat_s` until all have, or `deadline_s`.
        Pending retries of other commands are cancelled so none can overtake the landing.
        """
        cid = self.new_cmd_id() if cmd_id is None else cmd_id
        command = Command(CommandKind.LAND_ALL, cid, (), self._clock())
        self.cancel_pending()
        progress = LandAllProgress(cid, tuple(self.roster))
        self._land_all[cid] = progress
        self._land_all_round(command, progress, burst)
        progress.task = asyncio.get_running_loop().create_task(
            self._land_all_loop(command, progress, burst, repeat_s, deadline_s),
            name=f"land-all-{cid}",
        )
        return progress

    def _land_all_round(self, command: Command, progress: LandAllProgress, burst: int) -> None:
        addrs = [self.roster[v] for v in sorted(progress.pending)]
        for _ in range(burst):  # each copy is its own datagram: independent loss
            self.endpoint.send_many(command, addrs)
        progress.rounds += 1

    async def _land_all_loop(
        self,
        command: Command,
        progress: LandAllProgress,
        burst: int,
        repeat_s: float,
        deadline_s: float,
    ) -> None:
        loop = asyncio.get_running_loop()
        end = loop.time() + deadline_s
        try:
            while not progress.complete and loop.time() < end:
                try:
                    await asyncio.wait_for(progress.done.wait(), repeat_s)
                except asyncio.TimeoutError:
                    pass
                if progress.complete or self.endpoint.closed:
                    break
                self._land_all_round(command, progress, burst)
        finally:
            progress.done.set()
            self._land_all.pop(command.cmd_id, None)

    def close(self) -> None:
        self.cancel_pending()
        for la in list(self._land_all.values()):
            la.cancel()
        self._unsubscribe()


HandlerResult = AckStatus | tuple[AckStatus, str] | None
Handler = Callable[[Command, int], HandlerResult | Awaitable[HandlerResult]]


def _to_ack(result: object, cmd: Command, vid: int) -> Ack:
    if result is None:
        return Ack(cmd.cmd_id, vid, AckStatus.ACCEPTED)
    if isinstance(result, AckStatus):
        return Ack(cmd.cmd_id, vid, result)
    if (
        isinstance(result, tuple)
        and len(result) == 2
        and isinstance(result[0], AckStatus)
        and isinstance(result[1], str)
    ):
        return Ack(cmd.cmd_id, vid, result[0], result[1])
    log.error(
        "command handler returned %r for %s; expected AckStatus or (AckStatus, str)",
        result,
        cmd.kind.name,
    )
    return Ack(cmd.cmd_id, vid, AckStatus.REJECTED, f"internal error: handler returned {result!r}")


@dataclass
class _Record:
    ack: Ack | None  # None while an async handler runs
    addr: Addr


class CommandReceiver:
    """Runs `handler(command, sender_id)` once per (sender, cmd_id) and acks it.

    The handler returns AckStatus, (AckStatus, reason) or None (= ACCEPTED), directly or as a
    coroutine. If it raises, the command is REJECTED with the error as reason (and still never
    run again). Duplicates are answered with the recorded ack; duplicates that arrive while an
    async handler runs are ignored (the ack follows when it finishes). Commands not addressed to
    `vehicle_id` are ignored; commands from senders outside `accept_from` (when given) are
    rejected without running.
    """

    def __init__(
        self,
        endpoint: LinkEndpoint,
        handler: Handler,
        *,
        vehicle_id: int | None = None,
        accept_from: Collection[int] | None = None,
        history: int = RECEIVER_HISTORY,
    ) -> None:
        self.endpoint = endpoint
        self.handler = handler
        self.vehicle_id = endpoint.sender_id if vehicle_id is None else vehicle_id
        self.accept_from = None if accept_from is None else frozenset(accept_from)
        self.history = history
        self.executed = 0
        self.duplicates = 0
        self.ignored = 0
        self.last_cmd_id = 0
        self._records: OrderedDict[tuple[int, int], _Record] = OrderedDict()
        self._tasks: set[asyncio.Task[None]] = set()
        self._unsubscribe = endpoint.subscribe(Command, self._on_command)

    def _send_ack(self, ack: Ack, addr: Addr, copies: int = 1) -> None:
        if self.endpoint.closed:
            return
        for _ in range(copies):
            self.endpoint.send(ack, addr)

    def _on_command(self, cmd: Command, sender: int, addr: Addr) -> None:
        if not cmd.addressed_to(self.vehicle_id):
            self.ignored += 1
            return
        if self.accept_from is not None and sender not in self.accept_from:
            self._send_ack(
                Ack(
                    cmd.cmd_id,
                    self.vehicle_id,
                    AckStatus.REJECTED,
                    f"node {sender} may not command this vehicle",
                ),
                addr,
            )
            return
        key = (sender, cmd.cmd_id)
        rec = self._records.get(key)
        if rec is not None:
            self.duplicates += 1
            rec.addr = addr
            if rec.ack is not None:
                self._send_ack(rec.ack, addr)
            return
        rec = self._records[key] = _Record(None, addr)
        while len(self._records) > self.history:
            self._records.popitem(last=False)
        self.executed += 1
        self.last_cmd_id = max(self.last_cmd_id, cmd.cmd_id)
        try:
            result = self.handler(cmd, sender)
        except Exception as exc:
            self._handler_failed(cmd, rec, exc)
            return
        if inspect.isawaitable(result):
            task = asyncio.ensure_future(self._await(cmd, rec, result))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)
        else:
            self._finish(rec, _to_ack(result, cmd, self.vehicle_id))

    async def _await(self, cmd: Command, rec: _Record, aw: Awaitable[HandlerResult]) -> None:
        try:
            result = await aw
        except Exception as exc:
            self._handler_failed(cmd, rec, exc)
            return
        self._finish(rec, _to_ack(result, cmd, self.vehicle_id))

    def _handler_failed(self, cmd: Command, rec: _Record, exc: Exception) -> None:
        """A handler that raised rejects its command: the sender hears why, the agent flies on."""
        log.exception("command handler failed on %s %d", cmd.kind.name, cmd.cmd_id)
        reason = f"error: {type(exc).__name__}: {exc}"
        self._finish(rec, Ack(cmd.cmd_id, self.vehicle_id, AckStatus.REJECTED, reason))

    def _finish(self, rec: _Record, ack: Ack) -> None:
        rec.ack = ack
        self._send_ack(ack, rec.addr)

    def complete(
        self, cmd_id: int, sender: int, reason: str = "", status: AckStatus = AckStatus.DONE
    ) -> bool:
        """Report a long command finished (DONE) or failed later (REJECTED); duplicates of the
        command are answered with this from now on. False if the command is unknown."""
        rec = self._records.get((sender, cmd_id))
        if rec is None:
            return False
        rec.ack = Ack(cmd_id, self.vehicle_id, status, reason)
        self._send_ack(rec.ack, rec.addr, DONE_COPIES)
        return True

    def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        self._unsubscribe()
