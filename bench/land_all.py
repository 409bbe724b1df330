"""Land-all latency: EMERGENCY LAND-ALL sent -> every vehicle reports Land mode.

Full stack on loopback: `duss sitl --count N`, the agents (a `duss agent` per vehicle with MAVSDK
at --host-size 1, else agent hosts on the pymavlink client unless --no-mavlink-client) and the
GCS's own SwarmClient (the code the TUI's emergency key runs). Per trial the swarm takes
off and hovers (a vehicle in a failsafe hold counts as up: the table's note says how many),
then `client.land_all()` is called; we record, per vehicle, when its LAND_ALL ack
arrived and when the first VehicleState with mode == "LAND" arrived at the GCS. "all" latency =
the slowest vehicle. Between trials the swarm lands and takes off again.

    .venv/bin/python bench/land_all.py                       # N = 3, 10, 50, 100; clean + 30% loss
    .venv/bin/python bench/land_all.py --counts 3 10 --trials 5 --loss 0 30

The state report period (link.state_rate_hz, 10 Hz) bounds how soon a mode change can be seen:
up to 100 ms of every number below is waiting for the next report.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import statistics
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
    MAVLINK_GCS_UP_TO,
    Ports,
    add_agent_host_options,
    add_mavlink_gcs_option,
    add_port_block_option,
    agent_host_options,
    autopilot_clients,
    mavlink_gcs,
    start_agents,
    start_sim,
    swarm_ports,
)
from gcs import SwarmClient
from swarmconfig import AgentConfig, LinkConfig, dump_swarm, sitl_swarm
from swarmlink import VehicleState

PORT_BASE = 50000
ALTITUDE = 3.0


@dataclass
class Result:
    count: int
    loss_pct: float
    trials: int = 0
    all_mode_ms: list[float] = field(default_factory=list)  # per trial: slowest vehicle
    vehicle_mode_ms: list[float] = field(default_factory=list)  # every vehicle of every trial
    all_ack_ms: list[float] = field(default_factory=list)
    all_agent_ms: list[float] = field(default_factory=list)  # per trial: all in emergency_land
    rounds: list[int] = field(default_factory=list)
    cpu_pct: list[float] = field(default_factory=list)  # host CPU while flying, % of all cores
    held: list[int] = field(default_factory=list)  # per trial: vehicles in a failsafe hold
    note: str = ""


def airborne(s: VehicleState) -> bool:
    """Up and holding position: hovering, or in a failsafe hold. At 30 % loss a run of six lost
    GCS heartbeats (2 Hz, hold after 3 s: 0.3**6 per heartbeat) holds a vehicle now and then,
    several of 100 within a takeoff; the emergency key must land those too."""
    return s.in_air and s.agent_state in ("hovering", "hold")


def held_note(held: list[int], note: str) -> str:
    """The table's note: '3, 0 in a failsafe hold at the key' (per trial) when any was, and
    `note`."""
    parts = [f"{', '.join(map(str, held))} in a failsafe hold at the key"] if any(held) else []
    return "; ".join(parts + ([note] if note else []))


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


async def wait_states(client: SwarmClient, what: str, pred: object, timeout: float) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        views = client.model.views()
        if all(v.state is not None and pred(v.state) for v in views):  # type: ignore[operator]
            return
        await asyncio.sleep(0.1)
    states: dict[str, int] = {}
    for v in client.model.views():
        if v.state is None:
            key = "never reported"
        else:
            key = f"{v.state.agent_state}/{v.state.mode}"
            if not v.state.health_ok:
                key += " failing " + ",".join(v.state.health)
            if v.stale:
                key += " STALE"
        states[key] = states.get(key, 0) + 1
    raise TimeoutError(f"{what}: not reached in {timeout:.0f} s (states: {states})")


@dataclass
class Trial:
    mode: dict[int, float]  # s from the call to the first state with mode LAND, per vehicle
    agent: dict[int, float]  # ... to the first state with agent_state emergency_land
    acks: dict[int, float]  # ... to the LAND_ALL ack
    rounds: int


async def one_trial(client: SwarmClient, count: int, timeout: float) -> Trial:
    """LAND_ALL now, as the TUI's emergency key does; time what every vehicle reports."""
    first_land: dict[int, float] = {}
    first_agent: dict[int, float] = {}
    t0 = time.monotonic()

    def on_state(msg: VehicleState, _sender: int, _addr: object) -> None:
        now = time.monotonic() - t0
        if msg.mode == "LAND" and msg.vehicle_id not in first_land:
            first_land[msg.vehicle_id] = now
        if msg.agent_state == "emergency_land" and msg.vehicle_id not in first_agent:
            first_agent[msg.vehicle_id] = now

    unsubscribe = client.endpoint.subscribe(VehicleState, on_state)
    task = asyncio.create_task(client.land_all())  # what the TUI's emergency key runs
    try:
        end = t0 + timeout
        while len(first_land) < count and time.monotonic() < end:
            await asyncio.sleep(0.005)
        await asyncio.wait_for(task, timeout)
    finally:
        unsubscribe()
    progress = client.land_all_progress
    assert progress is not None
    acks = {v: t - progress.started_at for v, t in progress.acked_at.items()}
    return Trial(first_land, first_agent, acks, progress.rounds)


async def run_config(
    count: int,
    loss: float,
    trials: int,
    tmp: Path,
    log_dir: Path,
    host_size: int = 1,
    comm_range: float | None = None,
    host_options: tuple[str, ...] = (),
    sim_mavlink_gcs: bool = True,
) -> Result:
    res = Result(count, loss)
    link = LinkConfig(loss=f"{loss:g}%" if loss else None, seed=7 if loss else None)
    ports = Ports.block(PORT_BASE, count)
    cfg = sitl_swarm(
        count,
        name=f"bench-landall-{count}",
        **swarm_ports(ports),
        link=link,
        altitude=ALTITUDE,
        agent=AgentConfig(log_dir=str(tmp)),
        cvpf=CvpfParams().with_overrides(comm_range=comm_range) if comm_range else None,
    )
    cfg_path = dump_swarm(cfg, tmp / f"swarm-{count}-{loss:g}.yaml")
    run_dir = tmp / f"run-{count}-{loss:g}"
    run_dir.mkdir()
    with ProcessGroup(log_dir=log_dir / f"n{count}-loss{loss:g}") as procs:
        start_sim(
            procs,
            cfg,
            ports,
            spacing=5.0,
            layout="grid" if count > 10 else "line",
            status_interval=0,
            mavlink_gcs=sim_mavlink_gcs,
        )
        epoch = time.time()
        start_agents(
            procs,
            cfg_path,
            run_dir,
            cfg.vehicle_ids,
            epoch,
            connect_timeout=60 + 2 * count,
            host_size=host_size,
            host_options=host_options,
        )
        client = await SwarmClient.open(cfg)
        beat = asyncio.create_task(client.run())
        try:
            await wait_states(
                client,
                "all healthy and idle",
                lambda s: s.health_ok and s.agent_state == "idle",
                60 + 3 * count,
            )
            for _ in range(trials):
                await client.takeoff(ALTITUDE)
                await wait_states(client, "hovering (or held)", airborne, 60 + count)
                res.held.append(
                    sum(
                        v.state is not None and v.state.agent_state == "hold"
                        for v in client.model.views()
                    )
                )
                psutil.cpu_percent(interval=None)
                await asyncio.sleep(1.0)
                res.cpu_pct.append(psutil.cpu_percent(interval=None))
                tr = await one_trial(client, count, 30.0)
                mode, acks = tr.mode, tr.acks
                if len(mode) < count:
                    res.note = f"{count - len(mode)} vehicle(s) never reported LAND"
                res.trials += 1
                res.vehicle_mode_ms += [1000 * t for t in mode.values()]
                if len(mode) == count:
                    res.all_mode_ms.append(1000 * max(mode.values()))
                if len(acks) == count:
                    res.all_ack_ms.append(1000 * max(acks.values()))
                if len(tr.agent) == count:
                    res.all_agent_ms.append(1000 * max(tr.agent.values()))
                res.rounds.append(tr.rounds)
                await wait_states(
                    client,
                    "landed",
                    lambda s: s.agent_state == "landed" and not s.armed,
                    60 + count,
                )
                await asyncio.sleep(1.0)
        except TimeoutError as exc:
            res.note = str(exc)
        finally:
            beat.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await beat
            await client.close()
    return res


def main(argv: list[str] | None = None) -> int:
    global PORT_BASE  # --port-base moves the private block
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--counts", type=int, nargs="+", default=[3, 10, 50, 100])
    ap.add_argument("--loss", type=float, nargs="+", default=[0.0, 30.0], help="loss %% per run")
    ap.add_argument(
        "--trials",
        type=int,
        default=0,
        help="trials per config (0: 5 for N<=10, 2 for N<=50, 1 above)",
    )
    add_agent_host_options(ap)
    add_mavlink_gcs_option(ap)
    ap.add_argument(
        "--comm-range",
        type=float,
        default=None,
        help="cvpf comm_range R, m (default 50): states go at full rate to the peers "
        "within R only (agent/fanout.py)",
    )
    add_port_block_option(ap, PORT_BASE)
    args = ap.parse_args(argv)
    PORT_BASE = args.port_base
    results: list[Result] = []
    log_root = Path(tempfile.mkdtemp(prefix="duss-bench-landall-"))
    print(f"land-all latency bench; process logs under {log_root}", flush=True)
    print(
        f"host: {os.cpu_count()} cores, {psutil.virtual_memory().total / 2**30:.0f} GiB; "
        f"state rate 10 Hz, takeoff altitude {ALTITUDE:g} m, agents per process "
        f"{args.host_size} ({autopilot_clients(args)}), comm range "
        f"{args.comm_range or CvpfParams().comm_range:g} m, "
        f"the simulator's MAVLink GCS links on up to {MAVLINK_GCS_UP_TO} vehicles"
        + ("" if args.mavlink_gcs is None else f" (forced {'on' if args.mavlink_gcs else 'off'})"),
        flush=True,
    )
    print(machine_line("before"), flush=True)
    for count in args.counts:
        for loss in args.loss:
            trials = args.trials or (5 if count <= 10 else 2 if count <= 50 else 1)
            t = time.monotonic()
            with tempfile.TemporaryDirectory(prefix=f"landall-{count}-") as tmp:
                res = asyncio.run(
                    run_config(
                        count,
                        loss,
                        trials,
                        Path(tmp),
                        log_root,
                        args.host_size,
                        args.comm_range,
                        agent_host_options(args),
                        mavlink_gcs(args, count),
                    )
                )
            results.append(res)
            print(
                f"  N={count:3d} loss={loss:2g}%: {res.trials} trial(s) in "
                f"{time.monotonic() - t:.0f} s {res.note}",
                flush=True,
            )
    print()
    print(
        "| N | link loss | trials | all in Land p50 ms | all in Land p99 ms | per vehicle p50 ms "
        "| per vehicle p99 ms | all acked p50 / p99 ms | all agents emergency_land p50 / p99 ms "
        "| burst rounds (median) | host CPU hovering | note |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        rounds = statistics.median(r.rounds) if r.rounds else float("nan")
        print(
            f"| {r.count} | {r.loss_pct:g}% | {r.trials} | {pct(r.all_mode_ms, 50):.0f} | "
            f"{pct(r.all_mode_ms, 99):.0f} | {pct(r.vehicle_mode_ms, 50):.0f} | "
            f"{pct(r.vehicle_mode_ms, 99):.0f} | {pct(r.all_ack_ms, 50):.0f} / "
            f"{pct(r.all_ack_ms, 99):.0f} | {pct(r.all_agent_ms, 50):.0f} / "
            f"{pct(r.all_agent_ms, 99):.0f} | {rounds:g} | "
            f"{statistics.mean(r.cpu_pct) if r.cpu_pct else float('nan'):.0f}% | "
            f"{held_note(r.held, r.note)} |"
        )
    print(machine_line("after"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
