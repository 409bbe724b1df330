"""Pure-numpy point-mass swarm for closed-loop checks of the law (tests and bench/).

Each vehicle is a double integrator whose velocity follows the commanded velocity like an
autopilot's velocity loop: first-order lag `vel_lag` with the acceleration clipped to a_max.
Vehicles broadcast their state at `msg_rate_hz`; a message reaches everyone `delay` seconds
later (uniform delay), carrying its send time, so a receiver knows each state's age.
The metrics are cvpf.geometry's (docs/metrics.md); here only what the cvpf tests add to them.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from cvpf.formations import assign_slots, formation_offsets
from cvpf.geometry import SETTLE_HOLD_S, formation_diameter, settled_from, settling_threshold
from cvpf.geometry import min_separation as geometry_min_separation
from cvpf.law import swarm_step
from cvpf.params import CvpfParams

FloatArray = NDArray[np.float64]


class PointMassSwarm:
    """n point masses with velocity lag, a_max, and a delayed broadcast of their state."""

    def __init__(
        self,
        p0: NDArray[np.floating],
        *,
        a_max: float | FloatArray = 5.0,
        vel_lag: float = 0.5,
        delay: float = 0.0,
        msg_rate_hz: float = 10.0,
        substeps: int = 5,
        v0: NDArray[np.floating] | None = None,
    ) -> None:
        self.p = np.array(p0, dtype=float)
        n = len(self.p)
        self.v = np.zeros((n, 2)) if v0 is None else np.array(v0, dtype=float)
        self.a_max = np.broadcast_to(np.asarray(a_max, dtype=float), (n,)).copy()
        self.vel_lag = float(vel_lag)
        self.delay = float(delay)
        self.msg_period = 1.0 / float(msg_rate_hz)
        self.substeps = int(substeps)
        self.t = 0.0
        self._next_pub = 0.0
        self._sent: deque[tuple[float, FloatArray, FloatArray]] = deque()
        # Before the first message arrives everyone knows the start state (as after a takeoff).
        self._rx: tuple[float, FloatArray, FloatArray] = (0.0, self.p.copy(), self.v.copy())
        self._publish()

    @property
    def n(self) -> int:
        return len(self.p)

    def _publish(self) -> None:
        while self._next_pub <= self.t + 1e-12:
            self._sent.append((self.t, self.p.copy(), self.v.copy()))
            self._next_pub += self.msg_period
        while self._sent and self._sent[0][0] <= self.t - self.delay + 1e-12:
            self._rx = self._sent.popleft()

    def messages(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(msg_p, msg_v, age (n,)): the newest state of each vehicle everyone has received."""
        t_pub, mp, mv = self._rx
        age = np.full(self.n, self.t - t_pub)
        return mp, mv, age

    def advance(self, cmd: NDArray[np.floating], dt: float) -> None:
        """Fly `dt` seconds holding the commanded velocity `cmd` (n, 2)."""
        h = dt / self.substeps
        lag = max(self.vel_lag, h)
        for _ in range(self.substeps):
            ax = (cmd[:, 0] - self.v[:, 0]) / lag
            ay = (cmd[:, 1] - self.v[:, 1]) / lag
            na = np.sqrt(ax * ax + ay * ay)
            s = np.where(na > self.a_max, self.a_max / np.where(na > 0, na, 1.0), 1.0)
            self.v[:, 0] += ax * s * h
            self.v[:, 1] += ay * s * h
            self.p += self.v * h
        self.t += dt
        self._publish()


@dataclass(frozen=True)
class Phase:
    """One formation command of a scripted run: offsets (already slot-assigned) from t_start."""

    t_start: float
    offsets: FloatArray
    target: FloatArray | None


@dataclass(frozen=True)
class RunResult:
    t: FloatArray  # (T,)
    p: FloatArray  # (T, n, 2)
    v: FloatArray  # (T, n, 2)
    cmd: FloatArray  # (T, n, 2)
    offsets: FloatArray  # (T, n, 2) offsets in force at each tick
    phase_starts: tuple[float, ...]


def run(
    swarm: PointMassSwarm,
    params: CvpfParams,
    phases: Sequence[Phase],
    duration: float,
    dt: float = 0.05,
    *,
    v_limit: FloatArray | None = None,
    a_max: FloatArray | None = None,
) -> RunResult:
    """Close the loop: the law at 1/dt Hz on delayed messages, the point masses in between."""
    steps = round(duration / dt)
    n = swarm.n
    prev = np.zeros((n, 2))
    ts = np.empty(steps)
    ps = np.empty((steps, n, 2))
    vs = np.empty((steps, n, 2))
    cs = np.empty((steps, n, 2))
    os_ = np.empty((steps, n, 2))
    ordered = sorted(phases, key=lambda ph: ph.t_start)
    for k in range(steps):
        phase = [ph for ph in ordered if ph.t_start <= swarm.t + 1e-9][-1]
        mp, mv, age = swarm.messages()
        cmd = swarm_step(
            swarm.p,
            swarm.v,
            phase.offsets,
            phase.target,
            prev,
            dt,
            params,
            age,
            nbr_p=mp,
            nbr_v=mv,
            v_limit=v_limit,
            a_max=a_max,
        )
        ts[k], ps[k], vs[k], cs[k], os_[k] = swarm.t, swarm.p, swarm.v, cmd, phase.offsets
        swarm.advance(cmd, dt)
        prev = cmd
    return RunResult(ts, ps, vs, cs, os_, tuple(ph.t_start for ph in ordered))


def random_start(n: int, seed: int, min_gap: float = 4.0) -> FloatArray:
    """n random positions in a square that grows with sqrt(n), at least min_gap apart."""
    rng = np.random.default_rng(seed)
    half = 6.0 * np.sqrt(n) + 10.0
    pts: list[FloatArray] = []
    while len(pts) < n:
        c = rng.uniform(-half, half, 2)
        if all(float(np.hypot(*(c - q))) >= min_gap for q in pts):
            pts.append(c)
    return np.array(pts)


def fly_shapes(
    swarm: PointMassSwarm,
    shapes: Sequence[str],
    each: float,
    params: CvpfParams,
    spacing: float = 8.0,
    target: FloatArray | None = None,
) -> list[RunResult]:
    """Command each shape in turn for `each` s, slots assigned from where the vehicles are;
    the target is the given point or, if None, the centroid at the time of the command."""
    out = []
    for shape in shapes:
        off = formation_offsets(shape, swarm.n, spacing)
        slot = assign_slots(swarm.p, off)
        goal = swarm.p.mean(axis=0) if target is None else target
        out.append(run(swarm, params, [Phase(swarm.t, off[slot], goal)], each))
    return out


# ----------------------------------------------------------------------------- metrics
def min_separation(p: FloatArray) -> float:
    """Smallest pairwise distance over all ticks and pairs."""
    return float(np.min(geometry_min_separation(p)[0]))


def settling_time(
    t: FloatArray, e: FloatArray, t_cmd: float, threshold: float, hold: float = SETTLE_HOLD_S
) -> float:
    """First time after t_cmd from which e stays below threshold for `hold` s (nan if never)."""
    sel = t >= t_cmd
    k = settled_from(t[sel], e[sel] < threshold, hold)
    return float("nan") if k is None else float(t[sel][k] - t_cmd)


def threshold_for(offsets: FloatArray) -> float:
    """docs/metrics.md settling band of a formation with these offsets (N, 2)."""
    return settling_threshold(float(formation_diameter(offsets)))
