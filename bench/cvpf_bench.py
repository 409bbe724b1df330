"""CVPF step cost: whole-swarm step for N = 10 ... 10,000 (~30 neighbours each) and one vehicle.

Targets (issue 2, this 2-core machine): N = 10,000 <= 60 ms; one vehicle, 50 neighbours <= 100 us.
Prints a table; timings are medians of repeated runs (warm caches, default parameters).
Usage: python bench/cvpf_bench.py [--repeat K]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable

import numpy as np

from cvpf import CvpfParams, formation_offsets, neighbour_pairs, swarm_step, vehicle_step

NEIGHBOURS = 30


def median_time(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    """(wall, cpu) medians: on a shared machine the CPU time shows the cost without the queue."""
    fn()
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return float(np.median(wall)), float(np.median(cpu))


def swarm_case(n: int, params: CvpfParams, rng: np.random.Generator) -> tuple:
    r = params.comm_range
    side = np.sqrt(n * np.pi * r * r / NEIGHBOURS) if n > NEIGHBOURS else r / 2
    p = rng.uniform(0.0, side, (n, 2))
    v = rng.normal(0.0, 1.0, (n, 2))
    off = formation_offsets("grid", n, 8.0)
    prev = rng.normal(0.0, 1.0, (n, 2))
    mean_k = 2 * len(neighbour_pairs(p, r)) / n
    return p, v, off, prev, mean_k


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=15)
    args = ap.parse_args(argv)
    params = CvpfParams()
    rng = np.random.default_rng(0)
    target = np.array([10.0, 5.0])
    load = os.getloadavg()[0]
    print(f"load average {load:.2f} on {os.cpu_count()} cores (wall time suffers when > cores)")
    print(f"{'case':<26}{'neighbours':>11}{'wall':>12}{'cpu':>12}{'target':>10}{'ok (cpu)':>9}")
    for n in (10, 100, 1_000, 10_000):
        p, v, off, prev, k = swarm_case(n, params, rng)
        rep = max(3, args.repeat // (4 if n >= 10_000 else 1))
        t, c = median_time(
            lambda p=p, v=v, off=off, prev=prev: swarm_step(p, v, off, target, prev, 0.05, params),
            rep,
        )
        tgt = "60 ms" if n == 10_000 else ""
        ok = ("yes" if c <= 0.060 else "NO") if n == 10_000 else ""
        print(
            f"{'swarm_step N=' + format(n, ','):<26}{k:>11.1f}{t * 1e3:>9.3f} ms"
            f"{c * 1e3:>9.3f} ms{tgt:>10}{ok:>9}"
        )
    for k in (10, 50):
        nbr_p = rng.uniform(-25.0, 25.0, (k, 2))
        nbr_v = rng.normal(0.0, 1.0, (k, 2))
        nbr_o = rng.uniform(-25.0, 25.0, (k, 2))
        age = rng.uniform(0.0, 0.3, k)
        own = np.array([0.5, -0.3])

        def one(nbr_p=nbr_p, nbr_v=nbr_v, nbr_o=nbr_o, age=age, own=own) -> object:
            return vehicle_step(own, own, own, nbr_p, nbr_v, nbr_o, age, target, own, 0.05, params)

        t, _ = median_time(one, args.repeat * 20)
        # process_time is too coarse for one call: time 200 calls as one unit
        _, c = median_time(lambda one=one: [one() for _ in range(200)], 7)
        c /= 200
        tgt = "100 us" if k == 50 else ""
        ok = ("yes" if c <= 100e-6 else "NO") if k == 50 else ""
        print(
            f"{'vehicle_step k=' + str(k):<26}{k:>11d}{t * 1e6:>9.1f} us{c * 1e6:>9.1f} us"
            f"{tgt:>10}{ok:>9}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
