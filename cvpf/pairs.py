"""The per-pair kernel both steps share: pair distances and the per-pair terms, in fixed point.

Pair data lives in one C-contiguous (8, m) block, rows 0-1 v_j - v_i, 2-3 o_j - o_i,
4-5 q_j - p_i, 6-7 scratch (the look-ahead separation), and every step below is one numpy
call on whole contiguous rows with 0-d constants: for one vehicle (m ~ 50) numpy's per-call
overhead is the cost, and strided or broadcast operands take its slower general path; for
the swarm (m ~ 150,000) it is memory traffic.

Fixed point: each term is rounded to 2^-24 (QINV, 6e-8) and clipped to +-TERM_CLIP; integer-
valued doubles below 2^53 add exactly, so a neighbour sum does not depend on the order of the
neighbours (exact up to ~50,000 neighbours per vehicle at the clip value).
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray

from cvpf.params import CvpfParams
from cvpf.potential import FADE, phi, s1_weight

FloatArray = NDArray[np.float64]

Q = float(2**24)  # fixed-point scale of the neighbour sums
QINV = 1.0 / Q
TERM_CLIP = 1.0e4  # |per-pair term| bound, keeps exact sums below 2^53


class PairConsts:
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
        self.s1_c = f(0.0 if params.potential == "s1_tied" else float(s1_weight(params, None)))
        self.comm_range = f(params.comm_range)
        self.fade_width = f(FADE * params.comm_range)
        self.k_formation = f(params.k_formation)
        self.zero, self.one = f(0.0), f(1.0)
        self.clip, self.nclip, self.q = f(TERM_CLIP), f(-TERM_CLIP), f(Q)


@functools.lru_cache(maxsize=256)
def pair_consts(params: CvpfParams) -> PairConsts:
    """The constants of these parameters (cached: the agent calls with the same ones)."""
    return PairConsts(params)


def stack_rows(v: FloatArray, o: FloatArray, p: FloatArray) -> FloatArray:
    """(6, n) contiguous [vx; vy; ox; oy; x; y] (the pair block's rows): one gather per pair
    end instead of six."""
    x = np.empty((6, len(p)))
    x[0:2] = v.T
    x[2:4] = o.T
    x[4:6] = p.T
    return x


def separations(g: FloatArray, c: PairConsts) -> tuple[FloatArray, FloatArray]:
    """(d, d_eff) per pair: d = |q_j - p_i| = sqrt(dx*dx + dy*dy) as everywhere in the law, and
    the distance the potential sees (`effective_distance`: min(d, d after t_look) or d)."""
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


def pair_terms(g: FloatArray, de: FloatArray, params: CvpfParams, c: PairConsts) -> FloatArray:
    """(4, m) per-pair terms in fixed point: potential x, y and formation x, y.

    g: pair block (see above), de: d_eff of `separations`. Every term is exactly
    antisymmetric in (i, j). The S1 branch is `phi` with the same IEEE operations in place.
    """
    dv, do, dp = g[0:2], g[2:4], g[4:6]
    if params.potential == "printed":
        ph = phi(de, params, s1_weight(params, None))
    else:  # 2 alpha (w - c) / w^2, w = d^2 + beta
        w = de * de
        w += c.beta
        if params.potential == "s1_tied":
            so = do * do
            cc = so[0] + so[1]
            cc += c.beta
            ph = w - cc
        else:
            ph = w - c.s1_c
        ph *= c.two_alpha
        w *= w
        ph /= w
        if params.potential == "s1_repulsive":
            np.minimum(ph, c.zero, out=ph)
        else:
            fade = c.comm_range - de
            fade /= c.fade_width
            np.maximum(fade, c.zero, out=fade)
            np.minimum(fade, c.one, out=fade)
            ph *= fade
    out = np.empty((4, g.shape[1]))
    np.multiply(ph, dp[0], out=out[0])
    np.multiply(ph, dp[1], out=out[1])
    e = out[2:4]
    np.subtract(dp, do, out=e)
    e *= c.k_formation
    e += dv  # dv + K (dp - do)
    np.minimum(out, c.clip, out=out)
    np.maximum(out, c.nclip, out=out)
    out *= c.q
    np.rint(out, out=out)
    return out
