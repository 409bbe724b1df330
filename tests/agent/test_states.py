"""The flight state machine alone: acceptance table, failsafe ordering, autopilot-driven moves."""

from __future__ import annotations

import pytest

from agent.states import (
    AIRBORNE_STATES,
    COMMANDS,
    Action,
    FlightState,
    FlightStateMachine,
    Observation,
    Transition,
)

S = FlightState


def at(state: FlightState) -> FlightStateMachine:
    return FlightStateMachine(state)


def test_full_flight_sequence_logs_every_transition() -> None:
    seen: list[Transition] = []
    sm = FlightStateMachine(on_transition=seen.append)
    d = sm.command("takeoff")
    assert d.accepted and d.action == Action.TAKEOFF and sm.state == S.ARMING
    assert sm.observe(Observation(armed=True, in_air=False, flight_mode="HOLD")) is None
    sm.observe(Observation(armed=True, in_air=True, flight_mode="TAKEOFF"))
    assert sm.state == S.TAKING_OFF
    sm.observe(Observation(armed=True, in_air=True, flight_mode="TAKEOFF", altitude_reached=False))
    assert sm.state == S.TAKING_OFF
    sm.observe(Observation(armed=True, in_air=True, flight_mode="HOLD", altitude_reached=True))
    assert sm.state == S.HOVERING
    d = sm.command("set_formation")
    assert d.accepted and d.action == Action.START_OFFBOARD and sm.state == S.FORMATION
    d = sm.command("goto")
    assert d.accepted and d.action is None and not d.changed  # already in formation
    d = sm.command("set_formation")
    assert d.accepted and d.action is None
    d = sm.command("land")
    assert d.accepted and d.action == Action.LAND and sm.state == S.LANDING
    sm.observe(Observation(armed=True, in_air=False))
    assert sm.state == S.LANDING  # touched down, not yet disarmed
    sm.observe(Observation(armed=False, in_air=False))
    assert sm.state == S.LANDED
    assert [(t.old, t.new) for t in seen] == [
        (S.IDLE, S.ARMING),
        (S.ARMING, S.TAKING_OFF),
        (S.TAKING_OFF, S.HOVERING),
        (S.HOVERING, S.FORMATION),
        (S.FORMATION, S.LANDING),
        (S.LANDING, S.LANDED),
    ]
    assert sm.command("takeoff").accepted  # landed -> fly again


@pytest.mark.parametrize("state", list(FlightState))
def test_land_all_is_never_rejected(state: FlightState) -> None:
    sm = at(state)
    d = sm.command("land_all")
    assert d.accepted
    if state in (S.IDLE, S.LANDED, S.KILLED):
        assert sm.state == state and d.action is None
    else:
        assert sm.state == S.EMERGENCY_LAND and d.action == Action.EMERGENCY_LAND


def test_emergency_land_is_not_overridden_except_by_kill() -> None:
    sm = at(S.EMERGENCY_LAND)
    for name in ("hold", "return", "goto", "set_formation", "takeoff"):
        d = sm.command(name)
        assert not d.accepted and "emergency" in d.reason and sm.state == S.EMERGENCY_LAND
    assert sm.command("land").accepted and sm.state == S.EMERGENCY_LAND
    assert sm.failsafe("gcs_lost_land", "land").accepted is False
    assert sm.command("kill", confirmed=True).action == Action.KILL
    assert sm.state == S.KILLED


@pytest.mark.parametrize("state", list(FlightState))
def test_takeoff_only_from_the_ground(state: FlightState) -> None:
    d = at(state).command("takeoff")
    assert d.accepted == (state in (S.IDLE, S.LANDED))
    if not d.accepted:
        assert d.reason


def test_takeoff_rejected_when_unhealthy() -> None:
    d = at(S.IDLE).command("takeoff", unready="health checks failing: global_position")
    assert not d.accepted
    assert d.reason == "takeoff: autopilot not ready (health checks failing: global_position)"


@pytest.mark.parametrize("name", ["hold", "land", "return"])
@pytest.mark.parametrize("state", list(FlightState))
def test_hold_land_return_from_airborne_states_only(name: str, state: FlightState) -> None:
    d = at(state).command(name)
    if state == S.EMERGENCY_LAND:
        assert d.accepted == (name == "land")
    else:
        assert d.accepted == (state in AIRBORNE_STATES), d.reason


@pytest.mark.parametrize("name", ["set_formation", "goto"])
@pytest.mark.parametrize("state", list(FlightState))
def test_formation_entry(name: str, state: FlightState) -> None:
    sm = at(state)
    d = sm.command(name)
    ok = state in (S.HOVERING, S.FORMATION, S.HOLD)
    assert d.accepted == ok, d.reason
    if ok:
        assert sm.state == S.FORMATION
        assert (d.action == Action.START_OFFBOARD) == (state != S.FORMATION)


def test_kill_needs_confirmation_and_an_armed_vehicle() -> None:
    sm = at(S.FORMATION)
    d = sm.command("kill", confirmed=False)
    assert not d.accepted and "confirmation" in d.reason and sm.state == S.FORMATION
    assert not at(S.IDLE).command("kill", confirmed=True).accepted
    d = sm.command("kill", confirmed=True)
    assert d.accepted and d.action == Action.KILL and sm.state == S.KILLED


def test_set_params_any_state_missions_and_unknown_rejected() -> None:
    for state in FlightState:
        assert at(state).command("set_params").accepted
    assert not at(S.FORMATION).command("start_mission").accepted
    d = at(S.FORMATION).command("dance")
    assert not d.accepted and "unknown" in d.reason
    assert set(COMMANDS) >= {"takeoff", "land_all", "kill"}


def test_failsafes_never_weaken_the_running_action() -> None:
    sm = at(S.FORMATION)
    d = sm.failsafe("gcs_lost_hold", "hold")
    assert d.accepted and d.action == Action.HOLD and sm.state == S.HOLD
    assert not sm.failsafe("loop_stall", "hold").accepted  # already holding
    d = sm.failsafe("gcs_lost_land", "land")
    assert d.accepted and d.action == Action.LAND and sm.state == S.LANDING
    assert not sm.failsafe("battery_low", "return").accepted  # landing beats return
    assert sm.state == S.LANDING
    ret = at(S.RETURNING)
    assert not ret.failsafe("gcs_lost_hold", "hold").accepted and ret.state == S.RETURNING
    assert ret.failsafe("gcs_lost_land", "land").accepted and ret.state == S.LANDING


@pytest.mark.parametrize("state", [S.IDLE, S.LANDED, S.KILLED, S.EMERGENCY_LAND])
def test_failsafes_ignored_on_the_ground_and_in_emergency(state: FlightState) -> None:
    sm = at(state)
    assert not sm.failsafe("gcs_lost_land", "land").accepted and sm.state == state


def test_failsafe_rejects_unknown_action() -> None:
    with pytest.raises(ValueError, match="hold, return or land"):
        at(S.FORMATION).failsafe("battery_low", "explode")


def test_refused_actions_fall_back() -> None:
    sm = at(S.IDLE)
    sm.command("takeoff")
    d = sm.action_failed(Action.TAKEOFF, "arming denied")
    assert not d.accepted and sm.state == S.IDLE
    sm = at(S.HOVERING)
    sm.command("set_formation")
    d = sm.action_failed(Action.START_OFFBOARD, "COMMAND_DENIED")
    assert sm.state == S.HOLD and d.action == Action.HOLD


def test_landing_by_the_autopilot_itself_is_followed() -> None:
    # PX4's own failsafe (offboard loss, RTL) landed and disarmed the vehicle.
    for state in (S.HOLD, S.FORMATION, S.RETURNING, S.HOVERING, S.EMERGENCY_LAND):
        sm = at(state)
        tr = sm.observe(Observation(armed=False, in_air=False))
        assert tr is not None and tr.new == S.LANDED
    sm = at(S.ARMING)  # arming in progress: disarmed is the normal start, not a landing
    assert sm.observe(Observation(armed=False, in_air=False)) is None
    assert sm.state == S.ARMING
    killed = at(S.KILLED)
    assert killed.observe(Observation(armed=False, in_air=False)) is None


def test_restart_over_a_flying_vehicle_adopts_its_mode() -> None:
    for mode, want in (
        ("LAND", S.LANDING),
        ("RETURN_TO_LAUNCH", S.RETURNING),
        ("POSCTL", S.HOLD),
        ("OFFBOARD", S.HOLD),
    ):
        sm = FlightStateMachine()
        tr = sm.adopt(Observation(armed=True, in_air=True, flight_mode=mode))
        assert tr is not None and sm.state == want
    ground = FlightStateMachine()
    assert ground.adopt(Observation(armed=False, in_air=False, flight_mode="HOLD")) is None
    assert ground.state == S.IDLE
