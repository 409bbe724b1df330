"""What scoring a flight yields: per-phase and per-run metrics, the series behind the plots,
and the demo issue's targets (`RunMetrics.failures`). report.metrics computes them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from cvpf import R_COLL_M
from flightlog import Flight

STEADY_TARGET_M = 0.3  # issue 7: without impairment
STEADY_TARGET_IMPAIRED_M = 1.0  # issue 7: with --delay 200-600ms --loss 10%
NO_SLOTS = (
    "no formation slots in these logs (PX4 ULogs hold none), so formation error, "
    "settling, edge RMS, velocity consensus and goto target error cannot be scored; "
    "score the agents' vehicle-<id>.csv logs for those"
)


@dataclass(frozen=True)
class PhaseMetrics:
    """One formation phase: from a formation command to the next (or the end of formation)."""

    index: int
    start_s: float
    end_s: float
    formation: str
    spacing_m: float | None
    vehicles: tuple[int, ...]
    diameter_m: float | None
    threshold_m: float | None
    settling_time_s: float | None  # None: never settled in this phase
    steady_error_m: float | None
    steady_error_rot_m: float | None
    velocity_consensus_mps: float | None
    edge_rms_m: float | None
    osc_freq_hz: float | None
    osc_amp_m: float | None
    max_error_m: float | None


@dataclass(frozen=True)
class CollisionEvent:
    t_s: float
    vehicles: tuple[int, int]
    min_distance_m: float
    duration_s: float


@dataclass(frozen=True)
class GotoResult:
    start_s: float
    end_s: float
    target: tuple[float, float]
    start_distance_m: float
    error_m: float


@dataclass(frozen=True)
class RunMetrics:
    """Headline numbers of one flight plus the per-phase, per-vehicle detail behind them."""

    vehicles: tuple[int, ...]
    duration_s: float
    resample_hz: float
    steady_formation_error_m: float | None
    steady_formation_error_rot_m: float | None
    settling_times_s: tuple[float | None, ...]
    max_settling_time_s: float | None
    min_separation_m: float | None
    min_separation_p1_m: float | None
    min_separation_t_s: float | None
    min_separation_pair: tuple[int, int] | None
    collisions: int
    collision_events: tuple[CollisionEvent, ...]
    velocity_consensus_error_mps: float | None
    oscillation_edge_rms_m: float | None
    oscillation_freq_hz: float | None
    oscillation_amp_m: float | None
    target_error_m: float | None
    gotos: tuple[GotoResult, ...]
    all_landed_disarmed: bool
    landed_disarmed: dict[int, bool]
    phases: tuple[PhaseMetrics, ...]
    control: dict[int, dict[str, float | None]]
    link: dict[int, dict[str, float | None]]
    conditions: dict[str, Any] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    formation_logged: bool = True  # False: the logs hold no formation slots (a PX4 ULog)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: NaN as null, vehicle-keyed maps with string keys."""
        return _jsonable(asdict(self))

    def impaired(self) -> bool:
        """True if the conditions state a link delay or loss (the issue's looser target)."""

        def stated(v: Any) -> bool:
            return v not in (None, "", "none", "unknown", 0, 0.0, False)

        c = self.conditions
        return stated(c.get("link_delay")) or stated(c.get("link_loss"))

    def failures(
        self, max_steady_error_m: float | None = None, min_separation_m: float = R_COLL_M
    ) -> list[str]:
        """Why the flight misses the targets of the demo issue (empty: it meets them).

        Steady formation error <= 0.3 m (1.0 m with link impairment stated), minimum separation
        >= 3 m, no collision, every vehicle landed and disarmed.
        """
        limit = (
            max_steady_error_m
            if max_steady_error_m is not None
            else (STEADY_TARGET_IMPAIRED_M if self.impaired() else STEADY_TARGET_M)
        )
        out: list[str] = []
        e = self.steady_formation_error_m
        if not self.formation_logged:
            out.append(NO_SLOTS)
        elif e is None:
            out.append("formation never settled (no steady formation error)")
        elif e > limit:
            out.append(f"steady formation error {e:.3f} m > {limit:g} m")
        if self.min_separation_m is None:
            out.append("no minimum separation (fewer than two vehicles)")
        elif self.min_separation_m < min_separation_m:
            out.append(f"minimum separation {self.min_separation_m:.2f} m < {min_separation_m:g} m")
        if self.collisions:
            out.append(f"{self.collisions} collision event(s)")
        if not self.all_landed_disarmed:
            bad = [v for v, ok in self.landed_disarmed.items() if not ok]
            out.append(f"not landed and disarmed: vehicles {bad}")
        return out

    def passed(self, max_steady_error_m: float | None = None) -> bool:
        return not self.failures(max_steady_error_m)

    def _verdict(self, fails: list[str]) -> str:
        if not fails:
            return "met"
        return ("MISSED: " if self.formation_logged else "not judged: ") + "; ".join(fails)

    def summary(self) -> str:
        """A few lines for a terminal."""

        def f(v: float | None, unit: str, d: int = 3) -> str:
            return "n/a" if v is None else f"{v:.{d}f} {unit}"

        settles = (
            ", ".join("not settled" if s is None else f"{s:.1f}" for s in self.settling_times_s)
            or "n/a"
        )
        fails = self.failures()
        return "\n".join(
            [
                f"  vehicles                {len(self.vehicles)}, {self.duration_s:.1f} s logged",
                f"  steady formation error  {f(self.steady_formation_error_m, 'm')}",
                f"  settling times (s)      {settles}",
                f"  minimum separation      {f(self.min_separation_m, 'm', 2)}, "
                f"collisions {self.collisions}",
                f"  target error            {f(self.target_error_m, 'm')}",
                f"  landed and disarmed     {'yes' if self.all_landed_disarmed else 'no'}",
                f"  targets                 {self._verdict(fails)}",
            ]
        )


def _jsonable(o: Any) -> Any:
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, (float, np.floating)):
        f = float(o)
        return None if not math.isfinite(f) else round(f, 6)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o


@dataclass(frozen=True)
class Series:
    """The time series behind the metrics, kept for the plots."""

    t: np.ndarray
    ids: tuple[int, ...]
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    in_formation: np.ndarray
    airborne: np.ndarray
    e_f: np.ndarray
    e_f_rot: np.ndarray
    e_v: np.ndarray
    min_sep: np.ndarray
    boundaries: tuple[float, ...]


@dataclass(frozen=True)
class Analysis:
    metrics: RunMetrics
    series: Series
    flight: Flight
    # Of a --px4 run: the same flight scored from PX4's own ULogs ("ulog_with_slots": with the
    # agents' slots; "ulog_only": the ULogs alone), and why either is missing.
    px4: dict[str, RunMetrics] = field(default_factory=dict)
    px4_notes: tuple[str, ...] = ()
