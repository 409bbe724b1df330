"""Latest state of every neighbour, stamped with the sender's clock, with staleness and range.

The delay analysis (docs/cvpf.md, section Delay) shows why: each vehicle must use its own
current state and only the newest message of each neighbour, drop stale ones, and know each
message's age so cvpf can extrapolate it. An older message arriving late never replaces a newer
one (UDP reorders).
"""

from __future__ import annotations

from dataclasses import dataclass
from operator import attrgetter
from typing import NamedTuple

import numpy as np


class NeighbourState(NamedTuple):
    """One neighbour's report in the swarm frame (ENU), as the table keeps it.

    A NamedTuple (immutable): one is built per state heard, ~100 a second per vehicle at
    N=100, and a frozen dataclass's __init__ costs three times as much."""

    vid: int
    t: float  # sender's timestamp (UNIX seconds; same host clock in SITL, GPS/NTP in the field)
    x: float
    y: float
    z: float
    vx: float
    vy: float
    offset: tuple[float, float] | None = None  # its formation offset, if it reports one
    state: str = ""


@dataclass(frozen=True)
class NeighbourSet:
    """The neighbours the control law uses at one instant, as arrays for cvpf."""

    ids: tuple[int, ...]
    p: np.ndarray  # (k, 2)
    v: np.ndarray  # (k, 2)
    z: np.ndarray  # (k,)
    age: np.ndarray  # (k,) seconds, >= 0
    states: tuple[NeighbourState, ...]
    max_age: float  # the largest of `age` (0 without neighbours), logged every tick


_BY_VID = attrgetter("vid")


class NeighbourTable:
    """Newest report per neighbour; `select` drops the stale and the out-of-range ones."""

    def __init__(self, own_id: int, timeout_s: float) -> None:
        if not timeout_s > 0:
            raise ValueError(f"neighbour timeout must be > 0, got {timeout_s}")
        self.own_id = own_id
        self.timeout_s = timeout_s
        self._latest: dict[int, NeighbourState] = {}
        self.rejected_old = 0  # reports older than the one held (reordered datagrams)

    def update(self, report: NeighbourState) -> bool:
        """Keep `report` if it is newer than what we hold; returns whether it was kept."""
        if report.vid == self.own_id:
            return False
        held = self._latest.get(report.vid)
        if held is not None and report.t <= held.t:
            self.rejected_old += 1
            return False
        self._latest[report.vid] = report
        return True

    def forget(self, vid: int) -> None:
        self._latest.pop(vid, None)

    def latest(self, vid: int) -> NeighbourState | None:
        return self._latest.get(vid)

    def known(self) -> tuple[int, ...]:
        return tuple(sorted(self._latest))

    def select(self, now: float, own_xy: tuple[float, float], comm_range: float) -> NeighbourSet:
        """Neighbours fresher than the timeout and strictly closer than R (paper eq. 1).

        Reports stamped in the future (clock skew) count as age 0; stale reports are also
        removed from the table so a vanished vehicle leaves for good until it speaks again.
        """
        # Runs every control tick over every neighbour heard in the last timeout (at N=100
        # ~50, most of them out of range): one pass with locals, and the ages of the few kept.
        r2 = comm_range**2
        ox, oy = own_xy
        timeout = self.timeout_s
        latest = self._latest
        kept: list[NeighbourState] = []
        stale: list[int] = []
        for r in latest.values():
            if now - r.t > timeout:
                stale.append(r.vid)
                continue
            dx = r.x - ox
            dy = r.y - oy
            if not dx * dx + dy * dy >= r2:
                kept.append(r)
        for vid in stale:
            del latest[vid]
        kept.sort(key=_BY_VID)  # ids in ascending order (logs and reports); the law does not care
        k = len(kept)
        ages = [x if x > 0.0 else 0.0 for x in [now - r.t for r in kept]]
        a = np.array([(r.x, r.y, r.vx, r.vy, r.z) for r in kept], dtype=float).reshape(k, 5)
        return NeighbourSet(
            ids=tuple(r.vid for r in kept),
            p=a[:, 0:2],
            v=a[:, 2:4],
            z=a[:, 4],
            age=np.array(ages, dtype=float).reshape(k),
            states=tuple(kept),
            max_age=max(ages) if k else 0.0,
        )
