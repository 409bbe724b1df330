"""The GCS's picture of the swarm, built only from what the vehicles report.

Pure and clock-injected: the link client feeds it VehicleState and Ack messages, the widgets and
the mission runner read snapshots from it. Nothing here touches the network or the screen, so the
numbers the operator sees (formation error, minimum separation, staleness) are tested directly.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

from cvpf import formation_error, formation_residuals, min_separation
from gcs.geometry import centroid
from swarmlink import Ack, AckStatus, VehicleState

#: A vehicle whose last state is older than this is shown STALE (10 Hz states: 10 missed).
STALE_AFTER_S = 1.0
#: ...and LOST after this long (skybrush: a UAV is "gone" after 5 s).
LOST_AFTER_S = 5.0
#: Trail length on the map (samples, one per TRAIL_PERIOD_S).
TRAIL_LEN = 40
TRAIL_PERIOD_S = 0.5
#: Window over which link loss is estimated from the state sequence numbers.
LOSS_WINDOW = 50

#: Agent states in which a vehicle is in the air and under control.
AIRBORNE_STATES = frozenset(
    {"taking_off", "hovering", "formation", "hold", "returning", "landing", "emergency_land"}
)
#: Agent states that count as "landing or landed" for the land-all status panel.
LANDING_STATES = frozenset({"landing", "emergency_land", "landed", "idle"})
#: Autopilot modes (MAVSDK FlightMode names) that mean the autopilot is landing.
LAND_MODES = frozenset({"LAND"})
#: An ack's status in the table's compact `last ack` form.
ACK_SHORT = {AckStatus.ACCEPTED: "ok", AckStatus.DONE: "done", AckStatus.REJECTED: "REJ"}

Clock = Callable[[], float]


def is_down(s: VehicleState | None) -> bool:
    """A vehicle that reports it is on the ground and disarmed."""
    return s is not None and not s.in_air and not s.armed


@dataclass(frozen=True)
class VehicleView:
    """One vehicle as the table shows it: its last state plus what the GCS knows around it."""

    vehicle_id: int
    state: VehicleState | None
    age_s: float  # since the last state arrived (inf if never)
    stale: bool
    lost: bool
    loss_pct: float  # GCS-side loss of this vehicle's states, from seq gaps
    last_ack: str  # e.g. "takeoff accepted" / "goto rejected: not in formation"
    error_m: float  # this vehicle's formation error contribution (nan if not in formation)
    land_ack: AckStatus | None  # answer to the current LAND_ALL, if one is running
    trail: tuple[tuple[float, float], ...]
    last_ack_short: str = ""  # the same answer in a compact form for a narrow table column

    @property
    def reporting(self) -> bool:
        return self.state is not None and not self.lost

    @property
    def landing(self) -> bool:
        """In Land (autopilot mode) or already on the ground: what LAND-ALL waits for."""
        s = self.state
        if s is None:
            return False
        return s.mode in LAND_MODES or s.agent_state in LANDING_STATES or not s.in_air

    @property
    def down(self) -> bool:
        """On the ground and disarmed: what ends a LAND-ALL for this vehicle."""
        return is_down(self.state)


@dataclass(frozen=True)
class LandAllStatus:
    """Where a LAND-ALL stands: `sending` (some vehicle not yet landing), `landing` (every
    vehicle in Land mode or down), `landed` (every vehicle on the ground and disarmed)."""

    phase: str
    elapsed_s: float  # since the key press; frozen when the phase became `landed`
    views: tuple[VehicleView, ...]


@dataclass(frozen=True)
class SwarmSummary:
    """The one-line figures of the summary widget."""

    formation: str  # shape name reported by most vehicles ("" if none)
    spacing: float
    formation_error: float  # m, nan if fewer than 2 vehicles in formation
    min_separation: float  # m, inf if fewer than 2 reporting vehicles
    min_pair: tuple[int, int] | None  # vehicle ids of the closest pair
    centroid: tuple[float, float] | None
    target: tuple[float, float] | None
    params_versions: Mapping[int, int]  # vehicle id -> CVPF parameter version running
    reporting: int
    total: int
    failsafes: Mapping[int, str]


@dataclass
class _Track:
    state: VehicleState | None = None
    rx_time: float = -math.inf
    last_ack: str = ""
    last_ack_short: str = ""
    seqs: deque[int] = field(default_factory=lambda: deque(maxlen=LOSS_WINDOW))
    trail: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=TRAIL_LEN))
    trail_time: float = -math.inf


class SwarmModel:
    """Latest state of every vehicle in the roster, plus derived swarm figures."""

    def __init__(
        self,
        vehicle_ids: Iterable[int],
        *,
        clock: Clock = time.monotonic,
        stale_after_s: float = STALE_AFTER_S,
        lost_after_s: float = LOST_AFTER_S,
    ) -> None:
        self.vehicle_ids: tuple[int, ...] = tuple(sorted(vehicle_ids))
        if not self.vehicle_ids:
            raise ValueError("a swarm model needs at least one vehicle id")
        self.clock = clock
        self.stale_after_s = stale_after_s
        self.lost_after_s = lost_after_s
        self._tracks: dict[int, _Track] = {vid: _Track() for vid in self.vehicle_ids}
        self.unknown_senders: set[int] = set()
        self.land_all: dict[int, AckStatus | None] | None = None  # None: no land-all running
        self.land_all_started: float | None = None
        self.land_all_done_at: float | None = None  # first time every vehicle was down
        self.goto_target: tuple[float, float] | None = None
        self.formation_cmd: tuple[str, float, float] | None = None  # shape, spacing, heading

    # --- inputs -----------------------------------------------------------------------------
    def update(self, state: VehicleState, now: float | None = None) -> bool:
        """Take one VehicleState; returns False (and remembers the id) for a non-roster sender."""
        track = self._tracks.get(state.vehicle_id)
        if track is None:
            self.unknown_senders.add(state.vehicle_id)
            return False
        t = self.clock() if now is None else now
        if track.state is not None and state.seq and state.seq <= track.state.seq:
            return True  # late duplicate / reordered datagram: keep the newer state
        track.state = state
        track.rx_time = t
        if state.seq:
            track.seqs.append(state.seq)
        if t - track.trail_time >= TRAIL_PERIOD_S:
            track.trail.append((state.position[0], state.position[1]))
            track.trail_time = t
        if self.land_all is not None and self.land_all_done_at is None and self._all_down():
            self.land_all_done_at = t
        return True

    def _all_down(self) -> bool:
        return all(is_down(tr.state) for tr in self._tracks.values())

    def record_ack(self, ack: Ack, kind: str, short: str | None = None) -> None:
        """Remember the last answer of a vehicle (shown in the table's `ack` column); `short`
        is the command's compact label for a narrow column."""
        track = self._tracks.get(ack.vehicle_id)
        if track is None:
            return
        text = f"{kind} {ack.status.value}"
        compact = f"{short or kind} {ACK_SHORT[ack.status]}"
        if ack.reason:
            text += f": {ack.reason}"
            compact += f": {ack.reason}"
        track.last_ack = text
        track.last_ack_short = compact

    def start_land_all(self, now: float | None = None) -> None:
        """A LAND-ALL starts now (the key press): every vehicle pending, the timer running."""
        self.land_all = dict.fromkeys(self.vehicle_ids)
        self.land_all_started = self.clock() if now is None else now
        self.land_all_done_at = self.land_all_started if self._all_down() else None

    def dismiss_land_all(self) -> None:
        """The operator has seen the outcome: forget the LAND-ALL (its panel goes away)."""
        self.land_all = None
        self.land_all_started = None
        self.land_all_done_at = None

    def land_all_status(self, now: float | None = None) -> LandAllStatus | None:
        """The LAND-ALL panel's content, or None when no LAND-ALL is shown."""
        if self.land_all is None or self.land_all_started is None:
            return None
        t = self.clock() if now is None else now
        views = tuple(self.views(t))
        if self.land_all_done_at is not None:
            return LandAllStatus("landed", self.land_all_done_at - self.land_all_started, views)
        phase = "landing" if all(v.landing for v in views) else "sending"
        return LandAllStatus(phase, t - self.land_all_started, views)

    def land_all_ack(self, vehicle_id: int, status: AckStatus) -> None:
        if self.land_all is not None and vehicle_id in self.land_all:
            self.land_all[vehicle_id] = status

    # --- reads ------------------------------------------------------------------------------
    def state(self, vehicle_id: int) -> VehicleState | None:
        return self._tracks[vehicle_id].state

    def age(self, vehicle_id: int, now: float | None = None) -> float:
        t = self.clock() if now is None else now
        return t - self._tracks[vehicle_id].rx_time

    def loss_pct(self, vehicle_id: int) -> float:
        seqs = self._tracks[vehicle_id].seqs
        if len(seqs) < 2:
            return 0.0
        expected = seqs[-1] - seqs[0] + 1
        return max(0.0, 100.0 * (1.0 - len(seqs) / expected))

    def views(self, now: float | None = None) -> list[VehicleView]:
        t = self.clock() if now is None else now
        errors = self.formation_errors(now=t)[1]
        out = []
        for vid in self.vehicle_ids:
            tr = self._tracks[vid]
            age = t - tr.rx_time
            out.append(
                VehicleView(
                    vehicle_id=vid,
                    state=tr.state,
                    age_s=age,
                    stale=age > self.stale_after_s,
                    lost=age > self.lost_after_s,
                    loss_pct=self.loss_pct(vid),
                    last_ack=tr.last_ack,
                    error_m=errors.get(vid, math.nan),
                    land_ack=None if self.land_all is None else self.land_all.get(vid),
                    trail=tuple(tr.trail),
                    last_ack_short=tr.last_ack_short,
                )
            )
        return out

    def fresh_states(self, now: float | None = None) -> list[VehicleState]:
        """States of vehicles not LOST (a STALE vehicle still counts: its position is recent)."""
        t = self.clock() if now is None else now
        return [
            tr.state
            for tr in self._tracks.values()
            if tr.state is not None and t - tr.rx_time <= self.lost_after_s
        ]

    def formation_errors(self, now: float | None = None) -> tuple[float, dict[int, float]]:
        """e_F over the vehicles in formation that report a slot, and each one's contribution."""
        states = [s for s in self.fresh_states(now) if s.agent_state == "formation" and s.slot >= 0]
        if len(states) < 2:
            return math.nan, {}
        p = np.array([s.position[:2] for s in states])
        o = np.array([s.offset for s in states])
        total = float(formation_error(p, o))
        per = np.linalg.norm(formation_residuals(p, o)[0], axis=-1)
        return total, {s.vehicle_id: float(e) for s, e in zip(states, per, strict=True)}

    def positions(self, now: float | None = None) -> dict[int, tuple[float, float, float]]:
        return {s.vehicle_id: s.position for s in self.fresh_states(now)}

    def centroid(self, now: float | None = None) -> tuple[float, float] | None:
        pos = list(self.positions(now).values())
        return centroid(np.array(pos)) if pos else None

    def summary(self, now: float | None = None) -> SwarmSummary:
        t = self.clock() if now is None else now
        states = self.fresh_states(t)
        shapes = [s.formation for s in states if s.formation]
        shape = max(set(shapes), key=shapes.count) if shapes else ""
        spacings = [s.spacing for s in states if s.formation == shape and s.spacing > 0]
        err, _ = self.formation_errors(t)
        airborne = [s for s in states if s.in_air]
        d, i, j = min_separation(np.array([s.position for s in airborne]).reshape(-1, 3))
        ids = (airborne[int(i)].vehicle_id, airborne[int(j)].vehicle_id) if i >= 0 else None
        targets = [s.target for s in states if s.target is not None and s.formation]
        return SwarmSummary(
            formation=shape,
            spacing=float(np.median(spacings)) if spacings else 0.0,
            formation_error=err,
            min_separation=float(d),
            min_pair=ids,
            centroid=centroid(np.array([s.position for s in states])) if states else None,
            target=targets[0] if targets else self.goto_target,
            params_versions={s.vehicle_id: s.params_version for s in states},
            reporting=len(states),
            total=len(self.vehicle_ids),
            failsafes={s.vehicle_id: s.failsafe for s in states if s.failsafe},
        )

    def all_landing(self, now: float | None = None) -> bool:
        """Every roster vehicle reports Land mode or the ground (the land-all panel's goal)."""
        return all(v.landing for v in self.views(now))
