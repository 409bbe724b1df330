"""Run every benchmark in bench/ at modest sizes, one after the other, and print their numbers.

`make bench` runs this. Each script runs as its own process with arguments small enough that the
whole set finishes in about ten minutes on a 2-core machine (the scripts' own defaults measure
bigger swarms and take much longer: run a script by hand for those). Progress goes to the
terminal as each script starts and ends; each script prints its own table as it goes, and a
summary of what ran, how long it took and whether it succeeded comes at the end.

    .venv/bin/python bench/run_all.py                    # everything, modest sizes
    .venv/bin/python bench/run_all.py --only link report # a subset, by name
    .venv/bin/python bench/run_all.py --list             # what would run, with its arguments
    .venv/bin/python bench/run_all.py --port-base 52000  # keep the flights on a private block

Exit status: 0 if every script succeeded, 1 otherwise (the failing ones are named).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


@dataclass(frozen=True)
class Bench:
    name: str
    script: str
    args: tuple[str, ...]
    port_flag: str | None = None  # the script's option for its first loopback port
    what: str = ""


#: Modest sizes: enough to show each number, short enough to run them all.
BENCHES: tuple[Bench, ...] = (
    Bench("cvpf", "cvpf_bench.py", ("--repeat", "3"), what="CVPF step cost, N = 10 .. 10,000"),
    Bench("closed_loop", "cvpf_closed_loop.py", (), what="closed-loop formation metrics"),
    Bench(
        "realtime",
        "cvpf_swarm_realtime.py",
        ("--steps", "10"),
        what="law + physics steps/s for 1,000 and 10,000 vehicles",
    ),
    Bench(
        "link",
        "link_bench.py",
        ("--seconds", "0.5", "--receivers", "20", "--rounds", "10"),
        what="swarm-link codec throughput and loopback latency",
    ),
    Bench(
        "report",
        "report_speed.py",
        ("--counts", "3,10", "--duration", "30"),
        what="flight log write / read / score / plot time",
    ),
    Bench(
        "sitl",
        "sitl_bench.py",
        ("--counts", "1", "10", "--clients-counts", "1", "--warmup", "2", "--window", "4"),
        port_flag="--port-base",
        what="simulator CPU and real-time factor",
    ),
    Bench(
        "agent_cpu",
        "agent_cpu.py",
        ("--counts", "3", "--window", "10"),
        port_flag="--base",
        what="agent CPU and control period in formation",
    ),
    Bench(
        "land_all",
        "land_all.py",
        ("--counts", "3", "--loss", "0", "--trials", "1"),
        port_flag="--port-base",
        what="EMERGENCY LAND-ALL latency, full stack",
    ),
    Bench(
        "swarm_scale",
        "swarm_scale.py",
        ("--counts", "3", "--window", "10"),
        port_flag="--port-base",
        what="full stack in formation: CPU, RTF, e_F",
    ),
)


def command(b: Bench, port_base: int | None) -> list[str]:
    argv = [sys.executable, str(HERE / b.script), *b.args]
    if port_base is not None and b.port_flag:
        argv += [b.port_flag, str(port_base)]
    return argv


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--only",
        nargs="+",
        metavar="NAME",
        help=f"run only these ({', '.join(b.name for b in BENCHES)})",
    )
    ap.add_argument(
        "--port-base",
        type=int,
        default=None,
        help="first loopback port for the benchmarks that start processes "
        "(default: each script's own)",
    )
    ap.add_argument("--list", action="store_true", help="print what would run and exit")
    args = ap.parse_args(argv)
    chosen = list(BENCHES)
    if args.only:
        unknown = sorted(set(args.only) - {b.name for b in BENCHES})
        if unknown:
            ap.error(
                f"unknown benchmark(s) {', '.join(unknown)}; "
                f"known: {', '.join(b.name for b in BENCHES)}"
            )
        chosen = [b for b in BENCHES if b.name in args.only]
    if args.list:
        for b in chosen:
            print(f"{b.name:12} {' '.join(command(b, args.port_base)[1:])}")
        return 0

    env = dict(os.environ, PYTHONUNBUFFERED="1")
    results: list[tuple[Bench, int, float]] = []
    start = time.monotonic()
    for i, b in enumerate(chosen, 1):
        argv_b = command(b, args.port_base)
        print(f"\n=== [{i}/{len(chosen)}] {b.name}: {b.what}", flush=True)
        print(
            f"    $ {' '.join(Path(a).name if a == sys.executable else a for a in argv_b)}",
            flush=True,
        )
        t = time.monotonic()
        try:
            rc = subprocess.run(argv_b, cwd=ROOT, env=env, check=False).returncode
        except KeyboardInterrupt:
            print(f"\ninterrupted during {b.name}", flush=True)
            return 130
        took = time.monotonic() - t
        results.append((b, rc, took))
        status = "ok" if rc == 0 else f"FAILED (exit {rc})"
        print(
            f"=== [{i}/{len(chosen)}] {b.name}: {status} in {took:.0f} s "
            f"({time.monotonic() - start:.0f} s so far)",
            flush=True,
        )

    print("\n| benchmark | result | seconds |\n|---|---|---|")
    for b, rc, took in results:
        print(f"| {b.name} | {'ok' if rc == 0 else f'exit {rc}'} | {took:.0f} |")
    failed = [b.name for b, rc, _ in results if rc != 0]
    if failed:
        print(f"\nfailed: {', '.join(failed)}")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
