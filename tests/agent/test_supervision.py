"""Supervision alone: when each failsafe fires, with which action, and how they escalate.

agent/supervision.py is pure: a snapshot, the monotonic time, the agent config, the flight
state and what supervision remembers go in; the memory to keep and the actions come out. The
escalation itself (a failsafe never weakens what runs) is the state machine's, so the order
tests feed the actions to a real FlightStateMachine.
"""

from __future__ import annotations

import dataclasses
import math

import pytest

from agent.snapshot import Snapshot
from agent.states import Action, FlightState, FlightStateMachine
from agent.supervision import (
    ADOPT_WAIT_S,
    LAND_REASSERT_S,
    OFFBOARD_CONFIRM_S,
    REFUSED_NOTE_S,
    ClearFailsafe,
    Failsafe,
    LandNow,
    Memory,
    Note,
    Observe,
    Reassert,
    RefusedNotes,
    Supervision,
    SupervisionAction,
    autopilot_failsafe,
    gcs_loss,
    loop_stall,
    stall_watched,
    supervise,
    takeoff_reached,
)
from agent.watchdog import GcsLossLevel, GcsLossWatchdog
from swarmconfig import AgentConfig
from swarmlink import DropReason, LinkStats
from tests.agent.snapshots import flying

S = FlightState
CFG = AgentConfig()  # T1 3 s, T2 15 s, autopilot 3 s, position 1 s, battery 0.20 -> return
NOW = 100.0


def snap(**kw: object) -> Snapshot:
    """A healthy, flying, fresh snapshot at NOW; keywords change single fields."""
    return flying(NOW, **kw)


def adopted(**kw: object) -> Memory:
    return dataclasses.replace(Memory(started_t=0.0, adopted=True), **kw)  # type: ignore[arg-type]


def look(
    state: FlightState,
    s: Snapshot,
    memory: Memory | None = None,
    now: float = NOW,
    cfg: AgentConfig = CFG,
) -> Supervision:
    return supervise(s, now, cfg, state, memory or adopted(), takeoff_alt=10.0)


def failsafes(actions: tuple[SupervisionAction, ...]) -> list[tuple[str, str]]:
    return [(a.reason, a.action) for a in actions if isinstance(a, Failsafe)]


def carry_out(sm: FlightStateMachine, actions: tuple[SupervisionAction, ...]) -> None:
    """What the daemon does with the actions that touch the state machine."""
    for a in actions:
        if isinstance(a, Observe):
            if a.adopt:
                sm.adopt(a.obs)
            sm.observe(a.obs)
        elif isinstance(a, Failsafe):
            sm.failsafe(a.reason, a.action)


def test_nothing_happens_on_a_healthy_snapshot() -> None:
    out = look(S.FORMATION, snap(flight_mode="OFFBOARD"))
    assert failsafes(out.actions) == []
    assert [type(a) for a in out.actions] == [Observe]
    assert out.memory == adopted(last_mode="OFFBOARD")


# -- autopilot link ------------------------------------------------------------------------
def test_autopilot_silence_holds_once_and_stops_looking() -> None:
    silent = snap(last_heard_t=NOW - CFG.autopilot_timeout_s - 0.1)
    out = look(S.FORMATION, silent)
    assert list(out.actions) == [Failsafe("autopilot_lost", "hold")]  # nothing observed
    assert out.memory.autopilot_lost
    again = look(S.HOLD, silent, out.memory, now=NOW + 1)
    assert again.actions == ()  # latched: once per loss


def test_autopilot_silence_just_under_the_limit_is_not_a_loss() -> None:
    out = look(S.FORMATION, snap(last_heard_t=NOW - CFG.autopilot_timeout_s + 0.05))
    assert failsafes(out.actions) == [] and not out.memory.autopilot_lost


def test_autopilot_never_heard_is_lost_but_only_airborne_states_act() -> None:
    out = look(S.IDLE, snap(last_heard_t=math.nan, armed=False, in_air=False))
    assert out.memory.autopilot_lost and out.actions == ()


@pytest.mark.parametrize(
    "state, again",
    [
        (S.HOLD, Action.HOLD),
        (S.LANDING, Action.LAND),
        (S.RETURNING, Action.RETURN),
        (S.FORMATION, None),
    ],
)
def test_autopilot_back_reasserts_the_running_action(
    state: FlightState, again: Action | None
) -> None:
    out = look(state, snap(), adopted(autopilot_lost=True))
    assert not out.memory.autopilot_lost
    assert out.actions[0] == Note("autopilot link back")
    assert [a.action for a in out.actions if isinstance(a, Reassert)] == ([again] if again else [])


# -- observations and adoption -------------------------------------------------------------
def test_adoption_waits_for_a_known_mode_then_adopts_once() -> None:
    m = Memory(started_t=NOW - 1.0)
    out = look(S.IDLE, snap(flight_mode="UNKNOWN"), m)
    assert out.actions == () and not out.memory.adopted
    t = NOW - 1.0 + ADOPT_WAIT_S + 0.1  # waited long enough: judge what is known
    late = look(S.IDLE, snap(flight_mode="UNKNOWN", last_heard_t=t, position_t=t), m, now=t)
    assert late.memory.adopted
    assert [(type(a), getattr(a, "adopt", None)) for a in late.actions] == [(Observe, True)]
    assert [type(a) for a in look(S.HOLD, snap(), late.memory).actions] == [Observe]  # once
    sm = FlightStateMachine()
    carry_out(sm, look(S.IDLE, snap(flight_mode="LAND"), m).actions)
    assert sm.state == S.LANDING  # started over a landing vehicle: follows it, commands nothing
    assert all(isinstance(a, Observe) for a in look(S.IDLE, snap(flight_mode="LAND"), m).actions)


def test_takeoff_reached_by_altitude_or_by_px4_leaving_takeoff_for_hold() -> None:
    assert takeoff_reached(snap(rel_alt=9.0), 10.0, False)  # within 10 %
    assert not takeoff_reached(snap(rel_alt=8.9), 10.0, False)
    assert not takeoff_reached(snap(rel_alt=math.nan, flight_mode="HOLD"), 10.0, False)
    assert takeoff_reached(snap(rel_alt=math.nan, flight_mode="HOLD"), 10.0, True)
    out = look(S.TAKING_OFF, snap(flight_mode="TAKEOFF", rel_alt=2.0))
    assert out.memory.seen_takeoff_mode


# -- offboard ------------------------------------------------------------------------------
def test_offboard_never_confirmed_holds_after_the_confirm_time() -> None:
    m = adopted(offboard_t0=NOW - OFFBOARD_CONFIRM_S + 0.5)
    assert failsafes(look(S.FORMATION, snap(), m).actions) == []
    m = adopted(offboard_t0=NOW - OFFBOARD_CONFIRM_S - 0.1)
    out = look(S.FORMATION, snap(), m)
    assert failsafes(out.actions) == [("offboard_lost", "hold")] and out.memory.offboard_t0 is None


def test_offboard_dropped_after_being_seen_holds_at_once() -> None:
    m = look(S.FORMATION, snap(flight_mode="OFFBOARD"), adopted(offboard_t0=NOW)).memory
    assert m.offboard_seen
    out = look(S.FORMATION, snap(flight_mode="POSCTL"), m, now=NOW + 0.1)
    assert failsafes(out.actions) == [("offboard_lost", "hold")]


def test_offboard_dropped_into_px4_s_own_hold_is_followed_without_a_command() -> None:
    """Real PX4 answers a geofence breach with "Failsafe activated: entering Hold for 5
    seconds", then lands: a Hold from the agent in those seconds counted as an operator taking
    over and PX4 never landed (seen on PX4 v1.16). Out of offboard into anything else, the
    agent sends its Hold."""
    m = look(S.FORMATION, snap(flight_mode="OFFBOARD"), adopted(offboard_t0=NOW)).memory
    held = look(S.FORMATION, snap(flight_mode="HOLD"), m, now=NOW + 0.1).actions
    assert [a for a in held if isinstance(a, Failsafe)] == [
        Failsafe("offboard_lost", "hold", send=False)
    ]
    other = look(S.FORMATION, snap(flight_mode="POSCTL"), m, now=NOW + 0.1).actions
    assert [a for a in other if isinstance(a, Failsafe)] == [Failsafe("offboard_lost", "hold")]


# -- the autopilot's own failsafe ---------------------------------------------------------
def test_a_takeoff_px4_abandons_for_land_is_followed_not_waited_for() -> None:
    """PX4 lost its baro and compass mid-takeoff and landed on its own: the agent follows it
    into landing (it used to stay in taking_off, waiting for an altitude it would never see)."""
    m = look(S.TAKING_OFF, snap(flight_mode="TAKEOFF", rel_alt=2.0), adopted()).memory
    out = look(S.TAKING_OFF, snap(flight_mode="LAND", rel_alt=2.0), m, now=NOW + 0.1)
    assert failsafes(out.actions) == [("autopilot_land", "land")]
    sm = FlightStateMachine(S.TAKING_OFF)
    carry_out(sm, out.actions)
    assert sm.state is S.LANDING


def test_px4_landing_out_of_the_formation_is_followed_not_held() -> None:
    """Out of offboard into Land is PX4's decision: follow it; offboard_lost's Hold would
    fight PX4's landing."""
    m = look(S.FORMATION, snap(flight_mode="OFFBOARD"), adopted(offboard_t0=NOW)).memory
    out = look(S.FORMATION, snap(flight_mode="LAND"), m, now=NOW + 0.1)
    assert failsafes(out.actions) == [("autopilot_land", "land")]
    assert out.memory.offboard_t0 is None
    again = look(S.LANDING, snap(flight_mode="LAND"), out.memory, now=NOW + 0.2)
    assert failsafes(again.actions) == []


@pytest.mark.parametrize(
    ("state", "mode", "expected"),
    [
        (S.HOVERING, "RETURN_TO_LAUNCH", ("autopilot_return", "return")),
        (S.HOLD, "LAND", ("autopilot_land", "land")),
        (S.RETURNING, "LAND", ("autopilot_land", "land")),
        (S.RETURNING, "RETURN_TO_LAUNCH", None),  # our own return
        (S.LANDING, "LAND", None),  # our own land
        (S.EMERGENCY_LAND, "LAND", None),
        (S.LANDING, "RETURN_TO_LAUNCH", None),  # weaker than the landing: not followed
        (S.ARMING, "LAND", None),  # on the ground still: the takeoff's own answer decides
        (S.HOLD, "POSCTL", None),
    ],
)
def test_which_autopilot_modes_are_followed(
    state: FlightState, mode: str, expected: tuple[str, str] | None
) -> None:
    got = autopilot_failsafe(mode, state)
    assert (None if got is None else (got.reason, got.action)) == expected


def test_only_an_edge_into_land_is_the_autopilot_s_decision() -> None:
    """A Land mode that stays from the last sortie (PX4 reports it until TAKEOFF) or that
    was already there at the first look is nobody's new decision."""
    first = look(S.TAKING_OFF, snap(flight_mode="LAND"), adopted())
    assert failsafes(first.actions) == [] and first.memory.last_mode == "LAND"
    again = look(S.TAKING_OFF, snap(flight_mode="LAND"), first.memory, now=NOW + 0.1)
    assert failsafes(again.actions) == []
    unknown = look(S.HOLD, snap(flight_mode="UNKNOWN"), adopted(last_mode="HOLD"))
    assert unknown.memory.last_mode == "HOLD"
    back = look(S.HOLD, snap(flight_mode="HOLD"), unknown.memory, now=NOW + 0.1)
    assert failsafes(back.actions) == []


# -- position ------------------------------------------------------------------------------
def test_position_loss_takes_the_configured_action_once_and_notes_its_return() -> None:
    cfg = dataclasses.replace(CFG, position_loss_action="land")
    stale = snap(position_t=NOW - cfg.position_timeout_s - 0.1)
    out = look(S.FORMATION, stale, cfg=cfg)
    assert failsafes(out.actions) == [("position_lost", "land")] and out.memory.position_lost
    assert failsafes(look(S.LANDING, stale, out.memory, cfg=cfg).actions) == []
    back = look(S.LANDING, snap(), out.memory, cfg=cfg)
    assert Note("own position back") in back.actions and not back.memory.position_lost


def test_no_position_on_the_ground_is_no_failsafe() -> None:
    out = look(S.IDLE, snap(position_t=math.nan, armed=False, in_air=False))
    assert failsafes(out.actions) == [] and not out.memory.position_lost


# -- battery -------------------------------------------------------------------------------
def test_battery_low_fires_once_per_sortie() -> None:
    low = snap(battery=CFG.battery_low - 0.01)
    out = look(S.FORMATION, low)
    assert failsafes(out.actions) == [("battery_low", "return")]
    assert failsafes(look(S.RETURNING, low, out.memory).actions) == []
    rearmed = out.memory.new_sortie()
    assert failsafes(look(S.HOVERING, low, rearmed).actions) == [("battery_low", "return")]


def test_battery_unknown_or_at_the_threshold_is_not_low() -> None:
    assert failsafes(look(S.FORMATION, snap(battery=-1.0)).actions) == []
    assert failsafes(look(S.FORMATION, snap(battery=CFG.battery_low)).actions) == []


# -- LAND_ALL ------------------------------------------------------------------------------
def test_land_all_reasserts_land_at_its_rate_until_the_autopilot_lands() -> None:
    m = adopted().land_sent(NOW - LAND_REASSERT_S - 0.01)
    assert LandNow() in look(S.EMERGENCY_LAND, snap(flight_mode="HOLD"), m).actions
    m = adopted().land_sent(NOW - 0.5)
    assert LandNow() not in look(S.EMERGENCY_LAND, snap(flight_mode="HOLD"), m).actions
    m = adopted().land_sent(-math.inf)
    assert LandNow() not in look(S.EMERGENCY_LAND, snap(flight_mode="LAND"), m).actions
    down = snap(flight_mode="HOLD", armed=False, in_air=False)
    assert LandNow() not in look(S.EMERGENCY_LAND, down, m).actions


# -- GCS loss and loop stall ---------------------------------------------------------------
def test_gcs_loss_t1_holds_t2_lands_and_heartbeats_clear_it() -> None:
    wd = GcsLossWatchdog(CFG.gcs_loss_hold_s, CFG.gcs_loss_land_s, 0.0)
    assert gcs_loss(wd.escalation(CFG.gcs_loss_hold_s - 0.1), S.FORMATION, "") == ()
    assert gcs_loss(wd.escalation(CFG.gcs_loss_hold_s), S.FORMATION, "") == (
        Failsafe("gcs_lost_hold", "hold"),
    )
    assert gcs_loss(wd.escalation(CFG.gcs_loss_hold_s + 1), S.HOLD, "gcs_lost_hold") == ()
    assert gcs_loss(wd.escalation(CFG.gcs_loss_land_s), S.HOLD, "gcs_lost_hold") == (
        Failsafe("gcs_lost_land", "land"),
    )
    wd.heartbeat(CFG.gcs_loss_land_s + 1)
    assert gcs_loss(wd.escalation(CFG.gcs_loss_land_s + 1), S.LANDING, "gcs_lost_land") == (
        ClearFailsafe(),
        Note("GCS heartbeats back"),
    )


def test_gcs_back_keeps_a_failsafe_that_is_not_its_own() -> None:
    assert gcs_loss(GcsLossLevel.OK, S.RETURNING, "battery_low") == (Note("GCS heartbeats back"),)


@pytest.mark.parametrize("state", [S.IDLE, S.LANDED, S.KILLED, S.EMERGENCY_LAND])
def test_gcs_loss_on_the_ground_or_emergency_landing_does_nothing(state: FlightState) -> None:
    assert gcs_loss(GcsLossLevel.HOLD, state, "") == ()
    assert gcs_loss(GcsLossLevel.LAND, state, "") == ()


def test_loop_stall_is_watched_only_in_formation_and_holds() -> None:
    assert [s for s in FlightState if stall_watched(s)] == [S.FORMATION]
    assert loop_stall() == (Failsafe("loop_stall", "hold"),)


# -- escalation order ----------------------------------------------------------------------
def test_failsafes_escalate_hold_return_land_and_never_weaken() -> None:
    """Formation flight; GCS lost (T1 hold), battery low (return), GCS still lost (T2 land),
    then position and autopilot losses (hold) and the loop stall change nothing."""
    sm = FlightStateMachine(S.FORMATION)
    m = adopted()
    wd = GcsLossWatchdog(CFG.gcs_loss_hold_s, CFG.gcs_loss_land_s, NOW)
    t = NOW + CFG.gcs_loss_hold_s
    carry_out(sm, gcs_loss(wd.escalation(t), sm.state, ""))
    assert sm.state == S.HOLD
    out = look(sm.state, snap(battery=0.1, position_t=t, last_heard_t=t), m, now=t)
    carry_out(sm, out.actions)
    assert sm.state == S.RETURNING
    t = NOW + CFG.gcs_loss_land_s
    carry_out(sm, gcs_loss(wd.escalation(t), sm.state, "battery_low"))
    assert sm.state == S.LANDING
    out = look(sm.state, snap(battery=0.1, position_t=t - 2.0, last_heard_t=t), out.memory, now=t)
    assert failsafes(out.actions) == [("position_lost", "hold")]
    carry_out(sm, out.actions)
    carry_out(sm, loop_stall())
    t += CFG.autopilot_timeout_s + 0.1
    carry_out(sm, look(sm.state, snap(last_heard_t=NOW), out.memory, now=t).actions)
    assert sm.state == S.LANDING
    assert [tr.new for tr in sm.history] == [S.HOLD, S.RETURNING, S.LANDING]


def test_battery_land_is_not_weakened_by_a_later_gcs_hold() -> None:
    cfg = dataclasses.replace(CFG, battery_action="land")
    sm = FlightStateMachine(S.FORMATION)
    carry_out(sm, look(sm.state, snap(battery=0.05), cfg=cfg).actions)
    assert sm.state == S.LANDING
    carry_out(sm, gcs_loss(GcsLossLevel.HOLD, sm.state, "battery_low"))
    assert sm.state == S.LANDING


def test_failsafes_judge_the_state_after_the_observation() -> None:
    """A landed-and-disarmed observation in the same look means no battery failsafe."""
    down = snap(armed=False, in_air=False, battery=0.05, flight_mode="HOLD")
    out = look(S.LANDING, down)
    assert failsafes(out.actions) == []
    sm = FlightStateMachine(S.LANDING)
    carry_out(sm, out.actions)
    assert sm.state == S.LANDED


# ------------------------------------------------------------------------ refused datagrams
def refused(stats: LinkStats, sender: int, n: int) -> None:
    """The link refused `n` more datagrams from `sender` (as LinkEndpoint counts them)."""
    stats.drops[DropReason.UNAUTHORIZED] += n
    stats.peer(sender).unauthorized += n


def test_refused_nodes_are_named_at_most_every_period_and_only_when_new() -> None:
    notes = RefusedNotes({255, 200})
    stats = LinkStats()
    assert notes.note(NOW, stats) is None  # nothing refused yet
    refused(stats, 9, 3)
    refused(stats, 2, 1)
    first = notes.note(NOW, stats)
    assert first is not None
    assert "node 2: 1, node 9: 3" in first and "GCS id(s) 200,255 only" in first
    refused(stats, 9, 2)
    assert notes.note(NOW + REFUSED_NOTE_S - 0.01, stats) is None  # too soon after the last
    later = notes.note(NOW + REFUSED_NOTE_S, stats)
    assert later is not None and "node 9: 5" in later and "node 2" not in later  # only the new
    assert notes.note(NOW + 3 * REFUSED_NOTE_S, stats) is None  # nothing new since


def test_refused_counts_without_a_new_node_count_name_nobody() -> None:
    """Unauthorized drops with no peer count above the noted one (e.g. a peer entry reset)
    give no note, and they do not hold back the next real one."""
    notes = RefusedNotes({255})
    stats = LinkStats()
    stats.drops[DropReason.UNAUTHORIZED] += 4  # counted, but no peer has a new count
    assert notes.note(NOW, stats) is None
    refused(stats, 7, 1)
    out = notes.note(NOW + 0.1, stats)
    assert out is not None and "node 7: 1" in out
