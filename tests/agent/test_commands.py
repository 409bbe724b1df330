"""Command decisions alone (agent/commands.py): ack, state-machine decision and new motion."""

from __future__ import annotations

import math

from agent.commands import Motion, decide
from agent.states import Action, FlightState, FlightStateMachine
from swarmconfig import sitl_swarm
from swarmlink import KILL_CONFIRM, AckStatus, Command, CommandKind
from tests.agent.snapshots import flying

S = FlightState
CFG = sitl_swarm(count=3)


def test_takeoff_starts_a_new_sortie_with_its_altitude() -> None:
    sm = FlightStateMachine(S.LANDED)
    old = Motion(None, (5.0, 5.0), 1.0, 3.0, 3.0)
    out = decide(Command.takeoff(1, 7.0), sm, old, CFG, 1)
    assert out.status is AckStatus.ACCEPTED and out.takeoff
    assert out.decision is not None and out.decision.action == Action.TAKEOFF
    assert out.motion == Motion(None, None, None, CFG.altitude, 7.0)


def test_takeoff_refused_when_unhealthy_changes_nothing() -> None:
    sm = FlightStateMachine()
    out = decide(
        Command.takeoff(1, 7.0),
        sm,
        Motion.initial(CFG),
        CFG,
        1,
        unready="health checks failing: gps",
    )
    assert out.status is AckStatus.REJECTED and "health" in out.reason
    assert out.motion is None and not out.takeoff and sm.state == S.IDLE


def test_goto_from_hovering_takes_the_configured_formation_and_the_target() -> None:
    sm = FlightStateMachine(S.HOVERING)
    out = decide(Command.goto(2, 10.0, -4.0, 2.0), sm, Motion.initial(CFG), CFG, 2)
    assert out.status is AckStatus.ACCEPTED and sm.state == S.FORMATION
    assert out.decision is not None and out.decision.action == Action.START_OFFBOARD
    m = out.motion
    assert m is not None and m.target == (10.0, -4.0) and m.speed_cap == 2.0
    assert m.plan is not None and m.plan.shape == CFG.formation.shape
    assert dict(m.plan.slots) == {1: 0, 2: 1, 3: 2}
    assert [k for k, _ in out.events] == ["goto"]


def test_set_formation_rejects_a_plan_without_own_slot_before_the_state_machine() -> None:
    sm = FlightStateMachine(S.HOVERING)
    cmd = Command.set_formation(3, "line", 5.0, slots={2: 0, 3: 1})
    out = decide(cmd, sm, Motion.initial(CFG), CFG, 1)
    assert out.status is AckStatus.REJECTED and "no slot" in out.reason
    assert sm.state == S.HOVERING and out.decision is None


def test_set_formation_keeps_the_target_unless_given() -> None:
    sm = FlightStateMachine(S.FORMATION)
    before = Motion(None, (1.0, 2.0), None, 10.0, 10.0)
    out = decide(Command.set_formation(4, "wedge", 6.0), sm, before, CFG, 1)
    assert out.motion is not None and out.motion.target == (1.0, 2.0)
    assert out.motion.plan is not None and out.motion.plan.shape == "wedge"
    assert out.decision is not None and out.decision.action is None  # already in formation


def test_land_all_in_the_air_lands_now_and_on_the_ground_does_nothing() -> None:
    out = decide(
        Command.simple(CommandKind.LAND_ALL, 5),
        FlightStateMachine(S.HOLD),
        Motion.initial(CFG),
        CFG,
        1,
    )
    assert out.status is AckStatus.ACCEPTED and out.land_now
    out = decide(
        Command.simple(CommandKind.LAND_ALL, 6),
        FlightStateMachine(S.IDLE),
        Motion.initial(CFG),
        CFG,
        1,
    )
    assert out.status is AckStatus.ACCEPTED and not out.land_now


def test_kill_needs_its_confirmation_value() -> None:
    sm = FlightStateMachine(S.FORMATION)
    assert (
        decide(Command.kill(7, KILL_CONFIRM), sm, Motion.initial(CFG), CFG, 1).status
        is AckStatus.ACCEPTED
    )
    assert sm.state == S.KILLED


def test_set_params_merges_over_the_swarm_block_and_rejects_bad_values() -> None:
    sm = FlightStateMachine(S.FORMATION)
    ok = decide(Command.set_params(8, 3, {"v_limit": 1.5}), sm, Motion.initial(CFG), CFG, 1)
    assert ok.status is AckStatus.ACCEPTED and ok.params is not None
    assert math.isclose(ok.params.v_limit, 1.5)
    bad = decide(Command.set_params(9, 4, {"v_limit": -1.0}), sm, Motion.initial(CFG), CFG, 1)
    assert bad.status is AckStatus.REJECTED and bad.reason.startswith("set_params:")
    assert bad.params is None


def test_a_takeoff_refusal_says_what_is_not_ready() -> None:
    assert flying(0.0).unready() == ""
    assert flying(0.0, connected=False).unready() == "autopilot not connected"
    sick = flying(0.0, health_ok=False, health_failing=("global_position", "home_position"))
    assert sick.unready() == "health checks failing: global_position, home_position"
    out = decide(
        Command.takeoff(1, 7.0), FlightStateMachine(), Motion.initial(CFG), CFG, 1, sick.unready()
    )
    assert out.reason == (
        "takeoff: autopilot not ready (health checks failing: global_position, home_position)"
    )
