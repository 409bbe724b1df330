"""Formation figures, one implementation for every user: e_F, pair distances, settling band.

docs/metrics.md defines them; the GCS shows them live (one instant), the report scores whole
flights (one row per resampled instant) and cvpf.pointmass checks the law closed-loop (one row
per tick). So every function takes positions shaped (..., N, D) (any leading axes: instants,
runs) and an optional mask (..., N) of the vehicles present at each instant; NaN coordinates
count as absent too. Means are over the vehicles present at that instant.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from cvpf.errors import CvpfInputError

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.intp]

#: docs/metrics.md settling band: e_F below max(SETTLE_FRACTION x formation diameter,
#: SETTLE_FLOOR_M) for SETTLE_HOLD_S settles a formation.
SETTLE_FRACTION = 0.05
SETTLE_FLOOR_M = 0.5
SETTLE_HOLD_S = 5.0


def settling_threshold(diameter: float) -> float:
    """The settling band for a formation of this diameter (largest slot-to-slot distance), m."""
    return max(SETTLE_FRACTION * float(diameter), SETTLE_FLOOR_M)


def settled_from(
    t: npt.ArrayLike, below: npt.ArrayLike, hold: float = SETTLE_HOLD_S, slack: float = 0.0
) -> int | None:
    """Index of the first sample from which `below` (e_F inside the band) stays true for at
    least `hold` - `slack` s (a run of true samples spanning that long); None if never.

    `slack`: the report allows half a grid step, as its samples are that far apart."""
    tt = np.asarray(t, dtype=float)
    m = np.concatenate([[False], np.asarray(below, dtype=bool), [False]])
    d = np.diff(m.astype(int))
    for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True):
        if tt[b - 1] - tt[a] >= hold - slack:
            return int(a)
    return None


def _present(p: FloatArray, mask: npt.ArrayLike | None) -> BoolArray:
    ok = np.all(np.isfinite(p), axis=-1)
    return ok if mask is None else ok & np.asarray(mask, dtype=bool)


def _centred(a: FloatArray, m: BoolArray) -> FloatArray:
    """a (..., N, D) minus its mean over the present vehicles; NaN where absent."""
    n = m.sum(axis=-1)[..., None]
    mean = np.where(m[..., None], a, 0.0).sum(axis=-2) / np.maximum(n, 1)
    return np.where(m[..., None], a, np.nan) - mean[..., None, :]


def formation_residuals(
    positions: npt.ArrayLike, slots: npt.ArrayLike, mask: npt.ArrayLike | None = None
) -> tuple[FloatArray, BoolArray]:
    """Horizontal (p_i - p_bar) - (o_i - o_bar) per vehicle (..., N, 2), NaN where absent, and
    the presence mask used. `slots` may be offsets or absolute slot positions (target +
    offset): the means cancel the difference. Only x, y of either input are used."""
    p = np.asarray(positions, dtype=float)[..., :2]
    o = np.asarray(slots, dtype=float)[..., :2]
    if p.shape != o.shape:
        raise CvpfInputError(f"positions {p.shape} and slots {o.shape} differ in shape")
    m = _present(p, mask) & _present(o, None)
    return _centred(p, m) - _centred(o, m), m


def formation_error(
    positions: npt.ArrayLike,
    slots: npt.ArrayLike,
    mask: npt.ArrayLike | None = None,
    *,
    rotation: bool = False,
) -> FloatArray:
    """e_F = sqrt(mean_i |(p_i - p_bar) - (o_i - o_bar)|^2) per instant (...), NaN where
    fewer than two vehicles are present.

    rotation=True: after the best proper rotation of the centred positions onto the centred
    slots (Kabsch in the plane: angle atan2(sum q x c, sum q . c)), so a formation flown at
    another heading scores 0.
    """
    p = np.asarray(positions, dtype=float)[..., :2]
    o = np.asarray(slots, dtype=float)[..., :2]
    resid, m = formation_residuals(p, o, mask)
    n = m.sum(axis=-1)
    if rotation:
        q, c = _centred(p, m), _centred(o, m)
        cross = np.nansum(q[..., 0] * c[..., 1] - q[..., 1] * c[..., 0], axis=-1)
        dot = np.nansum(q[..., 0] * c[..., 0] + q[..., 1] * c[..., 1], axis=-1)
        th = np.arctan2(cross, dot)[..., None]
        cs, sn = np.cos(th), np.sin(th)
        rx = cs * q[..., 0] - sn * q[..., 1]
        ry = sn * q[..., 0] + cs * q[..., 1]
        e2 = np.nansum((rx - c[..., 0]) ** 2 + (ry - c[..., 1]) ** 2, axis=-1)
    else:
        e2 = np.nansum((resid**2).sum(axis=-1), axis=-1)
    with np.errstate(invalid="ignore"):
        e = np.sqrt(e2 / np.maximum(n, 1))
    return np.where(n >= 2, e, np.nan)


def pairs_of(n: int) -> tuple[IntArray, IntArray]:
    """Index arrays (i, j), i < j, of every pair of n vehicles, in row order."""
    i, j = np.triu_indices(n, k=1)
    return i.astype(np.intp), j.astype(np.intp)


def pair_distances(
    positions: npt.ArrayLike, mask: npt.ArrayLike | None = None
) -> tuple[IntArray, IntArray, FloatArray]:
    """Pairs (i, j) of `pairs_of(N)` and their distances (..., P) in all D dimensions of the
    input (pass x, y for horizontal, x, y, z for 3-D); NaN where either vehicle is absent."""
    p = np.asarray(positions, dtype=float)
    m = _present(p, mask)
    i, j = pairs_of(p.shape[-2])
    d = np.sqrt(((p[..., i, :] - p[..., j, :]) ** 2).sum(axis=-1))
    return i, j, np.where(m[..., i] & m[..., j], d, np.nan)


def min_separation(
    positions: npt.ArrayLike,
    mask: npt.ArrayLike | None = None,
    pair_mask: npt.ArrayLike | None = None,
) -> tuple[FloatArray, IntArray, IntArray]:
    """Smallest pairwise distance per instant (...) and its pair (i, j) (...), -1 / inf where
    no pair counts. `pair_mask` (..., P) limits the pairs that count (e.g. one airborne)."""
    i, j, d = pair_distances(positions, mask)
    ok = np.isfinite(d) if pair_mask is None else np.isfinite(d) & np.asarray(pair_mask, bool)
    dm = np.where(ok, d, np.inf)
    lead = dm.shape[:-1]
    if dm.shape[-1] == 0:
        none = np.full(lead, -1, dtype=np.intp)
        return np.full(lead, np.inf), none, none.copy()
    k = np.argmin(dm, axis=-1)
    best = np.take_along_axis(dm, k[..., None], axis=-1)[..., 0]
    found = np.isfinite(best)
    return best, np.where(found, i[k], -1), np.where(found, j[k], -1)


def formation_diameter(slots: npt.ArrayLike, mask: npt.ArrayLike | None = None) -> FloatArray:
    """Largest slot-to-slot horizontal distance per instant (...), NaN under two slots."""
    o = np.asarray(slots, dtype=float)[..., :2]
    _, _, d = pair_distances(o, mask)
    if d.shape[-1] == 0:
        return np.full(d.shape[:-1], np.nan)
    dd = np.where(np.isfinite(d), d, -np.inf).max(axis=-1)
    return np.where(np.isfinite(dd), dd, np.nan)
