"""Swarm figures the GCS shows and the mission runner waits on, as docs/metrics.md defines them.

Pure numpy, no state: the model calls these on the latest reported positions, and the tests call
them on hand-made arrays.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def formation_error(positions: FloatArray, slots: FloatArray) -> tuple[float, FloatArray]:
    """Translation-aligned formation error e_F and each vehicle's contribution.

    e_F = sqrt(mean_i |(p_i - p_bar) - (o_i - o_bar)|^2) in the horizontal plane (docs/metrics.md).
    `slots` may be offsets or absolute slot positions (target + offset): the means cancel the
    difference. Returns (e_F, per-vehicle |(p_i - p_bar) - (o_i - o_bar)|).
    """
    p = np.asarray(positions, dtype=float)[:, :2]
    o = np.asarray(slots, dtype=float)[:, :2]
    if p.shape != o.shape:
        raise ValueError(f"positions {p.shape} and slots {o.shape} differ in shape")
    if len(p) == 0:
        return math.nan, np.zeros(0)
    resid = (p - p.mean(axis=0)) - (o - o.mean(axis=0))
    per = np.linalg.norm(resid, axis=1)
    return float(np.sqrt(np.mean(per**2))), per


def min_separation(positions: FloatArray) -> tuple[float, tuple[int, int] | None]:
    """Smallest 3-D distance between any two vehicles now, and the index pair (None if < 2)."""
    p = np.asarray(positions, dtype=float)
    if len(p) < 2:
        return math.inf, None
    diff = p[:, None, :] - p[None, :, :]
    dist = np.linalg.norm(diff, axis=2)
    iu = np.triu_indices(len(p), k=1)
    k = int(np.argmin(dist[iu]))
    return float(dist[iu][k]), (int(iu[0][k]), int(iu[1][k]))


def centroid(positions: FloatArray) -> tuple[float, float]:
    """Horizontal centroid of the given positions."""
    p = np.asarray(positions, dtype=float)
    if len(p) == 0:
        raise ValueError("centroid of no vehicles")
    c = p[:, :2].mean(axis=0)
    return float(c[0]), float(c[1])
