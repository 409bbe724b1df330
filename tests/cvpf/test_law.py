"""Each equation against hand-computed values, plus hypothesis properties of the law."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from cvpf import (
    CvpfInputError,
    CvpfParams,
    formation_term,
    neighbour_pairs,
    pair_potential,
    potential_force,
    swarm_step,
    target_velocity,
    vehicle_step,
)

P = CvpfParams()


# ------------------------------------------------------------------ eq. 1
def test_neighbour_set_strict_range() -> None:
    p = np.array([[0.0, 0.0], [50.0, 0.0], [49.999, 0.0], [0.0, 30.0]])
    # |p0 - p1| = R exactly is out; (1, 3) and (2, 3) are 58 m apart
    for method in ("dense", "kdtree"):
        assert neighbour_pairs(p, 50.0, method).tolist() == [[0, 2], [0, 3], [1, 2]]


def test_dense_and_kdtree_agree() -> None:
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 300, (400, 2))
    p[1] = p[0] + [20.0, 0.0]  # exactly at R
    a = neighbour_pairs(p, 20.0, "dense")
    b = neighbour_pairs(p, 20.0, "kdtree")
    assert np.array_equal(a, b) and len(a) > 100
    assert [0, 1] not in a.tolist()


# ------------------------------------------------------------------ eq. 7
def test_printed_potential_is_attractive_everywhere() -> None:
    pr = CvpfParams(potential="printed")
    d = np.array([0.5, 1.0, 3.0, 10.0, 40.0])
    f = potential_force(np.zeros((5, 2)), np.stack((d, 0 * d), 1), pr)
    # U' = 2 alpha/(d+delta) - beta/(d+delta)^2 > 0: pulls i towards j at every d
    want = 2 * 10 / (d + 150) - 0.1 / (d + 150) ** 2
    np.testing.assert_allclose(f[:, 0], want, rtol=1e-12)
    assert np.all(f[:, 0] > 0.1)  # 0.13 m/s^2 near d = 0, 0.105 at 40 m
    u = pair_potential(d, pr)
    np.testing.assert_allclose(u, 10 * np.log((d + 150) ** 2) + 0.1 / (d + 150))
    assert pair_potential(60.0, pr) == pytest.approx(pair_potential(50.0, pr))


def test_s1_equilibrium_and_stiffness() -> None:
    s1 = CvpfParams(potential="s1", comm_range=100.0)
    dstar = math.sqrt(150 - 0.1)  # 12.24 m
    assert dstar == pytest.approx(12.2434, abs=1e-4)
    f = potential_force(np.zeros(2), np.array([dstar, 0.0]), s1)
    assert abs(f[0]) < 1e-12
    # at d = 1: phi*d = 2*10*(1.1 - 150)/1.1^2 = -2461 (repulsive)
    f1 = potential_force(np.zeros(2), np.array([1.0, 0.0]), s1)
    assert f1[0] == pytest.approx(2 * 10 * (1.1 - 150) / 1.1**2) == pytest.approx(-2461.2, abs=0.1)
    # attractive beyond d*
    assert potential_force(np.zeros(2), np.array([20.0, 0.0]), s1)[0] > 0


def test_repulsive_only_and_fade() -> None:
    f = potential_force(np.zeros((3, 2)), np.array([[3.0, 0], [6.0, 0], [10.0, 0]]), P)
    c = 36.1
    assert f[0, 0] == pytest.approx(2 * 10 * (9.1 - c) / 9.1**2 * 3.0)
    assert f[1, 0] == 0.0 and f[2, 0] == 0.0
    s1 = CvpfParams(potential="s1", comm_range=100.0)
    full = 2 * 10 * (95**2 + 0.1 - 150) / (95**2 + 0.1) ** 2 * 95
    f95 = potential_force(np.zeros(2), np.array([95.0, 0.0]), s1)[0]
    assert f95 == pytest.approx(0.5 * full)  # halfway through the 10 % fade
    assert potential_force(np.zeros(2), np.array([100.0, 0.0]), s1)[0] == 0.0


def test_tied_potential_equilibrium_is_the_edge() -> None:
    tied = CvpfParams(potential="s1_tied")
    oi, oj = np.array([0.0, 0.0]), np.array([8.0, 0.0])
    for d, sign in ((5.0, -1), (8.0, 0), (12.0, 1)):
        f = potential_force(np.zeros(2), np.array([d, 0.0]), tied, oi, oj)[0]
        assert np.sign(np.round(f, 12)) == sign


def test_look_ahead_sees_closing_pairs() -> None:
    far = np.array([9.0, 0.0])
    assert potential_force(np.zeros(2), far, P)[0] == 0.0
    closing = potential_force(np.zeros(2), far, P, v_i=np.array([3.0, 0]), v_j=np.array([-3.0, 0]))
    # evaluated at d = 9 - 6*1 = 3 m along the present direction
    assert closing[0] == pytest.approx(2 * 10 * (9.1 - 36.1) / 9.1**2 * 9.0)


# ------------------------------------------------------------------ eqs. 8-9
def test_formation_term_by_hand() -> None:
    own_p, own_v, own_o = np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([0.0, 0.0])
    nbr_p = np.array([[10.0, 0.0], [0.0, -6.0]])
    nbr_v = np.array([[0.0, 0.0], [1.0, 2.0]])
    nbr_o = np.array([[8.0, 0.0], [0.0, -8.0]])
    # rel_p = [(2, 0), (0, 2)], rel_v = [(-1, 0), (0, 2)]; sum(rel_v + 0.1 rel_p) = (-0.8, 2.2)
    u = formation_term(own_p, own_v, own_o, nbr_p, nbr_v, nbr_o, P)
    np.testing.assert_allclose(u, 1.2 * np.array([-0.8, 2.2]) / 2)
    summed = formation_term(
        own_p, own_v, own_o, nbr_p, nbr_v, nbr_o, P.with_overrides(normalise=False)
    )
    np.testing.assert_allclose(summed, 1.2 * np.array([-0.8, 2.2]))


# ------------------------------------------------------------------ eqs. 10-11
def test_target_velocity_switch() -> None:
    switch = 3.0 * 0.6  # 1.8 m
    below = target_velocity(np.array([1.0, 0.0]), 3.0, 0.6)
    np.testing.assert_allclose(below, [1.0 / 0.6, 0.0])
    at = target_velocity(np.array([0.0, switch]), 3.0, 0.6)
    np.testing.assert_allclose(at, [0.0, 3.0])  # linear branch reaches v_limit exactly
    above = target_velocity(np.array([30.0, 40.0]), 3.0, 0.6)
    np.testing.assert_allclose(above, [1.8, 2.4])
    eps = 1e-9
    just = target_velocity(np.array([switch + eps, 0.0]), 3.0, 0.6)
    assert just[0] == pytest.approx(3.0) and np.all(target_velocity(np.zeros(2), 3.0, 0.6) == 0)


# ------------------------------------------------------------------ output stage
def test_output_clip_and_rate_limit() -> None:
    z = np.zeros((0, 2))
    r = vehicle_step(
        np.zeros(2),
        np.zeros(2),
        np.zeros(2),
        z,
        z,
        z,
        np.zeros(0),
        np.array([100.0, 0.0]),
        np.zeros(2),
        0.05,
        P,
    )
    assert r.cmd.tolist() == pytest.approx([0.25, 0.0])  # a_max*dt from rest
    r = vehicle_step(
        np.zeros(2),
        np.zeros(2),
        np.zeros(2),
        z,
        z,
        z,
        np.zeros(0),
        np.array([100.0, 0.0]),
        np.array([2.9, 0.0]),
        0.05,
        P,
    )
    assert r.cmd.tolist() == pytest.approx([3.0, 0.0])  # clipped at v_limit
    slow = P.with_overrides(v_limit=2.0)
    r = vehicle_step(
        np.zeros(2),
        np.zeros(2),
        np.zeros(2),
        z,
        z,
        z,
        np.zeros(0),
        np.array([100.0, 0.0]),
        np.array([2.9, 0.0]),
        0.05,
        slow,
    )
    assert r.cmd.tolist() == pytest.approx([2.0, 0.0])
    assert r.v_target.tolist() == pytest.approx([2.0, 0.0])


def test_delay_inputs_extrapolate_and_drop() -> None:
    own = np.zeros(2)
    nbr_p = np.array([[10.0, 0.0], [0.0, 10.0]])
    nbr_v = np.array([[1.0, 0.0], [0.0, 1.0]])
    nbr_o = np.array([[10.5, 0.0], [0.0, 10.0]])
    age = np.array([0.5, 2.0])  # the second one is stale (max_age 1.5)
    r = vehicle_step(own, own, own, nbr_p, nbr_v, nbr_o, age, None, own, 0.05, P)
    assert r.neighbours == 1 and r.nbr_age_max == 0.5
    # extrapolated q = (10.5, 0) matches its offset: only the velocity consensus remains
    np.testing.assert_allclose(r.u_formation, [1.2 * 1.0, 0.0], atol=1e-7)
    r2 = vehicle_step(
        own,
        own,
        own,
        nbr_p,
        nbr_v,
        nbr_o,
        age,
        None,
        own,
        0.05,
        P.with_overrides(delay_aware=False),
    )
    np.testing.assert_allclose(r2.u_formation, [1.2 * (1.0 + 0.1 * -0.5), 0.0], atol=1e-7)


def test_bad_inputs_are_refused() -> None:
    z = np.zeros((1, 2))
    with pytest.raises(CvpfInputError, match="nbr_v"):
        vehicle_step(
            np.zeros(2),
            np.zeros(2),
            np.zeros(2),
            z,
            np.zeros((2, 2)),
            z,
            np.zeros(1),
            None,
            np.zeros(2),
            0.05,
            P,
        )
    with pytest.raises(CvpfInputError, match="own_p"):
        vehicle_step(
            np.array([np.nan, 0]),
            np.zeros(2),
            np.zeros(2),
            z,
            z,
            z,
            np.zeros(1),
            None,
            np.zeros(2),
            0.05,
            P,
        )
    ragged = np.zeros(3)  # a 3-D position handed to the planar law: numpy's ValueError before
    with pytest.raises(CvpfInputError, match="own_p"):
        vehicle_step(ragged, *[np.zeros(2)] * 2, z, z, z, np.zeros(1), None, np.zeros(2), 0.05, P)
    with pytest.raises(CvpfInputError, match="dt"):
        swarm_step(
            np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 2)), None, np.zeros((2, 2)), 0.0, P
        )
    with pytest.raises(CvpfInputError, match="v_limit"):
        swarm_step(
            np.zeros((2, 2)),
            np.zeros((2, 2)),
            np.zeros((2, 2)),
            None,
            np.zeros((2, 2)),
            0.05,
            P,
            v_limit=np.array([3.0, 4.0]),
        )


# ------------------------------------------------------------------ properties
coord = st.floats(-60, 60, allow_nan=False, allow_infinity=False)
forms = st.sampled_from(["printed", "s1", "s1_tied", "s1_repulsive"])


@settings(max_examples=100, deadline=None)
@given(
    pi=arrays(float, 2, elements=coord),
    pj=arrays(float, 2, elements=coord),
    oi=arrays(float, 2, elements=coord),
    oj=arrays(float, 2, elements=coord),
    form=forms,
)
def test_pair_forces_antisymmetric(
    pi: np.ndarray, pj: np.ndarray, oi: np.ndarray, oj: np.ndarray, form: str
) -> None:
    par = P.with_overrides(potential=form)
    fij = potential_force(pi, pj, par, oi, oj)
    fji = potential_force(pj, pi, par, oj, oi)
    assert np.array_equal(fij, -fji)


@settings(max_examples=100, deadline=None)
@given(d=st.floats(50.0, 1e4), ang=st.floats(0, 2 * math.pi), form=forms)
def test_zero_force_beyond_range(d: float, ang: float, form: str) -> None:
    par = P.with_overrides(potential=form)
    pj = np.array([d * math.cos(ang), d * math.sin(ang)])
    if math.sqrt(pj[0] * pj[0] + pj[1] * pj[1]) >= par.comm_range:  # the law's own formula
        assert np.all(potential_force(np.zeros(2), pj, par, np.zeros(2), pj) == 0.0)


def _swarm_inputs(draw: st.DrawFn) -> tuple:
    n = draw(st.integers(1, 12))
    el = st.floats(-40, 40, allow_nan=False)
    p = draw(arrays(float, (n, 2), elements=el))
    v = draw(arrays(float, (n, 2), elements=st.floats(-4, 4)))
    o = draw(arrays(float, (n, 2), elements=el))
    prev = draw(arrays(float, (n, 2), elements=st.floats(-2.1, 2.1)))
    tgt = draw(st.none() | arrays(float, 2, elements=el))
    form = draw(forms)
    normalise = draw(st.booleans())
    aware = draw(st.booleans())
    return (
        p,
        v,
        o,
        prev,
        tgt,
        P.with_overrides(potential=form, normalise=normalise, delay_aware=aware),
    )


swarm_inputs = st.composite(_swarm_inputs)


@settings(max_examples=80, deadline=None)
@given(data=swarm_inputs(), delayed=st.booleans(), seed=st.integers(0, 2**31))
def test_vehicle_step_equals_swarm_step_bitwise(data: tuple, delayed: bool, seed: int) -> None:
    p, v, o, prev, tgt, par = data
    n = len(p)
    rng = np.random.default_rng(seed)
    if delayed:
        mp = p + rng.normal(0, 1, p.shape)
        mv = v + rng.normal(0, 0.5, v.shape)
        age = rng.uniform(0, 2.0, (n, n))
        out = swarm_step(p, v, o, tgt, prev, 0.05, par, age, nbr_p=mp, nbr_v=mv)
        out_kd = swarm_step(p, v, o, tgt, prev, 0.05, par, age, nbr_p=mp, nbr_v=mv, method="kdtree")
    else:
        mp, mv, age = p, v, np.zeros((n, n))
        out = swarm_step(p, v, o, tgt, prev, 0.05, par)
        out_kd = swarm_step(p, v, o, tgt, prev, 0.05, par, method="kdtree")
    assert np.array_equal(out, out_kd)
    for i in range(n):
        js = [j for j in range(n) if j != i]
        rng.shuffle(js)  # the agent's neighbour order does not matter
        own_p, own_v = (p[i], v[i]) if par.delay_aware else (mp[i], mv[i])
        r = vehicle_step(
            own_p, own_v, o[i], mp[js], mv[js], o[js], age[i, js], tgt, prev[i], 0.05, par
        )
        assert np.array_equal(r.cmd, out[i]), (i, r.cmd, out[i])


@settings(max_examples=100, deadline=None)
@given(data=swarm_inputs(), vl=st.floats(0.5, 3.0))
def test_speed_never_above_limit(data: tuple, vl: float) -> None:
    p, v, o, prev, tgt, par = data
    par = par.with_overrides(v_limit=vl)
    out = swarm_step(p, v, o, tgt, prev * 3, 0.05, par)  # prev may even exceed the limit
    assert np.all(np.hypot(out[:, 0], out[:, 1]) <= vl * (1 + 1e-12))


def test_heterogeneous_limits() -> None:
    n = 3
    p = np.array([[0.0, 0], [20, 0], [40, 0]])
    out = swarm_step(
        p,
        np.zeros((n, 2)),
        np.zeros((n, 2)),
        np.array([500.0, 0]),
        np.full((n, 2), [2.9, 0.0]),
        0.05,
        P,
        v_limit=np.array([3.0, 2.0, 1.0]),
        a_max=np.array([5.0, 5.0, 2.0]),
    )
    np.testing.assert_allclose(np.hypot(out[:, 0], out[:, 1]), [3.0, 2.0, 1.0])
    single = vehicle_step(
        p[1],
        np.zeros(2),
        np.zeros(2),
        p[[0, 2]],
        np.zeros((2, 2)),
        np.zeros((2, 2)),
        np.zeros(2),
        np.array([500.0, 0]),
        np.array([2.9, 0.0]),
        0.05,
        P.with_overrides(v_limit=2.0),
    )
    assert np.array_equal(single.cmd, out[1])


def test_uniform_age_vector_equals_matrix() -> None:
    rng = np.random.default_rng(2)
    n = 8
    p, v = rng.uniform(-20, 20, (n, 2)), rng.normal(0, 1, (n, 2))
    off, prev = rng.uniform(-20, 20, (n, 2)), rng.normal(0, 1, (n, 2))
    mp, mv = p + rng.normal(0, 0.5, (n, 2)), v
    age = rng.uniform(0, 1, n)
    full = swarm_step(
        p, v, off, None, prev, 0.05, P, np.broadcast_to(age, (n, n)), nbr_p=mp, nbr_v=mv
    )
    vec = swarm_step(p, v, off, None, prev, 0.05, P, age, nbr_p=mp, nbr_v=mv)
    assert np.array_equal(full, vec)
