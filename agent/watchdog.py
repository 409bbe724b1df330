"""Watchdogs: GCS heartbeat loss (T1 hold, T2 land) and control-loop stall.

Each is a small pure unit driven by an explicit clock, so it is tested without processes. The
loop-stall watchdog matters because MAVSDK keeps re-sending the last offboard setpoint by itself:
a frozen control loop would otherwise leave the vehicle flying its last velocity for ever, and
the autopilot's own offboard-loss failsafe would never fire while the process lives.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from enum import IntEnum
from typing import ClassVar

log = logging.getLogger("duss.agent.watchdog")


class GcsLossLevel(IntEnum):
    OK = 0
    HOLD = 1  # silent for longer than T1
    LAND = 2  # silent for longer than T2


class GcsLossWatchdog:
    """How long the GCS has been silent, as a level: OK, HOLD after T1, LAND after T2.

    The clock starts at construction, so a GCS that never appears counts as lost; the daemon
    only acts on levels while airborne. `escalation` returns a level once, when it is first
    reached, so each failsafe is applied once per loss; a heartbeat re-arms both.
    """

    def __init__(self, hold_s: float, land_s: float, now: float) -> None:
        if not 0 < hold_s < land_s:
            raise ValueError(f"need 0 < T1 < T2, got T1={hold_s}, T2={land_s}")
        self.hold_s = hold_s
        self.land_s = land_s
        self._last = now
        self._reported = GcsLossLevel.OK
        self.heartbeats = 0

    def heartbeat(self, now: float) -> None:
        self._last = max(self._last, now)
        self.heartbeats += 1

    def silent_for(self, now: float) -> float:
        return max(0.0, now - self._last)

    def level(self, now: float) -> GcsLossLevel:
        silent = self.silent_for(now)
        if silent >= self.land_s:
            return GcsLossLevel.LAND
        if silent >= self.hold_s:
            return GcsLossLevel.HOLD
        return GcsLossLevel.OK

    def escalation(self, now: float) -> GcsLossLevel | None:
        """The new level if it differs from the last one reported (OK again = recovered)."""
        lvl = self.level(now)
        if lvl == self._reported:
            return None
        self._reported = lvl
        return lvl


class LoopStallWatchdog:
    """Fires when the control loop has not ticked for `limit_s` while armed to watch.

    `beat` is called by the loop each tick; `check` by whoever watches (a thread, so that even
    a blocked event loop is caught). `check` returns True once per stall.
    """

    def __init__(self, limit_s: float, now: float) -> None:
        if not limit_s > 0:
            raise ValueError(f"loop stall limit must be > 0, got {limit_s}")
        self.limit_s = limit_s
        self._last = now
        self._fired = False
        self.stalls = 0

    def beat(self, now: float) -> None:
        self._last = now
        self._fired = False

    def late_by(self, now: float) -> float:
        return max(0.0, now - self._last)

    def check(self, now: float) -> bool:
        if self._fired or self.late_by(now) < self.limit_s:
            return False
        self._fired = True
        self.stalls += 1
        return True


class WatchdogThread:
    """Runs `LoopStallWatchdog.check` in a thread of its own and calls `on_stall(late_by)`.

    A thread, not an asyncio task: a control loop stuck in a blocking call blocks the event
    loop too, and a task-based watchdog would then never run. `armed()` says whether a stall
    matters now (only while the loop is driving the autopilot).

    Every WatchdogThread of a process with the same period shares one checking thread
    (`loop-watchdog`): an agent host's 100 agents would otherwise wake 100 threads 20 times a
    second, each taking the GIL from the event loop. `on_stall` runs in a thread started for
    that stall, so one vehicle's blocking Hold does not delay another vehicle's check.
    """

    def __init__(
        self,
        watchdog: LoopStallWatchdog,
        armed: Callable[[], bool],
        on_stall: Callable[[float], None],
        period_s: float = 0.05,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._wd = watchdog
        self._armed = armed
        self._on_stall = on_stall
        self._period = period_s
        self._clock = clock
        self._ticker: _Ticker | None = None
        self._stall: threading.Thread | None = None

    def start(self) -> None:
        self._ticker = _Ticker.shared(self._period)
        self._ticker.add(self)

    def stop(self) -> None:
        """No check after this returns; a stall callback still running is waited for (2 s)."""
        if self._ticker is not None:
            self._ticker.remove(self)
            self._ticker = None
        stall = self._stall
        if stall is not None and stall.is_alive():
            stall.join(timeout=2.0)

    def check(self) -> None:
        """One look (the shared thread calls this every period)."""
        now = self._clock()
        if not self._armed():
            self._wd.beat(now)  # nothing to watch: do not carry old silence into formation
            return
        if self._wd.check(now):
            late = self._wd.late_by(now)
            self._stall = threading.Thread(
                target=self._on_stall, args=(late,), name="loop-stall", daemon=True
            )
            self._stall.start()


class _Ticker:
    """The one thread that checks every WatchdogThread of a given period."""

    _shared: ClassVar[dict[float, _Ticker]] = {}
    _shared_lock: ClassVar[threading.Lock] = threading.Lock()

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self._lock = threading.Lock()
        self._members: list[WatchdogThread] = []
        self._thread = threading.Thread(target=self._run, name="loop-watchdog", daemon=True)
        self._thread.start()

    @classmethod
    def shared(cls, period_s: float) -> _Ticker:
        with cls._shared_lock:
            t = cls._shared.get(period_s)
            if t is None:
                t = cls._shared[period_s] = cls(period_s)
            return t

    def add(self, member: WatchdogThread) -> None:
        with self._lock:
            self._members.append(member)

    def remove(self, member: WatchdogThread) -> None:
        """After this returns the member is not being checked and will not be again."""
        with self._lock:
            if member in self._members:
                self._members.remove(member)

    def _run(self) -> None:
        while True:
            time.sleep(self.period_s)
            with self._lock:  # held while checking: remove() waits for a check under way
                for m in self._members:
                    try:
                        m.check()
                    except Exception:  # one watchdog's bad `armed` must not end the others'
                        log.exception("loop watchdog check failed")
