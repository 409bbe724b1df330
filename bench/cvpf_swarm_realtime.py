"""Can the pure algorithm keep up with 20 Hz for a big swarm? Point-mass swarm, law + physics.

For N = 1,000 and 10,000 (about 30 neighbours each, R = 50 m) runs the closed loop of
cvpf.pointmass (law at 20 Hz, 5 physics substeps, states broadcast at 10 Hz) and reports steps
per second against the 20 steps/s real time needs: once with fresh states (no delay: the fast
symmetric path of swarm_step) and once with 0.1 s delayed, extrapolated messages.
Usage: python bench/cvpf_swarm_realtime.py [--steps K]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from cvpf import CvpfParams, formation_offsets, swarm_step
from cvpf.pointmass import PointMassSwarm

RATE_HZ = 20.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=40)
    args = ap.parse_args(argv)
    params = CvpfParams()
    rng = np.random.default_rng(1)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    print(f"{'N':>7}{'messages':>12}{'law ms':>9}{'step ms':>9}{'steps/s':>9}{'x real time':>13}")
    for n in (1_000, 10_000):
        side = np.sqrt(n * np.pi * params.comm_range**2 / 30)
        p0 = rng.uniform(0.0, side, (n, 2))
        off = formation_offsets("grid", n, 8.0)  # slot order as laid out (no assignment)
        target = p0.mean(axis=0)
        for delay in (None, 0.1):
            sw = PointMassSwarm(p0, delay=delay or 0.0)
            prev = np.zeros((n, 2))
            law = 0.0
            t0 = time.perf_counter()
            for _ in range(args.steps):
                c0 = time.perf_counter()
                if delay is None:
                    cmd = swarm_step(sw.p, sw.v, off, target, prev, 1 / RATE_HZ, params)
                else:
                    mp, mv, age = sw.messages()
                    cmd = swarm_step(
                        sw.p, sw.v, off, target, prev, 1 / RATE_HZ, params, age, nbr_p=mp, nbr_v=mv
                    )
                law += time.perf_counter() - c0
                sw.advance(cmd, 1 / RATE_HZ)
                prev = cmd
            wall = time.perf_counter() - t0
            sps = args.steps / wall
            label = "fresh" if delay is None else f"{delay} s late"
            print(
                f"{n:>7,}{label:>12}{law / args.steps * 1e3:>9.1f}"
                f"{wall / args.steps * 1e3:>9.1f}{sps:>9.1f}{sps / RATE_HZ:>12.2f}x"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
