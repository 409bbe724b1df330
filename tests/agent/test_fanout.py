"""Relevance-limited state fan-out (agent/fanout.py): near peers every tick, far ones by
time to contact, and nobody comes within range on a stale report."""

from __future__ import annotations

import math

import pytest

from agent.fanout import FanoutPlanner

ROSTER = {v: ("127.0.0.1", 15560 + v) for v in range(2, 6)}


def planner(**kw: float) -> FanoutPlanner:
    return FanoutPlanner(ROSTER, comm_range=20.0, closing_speed=6.0, state_period_s=0.1, **kw)


def sends(p: FanoutPlanner, vid: int, seconds: float, own=(0.0, 0.0)) -> int:  # type: ignore[no-untyped-def]
    n = 0
    for k in range(round(seconds / 0.1)):
        n += ROSTER[vid] in p.due(k * 0.1, own)
    return n


def test_rates_follow_the_distance_outside_the_range() -> None:
    p = planner()
    p.heard(2, 10.0, 0.0)  # inside R: every tick
    p.heard(3, 50.0, 0.0)  # 30 m outside: every 5 s (capped)
    p.heard(4, 32.0, 0.0)  # 12 m outside: every 2 s
    # vehicle 5 never heard from: every second
    assert sends(p, 2, 10.0) == 100
    assert sends(planner_with(p), 3, 10.0) == 2
    assert sends(planner_with(p), 4, 10.0) == 5
    assert sends(planner_with(p), 5, 10.0) == 10
    assert p.period(20.5) == 0.1 and p.period(32.0) == pytest.approx(2.0)
    assert p.period(200.0) == 5.0 and p.period(math.nan) == 0.1


def planner_with(src: FanoutPlanner) -> FanoutPlanner:
    p = planner()
    for vid, (x, y) in src._pos.items():
        p.heard(vid, x, y)
    return p


def test_no_own_position_sends_to_everyone_at_the_unknown_rate() -> None:
    p = planner()
    for v in ROSTER:
        p.heard(v, 1.0, 0.0)
    assert sends(p, 2, 10.0, own=None) == 10  # type: ignore[arg-type]


def test_an_approaching_vehicle_is_never_in_range_on_a_stale_report() -> None:
    """Two vehicles closing at the full closing speed from 200 m: whenever they are within R
    of each other, the receiver's newest report from the sender is at most ~one tick old."""
    p = FanoutPlanner({2: ("h", 1)}, comm_range=20.0, closing_speed=6.0, state_period_s=0.1)
    last_sent = -math.inf
    n = 0
    for k in range(400):
        t = k * 0.1
        d = 200.0 - 6.0 * t
        p.heard(2, d, 0.0)  # the peer's own reports tell us where it is
        if p.due(t, (0.0, 0.0)):
            last_sent, n = t, n + 1
        if abs(d) < 20.0:
            assert t - last_sent <= 0.1 + 1e-9, (t, d, last_sent)
    assert n < 150  # of 400 ticks: far away it was sent rarely


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError):
        FanoutPlanner(ROSTER, comm_range=0.0, closing_speed=6.0, state_period_s=0.1)
