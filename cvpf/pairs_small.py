"""The per-pair kernel of cvpf.pairs on Python floats, for one vehicle with few neighbours.

An agent calls `vehicle_step` 20 times a second with the ~8 neighbours inside its comm range;
there, the ~40 numpy calls of the array kernel cost ~1 us each whatever their length, while
the same arithmetic on Python floats costs a few us per neighbour. This module is that
arithmetic: the same IEEE operations in the same order as `pairs.separations` and
`pairs.pair_terms` (sqrt, +, -, *, / are correctly rounded in both; Python's round() and
np.rint both round half to even), so its fixed-point sums are the array kernel's bit for bit.

Where the two could part (an operation that numpy turns into inf or NaN and Python raises on,
or min/max on a NaN), `neighbour_sums` gives up and returns None: the caller then takes the
array kernel, so the result is always the array kernel's.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from cvpf.pairs import TERM_CLIP, PairConsts, Q
from cvpf.params import CvpfParams

#: vehicle_step takes this path for at most this many neighbours (measured break-even with
#: the array kernel, 24 neighbours: above it numpy's per-element cost is the smaller).
SMALL_MAX = 24

_FORMS = {"printed": 0, "s1": 1, "s1_tied": 2, "s1_repulsive": 3}
_Sums = tuple[list[float], int, float]


def neighbour_sums(
    own: list[float],
    nbr_v: list[list[float]],
    nbr_offset: list[list[float]],
    nbr_p: list[list[float]],
    nbr_age: list[float],
    params: CvpfParams,
    c: PairConsts,
) -> _Sums | None:
    """(4 fixed-point sums: potential x, y, formation x, y; neighbours kept; oldest kept age)
    of one vehicle, as `vehicle_step`'s array kernel computes them, or None where this kernel
    cannot promise the same bits (non-finite input or intermediate): use the array kernel.

    own: [vx, vy, ox, oy, px, py] of the vehicle; the rest per neighbour, as lists."""
    vx, vy, ox, oy, px, py = own
    total = vx + vy + ox + oy + px + py
    for row in nbr_v, nbr_offset, nbr_p:
        for x, y in row:
            total += x + y
    ages = nbr_age
    if not math.isfinite(total + sum(ages)) or (ages and min(ages) < 0.0):
        return None
    try:
        return _sums(own, zip(nbr_v, nbr_offset, nbr_p, ages, strict=True), params, c)
    except (ZeroDivisionError, ValueError, OverflowError):  # numpy would go on with inf/NaN
        return None


def _sums(
    own: list[float],
    nbrs: Iterable[tuple[list[float], list[float], list[float], float]],
    params: CvpfParams,
    c: PairConsts,
) -> _Sums:
    vx, vy, ox, oy, px, py = own
    form = _FORMS[params.potential]
    aware = params.delay_aware
    look, t_look = c.look, float(c.t_look)
    beta, two_alpha, s1_c = float(c.beta), float(c.two_alpha), float(c.s1_c)
    r, fade_width, kf = params.comm_range, float(c.fade_width), float(c.k_formation)
    max_age = params.max_age
    alpha2, delta = 2.0 * params.alpha, params.delta  # the printed form (potential.phi)
    clip, nclip = TERM_CLIP, -TERM_CLIP
    s0 = s1 = s2 = s3 = 0
    k = 0
    age_max = 0.0
    for (vxj, vyj), (oxj, oyj), (qx, qy), a in nbrs:
        if aware:  # q_j = p_j + v_j * age_j
            qx = qx + vxj * a
            qy = qy + vyj * a
        dvx, dvy = vxj - vx, vyj - vy
        dox, doy = oxj - ox, oyj - oy
        dpx, dpy = qx - px, qy - py
        d = math.sqrt(dpx * dpx + dpy * dpy)
        if not (d < r and a <= max_age):
            continue
        de = d
        if look:
            fx = dvx * t_look + dpx
            fy = dvy * t_look + dpy
            df = math.sqrt(fx * fx + fy * fy)
            if df < d:
                de = df
        if form == 0:  # printed: phi = U'(d)/d, 0 at d = 0
            x = de + delta
            du = alpha2 / x - params.beta / (x * x)
            ph = du / de if de > 0.0 else 0.0
        else:  # 2 alpha (w - c) / w^2, w = d^2 + beta
            w = de * de + beta
            cc = dox * dox + doy * doy + beta if form == 2 else s1_c
            ph = (w - cc) * two_alpha / (w * w)
            if form == 3:
                if ph > 0.0:
                    ph = 0.0
            else:
                fade = (r - de) / fade_width
                fade = 0.0 if fade < 0.0 else 1.0 if fade > 1.0 else fade
                ph = ph * fade
        tx, ty = ph * dpx, ph * dpy
        ex, ey = (dpx - dox) * kf + dvx, (dpy - doy) * kf + dvy
        # clip to +-TERM_CLIP, scale, round half to even (a NaN raises ValueError here)
        s0 += round((clip if tx > clip else nclip if tx < nclip else tx) * Q)
        s1 += round((clip if ty > clip else nclip if ty < nclip else ty) * Q)
        s2 += round((clip if ex > clip else nclip if ex < nclip else ex) * Q)
        s3 += round((clip if ey > clip else nclip if ey < nclip else ey) * Q)
        k += 1
        if a > age_max:
            age_max = a
    return [float(s0), float(s1), float(s2), float(s3)], k, age_max
