"""Gain design for real PX4: candidate CVPF gains / velocity-bias observer, replayed offline.

Each candidate flies every formation phase of a recorded `duss demo --px4` run again in the
replay of bench/px4_lab.py: the law (cvpf.swarm_step, 20 Hz) on the PX4-like velocity loop
identified on real PX4 (Px4Plant, checked by px4_error_budget.py against the run: per-phase e_F
within ~10 %), from the recorded start of each phase, driven by the c = dp/dt - v measured for
each vehicle in that run. Printed per candidate: steady e_F (metrics.md, on the replay), worst
settling time, d_min; and with c off and neighbour states 0.6 s old (the impaired link's worst
delay): steady e_F and whether it settles (delay robustness).
Also printed first, without any run: the linear design of each gain set, the differential mode
of N vehicles in normalised all-to-all consensus on Px4Plant's loop (docs/cvpf.md, "Gains"):
cmd = -a e - b de/dt, a = 1/zoom + zoom Kp K N/(N-1), b = zoom Kp N/(N-1), loop
L = a G / (s (1 + b G)); crossover, phase margin and |S| = |1/(1+L)| in the wander band.
Usage: python bench/px4_gain_design.py [RUN_DIR] [--candidates NAME ...] [--count N]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
from px4_lab import Px4Plant, load_phases, replay, settle_and_steady

from cvpf import CvpfParams
from report.api import analyse

#: name -> (cvpf overrides, observer bandwidth rad/s or None)
CANDIDATES: dict[str, tuple[dict[str, float], float | None]] = {
    "paper (Kp 1.2, K 0.1)": ({}, None),
    "paper + observer 1": ({}, 1.0),
    "paper + observer 2": ({}, 2.0),
    "paper + observer 3": ({}, 3.0),
    "Kp 0.6": ({"k_velocity": 0.6}, None),
    "Kp 0.3": ({"k_velocity": 0.3}, None),
    "Kp 0.3, K 1": ({"k_velocity": 0.3, "k_formation": 1.0}, None),
    "Kp 0.6, K 1": ({"k_velocity": 0.6, "k_formation": 1.0}, None),
    "Kp 0.6 + observer 2": ({"k_velocity": 0.6}, 2.0),
    "Kp 0.3 + observer 2": ({"k_velocity": 0.3}, 2.0),
    "Kp 0.6, K 1 + observer 2": ({"k_velocity": 0.6, "k_formation": 1.0}, 2.0),
    "Kp 0.3, K 1 + observer 2": ({"k_velocity": 0.3, "k_formation": 1.0}, 2.0),
    "Kp 0.6, K 0.5 + observer 2": ({"k_velocity": 0.6, "k_formation": 0.5}, 2.0),
    "Kp 0.6, K 2 + observer 2": ({"k_velocity": 0.6, "k_formation": 2.0}, 2.0),
    "Kp 1.2, K 1 + observer 2": ({"k_velocity": 1.2, "k_formation": 1.0}, 2.0),
    "Kp 0.6, K 1 + observer 3": ({"k_velocity": 0.6, "k_formation": 1.0}, 3.0),
    "Kp 0.6, K 1.5 + observer 3": ({"k_velocity": 0.6, "k_formation": 1.5}, 3.0),
    "Kp 0.6, K 1.5 + observer 2": ({"k_velocity": 0.6, "k_formation": 1.5}, 2.0),
}


def _rms(values: list[float]) -> float:
    v = [x for x in values if x is not None and math.isfinite(x)]
    return math.sqrt(sum(x * x for x in v) / len(v)) if v else math.nan


def loop_design(
    kp: float, k: float, zoom: float, n: int, plant: Px4Plant
) -> tuple[float, float, float, float, list[float]]:
    """(a, b, crossover rad/s, phase margin deg, |S| at 0.04, 0.1, 0.13 Hz) of the linear
    differential mode (module doc)."""
    lam = n / (n - 1)
    a = 1.0 / zoom + zoom * kp * k * lam
    b = zoom * kp * lam
    w = np.logspace(-2, 1.5, 20000)
    s = 1j * w
    g = (
        (plant.kp * s + plant.ki)
        / (s * s + (plant.kp + plant.drag) * s + plant.ki)
        * np.exp(-plant.dead * s)
    )
    loop = a * g / (s * (1 + b * g))
    kc = int(np.argmin(np.abs(np.abs(loop) - 1.0)))
    pm = 180.0 + float(np.degrees(np.angle(loop[kc])))
    sens = np.abs(1.0 / (1.0 + loop))
    return (
        a,
        b,
        float(w[kc]),
        pm,
        [float(np.interp(2 * np.pi * f, w, sens)) for f in (0.04, 0.1, 0.13)],
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path, nargs="?", default=None)
    ap.add_argument("--count", type=int, default=3, help="vehicles of the linear design")
    ap.add_argument("--candidates", nargs="*", default=list(CANDIDATES))
    ap.add_argument(
        "--delay", type=float, default=0.6, help="neighbour delay of the robustness check, s"
    )
    a = ap.parse_args(argv)
    plant = Px4Plant()
    print(f"linear design, {a.count} vehicles, plant {plant.describe()}")
    print(
        f"{'Kp, K':<12}{'a (1/s)':>9}{'b':>7}{'a/(1+b)':>9}{'crossover':>11}{'PM (deg)':>10}"
        f"{'|S| 0.04 Hz':>13}{'0.1 Hz':>8}{'0.13 Hz':>9}"
    )
    seen = set()
    for name in a.candidates:
        over, _ = CANDIDATES[name]
        kp, k = over.get("k_velocity", 1.2), over.get("k_formation", 0.1)
        if (kp, k) in seen:
            continue
        seen.add((kp, k))
        la, lb, wc, pm, sens = loop_design(kp, k, 0.6, a.count, plant)
        print(
            f"{f'{kp:g}, {k:g}':<12}{la:>9.3f}{lb:>7.3f}{la / (1 + lb):>9.3f}{wc:>11.2f}"
            f"{pm:>10.0f}" + "".join(f"{v:>{w}.2f}" for v, w in zip(sens, (13, 8, 9), strict=True))
        )
    if a.run_dir is None:
        return 0
    an = analyse(a.run_dir)
    phases = load_phases(an)
    base = an.metrics.conditions.get("cvpf")
    base_params = CvpfParams.from_mapping(base) if isinstance(base, dict) else CvpfParams()
    print(f"\nrun {a.run_dir}: {len(phases)} phases; plant {plant.describe()}; measured c")
    print(
        f"{'candidate':<30}{'steady e_F':>11}{'T_s max':>9}{'d_min':>7}"
        f"{f'  | delay {a.delay:g} s: steady':>24}{'T_s max':>9}"
    )
    for name in a.candidates:
        over, obs = CANDIDATES[name]
        params = base_params.with_overrides(**over) if over else base_params
        steady, settle, dmins, steady_d, settle_d = [], [], [], [], []
        for ph in phases:
            e, dmin = replay(ph.t, ph.p0, ph.v0, ph.offsets, ph.target, params, plant, ph.c, obs)
            ts, st = settle_and_steady(ph.t, e, ph.threshold)
            steady.append(st)
            settle.append(ts if ts is not None else math.inf)
            dmins.append(dmin)
            e2, _ = replay(
                ph.t,
                ph.p0,
                ph.v0,
                ph.offsets,
                ph.target,
                params,
                plant,
                None,
                obs,
                nbr_delay=a.delay,
            )
            ts2, st2 = settle_and_steady(ph.t, e2, ph.threshold)
            steady_d.append(st2)
            settle_d.append(ts2 if ts2 is not None else math.inf)
        print(
            f"{name:<30}{_rms(steady):>11.3f}{max(settle):>9.1f}{min(dmins):>7.2f}"
            f"{_rms(steady_d):>24.3f}{max(settle_d):>9.1f}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
