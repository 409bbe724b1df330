"""The control tick's state and its pure step: snapshot -> own state; own state + neighbours +
motion -> the velocity setpoint of one tick.

The daemon's `control` task reads the autopilot snapshot and the neighbour table, calls
`ControlState.own_now` and `formation_tick` and sends the setpoint; everything that decides
what the tick commands is here, without a clock or I/O, and is tested alone
(tests/agent/test_tick.py). The law itself is agent/controller.py's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from agent.commands import Motion
from agent.controller import capped, centroid, control_step
from agent.frames import SwarmFrame, ned_to_enu
from agent.neighbours import NeighbourSet
from agent.outbound import LastStep, Own, Timing
from agent.snapshot import Snapshot
from agent.states import FlightState
from agent.velocity_bias import VelocityBiasObserver
from cvpf import CvpfParams

#: The smallest tick length the law is given (a tick right after the one before must not
#: divide the rate limit by ~0).
MIN_DT_S = 1e-3


def own_from(
    snap: Snapshot, now_m: float, wall: float, frame: SwarmFrame, position_timeout_s: float
) -> Own | None:
    """The own state in the swarm frame, None when the position is missing or older than
    `position_timeout_s` (`now_m`: time.monotonic(), `wall`: time.time(), both now)."""
    if not math.isfinite(snap.position_t) or now_m - snap.position_t > position_timeout_s:
        return None
    if not (math.isfinite(snap.lat) and math.isfinite(snap.lon) and math.isfinite(snap.alt_amsl)):
        return None
    x, y, z = frame.geodetic_to_enu(snap.lat, snap.lon, snap.alt_amsl)
    vx, vy, vz = ned_to_enu(*snap.vel_ned)
    return Own(x, y, z, vx, vy, vz, wall - (now_m - snap.position_t))


@dataclass
class ControlState:
    """What the control loop flies and what it last did: `motion` and `params` are set by
    commands, the rest by the ticks (and reset when the formation is entered)."""

    motion: Motion
    params: CvpfParams
    vbias: VelocityBiasObserver
    params_version: int = 0
    prev_cmd: np.ndarray = field(default_factory=lambda: np.zeros(2))
    yaw_deg: float = 0.0
    own: Own | None = None
    last: LastStep = field(default_factory=LastStep)
    last_nbrs: NeighbourSet | None = None
    timing: Timing = field(default_factory=Timing)
    vbias_t: float = math.nan  # position_t of the newest sample the bias observer saw
    tick_errors: int = 0

    def own_now(
        self, snap: Snapshot, now_m: float, wall: float, frame: SwarmFrame, timeout_s: float
    ) -> Own | None:
        """The own state with the velocity bias added (agent/velocity_bias.py); each new
        position sample updates the observer once."""
        own = own_from(snap, now_m, wall, frame, timeout_s)
        if own is not None and snap.position_t != self.vbias_t:
            self.vbias_t = snap.position_t
            self.vbias.update(snap.position_t, own.x, own.y, own.vx, own.vy)
        if own is not None and self.vbias.enabled:
            bx, by = self.vbias.bias
            own = Own(own.x, own.y, own.z, own.vx + bx, own.vy + by, own.vz, own.wall_t, (bx, by))
        return own

    def entered_formation(self, yaw_deg: float) -> None:
        """Formation flight starts: hold the current heading, ramp up from standstill."""
        self.yaw_deg = yaw_deg if math.isfinite(yaw_deg) else 0.0
        self.prev_cmd = np.zeros(2)


@dataclass(frozen=True)
class FormationTick:
    """One tick's answer. `setpoint` (ENU m/s) is what to send, None outside formation flight;
    `motion` is the motion from now on (its target taken from the centroid when none was
    given), `note` an info event to log ("" none)."""

    step: LastStep
    prev_cmd: np.ndarray
    motion: Motion
    setpoint: tuple[float, float, float] | None = None
    note: str = ""


def formation_tick(
    vid: int,
    state: FlightState,
    motion: Motion,
    own: Own | None,
    nbrs: NeighbourSet | None,
    prev_cmd: np.ndarray,
    dt: float,
    params: CvpfParams,
) -> FormationTick:
    """The setpoint of one tick: CVPF towards the formation slot while in formation flight
    (standstill without an own position), minus the velocity bias the autopilot misses.

    Raises FormationPlanError when the plan has no slot for `vid` (a failed tick)."""
    plan = motion.plan
    if state != FlightState.FORMATION or plan is None:
        return FormationTick(LastStep(), prev_cmd, motion)
    note = ""
    if motion.target is None and own is not None and nbrs is not None:
        motion = replace(motion, target=centroid(np.array([own.x, own.y]), nbrs))  # no position
        x, y = motion.target or (math.nan, math.nan)  # at the formation's entry
        note = f"target from the centroid ({x:.2f}, {y:.2f})"
    target = motion.target
    if own is not None and nbrs is not None and target is not None:
        out = control_step(
            vid,
            np.array([own.x, own.y]),
            np.array([own.vx, own.vy]),
            own.z,
            motion.z_target,
            plan,
            nbrs,
            target,
            prev_cmd,
            max(dt, MIN_DT_S),
            capped(params, motion.speed_cap),
        )
        step = LastStep(out.cmd, out.slot, out.offset, out.members)
        prev_cmd = np.array(out.cmd[:2])
    else:
        step = LastStep(cmd=(0.0, 0.0, 0.0))  # no own position: stop
        prev_cmd = np.zeros(2)
    cmd = step.cmd
    if own is not None:  # the autopilot holds its velocity estimate: ask for what it misses
        cmd = (cmd[0] - own.bias[0], cmd[1] - own.bias[1], cmd[2])
        step = LastStep(cmd, step.slot, step.offset, step.members)
    return FormationTick(step, prev_cmd, motion, cmd, note)
