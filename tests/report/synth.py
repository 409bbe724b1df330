"""Synthetic flights for the report tests: exact trajectories logged through FlightLogWriter.

Each vehicle logs at its own rate with its own phase offset (as real agents do), so the tests
also exercise resampling onto the common grid.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from flightlog import EventLogWriter, FlightLogWriter, vehicle_log_path

Row = dict[str, Any]


def write_flight(
    run: Path,
    ids: tuple[int, ...],
    t_end: float,
    row: Callable[[int, float], Row | None],
    rate: float = 20.0,
    events: tuple[tuple[float, str, str], ...] = (),
    extra_columns: tuple[str, ...] = (),
) -> Path:
    """Log row(vid, t) for t = phase_i + k/rate up to t_end (None skips a tick)."""
    run.mkdir(parents=True, exist_ok=True)
    for n, vid in enumerate(ids):
        phase = 0.0137 * (n + 1) % (1.0 / rate)
        with FlightLogWriter(vehicle_log_path(run, vid), extra_columns, vehicle=vid) as w:
            for t in np.arange(phase, t_end, 1.0 / rate):
                r = row(vid, float(t))
                if r is not None:
                    w.write({"t": float(t), **r})
    if events:
        with EventLogWriter(run / "events.csv") as ev:
            for t, kind, detail in events:
                ev.log(t, None, kind, detail)
    return run


LINE3 = {1: (-8.0, 0.0), 2: (0.0, 0.0), 3: (8.0, 0.0)}


def formation_row(
    px: float,
    py: float,
    slot: tuple[float, float],
    *,
    formation: str = "line",
    state: str = "formation",
    z: float = 10.0,
    armed: bool = True,
    in_air: bool = True,
    vx: float = 0.0,
    vy: float = 0.0,
    target: tuple[float, float] | None = None,
    spacing: float = 8.0,
) -> Row:
    r: Row = {
        "x": px,
        "y": py,
        "z": z,
        "vx": vx,
        "vy": vy,
        "vz": 0.0,
        "slot_x": slot[0],
        "slot_y": slot[1],
        "formation": formation,
        "state": state,
        "armed": armed,
        "in_air": in_air,
        "mode": "offboard",
        "spacing": spacing,
    }
    if target is not None:
        r["target_x"], r["target_y"] = target
    return r
