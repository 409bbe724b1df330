"""Neighbour search (eq. 1): which pairs are closer than the communication range R.

Small swarms use a dense all-pairs test, larger ones a k-d tree; both yield a superset that the
caller cuts with the exact test |q_j - p_i| < R, so "dense" and "kdtree" give the same pairs.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from cvpf.errors import CvpfInputError
from cvpf.inputs import as_points
from cvpf.params import CvpfParams

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

DENSE_MAX = 64  # swarms up to this size use the dense all-pairs search


def search_method(method: str, n: int) -> str:
    """ "dense" or "kdtree" for a swarm of n: the caller's choice, or by size for "auto"."""
    if method not in ("auto", "dense", "kdtree"):
        raise CvpfInputError(f"neighbour search method must be auto, dense or kdtree: {method!r}")
    if method == "auto":
        return "dense" if n <= DENSE_MAX else "kdtree"
    return method


def neighbour_pairs(p: NDArray[np.floating], comm_range: float, method: str = "auto") -> IntArray:
    """Undirected pairs (i < j) with |p_i - p_j| < R, sorted; "dense" and "kdtree" agree."""
    pts = as_points(p, "p")
    method = search_method(method, len(pts))
    a, b = candidate_pairs(pts, float(comm_range), method)
    dx = pts[b, 0] - pts[a, 0]
    dy = pts[b, 1] - pts[a, 1]
    keep = np.sqrt(dx * dx + dy * dy) < comm_range
    a, b = a[keep], b[keep]
    order = np.lexsort((b, a))
    return np.stack((a[order], b[order]), axis=1)


def candidate_pairs(pts: FloatArray, radius: float, method: str) -> tuple[IntArray, IntArray]:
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


def directed_candidates(
    own: FloatArray, mp: FloatArray, mv: FloatArray, ag: FloatArray, params: CvpfParams, method: str
) -> tuple[IntArray, IntArray]:
    """Directed (i, j), i != j, that may be neighbours once messages are extrapolated.

    own: each vehicle's own position; mp, mv: the messages' positions and velocities;
    ag: (n, n) or (n,) message ages."""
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
