"""Agent CPU per vehicle: N `duss agent` processes flying a formation against `duss sitl`.

For each N: start the simulator and N agents, take off, form up (grid), then measure over a
window while the formation holds: CPU of every agent process (psutil, % of one core), the
simulator's CPU, and each agent's control period p50/p99 and missed deadlines (from its log).

    .venv/bin/python bench/agent_cpu.py --counts 3 10 20 --window 20

Prints one table row per N. Uses loopback ports from --base (default 40000) upwards.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.machine import machine_line
from duss.launch import ProcessGroup
from flightlog import read_flight
from swarmconfig import LinkConfig
from swarmlink import Command
from tests.agent.driver import Flight, flight, tolerant_agent


class Ports:
    """The PortBlock layout of tests/conftest.py, at a fixed base."""

    def __init__(self, base: int) -> None:
        self.api_remote, self.api_local, self.gcs_local = base, base + 100, base + 200
        self.gcs_remote, self.link_gcs, self.link_vehicle = base + 300, base + 301, base + 302


def _cpu(procs: list[psutil.Process]) -> list[float]:
    return [p.cpu_times().user + p.cpu_times().system for p in procs]


async def measure(
    n: int,
    base: int,
    window: float,
    spacing: float,
    control_hz: float,
    state_hz: float,
    keep: bool = False,
) -> dict[str, float]:
    tmp = tempfile.mkdtemp(prefix="duss-bench-")
    try:
        return await _measure(n, base, window, spacing, control_hz, state_hz, Path(tmp))
    finally:
        if keep:
            print(f"(kept {tmp})", flush=True)
        else:
            shutil.rmtree(tmp, ignore_errors=True)


async def _measure(
    n: int, base: int, window: float, spacing: float, control_hz: float, state_hz: float, tmp: Path
) -> dict[str, float]:
    with ProcessGroup(log_dir=tmp / "proc-logs") as procs:
        agent = tolerant_agent(
            gcs_loss_hold_s=30.0, gcs_loss_land_s=60.0, control_rate_hz=control_hz
        )
        link = LinkConfig(state_rate_hz=state_hz)
        async with flight(
            procs, Ports(base), tmp, n, altitude=5.0, agent=agent, link=link, sim_spacing=spacing
        ) as f:
            t0 = time.monotonic()
            await f.take_off(timeout=120.0)
            t_air = time.monotonic() - t0
            d = f.driver
            await d.send(Command.set_formation(d.new_id(), "grid", spacing))
            await d.wait_for(f.driver.all_in(f.vids, "formation"), 30, "formation")
            await asyncio.sleep(5.0)  # let it settle before measuring
            agents = [psutil.Process(c.pid) for c in f.agents.values()]
            sim = psutil.Process(f.sim.pid)
            a0, s0, w0 = _cpu(agents), _cpu([sim])[0], time.monotonic()
            t_start = time.time() - f.epoch
            await asyncio.sleep(window)
            a1, s1, w1 = _cpu(agents), _cpu([sim])[0], time.monotonic()
            t_end = time.time() - f.epoch
            states = dict(d.states)
            for c in f.agents.values():
                procs.stop(c)
            flight_result = _periods(f, t_start, t_end)
        wall = w1 - w0
        per_agent = [100.0 * (b - a) / wall for a, b in zip(a0, a1, strict=True)]
        in_form = sum(1 for s in states.values() if s.agent_state == "formation")
        return {
            "n": n,
            "takeoff_s": t_air,
            "in_formation": in_form,
            "agent_cpu_mean": float(np.mean(per_agent)),
            "agent_cpu_max": float(np.max(per_agent)),
            "sim_cpu": 100.0 * (s1 - s0) / wall,
            **flight_result,
        }


def _periods(f: Flight, t_start: float, t_end: float) -> dict[str, float]:
    fl = read_flight(f.run_dir)
    periods: list[np.ndarray] = []
    missed = 0
    for v in fl.vehicles.values():
        t = np.asarray(v.columns["t"], dtype=float)
        lp = np.asarray(v.columns["loop_period"], dtype=float)
        md = np.asarray(v.columns["missed_deadlines"], dtype=float)
        sel = (t >= t_start) & (t <= t_end) & np.isfinite(lp)
        periods.append(lp[sel])
        if sel.any():
            missed += int(md[sel].max() - md[sel].min())
    allp = np.concatenate(periods) * 1000.0 if periods else np.array([math.nan])
    return {
        "period_p50_ms": float(np.percentile(allp, 50)),
        "period_p99_ms": float(np.percentile(allp, 99)),
        "period_max_ms": float(allp.max()),
        "missed": missed,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--counts", type=int, nargs="+", default=[3, 10, 20])
    ap.add_argument("--window", type=float, default=20.0, help="measurement window, s")
    ap.add_argument("--base", type=int, default=40000, help="first loopback port")
    ap.add_argument("--spacing", type=float, default=8.0)
    ap.add_argument("--control-hz", type=float, default=20.0, help="agent.control_rate_hz")
    ap.add_argument("--state-hz", type=float, default=10.0, help="link.state_rate_hz")
    ap.add_argument("--keep", action="store_true", help="keep the run directories (printed)")
    a = ap.parse_args()
    cores = psutil.cpu_count() or 1
    print(machine_line("before"), flush=True)
    print(
        f"agent CPU per vehicle, {cores} cores, control {a.control_hz:g} Hz, state "
        f"{a.state_hz:g} Hz, load before start {os.getloadavg()[0]:.1f}, "
        f"window {a.window:g} s in formation (grid, {a.spacing:g} m)"
    )
    print(
        "|  N | in formation | agent CPU mean % | agent CPU max % | sim CPU % | period p50 ms "
        "| period p99 ms | period max ms | missed | takeoff s |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for n in a.counts:
        r = asyncio.run(measure(n, a.base, a.window, a.spacing, a.control_hz, a.state_hz, a.keep))
        print(
            f"| {n} | {r['in_formation']} | {r['agent_cpu_mean']:.1f} | {r['agent_cpu_max']:.1f} "
            f"| {r['sim_cpu']:.1f} | {r['period_p50_ms']:.1f} | {r['period_p99_ms']:.1f} "
            f"| {r['period_max_ms']:.1f} | {r['missed']} | {r['takeoff_s']:.1f} |",
            flush=True,
        )
    print(machine_line("after"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
