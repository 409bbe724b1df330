"""The full stack for the GCS's end-to-end tests: `duss sitl` + one `duss agent` per vehicle.

Every process is a real one started through the test's ProcessGroup (reaped however the test
ends), on the test's private port block. The vehicles' own reports are read back from the
agents' flight logs (vehicle-<id>.csv, flushed at least every 0.5 s).
"""

from __future__ import annotations

import csv
import io
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

from duss.launch import Child, ProcessGroup
from duss.stack import Ports, start_agents, start_sim, swarm_ports, wait_sim_ready
from swarmconfig import AgentConfig, LinkConfig, SwarmConfig, dump_swarm, sitl_swarm
from tests.flight_profile import BRISK_TAKEOFF_AND_LANDING


@dataclass
class Stack:
    cfg: SwarmConfig
    cfg_path: Path
    run_dir: Path
    epoch: float
    sim: Child
    agents: dict[int, Child]
    killed: set[int] = field(default_factory=set)  # agents the test killed on purpose

    def kill_agent(self, vid: int) -> None:
        """kill -9 an agent (no clean shutdown: its vehicle is left to its autopilot)."""
        self.killed.add(vid)
        self.agents[vid].signal(signal.SIGKILL)

    @property
    def live_ids(self) -> tuple[int, ...]:
        return tuple(v for v in self.cfg.vehicle_ids if v not in self.killed)

    def last_rows(self) -> dict[int, dict[str, str]]:
        """The newest log row of every vehicle that has one."""
        out: dict[int, dict[str, str]] = {}
        for vid in self.cfg.vehicle_ids:
            path = self.run_dir / f"vehicle-{vid}.csv"
            if not path.exists():
                continue
            text = path.read_text()
            lines = text.strip().splitlines()
            if len(lines) < 2:
                continue
            header, last = lines[0], lines[-1]
            row = next(csv.DictReader(io.StringIO(header + "\n" + last + "\n")))
            out[vid] = row
        return out

    def crashed(self) -> str:
        """Name and log tail of any process that exited (the stack is broken)."""
        live = [c for v, c in self.agents.items() if v not in self.killed]
        for c in (self.sim, *live):
            if not c.alive():
                return f"{c.name} exited with {c.popen.returncode}:\n{c.log_text()[-3000:]}"
        return ""

    def wait_rows(self, pred_desc: str, pred: object, timeout: float) -> dict[int, dict[str, str]]:
        """Poll the logs until `pred(rows)` is true for every vehicle whose agent lives; fail with
        the last rows."""
        end = time.monotonic() + timeout
        rows: dict[int, dict[str, str]] = {}
        while time.monotonic() < end:
            rows = {v: r for v, r in self.last_rows().items() if v not in self.killed}
            if len(rows) == len(self.live_ids) and all(pred(r) for r in rows.values()):  # type: ignore[operator]
                return rows
            broken = self.crashed()
            if broken:
                raise AssertionError(f"stack broken while waiting for {pred_desc}: {broken}")
            time.sleep(0.2)
        brief = {
            v: (r.get("state"), r.get("mode"), r.get("formation"), r.get("z"))
            for v, r in rows.items()
        }
        raise AssertionError(
            f"timed out after {timeout:g} s waiting for {pred_desc}; "
            f"last logged (state, mode, formation, z): {brief}"
        )


def start_stack(
    procs: ProcessGroup,
    ports: Ports,
    tmp_path: Path,
    count: int = 3,
    *,
    link: LinkConfig | None = None,
    name: str = "gcs-e2e",
    agent: AgentConfig | None = None,
    px4: str | None = None,
) -> Stack:
    """The stack on the built-in simulator, or on real PX4 SITL when `px4` names its binary."""
    cfg = sitl_swarm(
        count,
        name=f"{name}-{count}",
        **swarm_ports(ports),
        link=link,
        agent=agent,
    )
    cfg_path = dump_swarm(cfg, tmp_path / "swarm.yaml")
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    sim = start_sim(
        procs,
        cfg,
        ports,
        spacing=5.0,
        px4=px4,
        work_dir=run_dir / "px4" if px4 else None,
        params=BRISK_TAKEOFF_AND_LANDING,
    )
    wait_sim_ready(sim)
    epoch = time.time()
    agents = start_agents(procs, cfg_path, run_dir, cfg.vehicle_ids, epoch)
    return Stack(cfg, cfg_path, run_dir, epoch, sim, agents)
