"""The agent's flight state machine: one explicit table of states, commands and failsafes.

Pure (no I/O, no clock): the daemon feeds it commands, failsafes and autopilot observations and
carries out the autopilot action of each decision. Keeping it apart from MAVSDK means every
acceptance rule of docs/architecture.md ("Agent behaviour") is tested without processes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum


class FlightState(str, Enum):
    """`VehicleState.state` values (docs/architecture.md, Agent behaviour)."""

    IDLE = "idle"
    ARMING = "arming"
    TAKING_OFF = "taking_off"
    HOVERING = "hovering"
    FORMATION = "formation"
    HOLD = "hold"
    RETURNING = "returning"
    LANDING = "landing"
    EMERGENCY_LAND = "emergency_land"
    LANDED = "landed"
    KILLED = "killed"


class Action(str, Enum):
    """What the daemon must ask of the autopilot after a decision."""

    TAKEOFF = "takeoff"  # set takeoff altitude, arm, take off
    START_OFFBOARD = "start_offboard"  # stream a setpoint, switch to Offboard
    HOLD = "hold"
    LAND = "land"
    RETURN = "return"
    EMERGENCY_LAND = "emergency_land"  # Land now, re-asserted until landed
    KILL = "kill"


#: Commands the state machine knows, by their lower-case CommandKind name.
COMMANDS: tuple[str, ...] = (
    "takeoff",
    "land",
    "hold",
    "return",
    "goto",
    "set_formation",
    "set_params",
    "start_mission",
    "stop_mission",
    "land_all",
    "kill",
)

GROUND_STATES = frozenset({FlightState.IDLE, FlightState.LANDED, FlightState.KILLED})
#: States from which HOLD / LAND / RETURN are accepted ("any airborne state").
AIRBORNE_STATES = frozenset(
    {
        FlightState.ARMING,
        FlightState.TAKING_OFF,
        FlightState.HOVERING,
        FlightState.FORMATION,
        FlightState.HOLD,
        FlightState.RETURNING,
        FlightState.LANDING,
    }
)
FORMATION_ENTRY_STATES = frozenset({FlightState.HOVERING, FlightState.FORMATION, FlightState.HOLD})

# Failsafe actions by strength: a failsafe never replaces a stronger action already running.
_STRENGTH: dict[FlightState, int] = {
    FlightState.HOLD: 1,
    FlightState.RETURNING: 2,
    FlightState.LANDING: 3,
    FlightState.EMERGENCY_LAND: 4,
    FlightState.KILLED: 5,
}
_FAILSAFE_TARGET: dict[str, tuple[FlightState, Action]] = {
    "hold": (FlightState.HOLD, Action.HOLD),
    "return": (FlightState.RETURNING, Action.RETURN),
    "land": (FlightState.LANDING, Action.LAND),
}


@dataclass(frozen=True)
class Decision:
    """The answer to a command or failsafe: accepted or not (with why), and what to do."""

    accepted: bool
    reason: str = ""
    state: FlightState | None = None  # state after the decision
    action: Action | None = None
    changed: bool = False  # the state changed


@dataclass(frozen=True)
class Observation:
    """What the autopilot reports, reduced to what the state machine needs."""

    armed: bool
    in_air: bool
    flight_mode: str = ""  # MAVSDK FlightMode name, e.g. "HOLD", "OFFBOARD", "TAKEOFF"
    altitude_reached: bool = False  # the takeoff altitude is reached (daemon's judgement)


@dataclass(frozen=True)
class Transition:
    """One state change, with the reason that caused it (logged and reported)."""

    old: FlightState
    new: FlightState
    reason: str


class FlightStateMachine:
    """Current state plus the rules; `on_transition` is called once per state change."""

    def __init__(
        self,
        state: FlightState = FlightState.IDLE,
        on_transition: Callable[[Transition], None] | None = None,
    ) -> None:
        self.state = state
        self._on_transition = on_transition
        self.history: list[Transition] = []

    # -- helpers ---------------------------------------------------------------------------
    def _go(self, new: FlightState, reason: str) -> bool:
        if new == self.state:
            return False
        tr = Transition(self.state, new, reason)
        self.state = new
        self.history.append(tr)
        if self._on_transition is not None:
            self._on_transition(tr)
        return True

    def _accept(self, new: FlightState | None, action: Action | None, reason: str) -> Decision:
        changed = self._go(new, reason) if new is not None else False
        return Decision(True, "", self.state, action, changed)

    def _reject(self, reason: str) -> Decision:
        return Decision(False, reason, self.state, None, False)

    # -- commands --------------------------------------------------------------------------
    def command(self, name: str, *, confirmed: bool = False, unready: str = "") -> Decision:
        """Decide a GCS command by its lower-case kind name.

        `confirmed` is KILL's confirmation check (done by the caller on the wire value);
        `unready` is why the autopilot is not ready to arm, empty when it is (TAKEOFF only).
        """
        s = self.state
        if name not in COMMANDS:
            return self._reject(f"unknown command {name!r}")
        if name == "land_all":
            if s in GROUND_STATES:
                return self._accept(None, None, "land_all")  # already down: nothing to do
            return self._accept(FlightState.EMERGENCY_LAND, Action.EMERGENCY_LAND, "land_all")
        if name == "kill":
            if not confirmed:
                return self._reject("kill needs the confirmation value")
            if s in GROUND_STATES:
                return self._reject(f"kill: not armed (state {s.value})")
            return self._accept(FlightState.KILLED, Action.KILL, "kill")
        if name == "set_params":
            return self._accept(None, None, "set_params")
        if name in ("start_mission", "stop_mission"):
            return self._reject(f"{name}: missions are run by the GCS, not by agents")
        if s == FlightState.EMERGENCY_LAND:
            if name == "land":
                return self._accept(None, None, "land")  # landing already, and harder
            return self._reject(f"{name}: emergency landing in progress")
        if name == "takeoff":
            if s not in (FlightState.IDLE, FlightState.LANDED):
                return self._reject(f"takeoff: only from idle or landed (state {s.value})")
            if unready:
                return self._reject(f"takeoff: autopilot not ready ({unready})")
            return self._accept(FlightState.ARMING, Action.TAKEOFF, "takeoff")
        if name in ("hold", "land", "return"):
            if s not in AIRBORNE_STATES:
                return self._reject(f"{name}: not airborne (state {s.value})")
            target, action = {
                "hold": (FlightState.HOLD, Action.HOLD),
                "land": (FlightState.LANDING, Action.LAND),
                "return": (FlightState.RETURNING, Action.RETURN),
            }[name]
            return self._accept(target, action, name)
        if name == "set_formation":
            if s not in FORMATION_ENTRY_STATES:
                return self._reject(
                    f"set_formation: only from hovering, formation or hold (state {s.value})"
                )
            entry = None if s == FlightState.FORMATION else Action.START_OFFBOARD
            return self._accept(FlightState.FORMATION, entry, name)
        if name == "goto":
            if s not in FORMATION_ENTRY_STATES:
                return self._reject(
                    f"goto: only from formation, hovering or hold (state {s.value})"
                )
            entry = None if s == FlightState.FORMATION else Action.START_OFFBOARD
            return self._accept(FlightState.FORMATION, entry, name)
        raise AssertionError(f"unhandled command {name}")  # pragma: no cover

    # -- failsafes -------------------------------------------------------------------------
    def failsafe(self, reason: str, action: str) -> Decision:
        """Apply a failsafe whose configured action is hold / return / land.

        Only airborne states react, and never by weakening what is already running (a hold
        failsafe does not stop a landing). The decision is `accepted` when the state changed.
        """
        if action not in _FAILSAFE_TARGET:
            raise ValueError(f"failsafe action must be hold, return or land, got {action!r}")
        target, act = _FAILSAFE_TARGET[action]
        s = self.state
        if s not in AIRBORNE_STATES:
            return self._reject(f"{reason}: no action in state {s.value}")
        if _STRENGTH.get(s, 0) >= _STRENGTH[target]:
            return self._reject(f"{reason}: {s.value} already at least as safe as {action}")
        return self._accept(target, act, reason)

    def action_failed(self, action: Action, reason: str) -> Decision:
        """The autopilot refused an action: fall back to a state that matches reality."""
        if action == Action.TAKEOFF and self.state in (FlightState.ARMING, FlightState.TAKING_OFF):
            changed = self._go(FlightState.IDLE, f"takeoff failed: {reason}")
            return Decision(False, reason, self.state, None, changed)
        if action == Action.START_OFFBOARD and self.state == FlightState.FORMATION:
            changed = self._go(FlightState.HOLD, f"offboard refused: {reason}")
            return Decision(False, reason, self.state, Action.HOLD, changed)
        return Decision(False, reason, self.state, None, False)

    # -- autopilot observations ------------------------------------------------------------
    def adopt(self, obs: Observation) -> Transition | None:
        """At start: an agent (re)started over a flying vehicle takes the state that matches
        what the autopilot is doing, without commanding anything (its own failsafe may be
        bringing the vehicle home)."""
        if self.state != FlightState.IDLE or not (obs.armed and obs.in_air):
            return None
        new = {"LAND": FlightState.LANDING, "RETURN_TO_LAUNCH": FlightState.RETURNING}.get(
            obs.flight_mode, FlightState.HOLD
        )
        self._go(new, f"started over a flying vehicle (mode {obs.flight_mode or 'unknown'})")
        return self.history[-1]

    def observe(self, obs: Observation) -> Transition | None:
        """Advance on what the autopilot reports (armed, airborne, altitude reached, landed)."""
        s = self.state
        before = len(self.history)
        if s == FlightState.ARMING and obs.armed and (obs.in_air or obs.flight_mode == "TAKEOFF"):
            self._go(FlightState.TAKING_OFF, "armed, climbing")
        elif s == FlightState.TAKING_OFF and obs.armed and obs.in_air and obs.altitude_reached:
            self._go(FlightState.HOVERING, "takeoff altitude reached")
        elif (
            s in AIRBORNE_STATES | {FlightState.EMERGENCY_LAND}
            and s != FlightState.ARMING
            and not obs.armed
            and not obs.in_air
        ):
            self._go(FlightState.LANDED, "on the ground, disarmed")
        return self.history[-1] if len(self.history) > before else None
