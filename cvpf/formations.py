"""Formation geometry and slot assignment.

Offsets are ENU metres with their centroid at 0. Shapes are laid out in a body frame
(x' = right, y' = forward) and rotated so that "forward" points along `heading_deg`, a compass
heading (0 = north, 90 = east, clockwise). At heading 0 a line lies along the east axis.

Shapes (any n >= 1 unless noted):
- line     : abreast, perpendicular to the heading, `spacing` apart.
- column   : one behind the other along the heading.
- triangle : filled triangular rows, apex forward; row r holds r+1 vehicles (1, 2, 3, ...),
             rows sqrt(3)/2*spacing apart so every neighbour is `spacing` away; a last partial
             row is centred as far as the triangular lattice allows (half a step off when its
             parity differs). n = 3 is the paper's triangle.
- wedge    : V with the apex forward, arms 45 degrees back, `spacing` between arm neighbours.
- circle   : regular polygon with chord `spacing` (n = 1: a point).
- grid     : ceil(sqrt(n)) columns, rows behind each other, last row centred.
- custom   : the caller's (n, 2) body-frame offsets (e.g. from configs/formations.yaml), rotated
             and re-centred; `spacing` is ignored.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from cvpf.errors import CvpfError

FORMATIONS: tuple[str, ...] = ("line", "column", "triangle", "wedge", "circle", "grid", "custom")

FloatArray = NDArray[np.float64]


class FormationError(CvpfError):
    """A formation request cannot be met (unknown shape, bad count, bad offsets)."""


def _row_centred(count: int, spacing: float) -> FloatArray:
    return (np.arange(count, dtype=float) - (count - 1) / 2.0) * spacing


def _body_offsets(shape: str, n: int, spacing: float) -> FloatArray:
    out = np.zeros((n, 2))
    if shape == "line":
        out[:, 0] = _row_centred(n, spacing)
    elif shape == "column":
        out[:, 1] = -np.arange(n, dtype=float) * spacing
    elif shape == "triangle":
        k, row = 0, 0
        while k < n:
            count = min(row + 1, n - k)
            xs = _row_centred(count, spacing)
            if (count - row) % 2 == 0:  # partial row off the row's lattice: shift half a step
                xs = xs - spacing / 2.0
            out[k : k + count, 0] = xs
            out[k : k + count, 1] = -row * spacing * math.sqrt(3.0) / 2.0
            k += count
            row += 1
    elif shape == "wedge":
        s45 = math.sqrt(0.5)
        for k in range(1, n):
            rank = (k + 1) // 2
            side = -1.0 if k % 2 else 1.0  # left arm first
            out[k] = (side * rank * spacing * s45, -rank * spacing * s45)
    elif shape == "circle":
        if n > 1:
            radius = spacing / (2.0 * math.sin(math.pi / n))
            ang = math.pi / 2 - 2.0 * math.pi * np.arange(n) / n  # first slot forward
            out[:, 0] = radius * np.cos(ang)
            out[:, 1] = radius * np.sin(ang)
    elif shape == "grid":
        cols = math.ceil(math.sqrt(n))
        for k in range(0, n, cols):
            count = min(cols, n - k)
            out[k : k + count, 0] = _row_centred(count, spacing)
            out[k : k + count, 1] = -(k // cols) * spacing
    else:  # pragma: no cover - guarded by the caller
        raise FormationError(f"unknown formation {shape!r}")
    return out


def formation_offsets(
    shape: str,
    n: int,
    spacing: float,
    heading_deg: float = 0.0,
    custom: NDArray[np.floating] | None = None,
) -> FloatArray:
    """(n, 2) ENU slot offsets of `shape`, centroid at the origin, facing `heading_deg`."""
    if shape not in FORMATIONS:
        raise FormationError(f"unknown formation {shape!r}; known: {', '.join(FORMATIONS)}")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise FormationError(f"formation needs an integer vehicle count >= 1, got {n!r}")
    n = int(n)
    if not math.isfinite(heading_deg):
        raise FormationError(f"heading_deg must be finite, got {heading_deg!r}")
    if shape == "custom":
        if custom is None:
            raise FormationError("formation 'custom' needs an (n, 2) array of offsets")
        body = np.asarray(custom, dtype=float)
        if body.shape != (n, 2):
            raise FormationError(f"custom offsets must have shape ({n}, 2), got {body.shape}")
        if not np.all(np.isfinite(body)):
            raise FormationError("custom offsets must be finite")
        if n > 1:
            diff = body[:, None, :] - body[None, :, :]
            dist = np.where(np.eye(n, dtype=bool), np.inf, np.hypot(diff[..., 0], diff[..., 1]))
            if float(dist.min()) <= 0.0:
                raise FormationError("custom offsets put two vehicles on the same slot")
    else:
        if custom is not None:
            raise FormationError(f"custom offsets given for formation {shape!r}")
        if not (math.isfinite(spacing) and spacing > 0):
            raise FormationError(f"formation spacing must be a positive number, got {spacing!r}")
        body = _body_offsets(shape, n, float(spacing))
    h = math.radians(heading_deg)
    c, s = math.cos(h), math.sin(h)
    world = np.empty_like(body)
    world[:, 0] = body[:, 0] * c + body[:, 1] * s
    world[:, 1] = -body[:, 0] * s + body[:, 1] * c
    world -= world.mean(axis=0)
    return world


def assign_slots(
    positions: NDArray[np.floating], offsets: NDArray[np.floating]
) -> NDArray[np.intp]:
    """Slot index per vehicle minimising total squared travel to the slots.

    The offsets are first moved to the vehicles' centroid: a formation change keeps the swarm
    where it is, so the assignment should not be biased by where the old target was. Minimising
    the sum of squared distances also means no two straight paths cross (swapping the ends of
    two crossing paths always shortens the sum).
    """
    pos = np.asarray(positions, dtype=float)
    off = np.asarray(offsets, dtype=float)
    if pos.ndim != 2 or pos.shape[1] != 2 or off.shape != pos.shape:
        raise FormationError(
            f"assign_slots needs positions and offsets of the same (n, 2) shape, "
            f"got {pos.shape} and {off.shape}"
        )
    if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(off))):
        raise FormationError("assign_slots needs finite positions and offsets")
    slots = off - off.mean(axis=0) + pos.mean(axis=0)
    diff = pos[:, None, :] - slots[None, :, :]
    cost = diff[..., 0] ** 2 + diff[..., 1] ** 2
    rows, cols = linear_sum_assignment(cost)
    out = np.empty(pos.shape[0], dtype=np.intp)
    out[rows] = cols
    return out
