"""The CVPF control law: neighbour sets, potential, formation keeping, target motion, output.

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

Bit-for-bit agreement of `vehicle_step` and `swarm_step`: both compute every per-pair term with
the same elementwise operations (`_pair_terms`) and the same per-vehicle tail (`_finish`). The
neighbour sums are accumulated in fixed point (each term rounded to 2^-24, i.e. 6e-8, and
clipped to +-1e4): integer-valued doubles below 2^53 add exactly, so a sum does not depend on
the order of the neighbours. Both entry points thus agree whatever order the agent passes its
neighbours in, and the swarm step may use unsorted k-d tree pairs (exact up to ~50,000 neighbours
per vehicle at the clip value).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from cvpf.errors import CvpfError
from cvpf.params import CvpfParams

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
AnyFloat = NDArray[np.floating]

_Q = float(2**24)  # fixed-point scale of the neighbour sums
_QINV = 1.0 / _Q
_TERM_CLIP = 1.0e4  # |per-pair term| bound, keeps exact sums below 2^53
_FADE = 0.1  # fraction of R over which the attractive potentials fade to zero
_DENSE_MAX = 64  # swarms up to this size use the dense all-pairs search


class CvpfInputError(CvpfError):
    """Arrays passed to the law have the wrong shape or are not finite."""


@dataclass(frozen=True)
class StepResult:
    """One vehicle's tick: the command and the terms that made it (for logs and tests)."""

    cmd: FloatArray  # (2,) commanded velocity, ENU m/s
    v_target: FloatArray  # (2,) eqs. 10-11
    u_formation: FloatArray  # (2,) eqs. 8-9, m/s^2
    u_potential: FloatArray  # (2,) eqs. 5-7 after the a_max clip, m/s^2
    neighbours: int  # |N_i| after range and age filtering
    nbr_age_max: float  # oldest neighbour state used, s (0 if none)


# ----------------------------------------------------------------------------- eq. 1
def neighbour_pairs(p: NDArray[np.floating], comm_range: float, method: str = "auto") -> IntArray:
    """Undirected pairs (i < j) with |p_i - p_j| < R, sorted; "dense" and "kdtree" agree."""
    pts = _as_points(p, "p")
    if method not in ("auto", "dense", "kdtree"):
        raise CvpfInputError(f"neighbour search method must be auto, dense or kdtree: {method!r}")
    if method == "auto":
        method = "dense" if len(pts) <= _DENSE_MAX else "kdtree"
    a, b = _candidate_pairs(pts, float(comm_range), method)
    dx = pts[b, 0] - pts[a, 0]
    dy = pts[b, 1] - pts[a, 1]
    keep = np.sqrt(dx * dx + dy * dy) < comm_range
    a, b = a[keep], b[keep]
    order = np.lexsort((b, a))
    return np.stack((a[order], b[order]), axis=1)


def _candidate_pairs(pts: FloatArray, radius: float, method: str) -> tuple[IntArray, IntArray]:
    """Superset of the pairs (a < b) closer than radius; the exact test is the caller's."""
    n = len(pts)
    if n < 2:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty
    if method == "dense":
        a, b = np.triu_indices(n, k=1)
        dx = pts[b, 0] - pts[a, 0]
        dy = pts[b, 1] - pts[a, 1]
        keep = dx * dx + dy * dy < (radius * (1 + 1e-9)) ** 2
        return a[keep].astype(np.intp), b[keep].astype(np.intp)
    # Unbalanced, non-compact tree: faster to build and to query for ~uniform swarms; the
    # pair set is the same (exact test afterwards). Contiguous index rows gather faster.
    tree = cKDTree(pts, balanced_tree=False, compact_nodes=False)
    pr = tree.query_pairs(radius * (1 + 1e-9) + 1e-9, output_type="ndarray")
    ab = pr.T.astype(np.intp, order="C")
    return ab[0], ab[1]


# ----------------------------------------------------------------------------- eqs. 5-7
def pair_potential(
    d: NDArray[np.floating] | float,
    params: CvpfParams,
    edge: NDArray[np.floating] | float | None = None,
) -> FloatArray:
    """U(d) of the selected form (constant beyond R); `edge` = |o_i - o_j| for "s1_tied"."""
    dd = np.asarray(d, dtype=float)
    a, b = params.alpha, params.beta
    r = params.comm_range
    if params.potential == "printed":

        def u(x: FloatArray) -> FloatArray:
            return a * np.log((x + params.delta) ** 2) + b / (x + params.delta)

        return np.where(dd <= r, u(dd), u(np.asarray(r)))
    c = _s1_weight(params, None if edge is None else np.asarray(edge, dtype=float))

    def s1(x: FloatArray) -> FloatArray:
        return a * (np.log(x * x + b) + c / (x * x + b))

    if params.potential == "s1_repulsive":
        dr = np.asarray(params.d_rep)
        return np.where(dd < params.d_rep, s1(dd), s1(dr))
    # s1 / s1_tied: faded force; the potential is the integral of the faded force, which has no
    # closed form worth keeping, so report the unfaded S1 inside R and its value at R beyond.
    return np.where(dd < r, s1(dd), s1(np.asarray(r)))


def _s1_weight(params: CvpfParams, edge: FloatArray | None) -> FloatArray | float:
    if params.potential == "s1_tied":
        if edge is None:
            raise CvpfInputError("potential s1_tied needs the formation edge |o_i - o_j|")
        return edge * edge + params.beta
    if params.potential == "s1_repulsive":
        return params.d_rep * params.d_rep + params.beta
    return params.delta


def _phi(d: FloatArray, params: CvpfParams, c: FloatArray | float) -> FloatArray:
    """U'(d)/d: force on i is phi * (p_j - p_i); phi > 0 attracts, phi < 0 repels."""
    if params.potential == "printed":
        x = d + params.delta
        du = 2.0 * params.alpha / x - params.beta / (x * x)
        safe = np.where(d > 0.0, d, 1.0)
        return np.where(d > 0.0, du / safe, 0.0)
    w = d * d + params.beta
    phi = 2.0 * params.alpha * (w - c) / (w * w)
    if params.potential == "s1_repulsive":
        return np.minimum(phi, 0.0)
    r = params.comm_range
    fade = np.minimum(np.maximum((r - d) / (_FADE * r), 0.0), 1.0)
    return phi * fade


def potential_force(
    p_i: NDArray[np.floating],
    p_j: NDArray[np.floating],
    params: CvpfParams,
    offset_i: NDArray[np.floating] | None = None,
    offset_j: NDArray[np.floating] | None = None,
    v_i: NDArray[np.floating] | None = None,
    v_j: NDArray[np.floating] | None = None,
) -> FloatArray:
    """Pair force on i from j (eq. 6), unclipped, zero at and beyond R; shape (..., 2).

    Without velocities the pair is taken at rest (no look-ahead)."""
    pi = np.asarray(p_i, dtype=float)
    pj = np.asarray(p_j, dtype=float)
    dx = pj[..., 0] - pi[..., 0]
    dy = pj[..., 1] - pi[..., 1]
    d_now = np.sqrt(dx * dx + dy * dy)
    if v_i is None or v_j is None:
        d = d_now
    else:
        vi = np.asarray(v_i, dtype=float)
        vj = np.asarray(v_j, dtype=float)
        dp = np.stack((dx, dy))
        dv = np.stack((vj[..., 0] - vi[..., 0], vj[..., 1] - vi[..., 1]))
        d = _effective_distance(dp, d_now, dv, params)
    c: FloatArray | float = 0.0
    if params.potential == "s1_tied":
        if offset_i is None or offset_j is None:
            raise CvpfInputError("potential s1_tied needs both formation offsets")
        oi = np.asarray(offset_i, dtype=float)
        oj = np.asarray(offset_j, dtype=float)
        ex = oj[..., 0] - oi[..., 0]
        ey = oj[..., 1] - oi[..., 1]
        c = ex * ex + ey * ey + params.beta
    else:
        c = _s1_weight(params, None)
    phi = np.where(d_now < params.comm_range, _phi(d, params, c), 0.0)
    return np.stack((phi * dx, phi * dy), axis=-1)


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


# ----------------------------------------------------------------------------- shared core
# Pair data lives in one C-contiguous (8, m) block, rows 0-1 v_j - v_i, 2-3 o_j - o_i,
# 4-5 q_j - p_i, 6-7 scratch (the look-ahead separation), and every step below is one numpy
# call on whole contiguous rows with 0-d constants: for one vehicle (m ~ 50) numpy's per-call
# overhead is the cost, and strided or broadcast operands take its slower general path; for
# the swarm (m ~ 150,000) it is memory traffic.
class _Consts:
    """Parameter-derived constants as 0-d float64 arrays (numpy's fast path), built once."""

    __slots__ = (
        "beta",
        "clip",
        "comm_range",
        "fade_width",
        "k_formation",
        "look",
        "nclip",
        "one",
        "q",
        "s1_c",
        "t_look",
        "two_alpha",
        "zero",
    )

    def __init__(self, params: CvpfParams) -> None:
        def f(x: float) -> FloatArray:
            return np.array(x, dtype=np.float64)

        self.look = params.potential != "printed" and params.t_look > 0.0
        self.t_look = f(params.t_look)
        self.beta = f(params.beta)
        self.two_alpha = f(2.0 * params.alpha)
        self.s1_c = f(0.0 if params.potential == "s1_tied" else float(_s1_weight(params, None)))
        self.comm_range = f(params.comm_range)
        self.fade_width = f(_FADE * params.comm_range)
        self.k_formation = f(params.k_formation)
        self.zero, self.one = f(0.0), f(1.0)
        self.clip, self.nclip, self.q = f(_TERM_CLIP), f(-_TERM_CLIP), f(_Q)


@functools.lru_cache(maxsize=256)
def _consts(params: CvpfParams) -> _Consts:
    return _Consts(params)


def _pair_distances(g: FloatArray, c: _Consts) -> tuple[FloatArray, FloatArray]:
    """(d, d_eff) per pair: d = |q_j - p_i| = sqrt(dx*dx + dy*dy) as everywhere in the law, and
    the distance the potential sees (`_effective_distance`: min(d, d after t_look) or d)."""
    if not c.look:
        s = g[4:6] * g[4:6]
        d = s[0] + s[1]
        np.sqrt(d, out=d)
        return d, d
    f = g[6:8]
    np.multiply(g[0:2], c.t_look, out=f)
    f += g[4:6]  # dp + dv * t_look
    s = g[4:8] * g[4:8]  # dpx^2, dpy^2, fx^2, fy^2
    np.add(s[0], s[1], out=s[0])
    np.add(s[2], s[3], out=s[1])
    r = s[0:2]
    np.sqrt(r, out=r)
    np.minimum(r[0], r[1], out=r[1])
    return r[0], r[1]


def _pair_terms(g: FloatArray, de: FloatArray, params: CvpfParams, c: _Consts) -> FloatArray:
    """(4, m) per-pair terms in fixed point: potential x, y and formation x, y.

    g: pair block (see above), de: d_eff of `_pair_distances`. Every term is exactly
    antisymmetric in (i, j). The S1 branch is `_phi` with the same IEEE operations in place.
    """
    dv, do, dp = g[0:2], g[2:4], g[4:6]
    if params.potential == "printed":
        phi = _phi(de, params, _s1_weight(params, None))
    else:  # 2 alpha (w - c) / w^2, w = d^2 + beta
        w = de * de
        w += c.beta
        if params.potential == "s1_tied":
            so = do * do
            cc = so[0] + so[1]
            cc += c.beta
            phi = w - cc
        else:
            phi = w - c.s1_c
        phi *= c.two_alpha
        w *= w
        phi /= w
        if params.potential == "s1_repulsive":
            np.minimum(phi, c.zero, out=phi)
        else:
            fade = c.comm_range - de
            fade /= c.fade_width
            np.maximum(fade, c.zero, out=fade)
            np.minimum(fade, c.one, out=fade)
            phi *= fade
    out = np.empty((4, g.shape[1]))
    np.multiply(phi, dp[0], out=out[0])
    np.multiply(phi, dp[1], out=out[1])
    e = out[2:4]
    np.subtract(dp, do, out=e)
    e *= c.k_formation
    e += dv  # dv + K (dp - do)
    np.minimum(out, c.clip, out=out)
    np.maximum(out, c.nclip, out=out)
    out *= c.q
    np.rint(out, out=out)
    return out


def _effective_distance(
    dp: FloatArray, d: FloatArray, dv: FloatArray, params: CvpfParams
) -> FloatArray:
    """Pair distance the potential is evaluated at: now, or t_look ahead if closer (S1 forms).

    A vehicle needs about vel_lag + v/a_max (~1 s) to stop, so a potential that only sees the
    present distance starts braking too late on a closing course; looking t_look ahead along the
    relative velocity makes it brake in time and leaves a formation at rest untouched.
    """
    if params.potential == "printed" or params.t_look <= 0.0:
        return d
    f = dp + dv * params.t_look
    return np.minimum(d, np.sqrt((f * f).sum(axis=0)))


def _clip_norm(
    x: FloatArray, y: FloatArray, limit: FloatArray | float
) -> tuple[FloatArray, FloatArray]:
    n = np.sqrt(x * x + y * y)
    scale = np.where(n > limit, limit / np.where(n > 0.0, n, 1.0), 1.0)
    return x * scale, y * scale


def _finish(
    own_x: FloatArray,
    own_y: FloatArray,
    ox: FloatArray,
    oy: FloatArray,
    target: FloatArray | None,
    sums: FloatArray,
    k: FloatArray,
    prev_x: FloatArray,
    prev_y: FloatArray,
    dt: float,
    v_limit: FloatArray,
    a_max: FloatArray,
    params: CvpfParams,
) -> tuple[FloatArray, ...]:
    """Per-vehicle tail of `swarm_step` ((m,) arrays); `_finish_scalar` is its exact twin."""
    fx, fy, cx, cy = sums[0] * _QINV, sums[1] * _QINV, sums[2] * _QINV, sums[3] * _QINV
    if params.normalise:
        kk = np.where(k > 0.0, k, 1.0)
        cx, cy = cx / kk, cy / kk
    ufx, ufy = params.k_velocity * cx, params.k_velocity * cy
    uax, uay = _clip_norm(fx, fy, a_max)
    if target is None:
        vtx, vty = np.zeros_like(own_x), np.zeros_like(own_y)
    else:
        vtx, vty = _target_xy(
            (target[0] + ox) - own_x, (target[1] + oy) - own_y, v_limit, params.zoom
        )
    z = params.zoom
    # Collision avoidance has priority: the goal-seeking part fades out as the (clipped)
    # repulsion nears a_max, so a full repulsion can never be cancelled by the formation pull.
    nx, ny = _clip_norm(vtx + z * ufx, vty + z * ufy, v_limit)
    keep = 1.0 - np.minimum(np.sqrt(uax * uax + uay * uay) / a_max, 1.0)
    rx, ry = _clip_norm(keep * nx + z * uax, keep * ny + z * uay, v_limit)
    sx, sy = _clip_norm(rx - prev_x, ry - prev_y, a_max * dt)
    cmdx, cmdy = _clip_norm(prev_x + sx, prev_y + sy, v_limit)
    return cmdx, cmdy, vtx, vty, ufx, ufy, uax, uay


def _clip_norm_s(x: float, y: float, limit: float) -> tuple[float, float]:
    n = math.sqrt(x * x + y * y)
    scale = limit / n if n > limit else 1.0
    return x * scale, y * scale


def _finish_scalar(
    own_x: float,
    own_y: float,
    ox: float,
    oy: float,
    target: tuple[float, float] | None,
    sums: list[float],
    k: int,
    prev_x: float,
    prev_y: float,
    dt: float,
    v_limit: float,
    a_max: float,
    params: CvpfParams,
) -> tuple[float, ...]:
    """`_finish` for one vehicle in Python floats: the same IEEE operations in the same order
    (numpy adds nothing to +, -, *, /, sqrt, min), without numpy's per-call overhead."""
    s0, s1, s2, s3 = sums
    fx, fy, cx, cy = s0 * _QINV, s1 * _QINV, s2 * _QINV, s3 * _QINV
    if params.normalise:
        kk = float(k) if k > 0 else 1.0
        cx, cy = cx / kk, cy / kk
    ufx, ufy = params.k_velocity * cx, params.k_velocity * cy
    uax, uay = _clip_norm_s(fx, fy, a_max)
    if target is None:
        vtx, vty = 0.0, 0.0
    else:
        sx_, sy_ = (target[0] + ox) - own_x, (target[1] + oy) - own_y
        n = math.sqrt(sx_ * sx_ + sy_ * sy_)
        speed = v_limit if n > v_limit * params.zoom else n / params.zoom
        safe = n if n > 0.0 else 1.0
        vtx, vty = speed * (sx_ / safe), speed * (sy_ / safe)
    z = params.zoom
    nx, ny = _clip_norm_s(vtx + z * ufx, vty + z * ufy, v_limit)
    keep = 1.0 - min(math.sqrt(uax * uax + uay * uay) / a_max, 1.0)
    rx, ry = _clip_norm_s(keep * nx + z * uax, keep * ny + z * uay, v_limit)
    sx, sy = _clip_norm_s(rx - prev_x, ry - prev_y, a_max * dt)
    cmdx, cmdy = _clip_norm_s(prev_x + sx, prev_y + sy, v_limit)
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
    if _plain_vehicle_input(
        own_p, own_v, own_offset, nbr_p, nbr_v, nbr_offset, nbr_age, target, prev_cmd, dt
    ):
        res = _vehicle_core(
            own_p,
            own_v,
            own_offset,
            nbr_p,
            nbr_v,
            nbr_offset,
            nbr_age,
            target,
            prev_cmd,
            dt,
            params,
            True,
        )
        if res is not None:
            return res
    own, tg, npos, nvel, noff, age = _checked_vehicle_inputs(
        own_p, own_v, own_offset, prev_cmd, target, nbr_p, nbr_v, nbr_offset, nbr_age, dt
    )
    res = _vehicle_core(
        own[0], own[1], own[2], npos, nvel, noff, age, tg, own[3], dt, params, False
    )
    assert res is not None
    return res


_F64 = np.dtype(np.float64)


def _plain_vehicle_input(
    own_p: object,
    own_v: object,
    own_offset: object,
    nbr_p: object,
    nbr_v: object,
    nbr_offset: object,
    nbr_age: object,
    target: object,
    prev_cmd: object,
    dt: object,
) -> bool:
    """Float64 arrays of the exact shapes and a plain positive dt (finiteness comes later)."""
    arr, f64 = np.ndarray, _F64
    if not (type(nbr_p) is arr and nbr_p.ndim == 2 and nbr_p.dtype == f64):
        return False
    k = nbr_p.shape[0]
    k2, two = (k, 2), (2,)
    return (
        nbr_p.shape == k2
        and type(nbr_v) is arr
        and nbr_v.dtype == f64
        and nbr_v.shape == k2
        and type(nbr_offset) is arr
        and nbr_offset.dtype == f64
        and nbr_offset.shape == k2
        and type(nbr_age) is arr
        and nbr_age.dtype == f64
        and nbr_age.shape == (k,)
        and type(own_p) is arr
        and own_p.dtype == f64
        and own_p.shape == two
        and type(own_v) is arr
        and own_v.dtype == f64
        and own_v.shape == two
        and type(own_offset) is arr
        and own_offset.dtype == f64
        and own_offset.shape == two
        and type(prev_cmd) is arr
        and prev_cmd.dtype == f64
        and prev_cmd.shape == two
        and (
            target is None or (type(target) is arr and target.dtype == f64 and target.shape == two)
        )
        and (type(dt) is int or (isinstance(dt, float) and math.isfinite(dt)))
        and dt > 0
    )


def _vehicle_core(
    own_p: AnyFloat,
    own_v: AnyFloat,
    own_offset: AnyFloat,
    nbr_p: AnyFloat,
    nbr_v: AnyFloat,
    nbr_offset: AnyFloat,
    nbr_age: AnyFloat,
    target: AnyFloat | None,
    prev_cmd: AnyFloat,
    dt: float,
    params: CvpfParams,
    check: bool,
) -> StepResult | None:
    """`vehicle_step` on float64 arrays of the right shapes; with `check`, None if not finite."""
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
    c = _consts(params)
    d, de = _pair_distances(g, c)
    k = k_in
    if k_in and not (float(np.maximum.reduce(d)) < params.comm_range and age_max <= params.max_age):
        keep = (d < params.comm_range) & (nbr_age <= params.max_age)
        k = int(np.count_nonzero(keep))
        g, de, age = g[:, keep], de[keep], nbr_age[keep]
        age_max = float(np.maximum.reduce(age)) if k else 0.0
    sums = np.add.reduce(_pair_terms(g, de, params, c), axis=1).tolist()
    cmdx, cmdy, vtx, vty, ufx, ufy, uax, uay = _finish_scalar(
        px, py, ox, oy, tg, sums, k, prx, pry, dt, params.v_limit, params.a_max, params
    )
    return StepResult(
        cmd=np.array((cmdx, cmdy)),
        v_target=np.array((vtx, vty)),
        u_formation=np.array((ufx, ufy)),
        u_potential=np.array((uax, uay)),
        neighbours=k,
        nbr_age_max=age_max,
    )


def _checked_vehicle_inputs(
    own_p: NDArray[np.floating],
    own_v: NDArray[np.floating],
    own_offset: NDArray[np.floating],
    prev_cmd: NDArray[np.floating],
    target: NDArray[np.floating] | None,
    nbr_p: NDArray[np.floating],
    nbr_v: NDArray[np.floating],
    nbr_offset: NDArray[np.floating],
    nbr_age: NDArray[np.floating],
    dt: float,
) -> tuple[FloatArray, FloatArray | None, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Full conversion and validation of `vehicle_step` input, in the documented order."""
    own = np.array((own_p, own_v, own_offset, prev_cmd), dtype=float)
    if own.shape != (4, 2) or not np.isfinite(own).all():
        raise CvpfInputError(
            "own_p, own_v, own_offset and prev_cmd must be finite (2,) vectors, got "
            f"{own_p!r}, {own_v!r}, {own_offset!r}, {prev_cmd!r}"
        )
    tg = None if target is None else _as_vec(target, "target")
    npos = _as_points(nbr_p, "nbr_p")
    k_in = len(npos)
    nvel = _as_points(nbr_v, "nbr_v", k_in)
    noff = _as_points(nbr_offset, "nbr_offset", k_in)
    age = np.asarray(nbr_age, dtype=float).reshape(-1)
    if age.shape != (k_in,) or not np.isfinite(age).all() or (age < 0.0).any():
        raise CvpfInputError(f"nbr_age must be {k_in} finite ages >= 0, got {nbr_age!r}")
    _check_dt(dt)
    return own, tg, npos, nvel, noff, age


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
    pos = _as_points(p, "p")
    n = len(pos)
    vel = _as_points(v, "v", n)
    off = _as_points(offsets, "offsets", n)
    prev = _as_points(prev_cmd, "prev_cmd", n)
    tg = None if target is None else _as_vec(target, "target")
    _check_dt(dt)
    vl = _per_vehicle(v_limit, params.v_limit, n, "v_limit")
    am = _per_vehicle(a_max, params.a_max, n, "a_max")
    if np.any(params.zoom < vl / am * (1 - 1e-9)):
        raise CvpfInputError("per-vehicle v_limit/a_max inconsistent with zoom (need v/a <= zoom)")
    c = _consts(params)
    if age is None and nbr_p is None and nbr_v is None:
        x = _stack_rows(vel, off, pos)
        a, b = _candidate_pairs(pos, params.comm_range, _method(method, n))
        g = np.empty((8, len(a)))
        rel = g[0:6]
        np.take(x, b, axis=1, out=rel, mode="clip")  # a, b are valid: no bounds buffer
        rel -= np.take(x, a, axis=1, mode="clip")
        d, de = _pair_distances(g, c)
        keep = d < params.comm_range
        if not keep.all():
            a, b, g, de = a[keep], b[keep], g[:, keep], de[keep]
        terms = _pair_terms(g, de, params, c)
        # Terms are exactly antisymmetric and the fixed-point sums exact: add both directions.
        sums = np.stack([np.bincount(a, t, n) - np.bincount(b, t, n) for t in terms])
        k = (np.bincount(a, minlength=n) + np.bincount(b, minlength=n)).astype(float)
        own_x, own_y = x[4], x[5]
    else:
        mp = pos if nbr_p is None else _as_points(nbr_p, "nbr_p", n)
        mv = vel if nbr_v is None else _as_points(nbr_v, "nbr_v", n)
        ag = np.zeros(n) if age is None else np.asarray(age, dtype=float)
        if ag.shape not in ((n, n), (n,)) or not np.all(np.isfinite(ag)) or np.any(ag < 0):
            raise CvpfInputError(f"age must be an ({n}, {n}) or ({n},) array of ages >= 0")
        own, own_v = (pos, vel) if params.delay_aware else (mp, mv)
        i, j = _directed_candidates(own, mp, mv, ag, params, _method(method, n))
        aij = ag[i, j] if ag.ndim == 2 else ag[j]
        g = np.empty((8, len(i)))
        rel = g[0:6]
        np.take(_stack_rows(mv, off, mp), j, axis=1, out=rel, mode="clip")
        if params.delay_aware:  # q_j = p_j + v_j * age_ij
            q = g[4:6]
            q += g[0:2] * aij
        rel -= np.take(_stack_rows(own_v, off, own), i, axis=1, mode="clip")
        d, de = _pair_distances(g, c)
        keep = (d < params.comm_range) & (aij <= params.max_age)
        i, g, de = i[keep], g[:, keep], de[keep]
        terms = _pair_terms(g, de, params, c)
        sums = np.stack([np.bincount(i, t, n) for t in terms])
        k = np.bincount(i, minlength=n).astype(float)
        own_x, own_y = own[:, 0], own[:, 1]
    out = _finish(
        own_x, own_y, off[:, 0], off[:, 1], tg, sums, k, prev[:, 0], prev[:, 1], dt, vl, am, params
    )
    return np.stack((out[0], out[1]), axis=1)


def _stack_rows(v: FloatArray, o: FloatArray, p: FloatArray) -> FloatArray:
    """(6, n) contiguous [vx; vy; ox; oy; x; y] (the pair block's rows): one gather per pair
    end instead of six."""
    x = np.empty((6, len(p)))
    x[0:2] = v.T
    x[2:4] = o.T
    x[4:6] = p.T
    return x


def _directed_candidates(
    own: FloatArray, mp: FloatArray, mv: FloatArray, ag: FloatArray, params: CvpfParams, method: str
) -> tuple[IntArray, IntArray]:
    """Directed (i, j), i != j, that may be neighbours once messages are extrapolated."""
    n = len(own)
    if method == "dense" or n < 2:
        i, j = np.nonzero(~np.eye(n, dtype=bool))
        return i.astype(np.intp), j.astype(np.intp)
    usable = ag <= params.max_age
    horizon = float(ag[usable].max()) if params.delay_aware and usable.any() else 0.0
    speed = np.sqrt(mv[:, 0] ** 2 + mv[:, 1] ** 2)
    # j's extrapolated position is within speed*age of its message, own state may differ from
    # its own message: both margins enter the search radius.
    shift = np.sqrt(((own - mp) ** 2).sum(axis=1))
    radius = params.comm_range + float(speed.max()) * horizon + float(shift.max()) + 1e-6
    sdm = cKDTree(own).sparse_distance_matrix(cKDTree(mp), radius, output_type="ndarray")
    i = sdm["i"].astype(np.intp)
    j = sdm["j"].astype(np.intp)
    ne = i != j
    return i[ne], j[ne]


# ----------------------------------------------------------------------------- input checks
def _method(method: str, n: int) -> str:
    if method not in ("auto", "dense", "kdtree"):
        raise CvpfInputError(f"neighbour search method must be auto, dense or kdtree: {method!r}")
    if method == "auto":
        return "dense" if n <= _DENSE_MAX else "kdtree"
    return method


def _as_vec(x: NDArray[np.floating], name: str) -> FloatArray:
    a = np.asarray(x, dtype=float)
    if a.shape != (2,) or not (np.isfinite(a[0]) and np.isfinite(a[1])):
        raise CvpfInputError(f"{name} must be a finite (2,) vector, got {x!r}")
    return a


def _as_points(x: NDArray[np.floating], name: str, n: int | None = None) -> FloatArray:
    a = np.asarray(x, dtype=float)
    if a.ndim == 1 and a.size == 0:
        a = a.reshape(0, 2)
    if a.ndim != 2 or a.shape[1] != 2 or (n is not None and a.shape[0] != n):
        want = f"({n}, 2)" if n is not None else "(k, 2)"
        raise CvpfInputError(f"{name} must have shape {want}, got {a.shape}")
    if not np.isfinite(a).all():
        raise CvpfInputError(f"{name} must be finite")
    return a


def _per_vehicle(x: NDArray[np.floating] | None, default: float, n: int, name: str) -> FloatArray:
    if x is None:
        return np.full(n, default)
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (n,) or not np.isfinite(a).all() or np.any(a <= 0):
        raise CvpfInputError(f"{name} must be {n} positive finite values")
    return a


def _check_dt(dt: float) -> None:
    if not (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0):
        raise CvpfInputError(f"dt must be a positive number of seconds, got {dt!r}")
