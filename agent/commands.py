"""GCS command decisions: one Command -> ack status, the state machine's decision and the new motion.

No I/O: `decide` answers what a command means for this vehicle now (accepted or rejected with a
reason, the formation / target / altitude the control loop flies next, cvpf parameters) and
the daemon carries it out (Land at once for LAND_ALL, start the autopilot action, the events).
The acceptance table itself is the state machine's (agent/states.py).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from agent.controller import FormationPlan, FormationPlanError
from agent.states import Action, Decision, FlightStateMachine
from cvpf import CvpfParamError, CvpfParams
from swarmconfig import SwarmConfig
from swarmlink import KILL_CONFIRM, AckStatus, Command, CommandKind


@dataclass(frozen=True)
class Motion:
    """What commands set for the control loop: formation, centroid goal, speed cap, altitudes."""

    plan: FormationPlan | None
    target: tuple[float, float] | None
    speed_cap: float | None
    z_target: float
    takeoff_alt: float

    @classmethod
    def initial(cls, cfg: SwarmConfig) -> Motion:
        return cls(None, None, None, cfg.altitude, cfg.altitude)


@dataclass(frozen=True)
class CommandOutcome:
    """A command's answer. `decision` (when set and accepted) is what the daemon finishes:
    clear the failsafe when the state changed, start the decision's action."""

    status: AckStatus
    reason: str = ""
    decision: Decision | None = None
    motion: Motion | None = None  # the motion from now on (None: unchanged)
    land_now: bool = False  # LAND_ALL accepted in the air: send Land before anything else
    takeoff: bool = False  # a takeoff started a new sortie (DONE follows when hovering)
    params: CvpfParams | None = None  # SET_PARAMS accepted: the vehicle's new cvpf parameters
    events: tuple[tuple[str, str], ...] = ()  # (kind, detail) to log, in order


_SIMPLE = {
    CommandKind.HOLD: "hold",
    CommandKind.LAND: "land",
    CommandKind.RETURN: "return",
    CommandKind.START_MISSION: "start_mission",
    CommandKind.STOP_MISSION: "stop_mission",
}


def _finish(
    d: Decision,
    *,
    motion: Motion | None = None,
    land_now: bool = False,
    takeoff: bool = False,
    events: tuple[tuple[str, str], ...] = (),
) -> CommandOutcome:
    if not d.accepted:
        return CommandOutcome(AckStatus.REJECTED, d.reason, d)
    return CommandOutcome(AckStatus.ACCEPTED, "", d, motion, land_now, takeoff, events=events)


def set_params(cmd: Command, cfg: SwarmConfig, vid: int) -> CommandOutcome:
    """The swarm's cvpf block with the command's values on top, then this vehicle's overrides."""
    merged = {**cfg.cvpf.to_mapping(), **dict(cmd.params or {})}
    try:
        base = CvpfParams.from_mapping(merged)
        v = cfg.vehicle(vid)
        over = {k: x for k, x in (("v_limit", v.v_limit), ("a_max", v.a_max)) if x is not None}
        params = base.with_overrides(**over) if over else base
    except CvpfParamError as exc:
        return CommandOutcome(AckStatus.REJECTED, f"set_params: {exc}")
    version = int(cmd.version or 0)
    note = ("info", f"cvpf parameters version {version}: {dict(cmd.params or {})}")
    return CommandOutcome(AckStatus.ACCEPTED, params=params, events=(note,))


def decide(
    cmd: Command,
    sm: FlightStateMachine,
    motion: Motion,
    cfg: SwarmConfig,
    vid: int,
    unready: str = "",
) -> CommandOutcome:
    """Decide `cmd` for vehicle `vid` in the machine's current state (which it advances).

    `unready`: why the autopilot is not ready to arm (not connected, the failing health
    checks), empty when it is (TAKEOFF only).
    """
    kind = cmd.kind
    if kind is CommandKind.SET_PARAMS:
        return set_params(cmd, cfg, vid)
    if kind is CommandKind.LAND_ALL:
        d = sm.command("land_all")
        return _finish(d, land_now=d.action == Action.EMERGENCY_LAND)
    if kind is CommandKind.KILL:
        return _finish(sm.command("kill", confirmed=cmd.confirm == KILL_CONFIRM))
    if kind is CommandKind.TAKEOFF:
        d = sm.command("takeoff", unready=unready)
        if not d.accepted:
            return _finish(d)
        # A takeoff starts a new sortie: nothing of the last one's motion carries over.
        new = replace(Motion.initial(cfg), takeoff_alt=float(cmd.altitude or cfg.altitude))
        return _finish(d, motion=new, takeoff=True)
    if kind is CommandKind.SET_FORMATION:
        try:
            slots = dict(cmd.slots or {}) or {v: i for i, v in enumerate(sorted(cfg.vehicle_ids))}
            plan = FormationPlan.build(
                cmd.shape or "",
                float(cmd.spacing or 0.0),
                float(cmd.heading_deg or 0.0),
                slots,
                cmd.version or 0,
            )
        except FormationPlanError as exc:
            return CommandOutcome(AckStatus.REJECTED, f"set_formation: {exc}")
        if vid not in plan.slots:
            return CommandOutcome(AckStatus.REJECTED, f"set_formation: vehicle {vid} has no slot")
        d = sm.command("set_formation")
        if not d.accepted:
            return _finish(d)
        target = (
            motion.target if cmd.target is None else (float(cmd.target[0]), float(cmd.target[1]))
        )
        note = (
            "formation",
            f"{plan.shape} spacing={plan.spacing:g} "
            f"heading={plan.heading_deg:g} slot={plan.slots[vid]} "
            f"of {len(plan.slots)} version={plan.version}",
        )
        return _finish(d, motion=replace(motion, plan=plan, target=target), events=(note,))
    if kind is CommandKind.GOTO:
        d = sm.command("goto")
        if not d.accepted:
            return _finish(d)
        assert cmd.x is not None and cmd.y is not None
        new = replace(motion, target=(float(cmd.x), float(cmd.y)), speed_cap=cmd.speed)
        if cmd.altitude is not None:
            new = replace(new, z_target=float(cmd.altitude))
        if new.plan is None or vid not in new.plan.slots:
            f = cfg.formation
            new = replace(
                new, plan=FormationPlan.by_id(f.shape, f.spacing, f.heading_deg, cfg.vehicle_ids)
            )
        note = ("goto", f"x={cmd.x:g} y={cmd.y:g} speed={cmd.speed}")
        return _finish(d, motion=new, events=(note,))
    return _finish(sm.command(_SIMPLE[kind]))
