"""The pure control tick: formation plans, slots, bystanders, the altitude loop."""

from __future__ import annotations

import numpy as np
import pytest

import cvpf
from agent.controller import (
    VZ_MAX,
    FormationPlan,
    FormationPlanError,
    altitude_rate,
    capped,
    centroid,
    control_step,
)
from agent.neighbours import NeighbourState, NeighbourTable
from cvpf import CvpfParams

P = CvpfParams()


def nbrs(*reports: tuple[int, float, float], now: float = 100.0):
    tab = NeighbourTable(own_id=1, timeout_s=1.5)
    for vid, x, y in reports:
        tab.update(NeighbourState(vid=vid, t=now, x=x, y=y, z=5.0, vx=0.0, vy=0.0))
    return tab.select(now, (0.0, 0.0), P.comm_range)


def test_plan_offsets_follow_cvpf_and_slots() -> None:
    plan = FormationPlan.build("line", 8.0, 0.0, {3: 0, 1: 1, 2: 2})
    ref = cvpf.formation_offsets("line", 3, 8.0, 0.0)
    for vid, slot in ((3, 0), (1, 1), (2, 2)):
        off = plan.offset_of(vid)
        assert off is not None and np.allclose(off, ref[slot])
    assert plan.offset_of(7) is None
    by_id = FormationPlan.by_id("triangle", 6.0, 90.0, (5, 2, 9))
    assert dict(by_id.slots) == {2: 0, 5: 1, 9: 2}


@pytest.mark.parametrize(
    "slots, match",
    [
        ({}, "no slots"),
        ({1: 0, 2: 2}, "0..1"),
        ({1: 0, 2: 0}, "0..1|share"),
    ],
)
def test_plan_rejects_bad_slots(slots: dict[int, int], match: str) -> None:
    with pytest.raises(FormationPlanError, match=match):
        FormationPlan.build("line", 8.0, 0.0, slots)


def test_plan_rejects_unknown_shape() -> None:
    with pytest.raises(FormationPlanError, match="unknown formation"):
        FormationPlan.build("blob", 8.0, 0.0, {1: 0})


def test_in_slot_and_level_means_no_command() -> None:
    plan = FormationPlan.build("line", 8.0, 0.0, {1: 0, 2: 1})
    ns = nbrs((2, 8.0, 0.0))
    out = control_step(
        1, np.array([0.0, 0.0]), np.zeros(2), 5.0, 5.0, plan, ns, (4.0, 0.0), np.zeros(2), 0.05, P
    )
    assert np.allclose(out.cmd, 0.0, atol=1e-6)
    assert out.slot == pytest.approx((0.0, 0.0)) and out.members == (2,)
    assert out.offset == pytest.approx((-4.0, 0.0))


def test_off_slot_steers_toward_it_rate_limited() -> None:
    plan = FormationPlan.build("line", 8.0, 0.0, {1: 0, 2: 1})
    ns = nbrs((2, 8.0, 0.0))
    out = control_step(
        1, np.array([0.0, 0.0]), np.zeros(2), 5.0, 5.0, plan, ns, (4.0, 20.0), np.zeros(2), 0.05, P
    )
    assert out.cmd[1] > 0  # slot is north
    assert np.hypot(out.cmd[0], out.cmd[1]) <= P.a_max * 0.05 + 1e-9  # from rest: one step


def test_bystanders_only_push_away() -> None:
    plan = FormationPlan.build("line", 8.0, 0.0, {1: 0})  # vehicle 3 is not in the formation
    ns = nbrs((3, 2.0, 0.0))
    out = control_step(
        1, np.array([0.0, 0.0]), np.zeros(2), 5.0, 5.0, plan, ns, (0.0, 0.0), np.zeros(2), 0.05, P
    )
    assert out.bystanders == (3,) and out.members == ()
    assert out.cmd[0] < 0  # pushed west, away from the bystander east of it
    assert np.hypot(out.cmd[0], out.cmd[1]) <= P.v_limit + 1e-9
    far = control_step(
        1,
        np.array([0.0, 0.0]),
        np.zeros(2),
        5.0,
        5.0,
        plan,
        nbrs((3, 20.0, 0.0)),
        (0.0, 0.0),
        np.zeros(2),
        0.05,
        P,
    )
    assert np.allclose(far.cmd[:2], 0.0)  # beyond d_rep: no pull towards it


def test_own_id_must_have_a_slot() -> None:
    plan = FormationPlan.build("line", 8.0, 0.0, {2: 0})
    with pytest.raises(FormationPlanError, match="no slot"):
        control_step(
            1, np.zeros(2), np.zeros(2), 5.0, 5.0, plan, nbrs(), (0.0, 0.0), np.zeros(2), 0.05, P
        )


def test_altitude_loop_and_centroid_and_speed_cap() -> None:
    assert altitude_rate(5.0, 5.0) == 0.0
    assert altitude_rate(0.0, 50.0) == VZ_MAX and altitude_rate(50.0, 0.0) == -VZ_MAX
    assert 0 < altitude_rate(4.5, 5.0) < VZ_MAX
    assert centroid(np.array([0.0, 0.0]), nbrs((2, 6.0, 3.0), (3, 0.0, 3.0))) == (2.0, 2.0)
    # capped is cached by value: an equal CvpfParams of an earlier test may come back
    assert capped(P, None) == P and capped(P, 10.0) == P
    assert capped(P, 1.5).v_limit == 1.5
