"""Input checks of the law's entry points: clear CvpfInputErrors, in the documented order.

`vehicle_step` runs every tick of every agent, so its well-formed input (float64 arrays of the
exact shapes) is recognised cheaply by `plain_vehicle_input` and skips the conversions here;
anything else goes through `checked_vehicle_inputs`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from cvpf.errors import CvpfInputError

FloatArray = NDArray[np.float64]
AnyFloat = NDArray[np.floating]

#: vehicle_step's input in its parameter order: own_p, own_v, own_offset, nbr_p, nbr_v,
#: nbr_offset, nbr_age, target (or None), prev_cmd, dt.
VehicleArgs = tuple[
    AnyFloat,
    AnyFloat,
    AnyFloat,
    AnyFloat,
    AnyFloat,
    AnyFloat,
    AnyFloat,
    AnyFloat | None,
    AnyFloat,
    float,
]

_F64 = np.dtype(np.float64)


def as_vec(x: NDArray[np.floating], name: str) -> FloatArray:
    """x as a finite (2,) float vector."""
    a = np.asarray(x, dtype=float)
    if a.shape != (2,) or not (np.isfinite(a[0]) and np.isfinite(a[1])):
        raise CvpfInputError(f"{name} must be a finite (2,) vector, got {x!r}")
    return a


def as_points(x: NDArray[np.floating], name: str, n: int | None = None) -> FloatArray:
    """x as finite (n, 2) (or (k, 2)) float points; an empty 1-d array is no points."""
    a = np.asarray(x, dtype=float)
    if a.ndim == 1 and a.size == 0:
        a = a.reshape(0, 2)
    if a.ndim != 2 or a.shape[1] != 2 or (n is not None and a.shape[0] != n):
        want = f"({n}, 2)" if n is not None else "(k, 2)"
        raise CvpfInputError(f"{name} must have shape {want}, got {a.shape}")
    if not np.isfinite(a).all():
        raise CvpfInputError(f"{name} must be finite")
    return a


def per_vehicle(x: NDArray[np.floating] | None, default: float, n: int, name: str) -> FloatArray:
    """An optional (n,) per-vehicle override of a positive parameter, else the parameter."""
    if x is None:
        return np.full(n, default)
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.shape != (n,) or not np.isfinite(a).all() or np.any(a <= 0):
        raise CvpfInputError(f"{name} must be {n} positive finite values")
    return a


def check_dt(dt: float) -> None:
    """dt must be a positive, finite number of seconds."""
    if not (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0):
        raise CvpfInputError(f"dt must be a positive number of seconds, got {dt!r}")


def plain_vehicle_input(args: VehicleArgs) -> bool:
    """Float64 arrays of the exact shapes and a plain positive dt (finiteness comes later)."""
    own_p, own_v, own_offset, nbr_p, nbr_v, nbr_offset, nbr_age, target, prev_cmd, dt = args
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


def checked_vehicle_inputs(args: VehicleArgs) -> VehicleArgs:
    """Full conversion and validation of `vehicle_step` input, in the documented order (own
    state and prev_cmd, target, neighbours, ages, dt); same order out as in."""
    own_p, own_v, own_offset, nbr_p, nbr_v, nbr_offset, nbr_age, target, prev_cmd, dt = args
    try:
        own = np.array((own_p, own_v, own_offset, prev_cmd), dtype=float)
    except (TypeError, ValueError):  # ragged, e.g. a (3,) position: numpy's own message
        own = np.empty(0)
    if own.shape != (4, 2) or not np.isfinite(own).all():
        raise CvpfInputError(
            "own_p, own_v, own_offset and prev_cmd must be finite (2,) vectors, got "
            f"{own_p!r}, {own_v!r}, {own_offset!r}, {prev_cmd!r}"
        )
    tg = None if target is None else as_vec(target, "target")
    npos = as_points(nbr_p, "nbr_p")
    k_in = len(npos)
    nvel = as_points(nbr_v, "nbr_v", k_in)
    noff = as_points(nbr_offset, "nbr_offset", k_in)
    age = np.asarray(nbr_age, dtype=float).reshape(-1)
    if age.shape != (k_in,) or not np.isfinite(age).all() or (age < 0.0).any():
        raise CvpfInputError(f"nbr_age must be {k_in} finite ages >= 0, got {nbr_age!r}")
    check_dt(dt)
    return own[0], own[1], own[2], npos, nvel, noff, age, tg, own[3], dt
