"""vehicle_step's Python-float path for few neighbours (cvpf.pairs_small) against the array path.

The float path is only worth having if it is the array path's arithmetic: every StepResult
field must be equal (==) on random inputs of every potential form, with and without delay
awareness, look-ahead and normalisation, neighbours in and out of range and age; and where it
gives up (non-finite intermediates) vehicle_step must still answer as the array path does.
"""

from __future__ import annotations

import numpy as np
import pytest

from cvpf import CvpfParams, StepResult, swarm_step, vehicle_step
from cvpf import law as cvpf_law
from cvpf.pairs_small import SMALL_MAX

FORMS = ("printed", "s1", "s1_tied", "s1_repulsive")


def _params(rng: np.random.Generator, form: str) -> CvpfParams:
    return CvpfParams(
        potential=form,
        normalise=bool(rng.integers(2)),
        delay_aware=bool(rng.integers(2)),
        t_look=float(rng.choice([0.0, 1.0, rng.uniform(0.1, 3.0)])),
        comm_range=float(rng.uniform(8.0, 60.0)),
        max_age=float(rng.uniform(0.2, 2.0)),
        k_formation=float(rng.uniform(0.0, 1.0)),
        alpha=float(rng.uniform(0.0, 20.0)),
        beta=float(rng.choice([0.1, rng.uniform(0.0, 2.0)])),
        d_rep=4.0,
    )


def _args(rng: np.random.Generator, k: int, scale: float = 30.0) -> tuple:
    tgt = None if rng.integers(4) == 0 else rng.uniform(-scale, scale, 2)
    return (
        rng.uniform(-scale, scale, 2),  # own_p
        rng.uniform(-4, 4, 2),  # own_v
        rng.uniform(-scale, scale, 2),  # own_offset
        rng.uniform(-scale, scale, (k, 2)),  # nbr_p
        rng.uniform(-4, 4, (k, 2)),  # nbr_v
        rng.uniform(-scale, scale, (k, 2)),  # nbr_offset
        rng.uniform(0.0, 2.5, k),  # nbr_age
        tgt,
        rng.uniform(-3, 3, 2),  # prev_cmd
        float(rng.uniform(0.01, 0.2)),
    )


def _same(a: StepResult, b: StepResult) -> bool:
    return (
        np.array_equal(a.cmd, b.cmd, equal_nan=True)
        and np.array_equal(a.v_target, b.v_target, equal_nan=True)
        and np.array_equal(a.u_formation, b.u_formation, equal_nan=True)
        and np.array_equal(a.u_potential, b.u_potential, equal_nan=True)
        and a.neighbours == b.neighbours
        and a.nbr_age_max == b.nbr_age_max
    )


@pytest.mark.parametrize("form", FORMS)
def test_float_path_equals_array_path(form: str) -> None:
    rng = np.random.default_rng(FORMS.index(form))
    taken = 0
    for _ in range(600):
        par = _params(rng, form)
        args = _args(rng, int(rng.integers(0, SMALL_MAX + 1)), float(rng.choice([5.0, 30.0])))
        fast = cvpf_law._vehicle_small(args, par)
        slow = cvpf_law._vehicle_core(args, par, check=True)
        assert slow is not None
        if fast is not None:
            taken += 1
            assert _same(fast, slow), (args, par)
        assert _same(vehicle_step(*args, par), slow)
    assert taken == 600  # finite, well-scaled input never needs the array path


def test_where_the_float_path_gives_up_the_array_path_answers() -> None:
    # Coincident vehicles with beta = 0: 0 / 0 in the potential (numpy: NaN, Python: raises).
    par = CvpfParams(potential="s1", beta=0.0, t_look=0.0)
    z = np.zeros(2)
    one = np.zeros((1, 2))
    args = (z, z, z, one, one, one, np.zeros(1), z, z, 0.05)
    assert cvpf_law._vehicle_small(args, par) is None
    with np.errstate(all="ignore"):
        slow = cvpf_law._vehicle_core(args, par, check=True)
        assert slow is not None and _same(vehicle_step(*args, par), slow)
    # Huge but finite offsets: the tied potential's weight overflows to inf.
    par = CvpfParams(potential="s1_tied", alpha=0.0)
    big = np.array([[1e200, 1e200]])
    args = (z, z, z, one, one, big, np.zeros(1), z, z, 0.05)
    assert cvpf_law._vehicle_small(args, par) is None
    with np.errstate(all="ignore"):
        slow = cvpf_law._vehicle_core(args, par, check=True)
        assert slow is not None and _same(vehicle_step(*args, par), slow)


@pytest.mark.parametrize("method", ["dense", "kdtree"])
@pytest.mark.parametrize("form", FORMS)
def test_vehicle_step_equals_swarm_step_on_both_sides_of_the_threshold(
    form: str, method: str
) -> None:
    rng = np.random.default_rng(7 + FORMS.index(form))
    for _ in range(12):
        n = int(rng.integers(2, 2 * SMALL_MAX + 8))
        par = _params(rng, form)
        side = float(rng.uniform(5.0, 2.0 * par.comm_range))  # dense to sparse
        p = rng.uniform(-side, side, (n, 2))
        v = rng.uniform(-3, 3, (n, 2))
        o = rng.uniform(-side, side, (n, 2))
        prev = rng.uniform(-2, 2, (n, 2))
        tgt = rng.uniform(-10, 10, 2)
        mp = p + rng.normal(0, 1, p.shape)
        mv = v + rng.normal(0, 0.5, v.shape)
        age = rng.uniform(0, 2.0, (n, n))
        out = swarm_step(p, v, o, tgt, prev, 0.05, par, age, nbr_p=mp, nbr_v=mv, method=method)
        for i in range(n):
            js = [j for j in range(n) if j != i]
            rng.shuffle(js)
            own_p, own_v = (p[i], v[i]) if par.delay_aware else (mp[i], mv[i])
            r = vehicle_step(
                own_p, own_v, o[i], mp[js], mv[js], o[js], age[i, js], tgt, prev[i], 0.05, par
            )
            assert np.array_equal(r.cmd, out[i]), (i, n, r.cmd, out[i])
