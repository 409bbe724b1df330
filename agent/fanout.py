"""Who gets this vehicle's state on a given tick: relevance-limited fan-out by time to contact.

Every state a vehicle sends costs each receiver a verify + decode (and on one SITL host, the
kernel's loopback work on both ends), so all-to-all reporting grows as N^2: 100 vehicles at
10 Hz are ~99,000 datagrams a second. A peer only needs our state at the full rate while it
may use it, i.e. while we are within its communication range R (paper eq. 1) or could be by
its next update. Farther peers still need to hear from us before we can reach their range, so
they get our state at a period no longer than the time we could need to close the distance:

    slack = d - R                      (how far we are outside the peer's range)
    period = slack / closing_speed     (closing_speed = 2 x the swarm's speed limit)

at the full rate when slack is within one state period's closing distance, and never rarer than
`max_period_s`. A peer we have never heard from (or while our own position is unknown) gets our
state every `unknown_period_s`. Positions for this come from the peers' own states as they
arrive (`heard`), kept apart from the neighbour table, which forgets stale peers on purpose.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

Addr = tuple[str, int]

#: Never rarer than this to any peer (it is also how long a newly started peer may wait).
MAX_PERIOD_S = 5.0
#: Peers whose position we do not know (yet) get our state this often.
UNKNOWN_PERIOD_S = 1.0


class FanoutPlanner:
    """Per-peer send schedule for one vehicle's state reports (pure: the caller passes time)."""

    def __init__(
        self,
        roster: Mapping[int, Addr],
        comm_range: float,
        closing_speed: float,
        state_period_s: float,
        *,
        max_period_s: float = MAX_PERIOD_S,
        unknown_period_s: float = UNKNOWN_PERIOD_S,
    ) -> None:
        if not (comm_range > 0 and closing_speed > 0 and state_period_s > 0):
            raise ValueError("comm_range, closing_speed and state_period_s must be > 0")
        self.roster = dict(roster)
        self.comm_range = comm_range
        self.closing_speed = closing_speed
        self.state_period_s = state_period_s
        self.max_period_s = max(max_period_s, state_period_s)
        self.unknown_period_s = unknown_period_s
        self._pos: dict[int, tuple[float, float]] = {}
        self._next: dict[int, float] = {}

    def heard(self, vid: int, x: float, y: float) -> None:
        """A peer's newest reported position (from its state)."""
        if vid in self.roster:
            self._pos[vid] = (x, y)

    def set_comm_range(self, comm_range: float) -> None:
        """New CVPF parameters: the schedule follows at the next tick."""
        if comm_range > 0:
            self.comm_range = comm_range
            self._next.clear()

    def period(self, distance: float) -> float:
        """How often a peer `distance` away gets our state (s)."""
        slack = distance - self.comm_range
        if not math.isfinite(slack) or slack <= self.closing_speed * self.state_period_s:
            return self.state_period_s
        return min(self.max_period_s, slack / self.closing_speed)

    def due(self, now: float, own_xy: tuple[float, float] | None) -> list[Addr]:
        """The peers to send to now (`now`: a monotonic clock), each scheduled again."""
        out: list[Addr] = []
        nxt = self._next
        pos = self._pos
        # Half a tick of tolerance, so a period of k ticks is sent every k ticks, not k + 1.
        horizon = now + 0.5 * self.state_period_s
        for vid, addr in self.roster.items():
            if nxt.get(vid, -math.inf) > horizon:
                continue
            p = pos.get(vid)
            if p is None or own_xy is None:
                period = self.unknown_period_s
            else:
                period = self.period(math.hypot(p[0] - own_xy[0], p[1] - own_xy[1]))
            nxt[vid] = now + period
            out.append(addr)
        return out

    def send_now(self, vid: int) -> None:
        """Send to `vid` at the next tick whatever its schedule (e.g. it just came back)."""
        self._next.pop(vid, None)
