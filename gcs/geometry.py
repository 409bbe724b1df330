"""Swarm geometry the GCS adds to cvpf's: the horizontal centroid of what is reported.

The formation error and the minimum separation the GCS shows and the mission runner waits on
are cvpf's (cvpf/geometry.py: one implementation for the GCS, the report and the cvpf checks).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def centroid(positions: FloatArray) -> tuple[float, float]:
    """Horizontal centroid of the given positions."""
    p = np.asarray(positions, dtype=float)
    if len(p) == 0:
        raise ValueError("centroid of no vehicles")
    c = p[:, :2].mean(axis=0)
    return float(c[0]), float(c[1])
