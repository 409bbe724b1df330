"""Closed loop on the point-mass swarm: formations reached, changed, no collision; delay.

Vehicles follow the commanded velocity with a 0.5 s lag and a_max = 5 m/s^2; states are
broadcast at 10 Hz and arrive 0.1 s late unless stated; the law runs at 20 Hz.
"""

from __future__ import annotations

import numpy as np
import pytest

from cvpf import CvpfParams, formation_error, formation_offsets
from cvpf.pointmass import (
    Phase,
    PointMassSwarm,
    RunResult,
    fly_shapes,
    min_separation,
    random_start,
    run,
    settling_time,
    threshold_for,
)

P = CvpfParams()


def fly(
    swarm: PointMassSwarm,
    shapes: list[str],
    each: float,
    params: CvpfParams = P,
    spacing: float = 8.0,
    target: np.ndarray | None = None,
) -> list[RunResult]:
    return fly_shapes(swarm, shapes, each, params, spacing, target)


def steady_error(r: RunResult, last: float = 5.0) -> tuple[float, float]:
    """(settling time, RMS e_F over the last `last` s) of one formation phase.

    docs/metrics.md's settling band is 5 % of the diameter (3.6 m for 50 vehicles), too wide to
    judge "steady": the steady value is taken once the motion has died out.
    """
    e = formation_error(r.p, r.offsets)
    ts = settling_time(r.t, e, r.t[0], threshold_for(r.offsets[0]))
    assert np.isfinite(ts), f"formation never settled; final e_F {e[-1]:.2f} m"
    tail = r.t >= r.t[-1] - last
    return ts, float(np.sqrt(np.mean(e[tail] ** 2)))


@pytest.mark.parametrize(
    ("n", "shapes", "each"),
    [
        (3, ["line", "triangle"], 30.0),
        (10, ["triangle", "line"], 40.0),
        (50, ["triangle", "grid"], 50.0),
    ],
)
def test_random_starts_reach_formation(n: int, shapes: list[str], each: float) -> None:
    swarm = PointMassSwarm(random_start(n, seed=n), delay=0.1)
    results = fly(swarm, shapes, each)
    for r in results:
        ts, steady = steady_error(r)
        assert steady < 0.3, (n, ts, steady)
        assert formation_error(r.p[-1:], r.offsets[-1:])[0] < 0.05
    assert min_separation(np.concatenate([r.p for r in results])) >= P.r_coll


def test_repeated_line_triangle_changes_never_collide() -> None:
    swarm = PointMassSwarm(formation_offsets("line", 3, 8.0), delay=0.1)
    results = fly(swarm, ["triangle", "line"] * 3, 15.0, target=np.zeros(2))
    for r in results:
        _, steady = steady_error(r)
        assert steady < 0.3
    dmin = min_separation(np.concatenate([r.p for r in results]))
    assert dmin >= P.r_coll and dmin > 6.0  # assignment keeps paths apart


def test_five_vehicle_changes_with_tight_spacing() -> None:
    swarm = PointMassSwarm(formation_offsets("line", 5, 6.0), delay=0.1)
    par = P.with_overrides(d_rep=4.8)
    results = fly(swarm, ["wedge", "triangle", "circle", "line"], 20.0, par, spacing=6.0)
    assert min_separation(np.concatenate([r.p for r in results])) >= P.r_coll


def head_on(params: CvpfParams, miss: float) -> float:
    """Two vehicles swap ends on a 60 m head-on course; return their closest approach."""
    swarm = PointMassSwarm(np.array([[-30.0, 0.0], [30.0, miss]]), delay=0.1)
    off = np.array([[30.0, 0.0], [-30.0, 0.0]])  # each one's slot is the other's start
    r = run(swarm, params, [Phase(0.0, off, np.zeros(2))], 40.0)
    return min_separation(r.p)


@pytest.mark.parametrize("miss", [0.0, 0.5, 2.0])
def test_printed_form_collides_head_on(miss: float) -> None:
    assert head_on(P.with_overrides(potential="printed"), miss) < P.r_coll


@pytest.mark.parametrize("miss", [0.0, 0.5, 2.0])
def test_default_form_avoids_head_on(miss: float) -> None:
    assert head_on(P, miss) >= P.r_coll


def test_no_look_ahead_is_too_late() -> None:
    # Why t_look exists: the present-distance potential starts braking too late at 6 m/s.
    assert head_on(P.with_overrides(t_look=0.0), 0.5) < P.r_coll


def edge_oscillation(r: RunResult, after: float) -> float:
    """RMS of (d_ij - d_ij*) over formation edges after `after` s (docs/metrics.md)."""
    sel = r.t >= after
    p, o = r.p[sel], r.offsets[0]
    a, b = np.triu_indices(len(o), 1)
    d = np.hypot(*(p[:, a] - p[:, b]).transpose(2, 0, 1))
    dstar = np.hypot(*(o[a] - o[b]).T)
    return float(np.sqrt(np.mean((d - dstar) ** 2)))


@pytest.mark.parametrize("shape", ["line", "triangle"])
def test_delay_aware_stable_where_paper_oscillates(shape: str) -> None:
    off = formation_offsets(shape, 3, 8.0)
    start = off + np.random.default_rng(5).normal(0.0, 2.0, off.shape)
    ok = run(PointMassSwarm(start, delay=0.6), P, [Phase(0.0, off, np.zeros(2))], 60.0)
    paper = P.with_overrides(normalise=False, delay_aware=False)
    bad = run(PointMassSwarm(start, delay=0.6), paper, [Phase(0.0, off, np.zeros(2))], 60.0)
    e_ok, e_bad = formation_error(ok.p, ok.offsets), formation_error(bad.p, bad.offsets)
    late = ok.t >= 30.0
    assert np.sqrt(np.mean(e_ok[late] ** 2)) < 0.05
    assert edge_oscillation(ok, 30.0) < 0.05
    assert np.sqrt(np.mean(e_bad[late] ** 2)) > 0.3  # sustained oscillation, not settling
    assert edge_oscillation(bad, 30.0) > 0.3
    spread = np.hypot(*(bad.v[late] - bad.v[late].mean(axis=1, keepdims=True)).transpose(2, 0, 1))
    assert np.sqrt(np.mean(spread**2)) > 0.5  # velocity consensus error stays large
    # the same paper law with little delay settles: the delay is the cause
    calm = run(PointMassSwarm(start, delay=0.1), paper, [Phase(0.0, off, np.zeros(2))], 60.0)
    e_calm = formation_error(calm.p, calm.offsets)
    assert np.sqrt(np.mean(e_calm[calm.t >= 30.0] ** 2)) < 0.05
