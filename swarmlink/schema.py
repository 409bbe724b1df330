"""The swarm-link message schema: four frozen dataclasses shared by gcs/ and agent/.

One `Command` dataclass carries every command kind; its kind-specific fields are optional and
validated per kind in `__post_init__` (a TAKEOFF without an altitude, a GOTO with a shape or a
KILL without the confirmation string cannot be built, so they can neither be sent nor decoded).
One class keeps the wire codec, the dedup table and the GCS's command log uniform; the factory
class methods (`Command.takeoff(...)`, `Command.goto(...)`, ...) read like one class per kind.

All positions and velocities are ENU metres (m/s) in the swarm's shared local frame.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum
from types import MappingProxyType

from duss.errors import DussError

#: Every datagram (header + body + tag) fits this many bytes (one unfragmented radio frame).
MAX_DATAGRAM = 1200

#: KILL disarms in the air; the command is only valid with this exact second confirmation.
KILL_CONFIRM = "KILL-DISARM-IN-AIR"

#: Vehicle and GCS ids are carried in 16 bits; 0 is reserved (never a valid sender).
MAX_NODE_ID = 0xFFFF

ParamValue = float | int | bool | str

_EMPTY_SLOTS: Mapping[int, int] = MappingProxyType({})
_EMPTY_PARAMS: Mapping[str, ParamValue] = MappingProxyType({})


class MessageError(DussError, ValueError):
    """A message was built with invalid fields (names the field and the rule).

    A DussError like every error of ours; still a ValueError, which is what it is."""


class CommandKind(str, Enum):
    """What a command asks; the str value is what goes on the wire."""

    TAKEOFF = "takeoff"
    LAND = "land"
    HOLD = "hold"
    RETURN = "return"
    GOTO = "goto"
    SET_FORMATION = "set_formation"
    SET_PARAMS = "set_params"
    START_MISSION = "start_mission"
    STOP_MISSION = "stop_mission"
    LAND_ALL = "land_all"
    KILL = "kill"


class AckStatus(str, Enum):
    """An agent's answer to a command: accepted (started), rejected (with a reason) or done."""

    ACCEPTED = "accepted"
    REJECTED = "rejected"
    DONE = "done"


def _finite(name: str, v: float | None, *, positive: bool = False) -> None:
    if v is None:
        return
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not -1e300 < v < 1e300:
        raise MessageError(f"{name} must be a finite number, got {v!r}")
    if positive and v <= 0:
        raise MessageError(f"{name} must be > 0, got {v!r}")


def _node_id(name: str, v: object) -> None:
    if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= MAX_NODE_ID:
        raise MessageError(f"{name} must be an integer id in 1..{MAX_NODE_ID}, got {v!r}")


def _vec(name: str, v: object, n: int) -> tuple[float, ...]:
    """v as a tuple of n finite numbers (lists and numpy arrays are converted)."""
    if type(v) is not tuple:
        try:
            v = tuple(float(c) for c in v)  # type: ignore[attr-defined]
        except (TypeError, ValueError):
            raise MessageError(f"{name} must be {n} numbers, got {v!r}") from None
    if len(v) != n:
        raise MessageError(f"{name} must be a tuple of {n} numbers, got {v!r}")
    # Hot path (every decoded state): one sum checks types and finiteness (NaN/inf propagate).
    try:
        ok = math.isfinite(sum(v))
    except (TypeError, OverflowError):
        ok = False
    if not ok:
        raise MessageError(f"{name} must hold {n} finite numbers, got {v!r}")
    return v


def _tuple_of(name: str, v: object, t: type) -> tuple[object, ...]:
    if type(v) is not tuple:
        try:
            v = tuple(v)  # type: ignore[call-overload,arg-type]
        except TypeError:
            raise MessageError(f"{name} must be a tuple of {t.__name__}, got {v!r}") from None
    if v and not set(map(type, v)) <= {t}:
        raise MessageError(f"{name} must be a tuple of {t.__name__}, got {v!r}")
    return v


def _set(obj: object, name: str, new: object) -> None:
    if new is not getattr(obj, name):
        object.__setattr__(obj, name, new)


@dataclass(frozen=True)
class VehicleState:
    """What every agent broadcasts at `link.state_rate_hz` (default 10 Hz) to the GCS and peers.

    `timestamp` is unix time on the sender's clock when the state was sampled (all clocks are
    host/GPS/NTP time, so receivers compute information age as now - timestamp). `seq` counts
    states of this vehicle so receivers can measure loss. Unknown numbers are -1 (battery) or 0.
    """

    vehicle_id: int
    timestamp: float
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    seq: int = 0
    mode: str = ""  # autopilot flight mode (MAVSDK FlightMode name)
    armed: bool = False
    in_air: bool = False
    battery: float = -1.0  # remaining fraction 0..1, -1 unknown
    health_ok: bool = True
    health: tuple[str, ...] = ()  # names of failing health checks
    agent_state: str = ""  # the agent's flight state machine state
    formation: str = ""  # shape name
    slot: int = -1  # slot index, -1 unassigned
    offset: tuple[float, float] = (0.0, 0.0)  # this vehicle's slot offset (ENU m)
    formation_version: int = 0
    spacing: float = 0.0
    target: tuple[float, float] | None = None  # formation centroid goal (ENU m)
    params_version: int = 0  # CVPF parameter set in use
    mission_phase: str = ""
    last_cmd_id: int = 0
    failsafe: str = ""  # empty if none
    neighbours: tuple[int, ...] = ()  # ids of neighbours with fresh states
    link_sent: int = 0
    link_received: int = 0
    link_loss_pct: float = 0.0
    nbr_age_p50: float = 0.0  # neighbour information age, s
    nbr_age_p99: float = 0.0
    loop_p50_ms: float = 0.0  # control period
    loop_p99_ms: float = 0.0
    missed_deadlines: int = 0

    def __post_init__(self) -> None:
        # Runs for every state decoded (10 Hz x every neighbour), so the common case of
        # well-formed tuples is checked inline; anything else takes the converting slow path.
        vid = self.vehicle_id
        if type(vid) is not int or not 1 <= vid <= MAX_NODE_ID:
            _node_id("vehicle_id", vid)
        p, v, o, t = self.position, self.velocity, self.offset, self.target
        try:
            fast = (
                type(p) is tuple
                and len(p) == 3
                and type(v) is tuple
                and len(v) == 3
                and type(o) is tuple
                and len(o) == 2
                and (t is None or (type(t) is tuple and len(t) == 2))
                and math.isfinite(sum(p) + sum(v) + sum(o) + (sum(t) if t else 0.0))
            )
        except (TypeError, OverflowError):
            fast = False
        if not fast:
            _set(self, "position", _vec("position", p, 3))
            _set(self, "velocity", _vec("velocity", v, 3))
            _set(self, "offset", _vec("offset", o, 2))
            if t is not None:
                _set(self, "target", _vec("target", t, 2))
        h, n = self.health, self.neighbours
        if type(h) is not tuple or (h and not set(map(type, h)) <= {str}):
            _set(self, "health", _tuple_of("health", h, str))
        if type(n) is not tuple or (n and not set(map(type, n)) <= {int}):
            _set(self, "neighbours", _tuple_of("neighbours", n, int))
        if not (self.battery == -1.0 or 0.0 <= self.battery <= 1.0):
            raise MessageError(f"battery must be in 0..1 or -1 (unknown), got {self.battery!r}")


# Which optional Command fields each kind may carry (the rest must stay unset).
_KIND_FIELDS: dict[CommandKind, frozenset[str]] = {
    CommandKind.TAKEOFF: frozenset({"altitude"}),
    CommandKind.LAND: frozenset(),
    CommandKind.HOLD: frozenset(),
    CommandKind.RETURN: frozenset(),
    CommandKind.GOTO: frozenset({"x", "y", "speed", "altitude"}),
    CommandKind.SET_FORMATION: frozenset(
        {"shape", "spacing", "heading_deg", "slots", "target", "version"}
    ),
    CommandKind.SET_PARAMS: frozenset({"version", "params"}),
    CommandKind.START_MISSION: frozenset({"mission"}),
    CommandKind.STOP_MISSION: frozenset({"mission"}),
    CommandKind.LAND_ALL: frozenset(),
    CommandKind.KILL: frozenset({"confirm"}),
}
_OPTIONAL = (
    "altitude",
    "x",
    "y",
    "speed",
    "shape",
    "spacing",
    "heading_deg",
    "target",
    "version",
    "mission",
    "confirm",
)


@dataclass(frozen=True)
class Command:
    """A GCS order to `targets` (vehicle ids; empty tuple = every vehicle).

    `cmd_id` must be unique per sender across restarts (CommandSender.new_cmd_id() is time based)
    because receivers execute each (sender, cmd_id) once. Kind-specific fields:
    TAKEOFF altitude (m above origin); GOTO x, y, optional speed (m/s) and altitude;
    SET_FORMATION shape, spacing, heading_deg, slots (vehicle id -> slot index), target (x, y)
    or None, optional version; SET_PARAMS version and params; START/STOP_MISSION mission name;
    KILL confirm == KILL_CONFIRM.
    """

    kind: CommandKind
    cmd_id: int
    targets: tuple[int, ...] = ()
    issued_at: float = 0.0
    altitude: float | None = None
    x: float | None = None
    y: float | None = None
    speed: float | None = None
    shape: str | None = None
    spacing: float | None = None
    heading_deg: float | None = None
    slots: Mapping[int, int] = field(default_factory=lambda: _EMPTY_SLOTS)
    target: tuple[float, float] | None = None
    version: int | None = None
    params: Mapping[str, ParamValue] = field(default_factory=lambda: _EMPTY_PARAMS)
    mission: str | None = None
    confirm: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.kind, CommandKind):
            try:
                object.__setattr__(self, "kind", CommandKind(self.kind))
            except ValueError:
                raise MessageError(f"unknown command kind {self.kind!r}") from None
        kind = self.kind
        if isinstance(self.cmd_id, bool) or not isinstance(self.cmd_id, int):
            raise MessageError(f"cmd_id must be an integer, got {self.cmd_id!r}")
        if not 1 <= self.cmd_id < 2**63:
            raise MessageError(f"cmd_id must be in 1..2**63-1, got {self.cmd_id}")
        _set(self, "targets", _tuple_of("targets", self.targets, int))
        for t in self.targets:
            _node_id("targets", t)
        if len(set(self.targets)) != len(self.targets):
            raise MessageError(f"targets has duplicates: {self.targets}")
        _finite("issued_at", self.issued_at)
        allowed = _KIND_FIELDS[kind]
        used = {n for n in _OPTIONAL if getattr(self, n) is not None}
        if self.slots:
            used.add("slots")
        if self.params:
            used.add("params")
        extra = used - allowed
        if extra:
            raise MessageError(f"{kind.name} does not take {', '.join(sorted(extra))}")
        self._check_kind(kind)

    def _check_kind(self, kind: CommandKind) -> None:
        if kind is CommandKind.TAKEOFF:
            if self.altitude is None:
                raise MessageError("TAKEOFF needs altitude")
            _finite("altitude", self.altitude, positive=True)
        elif kind is CommandKind.GOTO:
            if self.x is None or self.y is None:
                raise MessageError("GOTO needs x and y")
            _finite("x", self.x)
            _finite("y", self.y)
            _finite("speed", self.speed, positive=True)
            _finite("altitude", self.altitude, positive=True)
        elif kind is CommandKind.SET_FORMATION:
            if not isinstance(self.shape, str) or not self.shape:
                raise MessageError("SET_FORMATION needs a shape name")
            if self.spacing is None:
                raise MessageError("SET_FORMATION needs spacing")
            _finite("spacing", self.spacing, positive=True)
            _finite("heading_deg", self.heading_deg)
            if self.target is not None:
                _set(self, "target", _vec("target", self.target, 2))
            self._freeze_slots()
            self._check_version(required=False)
        elif kind is CommandKind.SET_PARAMS:
            self._check_version(required=True)
            self._freeze_params()
        elif kind in (CommandKind.START_MISSION, CommandKind.STOP_MISSION):
            if self.mission is not None and not isinstance(self.mission, str):
                raise MessageError("mission must be a string")
            if kind is CommandKind.START_MISSION and not self.mission:
                raise MessageError("START_MISSION needs a mission name")
        elif kind is CommandKind.KILL and self.confirm != KILL_CONFIRM:
            raise MessageError(
                f"KILL needs confirm={KILL_CONFIRM!r} (explicit second confirmation)"
            )

    def _check_version(self, *, required: bool) -> None:
        v = self.version
        if v is None:
            if required:
                raise MessageError(f"{self.kind.name} needs version")
            return
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise MessageError(f"version must be an integer >= 0, got {v!r}")

    def _freeze_slots(self) -> None:
        slots = self.slots
        if not isinstance(slots, Mapping):
            raise MessageError("slots must map vehicle id -> slot index")
        for vid, idx in slots.items():
            _node_id("slots vehicle id", vid)
            if isinstance(idx, bool) or not isinstance(idx, int) or idx < 0:
                raise MessageError(f"slot index for vehicle {vid} must be an integer >= 0")
        if len(set(slots.values())) != len(slots):
            raise MessageError("two vehicles share a slot index")
        if not isinstance(slots, MappingProxyType):
            object.__setattr__(self, "slots", MappingProxyType(dict(slots)))

    def _freeze_params(self) -> None:
        params = self.params
        if not isinstance(params, Mapping) or not params:
            raise MessageError("SET_PARAMS needs a non-empty params mapping")
        for k, v in params.items():
            if not isinstance(k, str) or not k:
                raise MessageError(f"parameter names must be non-empty strings, got {k!r}")
            if isinstance(v, float) and not math.isfinite(v):
                raise MessageError(f"parameter {k} must be finite, got {v!r}")
            if not isinstance(v, (bool, int, float, str)):
                raise MessageError(f"parameter {k} must be a number, bool or string, got {v!r}")
        if not isinstance(params, MappingProxyType):
            object.__setattr__(self, "params", MappingProxyType(dict(params)))

    def __hash__(self) -> int:
        return hash((self.kind, self.cmd_id, self.targets))

    def addressed_to(self, vehicle_id: int) -> bool:
        """True if this command is for `vehicle_id` (empty targets = all)."""
        return not self.targets or vehicle_id in self.targets

    # Factories: one per kind, so call sites read like a typed API.
    @classmethod
    def takeoff(
        cls, cmd_id: int, altitude: float, targets: tuple[int, ...] = (), issued_at: float = 0.0
    ) -> Command:
        return cls(CommandKind.TAKEOFF, cmd_id, targets, issued_at, altitude=altitude)

    @classmethod
    def simple(
        cls, kind: CommandKind, cmd_id: int, targets: tuple[int, ...] = (), issued_at: float = 0.0
    ) -> Command:
        """LAND, HOLD, RETURN, LAND_ALL (no kind-specific fields)."""
        return cls(kind, cmd_id, targets, issued_at)

    @classmethod
    def goto(
        cls,
        cmd_id: int,
        x: float,
        y: float,
        speed: float | None = None,
        targets: tuple[int, ...] = (),
        issued_at: float = 0.0,
        altitude: float | None = None,
    ) -> Command:
        return cls(
            CommandKind.GOTO, cmd_id, targets, issued_at, x=x, y=y, speed=speed, altitude=altitude
        )

    @classmethod
    def set_formation(
        cls,
        cmd_id: int,
        shape: str,
        spacing: float,
        heading_deg: float = 0.0,
        slots: Mapping[int, int] | None = None,
        target: tuple[float, float] | None = None,
        version: int | None = None,
        targets: tuple[int, ...] = (),
        issued_at: float = 0.0,
    ) -> Command:
        return cls(
            CommandKind.SET_FORMATION,
            cmd_id,
            targets,
            issued_at,
            shape=shape,
            spacing=spacing,
            heading_deg=heading_deg,
            slots=MappingProxyType(dict(slots or {})),
            target=target,
            version=version,
        )

    @classmethod
    def set_params(
        cls,
        cmd_id: int,
        version: int,
        params: Mapping[str, ParamValue],
        targets: tuple[int, ...] = (),
        issued_at: float = 0.0,
    ) -> Command:
        return cls(
            CommandKind.SET_PARAMS,
            cmd_id,
            targets,
            issued_at,
            version=version,
            params=MappingProxyType(dict(params)),
        )

    @classmethod
    def kill(
        cls, cmd_id: int, confirm: str, targets: tuple[int, ...] = (), issued_at: float = 0.0
    ) -> Command:
        return cls(CommandKind.KILL, cmd_id, targets, issued_at, confirm=confirm)


@dataclass(frozen=True)
class Ack:
    """An agent's answer to command `cmd_id`; `reason` says why when REJECTED."""

    cmd_id: int
    vehicle_id: int
    status: AckStatus
    reason: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.status, AckStatus):
            try:
                object.__setattr__(self, "status", AckStatus(self.status))
            except ValueError:
                raise MessageError(f"unknown ack status {self.status!r}") from None
        if isinstance(self.cmd_id, bool) or not isinstance(self.cmd_id, int) or self.cmd_id < 1:
            raise MessageError(f"cmd_id must be an integer >= 1, got {self.cmd_id!r}")
        _node_id("vehicle_id", self.vehicle_id)


@dataclass(frozen=True)
class GcsHeartbeat:
    """Sent by the GCS (default 2 Hz) so agents know it is alive (GCS-loss failsafe T1/T2)."""

    gcs_id: int
    seq: int
    time: float

    def __post_init__(self) -> None:
        _node_id("gcs_id", self.gcs_id)
        _finite("time", self.time)


#: STATUSTEXT severities in MAV_SEVERITY order (0 emergency .. 7 debug), as MAVSDK names them.
TEXT_SEVERITIES = ("emergency", "alert", "critical", "error", "warning", "notice", "info", "debug")
#: The longest autopilot text carried (PX4 sends <= 50 characters a chunk; MAVSDK joins chunks).
MAX_TEXT = 200


@dataclass(frozen=True)
class AutopilotText:
    """An autopilot's own words (MAVLink STATUSTEXT), passed on by its agent so the operator
    reads why the autopilot did what it did ("Geofence: exceeding maximum distance to Home").

    `seq` counts the texts this vehicle sent: a gap is texts lost on the link. Every text also
    stays in the vehicle's events.csv, lost on the link or not."""

    vehicle_id: int
    seq: int
    severity: str
    text: str
    timestamp: float

    def __post_init__(self) -> None:
        _node_id("vehicle_id", self.vehicle_id)
        if isinstance(self.seq, bool) or not isinstance(self.seq, int) or self.seq < 1:
            raise MessageError(f"seq must be an integer >= 1, got {self.seq!r}")
        if self.severity not in TEXT_SEVERITIES:
            raise MessageError(f"severity must be one of {', '.join(TEXT_SEVERITIES)}")
        if not isinstance(self.text, str) or len(self.text) > MAX_TEXT:
            raise MessageError(f"text must be a string of at most {MAX_TEXT} characters")
        _finite("timestamp", self.timestamp)


Message = VehicleState | Command | Ack | GcsHeartbeat | AutopilotText
