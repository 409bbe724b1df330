"""How long logging and scoring take as the swarm grows (flightlog writer, reader, report).

A synthetic formation flight (grid formation, noise, one formation change) is logged for N
vehicles at 20 Hz for a given duration, then read back, scored and plotted. Prints a table,
after the cost of one agent control tick's row (all of an agent's columns, Python floats, the
15 that change every tick changing): the row an agent host writes 20 times a second per vehicle.

    .venv/bin/python bench/report_speed.py [--counts 3,10,30,100] [--duration 120]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from agent.outbound import EXTRA_COLUMNS
from flightlog import FlightLogWriter, read_flight, vehicle_log_path
from report import compute, write_plots

#: An agent's row in formation flight; TICK_CHANGING are the cells that change every tick.
TICK_ROW: dict[str, object] = {
    "t": 12.345678, "mode": "OFFBOARD", "armed": True, "x": 1.2345678, "y": -3.4567891,
    "z": 6.0012, "vx": 0.01234, "vy": -0.0023, "vz": 0.0001, "cmd_vx": 0.1, "cmd_vy": -0.2,
    "cmd_vz": 0.0, "slot_x": 8.0, "slot_y": 16.0, "formation": "grid",
    "neighbours": (2, 3, 7, 8, 9), "state": "formation", "in_air": True, "battery": 0.93,
    "target_x": 10.0, "target_y": 20.0, "loop_period": 0.0500123, "missed_deadlines": 0,
    "nbr_age_max": 0.0834, "spacing": 8.0, "failsafe": "", "offset_x": 0.0, "offset_y": 8.0,
    "members": tuple(range(1, 26)), "cvpf_version": 1, "vbias_x": 0.001, "vbias_y": -0.002,
}  # fmt: skip
TICK_CHANGING = ("t", "x", "y", "z", "vx", "vy", "vz", "cmd_vx", "cmd_vy", "cmd_vz",
                 "loop_period", "nbr_age_max", "vbias_x", "vbias_y", "battery")  # fmt: skip


def tick_row_cost(run: Path, rows: int = 20_000) -> float:
    """Seconds per agent tick row written (rows built beforehand, not timed)."""
    rng = np.random.default_rng(2)
    noise = rng.normal(0.0, 0.01, (rows, len(TICK_CHANGING))).tolist()
    built = [{**TICK_ROW, **dict(zip(TICK_CHANGING, n, strict=True))} for n in noise]
    with FlightLogWriter(run / "tick.csv", EXTRA_COLUMNS, vehicle=1) as w:
        t0 = time.perf_counter()
        for row in built:
            w.write(row)
        return (time.perf_counter() - t0) / rows


def grid_offsets(n: int, spacing: float) -> np.ndarray:
    side = math.ceil(math.sqrt(n))
    o = np.array([[(k % side) * spacing, (k // side) * spacing] for k in range(n)], float)
    return o - o.mean(axis=0)


def write_logs(run: Path, n: int, duration: float, rate: float = 20.0) -> tuple[float, float]:
    """Returns (seconds per row written, bytes on disk)."""
    rng = np.random.default_rng(1)
    o1, o2 = grid_offsets(n, 8.0), grid_offsets(n, 10.0)
    rows = 0
    t0 = time.perf_counter()
    for i in range(n):
        phase = rng.uniform(0, 1 / rate)
        with FlightLogWriter(vehicle_log_path(run, i + 1), vehicle=i + 1) as w:
            for t in np.arange(phase, duration, 1 / rate):
                o = o1[i] if t < duration / 2 else o2[i]
                err = rng.normal(0, 0.1, 2) + (
                    3.0 * math.exp(-(t - duration / 2) / 3) if t >= duration / 2 else 0.0
                )
                w.write(
                    {
                        "t": t,
                        "mode": "offboard",
                        "armed": True,
                        "in_air": True,
                        "state": "formation",
                        "x": o[0] + err[0],
                        "y": o[1] + err[1],
                        "z": 10.0,
                        "vx": 0.1,
                        "vy": 0.0,
                        "vz": 0.0,
                        "cmd_vx": 0.1,
                        "cmd_vy": 0.0,
                        "cmd_vz": 0.0,
                        "slot_x": o[0],
                        "slot_y": o[1],
                        "formation": "grid",
                        "spacing": 8.0 if t < duration / 2 else 10.0,
                        "neighbours": (1, 2, 3),
                        "loop_period": 0.05,
                        "missed_deadlines": 0,
                    }
                )
                rows += 1
    dt = time.perf_counter() - t0
    size = sum(f.stat().st_size for f in run.glob("*.csv"))
    return dt / rows, size


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--counts", default="3,10,30,100")
    ap.add_argument("--duration", type=float, default=120.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        print(f"agent control tick row: {tick_row_cost(Path(d)) * 1e6:.1f} us")
    print(f"flight of {args.duration:g} s, 20 Hz logs per vehicle, metrics on a 10 Hz grid")
    print(
        f"{'N':>5} {'write us/row':>13} {'MB':>7} {'read s':>8} {'score s':>8} {'plots s':>8} "
        f"{'steady e_F m':>13} {'d_min m':>8}"
    )
    for n in (int(c) for c in args.counts.split(",")):
        with tempfile.TemporaryDirectory() as d:
            run = Path(d)
            per_row, size = write_logs(run, n, args.duration)
            t0 = time.perf_counter()
            flight = read_flight(run)
            t1 = time.perf_counter()
            an = compute(flight)
            t2 = time.perf_counter()
            write_plots(an, run)
            t3 = time.perf_counter()
            m = an.metrics
            print(
                f"{n:>5} {per_row * 1e6:>13.1f} {size / 1e6:>7.1f} {t1 - t0:>8.2f} "
                f"{t2 - t1:>8.2f} {t3 - t2:>8.2f} {m.steady_formation_error_m or math.nan:>13.3f} "
                f"{m.min_separation_m or math.nan:>8.2f}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
