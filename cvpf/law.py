"""The CVPF control law: formation keeping, target motion, output, and the two entry points.

Everything is planar ENU (x east, y north), metres and seconds. The law per vehicle i
(derivation and erratum in docs/cvpf.md):

    N_i     = { j : |q_j - p_i| < R, age_j <= max_age }             eq. 1 (q_j: see delay)
    u_apf_i = clip_{a_max}( sum_j phi(d~_ij) (q_j - p_i) ),  phi = U'(d)/d   eqs. 5-7
              (d~ = min(d, d after t_look s of relative motion) for the S1 forms)
    u_f_i   = Kp * W * sum_j [ (v_j - v_i) + K_ij ((q_j - p_i) - (o_j - o_i)) ]  eqs. 8-9
    v_t_i   = v(s_i),  s_i = target + o_i - p_i                      eqs. 10-11, as printed
    v_nom_i = clip_{v_limit}( v_t_i + zoom * u_f_i )
    cmd_i   = ratelimit_{a_max dt}( clip_{v_limit}( (1 - |u_apf_i|/a_max) v_nom_i + zoom u_apf_i ) )

W = 1/|N_i| (normalised consensus) or 1 (the paper's summed form). zoom = v_limit/a_max is the
paper's time constant: it turns the acceleration demand of eqs. 4-9 into the velocity increment
the autopilot reaches in that time, so the clipped potential alone can ask for up to v_limit.
Delay-aware inputs (default): p_i, v_i are the vehicle's own current state and every neighbour
message is extrapolated to now, q_j = p_j + v_j * age_j. delay_aware=False uses messages as they
are (and `swarm_step` then also takes each vehicle's own state from its own delayed message):
with normalise=False that is the paper's "all delayed, summed" behaviour.

The parts live next door: neighbour search (eq. 1) in cvpf.neighbours, the potential (eqs. 5-7)
in cvpf.potential, the per-pair kernel in cvpf.pairs (and its twin on Python floats for
one vehicle's few neighbours, cvpf.pairs_small), input checks in cvpf.inputs.

Bit-for-bit agreement of `vehicle_step` and `swarm_step`: both compute every per-pair term with
the same elementwise operations (`pairs.pair_terms`) and the same per-vehicle tail (`_finish`,
run on (n,) arrays or, for one vehicle, on Python floats: the same IEEE operations in the same
order). The neighbour sums are exact fixed point (cvpf.pairs), so they do not depend on the
order of the neighbours: both entry points agree whatever order the agent passes its neighbours
in, and the swarm step may use unsorted k-d tree pairs.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from cvpf.errors import CvpfInputError
from cvpf.inputs import (
    VehicleArgs,
    as_points,
    as_vec,
    check_dt,
    checked_vehicle_inputs,
    per_vehicle,
    plain_vehicle_input,
)
from cvpf.neighbours import candidate_pairs, directed_candidates, search_method
from cvpf.pairs import QINV, pair_consts, pair_terms, separations, stack_rows
from cvpf.pairs_small import SMALL_MAX, neighbour_sums
from cvpf.params import CvpfParams

FloatArray = NDArray[np.float64]
AnyFloat = NDArray[np.floating]


@dataclass(frozen=True)
class StepResult:
    """One vehicle's tick: the command and the terms that made it (for logs and tests)."""

    cmd: FloatArray  # (2,) commanded velocity, ENU m/s
    v_target: FloatArray  # (2,) eqs. 10-11
    u_formation: FloatArray  # (2,) eqs. 8-9, m/s^2
    u_potential: FloatArray  # (2,) eqs. 5-7 after the a_max clip, m/s^2
    neighbours: int  # |N_i| after range and age filtering
    nbr_age_max: float  # oldest neighbour state used, s (0 if none)


# ----------------------------------------------------------------------------- eqs. 8-9
def formation_term(
    own_p: NDArray[np.floating],
    own_v: NDArray[np.floating],
    own_offset: NDArray[np.floating],
    nbr_p: NDArray[np.floating],
    nbr_v: NDArray[np.floating],
    nbr_offset: NDArray[np.floating],
    params: CvpfParams,
) -> FloatArray:
    """u_f (m/s^2), consensus reading of eqs. 8-9, over the given neighbours (no filtering)."""
    rel_p = (np.asarray(nbr_p, float) - own_p) - (np.asarray(nbr_offset, float) - own_offset)
    rel_v = np.asarray(nbr_v, float) - own_v
    k = len(rel_p)
    if k == 0:
        return np.zeros(2)
    total = (rel_v + params.k_formation * rel_p).sum(axis=0)
    w = 1.0 / k if params.normalise else 1.0
    return np.asarray(params.k_velocity * w * total, dtype=float)


# ----------------------------------------------------------------------------- eqs. 10-11
def target_velocity(
    s: NDArray[np.floating], v_limit: float | FloatArray, zoom: float
) -> FloatArray:
    """v(s): v_limit * s/|s| if |s| > v_limit*zoom, else (|s|/zoom) * s/|s|; shape (..., 2)."""
    sv = np.asarray(s, dtype=float)
    sx, sy = sv[..., 0], sv[..., 1]
    vx, vy = _target_xy(sx, sy, np.asarray(v_limit, dtype=float), zoom)
    return np.stack((vx, vy), axis=-1)


def _target_xy(
    sx: FloatArray, sy: FloatArray, v_limit: FloatArray, zoom: float
) -> tuple[FloatArray, FloatArray]:
    n = np.sqrt(sx * sx + sy * sy)
    speed = np.where(n > v_limit * zoom, v_limit, n / zoom)
    safe = np.where(n > 0.0, n, 1.0)
    return speed * (sx / safe), speed * (sy / safe)


def _target_xy_s(sx: float, sy: float, v_limit: float, zoom: float) -> tuple[float, float]:
    n = math.sqrt(sx * sx + sy * sy)
    speed = v_limit if n > v_limit * zoom else n / zoom
    safe = n if n > 0.0 else 1.0
    return speed * (sx / safe), speed * (sy / safe)


# ----------------------------------------------------------------------------- output
def _clip_norm(x: FloatArray, y: FloatArray, limit: FloatArray) -> tuple[FloatArray, FloatArray]:
    n = np.sqrt(x * x + y * y)
    scale = np.where(n > limit, limit / np.where(n > 0.0, n, 1.0), 1.0)
    return x * scale, y * scale


def _clip_norm_s(x: float, y: float, limit: float) -> tuple[float, float]:
    n = math.sqrt(x * x + y * y)
    scale = limit / n if n > limit else 1.0
    return x * scale, y * scale


_Num = TypeVar("_Num", float, FloatArray)


@dataclass(frozen=True)
class _Arith(Generic[_Num]):
    """What `_finish` computes with: (n,) arrays for the swarm, Python floats for one vehicle
    (numpy adds nothing to +, -, *, /, sqrt, min, so both give the same bits; the floats skip
    numpy's per-call overhead)."""

    clip_norm: Callable[[_Num, _Num, _Num], tuple[_Num, _Num]]
    target_xy: Callable[[_Num, _Num, _Num, float], tuple[_Num, _Num]]
    sqrt: Callable[[_Num], _Num]
    minimum: Callable[[_Num, float], _Num]
    maximum: Callable[[_Num, float], _Num]
    zero: Callable[[_Num], _Num]  # 0 shaped like the argument


_ARRAYS: _Arith[FloatArray] = _Arith(
    _clip_norm,
    _target_xy,
    np.sqrt,
    np.minimum,
    np.maximum,
    np.zeros_like,
)
_FLOATS: _Arith[float] = _Arith(
    _clip_norm_s,
    _target_xy_s,
    math.sqrt,
    min,
    max,
    lambda _: 0.0,
)


def _finish(
    ar: _Arith[_Num],
    own: tuple[_Num, _Num],
    offset: tuple[_Num, _Num],
    target: Sequence[float] | FloatArray | None,
    sums: Sequence[_Num],
    k: _Num,
    prev: tuple[_Num, _Num],
    dt: float,
    v_limit: _Num,
    a_max: _Num,
    params: CvpfParams,
) -> tuple[_Num, ...]:
    """Per-vehicle tail: fixed-point neighbour sums (4: potential x, y, formation x, y) and the
    neighbour count k to (cmd, v_target, u_formation, u_potential) as 8 x or y components."""
    clip = ar.clip_norm
    fx, fy, cx, cy = sums[0] * QINV, sums[1] * QINV, sums[2] * QINV, sums[3] * QINV
    if params.normalise:
        kk = ar.maximum(k, 1.0)  # k is a count: 1 where there are no neighbours
        cx, cy = cx / kk, cy / kk
    ufx, ufy = params.k_velocity * cx, params.k_velocity * cy
    uax, uay = clip(fx, fy, a_max)
    (own_x, own_y), (ox, oy), (prev_x, prev_y) = own, offset, prev
    if target is None:
        vtx, vty = ar.zero(own_x), ar.zero(own_y)
    else:
        vtx, vty = ar.target_xy(
            (target[0] + ox) - own_x, (target[1] + oy) - own_y, v_limit, params.zoom
        )
    z = params.zoom
    # Collision avoidance has priority: the goal-seeking part fades out as the (clipped)
    # repulsion nears a_max, so a full repulsion can never be cancelled by the formation pull.
    nx, ny = clip(vtx + z * ufx, vty + z * ufy, v_limit)
    keep = 1.0 - ar.minimum(ar.sqrt(uax * uax + uay * uay) / a_max, 1.0)
    rx, ry = clip(keep * nx + z * uax, keep * ny + z * uay, v_limit)
    sx, sy = clip(rx - prev_x, ry - prev_y, a_max * dt)
    cmdx, cmdy = clip(prev_x + sx, prev_y + sy, v_limit)
    return cmdx, cmdy, vtx, vty, ufx, ufy, uax, uay


# ----------------------------------------------------------------------------- entry points
def vehicle_step(
    own_p: NDArray[np.floating],
    own_v: NDArray[np.floating],
    own_offset: NDArray[np.floating],
    nbr_p: NDArray[np.floating],
    nbr_v: NDArray[np.floating],
    nbr_offset: NDArray[np.floating],
    nbr_age: NDArray[np.floating],
    target: NDArray[np.floating] | None,
    prev_cmd: NDArray[np.floating],
    dt: float,
    params: CvpfParams,
) -> StepResult:
    """One agent tick: own current state, neighbours' latest messages with their ages (s).

    The neighbour order does not matter (exact fixed-point sums)."""
    # A tick is ~40 tiny array operations, so per-call overhead is the cost: well-formed float64
    # input skips the conversions and is checked for finiteness once, on the packed block;
    # anything else (or a failed check) goes through the full validation, same arithmetic.
    # Few neighbours (an agent's usual tick) take the same arithmetic on Python floats
    # (cvpf.pairs_small), which gives up where it could differ from the array kernel.
    args = (own_p, own_v, own_offset, nbr_p, nbr_v, nbr_offset, nbr_age, target, prev_cmd, dt)
    if plain_vehicle_input(args):
        res = _vehicle_small(args, params) if len(nbr_p) <= SMALL_MAX else None
        if res is None:
            res = _vehicle_core(args, params, check=True)
        if res is not None:
            return res
    res = _vehicle_core(checked_vehicle_inputs(args), params, check=False)
    assert res is not None
    return res


def _vehicle_core(args: VehicleArgs, params: CvpfParams, check: bool) -> StepResult | None:
    """`vehicle_step` on float64 arrays of the right shapes; with `check`, None if not finite."""
    own_p, own_v, own_offset, nbr_p, nbr_v, nbr_offset, nbr_age, target, prev_cmd, dt = args
    k_in = len(nbr_p)
    own = np.concatenate((own_v, own_offset, own_p))
    vx, vy, ox, oy, px, py = own.tolist()
    prx, pry = prev_cmd.tolist()
    tg = None if target is None else target.tolist()
    g = np.empty((8, k_in))
    g[0:2] = nbr_v.T
    g[2:4] = nbr_offset.T
    g[4:6] = nbr_p.T
    g[6:8] = nbr_age
    age_max = float(np.maximum.reduce(nbr_age)) if k_in else 0.0
    if check:  # before any arithmetic, so bad input raises without numpy warnings first
        total = vx + vy + ox + oy + px + py + prx + pry + (0.0 if tg is None else tg[0] + tg[1])
        if not math.isfinite(total):  # nan/inf (or a harmless overflow: re-checked in full)
            return None
        if k_in and not (np.isfinite(g).all() and float(np.minimum.reduce(nbr_age)) >= 0.0):
            return None
    if params.delay_aware:  # q_j = p_j + v_j * age_j
        q = g[4:6]
        q += g[0:2] * g[6:8]
    rel = g[0:6]
    rel -= own.reshape(6, 1)
    c = pair_consts(params)
    d, de = separations(g, c)
    k = k_in
    if k_in and not (float(np.maximum.reduce(d)) < params.comm_range and age_max <= params.max_age):
        keep = (d < params.comm_range) & (nbr_age <= params.max_age)
        k = int(np.count_nonzero(keep))
        g, de, age = g[:, keep], de[keep], nbr_age[keep]
        age_max = float(np.maximum.reduce(age)) if k else 0.0
    sums = np.add.reduce(pair_terms(g, de, params, c), axis=1).tolist()
    return _vehicle_result((px, py), (ox, oy), tg, sums, k, (prx, pry), dt, params, age_max)


def _vehicle_small(args: VehicleArgs, params: CvpfParams) -> StepResult | None:
    """`_vehicle_core(args, params, check=True)` on Python floats (cvpf.pairs_small): the
    same bits, or None where it cannot promise them (the caller then takes the array path)."""
    own_p, own_v, own_offset, nbr_p, nbr_v, nbr_offset, nbr_age, target, prev_cmd, dt = args
    own = [*own_v.tolist(), *own_offset.tolist(), *own_p.tolist()]
    prx, pry = prev_cmd.tolist()
    tg = None if target is None else target.tolist()
    if not math.isfinite(prx + pry + (0.0 if tg is None else tg[0] + tg[1])):
        return None
    got = neighbour_sums(
        own,
        nbr_v.tolist(),
        nbr_offset.tolist(),
        nbr_p.tolist(),
        nbr_age.tolist(),
        params,
        pair_consts(params),
    )
    if got is None:
        return None
    sums, k, age_max = got
    _, _, ox, oy, px, py = own
    return _vehicle_result((px, py), (ox, oy), tg, sums, k, (prx, pry), dt, params, age_max)


def _vehicle_result(
    own: tuple[float, float],
    offset: tuple[float, float],
    target: list[float] | None,
    sums: list[float],
    k: int,
    prev: tuple[float, float],
    dt: float,
    params: CvpfParams,
    age_max: float,
) -> StepResult:
    """The shared tail on Python floats, as a StepResult."""
    vl, am = params.v_limit, params.a_max
    r = _finish(_FLOATS, own, offset, target, sums, float(k), prev, dt, vl, am, params)
    return StepResult(
        cmd=np.array(r[0:2]),
        v_target=np.array(r[2:4]),
        u_formation=np.array(r[4:6]),
        u_potential=np.array(r[6:8]),
        neighbours=k,
        nbr_age_max=age_max,
    )


def swarm_step(
    p: NDArray[np.floating],
    v: NDArray[np.floating],
    offsets: NDArray[np.floating],
    target: NDArray[np.floating] | None,
    prev_cmd: NDArray[np.floating],
    dt: float,
    params: CvpfParams,
    age: NDArray[np.floating] | None = None,
    *,
    nbr_p: NDArray[np.floating] | None = None,
    nbr_v: NDArray[np.floating] | None = None,
    v_limit: NDArray[np.floating] | None = None,
    a_max: NDArray[np.floating] | None = None,
    method: str = "auto",
) -> FloatArray:
    """Every vehicle's tick at once; equals `vehicle_step` per vehicle bit for bit.

    p, v: each vehicle's own current state. nbr_p, nbr_v (default p, v): the state each vehicle
    last broadcast, as everyone receives it; age[i, j] (default 0): how old j's message is at i,
    or age[j] when every receiver has the same message of j (uniform delay; O(n) memory).
    v_limit, a_max: optional (n,) per-vehicle overrides (heterogeneous swarms).
    """
    pos = as_points(p, "p")
    n = len(pos)
    vel = as_points(v, "v", n)
    off = as_points(offsets, "offsets", n)
    prev = as_points(prev_cmd, "prev_cmd", n)
    tg = None if target is None else as_vec(target, "target")
    check_dt(dt)
    vl = per_vehicle(v_limit, params.v_limit, n, "v_limit")
    am = per_vehicle(a_max, params.a_max, n, "a_max")
    if np.any(params.zoom < vl / am * (1 - 1e-9)):
        raise CvpfInputError("per-vehicle v_limit/a_max inconsistent with zoom (need v/a <= zoom)")
    c = pair_consts(params)
    if age is None and nbr_p is None and nbr_v is None:
        x = stack_rows(vel, off, pos)
        a, b = candidate_pairs(pos, params.comm_range, search_method(method, n))
        g = np.empty((8, len(a)))
        rel = g[0:6]
        np.take(x, b, axis=1, out=rel, mode="clip")  # a, b are valid: no bounds buffer
        rel -= np.take(x, a, axis=1, mode="clip")
        d, de = separations(g, c)
        keep = d < params.comm_range
        if not keep.all():
            a, b, g, de = a[keep], b[keep], g[:, keep], de[keep]
        terms = pair_terms(g, de, params, c)
        # Terms are exactly antisymmetric and the fixed-point sums exact: add both directions.
        sums = np.stack([np.bincount(a, t, n) - np.bincount(b, t, n) for t in terms])
        k = (np.bincount(a, minlength=n) + np.bincount(b, minlength=n)).astype(float)
        own_x, own_y = x[4], x[5]
    else:
        mp = pos if nbr_p is None else as_points(nbr_p, "nbr_p", n)
        mv = vel if nbr_v is None else as_points(nbr_v, "nbr_v", n)
        ag = np.zeros(n) if age is None else np.asarray(age, dtype=float)
        if ag.shape not in ((n, n), (n,)) or not np.all(np.isfinite(ag)) or np.any(ag < 0):
            raise CvpfInputError(f"age must be an ({n}, {n}) or ({n},) array of ages >= 0")
        own, own_v = (pos, vel) if params.delay_aware else (mp, mv)
        i, j = directed_candidates(own, mp, mv, ag, params, search_method(method, n))
        aij = ag[i, j] if ag.ndim == 2 else ag[j]
        g = np.empty((8, len(i)))
        rel = g[0:6]
        np.take(stack_rows(mv, off, mp), j, axis=1, out=rel, mode="clip")
        if params.delay_aware:  # q_j = p_j + v_j * age_ij
            q = g[4:6]
            q += g[0:2] * aij
        rel -= np.take(stack_rows(own_v, off, own), i, axis=1, mode="clip")
        d, de = separations(g, c)
        keep = (d < params.comm_range) & (aij <= params.max_age)
        i, g, de = i[keep], g[:, keep], de[keep]
        terms = pair_terms(g, de, params, c)
        sums = np.stack([np.bincount(i, t, n) for t in terms])
        k = np.bincount(i, minlength=n).astype(float)
        own_x, own_y = own[:, 0], own[:, 1]
    own_xy, off_xy, prev_xy = (own_x, own_y), (off[:, 0], off[:, 1]), (prev[:, 0], prev[:, 1])
    out = _finish(_ARRAYS, own_xy, off_xy, tg, tuple(sums), k, prev_xy, dt, vl, am, params)
    return np.stack((out[0], out[1]), axis=1)
