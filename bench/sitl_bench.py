"""Benchmark `duss sitl`: CPU per vehicle and real-time factor, idle and with MAVSDK clients.

    .venv/bin/python bench/sitl_bench.py                     # N = 1 10 50 100 200 idle, 1 10 50 with clients
    .venv/bin/python bench/sitl_bench.py --counts 100 --clients-counts 10 --window 10

Idle still costs the stream sends: like PX4, every link streams its default rates to
127.0.0.1:14540+i / 14550 whether anyone listens or not. With clients, one MAVSDK 4.1 instance
per vehicle (spread over a few client processes) connects, streams offboard velocity setpoints
at MAVSDK's 20 Hz, starts OFFBOARD, arms and climbs slowly. CPU is read from /proc via psutil for
the simulator process alone (clients reported separately); RTF = simulated seconds / wall
seconds over the window, from the simulator's status prints; "%core/sim-s" = CPU per simulated
second, the cost that is left when a busy machine starves the simulator (RTF < 1). The machine
may be shared: the load average is printed with each row so noisy rows can be recognised.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parent.parent
BASE = 55000  # far from the test port blocks (20000..28000) and other helpers


def sim_argv(n: int, status_s: float, extra: list[str]) -> list[str]:
    return [
        sys.executable,
        "-m",
        "duss",
        "sitl",
        "--count",
        str(n),
        "--api-remote-base",
        str(BASE),
        "--api-local-base",
        str(BASE + 1000),
        "--gcs-local-base",
        str(BASE + 2000),
        "--gcs-port",
        str(BASE + 3000),
        "--status-interval",
        str(status_s),
        *extra,
    ]


def read_status(proc: subprocess.Popen[str], until: float) -> list[tuple[float, float]]:
    """(wall, sim) pairs from the status lines printed until `until` (monotonic)."""
    out: list[tuple[float, float]] = []
    assert proc.stdout is not None
    os.set_blocking(proc.stdout.fileno(), False)
    buf = ""
    while time.monotonic() < until:
        try:
            chunk = proc.stdout.read()
        except (BlockingIOError, TypeError):
            chunk = None
        if chunk:
            buf += chunk
            *lines, buf = buf.split("\n")
            for line in lines:
                m = re.match(r"--- t=\s*([0-9.]+)s", line)
                if m:
                    out.append((time.monotonic(), float(m.group(1))))
        time.sleep(0.02)
    return out


async def _client(port: int, climb: bool) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityNedYaw

    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await m.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = await m.first_autopilot(timeout_s=30.0)
    if system is None:
        raise SystemExit(f"no autopilot on {port}")
    off, act = OffboardAsync(system), ActionAsync(system)
    await off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, -0.3 if climb else 0.0, 0.0))
    await off.start()
    if climb:
        for _ in range(20):
            try:
                await act.arm()
                break
            except Exception:
                await asyncio.sleep(0.5)
    while True:
        await asyncio.sleep(1.0)


async def _worker(ports: list[int]) -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):  # MAVSDK's threads would outlive a normal exit
        signal.signal(sig, lambda *_: os._exit(0))
    tasks = [asyncio.create_task(_client(p, True)) for p in ports]
    await asyncio.sleep(0)
    print("ready", flush=True)
    await asyncio.gather(*tasks)


def measure(
    n: int, clients: int, warmup: float, window: float, procs_per: int, extra: list[str]
) -> dict[str, float]:
    sim = subprocess.Popen(
        sim_argv(n, 1.0, extra),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    workers: list[subprocess.Popen[str]] = []
    try:
        if clients:
            ports = [BASE + i for i in range(n)]
            k = max(1, min(procs_per, n))
            for j in range(k):
                mine = ports[j::k]
                workers.append(
                    subprocess.Popen(
                        [sys.executable, __file__, "--worker", *map(str, mine)],
                        cwd=ROOT,
                        stdout=subprocess.DEVNULL,
                        stderr=subprocess.DEVNULL,
                        start_new_session=True,
                    )
                )
        read_status(sim, time.monotonic() + warmup)  # discard the warm-up lines
        ps = psutil.Process(sim.pid)
        wps = [psutil.Process(w.pid) for w in workers]
        c0 = ps.cpu_times()
        wc0 = [sum(p.cpu_times()[:2]) for p in wps]
        t0 = time.monotonic()
        status = read_status(sim, t0 + window)
        t1 = time.monotonic()
        c1 = ps.cpu_times()
        wc1 = [sum(p.cpu_times()[:2]) for p in wps]
        cpu = (c1.user - c0.user + c1.system - c0.system) / (t1 - t0)
        if len(status) >= 2:
            rtf = (status[-1][1] - status[0][1]) / (status[-1][0] - status[0][0])
        else:
            rtf = float("nan")
        ccpu = (sum(wc1) - sum(wc0)) / (t1 - t0) if wps else 0.0
        return {"cpu": cpu, "rtf": rtf, "client_cpu": ccpu, "load": os.getloadavg()[0]}
    finally:
        for p in [*workers, sim]:
            try:
                os.killpg(p.pid, 2)
            except ProcessLookupError:
                pass
        for p in [*workers, sim]:
            try:
                p.wait(timeout=8)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, 9)
                p.wait()


def main() -> int:
    global BASE  # --port-base moves the private block
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--counts", type=int, nargs="*", default=[1, 10, 50, 100, 200])
    ap.add_argument("--clients-counts", type=int, nargs="*", default=[1, 10, 50])
    ap.add_argument("--warmup", type=float, default=4.0)
    ap.add_argument("--window", type=float, default=8.0)
    ap.add_argument("--client-procs", type=int, default=4)
    ap.add_argument("--sim-args", default="", help="extra `duss sitl` flags, e.g. '--rate-cap 50'")
    ap.add_argument("--worker", type=int, nargs="*", help=argparse.SUPPRESS)
    ap.add_argument(
        "--port-base",
        type=int,
        default=BASE,
        help=f"first loopback port; the simulator uses 4 ranges of N from it (default {BASE})",
    )
    a = ap.parse_args()
    BASE = a.port_base
    if a.worker:
        try:
            asyncio.run(_worker(a.worker))
        except KeyboardInterrupt:
            pass
        return 0
    extra = a.sim_args.split()
    print(
        f"duss sitl benchmark on {psutil.cpu_count()} cores; window {a.window:.0f} s "
        f"after {a.warmup:.0f} s warm-up; extra sim flags: {extra or 'none'}"
    )
    print(
        f"{'N':>5} {'clients':>8} {'sim %core':>10} {'%core/veh':>10} {'RTF':>7} "
        f"{'%core/sim-s':>12} {'client %core':>13} {'load1':>6}"
    )
    rows = [(n, 0) for n in a.counts] + [(n, 1) for n in a.clients_counts]
    for n, cl in rows:
        warm = a.warmup + (n * 0.15 if cl else 0.0)
        r = measure(n, cl, warm, a.window, a.client_procs, extra)
        print(
            f"{n:>5} {('yes' if cl else 'idle'):>8} {r['cpu'] * 100:>10.1f} "
            f"{r['cpu'] * 100 / n:>10.2f} {r['rtf']:>7.3f} "
            f"{r['cpu'] * 100 / max(r['rtf'], 1e-3):>12.1f} "
            f"{r['client_cpu'] * 100:>13.1f} "
            f"{r['load']:>6.2f}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
