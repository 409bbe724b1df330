"""The pair potential (eqs. 5-7): U(d) of each form, its force factor phi and the pair force.

Forms (docs/cvpf.md): "printed" (eq. 7 as printed), "s1" (the working potential), "s1_tied"
(its equilibrium tied to the formation edge) and "s1_repulsive" (repulsion only, inside d_rep).
The S1 forms' attraction fades to zero over the last FADE x R, and they see a closing pair at
its distance t_look s ahead (`effective_distance`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from cvpf.errors import CvpfInputError
from cvpf.params import CvpfParams

FloatArray = NDArray[np.float64]

FADE = 0.1  # fraction of R over which the attractive potentials fade to zero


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
    c = s1_weight(params, None if edge is None else np.asarray(edge, dtype=float))

    def s1(x: FloatArray) -> FloatArray:
        return a * (np.log(x * x + b) + c / (x * x + b))

    if params.potential == "s1_repulsive":
        dr = np.asarray(params.d_rep)
        return np.where(dd < params.d_rep, s1(dd), s1(dr))
    # s1 / s1_tied: faded force; the potential is the integral of the faded force, which has no
    # closed form worth keeping, so report the unfaded S1 inside R and its value at R beyond.
    return np.where(dd < r, s1(dd), s1(np.asarray(r)))


def s1_weight(params: CvpfParams, edge: FloatArray | None) -> FloatArray | float:
    """The constant c of the S1 forms (the printed form's delta); "s1_tied" needs the edge."""
    if params.potential == "s1_tied":
        if edge is None:
            raise CvpfInputError("potential s1_tied needs the formation edge |o_i - o_j|")
        return edge * edge + params.beta
    if params.potential == "s1_repulsive":
        return params.d_rep * params.d_rep + params.beta
    return params.delta


def phi(d: FloatArray, params: CvpfParams, c: FloatArray | float) -> FloatArray:
    """U'(d)/d: force on i is phi * (p_j - p_i); phi > 0 attracts, phi < 0 repels."""
    if params.potential == "printed":
        x = d + params.delta
        du = 2.0 * params.alpha / x - params.beta / (x * x)
        safe = np.where(d > 0.0, d, 1.0)
        return np.where(d > 0.0, du / safe, 0.0)
    w = d * d + params.beta
    ph = 2.0 * params.alpha * (w - c) / (w * w)
    if params.potential == "s1_repulsive":
        return np.minimum(ph, 0.0)
    r = params.comm_range
    fade = np.minimum(np.maximum((r - d) / (FADE * r), 0.0), 1.0)
    return ph * fade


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
        d = effective_distance(dp, d_now, dv, params)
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
        c = s1_weight(params, None)
    ph = np.where(d_now < params.comm_range, phi(d, params, c), 0.0)
    return np.stack((ph * dx, ph * dy), axis=-1)


def effective_distance(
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
