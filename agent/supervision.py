"""Supervision and failsafe escalation as pure functions: (snapshot, time, config) -> actions.

The daemon's telemetry task, GCS-loss watchdog task and loop-stall watchdog thread each feed
what they saw here and carry out the actions that come back, in order. Nothing here touches
the autopilot, the link or the clock, so every failsafe rule is tested without processes
(tests/agent/test_supervision.py), like the state machine in agent/states.py.

What escalates to what is the state machine's business (`FlightStateMachine.failsafe` never
weakens a running action: hold < return < land < emergency land < killed); this module decides
*when* each failsafe fires and with which configured action:
- autopilot link silent > autopilot_timeout_s while airborne: hold (and, when it comes back,
  the running hold / land / return is re-asserted);
- offboard not confirmed within OFFBOARD_CONFIRM_S, or dropped, while in formation: hold;
- own position older than position_timeout_s while airborne: position_loss_action;
- battery below battery_low while airborne: battery_action (once per sortie);
- GCS silent for T1: hold, for T2: land (airborne only; recovery clears the failsafe);
- control loop stalled (or a tick failed) while in formation: hold;
- the autopilot switching itself to Land or Return (PX4's own failsafe: a sensor, battery or
  estimator failure it saw) while we fly anything else: follow it, so the agent neither
  waits forever for a takeoff PX4 abandoned nor commands Hold over PX4's landing.
`RefusedNotes` says which nodes the link refused datagrams from (no failsafe: a note).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace

from agent.snapshot import Snapshot
from agent.states import AIRBORNE_STATES, Action, FlightState, FlightStateMachine, Observation
from agent.watchdog import GcsLossLevel
from swarmconfig import AgentConfig
from swarmlink import DropReason, LinkStats

#: LAND_ALL: re-send Land this often while the autopilot is not in Land and still flying.
LAND_REASSERT_S = 1.0
#: After offboard start (acked), the autopilot must report OFFBOARD within this long: the mode
#: comes only with the 1 Hz heartbeat, which can lag by seconds on a loaded machine.
OFFBOARD_CONFIRM_S = 5.0
#: At start, wait this long at most for the autopilot's mode and landed state before judging
#: whether we were started over a flying vehicle.
ADOPT_WAIT_S = 5.0


@dataclass(frozen=True)
class Failsafe:
    """Apply failsafe `reason` with configured action hold / return / land; `send` False: the
    autopilot is flying that action already, so only the agent's state follows (commanding
    it again would count as an operator taking over PX4's own failsafe and cancel it)."""

    reason: str
    action: str
    send: bool = True


@dataclass(frozen=True)
class Observe:
    """Feed this observation to the state machine (`adopt` first when `adopt` is set)."""

    obs: Observation
    adopt: bool = False


@dataclass(frozen=True)
class Reassert:
    """Start this autopilot action again (the autopilot link came back)."""

    action: Action


@dataclass(frozen=True)
class LandNow:
    """LAND_ALL: send Land now (the autopilot is not in Land and still flying)."""


@dataclass(frozen=True)
class Note:
    """An info event for the log."""

    detail: str


@dataclass(frozen=True)
class ClearFailsafe:
    """The condition behind the reported failsafe is over: report none."""


SupervisionAction = Failsafe | Observe | Reassert | LandNow | Note | ClearFailsafe


@dataclass(frozen=True)
class Memory:
    """What supervision remembers between two looks: latched losses and timers (monotonic s)."""

    started_t: float
    adopted: bool = False
    autopilot_lost: bool = False
    position_lost: bool = False
    battery_low: bool = False
    seen_takeoff_mode: bool = False
    offboard_t0: float | None = None  # offboard start acked at, None when not waiting/watching
    offboard_seen: bool = False
    last_land_t: float = -math.inf
    last_mode: str = ""  # the autopilot's last known flight mode ("" before the first)

    def new_sortie(self) -> Memory:
        """A takeoff: a still-low battery triggers its failsafe again; TAKEOFF mode not seen."""
        return replace(self, battery_low=False, seen_takeoff_mode=False)

    def offboard_started(self, now: float) -> Memory:
        return replace(self, offboard_t0=now, offboard_seen=False)

    def land_sent(self, now: float) -> Memory:
        return replace(self, last_land_t=now)


@dataclass(frozen=True)
class Supervision:
    """The answer of one look: the memory to keep and the actions to carry out in order."""

    memory: Memory
    actions: tuple[SupervisionAction, ...]


_REASSERT = {
    FlightState.HOLD: Action.HOLD,
    FlightState.LANDING: Action.LAND,
    FlightState.RETURNING: Action.RETURN,
}


#: The autopilot's own failsafe modes the agent follows (mode entered -> failsafe, action).
AUTOPILOT_FAILSAFES: dict[str, tuple[str, str]] = {
    "LAND": ("autopilot_land", "land"),
    "RETURN_TO_LAUNCH": ("autopilot_return", "return"),
}
_FLYING = frozenset(
    {FlightState.TAKING_OFF, FlightState.HOVERING, FlightState.FORMATION, FlightState.HOLD}
)
#: The flying states in which entering that mode was not the agent's doing (Return then Land
#: is PX4's; Land or Return while the agent lands or returns is its own).
_FOLLOWED_IN: dict[str, frozenset[FlightState]] = {
    "LAND": _FLYING | {FlightState.RETURNING},
    "RETURN_TO_LAUNCH": _FLYING,
}


def autopilot_failsafe(entered: str | None, state: FlightState) -> Failsafe | None:
    """The failsafe that follows the autopilot into a mode it switched to by itself: only an
    edge counts (a mode that stays from the last landing is not a new decision), and only in
    a flying state that did not ask for that mode."""
    if entered not in AUTOPILOT_FAILSAFES or state not in _FOLLOWED_IN[entered]:
        return None
    return Failsafe(*AUTOPILOT_FAILSAFES[entered])


def takeoff_reached(snap: Snapshot, takeoff_alt: float, seen_takeoff_mode: bool) -> bool:
    """The takeoff altitude is reached (within max(0.5 m, 10 %)), or PX4 left TAKEOFF for HOLD."""
    tol = max(0.5, 0.1 * takeoff_alt)
    near = math.isfinite(snap.rel_alt) and snap.rel_alt >= takeoff_alt - tol
    return near or (seen_takeoff_mode and snap.flight_mode == "HOLD")


def supervise(
    snap: Snapshot,
    now: float,
    limits: AgentConfig,
    state: FlightState,
    memory: Memory,
    takeoff_alt: float,
) -> Supervision:
    """One look at the autopilot snapshot at monotonic time `now`, in flight state `state`.

    The state machine's move on the observation (if any) is predicted on a scratch copy, so the
    failsafes below judge the state the daemon will be in once it applies the `Observe` action.
    """
    out: list[SupervisionAction] = []
    m = memory
    airborne = state in AIRBORNE_STATES
    # Autopilot link: silence of every stream, not MAVSDK's heartbeat-only `connected` flag
    # (heartbeats at 1 Hz can lag under load while positions still flow).
    silent = now - snap.last_heard_t if math.isfinite(snap.last_heard_t) else math.inf
    lost = silent > limits.autopilot_timeout_s
    if lost and not m.autopilot_lost:
        m = replace(m, autopilot_lost=True)
        if airborne:
            out.append(Failsafe("autopilot_lost", "hold"))
    elif not lost and m.autopilot_lost:
        m = replace(m, autopilot_lost=False)
        out.append(Note("autopilot link back"))
        again = _REASSERT.get(state)
        if again is not None:
            out.append(Reassert(again))
    if lost:
        return Supervision(m, tuple(out))
    if snap.flight_mode == "TAKEOFF":
        m = replace(m, seen_takeoff_mode=True)
    entered: str | None = None
    if snap.flight_mode not in ("", "UNKNOWN") and snap.flight_mode != m.last_mode:
        entered = snap.flight_mode if m.last_mode else None
        m = replace(m, last_mode=snap.flight_mode)
    obs = Observation(
        snap.armed,
        snap.in_air,
        snap.flight_mode,
        takeoff_reached(snap, takeoff_alt, m.seen_takeoff_mode),
    )
    adopt = False
    if not m.adopted:
        unknown = snap.flight_mode == "UNKNOWN" or snap.landed_state == "UNKNOWN"
        if unknown and now - m.started_t < ADOPT_WAIT_S:
            return Supervision(m, tuple(out))  # no heartbeat / landed state yet
        m = replace(m, adopted=True)
        adopt = True
    out.append(Observe(obs, adopt))
    scratch = FlightStateMachine(state)
    if adopt:
        scratch.adopt(obs)
    scratch.observe(obs)
    state = scratch.state
    airborne = state in AIRBORNE_STATES
    # The autopilot's own failsafe: follow it (and do not read it as offboard lost).
    taken_over = autopilot_failsafe(entered, state)
    if taken_over is not None:
        m = replace(m, offboard_t0=None)
        out.append(taken_over)
    # Offboard rejected or dropped by the autopilot while we fly the formation.
    t0 = m.offboard_t0
    if state == FlightState.FORMATION and t0 is not None:
        if snap.flight_mode == "OFFBOARD":
            m = replace(m, offboard_seen=True)
        elif m.offboard_seen or now - t0 > OFFBOARD_CONFIRM_S:
            m = replace(m, offboard_t0=None)
            # Out of offboard into Hold is PX4 holding already: its offboard-loss fallback, or
            # the COM_FAIL_ACT_T hold before its own failsafe action (a geofence's Land).
            out.append(Failsafe("offboard_lost", "hold", send=snap.flight_mode != "HOLD"))
    # Own position.
    stale = not math.isfinite(snap.position_t) or now - snap.position_t > limits.position_timeout_s
    if stale and airborne and not m.position_lost:
        m = replace(m, position_lost=True)
        out.append(Failsafe("position_lost", limits.position_loss_action))
    elif not stale and m.position_lost:
        m = replace(m, position_lost=False)
        out.append(Note("own position back"))
    # Battery (latched until the next takeoff).
    low = 0.0 <= snap.battery < limits.battery_low
    if low and airborne and not m.battery_low:
        m = replace(m, battery_low=True)
        out.append(Failsafe("battery_low", limits.battery_action))
    # LAND_ALL: keep Land asserted until the autopilot is in Land or on the ground.
    if (
        state == FlightState.EMERGENCY_LAND
        and snap.flight_mode != "LAND"
        and (snap.armed or snap.in_air)
        and now - m.last_land_t >= LAND_REASSERT_S
    ):
        out.append(LandNow())
    return Supervision(m, tuple(out))


def gcs_loss(
    level: GcsLossLevel | None, state: FlightState, failsafe: str
) -> tuple[SupervisionAction, ...]:
    """What a new GCS-loss level (from `GcsLossWatchdog.escalation`) asks for: T1 hold, T2 land
    while airborne; heartbeats back clear a GCS-loss failsafe."""
    if level is None:
        return ()
    if level == GcsLossLevel.OK:
        clear: tuple[SupervisionAction, ...] = (
            (ClearFailsafe(),) if failsafe.startswith("gcs_lost") else ()
        )
        return (*clear, Note("GCS heartbeats back"))
    if state not in AIRBORNE_STATES:
        return ()
    if level == GcsLossLevel.HOLD:
        return (Failsafe("gcs_lost_hold", "hold"),)
    return (Failsafe("gcs_lost_land", "land"),)


def stall_watched(state: FlightState) -> bool:
    """Whether a control-loop stall matters now: only while the loop drives the autopilot."""
    return state == FlightState.FORMATION


def loop_stall() -> tuple[SupervisionAction, ...]:
    """A stalled control loop (seen by the watchdog thread while `stall_watched`) or a failed
    tick in formation: hold."""
    return (Failsafe("loop_stall", "hold"),)


#: How often at most the agent notes datagrams refused from unauthorized nodes in its events.
REFUSED_NOTE_S = 10.0


class RefusedNotes:
    """Which nodes the link refused datagrams from (e.g. commands from a non-GCS id), as an
    info event at most every REFUSED_NOTE_S, naming only the nodes refused since the last."""

    def __init__(self, gcs_ids: Iterable[int]) -> None:
        self.gcs_ids = frozenset(gcs_ids)
        self._noted: dict[int, int] = {}  # sender -> unauthorized count already noted
        self._t = -math.inf
        self._total = 0

    def note(self, now: float, stats: LinkStats) -> str | None:
        """The event detail to log at monotonic time `now`, None when there is nothing new."""
        if now - self._t < REFUSED_NOTE_S:
            return None
        total = stats.drops[DropReason.UNAUTHORIZED]
        if total == self._total:  # nothing new refused: no need to look at every peer
            return None
        self._total = total
        new = {
            sid: p.unauthorized
            for sid, p in stats.peers.items()
            if p.unauthorized > self._noted.get(sid, 0)
        }
        if not new:
            return None
        self._t = now
        self._noted.update(new)
        parts = ", ".join(f"node {sid}: {n}" for sid, n in sorted(new.items()))
        return (
            f"refused datagrams from nodes that may not send them (total so "
            f"far {parts}); commands are taken from GCS id(s) "
            f"{','.join(map(str, sorted(self.gcs_ids)))} only"
        )
