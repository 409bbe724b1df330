"""What the agent tells the world: its VehicleState and its flight-log row.

Pure builders from the daemon's current values (no I/O): the daemon's `state-tx` task sends
what `vehicle_state` builds to the GCS and the peers agent/fanout.py picks, and the control
tick writes the row `log_row` builds.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

from agent.commands import Motion
from agent.controller import FormationPlan
from agent.neighbours import NeighbourSet
from agent.snapshot import Snapshot
from agent.states import FlightState
from swarmlink import LinkStats, VehicleState

#: Extra log columns beyond flightlog's standard ones. vbias_x/y: the velocity-bias observer's
#: estimate (agent/velocity_bias.py); vx/vy are the autopilot's reported velocity, the law and
#: the neighbours use vx + vbias_x, and cmd_vx is the setpoint sent (the law's command - vbias).
EXTRA_COLUMNS = (
    "failsafe",
    "offset_x",
    "offset_y",
    "members",
    "cvpf_version",
    "vbias_x",
    "vbias_y",
)
#: Health marker in VehicleState.health when the agent has no own position: peers skip it.
NO_POSITION = "no_position"
#: How often the reported timing percentiles are recomputed.
STATS_PERIOD_S = 1.0
Addr = tuple[str, int]


@dataclass
class Own:
    """The vehicle's own state in the swarm frame, from the newest telemetry.

    vx, vy are the velocity the position moves at: the autopilot's report plus `bias`, the
    velocity-bias observer's estimate of what that report misses (zero when it is off)."""

    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    wall_t: float  # wall-clock time of the position sample
    bias: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class LastStep:
    """What the newest control tick commanded (NaN / empty outside formation flight)."""

    cmd: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    slot: tuple[float, float] = (math.nan, math.nan)
    offset: tuple[float, float] = (math.nan, math.nan)
    members: tuple[int, ...] = ()


def _p50_p99(values: deque[float]) -> tuple[float, float]:
    """Linear-interpolated percentiles (numpy's default) of a few hundred values; sorting a
    list is ~10x cheaper than np.percentile at this size, which an agent host pays 100 times."""
    n = len(values)
    if not n:
        return 0.0, 0.0
    v = sorted(values)

    def at(q: float) -> float:
        pos = q * (n - 1)
        i = int(pos)
        j = min(i + 1, n - 1)
        return float(v[i] + (v[j] - v[i]) * (pos - i))

    return at(0.50), at(0.99)


class Timing:
    """Loop periods and neighbour ages of the last ticks, as the p50/p99 the state reports.

    Percentiles are not free: they are recomputed at most every STATS_PERIOD_S."""

    def __init__(self) -> None:
        self.periods: deque[float] = deque(maxlen=400)
        self.nbr_ages: deque[float] = deque(maxlen=400)
        self.missed = 0
        self._t = -math.inf
        self._stats: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def percentiles(self, now: float) -> tuple[float, float, float, float]:
        """(nbr_age p50, p99, loop period p50, p99), all in s, as of `now` (monotonic)."""
        if now - self._t >= STATS_PERIOD_S:
            self._t = now
            self._stats = (*_p50_p99(self.nbr_ages), *_p50_p99(self.periods))
        return self._stats


def flying_plan(state: FlightState, motion: Motion) -> FormationPlan | None:
    """The formation plan while in formation flight, else None (it is not reported then)."""
    return motion.plan if state == FlightState.FORMATION else None


def log_row(
    t: float,
    snap: Snapshot,
    own: Own | None,
    nbrs: NeighbourSet | None,
    dt: float,
    state: FlightState,
    motion: Motion,
    last: LastStep,
    missed: int,
    failsafe: str,
    params_version: int,
) -> dict[str, Any]:
    """One flight-log row (flightlog's standard columns plus EXTRA_COLUMNS)."""
    nan = math.nan
    plan = flying_plan(state, motion)
    target = motion.target
    bias = own.bias if own else (nan, nan)
    return {
        "t": t,
        "mode": snap.flight_mode,
        "armed": snap.armed,
        "x": own.x if own else nan,
        "y": own.y if own else nan,
        "z": own.z if own else nan,
        "vx": own.vx - bias[0] if own else nan,
        "vy": own.vy - bias[1] if own else nan,
        "vz": own.vz if own else nan,
        "cmd_vx": last.cmd[0],
        "cmd_vy": last.cmd[1],
        "cmd_vz": last.cmd[2],
        "slot_x": last.slot[0],
        "slot_y": last.slot[1],
        "formation": plan.shape if plan else "",
        "neighbours": nbrs.ids if nbrs is not None else (),
        "state": state.value,
        "in_air": snap.in_air,
        "battery": snap.battery,
        "target_x": target[0] if target and plan else nan,
        "target_y": target[1] if target and plan else nan,
        "loop_period": dt,
        "missed_deadlines": missed,
        "nbr_age_max": nbrs.max_age if nbrs is not None else nan,
        "spacing": plan.spacing if plan else nan,
        "failsafe": failsafe,
        "offset_x": last.offset[0],
        "offset_y": last.offset[1],
        "members": last.members,
        "cvpf_version": params_version,
        "vbias_x": bias[0],
        "vbias_y": bias[1],
    }


def vehicle_state(
    vid: int,
    wall: float,
    snap: Snapshot,
    own: Own | None,
    state: FlightState,
    motion: Motion,
    nbrs: NeighbourSet | None,
    stats: LinkStats | None,
    timing: tuple[float, float, float, float],
    seq: int,
    params_version: int,
    last_cmd_id: int,
    failsafe: str,
    missed: int,
) -> VehicleState:
    """The VehicleState the agent reports (`wall`: time.time() now, `timing` from Timing)."""
    health = list(snap.health_failing)
    if own is None:
        health.append(NO_POSITION)
    plan = flying_plan(state, motion)
    age50, age99, per50, per99 = timing
    offset = plan.offset_of(vid) if plan else None
    return VehicleState(
        vehicle_id=vid,
        timestamp=own.wall_t if own else wall,
        position=(own.x, own.y, own.z) if own else (0.0, 0.0, 0.0),
        velocity=(own.vx, own.vy, own.vz) if own else (0.0, 0.0, 0.0),
        seq=seq,
        mode=snap.flight_mode,
        armed=snap.armed,
        in_air=snap.in_air,
        battery=snap.battery,
        health_ok=snap.health_ok and own is not None,
        health=tuple(health),
        agent_state=state.value,
        formation=plan.shape if plan else "",
        slot=plan.slots.get(vid, -1) if plan else -1,
        offset=(float(offset[0]), float(offset[1])) if offset is not None else (0.0, 0.0),
        formation_version=plan.version if plan else 0,
        spacing=plan.spacing if plan else 0.0,
        target=motion.target if plan and motion.target else None,
        params_version=params_version,
        last_cmd_id=last_cmd_id,
        failsafe=failsafe,
        neighbours=nbrs.ids if nbrs is not None else (),
        link_sent=stats.sent if stats else 0,
        link_received=stats.received if stats else 0,
        link_loss_pct=stats.loss_pct if stats else 0.0,
        nbr_age_p50=age50,
        nbr_age_p99=age99,
        loop_p50_ms=per50 * 1000.0,
        loop_p99_ms=per99 * 1000.0,
        missed_deadlines=missed,
    )
