"""Full-stack scale: simulator + the vehicles' agents (autopilot + swarm link) flying a formation.

For each N: start `duss sitl --count N` and the agents on a private port block (one `duss agent`
process per vehicle, with MAVSDK, with --host-size 1, else agent hosts of up to that many
vehicles each, on the pymavlink client unless --no-mavlink-client),
take off, form a grid, hold it for a measurement window, land. Reported per N: the simulator's
real-time factor (from its status lines), total CPU (% of one core, all processes) and memory,
control-loop period p50/p99 and missed deadlines (from the agents' CSV logs), steady formation
error and minimum separation (report/ on the same logs), and where the run stopped if it failed.

    .venv/bin/python bench/swarm_scale.py                    # N = 3, 10, 30, 50, 100
    .venv/bin/python bench/swarm_scale.py --counts 3 10 --window 30
    .venv/bin/python bench/swarm_scale.py --counts 100 --port-base 52000 --profile /tmp/prof

--profile DIR samples every agent process with py-spy during the window (collapsed stacks in
DIR, summarised by bench/profile_summary.py); py-spy is not a dependency: `pip install py-spy`.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import psutil

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.machine import machine_line
from cvpf import CvpfParams
from duss.launch import ProcessGroup
from duss.stack import (
    Ports,
    add_agent_host_options,
    add_mavlink_gcs_option,
    add_port_block_option,
    agent_host_options,
    autopilot_clients,
    first_exited,
    mavlink_gcs,
    start_agents,
    start_sim,
    swarm_ports,
    unique_children,
)
from flightlog import read_flight
from gcs import Mission
from report import score_run
from swarmconfig import AgentConfig, FormationConfig, dump_swarm, sitl_swarm

PORT_BASE = 44000
ALTITUDE = 6.0
SPACING = 8.0
RTF_RE = re.compile(r"rtf=([0-9.]+)")


@dataclass
class Row:
    count: int
    stage: str = "start"
    rtf_min: float = float("nan")
    rtf_mean: float = float("nan")
    cpu_pct: float = float("nan")  # % of one core, sim + agents, during the window
    rss_mb: float = float("nan")
    period_p50_ms: float = float("nan")
    period_p99_ms: float = float("nan")
    missed: int = 0
    steady_err_m: float = float("nan")
    d_min_m: float = float("nan")
    notes: list[str] = field(default_factory=list)
    stage_cpu: list[str] = field(default_factory=list)  # per stage: % of a core by process


class StageCpu:
    """CPU of the simulator, the agent processes and this process (the GCS side) per stage."""

    def __init__(self, sim: int, agents: list[int]) -> None:
        self.groups = {"sim": [sim], "agents": agents, "gcs+bench": [os.getpid()]}
        self._procs = {k: [psutil.Process(p) for p in v] for k, v in self.groups.items()}
        self._t, self._cpu = time.monotonic(), self._read()

    def _read(self) -> dict[str, float]:
        out = {}
        for k, procs in self._procs.items():
            total = 0.0
            for p in procs:
                with contextlib.suppress(psutil.Error):
                    total += sum(p.cpu_times()[:2])
            out[k] = total
        return out

    def mark(self, stage: str) -> str:
        now, cpu = time.monotonic(), self._read()
        dt = max(1e-6, now - self._t)
        parts = " ".join(f"{k} {100 * (cpu[k] - self._cpu[k]) / dt:.0f}%" for k in cpu)
        self._t, self._cpu = now, cpu
        return f"{stage} ({dt:.0f} s): {parts}"


def _sample_cpu(pids: list[int], seconds: float) -> tuple[float, float]:
    procs = []
    for pid in pids:
        try:
            p = psutil.Process(pid)
            p.cpu_times()
            procs.append(p)
        except psutil.Error:
            pass
    t0 = time.monotonic()
    before = {p.pid: sum(p.cpu_times()[:2]) for p in procs}
    time.sleep(seconds)
    used = 0.0
    rss = 0.0
    for p in procs:
        try:
            used += sum(p.cpu_times()[:2]) - before[p.pid]
            rss += p.memory_info().rss
        except psutil.Error:
            pass
    return 100.0 * used / (time.monotonic() - t0), rss / 1e6


def _timing(run_dir: Path, t0: float, t1: float) -> tuple[float, float, int]:
    flight = read_flight(run_dir)
    periods: list[np.ndarray] = []
    missed = 0
    for log in flight.vehicles.values():
        t = np.asarray(log.columns["t"], dtype=float)
        sel = (t >= t0) & (t <= t1)
        if "loop_period" in log.columns:
            lp = np.asarray(log.columns["loop_period"], dtype=float)[sel]
            periods.append(lp[np.isfinite(lp)])
        if "missed_deadlines" in log.columns:
            md = np.asarray(log.columns["missed_deadlines"], dtype=float)[sel]
            md = md[np.isfinite(md)]
            if md.size:
                missed += int(md.max() - md.min())
    allp = np.concatenate(periods) if periods else np.array([])
    if allp.size == 0:
        return float("nan"), float("nan"), missed
    return 1e3 * float(np.percentile(allp, 50)), 1e3 * float(np.percentile(allp, 99)), missed


def py_spy() -> str | None:
    """The py-spy executable on PATH or beside this interpreter, None if there is none."""
    beside = Path(sys.executable).parent / "py-spy"
    return shutil.which("py-spy") or (str(beside) if beside.exists() else None)


def _profile(pids: list[int], seconds: float, out: Path) -> list[subprocess.Popen[bytes]]:
    out.mkdir(parents=True, exist_ok=True)
    spy = py_spy()
    assert spy is not None  # main() checked
    return [
        subprocess.Popen(
            [
                spy,
                "record",
                "--pid",
                str(pid),
                "--duration",
                str(int(seconds)),
                "--rate",
                "50",
                "--nonblocking",
                "--format",
                "raw",
                "-o",
                str(out / f"pid-{pid}.txt"),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for pid in pids
    ]


async def _fly(
    count: int,
    tmp: Path,
    window: float,
    row: Row,
    host_size: int,
    profile: Path | None,
    comm_range: float | None,
    host_options: tuple[str, ...] = (),
    sim_mavlink_gcs: bool = True,
) -> None:
    ports = Ports.block(PORT_BASE, count)
    # A grid keeps every vehicle within the 50 m neighbour range of its neighbours at any N.
    cfg = sitl_swarm(
        count,
        **swarm_ports(ports),
        altitude=ALTITUDE,
        formation=FormationConfig(shape="grid", spacing=SPACING),
        cvpf=CvpfParams().with_overrides(comm_range=comm_range) if comm_range else None,
        agent=AgentConfig(
            loop_stall_s=2.0,
            position_timeout_s=3.0,
            autopilot_timeout_s=6.0,
            gcs_loss_hold_s=10.0,
            gcs_loss_land_s=60.0,
            neighbour_timeout_s=2.0,
        ),
    )
    run_dir = tmp / f"run-{count}"
    run_dir.mkdir(parents=True)
    cfg_path = dump_swarm(cfg, tmp / f"swarm-{count}.yaml")
    epoch = time.time()
    with ProcessGroup(log_dir=run_dir / "processes") as group:
        sim = start_sim(
            group,
            cfg,
            ports,
            spacing=SPACING,
            layout="grid",
            status_interval=2.0,
            mavlink_gcs=sim_mavlink_gcs,
        )
        agents = start_agents(
            group,
            cfg_path,
            run_dir,
            cfg.vehicle_ids,
            epoch,
            connect_timeout=120.0,
            host_size=host_size,
            host_options=host_options,
        )
        agent_procs = unique_children(agents.values())
        children = [sim, *agent_procs]
        stages = StageCpu(sim.pid, [c.pid for c in agent_procs])
        async with Mission.connect(cfg, run_dir=run_dir, epoch=epoch) as m:
            try:
                row.stage = "connect"
                await m.wait_connected(timeout_s=60.0 + 2.0 * count)
                row.stage_cpu.append(stages.mark("connect"))
                idle_spies = (
                    _profile([c.pid for c in agent_procs], 9.0, profile / f"n{count}-idle")
                    if profile is not None
                    else []
                )
                await asyncio.sleep(10.0)  # idle on the ground: the fan-out's cost alone
                for spy in idle_spies:
                    await asyncio.to_thread(spy.wait, 30)
                row.stage_cpu.append(stages.mark("idle"))
                row.stage = "takeoff"
                await m.takeoff(ALTITUDE, timeout_s=60.0 + count)
                row.stage_cpu.append(stages.mark("takeoff"))
                row.stage = "form"
                await m.set_formation("grid", SPACING)
                await m.wait_formed(tolerance=1.0, hold_s=3.0, timeout_s=90.0)
                row.stage_cpu.append(stages.mark("form"))
                row.stage = "window"
                t0 = time.time() - epoch
                spies = (
                    _profile([c.pid for c in agent_procs], window, profile / f"n{count}-window")
                    if profile is not None
                    else []
                )
                cpu, rss = await asyncio.to_thread(_sample_cpu, [c.pid for c in children], window)
                t1 = time.time() - epoch
                row.cpu_pct, row.rss_mb = cpu, rss
                row.stage_cpu.append(stages.mark("window"))
                for spy in spies:
                    await asyncio.to_thread(spy.wait, 30)
                row.stage = "land"
                await m.land(timeout_s=90.0)
                row.stage_cpu.append(stages.mark("land"))
                row.stage = "done"
            except Exception as exc:  # the row says where and why the stack stopped
                row.stage_cpu.append(stages.mark(f"{row.stage} (failed)"))
                row.notes.append(f"{row.stage}: {type(exc).__name__}: {str(exc)[:200]}")
                dead = first_exited(children)
                if dead is not None:
                    row.notes.append(f"{dead.name} exited {dead.popen.returncode}")
                await m.land_all()
                t0 = t1 = float("nan")
        for a in agent_procs:
            group.stop(a)
        group.stop(sim)
        rtfs = [float(x) for x in RTF_RE.findall(sim.log_text())]
        if rtfs:
            row.rtf_min, row.rtf_mean = min(rtfs[1:] or rtfs), float(np.mean(rtfs))
    if row.stage == "done":
        row.period_p50_ms, row.period_p99_ms, row.missed = _timing(run_dir, t0, t1)
        metrics = score_run(run_dir)
        nan = float("nan")
        e, d = metrics.steady_formation_error_m, metrics.min_separation_m
        row.steady_err_m = nan if e is None else e
        row.d_min_m = nan if d is None else d


def main(argv: list[str] | None = None) -> int:
    global PORT_BASE  # --port-base moves the private block
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--counts", type=int, nargs="+", default=[3, 10, 30, 50, 100])
    ap.add_argument("--window", type=float, default=30.0, help="measurement window in formation, s")
    add_agent_host_options(ap)
    add_mavlink_gcs_option(ap)
    ap.add_argument(
        "--comm-range",
        type=float,
        default=None,
        help="cvpf comm_range R, m (default the parameter set's, 50 m): a vehicle's "
        "states go at full rate to the peers within 1.2 R only",
    )
    ap.add_argument(
        "--keep",
        type=Path,
        default=None,
        help="write the run directories (logs, process output) here and keep them",
    )
    ap.add_argument(
        "--profile",
        type=Path,
        default=None,
        help="py-spy every agent process during the window, stacks into this dir",
    )
    add_port_block_option(ap, PORT_BASE)
    args = ap.parse_args(argv)
    if args.profile is not None and py_spy() is None:
        ap.error("--profile needs py-spy, which is not a dependency: pip install py-spy")
    PORT_BASE = args.port_base
    rows: list[Row] = []
    keep = args.keep
    machine = [machine_line("before")]
    print(f"[swarm_scale] {machine[0]}", flush=True)
    with tempfile.TemporaryDirectory(prefix="swarm-scale-") as tmp_dir:
        tmp = keep if keep is not None else tmp_dir
        if keep is not None:
            keep.mkdir(parents=True, exist_ok=True)
        for n in args.counts:
            print(f"[swarm_scale] N={n}: flying ...", flush=True)
            row = Row(n)
            t = time.monotonic()
            asyncio.run(
                _fly(
                    n,
                    Path(tmp),
                    args.window,
                    row,
                    args.host_size,
                    args.profile,
                    args.comm_range,
                    agent_host_options(args),
                    mavlink_gcs(args, n),
                )
            )
            rows.append(row)
            print(
                f"[swarm_scale] N={n}: {row.stage} after {time.monotonic() - t:.0f} s "
                f"{'; '.join(row.notes)}",
                flush=True,
            )
    machine.append(machine_line("after"))
    print(
        f"\nwindow {args.window:g} s in grid formation, spacing {SPACING:g} m, altitude "
        f"{ALTITUDE:g} m, control 20 Hz, states 10 Hz, {psutil.cpu_count()} cores, "
        f"agents: {'a process each' if args.host_size <= 1 else f'hosts of <= {args.host_size}'}"
        f", {autopilot_clients(args)}"
        f", comm range {args.comm_range or CvpfParams().comm_range:g} m, the simulator's "
        f"MAVLink GCS links "
        + ", ".join(f"N={n} {'on' if mavlink_gcs(args, n) else 'off'}" for n in args.counts)
    )
    print(
        "| N | reached | sim RTF min/mean | CPU % of a core | RSS MB | control p50/p99 ms "
        "| missed | steady e_F m | d_min m |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r.count} | {r.stage} | {r.rtf_min:.3f}/{r.rtf_mean:.3f} | {r.cpu_pct:.0f} "
            f"| {r.rss_mb:.0f} | {r.period_p50_ms:.1f}/{r.period_p99_ms:.1f} | {r.missed} "
            f"| {r.steady_err_m:.3f} | {r.d_min_m:.2f} |"
        )
    for r in rows:
        for note in r.notes:
            print(f"N={r.count}: {note}")
        for line in r.stage_cpu:
            print(f"N={r.count} CPU % of a core, {line}")
    print("\n".join(machine))
    return 0


if __name__ == "__main__":
    sys.exit(main())
