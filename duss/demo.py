"""`duss demo`: the paper's flight test on the built-in simulator, scored and plotted.

Starts the simulator, one agent process per vehicle and the headless mission runner (or the TUI),
each as a real process on loopback exactly as in the field, then scores the logs with report/.
Every process started here is reaped here, also on Ctrl-C or failure.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from duss.errors import ConfigError, DussError
from duss.launch import (
    Child,
    ProcessGroup,
    duss_command,
    exit_code,
    in_netns,
    unwind_on_termination,
)
from duss.ports import MAX_PX4_LAYOUT_VEHICLES, PX4_PORTS, block_size
from duss.stack import (
    DEFAULT_HOST_SIZE,
    Ports,
    add_mavlink_client_option,
    add_mavlink_gcs_option,
    check_sim,
    first_exited,
    mavlink_client_wanted,
    mavlink_gcs,
    mission_argv,
    netns_sim_options,
    start_agents,
    start_sim,
    swarm_ports,
    unique_children,
    wait_sim_ready,
)
from duss.streams import tolerant_stdio
from flightlog import new_run_dir
from swarmconfig import (
    FormationConfig,
    LinkConfig,
    SwarmConfig,
    dump_swarm,
    load_cvpf,
    sitl_swarm,
)

if TYPE_CHECKING:
    from duss.netlab import Netlab

REPO_CONFIGS = Path(__file__).resolve().parent.parent / "configs"
DEFAULT_MISSION = REPO_CONFIGS / "missions" / "paper.yaml"
QUICK_MISSION = REPO_CONFIGS / "missions" / "quick.yaml"
DEFAULT_CVPF = REPO_CONFIGS / "cvpf-tuned.yaml"  # the gains tuned on real PX4 (docs/cvpf.md)
MAX_DEMO_VEHICLES = 200  # a port block for 200 vehicles spans 1,200 ports (Ports.block)
#: Up to this many vehicles the demo starts a process per vehicle (as in the field); more are
#: flown by agent hosts of DEFAULT_HOST_SIZE vehicles each (`--host-size` chooses).
PROCESS_PER_VEHICLE_UP_TO = 20
MIN_PAD_SPACING_M = 5.0


def pad_spacing(formation_spacing: float) -> float:
    """Take-off pads at the formation's spacing, never closer than 5 m.

    A crew lays the pads out at the spacing it will fly. With 5 m pads and an 8 m formation, the
    closest approach of a real PX4 flight came in the hover before the first formation (EKF2's
    global position estimate wanders about 0.5 m there), not from the formation law.
    """
    return max(MIN_PAD_SPACING_M, formation_spacing)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="duss demo",
        description="Fly the paper's experiment (take off, form up, line <-> triangle, goto, land) "
        "on the built-in simulator and write a scored run directory.",
    )
    p.add_argument("--count", type=int, default=3, help="number of vehicles (default 3)")
    p.add_argument("--formation-spacing", type=float, default=8.0, help="formation spacing, m")
    p.add_argument("--mission", type=Path, default=None, help="mission file (default paper.yaml)")
    p.add_argument("--quick", action="store_true", help="the shortened CI mission (quick.yaml)")
    p.add_argument(
        "--cvpf",
        type=Path,
        default=DEFAULT_CVPF,
        help="CVPF parameter file (default configs/cvpf-tuned.yaml; configs/cvpf.yaml "
        "is the paper's Table 2)",
    )
    p.add_argument(
        "--wind", default=None, help="simulator wind: SPEED,FROM_DEG[,GUST_STD] (m/s, deg)"
    )
    p.add_argument("--gps-noise", type=float, default=None, help="position noise sigma, m")
    p.add_argument("--delay", default=None, help="swarm-link delay, e.g. 200-600ms")
    p.add_argument("--loss", default=None, help="swarm-link loss: 10%% (Bernoulli) or ge (bursty)")
    p.add_argument("--seed", type=int, default=None, help="seed of the link impairment")
    p.add_argument("--tui", action="store_true", help="watch the flight in the GCS TUI")
    p.add_argument(
        "--px4", type=Path, default=None, help="fly real PX4 SITL (path to the px4 binary)"
    )
    p.add_argument("--runs", type=Path, default=Path("runs"), help="parent of the run directory")
    p.add_argument("--run-dir", type=Path, default=None, help="exact run directory to write")
    p.add_argument(
        "--port-base",
        type=int,
        default=None,
        help="shift every port into a private block starting here (default: PX4 ports)",
    )
    p.add_argument(
        "--timeout", type=float, default=900.0, help="abort the flight after this many s"
    )
    p.add_argument(
        "--transport",
        choices=("udp", "zenoh"),
        default="udp",
        help="swarm-link carrier (default udp; zenoh needs pip install 'duss[zenoh]')",
    )
    p.add_argument(
        "--host-size",
        type=int,
        default=None,
        help=f"vehicles per agent process: 1 is a process per vehicle, as in the "
        f"field (default for up to {PROCESS_PER_VEHICLE_UP_TO} vehicles); more "
        f"run agent hosts of {DEFAULT_HOST_SIZE} (duss agent --id A-B)",
    )
    add_mavlink_client_option(p)
    add_mavlink_gcs_option(p)
    p.add_argument(
        "--netns",
        action="store_true",
        help="every node on a network host of its own: the GCS, the simulator and "
        "each agent in a Linux network namespace with its own address, joined "
        "by a bridge (duss netlab; needs root or CAP_SYS_ADMIN), removed after",
    )
    return p


def _conditions(args: argparse.Namespace, cvpf_mapping: dict[str, object]) -> dict[str, object]:
    return {
        "vehicles": args.count,
        "agents_per_process": args.host_size,
        "autopilot_client": "pymavlink" if args.mavlink_client else "mavsdk",
        "formation_spacing_m": args.formation_spacing,
        "simulator": f"PX4 SITL ({args.px4})"
        if args.px4
        else "duss sitl (built-in PX4-compatible)",
        "simulator_mavlink_gcs_links": bool(args.mavlink_gcs),
        "wind": args.wind or "none",
        "position_noise_m": args.gps_noise or 0.0,
        "link_delay": args.delay or "none",
        "link_loss": args.loss or "none",
        "link_transport": args.transport,
        "cvpf": cvpf_mapping,
        "potential_form": cvpf_mapping.get("potential"),
    }


def _wait_or_die(children: list[Child], mission: Child, timeout_s: float) -> int:
    """Wait for the mission; a crashed simulator or agent aborts the run with its name."""
    deadline = time.monotonic() + timeout_s
    while mission.alive():
        c = first_exited(children)
        if c is not None:
            print(
                f"duss demo: {c.name} exited early (code {c.popen.returncode}); see {c.log_path}",
                file=sys.stderr,
            )
            mission.signal(signal.SIGINT)  # the runner sends land-all on SIGINT
            mission.popen.wait(timeout=30)
            return 1
        if time.monotonic() > deadline:
            print("duss demo: flight timed out; landing all", file=sys.stderr)
            mission.signal(signal.SIGINT)
            mission.popen.wait(timeout=30)
            return 1
        time.sleep(0.2)
    return mission.popen.returncode or 0


def resolve_hosts(args: argparse.Namespace) -> None:
    """Fill in --host-size (a process per vehicle up to PROCESS_PER_VEHICLE_UP_TO vehicles,
    hosts of DEFAULT_HOST_SIZE beyond) and --mavlink-client (the client for hosts); ConfigError
    for a combination that cannot be flown as asked."""
    if args.host_size is None:
        args.host_size = 1 if args.count <= PROCESS_PER_VEHICLE_UP_TO else DEFAULT_HOST_SIZE
    if args.host_size < 1:
        raise ConfigError("--host-size must be at least 1")
    if args.mavlink_client and args.host_size == 1:
        raise ConfigError("--mavlink-client is for agent hosts: give --host-size > 1")
    args.mavlink_client = mavlink_client_wanted(args)
    if args.netns and args.host_size > 1:
        raise ConfigError("--netns puts every agent on a host of its own: use --host-size 1")


def run(args: argparse.Namespace) -> int:
    if args.count < 1:
        raise ConfigError("--count must be at least 1")
    if args.formation_spacing <= 0:
        raise ConfigError("--formation-spacing must be > 0")
    mission = args.mission or (QUICK_MISSION if args.quick else DEFAULT_MISSION)
    if not mission.exists():
        raise ConfigError(f"mission file {mission} does not exist")
    if args.px4 is not None and not os.access(args.px4, os.X_OK):
        raise ConfigError(f"--px4 {args.px4} is not an executable PX4 binary")
    if args.count > MAX_DEMO_VEHICLES:
        raise ConfigError(f"--count: at most {MAX_DEMO_VEHICLES} vehicles in one demo")
    if args.port_base is None and args.count > MAX_PX4_LAYOUT_VEHICLES:
        raise ConfigError(
            f"--count {args.count}: PX4's ports ({PX4_PORTS.api_remote}+i, "
            f"{PX4_PORTS.api_local}+i) overlap beyond "
            f"{MAX_PX4_LAYOUT_VEHICLES} vehicles; add --port-base 30000"
        )
    size = block_size(args.count)
    if args.port_base is not None and not 1024 <= args.port_base <= 65535 - size:
        raise ConfigError(
            f"--port-base: must be within 1024..{65535 - size} (a block of {size} ports)"
        )
    resolve_hosts(args)
    args.mavlink_gcs = mavlink_gcs(args, args.count)
    ports = Ports.block(args.port_base, args.count) if args.port_base is not None else Ports()
    lab = None
    if args.netns:
        from duss.netlab import Netlab, NetlabError, unavailable_reason

        if args.px4 is not None:
            raise ConfigError("--netns is for the built-in simulator (PX4 SITL sends to 127.0.0.1)")
        why = unavailable_reason()
        if why is not None:
            raise NetlabError(f"--netns: {why}")
        lab = Netlab(args.count)

    link = LinkConfig(delay=args.delay, loss=args.loss, seed=args.seed, transport=args.transport)
    if args.transport == "zenoh":
        from swarmlink import zenoh_available

        if not zenoh_available():
            raise ConfigError(
                "--transport zenoh needs the eclipse-zenoh package: pip install 'duss[zenoh]'"
            )
    _check_impairment(link)
    cfg = sitl_swarm(
        args.count,
        name=f"demo-{args.count}",
        **swarm_ports(ports),
        formation=FormationConfig(shape="line", spacing=args.formation_spacing),
        link=link,
        gcs_host=lab.gcs.address if lab is not None else "127.0.0.1",
        vehicle_hosts=None
        if lab is None
        else [lab.agent(v).address for v in range(1, args.count + 1)],
        cvpf=load_cvpf(args.cvpf),
    )
    sim_options: dict[str, object] = {
        "spacing": pad_spacing(args.formation_spacing),
        "wind": args.wind,
        "gps_noise": args.gps_noise,
        "px4": args.px4,
        "mavlink_gcs": args.mavlink_gcs,
    }
    if lab is not None:
        sim_options["extra"] = netns_sim_options(cfg, lab.sim.address)
    check_sim(cfg, ports, **sim_options)
    run_dir = args.run_dir or new_run_dir(args.runs)
    run_dir.mkdir(parents=True, exist_ok=True)
    if args.px4 is not None:  # PX4's working dirs and ULogs belong to the run
        sim_options["work_dir"] = run_dir / "px4"
    cfg_path = dump_swarm(cfg, run_dir / "swarm.yaml")
    epoch = time.time()  # t = 0 of every log; with the origin it places PX4's ULogs (report/)
    conditions = {
        **_conditions(args, dict(cfg.cvpf.to_mapping())),
        "epoch_unix": epoch,
        "origin": asdict(cfg.origin),
    }
    (run_dir / "conditions.json").write_text(json.dumps(conditions, indent=2, default=str))
    (run_dir / "ports.json").write_text(json.dumps(asdict(ports)))
    print(f"duss demo: {args.count} vehicles, mission {mission.name}, run directory {run_dir}")
    if lab is None:
        return _score(
            run_dir, _fly(args, cfg, cfg_path, ports, sim_options, mission, run_dir, epoch)
        )
    with lab:
        print(lab.describe())
        (run_dir / "netlab.json").write_text(
            json.dumps(
                {h.role: {"netns": h.netns, "address": h.address} for h in lab.hosts.values()}
            )
        )
        code = _fly(args, cfg, cfg_path, ports, sim_options, mission, run_dir, epoch, lab)
    return _score(run_dir, code)


def _fly(
    args: argparse.Namespace,
    cfg: SwarmConfig,
    cfg_path: Path,
    ports: Ports,
    sim_options: dict[str, object],
    mission: Path,
    run_dir: Path,
    epoch: float,
    lab: Netlab | None = None,
) -> int:
    """Simulator, agents and the mission (each on its own lab host with --netns); exit code."""
    gcs_ns = lab.gcs.netns if lab is not None else None
    agent_ns = {v: lab.agent(v).netns for v in cfg.vehicle_ids} if lab is not None else None
    with ProcessGroup(log_dir=run_dir / "processes") as group:
        sim = start_sim(group, cfg, ports, netns=lab.sim.netns if lab else None, **sim_options)
        try:
            wait_sim_ready(sim)
        except DussError as exc:
            print(f"duss demo: {exc}", file=sys.stderr)
            return 1
        agents = unique_children(
            start_agents(
                group,
                cfg_path,
                run_dir,
                cfg.vehicle_ids,
                epoch,
                netns=agent_ns,
                host_size=args.host_size,
                host_options=("--mavlink-client",) if args.mavlink_client else (),
                connect_timeout=30.0 + args.count,
            ).values()
        )
        if args.tui:
            # The operator watches (and may intervene) in the TUI, which flies the mission itself.
            code = _run_foreground(
                in_netns(
                    gcs_ns,
                    duss_command(
                        "gcs",
                        "--config",
                        str(cfg_path),
                        "--mission",
                        str(mission),
                        "--run-dir",
                        str(run_dir),
                        "--epoch",
                        repr(epoch),
                    ),
                )
            )
        else:
            runner = _start_mission_foreground(group, cfg_path, mission, run_dir, epoch, gcs_ns)
            try:
                code = _wait_or_die([sim, *agents], runner, args.timeout)
            except KeyboardInterrupt as exc:  # Ctrl-C, or a SIGTERM / SIGHUP (duss.launch)
                runner.signal(signal.SIGINT)  # first: after a SIGHUP the terminal may be gone
                with contextlib.suppress(OSError):
                    print(
                        f"\nduss demo: interrupted ({exc or 'Ctrl-C'}): landing all vehicles",
                        file=sys.stderr,
                    )
                runner.popen.wait(timeout=30)
                code = exit_code(exc)
        # Agents flush their logs on SIGINT; stop them before the simulator.
        for a in agents:
            group.stop(a)
        group.stop(sim)
    return code


def _check_impairment(link: LinkConfig) -> None:
    """Reject a bad --delay/--loss before any process starts (raises ConfigError)."""
    from swarmlink import Impairment

    if link.delay is not None or link.loss is not None:
        Impairment.parse(loss=link.loss, delay=link.delay)


def _start_mission_foreground(
    group: ProcessGroup,
    cfg_path: Path,
    mission: Path,
    run_dir: Path,
    epoch: float,
    netns: str | None = None,
) -> Child:
    """The mission runner's progress goes straight to the user's terminal."""
    import subprocess

    argv = in_netns(netns, mission_argv(mission, cfg_path, run_dir, epoch))
    popen = subprocess.Popen(argv, start_new_session=True, stdin=subprocess.DEVNULL)
    child = Child("mission", popen, None)
    group.children.append(child)
    return child


def _run_foreground(argv: list[str]) -> int:
    import subprocess

    return subprocess.call(argv)


def _score(run_dir: Path, code: int) -> int:
    from report import write_report

    try:
        metrics = write_report(run_dir)
    except Exception as exc:  # a failed flight still gets its logs; say why no report
        print(f"duss demo: could not score the flight: {exc}", file=sys.stderr)
        return code or 1
    print(f"duss demo: report {run_dir / 'report.md'}")
    print(metrics.summary())
    if code == 0 and not metrics.passed():
        print("duss demo: the flight did not meet its targets (see report.md)", file=sys.stderr)
        return 3
    return code


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    unwind_on_termination()  # from the start: a lab or a process may come up at any point
    with tolerant_stdio():  # `duss demo | head`, a closed terminal: the flight and report go on
        return run(args)
