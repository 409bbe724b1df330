"""Closed-loop metrics of the CVPF law on the point-mass swarm (docs/metrics.md definitions).

Conditions: point masses with 0.5 s first-order velocity lag and a_max 5 m/s^2, law at 20 Hz,
states broadcast at 10 Hz with 0.1 s delay (0.6 s in the delay rows), no wind, no position
noise, default CvpfParams (s1_repulsive, normalised, delay-aware) unless stated, spacing 8 m.
Steady error: RMS e_F over the last 5 s of each phase (and over the settled part, "settled").
Usage: python bench/cvpf_closed_loop.py
"""

from __future__ import annotations

import sys

import numpy as np

from cvpf import CvpfParams, formation_error, formation_offsets
from cvpf.pointmass import (
    Phase,
    PointMassSwarm,
    RunResult,
    fly_shapes,
    min_separation,
    random_start,
    run,
    settling_time,
    threshold_for,
)


def phase_row(label: str, r: RunResult, r_coll: float) -> str:
    e = formation_error(r.p, r.offsets)
    ts = settling_time(r.t, e, r.t[0], threshold_for(r.offsets[0]))
    tail = np.sqrt(np.mean(e[r.t >= r.t[-1] - 5.0] ** 2))
    settled = np.sqrt(np.mean(e[r.t >= r.t[0] + ts] ** 2)) if np.isfinite(ts) else float("nan")
    dmin = min_separation(r.p)
    return (
        f"{label:<42}{ts:>8.1f}{tail:>12.4f}{settled:>10.3f}{dmin:>9.2f}"
        f"{'yes' if dmin <= r_coll else 'no':>10}"
    )


def main(argv: list[str] | None = None) -> int:
    p = CvpfParams()
    print(
        f"{'run / phase':<42}{'T_s (s)':>8}{'steady (m)':>12}{'settled':>10}{'d_min':>9}"
        f"{'collision':>10}"
    )
    cases = [
        (3, ["line", "triangle", "line", "triangle"], 30.0),
        (10, ["triangle", "line", "wedge"], 40.0),
        (50, ["triangle", "grid", "circle"], 50.0),
    ]
    for n, shapes, each in cases:
        sw = PointMassSwarm(random_start(n, seed=n), delay=0.1)
        for shape, r in zip(shapes, fly_shapes(sw, shapes, each, p), strict=True):
            print(phase_row(f"N={n} random start -> {shape}", r, p.r_coll))
    sw = PointMassSwarm(formation_offsets("line", 3, 8.0), delay=0.1)
    res = fly_shapes(sw, ["triangle", "line"] * 3, 15.0, p, target=np.zeros(2))
    for k, r in enumerate(res):
        print(
            phase_row(
                f"N=3 mission change {k + 1} -> {'triangle' if k % 2 == 0 else 'line'}", r, p.r_coll
            )
        )
    off = formation_offsets("line", 3, 8.0)
    start = off + np.random.default_rng(5).normal(0.0, 2.0, off.shape)
    for label, par in [
        ("delay 0.6 s, delay-aware normalised", p),
        (
            "delay 0.6 s, paper all-delayed summed",
            p.with_overrides(normalise=False, delay_aware=False),
        ),
    ]:
        r = run(PointMassSwarm(start, delay=0.6), par, [Phase(0.0, off, np.zeros(2))], 60.0)
        print(phase_row(f"N=3 {label}", r, p.r_coll))
    return 0


if __name__ == "__main__":
    sys.exit(main())
