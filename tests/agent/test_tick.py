"""The control tick's own-state assembly and setpoint, alone (agent/tick.py: no clock, no I/O).

What the daemon's control task flies each tick: the own state from a snapshot (stale or
missing positions give none), the velocity bias added to it, and in formation flight the CVPF
setpoint (standstill without an own position, the centroid as target when none was given,
the bias taken off what is sent); outside formation flight nothing is sent.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from agent.commands import Motion
from agent.controller import FormationPlan, FormationPlanError, capped, control_step
from agent.frames import SwarmFrame
from agent.neighbours import NeighbourSet, NeighbourState, NeighbourTable
from agent.outbound import LastStep, Own
from agent.snapshot import Snapshot
from agent.states import FlightState
from agent.tick import MIN_DT_S, ControlState, formation_tick, own_from
from agent.velocity_bias import VelocityBiasObserver
from cvpf import CvpfParams
from tests.agent.snapshots import flying

FRAME = SwarmFrame(47.397742, 8.545594, 488.0)
P = CvpfParams()
NOW = 100.0  # monotonic
WALL = 1_000_000.0  # time.time() at NOW
TIMEOUT = 1.0
PLAN = FormationPlan.by_id("line", 8.0, 0.0, (1, 2, 3))
S = FlightState


def snap_at(x: float, y: float, z: float, *, t: float = NOW, vel_ned=(0.0, 0.0, 0.0)) -> Snapshot:
    """A flying snapshot at ENU (x, y, z) of FRAME, sampled at monotonic time `t`."""
    lat, lon, alt = FRAME.enu_to_geodetic(x, y, z)
    return flying(t, lat=lat, lon=lon, alt_amsl=alt, rel_alt=z, vel_ned=vel_ned)


def neighbours(*reports: tuple[int, float, float]) -> NeighbourSet:
    tab = NeighbourTable(own_id=1, timeout_s=1.5)
    for vid, x, y in reports:
        tab.update(NeighbourState(vid=vid, t=WALL, x=x, y=y, z=10.0, vx=0.0, vy=0.0))
    return tab.select(WALL, (0.0, 0.0), P.comm_range)


def motion(**kw: object) -> Motion:
    base = Motion(plan=PLAN, target=(0.0, 0.0), speed_cap=None, z_target=10.0, takeoff_alt=10.0)
    return dataclasses.replace(base, **kw)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------- own state
def test_own_state_is_the_snapshot_in_the_swarm_frame() -> None:
    s = snap_at(3.0, -4.0, 12.0, t=NOW - 0.25, vel_ned=(1.0, 2.0, -0.5))
    own = own_from(s, NOW, WALL, FRAME, TIMEOUT)
    assert own is not None
    assert (own.x, own.y, own.z) == pytest.approx((3.0, -4.0, 12.0), abs=1e-6)
    assert (own.vx, own.vy, own.vz) == (2.0, 1.0, 0.5)  # NED north, east, down -> ENU
    assert own.wall_t == WALL - 0.25  # the sample's own time, on the shared clock
    assert own.bias == (0.0, 0.0)


@pytest.mark.parametrize(
    "change",
    [
        {"position_t": NOW - TIMEOUT - 0.01},  # stale
        {"position_t": math.nan},  # never had one
        {"lat": math.nan},
        {"alt_amsl": math.inf},
    ],
)
def test_a_stale_or_missing_position_gives_no_own_state(change: dict[str, float]) -> None:
    s = dataclasses.replace(snap_at(0.0, 0.0, 10.0), **change)  # type: ignore[arg-type]
    assert own_from(s, NOW, WALL, FRAME, TIMEOUT) is None
    # ... and exactly at the timeout it is still fresh
    fresh = snap_at(0.0, 0.0, 10.0, t=NOW - TIMEOUT)
    assert own_from(fresh, NOW, WALL, FRAME, TIMEOUT) is not None


def test_the_velocity_bias_is_added_to_the_own_velocity() -> None:
    """The position moves east at 0.4 m/s while the autopilot reports standstill: after a
    few seconds of samples the own velocity is the bias, and the bias is reported with it."""
    c = ControlState(motion(), P, VelocityBiasObserver(2.0, 1.0))
    own = None
    for k in range(120):  # 6 s at 20 Hz
        t = NOW + k * 0.05
        s = snap_at(0.4 * k * 0.05, 0.0, 10.0, t=t)
        own = c.own_now(s, t, WALL, FRAME, TIMEOUT)
        again = c.own_now(s, t, WALL, FRAME, TIMEOUT)  # the same sample again: same state
        assert again == own
    assert own is not None
    assert own.bias[0] == pytest.approx(0.4, abs=0.01) and own.bias[1] == pytest.approx(
        0.0, abs=1e-6
    )
    assert own.vx == pytest.approx(own.bias[0]) and own.vy == pytest.approx(own.bias[1])
    off = ControlState(motion(), P, VelocityBiasObserver(0.0, 1.0))  # bandwidth 0: off
    plain = off.own_now(snap_at(0.0, 0.0, 10.0), NOW, WALL, FRAME, TIMEOUT)
    assert plain is not None and plain.bias == (0.0, 0.0)


def test_entering_the_formation_keeps_the_heading_and_starts_from_standstill() -> None:
    c = ControlState(motion(), P, VelocityBiasObserver(0.0, 1.0), prev_cmd=np.array([1.0, 2.0]))
    c.entered_formation(135.0)
    assert c.yaw_deg == 135.0 and c.prev_cmd.tolist() == [0.0, 0.0]
    c.entered_formation(math.nan)  # no heading known yet: north
    assert c.yaw_deg == 0.0


# ---------------------------------------------------------------------------------- setpoint
OWN = Own(-8.0, 0.0, 9.0, 0.0, 0.0, 0.0, WALL)


@pytest.mark.parametrize("state", [s for s in FlightState if s != FlightState.FORMATION])
def test_outside_formation_flight_nothing_is_sent(state: FlightState) -> None:
    prev = np.array([0.5, 0.5])
    out = formation_tick(1, state, motion(), OWN, neighbours(), prev, 0.05, P)
    assert out.setpoint is None and out.step == LastStep() and out.note == ""
    assert out.prev_cmd is prev and out.motion == motion()


def test_formation_flight_without_a_plan_sends_nothing() -> None:
    out = formation_tick(1, S.FORMATION, motion(plan=None), OWN, neighbours(), np.zeros(2), 0.05, P)
    assert out.setpoint is None and out.step == LastStep()


def test_in_formation_the_setpoint_is_the_law_of_agent_controller() -> None:
    nb = neighbours((2, 0.0, 1.0), (3, 8.0, 0.0))
    prev = np.array([0.2, 0.0])
    m = motion(speed_cap=0.5)
    out = formation_tick(1, S.FORMATION, m, OWN, nb, prev, 0.05, P)
    ref = control_step(
        1,
        np.array([OWN.x, OWN.y]),
        np.array([OWN.vx, OWN.vy]),
        OWN.z,
        m.z_target,
        PLAN,
        nb,
        (0.0, 0.0),
        prev,
        0.05,
        capped(P, 0.5),
    )
    assert out.setpoint == ref.cmd
    assert out.step == LastStep(ref.cmd, ref.slot, ref.offset, ref.members)
    assert out.prev_cmd.tolist() == list(ref.cmd[:2])
    assert out.motion == m and out.note == ""
    assert math.hypot(*ref.cmd[:2]) <= 0.5 + 1e-9  # the GOTO speed cap reached the law
    assert ref.cmd[2] > 0.0  # 1 m low: climbs


def test_a_zero_tick_length_is_given_to_the_law_as_the_minimum() -> None:
    nb = neighbours((2, 0.0, 0.0))
    prev = np.zeros(2)
    out = formation_tick(1, S.FORMATION, motion(), OWN, nb, prev, 0.0, P)
    ref = control_step(
        1, np.array([-8.0, 0.0]), np.zeros(2), 9.0, 10.0, PLAN, nb, (0.0, 0.0), prev, MIN_DT_S, P
    )
    assert out.setpoint == ref.cmd


def test_without_an_own_position_the_formation_stands_still() -> None:
    out = formation_tick(1, S.FORMATION, motion(), None, None, np.array([1.0, -1.0]), 0.05, P)
    assert out.setpoint == (0.0, 0.0, 0.0)
    assert out.step == LastStep(cmd=(0.0, 0.0, 0.0))
    assert out.prev_cmd.tolist() == [0.0, 0.0]


def test_without_a_target_the_centroid_becomes_the_target_once() -> None:
    nb = neighbours((2, 0.0, 0.0), (3, 8.0, 3.0))
    out = formation_tick(1, S.FORMATION, motion(target=None), OWN, nb, np.zeros(2), 0.05, P)
    assert out.motion.target == pytest.approx((0.0, 1.0))  # (-8+0+8)/3, (0+0+3)/3
    assert out.note == "target from the centroid (0.00, 1.00)"
    assert out.setpoint is not None and out.step.slot == pytest.approx((-8.0, 1.0))
    again = formation_tick(1, S.FORMATION, out.motion, OWN, nb, out.prev_cmd, 0.05, P)
    assert again.note == "" and again.motion.target == out.motion.target


def test_the_bias_is_taken_off_what_is_sent() -> None:
    """The law flies the biased velocity; the autopilot is asked for what its estimate
    misses: the law's command minus the bias (and the log's cmd is what was sent)."""
    nb = neighbours((2, 0.0, 1.0))
    biased = dataclasses.replace(OWN, vx=0.3, vy=-0.1, bias=(0.3, -0.1))
    prev = np.zeros(2)
    out = formation_tick(1, S.FORMATION, motion(), biased, nb, prev, 0.05, P)
    law = control_step(
        1,
        np.array([-8.0, 0.0]),
        np.array([0.3, -0.1]),
        9.0,
        10.0,
        PLAN,
        nb,
        (0.0, 0.0),
        prev,
        0.05,
        P,
    )
    assert out.setpoint == pytest.approx((law.cmd[0] - 0.3, law.cmd[1] + 0.1, law.cmd[2]))
    assert out.step.cmd == out.setpoint
    assert out.prev_cmd.tolist() == list(law.cmd[:2])  # the law's own command, unbiased


def test_a_plan_without_this_vehicle_fails_the_tick() -> None:
    plan = FormationPlan.by_id("line", 8.0, 0.0, (2, 3))
    with pytest.raises(FormationPlanError, match="no slot"):
        formation_tick(1, S.FORMATION, motion(plan=plan), OWN, neighbours(), np.zeros(2), 0.05, P)
